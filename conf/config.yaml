# extcal-graph default configuration. Every key is documented in docs/configuration.md.
defaults:
  - source: sim
  - markers: box
  - solver: lm
  - gates: default
  - output: default
  - _self_

detect:
  dictionary: DICT_APRILTAG_36h11
  refinement: edges        # edges (ours) | subpix | contour | apriltag | none
  inverted: auto           # auto | true | false
  edge_gamma: 1.0          # the camera's encoding gamma for the edge fit (2.2 for sRGB-like images)

collect:
  max_frames: null         # read at most this many frames per camera
  frame_stride: 1
  max_samples: null        # stop after this many frames with detections
  keep_frames: 300         # keep at most this many frames per camera (best quality first)
  best_k: null             # after initialisation keep the best K frames per camera
  track: true              # static scene: search near the previous frame's tags (fast)
  full_search_every: 30

depth:
  use: true
  confidence_threshold: 50 # ZED convention (LOW = confident): samples above are dropped
  grid_n: 8                # grid_n x grid_n depth samples inside each tag
  sigma_k_per_m: 0.001     # depth noise model sigma = k * z^2 * (1 + confidence / confidence_scale)
  confidence_scale: 25.0
  estimate_scale: true     # per-camera depth scale, prior 1 +- scale_sigma
  scale_sigma: 0.01

noise:
  corner_sigma_px: 0.15          # prior systematic corner sigma (re-estimated from residuals)
  corner_sigma_floor_px: 0.001
  corner_model: edges            # a tag's 4 corners as 4 fitted lines (docs/method.md) | corners
  edge_length_exponent: 0.5      # edge line sigma x (edge length / 100 px)^-exponent
  correlated_repeats: true       # honest sigmas for a static scene (docs/method.md)
  estimate_from_residuals: true
  reestimate_after_solve: true   # sigma_b again at the robust joint solution, then re-solve
  huber_k: 2.0
  view_angle_weighting: true     # corner sigma x cos(viewing angle)^-view_angle_exponent
  view_angle_exponent: 0.5       # across the foreshortening direction
  view_angle_exponent_along: 0.0 # along it
  per_camera_corner_sigma: true  # each camera's corner level, shrunk towards the pooled one

graph:
  refine_tag_poses: false        # one pose per tag, prior at its map position
  corner_loss: cauchy            # robust loss of the reprojection factors: cauchy | huber
  tag_prior_sigma_mm: 1.0
  tag_prior_sigma_deg: 0.2

init:
  tag_inlier_px: 3.0
  corner_outlier_px: 2.0
  temporal_outlier_px: 1.0
  max_view_angle_deg: 80.0       # tags seen more obliquely are rejected

target:                  # docs/moving-target.md
  moving: false            # true: a hand-held board/wand, one target pose per frame
  sync_tolerance_ns: null  # frames matched across cameras within this (default half a period)
  drop_view_rmse_px: 1.5   # views (camera, frame) that do not fit are dropped...
  drop_view_factor: 4.0    # ...when also worse than this x the median view
  static_tag_size_m: null  # tags not on the target become static landmarks of this size (m)
  corner_model: edges      # each view's tags as fitted edge lines (docs/moving-target.md) | corners

ground:                  # docs/ground.md
  auto_align: false        # express the result in a floor frame (opt-in)
  face: null               # explicit ground face name
  marker_id: null          # or: the face holding this marker
  floor_factor: true       # the floor seen in depth as a factor (when a floor is found)
  floor: {}                # ground.floor.* overrides (docs/ground.md)

world:
  up: +Y                   # world up axis after ground alignment: +Y (seed) or +Z (ROS)
  reference_camera: null   # target.moving: the world is this camera (default: the first)
  reference_frame: null    # target.moving: or the target at this frame of the reference camera

debug: false

hydra:
  job:
    chdir: false
