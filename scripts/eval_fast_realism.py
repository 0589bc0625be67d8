#!/usr/bin/env python3
"""Sigma honesty of the static graph on the fast simulator, preset by preset (docs/accuracy.md,
"The realistic simulator"): per case, N rigs of 4 cameras, 10 frames, calibrated; RMS of the
normalised errors per world axis, 3-sigma coverage of the camera-axes, NEES (mean of the 6-dof
squared normalised error), the error and the reported sigma.

Cases: ideal (exact intrinsics and map, the default ObservationNoise), ideal+REAL_NOISE (the
real detector's levels only), tags (REAL's tag placement, REAL_NOISE), intrinsics (REAL's
intrinsics, REAL_NOISE), real (the whole REAL preset with REAL_NOISE). The observations state
the sigma the preset drew the intrinsics with (sim.realism.stated_intrinsics_sigma), so the
graph considers it (consider.intrinsics=considered, the default); `--map considered` adds the
tag placement consider at the preset's level (the map as sim.realism.stated_marker_map states
it). `--target board`: a moving 3 x 4 grid board (simulate_moving_target, --frames views, a
4-camera ring, REAL's intrinsics) through calibrate_moving; the reference camera (the world)
is left out. "sigma / RMS error": per world axis, RMS of the reported sigma over RMS of the
error (the issue's "reported sigma never more than 3x the RMS error": the largest of the 6).

    uv run python scripts/eval_fast_realism.py ideal ideal+REAL_NOISE tags intrinsics real
    uv run python scripts/eval_fast_realism.py --seeds 50 real
    uv run python scripts/eval_fast_realism.py --seeds 50 --target board real
    uv run python scripts/eval_fast_realism.py --seeds 50 --target board --refine-intrinsics on real
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from extcal_graph.geometry import pose_error
from extcal_graph.graph.build import GraphConfig
from extcal_graph.graph.calibrate import CalibrationConfig, calibrate_observations
from extcal_graph.graph.consider import ConsiderConfig
from extcal_graph.graph.moving import MovingConfig, calibrate_moving
from extcal_graph.markers import box_marker_map
from extcal_graph.sim.moving import grid_board_map, ring_rig, simulate_moving_target
from extcal_graph.sim.observations import REAL_NOISE, ObservationNoise, simulate_observations
from extcal_graph.sim.realism import IDEAL, REAL, stated_marker_map
from extcal_graph.sim.rig import default_rig

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from honesty_bands import normalised_errors, rms_band  # noqa: E402

CASES = {
    "ideal": (IDEAL, ObservationNoise()),
    "ideal+REAL_NOISE": (IDEAL, REAL_NOISE),
    "tags": (replace(REAL, focal_sigma_rel=0.0, principal_sigma_px=0.0), REAL_NOISE),
    "intrinsics": (replace(REAL, tag_sigma_trans_mm=0.0, tag_sigma_rot_deg=0.0), REAL_NOISE),
    "real": (REAL, REAL_NOISE),
}


def _box_run(seed: int, realism, noise, consider: ConsiderConfig):
    """(result cameras, truth lookup) of one static box rig."""
    mm = box_marker_map()
    rig = default_rig(mm, 4, seed)
    obs = simulate_observations(mm, rig, 10, noise, seed, realism)
    res = calibrate_observations(
        obs, stated_marker_map(mm, realism), CalibrationConfig(consider=consider)
    )
    return res.cameras, lambda n: rig.camera(n).world_from_cam


def _board_run(seed: int, realism, frames: int, consider: ConsiderConfig, refine: str):
    """(result cameras but the reference, truth lookup) of one moving board rig."""
    board = grid_board_map()
    obs, truth = simulate_moving_target(board, ring_rig(4, seed), frames, seed, realism=realism)
    cfg = MovingConfig(consider=consider, graph=GraphConfig(refine_intrinsics=refine))
    res, _ = calibrate_moving(obs, board, cfg)
    cams = [c for c in res.cameras if c.name != truth.reference_camera]
    return cams, lambda n: truth.world_from_cam[n]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--seeds", type=int, default=30)
    ap.add_argument("--target", choices=("box", "board"), default="box")
    ap.add_argument("--frames", type=int, default=40, help="board views per camera")
    ap.add_argument("--map", choices=("fixed", "considered"), default="fixed")
    ap.add_argument(
        "--refine-intrinsics",
        choices=("auto", "on", "off"),
        default="auto",
        help="graph.refine_intrinsics of the board's graph (auto: considered)",
    )
    ap.add_argument("cases", nargs="+", choices=list(CASES))
    args = ap.parse_args(argv)
    consider = ConsiderConfig(map=args.map)
    print("| case | cameras | RMS(z) trans x y z | RMS(z) rot x y z | 3-sigma coverage | NEES "
          "| sigma / RMS error, max of 6 | error median / p95 mm | rot median deg "
          "| sigma_t median mm |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|---|---|")
    for name in args.cases:
        realism, noise = CASES[name]
        zt, zr, et, er, st = [], [], [], [], []
        sig, err = [], []
        t0 = time.process_time()
        for seed in range(args.seeds):
            if args.target == "box":
                cams, true_pose = _box_run(seed, realism, noise, consider)
            else:
                cams, true_pose = _board_run(
                    seed, realism, args.frames, consider, args.refine_intrinsics
                )
            t, r = normalised_errors(cams, true_pose)
            zt.append(t)
            zr.append(r)
            for c in cams:
                rot, trans = pose_error(c.world_from_cam, true_pose(c.name))
                er.append(rot)
                et.append(trans * 1e3)
                st.append(float(np.max(c.marginal.sigma_trans_mm)))
                sig.append(np.r_[c.marginal.sigma_trans_mm, c.marginal.sigma_rot_deg])
        zt, zr = np.concatenate(zt), np.concatenate(zr)
        z = np.hstack([zt, zr])
        sig = np.asarray(sig)
        err = z * sig  # signed error per world axis (mm, deg)
        ratio = np.sqrt((sig**2).mean(0)) / np.sqrt((err**2).mean(0))
        lo, hi = rms_band(len(z))
        print(
            f"| {name} | {len(z)} | {' / '.join(f'{v:.2f}' for v in np.sqrt((zt**2).mean(0)))} "
            f"| {' / '.join(f'{v:.2f}' for v in np.sqrt((zr**2).mean(0)))} "
            f"| {np.mean(np.abs(z) <= 3):.1%} | {np.mean(np.sum(z**2, axis=1)):.2f} "
            f"| {ratio.max():.2f} | {np.median(et):.2f} / {np.percentile(et, 95):.2f} "
            f"| {np.median(er):.4f} | {np.median(st):.2f} |",
            flush=True,
        )
        print(f"  (band of RMS(z) at {len(z)} cameras: {lo:.2f}-{hi:.2f}; "
              f"{time.process_time() - t0:.0f} s CPU)", file=sys.stderr)  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
