"""OpenCV boards as marker maps: a rendered board is detected and its pose recovered with the
map's corners; the parquet round trip keeps the board."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from extcal_graph.detect import DetectConfig, detect_tags
from extcal_graph.markers import load_marker_map, save_marker_map
from extcal_graph.markers.boards import board_image, board_marker_map, opencv_board


@pytest.mark.parametrize(
    "kind,marker,second,dictionary",
    [("grid", 0.08, 0.02, "DICT_APRILTAG_36h11"), ("charuco", 0.03, 0.04, "DICT_4X4_1000")],
)
def test_board_map_matches_the_printed_board(tmp_path, kind, marker, second, dictionary):
    board = opencv_board(kind, 5, 4, marker, second, dictionary)
    m = board_marker_map(board, dictionary)
    save_marker_map(m, tmp_path / "b.parquet")
    m2 = load_marker_map(tmp_path / "b.parquet")
    np.testing.assert_allclose(m2.faces[0].corners_m, m.faces[0].corners_m)
    px_per_m = 4000.0
    margin = 40
    img = board_image(board, px_per_m, margin)
    # view the print obliquely: homography from board metres to image pixels
    H_board = np.array([[px_per_m, 0, margin], [0, px_per_m, margin], [0, 0, 1.0]])
    src = np.float32([[0, 0], [img.shape[1], 0], [img.shape[1], img.shape[0]], [0, img.shape[0]]])
    dst = np.float32([[120, 80], [1050, 140], [1000, 700], [90, 650]])
    H_view = cv2.getPerspectiveTransform(src, dst)
    view = cv2.warpPerspective(img, H_view, (1200, 800), flags=cv2.INTER_AREA, borderValue=255)
    det = detect_tags(view, DetectConfig(dictionary=dictionary, refinement="subpix"))
    cbi = m.corners_by_id()
    assert len(det.ids) == len(cbi)
    H = H_view @ H_board
    for i, c in zip(det.ids, det.corners_px, strict=True):
        obj = cbi[int(i)][:, :2]
        expected = cv2.perspectiveTransform(obj[None].astype(np.float64), H)[0]
        assert np.abs(c - expected).max() < 1.5, (i, c, expected)
    # outward normal points to the printed side (-z of OpenCV's board frame)
    np.testing.assert_allclose(m.faces[0].normal, [0, 0, -1], atol=1e-12)
