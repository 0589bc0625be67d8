#!/usr/bin/env python3
"""Accuracy and sigma honesty of the full pipeline on the rendered simulator, over many seeds.

For each seed: render the default rig (4 ZED 2i cameras at 1080p, 2-3 m from a 600 mm box),
detect, calibrate; optionally with 15 % outlier corners and a spare print of a tag (duplicate id)
on the floor. Prints per-camera errors against the truth, normalised errors (error / reported
sigma) and the summary figures used in docs/accuracy.md.

    python3 -m uv run python scripts/eval_accuracy.py --seeds 50 --frames 5
    python3 -m uv run python scripts/eval_accuracy.py --seeds 20 --frames 5 --faults
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from extcal_graph.geometry import pose_error
from extcal_graph.markers import box_marker_map
from extcal_graph.pipeline import PipelineConfig, calibrate_from_observations, observe
from extcal_graph.sim import SimConfig, default_rig, simulate_session, spare_print_distractor
from extcal_graph.sim.faults import inject_outlier_corners


def run_seed(seed: int, frames: int, faults: bool, cfg: PipelineConfig) -> list[dict]:
    mm = box_marker_map()
    rig = default_rig(mm, 4, seed)
    distractors = (spare_print_distractor(mm, rig, seed=seed),) if faults else ()
    sess = simulate_session(mm, rig, SimConfig(n_frames=frames, seed=seed, distractors=distractors))
    obs = observe(sess.streams, cfg)
    if faults:
        inject_outlier_corners(obs, 0.15, seed)
    result, gates = calibrate_from_observations(obs, mm, cfg)
    rows = []
    for c in result.cameras:
        T = sess.truth.world_from_cam[c.name]
        row = {"seed": seed, "camera": c.name, "passed": gates[c.name].passed,
               "reasons": gates[c.name].failed}  # fmt: skip
        if c.world_from_cam is not None and c.marginal is not None:
            rot_deg, trans_m = pose_error(c.world_from_cam, T)
            d_mm = (c.world_from_cam[:3, 3] - T[:3, 3]) * 1e3
            dR = T[:3, :3] @ c.world_from_cam[:3, :3].T  # world-frame rotation error
            rv = np.degrees(np.array([dR[2, 1] - dR[1, 2], dR[0, 2] - dR[2, 0],
                                      dR[1, 0] - dR[0, 1]]) / 2)  # fmt: skip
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
        "trans_err_mm": {"median": float(np.median(t)), "p95": float(np.percentile(t, 95)),
                         "max": float(t.max())},  # fmt: skip
        "rot_err_deg": {"median": float(np.median(rdeg)), "p95": float(np.percentile(rdeg, 95)),
                        "max": float(rdeg.max())},  # fmt: skip
        "coverage_3sigma_trans_axes": float(np.mean(np.abs(nt) < 3)),
        "coverage_3sigma_rot_axes": float(np.mean(np.abs(nr) < 3)),
        "rms_normalised_trans_axes": np.sqrt(np.mean(nt**2, axis=0)).tolist(),
        "rms_normalised_rot_axes": np.sqrt(np.mean(nr**2, axis=0)).tolist(),
        "sigma_over_rms_error_trans_axes": (np.sqrt(np.mean(st**2, 0)) /
                                            np.sqrt(np.mean(et**2, 0))).tolist(),  # fmt: skip
        "sigma_over_rms_error_rot_axes": (np.sqrt(np.mean(sr**2, 0)) /
                                          np.sqrt(np.mean(er**2, 0))).tolist(),  # fmt: skip
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--frames", type=int, default=5)
    ap.add_argument("--faults", action="store_true", help="15 %% outlier corners + duplicate id")
    ap.add_argument("--json", help="write all rows and the summary here")
    args = ap.parse_args()
    cfg = PipelineConfig()
    rows = []
    t0 = time.perf_counter()
    for seed in range(args.first_seed, args.first_seed + args.seeds):
        rows += run_seed(seed, args.frames, args.faults, cfg)
        last = rows[-4:]
        print(f"seed {seed}: " + ", ".join(
            f"{r['camera']} {r.get('trans_err_mm', float('nan')):.3f} mm "
            f"{r.get('rot_err_deg', float('nan')):.4f} deg" for r in last), flush=True)  # fmt: skip
    summary = summarise(rows)
    summary["wall_s"] = time.perf_counter() - t0
    summary["args"] = vars(args)
    print(json.dumps(summary, indent=2))
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"summary": summary, "rows": rows}, f, indent=2)


if __name__ == "__main__":
    main()
