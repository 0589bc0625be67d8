"""ChArUco chessboard corners, interpolated from the board's detected markers."""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from extcal_graph.detect.tags import TagDetections, to_grey
from extcal_graph.markers.boards import charuco_board_from_spec


@dataclass
class ChessboardCorners:
    """ChArUco chessboard corners found in one image: ids (P,) map-wide point ids
    (`MarkerMap.chessboard_points_by_id`), corners_px (P, 2) in that image's pixels."""

    ids: np.ndarray
    corners_px: np.ndarray

    def __len__(self) -> int:
        return int(self.ids.shape[0])

    @staticmethod
    def empty() -> ChessboardCorners:
        return ChessboardCorners(np.zeros(0, dtype=np.int64), np.zeros((0, 2)))


@functools.lru_cache(maxsize=16)
def _charuco_detector(spec) -> cv2.aruco.CharucoDetector:
    params = cv2.aruco.DetectorParameters()
    # The saddle points are refined by cv2.cornerSubPix inside detectBoard: iterate to 0.01 px
    # (OpenCV stops at 0.1 px by default).
    params.cornerRefinementMinAccuracy = 0.01
    params.cornerRefinementMaxIterations = 100
    charuco = cv2.aruco.CharucoParameters()
    charuco.tryRefineMarkers = False  # markers come from detect_tags, already refined
    return cv2.aruco.CharucoDetector(
        charuco_board_from_spec(spec), charuco, params, cv2.aruco.RefineParameters()
    )


def detect_charuco_corners(
    image: np.ndarray, boards: Sequence, tags: TagDetections
) -> ChessboardCorners:
    """Chessboard corners of the ChArUco `boards` (markers.CharucoSpec) seen in `image`, from
    the board's markers among `tags` (detect_tags on the same image): OpenCV interpolates each
    corner from its neighbouring markers (local homography) and refines it with cornerSubPix.
    A board whose markers were seen inverted (white on black) is searched in the inverted image.
    """
    if not len(boards) or not len(tags):
        return ChessboardCorners.empty()
    grey = to_grey(image)
    uniq, counts = np.unique(tags.ids, return_counts=True)
    unique_ids = set(int(i) for i in uniq[counts == 1])  # a repeated id cannot be placed
    ids_out, px_out = [], []
    for spec in boards:
        on_board = set(int(i) for i in spec.marker_ids) & unique_ids
        sel = np.array([int(i) in on_board for i in tags.ids], dtype=bool)
        if sel.sum() < 2:  # a chessboard corner needs two markers (OpenCV's minMarkers)
            continue
        src = cv2.bitwise_not(grey) if np.mean(tags.inverted[sel]) > 0.5 else grey
        corners = [c.astype(np.float32).reshape(1, 4, 2) for c in tags.corners_px[sel]]
        mids = tags.ids[sel].astype(np.int32).reshape(-1, 1)
        try:
            cc, ci, _, _ = _charuco_detector(spec).detectBoard(
                src, markerCorners=corners, markerIds=mids
            )
        except cv2.error:
            continue
        if ci is None or not len(ci):
            continue
        ids_out.append(spec.first_point_id + np.asarray(ci, dtype=np.int64).reshape(-1))
        px_out.append(np.asarray(cc, dtype=np.float64).reshape(-1, 2))
    if not ids_out:
        return ChessboardCorners.empty()
    return ChessboardCorners(np.concatenate(ids_out), np.concatenate(px_out))
