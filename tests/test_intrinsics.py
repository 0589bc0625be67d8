"""Intrinsics in the graph (graph/intrinsics.py): the calibration-variable factors' Jacobians,
the refined treatment against simulator truth, and the check that fails a camera whose data
contradict its stated focal length."""

from __future__ import annotations

import dataclasses
import functools

import gtsam
import numpy as np
import pytest
from numerical import numerical_jacobians

from extcal_graph.camera import IntrinsicsSigma
from extcal_graph.errors import ConfigError
from extcal_graph.gates import GateConfig, evaluate_gates
from extcal_graph.geometry import invert_pose, pose_error, project_points
from extcal_graph.graph import keys
from extcal_graph.graph.build import GraphConfig
from extcal_graph.graph.calibrate import CalibrationConfig, calibrate_observations
from extcal_graph.graph.edges import camera_edges, collect_edges
from extcal_graph.graph.factors import DepthPlaneSamples
from extcal_graph.graph.initialise import InitConfig, initialise_camera
from extcal_graph.graph.intrinsics import calibration, make_depth_factor_k, make_edge_factor_k
from extcal_graph.graph.measurements import collect_corners
from extcal_graph.markers import box_marker_map
from extcal_graph.sim.observations import ObservationNoise, simulate_observations
from extcal_graph.sim.rig import default_rig

MAP = box_marker_map()


def _values(T: np.ndarray, K: np.ndarray) -> gtsam.Values:
    v = gtsam.Values()
    # off the optimum, so the Jacobians are not taken at a zero residual
    v.insert(keys.world_from_cam(0), gtsam.Pose3(T).retract(np.r_[1e-3, -2e-3, 1e-3, 3e-3, 0, 0]))
    v.insert(keys.depth_scale(0), 1.004)
    v.insert(keys.intrinsics(0), gtsam.Cal3_S2(K[0, 0] * 1.01, K[1, 1] * 0.99, 0.0,
                                               K[0, 2] + 2.0, K[1, 2] - 1.0))  # fmt: skip
    return v


def _check(factor, values, dims):
    analytic = [np.zeros((factor.dim(), d)) for _, d in dims]
    factor.unwhitenedError(values)  # warm
    lin = factor.linearize(values)
    A = lin.jacobian()[0]
    col = 0
    for i, (_, d) in enumerate(dims):
        analytic[i] = A[:, col : col + d]
        col += d
    for a, n in zip(analytic, numerical_jacobians(factor, values, dims), strict=True):
        assert np.abs(a - n).max() < 1e-4 * max(1.0, np.abs(n).max())


def _one_camera_edges():
    """One simulated camera of the box: (camera, K, its corners, its local edge rows)."""
    rig = default_rig(MAP, 1, 3)
    cam = rig.cameras[0]
    obs = simulate_observations(MAP, rig, 2, ObservationNoise(), 3)
    cbi = MAP.corners_by_id()
    init = initialise_camera(obs[0], cbi, InitConfig())
    corners = collect_corners(obs, [init], cbi)
    K = cam.intrinsics.K
    pred = {(0, t): project_points(K, invert_pose(init.world_from_cam), c) for t, c in cbi.items()}
    _, local = camera_edges(collect_edges(corners, pred), corners, 0)
    return cam, K, corners, local


def test_edge_and_depth_factors_with_the_calibration_match_numerical_jacobians():
    cam, K, corners, local = _one_camera_edges()
    x, s, k = keys.world_from_cam(0), keys.depth_scale(0), keys.intrinsics(0)
    values = _values(cam.world_from_cam, K)
    # unit sigma and a huge robust threshold: the whitened Jacobian is the unwhitened one
    edge = make_edge_factor_k(local, np.ones(len(local)), 1e9, x, k)
    _check(edge, values, [(x, 6), (k, 5)])
    rng = np.random.default_rng(0)
    uv = rng.uniform([100, 100], [1800, 1000], size=(50, 2))
    rays = np.column_stack([uv, np.ones(50)]) @ np.linalg.inv(K).T
    normals = np.array([[0.0, -1.0, 0.0], [0.3, -0.9, 0.1]])
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    ids = rng.integers(0, 2, 50)
    samples = DepthPlaneSamples.from_arrays(rays, ids, normals[ids], np.full(50, 0.3),
                                            np.full(50, 2.5))  # fmt: skip
    depth = make_depth_factor_k(x, s, k, samples, np.ones(50), np.full(50, 1e9), K)
    _check(depth, values, [(x, 6), (s, 1), (k, 5)])
    # the calibration variable at the stated values reproduces the fixed-K depth rows
    v0 = _values(cam.world_from_cam, K)
    v0.update(k, calibration(cam.intrinsics))
    from extcal_graph.graph.factors import make_depth_factor

    fixed = make_depth_factor(x, s, samples, np.ones(50), np.full(50, 1e9))
    assert np.allclose(depth.unwhitenedError(v0), fixed.unwhitenedError(v0), atol=1e-12)


def _focal_rig(seed: int, factor: float, stated_rel: float, depth: bool = True):
    """A 4-camera box rig (fast simulator); cam0 calibrated with fx, fy x factor; every camera
    states a focal sigma of stated_rel and 1 px (0: exact intrinsics)."""
    rig = default_rig(MAP, 4, seed)
    obs = simulate_observations(MAP, rig, 10, ObservationNoise(), seed)
    for o in obs:
        i = o.intrinsics
        if o.name == "cam0":
            i = o.intrinsics = dataclasses.replace(i, fx=i.fx * factor, fy=i.fy * factor)
            if not depth:
                from extcal_graph.observations.data import DepthSamples

                for f in o.frames:
                    f.depth = DepthSamples.empty()
        c = 1.0 if stated_rel else 0.0
        o.intrinsics_sigma = IntrinsicsSigma(stated_rel * i.fx, stated_rel * i.fy, c, c, "t")
    return rig, obs


def _cfg(mode: str) -> CalibrationConfig:
    return CalibrationConfig(graph=GraphConfig(refine_intrinsics=mode))


def test_refined_intrinsics_recover_the_focal_length_and_cover_the_pose():
    """cam0 states fx, fy 1 % too large with a 1 % sigma (a loose calibration): refined, the
    graph's focal length is the true one within 3 posterior sigmas, the posterior sigma is
    below the stated one, and the pose lies within 3 sigma of the truth (with the focal error
    fixed it is ~20 mm off). Measured (seed 2): posterior fx -0.93 %, sigma 0.27 %."""
    rig, obs = _focal_rig(2, 1.01, 0.01)
    res = calibrate_observations(obs, MAP, _cfg("on"))
    cam = res.cameras[0]
    info = cam.intrinsics
    assert info.treatment == "refined"
    true_fx = rig.cameras[0].intrinsics.fx
    assert abs(info.posterior.fx - true_fx) < 3 * info.posterior_sigma_px[0]
    assert info.posterior_sigma_px[0] < 0.5 * info.stated_sigma_px[0]
    _, trans = pose_error(cam.world_from_cam, rig.cameras[0].world_from_cam)
    assert trans * 1e3 < 3 * np.linalg.norm(cam.marginal.sigma_trans_mm)
    # off: the same camera considered, its pose pulled ~20 mm along the ray
    off = calibrate_observations(obs, MAP, _cfg("off")).cameras[0]
    assert off.intrinsics.treatment == "considered"
    _, trans_off = pose_error(off.world_from_cam, rig.cameras[0].world_from_cam)
    assert trans_off > 3 * trans


@pytest.mark.parametrize("factor", [1.02, 0.95])
def test_a_focal_error_the_data_contradict_fails_the_camera_naming_it(factor):
    """Stated exact (sigma 0): fixed; the free fit finds the focal error and the gate fails
    cam0 only, naming the focal length and the fix."""
    _, obs = _focal_rig(1, factor, 0.0, depth=factor > 1)
    res = calibrate_observations(obs, MAP, _cfg("auto"))
    gates = {c.name: evaluate_gates(c, GateConfig()) for c in res.cameras}
    assert res.cameras[0].intrinsics.treatment == "fixed"
    f = res.cameras[0].intrinsics.focal_disagreement_rel
    assert f == pytest.approx(1 / factor - 1, abs=0.006)  # the data: the true focal
    reason = [r for r in gates["cam0"].failed if "focal length disagrees" in r]
    assert reason and "recalibrate the intrinsics or state a larger intrinsics_sigma" in reason[0]
    assert all(gates[n].passed for n in ("cam1", "cam2", "cam3")), gates


def test_refine_intrinsics_mode_is_checked():
    with pytest.raises(ConfigError, match="graph.refine_intrinsics"):
        GraphConfig(refine_intrinsics="maybe")


def test_a_refined_camera_reports_its_residuals_with_the_refined_intrinsics():
    """The residual gates judge a refined camera with the intrinsics it was solved with: a
    1 % focal error refined away leaves residuals at the noise level (with the stated
    intrinsics they would be the focal error's)."""
    _, obs = _focal_rig(2, 1.01, 0.01)
    on = calibrate_observations(obs, MAP, _cfg("on")).cameras[0]
    assert on.intrinsics.treatment == "refined"
    g = evaluate_gates(on, GateConfig())
    assert not [r for r in g.failed if r.startswith("residuals")], g.failed
    assert on.reprojection_rmse_px < 1.5 * on.expected_rmse_px


def test_target_keyed_factors_with_the_calibration_match_numerical_jacobians():
    """The moving target's (or a static tag's) edge rows and corners with the calibration a
    variable: keys [target_from_world, world_from_cam, (point), calibration]."""
    from extcal_graph.graph.intrinsics import make_target_projection_factor_k

    cam, K, corners, local = _one_camera_edges()
    o, x, k, p = (
        keys.moving_target(0),
        keys.world_from_cam(0),
        keys.intrinsics(0),
        keys.map_point(0),
    )
    values = _values(cam.world_from_cam, K)
    values.insert(
        o, gtsam.Pose3(gtsam.Rot3.Rodrigues(0.01, -0.02, 0.015), gtsam.Point3(0.01, 0, -0.02))
    )
    values.insert(p, gtsam.Point3(*corners.point_m[0]))
    edge = make_edge_factor_k(local, np.ones(len(local)), 1e9, x, k, target_key=o)
    _check(edge, values, [(o, 6), (x, 6), (k, 5)])
    uv = corners.uv_px[0] + np.array([0.7, -0.4])
    proj = make_target_projection_factor_k(uv, gtsam.noiseModel.Unit.Create(2), o, x, p, k)
    _check(proj, values, [(o, 6), (x, 6), (p, 3), (k, 5)])
    # the generic forms the moving target's motion rows use (a camera pose function)
    from extcal_graph.graph.factors import object_from_cam
    from extcal_graph.graph.intrinsics import edge_rows_factor_k, points_factor_k

    pose = functools.partial(object_from_cam, pose_key=x, target_key=o)
    edge_m = edge_rows_factor_k(local, np.ones(len(local)), 1e9, [o, x], pose, k)
    _check(edge_m, values, [(o, 6), (x, 6), (k, 5)])
    pts = corners.point_m[:8]
    points = points_factor_k(pts, corners.uv_px[:8] + 0.5, 1.0, 1e9, [o, x], pose, k)
    _check(points, values, [(o, 6), (x, 6), (k, 5)])


def _cam1_focal_one_percent_off(obs) -> float:
    """cam1 states fx, fy 1 % too large; every camera states a 1 % / 1 px sigma. cam1's true fx."""
    true_fx = obs[1].intrinsics.fx
    for o in obs:
        if o.name == "cam1":
            o.intrinsics = dataclasses.replace(o.intrinsics, fx=o.intrinsics.fx * 1.01,
                                               fy=o.intrinsics.fy * 1.01)  # fmt: skip
        i = o.intrinsics
        o.intrinsics_sigma = IntrinsicsSigma(0.01 * i.fx, 0.01 * i.fy, 1.0, 1.0, "t")
    return true_fx


def test_refined_intrinsics_on_a_moving_board_recover_the_focal_length():
    """A moving board seen by 4 cameras; cam1 states fx, fy 1 % too large with a 1 % sigma:
    with graph.refine_intrinsics=on its focal length comes out within 3 posterior sigmas of the
    truth, far below the stated sigma, and its pose is closer to the truth than with the error
    considered (off)."""
    from extcal_graph.graph.moving import MovingConfig, calibrate_moving
    from extcal_graph.sim.moving import grid_board_map, ring_rig, simulate_moving_target

    board = grid_board_map()
    rig = ring_rig(4, 0)
    obs, truth = simulate_moving_target(board, rig, 60, 0)
    true_fx = _cam1_focal_one_percent_off(obs)
    out = {}
    for mode in ("on", "off"):
        res, _ = calibrate_moving(
            obs, board, MovingConfig(graph=GraphConfig(refine_intrinsics=mode))
        )
        out[mode] = res.cameras[1]
    info = out["on"].intrinsics
    assert info.treatment == "refined"
    assert abs(info.posterior.fx - true_fx) < 3 * info.posterior_sigma_px[0], info.posterior
    assert info.posterior_sigma_px[0] < 0.3 * info.stated_sigma_px[0]
    assert out["off"].intrinsics.treatment == "considered"
    err = {m: pose_error(c.world_from_cam, truth.world_from_cam["cam1"])[1] for m, c in out.items()}
    assert err["on"] < 3e-3 * np.linalg.norm(out["on"].marginal.sigma_trans_mm)
    assert err["on"] < err["off"], err


def test_refined_intrinsics_with_target_motion_recover_the_focal_length():
    """The same with the board moving smoothly and each camera exposing at its own offset
    (target.motion.model=interpolate: the views at their exposure, graph/motion.py). Measured
    (seed 1): fx -0.028 % off (z -0.15), cam1 8.5 mm off (|sigma| 10.1 mm); considered (off) it
    is 25.8 mm off."""
    from extcal_graph.graph.motion import MotionConfig
    from extcal_graph.graph.moving import MovingConfig, calibrate_moving
    from extcal_graph.sim.moving import grid_board_map, ring_rig, simulate_moving_target

    board = grid_board_map()
    offsets = {"cam0": 0, "cam1": 8_000_000, "cam2": -12_000_000, "cam3": 18_000_000}
    obs, truth = simulate_moving_target(board, ring_rig(4, 1), 60, 1, corner_sigma_px=0.15,
                                        motion_hz=0.15, exposure_offset_ns=offsets)  # fmt: skip
    true_fx = _cam1_focal_one_percent_off(obs)
    cfg = MovingConfig(graph=GraphConfig(refine_intrinsics="on"),
                       motion=MotionConfig(model="interpolate"))  # fmt: skip
    res, rep = calibrate_moving(obs, board, cfg)
    assert rep.motion_model.model == "interpolate"
    cam = res.cameras[1]
    info = cam.intrinsics
    assert info.treatment == "refined"
    assert abs(info.posterior.fx - true_fx) < 3 * info.posterior_sigma_px[0], info.posterior
    assert info.posterior_sigma_px[0] < 0.3 * info.stated_sigma_px[0]
    _, trans = pose_error(cam.world_from_cam, truth.world_from_cam["cam1"])
    assert trans < 3e-3 * np.linalg.norm(cam.marginal.sigma_trans_mm)
    assert trans < 0.015  # considered: 25.8 mm
