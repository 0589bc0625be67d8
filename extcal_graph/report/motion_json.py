"""The JSON `moving_target.time_offsets` block of target.motion (docs/moving-target.md, "Time
offsets and target motion")."""

from __future__ import annotations

from extcal_graph.graph.motion import CameraTimeOffset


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
