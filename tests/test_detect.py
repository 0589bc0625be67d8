"""Tag detection and the edge-line corner refinement, against the simulator's true corners."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from extcal_graph.camera import PinholeIntrinsics, zed2i_1080p
from extcal_graph.detect import (
    CORNER_APRILTAG,
    CORNER_EDGES,
    CORNER_OPENCV,
    DetectConfig,
    TagDetections,
    TagTracker,
    apriltag_corners,
    detect_tags,
    dictionary_names,
    quad_area,
)
from extcal_graph.detect.noise import corner_sigma_px, detection_sigmas_px, view_cos_from_quad
from extcal_graph.detect.tone import (
    BORDER_GAMMAS,
    INK_TO_PAPER,
    gamma_from_border,
    gamma_from_levels,
)
from extcal_graph.errors import ConfigError
from extcal_graph.markers import box_marker_map
from extcal_graph.sim import SimConfig, default_rig, simulate_session

GOAL_RMS_PX = 0.15


def _session(seed: int, scale: float = 1.0, dictionary: str = "DICT_APRILTAG_36h11"):
    mm = box_marker_map()
    rig = default_rig(mm, 4, seed, intrinsics=zed2i_1080p().scaled(scale))
    cfg = SimConfig(n_frames=2, seed=seed, with_depth=False, dictionary=dictionary)
    return simulate_session(mm, rig, cfg)


def _views(session) -> list[tuple[np.ndarray, dict[int, np.ndarray]]]:
    """(first image, true corners by id) per camera."""
    out = []
    for st in session.streams:
        frame = next(iter(st.frames()))
        out.append((frame.image, session.truth.corners_px[st.name]))
    return out


def _errors(det: TagDetections, truth: dict[int, np.ndarray]) -> np.ndarray:
    """(M*4,) corner error lengths; every detected id must be a true, fully visible tag."""
    assert set(int(i) for i in det.ids) <= set(truth), (det.ids, sorted(truth))
    return np.concatenate(
        [
            np.linalg.norm(c - truth[int(i)], axis=1)
            for i, c in zip(det.ids, det.corners_px, strict=True)
        ]
    )


def _rms(e: np.ndarray) -> float:
    return float(np.sqrt(np.mean(e**2)))


@pytest.fixture(scope="module")
def full_res_views():
    """Default rig (ZED 2i 1080p, 2-3 m, SimConfig defaults), two seeds: 8 cameras."""
    return _views(_session(0)) + _views(_session(1))


def test_edges_meet_goal_and_beat_subpix_on_default_rig(full_res_views):
    errs = {"subpix": [], "edges": []}
    n_true = n_found = 0
    refined, residuals = [], []
    for image, truth in full_res_views:
        for method in errs:
            det = detect_tags(image, DetectConfig(refinement=method))
            errs[method].append(_errors(det, truth))  # right ids only, nothing else
            if method == "edges":
                n_true += len(truth)
                n_found += len(det)
                refined.append(det.corner_refined.reshape(-1))
                residuals.append(det.edge_residual_px.reshape(-1))
                assert np.all((det.edge_sigma_px > 0.5) & (det.edge_sigma_px < 1.1))
                assert not det.inverted.any()
    assert n_true >= 20 and n_found >= 0.95 * n_true
    assert np.concatenate(refined).mean() >= 0.95
    assert np.nanmax(np.concatenate(residuals)) < 0.2
    sub, edg = (np.concatenate(errs[m]) for m in ("subpix", "edges"))
    assert _rms(edg) <= GOAL_RMS_PX, _rms(edg)
    assert _rms(edg) < 0.5 * _rms(sub), (_rms(edg), _rms(sub))


def test_inverted_tags_found_with_auto(full_res_views):
    image, truth = full_res_views[0]
    negative = cv2.bitwise_not(image)  # white-on-black tags on a black quiet zone
    det = detect_tags(negative, DetectConfig(inverted="auto"))
    assert sorted(int(i) for i in det.ids) == sorted(truth)
    assert det.inverted.all() and det.refined.all()
    assert _rms(_errors(det, truth)) <= GOAL_RMS_PX
    assert len(detect_tags(negative, DetectConfig(inverted="false"))) == 0
    assert sorted(detect_tags(negative, DetectConfig(inverted=True)).ids) == sorted(truth)
    # A normal image under "auto" gives the tags once each, at the outer square.
    det = detect_tags(image, DetectConfig(inverted="auto"))
    assert sorted(int(i) for i in det.ids) == sorted(truth) and not det.inverted.any()


def test_other_dictionary_half_resolution():
    """DICT_4X4_1000 at 960x540: tags of 40-120 px, some seen at grazing angles."""
    views = _views(_session(2, scale=0.5, dictionary="DICT_4X4_1000"))
    cfg = DetectConfig(dictionary="DICT_4X4_1000")
    errs, errs_sub, flags = [], [], []
    for image, truth in views:
        det = detect_tags(image, cfg)
        assert sorted(int(i) for i in det.ids) == sorted(truth)
        errs.append(_errors(det, truth))
        flags.append(det.corner_refined.reshape(-1))
        np.testing.assert_array_equal(det.refined, det.corner_refined.all(axis=1))
        sub = detect_tags(image, DetectConfig(dictionary="DICT_4X4_1000", refinement="subpix"))
        errs_sub.append(_errors(sub, truth))
        assert len(detect_tags(image, DetectConfig())) == 0  # 36h11 sees no 4x4 tags
    e, e_sub, ok = np.concatenate(errs), np.concatenate(errs_sub), np.concatenate(flags)
    assert ok.mean() >= 0.8
    assert _rms(e[ok]) <= GOAL_RMS_PX, _rms(e[ok])
    assert _rms(e) < _rms(e_sub)


def test_lens_distortion_handled_with_intrinsics():
    """k1 = -0.3 at 960x540, cameras 1.2-1.5 m away: tag edges are visibly curved."""
    intr = PinholeIntrinsics(
        1920, 1080, 1066.0, 1066.0, 959.5, 539.5, np.array([-0.3, 0.1, 0.0, 0.0, 0.0])
    ).scaled(0.5)
    mm = box_marker_map()
    rig = default_rig(mm, 2, 3, intrinsics=intr, distance_range_m=(1.2, 1.5))
    session = simulate_session(mm, rig, SimConfig(n_frames=1, seed=3, with_depth=False))
    with_k, without_k, ok = [], [], []
    for image, truth in _views(session):
        det = detect_tags(image, DetectConfig(), intrinsics=intr)
        assert len(det) >= 2  # (a grazing side face may be missed by OpenCV)
        with_k.append(_errors(det, truth))
        ok.append(det.corner_refined.reshape(-1))
        without_k.append(_errors(detect_tags(image, DetectConfig()), truth))
    e, e_straight, ok = np.concatenate(with_k), np.concatenate(without_k), np.concatenate(ok)
    assert ok.mean() >= 0.8
    assert _rms(e[ok]) <= GOAL_RMS_PX, _rms(e[ok])
    assert _rms(e) < 0.5 * _rms(e_straight)


def test_opencv_methods_run_and_match_truth_roughly(full_res_views):
    image, truth = full_res_views[1]
    for method in ("none", "subpix", "contour"):
        det = detect_tags(cv2.cvtColor(image, cv2.COLOR_GRAY2BGR), DetectConfig(refinement=method))
        assert sorted(int(i) for i in det.ids) == sorted(truth)
        assert _errors(det, truth).max() < 6.0
        assert not det.refined.any() and np.isnan(det.edge_residual_px).all()
    # APRILTAG refinement is slow at 1080p: run it on a crop around one tag.
    tag_id, corners = next(iter(truth.items()))
    x0, y0 = np.floor(corners.min(axis=0)).astype(int) - 40
    x1, y1 = np.ceil(corners.max(axis=0)).astype(int) + 40
    x0, y0 = max(x0, 0), max(y0, 0)
    det = detect_tags(image[y0:y1, x0:x1], DetectConfig(refinement="apriltag"))
    assert tag_id in det.ids.tolist()
    k = det.ids.tolist().index(tag_id)
    assert np.linalg.norm(det.corners_px[k] + [x0, y0] - corners, axis=1).max() < 3.0


def test_grey_and_bgr_give_the_same_result(full_res_views):
    image, _ = full_res_views[2]
    a = detect_tags(image)
    b = detect_tags(cv2.cvtColor(image, cv2.COLOR_GRAY2BGR))
    np.testing.assert_array_equal(a.ids, b.ids)
    np.testing.assert_allclose(a.corners_px, b.corners_px, atol=1e-9)


def test_no_tags_gives_an_empty_result():
    rng = np.random.default_rng(3)
    for image in (
        np.zeros((480, 640), np.uint8),
        rng.integers(0, 256, (480, 640), dtype=np.uint8),
        np.full((5, 7, 3), 200, np.uint8),
    ):
        det = detect_tags(image)
        assert len(det) == 0
        assert det.corners_px.shape == (0, 4, 2) and det.ids.shape == (0,)
        assert det.image_shape == image.shape[:2]
    with pytest.raises(ValueError):
        detect_tags(np.zeros((10, 10), np.float32))


def _crop_at(image: np.ndarray, corners: np.ndarray, side: str, offset_px: float):
    """Crop whose `side` border lies offset_px outside the tag's extreme corner on that side
    (negative: through the tag). Returns the crop and its (x0, y0) origin."""
    h, w = image.shape[:2]
    x0, y0, x1, y1 = 0, 0, w, h
    if side == "left":
        x0 = int(np.floor(corners[:, 0].min() - offset_px))
    elif side == "right":
        x1 = int(np.ceil(corners[:, 0].max() + offset_px))
    elif side == "top":
        y0 = int(np.floor(corners[:, 1].min() - offset_px))
    else:
        y1 = int(np.ceil(corners[:, 1].max() + offset_px))
    return image[y0:y1, x0:x1], np.array([x0, y0], dtype=float)


def test_tag_cut_by_or_touching_the_border(full_res_views):
    image, truth = full_res_views[3]
    found = 0
    for (tag_id, corners), side in zip(truth.items(), ("left", "right", "top"), strict=False):
        # Cut through the middle of the tag: no crash; if the tag is still reported its
        # corners are not made worse than OpenCV's.
        crop, origin = _crop_at(image, corners, side, -0.3 * np.ptp(corners[:, 0]))
        det = detect_tags(crop)
        assert np.all(np.isfinite(det.corners_px))
        assert tag_id not in det.ids.tolist()
        # Border just outside the black square (the quiet zone is cut): the tag is found and
        # its corners are good; edges without room fall back to OpenCV's corners.
        for offset in (4.0, 1.5, 0.5):
            crop, origin = _crop_at(image, corners, side, offset)
            det = detect_tags(crop)
            if tag_id not in det.ids.tolist():
                assert offset < 4.0  # OpenCV drops tags that touch the border
                continue
            found += 1
            k = det.ids.tolist().index(tag_id)
            err = np.linalg.norm(det.corners_px[k] + origin - corners, axis=1)
            assert err.max() < 2.0, (tag_id, side, offset, err)
    assert found >= 3


def test_tiny_tags_fall_back_to_corrected_apriltag(full_res_views):
    image, truth = full_res_views[4]
    f = 0.12
    small = cv2.resize(image, None, fx=f, fy=f, interpolation=cv2.INTER_AREA)
    truth_small = {i: (c + 0.5) * f - 0.5 for i, c in truth.items()}  # pixel centres at integers
    sub = detect_tags(small, DetectConfig(refinement="subpix"))
    det = detect_tags(small, DetectConfig(edge_min_cell_px=4.0))
    old = detect_tags(small, DetectConfig(edge_min_cell_px=4.0, edge_fallback="subpix"))
    np.testing.assert_array_equal(sub.ids, det.ids)
    tiny = np.sqrt(det.area_px) / 8 < 4.0
    assert tiny.any()
    assert not det.refined[tiny].any() and np.isnan(det.edge_residual_px[tiny]).all()
    np.testing.assert_array_equal(old.corners_px[tiny], sub.corners_px[tiny])
    assert (old.corner_method[tiny] == CORNER_OPENCV).all()
    assert (det.corner_method[tiny] == CORNER_APRILTAG).all()
    e_at = _errors(det.select(tiny), truth_small)
    e_sub = _errors(sub.select(tiny), truth_small)
    assert _rms(e_at) < 0.8 * _rms(e_sub), (_rms(e_at), _rms(e_sub))


def test_apriltag_fallback_retries_tiny_tags_upsampled(full_res_views):
    """Tags of ~2 px cells that OpenCV's APRILTAG quad fit does not take in the plain crop
    (found by a scan of these views; SUBPIX was kept for them before) come back from the crop
    upsampled 2x, their corners mapped back exactly, and beat SUBPIX."""
    cfg = DetectConfig()
    e_at, e_sub = [], []
    for view, f, tag_id in ((2, 0.08, 23), (4, 0.10, 22), (7, 0.10, 23)):
        image, truth = full_res_views[view]
        small = cv2.resize(image, None, fx=f, fy=f, interpolation=cv2.INTER_AREA)
        sub = detect_tags(small, DetectConfig(refinement="subpix"))
        c = sub.corners_px[sub.ids.tolist().index(tag_id)]
        assert np.sqrt(quad_area(c)) / 8 < 2.5  # cells of ~2 px
        at = apriltag_corners(small, c, tag_id, False, cfg)
        assert at is not None, (view, f, tag_id)
        true_small = (truth[tag_id] + 0.5) * f - 0.5
        e_at.append(at - true_small)
        e_sub.append(c - true_small)
    assert _rms(np.concatenate(e_at)) < 0.5 * _rms(np.concatenate(e_sub))


def test_previous_roi_search_and_tracker(full_res_views):
    image, truth = full_res_views[5]
    full = detect_tags(image)
    again = detect_tags(image, previous=full)
    np.testing.assert_array_equal(np.sort(again.ids), np.sort(full.ids))
    a = full.select(np.argsort(full.ids))
    b = again.select(np.argsort(again.ids))
    np.testing.assert_allclose(a.corners_px, b.corners_px, atol=0.03)
    assert _rms(_errors(again, truth)) <= GOAL_RMS_PX

    tracker = TagTracker(DetectConfig(), full_every=3)
    blank = np.full_like(image, 128)
    sequence = [image, image, image, image, blank, image]
    found = [sorted(int(i) for i in tracker.detect(img).ids) for img in sequence]
    assert found == [sorted(truth)] * 4 + [[]] + [sorted(truth)]


def test_config_validation():
    with pytest.raises(ConfigError):
        DetectConfig(refinement="magic")
    with pytest.raises(ConfigError):
        DetectConfig(dictionary="DICT_NOPE")
    with pytest.raises(ConfigError):
        DetectConfig(inverted="sometimes")
    with pytest.raises(ConfigError):
        DetectConfig(edge_fallback="magic")
    assert DetectConfig(inverted=False).inverted == "false"
    assert DetectConfig(refinement="SUBPIX").refinement == "subpix"
    assert "DICT_4X4_1000" in dictionary_names()
    assert hash(DetectConfig()) == hash(DetectConfig())


def test_gamma_from_border_finds_the_zero_of_the_median_bias():
    gs = np.asarray(BORDER_GAMMAS)
    rows = np.stack([0.3 * (gs - 2.1) + e for e in (-0.05, 0.0, 0.02, 0.04, 9.0)])
    assert gamma_from_border(rows) == pytest.approx(2.1 - 0.02 / 0.3, abs=1e-9)  # the median
    rows[0, 3] = np.nan  # a tag without every gamma is left out
    assert gamma_from_border(rows) == pytest.approx(2.1 - 0.03 / 0.3, abs=1e-9)
    assert np.isnan(gamma_from_border(rows[:0]))  # no tag
    assert gamma_from_border(rows + 5.0) == 1.0  # no zero on the grid: the nearer end


def test_gamma_from_levels_inverts_the_ink_to_paper_ratio():
    light = np.linspace(120.0, 230.0, 20)
    for g in (1.0, 1.8, 2.6):
        dark = light * INK_TO_PAPER ** (1.0 / g)
        assert gamma_from_levels(dark, light) == pytest.approx(g, abs=1e-9)
    assert np.isnan(gamma_from_levels(light[:3] * 0.3, light[:3]))  # too few edges
    with pytest.raises(ConfigError):
        DetectConfig(edge_gamma="sometimes")
    assert DetectConfig(edge_gamma="AUTO").edge_gamma == "auto"


def test_auto_gamma_on_linear_and_encoded_images(full_res_views):
    """The simulator renders linear light (ink 0.05, paper 0.85) on a pedestal of 12 grey
    levels: auto finds ~1 with and without the pedestal (from the border widths; the black and
    white levels alone read the pedestal as gamma ~1.4) and keeps the accuracy; gamma-encoded
    with 1/2.2 it finds ~2.2 and removes most of the error that edge_gamma=1 leaves."""
    auto = DetectConfig(edge_gamma="auto")
    for image, truth in full_res_views[:2]:
        det = detect_tags(image, auto)
        assert abs(det.edge_gamma - 1.0) < 0.1, det.edge_gamma
        assert _rms(_errors(det, truth)) <= GOAL_RMS_PX
    lut = np.clip(np.round(255.0 * (np.arange(256) / 255.0) ** (1.0 / 2.2)), 0, 255)
    no_pedestal = np.clip(np.round((np.arange(256) - 12.0) * 255.0 / 243.0), 0, 255)
    encoded = []
    for image, truth in full_res_views[:2]:
        linear = no_pedestal[image].astype(np.uint8)
        det = detect_tags(linear, auto)
        assert abs(det.edge_gamma - 1.0) < 0.15, det.edge_gamma
        assert _rms(_errors(det, truth)) <= GOAL_RMS_PX
        enc = lut[linear].astype(np.uint8)
        encoded.append(enc)
        det = detect_tags(enc, auto)
        assert abs(det.edge_gamma - 2.2) < 0.35, det.edge_gamma
        lin = detect_tags(enc, DetectConfig(edge_gamma=1.0, edge_offset_px=0.0))
        assert _rms(_errors(det, truth)) < 0.7 * _rms(_errors(lin, truth))
    tracker = TagTracker(auto, full_every=1)
    for enc in encoded:
        tracker.detect(enc)
    assert abs(tracker.gamma - 2.2) < 0.35


def test_border_correction_removes_the_tone_curve_bias(full_res_views):
    """Gamma-encoded (1/2.2) images fitted as if linear (edge_gamma=1): every black square is
    seen too small by a fraction of the blur. The tag's one-cell border measures that bias
    (edge_bias_px < 0) and removing it takes most of the error away on the face-on tags (the
    largest of each view; on steep views only part of it: docs/detection.md); on the linear
    images the measured bias is near 0 and the accuracy stays."""
    lut = np.clip(np.round(255.0 * (np.arange(256) / 255.0) ** (1.0 / 2.2)), 0, 255)
    no_pedestal = np.clip(np.round((np.arange(256) - 12.0) * 255.0 / 243.0), 0, 255)
    off = DetectConfig(edge_gamma=1.0, edge_border_correction=False, edge_offset_px=0.0)
    on = DetectConfig(edge_gamma=1.0, edge_border_correction=True)
    e_off, e_on, b_enc, b_lin, e_lin = [], [], [], [], []
    for image, truth in full_res_views[:4]:
        linear = no_pedestal[image].astype(np.uint8)
        enc = lut[linear].astype(np.uint8)
        det = detect_tags(enc, off)
        e_off.append(_errors(det, truth).reshape(-1, 4)[np.argmax(det.area_px)])
        det = detect_tags(enc, on)
        e_on.append(_errors(det, truth).reshape(-1, 4)[np.argmax(det.area_px)])
        b_enc.append(det.edge_bias_px[det.refined])
        det = detect_tags(linear, on)
        e_lin.append(_errors(det, truth))
        b_lin.append(det.edge_bias_px[det.refined])
    assert np.nanmedian(np.concatenate(b_enc)) < -0.2
    assert abs(np.nanmedian(np.concatenate(b_lin))) < 0.03
    assert _rms(np.concatenate(e_off)) > 0.3
    assert _rms(np.concatenate(e_on)) < 0.25 * _rms(np.concatenate(e_off))
    assert _rms(np.concatenate(e_lin)) <= GOAL_RMS_PX


def test_camera_edge_offset_removes_what_the_tone_curve_leaves(full_res_views):
    """Gamma-encoded (1/2.2) images fitted with a wrong tone curve (edge_gamma=1): every black
    square is seen too small. TagTracker measures that shared edge offset from the tags' borders
    (edge_offset_px="auto"), fixes it after OFFSET_TAGS tags and removes the same offset from
    every refined corner; on linear images it measures ~0 and changes nothing that matters."""
    lut = np.clip(np.round(255.0 * (np.arange(256) / 255.0) ** (1.0 / 2.2)), 0, 255)
    no_pedestal = np.clip(np.round((np.arange(256) - 12.0) * 255.0 / 243.0), 0, 255)
    none = DetectConfig(edge_gamma=1.0, edge_offset_px=0.0)
    auto = DetectConfig(edge_gamma=1.0, edge_offset_px="auto")
    views = full_res_views[:4]
    for images, expect in (
        ([lut[no_pedestal[im].astype(np.uint8)].astype(np.uint8) for im, _ in views], "enc"),
        ([no_pedestal[im].astype(np.uint8) for im, _ in views], "lin"),
    ):
        tracker = TagTracker(auto, full_every=1)
        for _ in range(3):  # the offset is fixed after OFFSET_TAGS refined tags
            for im in images:
                tracker.detect(im)
        assert np.isfinite(tracker.edge_offset_px)
        e_none, e_auto = [], []
        for im, (_, truth) in zip(images, views, strict=True):
            e_none.append(_errors(detect_tags(im, none), truth))
            det = tracker.detect(im)
            assert det.edge_offset_px == tracker.edge_offset_px  # one value for the camera
            e_auto.append(_errors(det, truth))
        r_none, r_auto = _rms(np.concatenate(e_none)), _rms(np.concatenate(e_auto))
        if expect == "enc":
            assert tracker.edge_offset_px < -0.15, tracker.edge_offset_px
            assert r_none > 0.3
            assert r_auto < 0.5 * r_none, (r_auto, r_none)
        else:
            assert abs(tracker.edge_offset_px) < 0.03, tracker.edge_offset_px
            assert r_auto <= GOAL_RMS_PX
    with pytest.raises(ConfigError, match="edge_offset_px"):
        DetectConfig(edge_offset_px="sometimes")
    with pytest.raises(ConfigError, match="edge_offset_px"):
        DetectConfig(edge_offset_px=3.0)
    assert DetectConfig(edge_offset_px="Auto").edge_offset_px == "auto"
    assert DetectConfig(edge_offset_px="0.1").edge_offset_px == 0.1


def test_corner_sigmas_follow_method_cell_angle_and_blur(full_res_views):
    edges = corner_sigma_px(CORNER_EDGES, 6.0, 1.0, 0.45)
    assert 0.1 < edges < 0.2  # per axis, from ~0.2 px radial on real webcams
    assert corner_sigma_px(CORNER_APRILTAG, 6.0, 1.0) > edges
    assert corner_sigma_px(CORNER_OPENCV, 6.0, 1.0) > corner_sigma_px(CORNER_APRILTAG, 6.0, 1.0)
    assert corner_sigma_px(CORNER_EDGES, 4.5, 1.0, 0.45) > edges  # small cells
    assert corner_sigma_px(CORNER_EDGES, 6.0, np.cos(np.radians(70)), 0.45) > edges  # steep
    assert corner_sigma_px(CORNER_EDGES, 6.0, 1.0, 0.9) > edges  # blurred
    s = corner_sigma_px(np.array([CORNER_EDGES, CORNER_APRILTAG]), np.array([6.0, 3.0]), 1.0)
    assert s.shape == (2,) and s[1] > s[0]
    with pytest.raises(ValueError):
        corner_sigma_px(7, 6.0, 1.0)
    image, _ = full_res_views[0]
    det = detect_tags(image)
    sig = detection_sigmas_px(det, 8)
    assert sig.shape == (len(det), 4) and np.all(sig > 0)
    np.testing.assert_allclose(
        view_cos_from_quad(np.array([[0, 0], [4, 0], [4, 2], [0, 2.0]])), 0.5
    )
