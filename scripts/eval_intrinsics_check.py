#!/usr/bin/env python3
"""What the intrinsics check sees (graph/intrinsics.py, docs/reliability.md "Issue 15 faults"):
per fault of scripts/false_accept.py and seed, per camera the free fit's focal sigma (% of f),
the data's focal disagreement, its z (1 dof) and the 4-dof distance m, and the gate verdict;
then per fault and faulty / healthy: the median and range of the focal sigma and of |z|.

    python3 -m uv run python scripts/eval_intrinsics_check.py --rigs 40 --faults none focal1 \
        focal1_nodepth
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import false_accept as FA  # noqa: E402

from extcal_graph.bench.harness import calibrate_and_compare  # noqa: E402
from extcal_graph.markers import box_marker_map  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--rigs", type=int, default=40)
    ap.add_argument("--faults", nargs="+", default=["none", "focal1", "focal1_nodepth"])
    ap.add_argument("-v", "--verbose", action="store_true", help="one line per camera")
    args = ap.parse_args()
    nominal = box_marker_map()
    cfg = FA.pipeline_config()
    for fault in args.faults:
        stats: dict[bool, list] = {True: [], False: []}
        for seed in range(args.rigs):
            case = FA.make_case(fault, seed, nominal)
            obs = FA.observations_fast(case, 10)
            truth = {c.name: c.world_from_cam for c in case.rig.cameras}
            _, _, cams = calibrate_and_compare(obs, nominal, truth, cfg)
            for c in cams:
                i = c.camera.intrinsics
                if i is None or i.data is None:
                    continue
                sf = 100 * i.data_sigma_px[0] / i.stated.fx
                stats[c.camera.name in case.faulty].append((sf, abs(i.focal_sigmas)))
                if args.verbose:
                    print(f"{fault} {seed} {c.camera.name} {'pass' if c.gate.passed else 'FAIL'} "
                          f"focal {100 * i.focal_disagreement_rel:+.2f} % sigma {sf:.2f} % "
                          f"z {i.focal_sigmas:+.1f} m {i.disagreement_sigmas:.1f}")  # fmt: skip
        for faulty, v in stats.items():
            if not v:
                continue
            a = np.array(v)
            sf, z = a[:, 0], a[:, 1]
            who = "faulty" if faulty else "healthy"
            print(
                f"{fault} {who} cameras {len(a)}: free-fit focal sigma median {np.median(sf):.2f} "
                f"% ({sf.min():.2f}-{sf.max():.2f}); |z| median {np.median(z):.1f} "
                f"({z.min():.1f}-{z.max():.1f}), beyond 3: {int(np.sum(z > 3))}",
                flush=True,
            )


if __name__ == "__main__":
    main()
