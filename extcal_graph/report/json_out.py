"""The result JSON (schema documented in docs/output-json.md; bump SCHEMA_VERSION on changes)."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from extcal_graph import __version__
from extcal_graph.atomic import atomic_path
from extcal_graph.gates import GateResult
from extcal_graph.graph.calibrate import CalibrationResult, CameraResult

SCHEMA = "extcal-graph/result"
SCHEMA_VERSION = 1


def _num(x: Any) -> Any:
    if x is None:
        return None
    if isinstance(x, np.ndarray):
        return [_num(v) for v in x.tolist()]
    if isinstance(x, list | tuple):
        return [_num(v) for v in x]
    if isinstance(x, float | np.floating):
        return float(x) if math.isfinite(float(x)) else None
    if isinstance(x, np.integer):
        return int(x)
    return x


def camera_json(cam: CameraResult, gate: GateResult) -> dict:
    m = cam.marginal
    return {
        "serial": cam.serial,
        "world_from_cam": _num(cam.world_from_cam),
        "covariance": _num(m.covariance) if m else None,
        "covariance_order": "[rx ry rz tx ty tz], body frame, rad and m (GTSAM Pose3 tangent)",
        "sigma_rot_deg": _num(m.sigma_rot_deg) if m else None,
        "sigma_trans_mm": _num(m.sigma_trans_mm) if m else None,
        "reprojection_rmse_px": _num(cam.reprojection_rmse_px),
        "depth_rmse_m": _num(cam.depth_rmse_m),
        "depth_outlier_fraction": _num(cam.depth_outlier_fraction),
        "depth_verify": {
            "before": cam.depth_verify_before.to_json(),
            "after": cam.depth_verify_after.to_json(),
        },
        "depth_scale": _num(cam.depth_scale),
        "counts": {
            "frames": cam.n_frames,
            "tags": cam.n_tags,
            "corners": cam.n_corners,
            "corners_distinct": cam.n_corners_distinct,
            "tags_rejected": cam.n_tags_rejected,
            "corners_rejected": cam.n_corners_rejected,
            "depth_samples": cam.n_depth_samples,
        },
        "initial_world_from_cam": _num(cam.init_world_from_cam),
        "gates": gate.to_json(),
    }


def result_json(
    calibration: CalibrationResult,
    gates: dict[str, GateResult],
    inputs: dict,
    world: dict | None = None,
    extra: dict | None = None,
) -> dict:
    doc = {
        "schema": SCHEMA,
        "schema_version": SCHEMA_VERSION,
        "extcal_graph_version": __version__,
        "world": world
        or {
            "frame": "marker_map",
            "description": "the marker map's object frame; metres; "
            "cameras x right, y down, z forward",
        },
        "all_passed": all(g.passed for g in gates.values()),
        "cameras": {c.name: camera_json(c, gates[c.name]) for c in calibration.cameras},
        "solver": calibration.solve.to_json() if calibration.solve else None,
        "noise": _num(calibration.noise)
        if isinstance(calibration.noise, list)
        else calibration.noise,
        "graph": calibration.graph_size,
        "timings_s": calibration.timings_s,
        "inputs": inputs,
    }
    if extra:
        doc.update(extra)
    return doc


def write_json_atomic(doc: dict, path: str | Path) -> Path:
    """Write to a temporary file in the same folder, then rename: never a half-written file."""
    path = Path(path)
    with atomic_path(path) as tmp, open(tmp, "w") as f:
        json.dump(doc, f, indent=2, allow_nan=False)
        f.write("\n")
    return path
