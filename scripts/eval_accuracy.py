#!/usr/bin/env python3
"""Accuracy and sigma honesty of the full pipeline on the rendered simulator, over many seeds.

For each seed: render the default rig (4 ZED 2i cameras at 1080p, 2-3 m from a 600 mm box),
detect, calibrate; optionally with 15 % outlier corners and a spare print of a tag (duplicate id)
on the floor. Prints per-camera errors against the truth, normalised errors (error / reported
sigma) and the summary figures used in docs/accuracy.md.

    python3 -m uv run python scripts/eval_accuracy.py --seeds 50 --frames 5
    python3 -m uv run python scripts/eval_accuracy.py --seeds 20 --frames 5 --faults
    python3 -m uv run python scripts/eval_accuracy.py --seeds 10 --realism real --edge-gamma auto
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace

from extcal_graph.bench.accuracy import run_seed, summarise
from extcal_graph.pipeline import PipelineConfig


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--frames", type=int, default=5)
    ap.add_argument("--faults", action="store_true", help="15 %% outlier corners + duplicate id")
    ap.add_argument("--json", help="write all rows and the summary here")
    ap.add_argument("--realism", choices=["ideal", "real"], default="real", help="sim preset")
    ap.add_argument(
        "--edge-gamma", default=None, help="detect.edge_gamma (a number or auto; default: 1.0)"
    )
    args = ap.parse_args()
    cfg = PipelineConfig()
    if args.edge_gamma is not None:
        g = args.edge_gamma if args.edge_gamma == "auto" else float(args.edge_gamma)
        cfg = replace(cfg, detect=replace(cfg.detect, edge_gamma=g))
    rows = []
    t0 = time.perf_counter()
    for seed in range(args.first_seed, args.first_seed + args.seeds):
        rows += run_seed(seed, args.frames, args.faults, cfg, realism=args.realism)
        last = rows[-4:]
        print(
            f"seed {seed}: "
            + ", ".join(
                f"{r['camera']} {r.get('trans_err_mm', float('nan')):.3f} mm "
                f"{r.get('rot_err_deg', float('nan')):.4f} deg"
                for r in last
            ),
            flush=True,
        )
    summary = summarise(rows)
    summary["wall_s"] = time.perf_counter() - t0
    summary["args"] = vars(args)
    print(json.dumps(summary, indent=2))
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"summary": summary, "rows": rows}, f, indent=2)


if __name__ == "__main__":
    main()
