"""The simulated rig against independent geometry: corners, depth, noise model, clocks."""

from __future__ import annotations

import json
from dataclasses import replace

import cv2
import numpy as np
import pytest
from scipy.optimize import least_squares

from extcal_graph.camera import zed2i_1080p
from extcal_graph.markers import MarkerFace, MarkerMap, box_marker_map, tag_corners_on_face
from extcal_graph.sim import (
    RigSpec,
    SimConfig,
    SimTruth,
    camera_looking_at,
    default_rig,
    make_scene,
    render_stereo_frames,
    render_view,
    simulate_session,
    spare_print_distractor,
)
from extcal_graph.sim.edgefit import rendered_corner_offsets

HALF = zed2i_1080p().scaled(0.5)
QUIET = dict(  # depth without noise, outliers or holes
    depth_noise_static_k=0.0,
    depth_noise_temporal_k=0.0,
    depth_outlier_fraction=0.0,
    depth_hole_fraction=0.0,
)


@pytest.fixture(scope="module")
def box():
    return box_marker_map()


# ----------------------------------------------------------------------------- geometry


def test_rendered_corners_match_projected_truth(box):
    """Unblurred, noiseless renders: corners found from the straight AA edges (sim.edgefit: only
    the rough corner position is given, the image decides) lie within 0.05 px of cv2.projectPoints
    of the map's corners (supersample 12, so the AA quantisation is small)."""
    errors = []
    for seed in (0, 1):
        rig = default_rig(box, n_cameras=4, seed=seed, intrinsics=HALF)
        cfg = SimConfig(n_frames=1, seed=seed, with_depth=False)
        truth = simulate_session(box, rig, cfg).truth
        scene = make_scene(box, rig, cfg)
        for cam in rig.cameras:
            view = render_view(scene, cam.intrinsics, cam.world_from_cam, supersample=12)
            errors.append(rendered_corner_offsets(view.linear, truth.corners_px[cam.name]))
    errors = np.concatenate(errors)
    dist = np.linalg.norm(errors, axis=1)
    assert dist.size >= 30
    assert dist.max() < 0.05, f"max corner offset {dist.max():.3f} px"
    # No systematic shift either (a pixel-convention slip would show here first).
    assert np.all(np.abs(errors.mean(axis=0)) < 0.01), errors.mean(axis=0)


def test_render_anti_aliasing_is_chosen_from_the_lens(box):
    """render_view with no supersample: a pinhole render is exactly the 3 x 3 one (unchanged), an
    equidistant fisheye's is 7 x 7, whose edge pixels lie within 0.04 px RMS of a 24 x 24
    reference render (value error / reference gradient; measured 0.025-0.029 px by off-axis bin
    on the full-size rig against 0.085-0.093 px at 3 x 3, scripts/measure_render_aa.py)."""
    from extcal_graph.camera import LENS_PINHOLE, fisheye_1080p
    from extcal_graph.sim.render import default_supersample

    rig = default_rig(box, n_cameras=1, seed=1, intrinsics=HALF)
    scene = make_scene(box, rig, SimConfig(n_frames=1, seed=1))
    cam = rig.cameras[0]
    pin = render_view(scene, cam.intrinsics, cam.world_from_cam)
    pin3 = render_view(scene, cam.intrinsics, cam.world_from_cam, supersample=3)
    assert cam.intrinsics.lens == LENS_PINHOLE
    assert np.array_equal(pin.linear, pin3.linear)

    fish = fisheye_1080p().scaled(0.5)
    assert default_supersample(fish) == 7
    shift = {}
    ref = render_view(scene, fish, cam.world_from_cam, supersample=24)
    gy, gx = np.gradient(ref.linear.astype(np.float64))
    grad = np.hypot(gx, gy)
    sel = ref.supersampled & (grad > 0.05)
    assert sel.sum() > 500
    for n in (3, None):
        view = render_view(scene, fish, cam.world_from_cam, supersample=n)
        d = np.abs(view.linear.astype(np.float64) - ref.linear)[sel] / grad[sel]
        shift[n] = float(np.sqrt(np.mean(d**2)))
    assert shift[None] < 0.04, shift
    assert shift[3] > 2.0 * shift[None], shift


def test_truth_corners_are_independent_projections(box):
    rig = default_rig(box, n_cameras=2, seed=3, intrinsics=HALF)
    truth = simulate_session(box, rig, SimConfig(n_frames=1, with_depth=False)).truth
    cam = rig.cameras[0]
    cw = np.linalg.inv(cam.world_from_cam)
    for marker_id, uv in truth.corners_px[cam.name].items():
        pc = box.corners_by_id()[marker_id] @ cw[:3, :3].T + cw[:3, 3]
        K = cam.intrinsics.K
        manual = (pc[:, :2] / pc[:, 2:3]) * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]
        np.testing.assert_allclose(uv, manual, atol=1e-9)
    # Each camera sees the top tag and at least one side tag.
    for name, tags in truth.corners_px.items():
        assert 23 in tags and len(tags) >= 2, (name, sorted(tags))


# ----------------------------------------------------------------------------- depth


def _plane_in_cam(cam, corners_world: np.ndarray) -> tuple[np.ndarray, float]:
    cw = np.linalg.inv(cam.world_from_cam)
    pc = corners_world @ cw[:3, :3].T + cw[:3, 3]
    n = np.cross(pc[1] - pc[0], pc[3] - pc[0])
    n /= np.linalg.norm(n)
    return n, float(n @ pc[0])


def test_depth_equals_analytic_z_times_scale(box):
    rig = default_rig(box, n_cameras=2, seed=0, intrinsics=HALF)
    rig.cameras[1].depth_scale = 1.03
    session = simulate_session(box, rig, SimConfig(n_frames=1, **QUIET))
    checked = 0
    for cam, stream in zip(rig.cameras, session.streams, strict=True):
        depth = stream.frame_list[0].depth_m
        for marker_id, uv in session.truth.corners_px[cam.name].items():
            n, d0 = _plane_in_cam(cam, box.corners_by_id()[marker_id])
            # Pixel centres on a grid inside the tag (its centre included).
            centre = uv.mean(axis=0)
            for w in np.linspace(0.0, 0.6, 4):
                for corner in uv:
                    u, v = np.round(centre + w * (corner - centre)).astype(int)
                    ray = np.linalg.solve(cam.intrinsics.K, [u, v, 1.0])
                    z_true = d0 / float(n @ ray)
                    assert depth[v, u] == pytest.approx(cam.depth_scale * z_true, rel=2e-6)
                    checked += 1
    assert checked > 50


def test_depth_through_lens_distortion():
    """Distorted camera: the depth at a pixel centre is the Z of the plane point that
    cv2.projectPoints (with distortion) sends to that pixel centre."""
    intr = replace(HALF, distortion=np.array([-0.12, 0.03, 0.001, -0.0005, 0.0]))
    marker_map = box_marker_map()
    cam = camera_looking_at("dist", [1.6, -1.2, 1.0], [0.0, 0.0, 0.0], intr)
    rig = RigSpec([cam], floor_offset_m=-0.3)
    session = simulate_session(marker_map, rig, SimConfig(n_frames=1, **QUIET))
    depth = session.stream("dist").frame_list[0].depth_m
    cw = np.linalg.inv(cam.world_from_cam)
    rvec, _ = cv2.Rodrigues(cw[:3, :3])
    checked = 0
    for marker_id in session.truth.corners_px["dist"]:
        c = marker_map.corners_by_id()[marker_id]
        origin, ex, ey = c[0], c[1] - c[0], c[3] - c[0]
        for a, b in [(0.5, 0.5), (0.2, 0.3), (0.8, 0.7), (0.1, 0.9)]:
            # A pixel centre near the tag point (a, b), then the plane point that projects there.
            guess = origin + a * ex + b * ey
            p = cv2.projectPoints(guess[None], rvec, cw[:3, 3], intr.K, intr.distortion)[0]
            u, v = np.round(p.reshape(2)).astype(int)

            def resid(ab, u=u, v=v, origin=origin, ex=ex, ey=ey):
                X = origin + ab[0] * ex + ab[1] * ey
                q = cv2.projectPoints(X[None], rvec, cw[:3, 3], intr.K, intr.distortion)[0]
                return q.reshape(2) - [u, v]

            ab = least_squares(resid, [a, b], xtol=1e-14, ftol=1e-14).x
            X = origin + ab[0] * ex + ab[1] * ey
            z = float((cw[:3, :3] @ X + cw[:3, 3])[2])
            assert depth[v, u] == pytest.approx(z, rel=1e-5)
            checked += 1
    assert checked >= 8


def test_depth_noise_grows_with_z_squared_and_is_part_static(box):
    rig = default_rig(box, n_cameras=1, seed=2, intrinsics=HALF)
    cfg = SimConfig(n_frames=2, depth_outlier_fraction=0.0, depth_hole_fraction=0.0)
    session = simulate_session(box, rig, cfg)
    cam = rig.cameras[0]
    z = render_view(make_scene(box, rig, cfg), cam.intrinsics, cam.world_from_cam).depth_z_m
    f0, f1 = session.streams[0].frame_list
    ok = np.isfinite(f0.depth_m) & np.isfinite(z) & (z < 6.0)
    z2 = z[ok].astype(float) ** 2
    total = (f0.depth_m[ok] - z[ok]) / z2  # in units of z^2: sigma should be k_total
    k_total = np.hypot(cfg.depth_noise_static_k, cfg.depth_noise_temporal_k)
    assert np.std(total) == pytest.approx(k_total, rel=0.05)
    diff = (f1.depth_m[ok] - f0.depth_m[ok]) / z2  # static part cancels
    assert np.std(diff) == pytest.approx(np.sqrt(2) * cfg.depth_noise_temporal_k, rel=0.05)


def test_confidence_convention(box):
    rig = default_rig(box, n_cameras=1, seed=1, intrinsics=HALF)
    cfg = SimConfig(n_frames=1)
    session = simulate_session(box, rig, cfg)
    cam = rig.cameras[0]
    z = render_view(make_scene(box, rig, cfg), cam.intrinsics, cam.world_from_cam).depth_z_m
    f = session.streams[0].frame_list[0]
    d, c = f.depth_m, f.confidence
    assert c.dtype == np.float32 and d.dtype == np.float32
    assert c.min() >= 1.0 and c.max() <= 100.0
    measured = np.isfinite(d) & np.isfinite(z)
    rel = np.abs(d[measured] / z[measured] - 1.0)
    outlier = rel > 0.05
    assert 0.01 < outlier.mean() < 0.03  # ~2 % of the pixels
    flagged = (c[measured][outlier] > 50).mean()
    assert 0.9 < flagged < 0.97  # most, not all, outliers flagged
    good = c[measured][~outlier]
    assert (good > 50).mean() < 0.001 and 5.0 <= np.median(good) <= 30.0
    holes = np.isnan(d)
    assert 0.02 < holes.mean() < 0.06 and np.all(c[holes] == 100.0)
    assert np.all(c[np.isinf(d)] == 100.0)  # background: +inf, no confidence


# ----------------------------------------------------------------------------- session


def _tiny_rig(box, n=2, seed=0):
    return default_rig(box, n_cameras=n, seed=seed, intrinsics=zed2i_1080p().scaled(0.25))


def test_deterministic_by_seed(box):
    def run(seed):
        cfg = SimConfig(n_frames=2, seed=seed)
        return simulate_session(box, _tiny_rig(box), cfg)

    a, b, c = run(5), run(5), run(6)
    for sa, sb, sc in zip(a.streams, b.streams, c.streams, strict=True):
        for fa, fb, fc in zip(sa.frame_list, sb.frame_list, sc.frame_list, strict=True):
            np.testing.assert_array_equal(fa.image, fb.image)
            np.testing.assert_array_equal(fa.depth_m, fb.depth_m)  # NaNs equal in place
            np.testing.assert_array_equal(fa.confidence, fb.confidence)
            assert fa.timestamp_ns == fb.timestamp_ns
            assert not np.array_equal(fa.image, fc.image)
        # Frames differ by fresh noise only.
        i0, i1 = (f.image.astype(int) for f in sa.frame_list)
        assert 0 < np.mean(i0 != i1) and np.abs(i0 - i1).mean() < 3.0
    lazy = simulate_session(box, _tiny_rig(box), SimConfig(n_frames=2, seed=5, lazy=True))
    for sl, sa in zip(lazy.streams, a.streams, strict=True):
        for fl, fa in zip(sl.frames(), sa.frame_list, strict=True):
            np.testing.assert_array_equal(fl.image, fa.image)
    # Ground truth is not in the streams.
    assert not any(hasattr(s, "truth") or hasattr(s, "world_from_cam") for s in a.streams)


def test_timestamps_offsets_jitter_and_drops(box):
    rig = _tiny_rig(box, n=3)
    for k, cam in enumerate(rig.cameras):
        cam.time_offset_ns = 7_000_000 * k
    cfg = SimConfig(n_frames=200, with_depth=False, dropped_frame_fraction=0.2, noise_grey=0.0)
    session = simulate_session(box, rig, cfg)
    for cam, stream in zip(rig.cameras, session.streams, strict=True):
        idx = np.array([f.index for f in stream.frames()])
        ts = np.array([f.timestamp_ns for f in stream.frames()])
        assert list(idx) == session.truth.frame_numbers[cam.name]
        assert 0.7 < len(idx) / 200 < 0.9 and np.all(np.diff(idx) >= 1) and np.any(np.diff(idx) > 1)
        nominal = cfg.start_time_ns + cam.time_offset_ns + idx * cam.frame_period_ns
        jitter_ms = (ts - nominal) / 1e6
        assert abs(jitter_ms.mean()) < 0.25 and 0.8 < jitter_ms.std() < 1.2
        assert session.truth.time_offset_ns[cam.name] == cam.time_offset_ns
    exact = simulate_session(box, rig, replace(cfg, timestamp_jitter_ns=0.0, n_frames=5))
    f = list(exact.streams[2].frames())
    assert [x.timestamp_ns - cfg.start_time_ns for x in f] == [
        14_000_000 + x.index * 33_333_333 for x in f
    ]


def test_distractor_renders_and_is_detected(box):
    rig = default_rig(box, n_cameras=4, seed=0, intrinsics=HALF)
    spare = spare_print_distractor(box, rig)
    session = simulate_session(box, rig, SimConfig(n_frames=1, distractors=(spare,)))
    assert spare.marker_id in box.ids
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    det = cv2.aruco.ArucoDetector(
        cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11), params
    )
    seen = 0
    for stream in session.streams:
        expected = session.truth.distractor_corners_px[stream.name]
        if not expected:
            continue
        seen += 1
        corners, ids, _ = det.detectMarkers(stream.frame_list[0].image)
        found = [c.reshape(4, 2) for c, i in zip(corners, ids.ravel(), strict=True)]
        found = [c for c, i in zip(found, ids.ravel(), strict=True) if i == spare.marker_id]
        ((marker_id, truth_uv),) = expected
        err = min(np.abs(c - truth_uv).max() for c in found)
        assert marker_id == spare.marker_id and err < 1.5
        # The map's own tag with that id is still there too (a duplicate id in the image).
        if spare.marker_id in session.truth.corners_px[stream.name]:
            assert len(found) == 2
    assert seen >= 2


def test_generic_planar_map_and_stereo_pair():
    """A non-box map (one board, 2x2 tags) renders as a paper panel the detector reads; the
    stereo right image is shifted by the disparity fx * B / Z."""
    corners = []
    for cx in (-0.15, 0.15):
        for cz in (0.15, -0.15):
            corners.append(tag_corners_on_face([cx, 0.0, cz], [0, -1, 0], [0, 0, 1], 0.2))
    board = MarkerMap([MarkerFace("board", np.array([3, 4, 5, 6]), np.asarray(corners))])
    cam = camera_looking_at("c", [0.2, -1.8, 0.3], [0.0, 0.0, 0.0], HALF)
    rig = RigSpec([cam], floor_offset_m=-0.45)
    session = simulate_session(board, rig, SimConfig(n_frames=1, with_depth=False))
    assert sorted(session.truth.corners_px["c"]) == [3, 4, 5, 6]
    det = cv2.aruco.ArucoDetector(
        cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11),
        cv2.aruco.DetectorParameters(),
    )
    corners_px, ids, _ = det.detectMarkers(session.streams[0].frame_list[0].image)
    assert sorted(ids.ravel().tolist()) == [3, 4, 5, 6]
    for c, i in zip(corners_px, ids.ravel(), strict=True):
        assert np.abs(c.reshape(4, 2) - session.truth.corners_px["c"][int(i)]).max() < 2.0

    (pair,) = render_stereo_frames(board, rig, SimConfig(n_frames=1), baseline_m=0.12)
    z = float((np.linalg.inv(cam.world_from_cam) @ [0, 0, 0, 1])[2])
    expected = HALF.fx * 0.12 / z
    left, right = pair.left.astype(np.float32), pair.right.astype(np.float32)
    band = slice(HALF.height // 2 - 60, HALF.height // 2 + 60)
    shifts = np.arange(int(expected) - 8, int(expected) + 9)
    cost = [np.abs(left[band, 40 + s : -40] - right[band, 40 : -40 - s]).mean() for s in shifts]
    assert abs(shifts[int(np.argmin(cost))] - expected) <= 1.0
    assert pair.camera_name == "c" and pair.left.shape == (HALF.height, HALF.width)


def test_truth_json_roundtrip(box):
    rig = _tiny_rig(box, n=2)
    truth = simulate_session(box, rig, SimConfig(n_frames=2, with_depth=False)).truth
    back = SimTruth.from_json(json.loads(json.dumps(truth.to_json())))
    for name in truth.world_from_cam:
        np.testing.assert_allclose(back.world_from_cam[name], truth.world_from_cam[name])
        assert back.corners_px[name].keys() == truth.corners_px[name].keys()
        np.testing.assert_allclose(back.intrinsics[name].K, truth.intrinsics[name].K)
        for i, c in truth.corners_px[name].items():
            np.testing.assert_allclose(back.corners_px[name][i], c)
    assert back.floor_offset_m == pytest.approx(-0.3)
