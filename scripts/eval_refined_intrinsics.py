#!/usr/bin/env python3
"""Refined against considered intrinsics (graph.refine_intrinsics, docs/accuracy.md "The error
budget"): 4 cameras x 5 frames of the 600 mm box (fast simulator) per seed, every camera's
calibration drawn off the truth by the stated sigma (fx, fy 0.3 %, cx, cy 2 px; the sigma the
cameras state). Per mode: cameras refined, 3-sigma coverage of the world axes, RMS error / sigma,
RMS translation error, median sigma, and the refined focal lengths' error / posterior sigma.
--real: the `real` simulator preset instead (sim/realism.py: true intrinsics 0.2 % / 1 px off the
stated ones, which the cameras state, tags 0.5 mm / 0.1 deg off the map, REAL_NOISE corners),
10 frames; also the NEES (mean over cameras of the 6-axis squared normalised error).

    python3 -m uv run python scripts/eval_refined_intrinsics.py --seeds 15
    python3 -m uv run python scripts/eval_refined_intrinsics.py --seeds 30 --real
"""

from __future__ import annotations

import argparse
import dataclasses

import gtsam
import numpy as np

from extcal_graph.camera import IntrinsicsSigma
from extcal_graph.graph.build import GraphConfig
from extcal_graph.graph.calibrate import CalibrationConfig, calibrate_observations
from extcal_graph.markers import box_marker_map
from extcal_graph.sim.observations import REAL_NOISE, ObservationNoise, simulate_observations
from extcal_graph.sim.realism import REAL, true_intrinsics
from extcal_graph.sim.rig import default_rig

F_REL, C_PX = 0.003, 2.0  # as tests/test_consider.py
MAP = box_marker_map()


def run(seed: int, mode: str, real: bool = False):
    cfg = CalibrationConfig(graph=GraphConfig(refine_intrinsics=mode))
    rig = default_rig(MAP, 4, seed)
    if real:  # the preset draws the true intrinsics and states their sigma
        obs = simulate_observations(MAP, rig, 10, REAL_NOISE, seed, REAL)
        return rig, calibrate_observations(obs, MAP, cfg)
    obs = simulate_observations(MAP, rig, 5, ObservationNoise(), seed)
    rng = np.random.default_rng(500 + seed)
    for ci, o in enumerate(obs):
        i = o.intrinsics
        sig = IntrinsicsSigma(F_REL * i.fx, F_REL * i.fy, C_PX, C_PX, "eval")
        d = rng.normal(0, 1, 4) * [sig.fx_px, sig.fy_px, C_PX, C_PX]
        wrong = dataclasses.replace(i, fx=i.fx + d[0], fy=i.fy + d[1], cx=i.cx + d[2],
                                    cy=i.cy + d[3])  # fmt: skip
        obs[ci] = dataclasses.replace(o, intrinsics=wrong, intrinsics_sigma=sig)
    return rig, calibrate_observations(obs, MAP, cfg)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--seeds", type=int, default=15)
    ap.add_argument("--real", action="store_true", help="the real simulator preset")
    args = ap.parse_args()
    for mode in ("off", "auto", "on"):
        z, err, sig, fz, treatment = [], [], [], [], []
        for seed in range(args.seeds):
            rig, res = run(seed, mode, args.real)
            for ci, c in enumerate(res.cameras):
                truth = rig.camera(c.name)
                T = c.world_from_cam
                dR = T[:3, :3] @ truth.world_from_cam[:3, :3].T
                rot = np.degrees(gtsam.Rot3(dR).ypr()[::-1])
                trans = 1e3 * (T[:3, 3] - truth.world_from_cam[:3, 3])
                m = c.marginal
                z.append(np.r_[rot / m.sigma_rot_deg, trans / m.sigma_trans_mm])
                err.append(np.linalg.norm(trans))
                sig.append(np.median(m.sigma_trans_mm))
                treatment.append(c.intrinsics.treatment)
                i = c.intrinsics
                if i.posterior is not None:
                    true_fx = true_intrinsics(truth.intrinsics, REAL, seed, ci).fx if args.real \
                        else truth.intrinsics.fx  # fmt: skip
                    fz.append((i.posterior.fx - true_fx) / i.posterior_sigma_px[0])
        z = np.abs(np.array(z))
        line = (
            f"{mode}: refined {treatment.count('refined')}/{len(treatment)}; 3-sigma coverage "
            f"{np.mean(z <= 3):.3f}; RMS z rot {np.sqrt(np.mean(z[:, :3] ** 2)):.2f} trans "
            f"{np.sqrt(np.mean(z[:, 3:] ** 2)):.2f}; RMS |trans err| "
            f"{np.sqrt(np.mean(np.square(err))):.2f} mm; median sigma_trans {np.median(sig):.2f} mm"
            f"; NEES {np.mean(np.sum(z**2, axis=1)):.2f}"
        )
        if fz:
            line += (
                f"; refined fx error/sigma RMS {np.sqrt(np.mean(np.square(fz))):.2f}, max "
                f"{np.max(np.abs(fz)):.2f}"
            )
        print(line, flush=True)


if __name__ == "__main__":
    main()
