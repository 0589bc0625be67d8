"""`calibrate-extrinsics` (also scripts/calibrate_extrinsics.py): the seed script's command line,
kept for existing users and scripts. Each flag maps to a Hydra override (docs/legacy-cli.md);
the run itself is exactly `extcal-graph` with those overrides."""

from __future__ import annotations

import argparse
import importlib.util
import logging
import re
import shlex
import sys
from pathlib import Path

from hydra import compose, initialize_config_dir


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="calibrate-extrinsics",
        description="Calibrate ZED camera extrinsics from recordings of a tagged object "
        "(the seed script's flags; runs the extcal-graph joint graph).",
    )
    p.add_argument(
        "--svo",
        nargs="+",
        required=True,
        metavar="PATH",
        help="one recording per camera (.svo/.svo2), or a folder of them",
    )
    p.add_argument("--markers", required=True, help="marker map parquet")
    p.add_argument(
        "--aruco-dictionary",
        help="tag dictionary (default: the marker map's recorded one, else DICT_APRILTAG_36h11)",
    )
    p.add_argument("--auto-align", action="store_true", help="align the world to the ground face")
    p.add_argument("--ground-face", help="ground face name (with --auto-align)")
    p.add_argument("--ground-marker-id", type=int, help="a marker on the ground face")
    p.add_argument(
        "--verify-depth",
        action="store_true",
        help="report the depth check (always computed; kept for compatibility)",
    )
    p.add_argument(
        "--refine-depth",
        action="store_true",
        help="use depth in the solve (the seed's depth refinement)",
    )
    p.add_argument("--max-samples", type=int, help="stop after N frames with detections")
    p.add_argument("--debug", action="store_true")
    p.add_argument("--no-preview", action="store_true", help="never open a window (default)")
    p.add_argument("--output", default="extrinsics.json", help="result JSON path")
    p.add_argument(
        "--depth-confidence-threshold",
        type=float,
        help="ZED confidence threshold (1..100; LOW = confident)",
    )
    p.add_argument(
        "--source",
        choices=["auto", "zed_sdk", "svo2", "folder"],
        default="auto",
        help="reader: auto = the ZED SDK if pyzed is installed, else the SDK-free .svo2 reader",
    )
    return p


SAFE_VALUE = re.compile(r"[A-Za-z0-9_./:@+-]+")


def _value(text: str) -> str:
    """A flag's text as a Hydra override value: as is when plain, else a quoted string (a
    path with spaces, quotes, brackets or commas stays one value)."""
    if SAFE_VALUE.fullmatch(text):
        return text
    # Hydra's quoted strings: backslashes are escaped only before a quote or at the end
    inner = re.sub(r"(\\*)('|$)", lambda m: 2 * m.group(1) + ("\\'" if m.group(2) else ""), text)
    return f"'{inner}'"


def to_overrides(args: argparse.Namespace) -> list[str]:
    """The Hydra overrides equivalent to the seed's flags."""
    kind = args.source
    if kind == "auto":
        paths = [Path(p) for p in args.svo]
        if len(paths) == 1 and paths[0].is_dir() and any(paths[0].glob("*/camera.json")):
            kind = "folder"
        else:
            kind = "zed_sdk" if importlib.util.find_spec("pyzed") else "svo2"
    svo = [_value(p) for p in args.svo]
    path = svo[0] if len(svo) == 1 else "[" + ",".join(svo) + "]"
    ov = [
        f"source={kind}",
        f"source.path={path}",
        f"markers.path={_value(args.markers)}",
        f"depth.use={'true' if args.refine_depth else 'false'}",
        f"output.json={_value(args.output)}",
        "output.preview=false",
    ]
    if args.verify_depth or args.refine_depth:
        ov.append("++output.legacy_keys=true")  # the seed's key names too (docs/legacy-cli.md)
    if args.aruco_dictionary:
        ov.append(f"detect.dictionary={_value(args.aruco_dictionary)}")
    if args.auto_align:
        ov.append("ground.auto_align=true")
    if args.ground_face:
        ov.append(f"ground.face={args.ground_face}")
    if args.ground_marker_id is not None:
        ov.append(f"ground.marker_id={args.ground_marker_id}")
    if args.max_samples is not None:
        ov.append(f"collect.max_samples={args.max_samples}")
    if args.debug:
        ov.append("debug=true")
    if args.depth_confidence_threshold is not None:
        ov.append(f"depth.confidence_threshold={args.depth_confidence_threshold:g}")
        if kind in ("zed_sdk", "svo2"):
            ov.append(f"+source.confidence_threshold={args.depth_confidence_threshold:g}")
    return ov


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    overrides = to_overrides(args)
    logging.basicConfig(
        level=logging.DEBUG if args.debug else logging.INFO,
        format="%(levelname)s %(name)s: %(message)s",
    )
    print("equivalent: extcal-graph " + shlex.join(overrides), file=sys.stderr)
    from extcal_graph.cli import conf_dir, run_guarded

    with initialize_config_dir(config_dir=conf_dir(), version_base="1.3"):
        cfg = compose(config_name="config", overrides=overrides)
    return run_guarded(cfg)


if __name__ == "__main__":
    sys.exit(main())
