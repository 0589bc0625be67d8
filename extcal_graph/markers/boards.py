"""Marker maps for OpenCV boards made from their parameters (grid boards and ChArUco boards),
written in the same parquet format as every marker map (docs/marker-map.md).

Board frame: OpenCV's (origin at the board's top-left corner as printed, x right, y down along
the print, z into the board), so OpenCV's `getObjPoints()` corner order is already TL, TR, BR,
BL seen from the printed side, as our maps require. A ChArUco board's map also records the
board's parameters (`MarkerMap.charuco`, a `CharucoSpec`, saved in the parquet metadata), from
which its chessboard corners (extra points for detection and the graph) are derived.
"""

from __future__ import annotations

import cv2
import numpy as np

from extcal_graph.markers.map import CharucoSpec, MarkerFace, MarkerMap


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
    legacy_pattern: bool = False,
):
    """The cv2.aruco board object: kind "grid" (sep = marker separation) or "charuco"
    (sep_or_square_m = chessboard square side; legacy_pattern: OpenCV < 4.6 / calib.io layout
    for even row counts)."""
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
        if cols < 2 or rows < 2:
            raise ValueError(f"a ChArUco board needs at least 2 x 2 squares, got {cols} x {rows}")
        board = cv2.aruco.CharucoBoard((cols, rows), sep_or_square_m, marker_m, d, ids)
        board.setLegacyPattern(bool(legacy_pattern))
        return board
    raise ValueError(f"unknown board kind {kind!r}: grid or charuco")


def charuco_board_from_spec(spec: CharucoSpec):
    """The cv2.aruco.CharucoBoard a `CharucoSpec` describes (ValueError if it cannot exist)."""
    if spec.cols < 2 or spec.rows < 2:
        raise ValueError(
            f"a ChArUco board needs at least 2 x 2 squares, not {spec.cols} x {spec.rows}"
        )
    if not 0 < spec.marker_m < spec.square_m:
        raise ValueError(
            f"marker side {spec.marker_m} m must be > 0 and smaller than the square "
            f"{spec.square_m} m"
        )
    n = (spec.cols * spec.rows) // 2
    if len(spec.marker_ids) != n:
        raise ValueError(
            f"a {spec.cols} x {spec.rows} ChArUco board has {n} markers, the spec lists "
            f"{len(spec.marker_ids)} marker ids"
        )
    d = _dictionary(spec.dictionary)
    ids = np.asarray(spec.marker_ids, dtype=np.int32)
    if ids.min() < 0 or ids.max() >= d.bytesList.shape[0]:
        raise ValueError(f"marker ids outside {spec.dictionary} (0..{d.bytesList.shape[0] - 1})")
    board = cv2.aruco.CharucoBoard((spec.cols, spec.rows), spec.square_m, spec.marker_m, d, ids)
    board.setLegacyPattern(bool(spec.legacy_pattern))
    return board


def charuco_spec(board, dictionary: str, face: str = "board") -> CharucoSpec:
    """The `CharucoSpec` of a cv2.aruco.CharucoBoard lying on `face` (board frame = map frame)."""
    cols, rows = board.getChessboardSize()
    return CharucoSpec(
        face=face,
        cols=int(cols),
        rows=int(rows),
        square_m=round(float(board.getSquareLength()), 7),  # OpenCV keeps float32
        marker_m=round(float(board.getMarkerLength()), 7),
        dictionary=dictionary,
        marker_ids=tuple(int(i) for i in np.asarray(board.getIds()).reshape(-1)),
        legacy_pattern=bool(board.getLegacyPattern()),
    )


def board_marker_map(board, dictionary: str, name: str = "board") -> MarkerMap:
    """One face holding every marker of the board, corners in metres in the board frame; a
    ChArUco board also records its parameters (`MarkerMap.charuco`: the chessboard corners)."""
    corners = np.asarray(board.getObjPoints(), dtype=float).reshape(-1, 4, 3)
    ids = np.asarray(board.getIds(), dtype=int).reshape(-1)
    charuco = (
        [charuco_spec(board, dictionary, name)] if isinstance(board, cv2.aruco.CharucoBoard) else []
    )
    m = MarkerMap([MarkerFace(name, ids, corners)], has_face_metadata=True, charuco=charuco)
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
