"""The JSON `world` and `ground` blocks (docs/output-json.md, docs/ground.md) from the typed
world frame and ground report of ground.py (static object or moving target), and a run's top-level
blocks (`run_blocks`)."""

from __future__ import annotations

from extcal_graph.graph.folds import FoldValidation
from extcal_graph.graph.moving import MovingReport
from extcal_graph.ground import CameraGround, GroundReport, WorldFrame
from extcal_graph.report.folds_json import folds_json
from extcal_graph.report.moving_json import moving_json


def world_json(world: WorldFrame | None) -> dict | None:
    """The `world` block; None for the default frame (the marker map's)."""
    if world is None:
        return None
    out: dict = {"frame": world.frame}
    if world.frame in ("reference_camera", "target"):
        out["reference_camera"] = world.reference_camera
        if world.frame == "target":
            out["reference_frame"] = int(world.reference_frame)
        out["description"] = world.description
        return out
    out["description"] = world.description
    out["up"] = world.up
    if world.face is not None:  # static object: the ground face
        out["ground_face"] = world.face.name
        out["ground_markers"] = world.face.marker_ids
        out["decision"] = world.face.decision
        out["yaw_rule"] = world.yaw_rule
        out["world_from_map"] = world.world_from_map.tolist()
        return out
    out["origin"] = world.origin
    out["reference_camera"] = world.reference_camera
    out["yaw_rule"] = world.yaw_rule
    out["solve_frame"] = world.solve_frame
    out["world_from_solve"] = world.world_from_solve.tolist()
    if world.reference_frame is not None:
        out["reference_frame"] = int(world.reference_frame)
    return out


def camera_ground_json(entry: CameraGround, moving: bool) -> dict:
    """One camera of ground.cameras: attitude, height sigma, its floor fit."""
    out: dict = {"solved": entry.solved}
    if entry.attitude is not None:
        out.update(entry.attitude)
    if entry.sigma_height_mm is not None:
        out["sigma_height_mm"] = entry.sigma_height_mm
    if entry.sigma_tilt_deg is not None:
        out["sigma_tilt_deg"] = entry.sigma_tilt_deg
    if entry.floor_fit is None:
        out["floor"] = {"used": False, "reason": entry.floor_reason}
        return out
    floor = {"used": True, **entry.floor_fit.to_json()}
    if entry.floor_angle_deg is not None:
        floor["angle_to_floor_deg" if moving else "angle_to_ground_deg"] = entry.floor_angle_deg
        floor["height_diff_mm"] = entry.floor_height_diff_mm
    out["floor"] = floor
    return out


def ground_json(ground: GroundReport) -> dict:
    """The `ground` block."""
    if ground.cameras is None:
        return {"aligned": False, "reason": ground.reason}
    cams = {n: camera_ground_json(c, ground.moving) for n, c in ground.cameras.items()}
    if not ground.moving:
        face = ground.face
        return {
            "aligned": True,
            "face": face.name,
            "markers": face.marker_ids,
            "decision": face.decision,
            "heuristic_score": face.score,
            "floor_factors": ground.floor_factors,
            "cameras": cams,
        }
    out: dict = {"aligned": ground.aligned, "mode": "moving target: floor plane variable"}
    if ground.reason:
        out["reason"] = ground.reason
    out["floor_factors"] = ground.floor_factors
    if ground.floor_sigma_tilt_deg is not None:
        out["floor_sigma_tilt_deg"] = ground.floor_sigma_tilt_deg
        out["floor_sigma_offset_mm"] = ground.floor_sigma_offset_mm
    out["cameras"] = cams
    return out


def run_blocks(
    world: WorldFrame | None,
    ground: GroundReport | None = None,
    moving: MovingReport | None = None,
    folds: FoldValidation | None = None,
) -> tuple[dict | None, dict]:
    """(the `world` block or None, the other top-level blocks: moving_target, validate,
    ground) of a run (pipeline.RunResult.blocks)."""
    extra: dict = {}
    if moving is not None:
        extra["moving_target"] = moving_json(moving)
    if folds is not None:
        extra["validate"] = folds_json(folds)
    if ground is not None:
        extra["ground"] = ground_json(ground)
    return world_json(world), extra
