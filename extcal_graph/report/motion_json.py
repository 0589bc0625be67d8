"""The JSON `moving_target.time_offsets` block of target.motion (docs/moving-target.md, "Time
offsets and target motion")."""

from __future__ import annotations

from extcal_graph.graph.motion import CameraTimeOffset, MotionChoice


def motion_model_json(choice: MotionChoice) -> dict:
    """The `moving_target.motion_model` block: the model the graph used and why."""
    out: dict = {"requested": choice.requested, "model": choice.model, "reason": choice.reason}
    if choice.smooth_ratio is not None:
        out["smooth_ratio"] = round(choice.smooth_ratio, 4)
        out["triples"] = choice.triples
    return out


def time_offsets_json(offsets: list[CameraTimeOffset]) -> dict:
    """Per camera its clock offset in ms (exposure = recorded time + offset) with its marginal
    sigma (null: not available), relative to the reference camera's clock (held at 0)."""
    return {
        o.camera: {
            "offset_ms": round(o.offset_ms, 4),
            "sigma_ms": None if o.sigma_ms is None else round(o.sigma_ms, 4),
            "views_interpolated": o.views_interpolated,
            "reference": o.reference,
        }
        for o in offsets
    }
