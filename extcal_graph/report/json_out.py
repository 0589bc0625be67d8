"""The result JSON (schema documented in docs/output-json.md; bump SCHEMA_VERSION on changes)."""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from extcal_graph import __version__
from extcal_graph.atomic import atomic_path
from extcal_graph.gates import GateResult
from extcal_graph.graph.ambiguity import PoseAmbiguity
from extcal_graph.graph.marginals import world_axis_sigmas
from extcal_graph.graph.result import CalibrationResult, CameraResult, DepthVerify
from extcal_graph.graph.solve import SolveReport

if TYPE_CHECKING:
    from extcal_graph.checks import DepthEffect, RunCheck, UnitCheck
    from extcal_graph.observations import CameraObservations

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


def depth_verify_json(v: DepthVerify) -> dict:
    """The seed's depth check at the projected map corners."""
    return {"rmse_m": v.rmse_m, "n_valid": v.n_valid}


def solve_json(solve: SolveReport) -> dict:
    """The `solver` block: the last solve's LM summary."""
    return {
        "iterations": solve.iterations,
        "initial_error": solve.initial_error,
        "final_error": solve.final_error,
        "termination": solve.termination,
        "wall_time_s": solve.wall_time_s,
        "final_lambda": solve.final_lambda,
    }


def depth_effect_json(e: DepthEffect) -> dict:
    """Our block: what the depth factors changed (extcal_graph/depth_effect.py)."""
    return {
        "changed_pose": e.changed_pose,
        "change_sigmas": _num(e.change_sigmas),
        "delta_rotation_deg": _num(e.delta_rotation_deg),
        "delta_translation_mm": _num(e.delta_translation_mm),
        "depth_verify_without_depth": depth_verify_json(e.verify_without_depth),
        "rmse_reduction_m": _num(e.rmse_reduction_m),
        "depth_samples": e.depth_samples,
        "sigma_rot_deg_without_depth": _num(e.sigma_rot_deg_without_depth),
        "sigma_trans_mm_without_depth": _num(e.sigma_trans_mm_without_depth),
        "reason": e.reason,
    }


def refine_depth_json(e: DepthEffect | None, solve: SolveReport | None) -> dict:
    """The seed's `refine_depth` keys (docs/legacy-cli.md maps them to `depth_effect`)."""
    run = {
        "iterations": solve.iterations if solve else 0,
        "termination": solve.termination if solve else None,
    }
    if e is None:
        none = dict.fromkeys(("delta_rotation_deg", "delta_translation_mm", "rmse_before",
                              "rmse_after", "rmse_reduction", "change_sigmas"))  # fmt: skip
        why = "not computed (target.moving: the moving graph is solved once)"
        return {"success": False, **run, **none, "effective_points": 0, "reason": why}
    return {
        "success": e.changed_pose is True,
        **run,
        "delta_rotation_deg": _num(e.delta_rotation_deg),
        "delta_translation_mm": _num(e.delta_translation_mm),
        "rmse_before": _num(e.verify_without_depth.rmse_m),
        "rmse_after": _num(e.verify_with_depth.rmse_m),
        "rmse_reduction": _num(e.rmse_reduction_m),
        "effective_points": e.depth_samples,
        "change_sigmas": _num(e.change_sigmas),
        "reason": e.reason,
    }


def unit_check_json(u: UnitCheck) -> dict:
    return {
        "status": u.status,
        "median_depth_m": _num(u.median_depth_m),
        "rmse_m": _num(u.rmse_m),
        "n_valid": u.n_valid,
        "rule": "healthy: rmse < 0.5 m; mismatch: rmse > 100 (depth likely in millimetres)",
        "reason": u.reason,
    }


@dataclass(frozen=True)
class DepthBlocks:
    """Optional per-camera depth blocks of the JSON. legacy_keys: also the seed's key names
    (`depth_verify.rmse` / `n_valid`, and `refine_depth` when depth was used)."""

    effects: dict[str, DepthEffect] = field(default_factory=dict)
    unit_checks: dict[str, UnitCheck] = field(default_factory=dict)
    depth_used: bool = False
    legacy_keys: bool = False


def _depth_verify_json(cam: CameraResult, blocks: DepthBlocks) -> dict:
    out: dict = {
        "before": depth_verify_json(cam.depth_verify_before),
        "after": depth_verify_json(cam.depth_verify_after),
    }
    if cam.name in blocks.unit_checks:
        out["unit_check"] = unit_check_json(blocks.unit_checks[cam.name])
    if blocks.legacy_keys:
        out["rmse"] = _num(cam.depth_verify_after.rmse_m)
        out["n_valid"] = cam.depth_verify_after.n_valid
    return out


def _ambiguity_json(amb: PoseAmbiguity | None) -> dict | None:
    """The planar-ambiguity evidence (graph/ambiguity.py): null for a camera not checked."""
    if amb is None:
        return None
    return {
        "planar": amb.planar,
        "n_planes": amb.n_planes,
        "planar_split_deg": _num(amb.planar_split_deg),
        "flip_rot_deg": _num(amb.flip_rot_deg),
        "flip_trans_mm": _num(amb.flip_trans_mm),
        "flip_rmse_px": _num(amb.flip_rmse_px),
        "flip_extra_chi2": {k: _num(v) for k, v in amb.delta_chi2.items()},
        "corners_only_sigma_rot_deg": _num(amb.corners_sigma_rot_deg),
        "corners_only_sigma_trans_mm": _num(amb.corners_sigma_trans_mm),
    }


def camera_json(
    cam: CameraResult,
    gate: GateResult,
    blocks: DepthBlocks | None = None,
    solve: SolveReport | None = None,
) -> dict:
    m = cam.marginal
    blocks = DepthBlocks() if blocks is None else blocks
    doc = {
        "serial": cam.serial,
        "world_from_cam": _num(cam.world_from_cam),
        "covariance": _num(m.covariance) if m else None,
        "covariance_order": "[rx ry rz tx ty tz], body frame, rad and m (GTSAM Pose3 tangent)",
        "sigma_rot_deg": _num(m.sigma_rot_deg) if m else None,
        "sigma_trans_mm": _num(m.sigma_trans_mm) if m else None,
        "reprojection_rmse_px": _num(cam.reprojection_rmse_px),
        "expected_rmse_px": _num(cam.expected_rmse_px),
        "residual_ratio": _num(
            cam.reprojection_rmse_px / cam.expected_rmse_px
            if cam.reprojection_rmse_px is not None and cam.expected_rmse_px
            else None
        ),
        "ambiguity": _ambiguity_json(cam.ambiguity),
        "depth_rmse_m": _num(cam.depth_rmse_m),
        "depth_outlier_fraction": _num(cam.depth_outlier_fraction),
        "depth_verify": _depth_verify_json(cam, blocks),
        "depth_scale": _num(cam.depth_scale),
        "depth_used": not cam.depth_status,
        "depth_status": cam.depth_status or "used",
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
    doc["error_budget"] = error_budget_json(cam)
    effect = blocks.effects.get(cam.name)
    if effect is not None:
        doc["depth_effect"] = depth_effect_json(effect)
    if blocks.legacy_keys and blocks.depth_used:
        doc["refine_depth"] = refine_depth_json(effect, solve)
    return doc


def error_budget_json(cam: CameraResult) -> dict:
    """What the covariance holds besides the measurement noise (graph/consider.py): the
    intrinsics' and the map's treatment and sigma, and the covariance without them (what two
    results sharing these intrinsics and map should be compared with, docs/compare.md)."""
    info = cam.consider
    if info is None:
        out = {"intrinsics": {"treatment": "fixed", "sigma_px": None},
               "map": {"treatment": "fixed"}, "covariance_without_consider": None}  # fmt: skip
        out["intrinsics"].update(intrinsics_check_json(cam))
        return out
    T = cam.world_from_cam
    out: dict = {
        "intrinsics": {
            "treatment": info.intrinsics_treatment,
            "sigma_px": info.intrinsics_sigma.to_json() if info.intrinsics_sigma else None,
        },
        "map": {"treatment": info.map_treatment},
    }
    out["intrinsics"].update(intrinsics_check_json(cam))
    if info.map_sigma is not None:
        out["map"].update(
            tag_sigma_mm=info.map_sigma.tag_sigma_mm,
            tag_sigma_deg=info.map_sigma.tag_sigma_deg,
            origin=info.map_sigma.origin,
        )
    out["covariance_without_consider"] = _num(info.covariance_without)
    if info.covariance_without is not None and T is not None:
        r, t = world_axis_sigmas(T, info.covariance_without)
        out["sigma_rot_deg_without_consider"] = _num(r)
        out["sigma_trans_mm_without_consider"] = _num(t)
    # per considered parameter the one-sigma shift of this camera's pose (compare.py: two
    # results sharing the parameter differ by the difference of their shifts)
    out["shifts"] = {n: _num(v) for n, v in sorted(info.shifts.items())}
    for label, part in (("intrinsics", info.covariance_intrinsics), ("map", info.covariance_map)):
        if part is not None and T is not None:
            r, t = world_axis_sigmas(T, part)
            out[label]["sigma_rot_deg_part"] = _num(r)
            out[label]["sigma_trans_mm_part"] = _num(t)
    return out


def _four(values) -> dict | None:
    if values is None:
        return None
    return {k: float(v) for k, v in zip(("fx", "fy", "cx", "cy"), values, strict=True)}


def intrinsics_check_json(cam: CameraResult) -> dict:
    """graph/intrinsics.py: the refined posterior and its sigma (refined cameras), the data's own
    free fit and how many sigmas it is from the stated intrinsics (the gates' check)."""
    intr = cam.intrinsics
    if intr is None:
        return {}
    out: dict = {"treatment": intr.treatment, "why": intr.why}
    if intr.posterior is not None:
        p = intr.posterior
        out["posterior"] = _four((p.fx, p.fy, p.cx, p.cy))
        out["posterior_sigma_px"] = _four(intr.posterior_sigma_px)
    if intr.data is not None:
        d = intr.data
        out["data"] = _four((d.fx, d.fy, d.cx, d.cy))
        out["data_sigma_px"] = _four(intr.data_sigma_px)
        out["focal_disagreement_pct"] = 100 * float(intr.focal_disagreement_rel)
        out["focal_sigmas"] = _num(intr.focal_sigmas)
        out["disagreement_sigmas"] = _num(intr.disagreement_sigmas)
    return out


def result_json(
    calibration: CalibrationResult,
    gates: dict[str, GateResult],
    inputs: dict,
    world: dict | None = None,
    extra: dict | None = None,
    depth_blocks: DepthBlocks | None = None,
    checks: list[RunCheck] | None = None,
    observations: Sequence[CameraObservations] = (),
) -> dict:
    """The result document (docs/output-json.md); observations: the cameras' own (their
    detector's tone model goes into each camera's `detector`)."""
    tone = {o.name: o for o in observations}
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
        "cameras": {
            c.name: camera_json(c, gates[c.name], depth_blocks, calibration.solve)
            for c in calibration.cameras
        },
        "solver": solve_json(calibration.solve) if calibration.solve else None,
        "noise": _num(calibration.noise)
        if isinstance(calibration.noise, list)
        else calibration.noise,
        "graph": calibration.graph_size,
        "timings_s": calibration.timings_s,
        "inputs": inputs,
    }
    for name, cam_doc in doc["cameras"].items():
        o = tone.get(name)
        if o is not None and (o.edge_gamma is not None or o.edge_offset_px is not None):
            cam_doc["detector"] = {"edge_gamma": o.edge_gamma, "edge_offset_px": o.edge_offset_px}
    if checks is not None:
        doc["checks"] = [checks_json(c) for c in checks]
    if extra:
        doc.update(extra)
    return doc


def checks_json(c: RunCheck) -> dict:
    """One finding of extcal_graph/checks.py (docs/output-json.md, `checks`)."""
    values = {k: _num(v) for k, v in (c.values or {}).items()}
    return {"kind": c.kind, "cameras": list(c.cameras), "fails_gate": c.fails_gate,
            "frame": c.frame, "message": c.message, "values": values}  # fmt: skip


def write_json_atomic(doc: dict, path: str | Path) -> Path:
    """Write to a temporary file in the same folder, then rename: never a half-written file."""
    path = Path(path)
    with atomic_path(path) as tmp, open(tmp, "w") as f:
        json.dump(doc, f, indent=2, allow_nan=False)
        f.write("\n")
    return path
