#!/usr/bin/env python3
"""Refined against considered intrinsics on a moving board (graph.refine_intrinsics=on / off /
auto, docs/accuracy.md "Intrinsics refined on a moving target"): a 4-camera ring (sim/moving.py
ring_rig) sees the grid board in 60 frames; cam1 states fx, fy 1 % too large, every camera a
sigma of 1 % / 1 px. Per seed and mode: cam1's treatment, its translation error and sigma, and
(refined) its focal error, posterior sigma and z.

    python3 -m uv run python scripts/eval_moving_intrinsics.py --seeds 3
"""

from __future__ import annotations

import argparse
import dataclasses

import numpy as np

from extcal_graph.camera import IntrinsicsSigma
from extcal_graph.geometry import pose_error
from extcal_graph.graph.build import GraphConfig
from extcal_graph.graph.moving import MovingConfig, calibrate_moving
from extcal_graph.sim.moving import grid_board_map, ring_rig, simulate_moving_target


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--focal-factor", type=float, default=1.01)
    a = ap.parse_args()
    board = grid_board_map()
    print("| seed | mode | treatment | trans error mm | norm of sigma_trans mm | fx error % "
          "| fx sigma % | z |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|")
    for seed in range(a.seeds):
        obs, truth = simulate_moving_target(board, ring_rig(4, seed), 60, seed)
        true_fx = obs[1].intrinsics.fx
        for o in obs:
            if o.name == "cam1":
                f = a.focal_factor
                o.intrinsics = dataclasses.replace(o.intrinsics, fx=o.intrinsics.fx * f,
                                                   fy=o.intrinsics.fy * f)  # fmt: skip
            i = o.intrinsics
            o.intrinsics_sigma = IntrinsicsSigma(0.01 * i.fx, 0.01 * i.fy, 1.0, 1.0, "sim")
        for mode in ("on", "off", "auto"):
            cfg = MovingConfig(graph=GraphConfig(refine_intrinsics=mode))
            c = calibrate_moving(obs, board, cfg)[0].cameras[1]
            info = c.intrinsics
            _, trans = pose_error(c.world_from_cam, truth.world_from_cam["cam1"])
            row = [str(seed), mode, info.treatment, f"{trans * 1e3:.2f}",
                   f"{np.linalg.norm(c.marginal.sigma_trans_mm):.2f}"]  # fmt: skip
            if info.posterior is not None:
                err = info.posterior.fx - true_fx
                s = info.posterior_sigma_px[0]
                row += [
                    f"{100 * err / true_fx:+.3f}",
                    f"{100 * s / true_fx:.3f}",
                    f"{err / s:+.2f}",
                ]
            else:
                row += ["-", "-", "-"]
            print("| " + " | ".join(row) + " |", flush=True)


if __name__ == "__main__":
    main()
