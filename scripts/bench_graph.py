#!/usr/bin/env python3
"""Benchmark: build, solve and marginals of the joint graph for C cameras x F frames.

Observations come from the fast simulator (true projections + the rendered rig's error model),
so only the graph stage is timed. Target (issue 3): 4 cameras x 300 frames under 3 s on 2 cores.

    python3 -m uv run python scripts/bench_graph.py --cameras 4 --frames 300
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

from extcal_graph.graph.calibrate import CalibrationConfig, calibrate_observations
from extcal_graph.markers import box_marker_map
from extcal_graph.sim.observations import ObservationNoise, simulate_observations
from extcal_graph.sim.rig import default_rig


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--cameras", type=int, default=4)
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", help="also write the figures to this file")
    args = ap.parse_args()
    mm = box_marker_map()
    rig = default_rig(mm, args.cameras, args.seed)
    obs = simulate_observations(mm, rig, args.frames, ObservationNoise(), args.seed)
    runs = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        res = calibrate_observations(obs, mm, CalibrationConfig())
        total = time.perf_counter() - t0
        runs.append({"total_s": total, **{k: round(v, 4) for k, v in res.timings_s.items()}})
    best = min(runs, key=lambda r: r["total_s"])
    out = {
        "cameras": args.cameras,
        "frames": args.frames,
        "graph": res.graph_size,
        "lm_iterations": res.solve.iterations,
        "best_of": args.repeats,
        "best": best,
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
        f"Python {platform.python_version()}",
    }
    print(json.dumps(out, indent=2))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=2)


if __name__ == "__main__":
    main()
