#!/usr/bin/env python3
"""Benchmark: the moving-target graph (per-view PnP, camera graph, solve, marginals) for C
cameras x F frames of a simulated hand-held board. Target (issue 9): 8 x 200 under 5 s, 2 cores.

    python3 -m uv run python scripts/bench_moving.py --cameras 8 --frames 200
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

from extcal_graph.graph.moving import MovingConfig, calibrate_moving
from extcal_graph.sim.moving import grid_board_map, ring_rig, simulate_moving_target


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--cameras", type=int, default=8)
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    board = grid_board_map()
    obs, _ = simulate_moving_target(
        board, ring_rig(args.cameras, args.seed), args.frames, args.seed
    )
    runs = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        res, rep = calibrate_moving(obs, board, MovingConfig())
        runs.append((time.perf_counter() - t0, res.timings_s))
    total, timings = min(runs, key=lambda r: r[0])
    print(
        json.dumps(
            {
                "cameras": args.cameras,
                "frames": args.frames,
                "graph": res.graph_size,
                "views": rep.views,
                "lm_iterations": res.solve.iterations,
                "best_of": args.repeats,
                "total_s": round(total, 3),
                "timings_s": {k: round(v, 3) for k, v in timings.items()},
                "machine": f"{platform.machine()}, {os.cpu_count()} cores, Python "
                f"{platform.python_version()}",
            },
            indent=2,
        )
    )


if __name__ == "__main__":
    main()
