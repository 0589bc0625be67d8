"""The benchmark baselines (extcal_graph/baselines) on the fast simulator, whose error model is
known exactly: corners truth + N(0, 0.12 px) per corner + N(0, 0.06 px) per frame; depth
truth + k z^2 (sqrt(0.7) static, sqrt(0.3) fresh), k = 0.001 /m."""

from __future__ import annotations

import copy
from dataclasses import replace

import gtsam
import numpy as np
import pytest

from extcal_graph.baselines.crlb import (
    GroupErrorStats,
    MeasurementModel,
    camera_design,
    corner_error_stats,
    corner_jacobians,
    cramer_rao_bound,
    depth_error_stats,
    depth_jacobians,
    fisher_information,
    nees,
    student_t_location_information,
    tangent_error,
)
from extcal_graph.baselines.legacy import (
    VARIANTS,
    LegacyConfig,
    legacy_calibrate,
    legacy_calibrate_camera,
)
from extcal_graph.baselines.opencv_multiview import calibrate_multiview_opencv
from extcal_graph.geometry import invert_pose, pose_error, project_points
from extcal_graph.graph.build import GraphConfig
from extcal_graph.graph.calibrate import CalibrationConfig, calibrate_observations
from extcal_graph.markers import box_marker_map
from extcal_graph.observations import CameraObservations
from extcal_graph.sim.observations import ObservationNoise, simulate_observations
from extcal_graph.sim.rig import default_rig

NOISE = ObservationNoise(corner_error_model="corners")  # the CRLB models iid corners
MODEL = MeasurementModel(
    corner_systematic_px=NOISE.corner_systematic_px,
    corner_temporal_px=NOISE.corner_temporal_px,
    depth_static_k_per_m=NOISE.depth_k_per_m * np.sqrt(NOISE.depth_static_fraction),
    depth_temporal_k_per_m=NOISE.depth_k_per_m * np.sqrt(1 - NOISE.depth_static_fraction),
)


@pytest.fixture(scope="module")
def mm():
    return box_marker_map()


@pytest.fixture(scope="module")
def rigs(mm):
    """(rig, observations) of 8 default rigs, 4 cameras x 4 frames each."""
    out = []
    for seed in range(8):
        rig = default_rig(mm, 4, seed)
        out.append((rig, simulate_observations(mm, rig, 4, NOISE, seed)))
    return out


def _trans_err_mm(T, rig, name):
    return pose_error(T, rig.camera(name).world_from_cam)[1] * 1e3


def test_old_method_recovers_a_clean_camera(mm, rigs):
    rig, obs = rigs[0]
    pnp = legacy_calibrate(obs, mm, VARIANTS["old_pnp_only"])
    old = legacy_calibrate(obs, mm, VARIANTS["old"])
    for p, o in zip(pnp, old, strict=True):
        assert p.status == "ok" and o.status == "ok", (p.message, o.message)
        assert o.frame_index == obs[0].frames[-1].frame_index  # the latest frame
        assert _trans_err_mm(p.world_from_cam, rig, p.name) < 5.0  # one frame, 0.13 px corners
        assert _trans_err_mm(o.world_from_cam, rig, o.name) < 20.0
        assert pose_error(o.world_from_cam, rig.camera(o.name).world_from_cam)[0] < 0.5
        assert o.iterations > 0 and o.n_depth_samples > 100
        # the refinement minimises exactly the depth cost it reports
        assert o.fit_rmse_after_m <= o.fit_rmse_before_m
        # and stays inside its +-5 deg / +-5 cm box around PnP
        d = invert_pose(p.world_from_cam) @ o.world_from_cam
        assert np.all(np.abs(d[:3, 3]) <= 0.05 + 1e-9)


def test_every_variant_runs_and_robust_loss_resists_depth_outliers(mm, rigs):
    rig, obs = rigs[1]
    for name, cfg in VARIANTS.items():
        res = legacy_calibrate(obs, mm, cfg)
        assert all(r.solved for r in res), name
    bad = copy.deepcopy(obs)
    rng = np.random.default_rng(5)
    for cam in bad:
        for f in cam.frames:
            hit = rng.random(len(f.depth)) < 0.15
            f.depth.depth_m = np.where(hit, f.depth.depth_m * 1.4, f.depth.depth_m)
    old = [
        _trans_err_mm(r.world_from_cam, rig, r.name)
        for r in legacy_calibrate(bad, mm, VARIANTS["old"])
    ]
    rob = [
        _trans_err_mm(r.world_from_cam, rig, r.name)
        for r in legacy_calibrate(bad, mm, VARIANTS["robust_conf"])
    ]
    assert np.median(rob) < 0.3 * np.median(old), (rob, old)


def test_old_method_reports_why_it_cannot_run(mm, rigs):
    rig, obs = rigs[0]
    empty = CameraObservations(
        "camX",
        obs[0].intrinsics,
        [replace(f, ids=np.zeros(0, int), corners_px=np.zeros((0, 4, 2))) for f in obs[0].frames],
    )
    r = legacy_calibrate_camera(empty, mm, LegacyConfig())
    assert r.status == "no_detection" and r.world_from_cam is None
    with pytest.raises(ValueError, match="latest"):
        legacy_calibrate_camera(obs[0], mm, LegacyConfig(frame="first"))


def test_jacobians_match_gtsam_retraction(mm, rigs):
    rig, obs = rigs[2]
    cam = obs[0]
    d = camera_design(cam, rig.camera(cam.name).world_from_cam, mm)
    P = gtsam.Pose3(d.world_from_cam)
    J = corner_jacobians(d.world_from_cam, d.K, d.corner_points_m)
    z0, Jd = depth_jacobians(
        d.world_from_cam, d.K, d.depth_uv_px, d.depth_plane_normal, d.depth_plane_offset, 1.003
    )
    h = 1e-6
    for i in range(6):
        xi = np.zeros(6)
        xi[i] = h
        Tp, Tm = P.retract(xi).matrix(), P.retract(-xi).matrix()
        num = (
            project_points(d.K, invert_pose(Tp), d.corner_points_m)
            - project_points(d.K, invert_pose(Tm), d.corner_points_m)
        ) / (2 * h)
        assert np.allclose(J[:, :, i], num, atol=1e-5 * np.abs(J).max())
        zp = depth_jacobians(
            Tp, d.K, d.depth_uv_px, d.depth_plane_normal, d.depth_plane_offset, 1.003
        )[0]
        zm = depth_jacobians(
            Tm, d.K, d.depth_uv_px, d.depth_plane_normal, d.depth_plane_offset, 1.003
        )[0]
        assert np.allclose(Jd[:, i], (zp - zm) / (2 * h), atol=1e-6 * np.abs(Jd).max())
    assert np.allclose(Jd[:, 6] * 1.003, z0)


def test_error_statistics_recover_the_simulated_noise(mm, rigs):
    cs, ds = [], []
    for rig, obs in rigs:
        for cam in obs:
            T = rig.camera(cam.name).world_from_cam
            cs.append(corner_error_stats(cam, T, mm))
            ds.append(depth_error_stats(cam, T, mm))
    sb, se, bias, _ = GroupErrorStats.concat(cs).sigmas()
    kb, ke, _, _ = GroupErrorStats.concat(ds).sigmas()
    assert np.allclose(sb, NOISE.corner_systematic_px, rtol=0.15), sb
    assert np.allclose(se, NOISE.corner_temporal_px, rtol=0.15), se
    assert np.all(np.abs(bias) < 0.03)
    assert kb[0] == pytest.approx(MODEL.depth_static_k_per_m, rel=0.1)
    assert ke[0] == pytest.approx(MODEL.depth_temporal_k_per_m, rel=0.1)
    # a Gaussian sample: the Student-t fit goes to large nu and the Gaussian information
    x = np.random.default_rng(0).normal(0, 0.1, 4000)
    nu, _, info = student_t_location_information(x)
    assert nu > 20 and info == pytest.approx(1 / 0.01, rel=0.1)


def test_crlb_is_positive_definite_and_below_the_achieved_mse(mm, rigs):
    e2, bound = [], []
    for rig, obs in rigs:
        res = calibrate_observations(obs, mm, CalibrationConfig())
        for cam, r in zip(obs, res.cameras, strict=True):
            T = rig.camera(cam.name).world_from_cam
            d = camera_design(cam, T, mm)
            F = fisher_information(d, MODEL)
            assert F.shape == (7, 7) and np.all(np.linalg.eigvalsh(F) > 0)
            b = cramer_rao_bound(d, MODEL)
            assert np.all(np.linalg.eigvalsh(b.covariance) > 0)
            e2.append(np.sum((r.world_from_cam[:3, 3] - T[:3, 3]) ** 2) * 1e6)
            bound.append(b.trans_mse_mm2)
    eff = np.mean(e2) / np.mean(bound)
    # 32 cameras: the graph is near the bound but not below it; a bound that treated the 4
    # frames as independent (4x the information of the systematic part) would give ~4x
    assert 0.7 < eff < 3.0, eff


def test_crlb_matches_the_graph_marginal_when_the_graph_knows_the_noise(mm, rigs):
    """Same measurements, same sigmas, corners only: J^T Sigma^-1 J is the graph's information."""
    cfg = CalibrationConfig(graph=GraphConfig(use_depth=False))
    # the fast simulator's corner noise does not grow with the viewing angle
    cfg = replace(
        cfg,
        noise=replace(
            cfg.noise,
            corner_sigma_px=NOISE.corner_systematic_px,
            corner_model="corners",
            estimate_from_residuals=False,
            huber_k=50.0,
            view_angle_weighting=False,
        ),
    )
    ratios = []
    for rig, obs in rigs[:3]:
        res = calibrate_observations(obs, mm, cfg)
        sig_e = res.noise["corner_sigma_temporal_px"]
        model = replace(MODEL, corner_temporal_px=sig_e, use_depth=False)
        for cam, r in zip(obs, res.cameras, strict=True):
            b = cramer_rao_bound(camera_design(cam, rig.camera(cam.name).world_from_cam, mm), model)
            ratios.append(np.trace(r.marginal.covariance) / np.trace(b.covariance))
    assert np.allclose(ratios, 1.0, rtol=0.05), ratios


def test_nees_and_tangent_error():
    T = np.eye(4)
    T[:3, 3] = [1.0, 2.0, 3.0]
    xi = np.array([1e-3, -2e-3, 5e-4, 2e-3, 1e-3, -3e-3])
    est = gtsam.Pose3(T).retract(xi).matrix()
    assert np.allclose(tangent_error(est, T), xi, atol=1e-10)
    C = np.diag([1e-6, 4e-6, 1e-6, 1e-6, 1e-6, 9e-6])
    assert nees(est, T, C) == pytest.approx(float(xi @ np.linalg.solve(C, xi)))


def test_opencv_multiview_on_the_same_detections(mm, rigs):
    rig, obs = rigs[0]
    mv = calibrate_multiview_opencv(obs, mm)
    assert not mv.failure and mv.rms_px < 1.0 and mv.n_views > 0
    T0 = rig.camera(obs[0].name).world_from_cam
    for name, T in mv.world_from_cam(T0).items():
        rot, trans = pose_error(T, rig.camera(name).world_from_cam)
        assert trans < 0.01 and rot < 0.5, (name, trans, rot)
    # a camera that saw nothing: OpenCV's own error, as a reason
    blind = [
        obs[0],
        CameraObservations(
            "blind",
            obs[1].intrinsics,
            [
                replace(f, ids=np.zeros(0, int), corners_px=np.zeros((0, 4, 2)))
                for f in obs[1].frames
            ],
        ),
    ]
    assert "calibrateMultiview" in calibrate_multiview_opencv(blind, mm).failure


def test_edge_law_bound_equals_the_corner_bound_for_independent_corners(mm, rigs):
    """Independent isotropic corners of sigma s are edge offsets and angles of s / sqrt(2),
    independent: the edge-law Fisher information then matches the corner one up to the
    projected tags' corners not being right angles."""
    from extcal_graph.baselines.crlb import fisher_information

    rig, obs = rigs[0]
    s = 0.1
    corners = MeasurementModel(s, 1e-9, 1e-3, 1e-3, use_depth=False)
    edges = replace(corners, edge_offset_information=2 / s**2, edge_angle_information=2 / s**2,
                    edge_length_exponent=0.0)  # fmt: skip
    for cam in obs:
        d = camera_design(cam, rig.camera(cam.name).world_from_cam, mm)
        Fc, Fe = fisher_information(d, corners), fisher_information(d, edges)
        ratio = np.trace(np.linalg.inv(Fe)[3:, 3:]) / np.trace(np.linalg.inv(Fc)[3:, 3:])
        assert ratio == pytest.approx(1.0, abs=0.15)
        assert not np.allclose(Fc, Fe)  # different laws, not the same code path
