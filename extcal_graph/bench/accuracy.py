"""Accuracy and sigma honesty of the whole pipeline against simulator truth: per-camera rows
and their summary (docs/accuracy.md; scripts/eval_accuracy.py and tests/test_accuracy_sim.py)."""

from __future__ import annotations

import numpy as np

from extcal_graph.bench.harness import calibrate_and_compare, render_and_observe
from extcal_graph.markers import box_marker_map
from extcal_graph.pipeline import PipelineConfig
from extcal_graph.sim import default_rig, spare_print_distractor
from extcal_graph.sim.faults import inject_outlier_corners


def run_seed(
    seed: int,
    frames: int,
    faults: bool,
    cfg: PipelineConfig,
    n_cameras: int = 4,
    realism: str = "ideal",
) -> list[dict]:
    """Render the default rig for `seed`, calibrate, compare with the truth (one row per camera).

    faults: a spare print of a tag on the floor (duplicate id) and 15 % outlier corners;
    realism: the simulator preset (`ideal`: exact truth; `real`: sim/realism.py)."""
    mm = box_marker_map()
    rig = default_rig(mm, n_cameras, seed)
    distractors = (spare_print_distractor(mm, rig, seed=seed),) if faults else ()
    sess, obs = render_and_observe(mm, rig, frames, seed, cfg, distractors, realism=realism)
    if faults:
        inject_outlier_corners(obs, 0.15, seed)
    _, _, cams = calibrate_and_compare(obs, mm, sess.truth.world_from_cam, cfg)
    rows = []
    for cmp in cams:
        c, e = cmp.camera, cmp.errors
        row = {
            "seed": seed,
            "camera": c.name,
            "passed": cmp.gate.passed,
            "reasons": cmp.gate.failed,
        }
        if e is not None:
            row.update(
                rot_err_deg=e.rot_err_deg,
                trans_err_mm=e.trans_err_mm,
                trans_err_axes_mm=e.trans_err_axes_mm.tolist(),
                rot_err_axes_deg=e.rot_err_axes_deg.tolist(),
                sigma_trans_mm=c.marginal.sigma_trans_mm.tolist(),
                sigma_rot_deg=c.marginal.sigma_rot_deg.tolist(),
                reprojection_rmse_px=c.reprojection_rmse_px,
                tags_rejected=c.n_tags_rejected,
                corners_rejected=c.n_corners_rejected,
            )
        rows.append(row)
    return rows


def summarise(rows: list[dict]) -> dict:
    """Error quantiles, 3-sigma coverage and normalised errors over the solved cameras."""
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
