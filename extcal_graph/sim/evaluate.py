"""Evaluate the whole pipeline against simulator truth: per-camera errors, normalised errors
(error / reported sigma), coverage. Used by scripts/eval_accuracy.py and the accuracy tests."""

from __future__ import annotations

import numpy as np

from extcal_graph.geometry import pose_error
from extcal_graph.markers import box_marker_map
from extcal_graph.pipeline import PipelineConfig, calibrate_from_observations, observe
from extcal_graph.sim import SimConfig, default_rig, simulate_session, spare_print_distractor
from extcal_graph.sim.faults import inject_outlier_corners


def run_seed(
    seed: int, frames: int, faults: bool, cfg: PipelineConfig, n_cameras: int = 4
) -> list[dict]:
    """Render the default rig for `seed`, calibrate, compare with the truth (one row per camera)."""
    mm = box_marker_map()
    rig = default_rig(mm, n_cameras, seed)
    distractors = (spare_print_distractor(mm, rig, seed=seed),) if faults else ()
    sess = simulate_session(mm, rig, SimConfig(n_frames=frames, seed=seed, distractors=distractors))
    obs = observe(sess.streams, cfg)
    if faults:
        inject_outlier_corners(obs, 0.15, seed)
    result, gates = calibrate_from_observations(obs, mm, cfg)
    rows = []
    for c in result.cameras:
        T = sess.truth.world_from_cam[c.name]
        row = {
            "seed": seed,
            "camera": c.name,
            "passed": gates[c.name].passed,
            "reasons": gates[c.name].failed,
        }
        if c.world_from_cam is not None and c.marginal is not None:
            rot_deg, trans_m = pose_error(c.world_from_cam, T)
            d_mm = (c.world_from_cam[:3, 3] - T[:3, 3]) * 1e3
            dR = T[:3, :3] @ c.world_from_cam[:3, :3].T  # world-frame rotation error
            rv = np.degrees(
                np.array([dR[2, 1] - dR[1, 2], dR[0, 2] - dR[2, 0], dR[1, 0] - dR[0, 1]]) / 2
            )
            row.update(
                rot_err_deg=rot_deg,
                trans_err_mm=trans_m * 1e3,
                trans_err_axes_mm=d_mm.tolist(),
                rot_err_axes_deg=rv.tolist(),
                sigma_trans_mm=c.marginal.sigma_trans_mm.tolist(),
                sigma_rot_deg=c.marginal.sigma_rot_deg.tolist(),
                reprojection_rmse_px=c.reprojection_rmse_px,
                tags_rejected=c.n_tags_rejected,
                corners_rejected=c.n_corners_rejected,
            )
        rows.append(row)
    return rows


def summarise(rows: list[dict]) -> dict:
    ok = [r for r in rows if "trans_err_mm" in r]
    t = np.array([r["trans_err_mm"] for r in ok])
    rdeg = np.array([r["rot_err_deg"] for r in ok])
    nt = np.array([np.array(r["trans_err_axes_mm"]) / r["sigma_trans_mm"] for r in ok])
    nr = np.array([np.array(r["rot_err_axes_deg"]) / r["sigma_rot_deg"] for r in ok])
    et = np.array([r["trans_err_axes_mm"] for r in ok])
    st = np.array([r["sigma_trans_mm"] for r in ok])
    er = np.array([r["rot_err_axes_deg"] for r in ok])
    sr = np.array([r["sigma_rot_deg"] for r in ok])
    return {
        "cameras": len(rows),
        "solved": len(ok),
        "passed": int(sum(r["passed"] for r in rows)),
        "trans_err_mm": {
            "median": float(np.median(t)),
            "p95": float(np.percentile(t, 95)),
            "max": float(t.max()),
        },
        "rot_err_deg": {
            "median": float(np.median(rdeg)),
            "p95": float(np.percentile(rdeg, 95)),
            "max": float(rdeg.max()),
        },
        "coverage_3sigma_trans_axes": float(np.mean(np.abs(nt) < 3)),
        "coverage_3sigma_rot_axes": float(np.mean(np.abs(nr) < 3)),
        "rms_normalised_trans_axes": np.sqrt(np.mean(nt**2, axis=0)).tolist(),
        "rms_normalised_rot_axes": np.sqrt(np.mean(nr**2, axis=0)).tolist(),
        "sigma_over_rms_error_trans_axes": (
            np.sqrt(np.mean(st**2, 0)) / np.sqrt(np.mean(et**2, 0))
        ).tolist(),
        "sigma_over_rms_error_rot_axes": (
            np.sqrt(np.mean(sr**2, 0)) / np.sqrt(np.mean(er**2, 0))
        ).tolist(),
    }
