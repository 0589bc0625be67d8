#!/usr/bin/env python3
"""How the focal length error falls with the number of board views (issue 15 item 2, a first
measure): a moving 3 x 4 grid board (simulate_moving_target, 1 m from ZED-like cameras on a
2.5 m ring, REAL's true intrinsics 0.2 % / 1 px off the stated ones, iid corner noise
--corner-px) and, per camera, OpenCV's calibrateCamera on its first N views that see >= 4 tags
(pinhole: fx, fy, cx, cy from the stated guess, distortion held at 0). Prints per N the RMS and
the largest relative focal error |fx - fx_true| / fx_true over cameras and seeds, and the RMS
principal point error. Not the graph: intrinsics are not variables of the graph yet (option (a)
of issue 15 item 1), so the pose error against board views is not measured here.

    uv run python scripts/eval_board_views.py --seeds 10 --views 5 10 20 40 80
"""

from __future__ import annotations

import argparse

import cv2
import numpy as np

from extcal_graph.sim.moving import grid_board_map, ring_rig, simulate_moving_target
from extcal_graph.sim.realism import REAL, true_intrinsics


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--views", type=int, nargs="+", default=[5, 10, 20, 40, 80])
    ap.add_argument("--corner-px", type=float, default=0.2)
    ap.add_argument("--frames", type=int, default=400)
    args = ap.parse_args(argv)
    board = grid_board_map()
    cbi = board.corners_by_id()
    err_f: dict[int, list[float]] = {n: [] for n in args.views}
    err_c: dict[int, list[float]] = {n: [] for n in args.views}
    for seed in range(args.seeds):
        rig = ring_rig(3, seed)
        obs, _ = simulate_moving_target(board, rig, args.frames, seed,
                                        corner_sigma_px=args.corner_px, realism=REAL)  # fmt: skip
        for ci, o in enumerate(obs):
            true = true_intrinsics(o.intrinsics, REAL, seed, ci)
            views = [f for f in o.frames if len(f.ids) >= 4]
            for n in args.views:
                if len(views) < n:
                    continue
                obj = [np.concatenate([cbi[int(i)] for i in f.ids]).astype(np.float32)
                       for f in views[:n]]  # fmt: skip
                img = [f.corners_px.reshape(-1, 2).astype(np.float32) for f in views[:n]]
                flags = (cv2.CALIB_USE_INTRINSIC_GUESS | cv2.CALIB_ZERO_TANGENT_DIST
                         | cv2.CALIB_FIX_K1 | cv2.CALIB_FIX_K2 | cv2.CALIB_FIX_K3)  # fmt: skip
                size = (o.intrinsics.width, o.intrinsics.height)
                _, K, _, _, _ = cv2.calibrateCamera(obj, img, size, o.intrinsics.K.copy(),
                                                    np.zeros(5), flags=flags)  # fmt: skip
                err_f[n].append(abs(K[0, 0] / true.fx - 1.0))
                err_c[n].append(float(np.hypot(K[0, 2] - true.cx, K[1, 2] - true.cy)))
    print("| board views per camera | cameras | focal error RMS | focal error max "
          "| principal point error RMS px |")  # fmt: skip
    print("|---|---|---|---|---|")
    for n in args.views:
        f, c = np.asarray(err_f[n]), np.asarray(err_c[n])
        if not len(f):
            print(f"| {n} | 0 | - | - | - |")
            continue
        print(f"| {n} | {len(f)} | {100 * np.sqrt(np.mean(f**2)):.3f} % | {100 * f.max():.3f} % "
              f"| {np.sqrt(np.mean(c**2)):.2f} |")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
