#!/usr/bin/env python3
"""The moving-target graph's two corner models (target.corner_model=edges | corners) on simulated
hand-held boards (docs/moving-target.md): translation RMS error of the non-reference cameras and
the honesty of their sigmas, with independent corner noise and with the edge-line noise our
detector and AprilTag show (sim.observations.corner_errors).

    uv run python scripts/eval_moving_corner_models.py --seeds 8
"""

from __future__ import annotations

import argparse

import numpy as np

from extcal_graph.graph.moving import MovingConfig, calibrate_moving
from extcal_graph.graph.noise import NoiseConfig
from extcal_graph.sim.moving import grid_board_map, ring_rig, simulate_moving_target
from extcal_graph.sim.observations import ObservationNoise, corner_errors


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--seeds", type=int, default=8)
    ap.add_argument("--cameras", type=int, default=5)
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--sigma-px", type=float, default=0.15)
    args = ap.parse_args()
    board = grid_board_map()
    for noise in ("independent", "edge lines"):
        err = {"corners": [], "edges": []}
        ratio = {"corners": [], "edges": []}
        for seed in range(args.seeds):
            iid = args.sigma_px if noise == "independent" else 0.0
            obs, truth = simulate_moving_target(
                board, ring_rig(args.cameras, seed), args.frames, seed, iid
            )
            if noise == "edge lines":
                rng = np.random.default_rng(100 + seed)
                for o in obs:
                    for f in o.frames:
                        for i in range(len(f.ids)):
                            f.corners_px[i] = f.corners_px[i] + corner_errors(
                                rng, f.corners_px[i], args.sigma_px, ObservationNoise()
                            )
            for model in err:
                res, _ = calibrate_moving(
                    obs, board, MovingConfig(noise=NoiseConfig(corner_model=model))
                )
                for c in res.cameras[1:]:
                    e = (c.world_from_cam[:3, 3] - truth.world_from_cam[c.name][:3, 3]) * 1e3
                    err[model].append(float(np.linalg.norm(e)))
                    ratio[model].append(e / c.marginal.sigma_trans_mm)
        for model in err:
            r = np.array(ratio[model])
            rms_ratio = np.sqrt(np.mean(r**2, axis=0))
            print(
                f"{noise:12s} {model:8s} RMS {np.sqrt(np.mean(np.square(err[model]))):.3f} mm, "
                f"RMS(error / sigma) per axis {np.round(rms_ratio, 2).tolist()}, "
                f"within 3 sigma {np.mean(np.abs(r) < 3):.3f}"
            )


if __name__ == "__main__":
    main()
