"""Marker maps for OpenCV boards made from their parameters (grid boards and ChArUco boards),
written in the same parquet format as every marker map (docs/marker-map.md).

Board frame: OpenCV's (origin at the board's top-left corner as printed, x right, y down along
the print, z into the board), so OpenCV's `getObjPoints()` corner order is already TL, TR, BR,
BL seen from the printed side, as our maps require. A ChArUco board's chessboard corners are
recorded in `MarkerMap.warnings`-free metadata only: the graph uses the markers' corners.
"""

from __future__ import annotations

import cv2
import numpy as np

from extcal_graph.markers import MarkerFace, MarkerMap


def _dictionary(name: str):
    if not hasattr(cv2.aruco, name):
        raise ValueError(f"unknown dictionary {name!r}: use one of cv2.aruco.DICT_*")
    return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name))


def opencv_board(
    kind: str,
    cols: int,
    rows: int,
    marker_m: float,
    sep_or_square_m: float,
    dictionary: str,
    first_id: int = 0,
):
    """The cv2.aruco board object: kind "grid" (sep = marker separation) or "charuco"
    (sep_or_square_m = chessboard square side)."""
    d = _dictionary(dictionary)
    if kind == "grid":
        n = cols * rows
        ids = np.arange(first_id, first_id + n, dtype=np.int32)
        return cv2.aruco.GridBoard((cols, rows), marker_m, sep_or_square_m, d, ids)
    if kind == "charuco":
        if marker_m >= sep_or_square_m:
            raise ValueError("a ChArUco marker must be smaller than its square")
        n = (cols * rows) // 2
        ids = np.arange(first_id, first_id + n, dtype=np.int32)
        return cv2.aruco.CharucoBoard((cols, rows), sep_or_square_m, marker_m, d, ids)
    raise ValueError(f"unknown board kind {kind!r}: grid or charuco")


def board_marker_map(board, dictionary: str, name: str = "board") -> MarkerMap:
    """One face holding every marker of the board, corners in metres in the board frame."""
    corners = np.asarray(board.getObjPoints(), dtype=float).reshape(-1, 4, 3)
    ids = np.asarray(board.getIds(), dtype=int).reshape(-1)
    m = MarkerMap([MarkerFace(name, ids, corners)], has_face_metadata=True)
    m.dictionary = dictionary
    return m


def board_image(board, px_per_m: float, margin_px: int = 40) -> np.ndarray:
    """A raster of the board at px_per_m (for printing checks and tests)."""
    if isinstance(board, cv2.aruco.CharucoBoard):
        cols, rows = board.getChessboardSize()
        w, h = cols * board.getSquareLength(), rows * board.getSquareLength()
    else:
        pts = np.asarray(board.getObjPoints()).reshape(-1, 3)
        w, h = pts[:, 0].max(), pts[:, 1].max()
    size = (int(round(w * px_per_m)) + 2 * margin_px, int(round(h * px_per_m)) + 2 * margin_px)
    return board.generateImage(size, marginSize=margin_px, borderBits=1)
