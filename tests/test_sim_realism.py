"""The `real` simulator preset against its own truth: stated vs true intrinsics, tags off the map,
the tone curve the edge fit must estimate, corner errors at the real detector's level; and `ideal`
unchanged."""

from __future__ import annotations

import hashlib
import json
from dataclasses import replace

import cv2
import numpy as np
import pytest
from honesty_bands import check_honest, normalised_errors, rms_band

from extcal_graph.camera import zed2i_1080p
from extcal_graph.detect import DetectConfig, detect_tags
from extcal_graph.geometry import invert_pose, project_points
from extcal_graph.graph.calibrate import CalibrationConfig, calibrate_observations
from extcal_graph.graph.moving import MovingConfig, calibrate_moving
from extcal_graph.markers import box_marker_map
from extcal_graph.sim import SimConfig, SimTruth, default_rig, simulate_session
from extcal_graph.sim.moving import grid_board_map, ring_rig, simulate_moving_target
from extcal_graph.sim.observations import REAL_NOISE, ObservationNoise, simulate_observations
from extcal_graph.sim.realism import (
    IDEAL,
    REAL,
    perturbed_marker_map,
    realism_preset,
    stated_intrinsics_sigma,
    stated_marker_map,
    true_intrinsics,
)

HALF = zed2i_1080p().scaled(0.5)
MAP = box_marker_map()


@pytest.fixture(scope="module")
def box():
    return box_marker_map()


@pytest.fixture(scope="module")
def real_session(box):
    rig = default_rig(box, 4, 3)
    return simulate_session(box, rig, SimConfig(n_frames=2, seed=3, realism=REAL))


def test_ideal_is_the_simulator_before_realism(box):
    """`ideal` draws nothing: the arrays of a small session hash as they did before the realism
    presets existed (main 6a5b005)."""
    rig = default_rig(box, 2, 1, intrinsics=HALF)
    h = hashlib.sha256()
    for color in (False, True):
        s = simulate_session(box, rig, SimConfig(n_frames=2, seed=1, color=color, realism=IDEAL))
        for st in s.streams:
            for f in st.frames():
                for a in (f.image, f.depth_m, f.confidence):
                    h.update(np.ascontiguousarray(a).tobytes())
        h.update(json.dumps(s.truth.to_json(), sort_keys=True).encode())
        assert s.truth.realism is None
    assert h.hexdigest() == "cdd7c14ae11f6dad31d8401017f1eb65e9018a3dff3178e334417544d281cb56"


def test_unknown_preset_names_the_choices():
    with pytest.raises(ValueError, match="ideal, real"):
        realism_preset("perfect")


def test_streams_carry_stated_intrinsics_truth_the_drawn_ones(box, real_session):
    s = real_session
    stated = zed2i_1080p()
    df = []
    for st in s.streams:
        assert st.intrinsics.to_json() == stated.to_json()
        true = s.truth.intrinsics[st.name]
        df.append(true.fx / stated.fx - 1.0)
        assert true.fy / stated.fy == pytest.approx(true.fx / stated.fx, abs=1e-12)
        assert abs(true.cx - stated.cx) < 5 * REAL.principal_sigma_px
        assert (true.cx, true.cy) != (stated.cx, stated.cy)
    assert 0 < np.max(np.abs(df)) < 5 * REAL.focal_sigma_rel
    # the truth's corners are the true tags seen through the true intrinsics
    corners_m = {int(k): np.asarray(v) for k, v in s.truth.realism["tag_corners_m"].items()}
    for cam in s.rig.cameras:
        intr = s.truth.intrinsics[cam.name]
        cw = cam.cam_from_world
        for i, uv in s.truth.corners_px[cam.name].items():
            p = corners_m[i] @ cw[:3, :3].T + cw[:3, 3]
            proj = (intr.K @ p.T).T
            np.testing.assert_allclose(proj[:, :2] / proj[:, 2:], uv, atol=1e-6)


def test_tags_are_glued_off_the_map_within_their_sigma(box, real_session):
    moved = real_session.truth.realism["tag_corners_m"]
    shifts, turns = [], []
    for i, c in box.corners_by_id().items():
        t = np.asarray(moved[str(i)])
        n = np.cross(c[1] - c[0], c[3] - c[0])
        n /= np.linalg.norm(n)
        np.testing.assert_allclose((t - c) @ n, 0.0, atol=1e-12)  # still on its face
        shifts.append(np.linalg.norm(t.mean(0) - c.mean(0)))
        a, b = c[1] - c[0], t[1] - t[0]
        turns.append(np.degrees(np.arctan2(np.cross(a, b) @ n, a @ b)))
        assert np.linalg.norm(t[1] - t[0]) == pytest.approx(np.linalg.norm(a), rel=1e-12)
    assert 0 < max(shifts) < 5 * REAL.tag_sigma_trans_mm * 1e-3
    assert 0 < max(np.abs(turns)) < 5 * REAL.tag_sigma_rot_deg
    assert real_session.marker_map is box  # the session keeps the map the user holds


# The webcams' corner RMS with the default detector (docs/detection.md, caliscope, reference
# error removed; edge offset measured per camera).
WEBCAM_RMS_PX = 0.199


def _real_corner_errors(s) -> tuple[list, list]:
    """Per camera the gamma ratio (estimated / drawn) and every corner's radial error of the
    default detector (edge_gamma and edge_offset_px auto) on the session's first frame."""
    errors, ratios = [], []
    for st in s.streams:
        gamma = s.truth.realism["cameras"][st.name]["gamma"]
        assert 1.5 <= gamma <= 3.0
        image = next(iter(st.frames())).image
        det = detect_tags(image, DetectConfig(edge_gamma="auto", edge_offset_px="auto"))
        ratios.append(det.edge_gamma / gamma)
        truth = s.truth.corners_px[st.name]
        for i, c in zip(det.ids, det.corners_px, strict=True):
            errors.append(np.linalg.norm(c - truth[int(i)], axis=1))
    return errors, ratios


def test_tone_curve_is_estimated_and_corners_err_far_above_the_ideal_level(real_session):
    """Each camera's gamma (1.5-3) is what edge_gamma=auto finds; the edge fit's corners then
    err well above the ideal simulator's 0.04 px. The border-width gamma estimate
    (detect/tone.gamma_from_border, the default since Dec 17) reads 9-26 % high on this
    preset's sharpened JPEG frames (the halo widens the border; measured in CI on main, ratios
    1.09-1.26)."""
    errors, ratios = _real_corner_errors(real_session)
    assert np.all(np.asarray(ratios) > 0.95) and np.max(np.asarray(ratios)) < 1.35, ratios
    rms = float(np.sqrt(np.mean(np.concatenate(errors) ** 2)))
    assert rms > 2.0 * 0.041, rms


@pytest.mark.xfail(
    strict=True,
    reason="issue 21 missed: with the per-camera edge offset (the default) this preset's "
    "corners err 0.11 px RMS against the webcams' 0.199 (factor 1.8 > 1.5); the preset's error "
    "is mostly a shared per-camera offset, which the detector now removes, the webcams' mostly "
    "per-edge scatter (docs/simulator.md, 'Measured against the real webcams')",
)
def test_corners_err_like_real_ones_within_issue21s_factor(real_session):
    """Issue 21: the simulator's corner RMS within 1.5x of the webcams' (docs/detection.md)."""
    errors, _ = _real_corner_errors(real_session)
    rms = float(np.sqrt(np.mean(np.concatenate(errors) ** 2)))
    assert WEBCAM_RMS_PX / 1.5 <= rms <= WEBCAM_RMS_PX * 1.5, rms


def test_real_frames_repeat_by_seed_and_are_jpeg_compressed(box):
    rig = default_rig(box, 1, 5, intrinsics=HALF)
    cfg = SimConfig(n_frames=2, seed=5, with_depth=False, realism=REAL)
    a = [f.image for f in simulate_session(box, rig, cfg).streams[0].frames()]
    b = [f.image for f in simulate_session(box, rig, cfg).streams[0].frames()]
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)
    assert not np.array_equal(a[0], a[1])  # fresh noise per frame
    # re-encoding at the same quality changes little: the frame already went through JPEG
    again = cv2.imdecode(
        cv2.imencode(".jpg", a[0], [cv2.IMWRITE_JPEG_QUALITY, REAL.jpeg_quality])[1], 0
    )
    assert np.abs(again.astype(int) - a[0]).mean() < 1.0
    no_jpeg = replace(REAL, jpeg_quality=None)
    c = next(simulate_session(box, rig, replace(cfg, realism=no_jpeg)).streams[0].frames())
    assert np.abs(c.image.astype(int) - a[0]).mean() > 0.3


def test_truth_json_keeps_the_realism(real_session):
    data = json.loads(json.dumps(real_session.truth.to_json()))
    back = SimTruth.from_json(data)
    assert back.realism["name"] == "real"
    assert set(back.realism["stated_intrinsics"]) == set(real_session.truth.intrinsics)


# ----------------------------------------------------------------------------- fast simulator


def _fast_corner_rms(box, realism, noise, seeds=range(6)) -> float:
    errors = []
    for seed in seeds:
        rig = default_rig(box, 4, seed)
        true_map = perturbed_marker_map(box, realism, seed).corners_by_id()
        for ci, cam in enumerate(simulate_observations(box, rig, 1, noise, seed, realism)):
            intr = true_intrinsics(cam.intrinsics, realism, seed, ci)
            cfw = invert_pose(rig.camera(cam.name).world_from_cam)
            f = cam.frames[0]
            for i, c in zip(f.ids, f.corners_px, strict=True):
                uv = project_points(intr.K, cfw, true_map[int(i)])
                errors.append(np.linalg.norm(c - uv, axis=1))
    return float(np.sqrt(np.mean(np.concatenate(errors) ** 2)))


def test_fast_simulator_real_levels(box):
    """REAL_NOISE's corners err like the rendered realistic chain and the webcams (0.21 px);
    the observations carry the stated intrinsics and depth scaled by stated / true focal."""
    assert 0.18 <= _fast_corner_rms(box, REAL, REAL_NOISE) <= 0.25
    assert _fast_corner_rms(box, IDEAL, replace(REAL_NOISE, corner_systematic_px=0.0)) > 0.05
    rig = default_rig(box, 4, 2)
    ideal = simulate_observations(box, rig, 1, ObservationNoise(depth_k_per_m=0.0), 2)
    real = simulate_observations(box, rig, 1, ObservationNoise(depth_k_per_m=0.0), 2, REAL)
    for ci, (a, b) in enumerate(zip(ideal, real, strict=True)):
        assert b.intrinsics.to_json() == a.intrinsics.to_json()
        true = true_intrinsics(a.intrinsics, REAL, 2, ci)
        # same pixels' depth on the (moved) tag planes: the ratio is stated / true focal, up
        # to the tags' 0.5 mm / 0.1 deg moves (< 0.1 % of Z at 2-3 m)
        ratio = np.median(b.frames[0].depth.depth_m) / np.median(a.frames[0].depth.depth_m)
        assert ratio == pytest.approx(a.intrinsics.fx / true.fx, abs=1e-3)


@pytest.mark.slow
def test_graph_is_honest_under_the_real_detector_levels():
    """30 rigs, exact intrinsics and map, REAL_NOISE's corners (per-edge systematic, a shared
    per-camera edge bias, a per-view shift): the reported sigma matches the errors (bands:
    tests/honesty_bands.py). Measured: RMS(z) 0.91-1.10 per axis, 3-sigma coverage 99.6 %."""
    zt, zr = [], []
    for seed in range(30):
        rig = default_rig(MAP, 4, seed)
        obs = simulate_observations(MAP, rig, 10, REAL_NOISE, seed)
        res = calibrate_observations(obs, MAP, CalibrationConfig())
        t, r = normalised_errors(res.cameras, lambda n, rig=rig: rig.camera(n).world_from_cam)
        zt.append(t)
        zr.append(r)
    check_honest(np.concatenate(zt), "REAL_NOISE, translation")
    check_honest(np.concatenate(zr), "REAL_NOISE, rotation")


@pytest.mark.slow
def test_real_preset_sigmas_cover_the_errors():
    """Issue 15's criteria on the full `real` preset (true intrinsics 0.2 % / 1 px off the
    stated ones, tags 0.5 mm / 0.1 deg off the map, REAL_NOISE), the observations stating the
    sigma the intrinsics were drawn with (considered or refined, graph.refine_intrinsics=auto):
    3-sigma coverage >= 97 % of
    camera-axes, NEES mean in [4.2, 9], per axis the RMS sigma at most 3x the RMS error. Before
    the simulator stated its sigma: coverage 89.6 %, NEES 24.6; measured now over these 30 rigs:
    see the print (docs/accuracy.md has the 50-rig figures)."""
    zs, sig = [], []
    for seed in range(30):
        rig = default_rig(MAP, 4, seed)
        obs = simulate_observations(MAP, rig, 10, REAL_NOISE, seed, REAL)
        res = calibrate_observations(obs, MAP, CalibrationConfig())
        t, r = normalised_errors(res.cameras, lambda n, rig=rig: rig.camera(n).world_from_cam)
        zs.append(np.hstack([t, r]))
        for c in res.cameras:
            # graph.refine_intrinsics=auto: refined where the camera's data give fx at least
            # as well as the stated 0.2 %, considered elsewhere
            assert c.consider.intrinsics_treatment in ("considered", "refined")
            sig.append(np.r_[c.marginal.sigma_trans_mm, c.marginal.sigma_rot_deg])
    z, sig = np.concatenate(zs), np.asarray(sig)
    coverage = float(np.mean(np.abs(z) <= 3.0))
    nees = float(np.mean(np.sum(z**2, axis=1)))
    ratio = np.sqrt(np.mean(sig**2, axis=0)) / np.sqrt(np.mean((z * sig) ** 2, axis=0))
    print(f"\nreal preset, {len(z)} cameras: 3-sigma coverage {coverage:.1%}, NEES {nees:.2f}, "
          f"RMS sigma / RMS error per axis {np.round(ratio, 2)}")  # fmt: skip
    assert coverage >= 0.97
    assert 4.2 <= nees <= 9.0
    assert np.all(ratio <= 3.0)


def test_sim_states_the_sigma_its_preset_draws_with(box):
    """source=sim: the streams and the fast observations state the preset's intrinsics sigma
    (origin `sim`) and the map its tag sigma; `ideal` states exact intrinsics and the map."""
    stated = zed2i_1080p()
    s = stated_intrinsics_sigma(stated, REAL)
    assert (s.fx_px, s.fy_px) == (
        REAL.focal_sigma_rel * stated.fx,
        REAL.focal_sigma_rel * stated.fy,
    )
    assert (s.cx_px, s.cy_px, s.origin) == (REAL.principal_sigma_px, REAL.principal_sigma_px, "sim")
    assert stated_intrinsics_sigma(stated, IDEAL) is None
    rig = default_rig(box, 2, 1, intrinsics=HALF)
    for realism, want in ((REAL, stated_intrinsics_sigma(HALF, REAL)), (IDEAL, None)):
        lazy = simulate_session(box, rig, SimConfig(n_frames=1, seed=1, lazy=True, realism=realism))
        held = simulate_session(box, rig, SimConfig(n_frames=1, seed=1, realism=realism))
        obs = simulate_observations(box, rig, 1, REAL_NOISE, 1, realism)
        for st in [*lazy.streams, *held.streams]:
            assert st.intrinsics_sigma == want
        assert [o.intrinsics_sigma for o in obs] == [want, want]
    m = stated_marker_map(box, REAL)
    assert (m.tag_sigma_mm, m.tag_sigma_deg) == (REAL.tag_sigma_trans_mm, REAL.tag_sigma_rot_deg)
    assert m.corners_by_id().keys() == box.corners_by_id().keys()
    assert stated_marker_map(box, IDEAL) is box


def test_moving_target_projects_through_the_true_intrinsics():
    board = grid_board_map()
    rig = ring_rig(3, 4)
    ideal, truth = simulate_moving_target(board, rig, 6, 4, corner_sigma_px=0.0)
    real, _ = simulate_moving_target(board, rig, 6, 4, corner_sigma_px=0.0, realism=REAL)
    moved = 0.0
    for ci, (a, b) in enumerate(zip(ideal, real, strict=True)):
        assert b.intrinsics.to_json() == a.intrinsics.to_json()  # the stated ones
        true = true_intrinsics(a.intrinsics, REAL, 4, ci)
        Ks, Kt = a.intrinsics.K, true.K
        for fa, fb in zip(a.frames, b.frames, strict=True):
            np.testing.assert_array_equal(fa.ids, fb.ids)
            # the same ray through the stated and the true camera matrix
            px = fa.corners_px.reshape(-1, 2)
            uv = (Kt @ np.linalg.inv(Ks) @ np.column_stack([px, np.ones(len(px))]).T).T
            np.testing.assert_allclose(uv[:, :2], fb.corners_px.reshape(-1, 2), atol=1e-6)
            if len(fa.ids):
                moved = max(moved, float(np.max(np.abs(fb.corners_px - fa.corners_px))))
    assert moved > 0.5  # 0.2 % of fx and 1 px of principal point move the corners


@pytest.mark.slow
def test_moving_board_sigmas_are_honest_per_axis():
    """The moving board under the `real` preset (calibrate_moving, intrinsics considered with
    the stated sigma, the reference camera left out): every world axis' RMS(z) inside its
    chi-square band, 3-sigma coverage >= 97 %, RMS sigma at most 3x the RMS error. With fx and
    fy as two independent consider parameters the rotation about world y was 0.41 (too
    conservative, below the band 0.66-1.37); the focal scale as one parameter: 0.92
    (docs/accuracy.md, "Moving board, fast simulator", has the 50-rig figures)."""
    board = grid_board_map()
    zs, sig = [], []
    for seed in range(14):
        obs, truth = simulate_moving_target(board, ring_rig(4, seed), 40, seed, realism=REAL)
        res, _ = calibrate_moving(obs, board, MovingConfig())
        cams = [c for c in res.cameras if c.name != truth.reference_camera]
        t, r = normalised_errors(cams, lambda n, truth=truth: truth.world_from_cam[n])
        zs.append(np.hstack([t, r]))
        sig += [np.r_[c.marginal.sigma_trans_mm, c.marginal.sigma_rot_deg] for c in cams]
    z, sig = np.concatenate(zs), np.asarray(sig)
    rms = np.sqrt(np.mean(z**2, axis=0))
    lo, hi = rms_band(len(z))
    ratio = np.sqrt(np.mean(sig**2, axis=0)) / np.sqrt(np.mean((z * sig) ** 2, axis=0))
    nees = float(np.mean(np.sum(z**2, axis=1)))
    print(f"\nmoving board, {len(z)} cameras: RMS(z) {np.round(rms, 2)} (band {lo:.2f}-{hi:.2f}), "
          f"NEES {nees:.2f}, RMS sigma / RMS error {np.round(ratio, 2)}")  # fmt: skip
    assert np.all((rms >= lo) & (rms <= hi)), rms
    assert float(np.mean(np.abs(z) <= 3.0)) >= 0.97
    assert np.all(ratio <= 3.0)
