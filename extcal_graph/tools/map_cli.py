"""`extcal-graph-map`: marker maps (parquet) of a tagged box or an OpenCV board, and what to print.

usage:
  extcal-graph-map box [--box-size-mm 600] [--tag-size-mm 450] [--dictionary DICT_APRILTAG_36h11]
                       [--ids bottom=21,back=22,top=23,front=24,left=25,right=26]
                       [--out box.parquet] [--pdf FACES.pdf | --no-pdf]
  extcal-graph-map board --kind grid|charuco --cols N --rows N --marker-mm MM
                         (--separation-mm MM | --square-mm MM) [--dictionary DICT_APRILTAG_36h11]
                         [--first-id 0] [--legacy-pattern] --out board.parquet [--png board.png]

box: a cube with one tag centred on each listed face, and a true-scale PDF with one page per face
(default <out>_faces.pdf). board: an OpenCV grid or ChArUco board (a ChArUco map records the
board, so its chessboard corners are used too) and optionally a PNG to print (10 px/mm).
docs/marker-map.md describes the maps; exit codes: docs/exit-codes.md (0 written, 2 bad
arguments, 4 an input file problem; nothing is written on an error).
"""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Sequence
from pathlib import Path

from extcal_graph.errors import ExitCode, InputError
from extcal_graph.markers.map import DEFAULT_BOX_IDS

USAGE = __doc__.split("usage:\n", 1)[1].split("\n\n", 1)[0]


def _box(args: argparse.Namespace) -> int:
    from extcal_graph.markers.box_print import make_box_files, parse_face_ids
    from extcal_graph.markers.parquet import marker_map_summary

    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(message)s")
    pdf = None if args.no_pdf else (args.pdf or args.out.with_name(f"{args.out.stem}_faces.pdf"))
    try:
        marker_map = make_box_files(
            args.out,
            pdf,
            args.box_size_mm,
            args.tag_size_mm,
            args.dictionary,
            parse_face_ids(args.ids),
        )
    except InputError as e:
        print(f"error: {e.message}", file=sys.stderr)
        return int(e.exit_code)
    except OSError as e:
        print(
            f"error: {e.filename or args.out}: cannot write ({e.strerror or e})\n"
            "  fix: choose a folder you can write to with --out / --pdf",
            file=sys.stderr,
        )
        return int(ExitCode.USAGE)
    print(marker_map_summary(marker_map))
    if pdf is not None:
        print(f"faces: {pdf} (one page per face, print at 100 % / actual size)")
    return 0


def _board(args: argparse.Namespace) -> int:
    import cv2

    from extcal_graph.markers.boards import board_image, board_marker_map, opencv_board
    from extcal_graph.markers.parquet import save_marker_map

    second = args.separation_mm if args.kind == "grid" else args.square_mm
    if second is None:
        print(
            f"error: --{'separation' if args.kind == 'grid' else 'square'}-mm is required for "
            f"--kind {args.kind}",
            file=sys.stderr,
        )
        return int(ExitCode.USAGE)
    try:
        board = opencv_board(
            args.kind,
            args.cols,
            args.rows,
            args.marker_mm / 1e3,
            second / 1e3,
            args.dictionary,
            args.first_id,
            args.legacy_pattern,
        )
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return int(ExitCode.USAGE)
    m = board_marker_map(board, args.dictionary)
    save_marker_map(m, args.out)
    chess = f", {len(m.chessboard_points_by_id())} chessboard corners" if m.charuco else ""
    print(f"wrote {args.out}: {len(m.ids)} markers, ids {m.ids.min()}..{m.ids.max()}{chess}")
    if args.png:
        cv2.imwrite(str(args.png), board_image(board, 10_000.0))
        print(f"wrote {args.png}")
    return 0


def parser() -> argparse.ArgumentParser:
    """The command line of `extcal-graph-map` (subcommands box and board)."""
    default_ids = ",".join(f"{f}={i}" for f, i in DEFAULT_BOX_IDS.items())
    ap = argparse.ArgumentParser(
        prog="extcal-graph-map",
        usage=USAGE,
        description=__doc__.split("\n\n", 1)[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = ap.add_subparsers(dest="command", required=True, metavar="{box,board}")
    box = sub.add_parser("box", help="a tagged cube: marker map + printable faces (PDF)")
    box.add_argument("--box-size-mm", type=float, default=600.0, help="cube side (600)")
    box.add_argument(
        "--tag-size-mm", type=float, default=450.0, help="side of the tag's black square (450)"
    )
    box.add_argument("--dictionary", default="DICT_APRILTAG_36h11", help="DICT_APRILTAG_36h11")
    box.add_argument(
        "--ids",
        default=default_ids,
        help=f"the tagged faces and their ids, exactly these faces ({default_ids})",
    )
    box.add_argument("--out", type=Path, default=Path("box.parquet"), help="marker map")
    box.add_argument(
        "--pdf", type=Path, default=None, help="printable faces (default: <out>_faces.pdf)"
    )
    box.add_argument("--no-pdf", action="store_true", help="write the marker map only")
    box.set_defaults(run=_box)
    board = sub.add_parser("board", help="an OpenCV grid or ChArUco board: marker map + PNG")
    board.add_argument("--kind", choices=["grid", "charuco"], required=True)
    board.add_argument("--cols", type=int, required=True)
    board.add_argument("--rows", type=int, required=True)
    board.add_argument("--marker-mm", type=float, required=True)
    board.add_argument("--separation-mm", type=float, help="grid: gap between markers")
    board.add_argument("--square-mm", type=float, help="charuco: chessboard square side")
    board.add_argument("--dictionary", default="DICT_APRILTAG_36h11")
    board.add_argument("--first-id", type=int, default=0)
    board.add_argument(
        "--legacy-pattern",
        action="store_true",
        help="charuco: OpenCV < 4.6 / calib.io layout (differs for even --rows)",
    )
    board.add_argument("--out", type=Path, required=True)
    board.add_argument("--png", type=Path, help="also write a raster of the board (10 px/mm)")
    board.set_defaults(run=_board)
    return ap


def main(argv: Sequence[str] | None = None) -> int:
    """Run `extcal-graph-map`; returns the process exit code."""
    args = parser().parse_args(argv)
    return args.run(args)


if __name__ == "__main__":
    sys.exit(main())
