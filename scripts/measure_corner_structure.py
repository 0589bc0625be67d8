#!/usr/bin/env python3
"""Does a detector's corner noise have the edge-line structure the graph models (docs/method.md,
"Corners as edge lines")? Frame-to-frame scatter of static tags, along each edge's normal.

    uv run python scripts/measure_corner_structure.py --tagslam tests/data/tagslam_test4
    uv run python scripts/measure_corner_structure.py --sim-seeds 0 1 2

--tagslam: the real TagSLAM data set (AprilTag 3 detections from its bag; the wand's tags are
left out: they move). --sim-seeds: the rendered simulator with our detector (10 frames).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from extcal_graph.graph.edges import temporal_edge_correlation


def _tagslam(path: Path):
    from extcal_graph.sources.detections import detections_to_observations, read_apriltag_bag
    from extcal_graph.sources.tagslam import read_tagslam_body

    obs = detections_to_observations(
        read_apriltag_bag(path / "tag_detections.bag.bz2", path / "cameras.yaml")
    )
    wand = read_tagslam_body(path / "tagslam.yaml")
    return obs, {int(i) for i in wand.corners_by_id()}


def _sim(seeds: list[int]):
    from extcal_graph.markers import box_marker_map
    from extcal_graph.pipeline import PipelineConfig, observe
    from extcal_graph.sim import SimConfig, default_rig, simulate_session

    mm = box_marker_map()
    obs = []
    for seed in seeds:
        sess = simulate_session(mm, default_rig(mm, 4, seed), SimConfig(n_frames=10, seed=seed))
        obs += observe(sess.streams, PipelineConfig())
    return obs, set()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--tagslam", type=Path)
    ap.add_argument("--sim-seeds", type=int, nargs="+")
    ap.add_argument("--min-frames", type=int, default=10)
    args = ap.parse_args()
    if args.tagslam is None and not args.sim_seeds:
        ap.error("give --tagslam PATH or --sim-seeds N ...")
    obs, exclude = _tagslam(args.tagslam) if args.tagslam else _sim(args.sim_seeds)
    r = temporal_edge_correlation(obs, exclude, min_frames=args.min_frames)
    print(
        json.dumps(
            {
                "groups": r.n_groups,
                "frame_pairs_per_edge": r.n_samples,
                "corr_along_normal_top_right_bottom_left": [round(v, 3) for v in r.along_normal],
                "control_corr": round(r.control, 3),
                "sigma_px": [round(v, 4) for v in r.sigma_px],
            },
            indent=1,
        )
    )


if __name__ == "__main__":
    main()
