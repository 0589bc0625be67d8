#!/usr/bin/env python3
"""Write the marker map (parquet) of an OpenCV grid or ChArUco board, plus a PNG to print.
A ChArUco map also records the board's parameters, so its chessboard corners are detected and
used as extra points (docs/marker-map.md).

    python3 -m uv run python scripts/make_board_map.py --kind charuco --cols 7 --rows 5 \
        --square-mm 40 --marker-mm 30 --dictionary DICT_4X4_1000 --out board.parquet --png board.png
    python3 -m uv run python scripts/make_board_map.py --kind grid --cols 4 --rows 3 \
        --marker-mm 80 --separation-mm 20 --dictionary DICT_APRILTAG_36h11 --out grid.parquet
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2

from extcal_graph.markers import save_marker_map
from extcal_graph.markers.boards import board_image, board_marker_map, opencv_board


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--kind", choices=["grid", "charuco"], required=True)
    ap.add_argument("--cols", type=int, required=True)
    ap.add_argument("--rows", type=int, required=True)
    ap.add_argument("--marker-mm", type=float, required=True)
    ap.add_argument("--separation-mm", type=float, help="grid: gap between markers")
    ap.add_argument("--square-mm", type=float, help="charuco: chessboard square side")
    ap.add_argument("--dictionary", default="DICT_APRILTAG_36h11")
    ap.add_argument("--first-id", type=int, default=0)
    ap.add_argument(
        "--legacy-pattern",
        action="store_true",
        help="charuco: OpenCV < 4.6 / calib.io layout (differs for even --rows)",
    )
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--png", type=Path, help="also write a raster of the board (10 px/mm)")
    a = ap.parse_args(argv)
    second = a.separation_mm if a.kind == "grid" else a.square_mm
    if second is None:
        print(
            f"error: --{'separation' if a.kind == 'grid' else 'square'}-mm is required for "
            f"--kind {a.kind}",
            file=sys.stderr,
        )
        return 2
    try:
        board = opencv_board(
            a.kind,
            a.cols,
            a.rows,
            a.marker_mm / 1e3,
            second / 1e3,
            a.dictionary,
            a.first_id,
            a.legacy_pattern,
        )
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    m = board_marker_map(board, a.dictionary)
    save_marker_map(m, a.out)
    chess = f", {len(m.chessboard_points_by_id())} chessboard corners" if m.charuco else ""
    print(f"wrote {a.out}: {len(m.ids)} markers, ids {m.ids.min()}..{m.ids.max()}{chess}")
    if a.png:
        cv2.imwrite(str(a.png), board_image(board, 10_000.0))
        print(f"wrote {a.png}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
