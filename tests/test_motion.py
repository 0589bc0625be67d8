"""Camera time offsets and target motion (graph/motion.py): the interpolation's analytic
Jacobians against numerical ones, and a simulated smoothly moving board whose cameras expose at
known, unrecorded offsets (5-18 ms): offsets and poses recovered with the model, visibly wrong
without it."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest

from extcal_graph.config import pipeline_config
from extcal_graph.errors import ConfigError
from extcal_graph.geometry import pose_error
from extcal_graph.graph import keys, motion
from extcal_graph.graph.edges import view_edges
from extcal_graph.graph.motion import MotionConfig, ViewMotion
from extcal_graph.graph.moving import MovingConfig
from extcal_graph.pipeline import PipelineConfig, calibrate_with_ground
from extcal_graph.sim.moving import grid_board_map, ring_rig, simulate_moving_target

BOARD = grid_board_map()
K = np.array([[900.0, 0, 640], [0, 900.0, 360], [0, 0, 1]])


def _numerical_jacobians(factor, values, key_kinds, eps=1e-6):
    """Central differences of the factor's (whitened) error wrt each key's tangent."""
    out = []
    for key, kind in key_kinds:
        dim = 6 if kind == "pose" else 1
        cols = []
        for j in range(dim):
            errs = []
            for sgn in (1.0, -1.0):
                v = gtsam.Values(values)
                if kind == "pose":
                    d = np.zeros(6)
                    d[j] = sgn * eps
                    v.update(key, values.atPose3(key).retract(d))
                else:
                    v.update(key, values.atDouble(key) + sgn * eps)
                errs.append(factor.unwhitenedError(v))
            cols.append((errs[0] - errs[1]) / (2 * eps))
        out.append(np.column_stack(cols))
    return out


def test_motion_factor_jacobians_match_numerical():
    rng = np.random.default_rng(3)
    o_k = gtsam.Pose3(gtsam.Rot3.Rodrigues(*rng.normal(0, 0.3, 3)), rng.normal(0, 0.1, 3))
    step = gtsam.Pose3(gtsam.Rot3.Rodrigues(*rng.normal(0, 0.05, 3)), rng.normal(0, 0.02, 3))
    o_n = o_k.compose(step)
    # camera 2 m in front of the board, looking at it: world_from_cam = target_from_world^-1 * ..
    cam_in_target = gtsam.Pose3(gtsam.Rot3.Rodrigues(np.pi, 0.0, 0.0), np.array([0.05, 0, 2.0]))
    x = o_k.inverse().compose(cam_in_target)
    vm = ViewMotion(epoch=3, neighbour=4, cam=1, time_ms=10.0, epoch_ms=0.0, neighbour_ms=33.3)
    values = gtsam.Values()
    values.insert(keys.moving_target(3), o_k)
    values.insert(keys.moving_target(4), o_n)
    values.insert(keys.world_from_cam(1), x)
    values.insert(keys.time_offset_ms(1), 7.5)
    kinds = [(keys.moving_target(3), "pose"), (keys.world_from_cam(1), "pose"),
             (keys.moving_target(4), "pose"), (keys.time_offset_ms(1), "double")]  # fmt: skip
    corners = BOARD.corners_by_id()
    ids = np.array(sorted(corners))[:3]
    T = cam_in_target.matrix()
    pts = np.concatenate([corners[int(i)] for i in ids])
    cam_from_target = np.linalg.inv(T)
    pc = pts @ cam_from_target[:3, :3].T + cam_from_target[:3, 3]
    uv = pc[:, :2] / pc[:, 2:] * [900.0, 900.0] + [640, 360] + rng.normal(0, 0.3, (len(pts), 2))
    point = motion.point_factor(K, pts, uv, 0.5, 100.0, keys.world_from_cam(1), vm)
    edges = view_edges(ids, uv.reshape(-1, 4, 2), np.ones((3, 4), bool), corners, T, K)
    edge = motion.edge_factor(K, edges, np.full(len(edges), 0.4), 100.0, keys.world_from_cam(1), vm)
    for factor in (point, edge):
        lin = factor.linearize(values)
        A = lin.jacobian()[0]  # unit noise, no robust weight at these residuals: A = H
        analytic = np.split(A, np.cumsum([6, 6, 6]), axis=1)
        numeric = _numerical_jacobians(factor, values, kinds)
        for a, n in zip(analytic, numeric, strict=True):
            assert np.allclose(a, n, rtol=1e-4, atol=1e-4 * np.abs(n).max()), a - n
        assert np.abs(analytic[3]).max() > 0.01  # the offset does move the prediction


def test_interpolation_ends_at_the_epochs():
    o_k = gtsam.Pose3(gtsam.Rot3.Rodrigues(0.1, -0.2, 0.3), np.array([0.1, 0.2, 1.0]))
    o_n = gtsam.Pose3(gtsam.Rot3.Rodrigues(0.15, -0.1, 0.35), np.array([0.12, 0.18, 1.05]))
    assert motion.interpolate(o_k, o_n, 0.0)[0].equals(o_k, 1e-12)
    assert motion.interpolate(o_k, o_n, 1.0)[0].equals(o_n, 1e-9)


def test_motion_config_errors_name_the_key():
    with pytest.raises(ConfigError, match=r"(?s)target.motion.model='spline'.*interpolate"):
        MotionConfig(model="spline")
    with pytest.raises(ConfigError, match="time_offset_sigma_ms"):
        MotionConfig(time_offset_sigma_ms=0.0)
    cfg = pipeline_config({"target": {"motion": {"model": "interpolate"}}})
    assert cfg.moving.motion == MotionConfig(model="interpolate")


OFFSETS_NS = {"cam0": 0, "cam1": 8_000_000, "cam2": -12_000_000, "cam3": 18_000_000}


def test_sim_offsets_recovered_and_without_the_model_worse():
    """4 cameras, 60 frames at 30 fps, the board moving smoothly (motion_hz 0.15: ~0.4 m/s, up to
    ~6 rad/s turning) and each camera exposing at its own unrecorded offset. Measured (seed 1):
    with target.motion.model=interpolate the offsets come out within 0.26 ms (sigma 0.18-0.25
    ms), the cameras within 3.5 mm (|error| / sigma <= 2.3 per axis) at the noise's 0.21 px
    RMSE; without the model 129-274 mm off (|error| / sigma up to 16.5) at 0.57-0.80 px."""
    rig = ring_rig(4, 1)
    obs, truth = simulate_moving_target(
        BOARD, rig, 60, 1, corner_sigma_px=0.15, motion_hz=0.15, exposure_offset_ns=OFFSETS_NS
    )
    assert truth.exposure_offset_ns == OFFSETS_NS
    errors = {}
    for model in ("none", "interpolate"):
        cfg = PipelineConfig(
            moving_target=True, moving=MovingConfig(motion=MotionConfig(model=model))
        )
        result, _, _, more = calibrate_with_ground(obs, BOARD, cfg)
        z, mm = [], []
        for c in result.cameras[1:]:
            T = truth.world_from_cam[c.name]
            mm.append(1e3 * pose_error(c.world_from_cam, T)[1])
            z.append(1e3 * (c.world_from_cam[:3, 3] - T[:3, 3]) / c.marginal.sigma_trans_mm)
        errors[model] = (np.array(mm), np.abs(np.concatenate(z)), result, more)
    mm, z, result, more = errors["interpolate"]
    print("with the model: mm", mm.round(2), "max |z|", z.max().round(2))
    assert mm.max() < 5.0 and z.max() < 4.0, (mm, z)
    assert all(c.reprojection_rmse_px < 0.25 for c in result.cameras)
    offsets = more["moving_target"]["time_offsets"]
    assert offsets["cam0"] == {"offset_ms": 0.0, "sigma_ms": 0.0, "views_interpolated": 22,
                               "reference": True}  # fmt: skip
    for name, true_ns in OFFSETS_NS.items():
        o = offsets[name]
        err = o["offset_ms"] - true_ns / 1e6
        assert abs(err) < 0.5 and abs(err) < 4 * max(o["sigma_ms"], 1e-9) + 1e-6, (name, o)
        assert o["views_interpolated"] >= 15
        print(name, o)
    mm_off, z_off, result_off, more_off = errors["none"]
    assert "time_offsets" not in more_off["moving_target"]
    print("without: mm", mm_off.round(1), "max |z|", z_off.max().round(1))
    assert mm_off.min() > 10 * mm.max() and z_off.max() > 5, (mm_off, z_off)
    assert min(c.reprojection_rmse_px for c in result_off.cameras) > 0.4
