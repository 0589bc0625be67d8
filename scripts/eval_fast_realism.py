#!/usr/bin/env python3
"""Sigma honesty of the static graph on the fast simulator, preset by preset (docs/accuracy.md,
"The realistic simulator"): per case, N rigs of 4 cameras, 10 frames, calibrated; RMS of the
normalised errors per world axis, 3-sigma coverage of the camera-axes, NEES (mean of the 6-dof
squared normalised error), the error and the reported sigma.

Cases: ideal (exact intrinsics and map, the default ObservationNoise), ideal+REAL_NOISE (the
real detector's levels only), tags (REAL's tag placement, REAL_NOISE), intrinsics (REAL's
intrinsics, REAL_NOISE), real (the whole REAL preset with REAL_NOISE).

    uv run python scripts/eval_fast_realism.py ideal ideal+REAL_NOISE tags intrinsics real
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from extcal_graph.geometry import pose_error
from extcal_graph.graph.calibrate import CalibrationConfig, calibrate_observations
from extcal_graph.markers import box_marker_map
from extcal_graph.sim.observations import REAL_NOISE, ObservationNoise, simulate_observations
from extcal_graph.sim.realism import IDEAL, REAL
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


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--seeds", type=int, default=30)
    ap.add_argument("cases", nargs="+", choices=list(CASES))
    args = ap.parse_args(argv)
    mm = box_marker_map()
    print("| case | cameras | RMS(z) trans x y z | RMS(z) rot x y z | 3-sigma coverage | NEES "
          "| error median / p95 mm | rot median deg | sigma_t max, median mm |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|---|")
    for name in args.cases:
        realism, noise = CASES[name]
        zt, zr, et, er, st = [], [], [], [], []
        t0 = time.process_time()
        for seed in range(args.seeds):
            rig = default_rig(mm, 4, seed)
            obs = simulate_observations(mm, rig, 10, noise, seed, realism)
            res = calibrate_observations(obs, mm, CalibrationConfig())
            t, r = normalised_errors(res.cameras, lambda n, rig=rig: rig.camera(n).world_from_cam)
            zt.append(t)
            zr.append(r)
            for c in res.cameras:
                rot, trans = pose_error(c.world_from_cam, rig.camera(c.name).world_from_cam)
                er.append(rot)
                et.append(trans * 1e3)
                st.append(float(np.max(c.marginal.sigma_trans_mm)))
        zt, zr = np.concatenate(zt), np.concatenate(zr)
        z = np.hstack([zt, zr])
        lo, hi = rms_band(len(z))
        print(
            f"| {name} | {len(z)} | {' / '.join(f'{v:.2f}' for v in np.sqrt((zt**2).mean(0)))} "
            f"| {' / '.join(f'{v:.2f}' for v in np.sqrt((zr**2).mean(0)))} "
            f"| {np.mean(np.abs(z) <= 3):.1%} | {np.mean(np.sum(z**2, axis=1)):.2f} "
            f"| {np.median(et):.2f} / {np.percentile(et, 95):.2f} | {np.median(er):.4f} "
            f"| {np.median(st):.2f} |",
            flush=True,
        )
        print(f"  (band of RMS(z) at {len(z)} cameras: {lo:.2f}-{hi:.2f}; "
              f"{time.process_time() - t0:.0f} s CPU)", file=sys.stderr)  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
