"""ChArUco chessboard corners as extra points: the map keeps the board through its parquet,
rendered boards give sub-pixel chessboard corners, and the moving-target graph uses them."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pyarrow.parquet as pq
import pytest

from extcal_graph.camera import zed2i_1080p
from extcal_graph.detect import DetectConfig, detect_charuco_corners, detect_tags
from extcal_graph.errors import InputError
from extcal_graph.geometry import pose_error
from extcal_graph.graph.moving import MovingConfig, calibrate_moving
from extcal_graph.markers import (
    FORMAT_METADATA_KEY,
    MarkerMap,
    box_marker_map,
    load_marker_map,
    save_marker_map,
)
from extcal_graph.markers.boards import board_image, board_marker_map, opencv_board
from extcal_graph.pipeline import PipelineConfig, observe
from extcal_graph.sim.moving import ring_rig, simulate_moving_target
from extcal_graph.sources.base import Frame, InMemoryStream

DICT = "DICT_4X4_1000"
BOARD = opencv_board("charuco", 7, 5, 0.045, 0.06, DICT)  # 420 x 300 mm, 24 inner corners
MAP = board_marker_map(BOARD, DICT)
CAM = zed2i_1080p()
# (rvec, tvec) cam_from_board: 1.0 - 2.8 m away, oblique and rolled
VIEWS = [
    ([0.3, -0.4, 0.1], [-0.15, -0.1, 1.2]),
    ([-0.5, 0.2, 0.3], [-0.2, -0.15, 1.6]),
    ([0.1, 0.7, -0.2], [-0.2, -0.1, 2.2]),
    ([0.6, 0.1, 1.2], [-0.1, -0.2, 1.0]),
    ([0.0, 0.0, 0.0], [-0.2, -0.15, 2.8]),
    ([-0.3, -0.6, 2.0], [0.0, -0.1, 1.4]),
]


def test_charuco_map_round_trip_keeps_the_chessboard_points(tmp_path):
    save_marker_map(MAP, tmp_path / "b.parquet")
    m = load_marker_map(tmp_path / "b.parquet")
    assert m.charuco == MAP.charuco and len(m.charuco) == 1
    pts = m.chessboard_points_by_id()
    assert sorted(pts) == list(range(24))
    np.testing.assert_allclose(
        np.stack([pts[i] for i in range(24)]), np.asarray(BOARD.getChessboardCorners()), atol=1e-7
    )
    # legacy layout (even row count) round trips too; a map without boards has no points
    legacy = opencv_board("charuco", 6, 4, 0.03, 0.04, DICT, legacy_pattern=True)
    save_marker_map(board_marker_map(legacy, DICT), tmp_path / "l.parquet")
    assert load_marker_map(tmp_path / "l.parquet").charuco[0].legacy_pattern
    save_marker_map(box_marker_map(), tmp_path / "box.parquet")
    box = load_marker_map(tmp_path / "box.parquet")
    assert box.charuco == [] and box.chessboard_points_by_id() == {}
    # two boards in one map: point ids never collide
    other = opencv_board("charuco", 5, 4, 0.03, 0.04, DICT, first_id=100)
    two = MarkerMap(
        [MAP.faces[0], board_marker_map(other, DICT, "b2").faces[0]],
        charuco=[MAP.charuco[0], board_marker_map(other, DICT, "b2").charuco[0]],
    )
    assert [b.first_point_id for b in two.charuco] == [0, 24]
    assert len(two.chessboard_points_by_id()) == 24 + 12


def _rewrite_boards(src, dst, edit) -> None:
    table = pq.read_table(src)
    info = json.loads(table.schema.metadata[FORMAT_METADATA_KEY])
    edit(info["charuco_boards"])
    pq.write_table(
        table.replace_schema_metadata({FORMAT_METADATA_KEY: json.dumps(info).encode()}), dst
    )


def test_board_parameters_that_do_not_match_the_markers_are_refused(tmp_path):
    save_marker_map(MAP, tmp_path / "b.parquet")

    def wrong_square(boards):
        boards[0]["square_m"] = 0.061

    _rewrite_boards(tmp_path / "b.parquet", tmp_path / "w.parquet", wrong_square)
    with pytest.raises(InputError) as e:
        load_marker_map(tmp_path / "w.parquet")
    assert "ChArUco board 0 (face 'board'): marker id" in e.value.problem
    assert "mm from where a 7 x 5 board of 61 mm squares" in e.value.problem

    # an even row count: the legacy (OpenCV < 4.6, calib.io) layout puts the markers elsewhere
    legacy = opencv_board("charuco", 6, 4, 0.03, 0.04, DICT, legacy_pattern=True)
    save_marker_map(board_marker_map(legacy, DICT), tmp_path / "l.parquet")

    def not_legacy(boards):
        boards[0]["legacy_pattern"] = False

    _rewrite_boards(tmp_path / "l.parquet", tmp_path / "nl.parquet", not_legacy)
    with pytest.raises(InputError, match=r"legacy_pattern=False\) puts it"):
        load_marker_map(tmp_path / "nl.parquet")

    def no_face(boards):
        boards[0]["face"] = "lid"

    _rewrite_boards(tmp_path / "b.parquet", tmp_path / "f.parquet", no_face)
    with pytest.raises(InputError, match="the map has no face 'lid'"):
        load_marker_map(tmp_path / "f.parquet")

    def malformed(boards):
        del boards[0]["cols"]

    _rewrite_boards(tmp_path / "b.parquet", tmp_path / "m.parquet", malformed)
    with pytest.raises(InputError, match="entry 0 is malformed"):
        load_marker_map(tmp_path / "m.parquet")


def _render(rvec, tvec, rng, supersample=3, blur_px=0.7, noise=1.5):
    """The printed board seen by CAM (3x3 supersampled, Gaussian blur, sensor noise), and the
    homography from board metres to image pixels (pixel centres at integers)."""
    px_per_m, margin = 4000.0, 60
    img = board_image(BOARD, px_per_m, margin)
    board_px = np.array([[px_per_m, 0, margin - 0.5], [0, px_per_m, margin - 0.5], [0, 0, 1]])
    R = cv2.Rodrigues(np.asarray(rvec, float))[0]
    H = CAM.K @ np.column_stack([R[:, 0], R[:, 1], tvec])
    s = supersample
    up = np.array([[s, 0, 0.5 * s - 0.5], [0, s, 0.5 * s - 0.5], [0, 0, 1]])
    hi = cv2.warpPerspective(
        img, up @ H @ np.linalg.inv(board_px), (CAM.width * s, CAM.height * s), borderValue=128
    )
    lo = cv2.resize(hi, (CAM.width, CAM.height), interpolation=cv2.INTER_AREA).astype(float)
    lo = cv2.GaussianBlur(lo, (0, 0), blur_px) + rng.normal(0, noise, lo.shape)
    return np.clip(np.rint(lo), 0, 255).astype(np.uint8), H


def _project(H, pts_m):
    return cv2.perspectiveTransform(np.asarray(pts_m)[None, :, :2].astype(np.float64), H)[0]


def test_rendered_chessboard_corners_against_the_exact_projection():
    rng = np.random.default_rng(0)
    cfg = DetectConfig(dictionary=DICT)
    pts = MAP.chessboard_points_by_id()
    cbi = MAP.corners_by_id()
    chess_err, tag_err = [], []
    for rvec, tvec in VIEWS:
        view, H = _render(rvec, tvec, rng)
        tags = detect_tags(view, cfg)
        chess = detect_charuco_corners(view, MAP.charuco, tags)
        assert len(tags) == 17 and len(chess) == 24
        chess_err.append(chess.corners_px - _project(H, np.stack([pts[int(i)] for i in chess.ids])))
        view_tag = np.concatenate(
            [c - _project(H, cbi[int(i)]) for i, c in zip(tags.ids, tags.corners_px, strict=True)]
        )
        tag_err.append(view_tag)
        print(
            f"\n{tvec[2]:.1f} m: tag corners RMS "
            f"{np.sqrt(np.mean(np.sum(view_tag**2, axis=1))):.3f} px "
            f"({int(tags.refined.sum())}/{len(tags)} edge-refined), chessboard corners RMS "
            f"{np.sqrt(np.mean(np.sum(chess_err[-1] ** 2, axis=1))):.3f} px",
            end="",
        )
        # white-on-black print (detect.inverted auto): the same corners
        inv = cv2.bitwise_not(view)
        chess_inv = detect_charuco_corners(inv, MAP.charuco, detect_tags(inv, cfg))
        np.testing.assert_array_equal(np.sort(chess_inv.ids), np.sort(chess.ids))
    chess_err, tag_err = np.concatenate(chess_err), np.concatenate(tag_err)
    rms_chess = float(np.sqrt(np.mean(np.sum(chess_err**2, axis=1))))
    rms_tag = float(np.sqrt(np.mean(np.sum(tag_err**2, axis=1))))
    print(
        f"\nchessboard corners: {len(chess_err)} RMS {rms_chess:.3f} px, mean "
        f"{chess_err.mean(axis=0).round(3)}, max {np.abs(chess_err).max():.3f} px; tag corners "
        f"(edges): {len(tag_err)} RMS {rms_tag:.3f} px"
    )
    # At 2.8 m (2.7 px cells) cornerSubPix's windows are a few pixels and a single saddle
    # depends on the marker corners it is interpolated from: max 0.19 px from SUBPIX marker
    # corners, 0.54 px from the corrected-APRILTAG fallback (whose tag corners are better:
    # 0.23 vs 0.40 px RMS here).
    assert rms_chess < 0.12 and np.abs(chess_err).max() < 0.6
    assert np.all(np.abs(chess_err.mean(axis=0)) < 0.03)  # no pixel-convention bias


def test_observe_puts_the_chessboard_corners_in_the_observations():
    rng = np.random.default_rng(1)
    frames, truth = [], []
    for k, (rvec, tvec) in enumerate(VIEWS[:2]):
        view, H = _render(rvec, tvec, rng)
        frames.append(Frame(k, k * 33_000_000, view))
        truth.append(H)
    stream = InMemoryStream("cam0", CAM, frames)
    cfg = PipelineConfig(detect=DetectConfig(dictionary=DICT))
    (obs,) = observe([stream], cfg, marker_map=MAP)
    pts = MAP.chessboard_points_by_id()
    for f, H in zip(obs.frames, truth, strict=True):
        assert len(f.chessboard_ids) == 24 and f.chessboard_px.shape == (24, 2)
        expected = _project(H, np.stack([pts[int(i)] for i in f.chessboard_ids]))
        assert np.abs(f.chessboard_px - expected).max() < 0.4
    (plain,) = observe([stream], cfg)  # without the map: no chessboard points, as before
    assert all(len(f.chessboard_ids) == 0 for f in plain.frames)


def _errors(res, truth):
    e = [pose_error(c.world_from_cam, truth.world_from_cam[c.name]) for c in res.cameras[1:]]
    return np.array([r for r, _ in e]), 1e3 * np.array([t for _, t in e])


def _rig_errors(seeds, n_frames, corner_sigma_px, chess_sigma_px):
    """Per use_chessboard: (rotation deg, translation mm) of every non-reference camera, the
    reports, and the number of simulated chessboard observations."""
    out = {False: ([], [], []), True: ([], [], [])}
    n_chess = []
    for seed in seeds:
        obs, truth = simulate_moving_target(
            MAP,
            ring_rig(4, seed),
            n_frames,
            seed,
            corner_sigma_px,
            chessboard_sigma_px=chess_sigma_px,
        )
        n_chess.append(sum(len(f.chessboard_ids) for o in obs for f in o.frames))
        for use in (False, True):
            res, rep = calibrate_moving(obs, MAP, MovingConfig(use_chessboard=use))
            r, t = _errors(res, truth)
            out[use][0].append(r)
            out[use][1].append(t)
            out[use][2].append((res, rep))
    return {u: (np.concatenate(v[0]), np.concatenate(v[1]), v[2]) for u, v in out.items()}, n_chess


def _rms_line(label, errs) -> str:
    return label + ", ".join(
        f"{'with' if u else 'without'} chessboard points: RMS {np.sqrt(np.mean(t**2)):.3f} mm "
        f"{np.sqrt(np.mean(r**2)):.4f} deg, max {t.max():.3f} mm {r.max():.4f} deg"
        for u, (r, t, _) in errs.items()
    )


def test_moving_charuco_rig_with_and_without_chessboard_points():
    """Same pixel noise on tag and chessboard corners (0.1 px per axis, as tests/test_moving.py):
    both within 1 mm / 0.05 deg, the points are used with their own sigma, and do not hurt."""
    errs, n_chess = _rig_errors(range(4), 60, 0.1, 0.1)
    print(_rms_line("\n4 seeds x 3 cameras, 0.1 / 0.1 px: ", errs))
    for use, (r, t, runs) in errs.items():
        assert np.all(t < 1.0) and np.all(r < 0.05), (use, t, r)
        for (res, rep), n in zip(runs, n_chess, strict=True):
            if use:
                assert rep.chessboard_points == n > 1000
                assert 0.08 < rep.chessboard_sigma_px < 0.12, rep.chessboard_sigma_px
                assert res.noise["chessboard_sigma_px"] == rep.chessboard_sigma_px
            else:
                assert rep.chessboard_points == 0 and rep.chessboard_sigma_px is None
            assert 0.08 < rep.corner_sigma_px < 0.12
    rms = {u: (np.sqrt(np.mean(t**2)), np.sqrt(np.mean(r**2))) for u, (r, t, _) in errs.items()}
    assert rms[True][0] <= rms[False][0] and rms[True][1] <= rms[False][1]


def test_chessboard_points_carry_a_distant_board():
    """Noise as measured on the rendered board at 2.2-2.8 m (tag cells < 4 px: no edge fit,
    ~0.68 px RMS; chessboard corners ~0.1 px RMS): 0.45 / 0.07 px per axis. The chessboard
    points keep every camera within 1 mm / 0.05 deg; the tag corners alone do not."""
    errs, _ = _rig_errors(range(3), 120, 0.45, 0.07)
    print(_rms_line("\n3 seeds x 3 cameras, 0.45 / 0.07 px: ", errs))
    r, t, runs = errs[True]
    assert np.all(t < 1.0) and np.all(r < 0.05), (t, r)
    for _, rep in runs:
        assert 0.06 < rep.chessboard_sigma_px < 0.08 and 0.4 < rep.corner_sigma_px < 0.5
    r0, t0, _ = errs[False]
    assert np.sqrt(np.mean(t**2)) < 0.5 * np.sqrt(np.mean(t0**2))


def test_a_map_without_boards_builds_the_same_graph():
    """The grid-board path is untouched: no chessboard factors, no second sigma."""
    from extcal_graph.sim.moving import grid_board_map

    board = grid_board_map()
    obs, truth = simulate_moving_target(board, ring_rig(4, 0), 40, 0)
    res, rep = calibrate_moving(obs, board, MovingConfig())
    assert rep.chessboard_points == 0 and "chessboard_sigma_px" not in res.noise
    assert all(len(f.chessboard_ids) == 0 for o in obs for f in o.frames)
    r, t = _errors(res, truth)
    assert np.all(t < 1.0) and np.all(r < 0.05)


def test_the_simulated_board_faces_the_cameras_with_its_printed_side():
    """OpenCV boards print on -z: the simulator turns them so the visible side is printed."""
    obs, truth = simulate_moving_target(MAP, ring_rig(3, 5), 30, 5, corner_sigma_px=0.0)
    ref_from_target = truth.world_from_target
    seen = 0
    for o in obs:
        cam = truth.world_from_cam[o.name]
        for f, T in zip(o.frames, ref_from_target, strict=True):
            if not len(f.ids):
                continue
            seen += 1
            normal = T[:3, :3] @ MAP.faces[0].normal
            to_cam = cam[:3, 3] - T[:3, 3]
            assert normal @ to_cam > 0
    assert seen > 20


def test_sigma_is_honest_with_chessboard_points():
    """6 seeds x 3 cameras, 0.1 px on tag and chessboard corners: the true translation error lies
    within 3 reported sigmas on >= 95 % of the axes and RMS(error / sigma) is near 1."""
    ratios = []
    for seed in range(6):
        obs, truth = simulate_moving_target(
            MAP, ring_rig(4, seed), 40, seed, 0.1, chessboard_sigma_px=0.1
        )
        res, rep = calibrate_moving(obs, MAP, MovingConfig(use_chessboard=True))
        assert rep.chessboard_points > 500
        for c in res.cameras[1:]:
            err_mm = (c.world_from_cam[:3, 3] - truth.world_from_cam[c.name][:3, 3]) * 1e3
            ratios.append(err_mm / c.marginal.sigma_trans_mm)
    ratios = np.array(ratios)
    rms = np.sqrt(np.mean(ratios**2, axis=0))
    print(f"\nRMS(error / sigma) per axis {np.round(rms, 2)}")
    assert np.mean(np.abs(ratios) < 3) >= 0.95
    assert np.all((rms > 0.5) & (rms < 2.0)), rms
