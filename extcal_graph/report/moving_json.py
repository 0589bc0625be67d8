"""The JSON `moving_target` block (docs/moving-target.md) from the typed MovingReport of
graph/moving.py."""

from __future__ import annotations

from extcal_graph.graph.moving import MovingReport
from extcal_graph.graph.view_noise import CameraViewNoise
from extcal_graph.report.motion_json import motion_model_json, time_offsets_json


def view_noise_json(noise: CameraViewNoise) -> dict:
    """One camera's per-view shared error levels (noise.view_errors)."""
    return {
        "sigma_within_view_px": noise.sigma_w_px,
        "sigma_shared_per_view_px": noise.sigma_v_px,
        "corner_level_px": noise.level_px,
        "shared_views": noise.n_shared_views,
    }


def moving_json(moving: MovingReport) -> dict:
    """The `moving_target` block; `time_offsets` only with target.motion, `tag_corrections` only
    with graph.refine_tag_poses."""
    out: dict = {
        "reference_camera": moving.reference_camera,
        "sets": moving.sets,
        "views": moving.views,
        "views_dropped": [
            {"camera": d.camera, "frame": d.frame, "rmse_px": d.rmse_px}
            for d in moving.views_dropped
        ],
        "edges": [
            {"cameras": list(e.cameras), "shared_frames": e.shared_frames, "inliers": e.inliers}
            for e in moving.edges
        ],
        "components": [list(c) for c in moving.components],
        "per_view_rmse_px": {k: list(v) for k, v in moving.per_view_rmse_px.items()},
        "corner_sigma_px": moving.corner_sigma_px,
        "static_tags": moving.static_tags,
        "chessboard_points": moving.chessboard_points,
        "chessboard_points_dropped": moving.chessboard_points_dropped,
        "chessboard_sigma_px": moving.chessboard_sigma_px,
        "edge_sigma_px": (
            None
            if moving.edge_sigma_px is None
            else {"offset": moving.edge_sigma_px[0], "angle": moving.edge_sigma_px[1]}
        ),
        "view_noise": (
            None
            if moving.view_noise is None
            else {name: view_noise_json(n) for name, n in moving.view_noise.items()}
        ),
    }
    if moving.tag_corrections is not None:  # graph.refine_tag_poses
        out["tag_corrections"] = moving.tag_corrections
    if moving.motion_model is not None:  # target.motion
        out["motion_model"] = motion_model_json(moving.motion_model)
    if moving.time_offsets:  # target.motion
        out["time_offsets"] = time_offsets_json(moving.time_offsets)
    return out
