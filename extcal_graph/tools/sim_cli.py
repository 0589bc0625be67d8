"""`extcal-graph-sim`: a simulated rig looking at the tagged box, written in the open folder format.

usage:
  extcal-graph-sim OUT_DIR [--cameras 4] [--frames 10] [--seed 0] [--marker-map MAP.parquet]
                   [--scale 1.0] [--blur 0.7] [--noise 1.5] [--no-depth] [--color]
                   [--depth-scale-sigma 0] [--jitter-ms J] [--dropped 0] [--distractor]
                   [--depth-format npy|png] [--realism ideal|real] [--overwrite]

OUT_DIR gets one folder per camera (camera.json, frames.csv, image/, depth/, confidence/),
truth.json (true poses, depth scales, clock offsets, true corner pixels) and marker_map.parquet;
calibrate it with `extcal-graph source=folder source.path=OUT_DIR`. docs/simulator.md describes
the model; exit codes: docs/exit-codes.md (0 written, 2 bad arguments, 4 a bad input file).
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from extcal_graph.camera import zed2i_1080p
from extcal_graph.errors import ExitCode, InputError
from extcal_graph.markers import box_marker_map, load_marker_map
from extcal_graph.sim import SimConfig, default_rig, simulate_session, spare_print_distractor
from extcal_graph.sim.export import write_sim_session
from extcal_graph.sim.realism import realism_preset

USAGE = __doc__.split("usage:\n", 1)[1].split("\n\n", 1)[0]


def _usage_error(problem: str, fix: str = "see extcal-graph-sim --help") -> int:
    print(f"error: {problem}\n  fix: {fix}", file=sys.stderr)
    return int(ExitCode.USAGE)


def main(argv: Sequence[str] | None = None) -> int:
    """Run `extcal-graph-sim`; returns the process exit code."""
    ap = argparse.ArgumentParser(
        prog="extcal-graph-sim",
        usage=USAGE,
        description=__doc__.split("\n\n", 1)[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument("out_dir", type=Path)
    ap.add_argument("--cameras", type=int, default=4)
    ap.add_argument("--frames", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--marker-map", type=Path, default=None, help="parquet (default: 600 mm box)")
    ap.add_argument("--scale", type=float, default=1.0, help="resolution factor (0.5: 960x540)")
    ap.add_argument("--blur", type=float, default=SimConfig.blur_sigma_px, help="sigma, px")
    ap.add_argument("--noise", type=float, default=SimConfig.noise_grey, help="sigma, grey levels")
    ap.add_argument("--no-depth", action="store_true")
    ap.add_argument("--color", action="store_true", help="BGR images instead of grey")
    ap.add_argument("--depth-scale-sigma", type=float, default=0.0, help="per-camera bias sigma")
    ap.add_argument("--jitter-ms", type=float, default=SimConfig.timestamp_jitter_ns / 1e6)
    ap.add_argument("--dropped", type=float, default=0.0, help="fraction of dropped frames")
    ap.add_argument("--distractor", action="store_true", help="a spare print on the floor")
    ap.add_argument("--depth-format", choices=["npy", "png"], default="npy")
    ap.add_argument(
        "--realism",
        choices=["ideal", "real"],
        default="ideal",
        help="real: true intrinsics and tags off the stated ones, a webcam-like image chain "
        "(replaces --blur and --noise; docs/simulator.md)",
    )
    ap.add_argument("--overwrite", action="store_true")
    args = ap.parse_args(argv)
    if args.cameras < 1 or args.frames < 1 or args.scale <= 0:
        return _usage_error("--cameras and --frames must be >= 1 and --scale > 0")
    if args.out_dir.exists() and not args.overwrite and any(args.out_dir.iterdir()):
        return _usage_error(
            f"{args.out_dir} exists and is not empty", "choose another OUT_DIR or pass --overwrite"
        )
    try:
        marker_map = load_marker_map(args.marker_map) if args.marker_map else box_marker_map()
    except InputError as e:
        print(f"error: {e.message}", file=sys.stderr)
        return int(e.exit_code)
    intr = zed2i_1080p() if args.scale == 1.0 else zed2i_1080p().scaled(args.scale)
    rig = default_rig(
        marker_map,
        n_cameras=args.cameras,
        seed=args.seed,
        intrinsics=intr,
        depth_scale_sigma=args.depth_scale_sigma,
    )
    distractors = (
        (spare_print_distractor(marker_map, rig, seed=args.seed),) if args.distractor else ()
    )
    config = SimConfig(
        n_frames=args.frames,
        seed=args.seed,
        blur_sigma_px=args.blur,
        noise_grey=args.noise,
        with_depth=not args.no_depth,
        color=args.color,
        timestamp_jitter_ns=args.jitter_ms * 1e6,
        dropped_frame_fraction=args.dropped,
        distractors=distractors,
        lazy=True,  # frames are drawn while they are written: bounded memory
        realism=realism_preset(args.realism),
    )
    t0 = time.perf_counter()
    session = simulate_session(marker_map, rig, config)
    write_sim_session(args.out_dir, session, args.depth_format, args.overwrite)
    seen = {n: sorted(c) for n, c in session.truth.corners_px.items()}
    print(f"wrote {args.out_dir} in {time.perf_counter() - t0:.1f} s; tags seen: {seen}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
