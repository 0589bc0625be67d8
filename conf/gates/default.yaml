# Acceptance gates, per camera (docs/gates.md). Sigmas are per axis, world axes.
max_sigma_rot_deg: 0.1
max_sigma_trans_mm: 3.0
max_reprojection_rmse_px: 1.0
min_tags: 2
min_corners: 8
max_depth_rmse_m: 0.05
max_depth_scale_dev: 0.015   # |depth_scale - 1| (wrong intrinsics show here, docs/reliability.md)
