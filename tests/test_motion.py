"""Camera time offsets and target motion (graph/motion.py): the interpolation's analytic
Jacobians against numerical ones, and a simulated smoothly moving board whose cameras expose at
known, unrecorded offsets (5-18 ms): offsets and poses recovered with the model, visibly wrong
without it."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest
from numerical import numerical_jacobians

from extcal_graph.config import pipeline_config
from extcal_graph.errors import ConfigError
from extcal_graph.geometry import pose_error
from extcal_graph.graph import keys, motion
from extcal_graph.graph.edges import view_edges
from extcal_graph.graph.motion import MotionConfig, ViewMotion
from extcal_graph.graph.moving import MovingConfig, calibrate_moving
from extcal_graph.pipeline import PipelineConfig, calibrate_with_ground
from extcal_graph.sim.moving import grid_board_map, ring_rig, simulate_moving_target

BOARD = grid_board_map()
K = np.array([[900.0, 0, 640], [0, 900.0, 360], [0, 0, 1]])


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
    kinds = [(keys.moving_target(3), 6), (keys.world_from_cam(1), 6),
             (keys.moving_target(4), 6), (keys.time_offset_ms(1), 1)]  # fmt: skip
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
        numeric = numerical_jacobians(factor, values, kinds)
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
    with pytest.raises(ConfigError, match="smooth_ratio"):
        MotionConfig(smooth_ratio=1.5)
    assert MotionConfig().model == "auto"
    cfg = pipeline_config({"target": {"motion": {"model": "interpolate"}}})
    assert cfg.moving.motion == MotionConfig(model="interpolate")


def _poses_along(positions: np.ndarray, angles: np.ndarray) -> dict[int, np.ndarray]:
    """target_from_world per set from the target's world positions and rotation angles."""
    out = {}
    for k, (p, a) in enumerate(zip(positions, angles, strict=True)):
        world_from_target = gtsam.Pose3(gtsam.Rot3.Rodrigues(*a), p).matrix()
        out[k] = np.linalg.inv(world_from_target)
    return out


def test_smoothness_separates_smooth_motion_from_independent_poses():
    """The interpolation of a set's neighbours predicts a smoothly moving target (ratio ~0, a
    0.02 here) and not independent random poses (ratio ~0.5-1); a target still
    within noise is no motion to model either (ratio ~0.9)."""
    rng = np.random.default_rng(0)
    n = 40
    timeline = motion.Timeline.from_slots(np.arange(n) * 33_333_333, 33_333_333, 0)
    pts = np.concatenate(list(BOARD.corners_by_id().values()))
    t = np.arange(n)[:, None] / 30.0
    smooth = _poses_along(0.3 * np.sin(2 * t) + [0, 0, 1.5], np.cos(1.5 * t) * [0.5, 0.25, -0.15])
    ratio, triples = motion.smoothness(timeline, smooth, list(range(n)), pts, 2.5)
    assert triples == n - 2 and ratio < 0.05, ratio  # measured 0.023
    random = _poses_along(rng.uniform(-0.4, 0.4, (n, 3)) + [0, 0, 1.5], rng.normal(0, 0.5, (n, 3)))
    ratio, _ = motion.smoothness(timeline, random, list(range(n)), pts, 2.5)
    assert ratio > 0.4, ratio
    still = _poses_along(rng.normal(0, 1e-3, (n, 3)) + [0, 0, 1.5], rng.normal(0, 1e-3, (n, 3)))
    ratio, _ = motion.smoothness(timeline, still, list(range(n)), pts, 2.5)
    assert ratio > 0.5, ratio
    # a gap wider than max_gap_frames periods breaks the triples: too few to decide
    sparse = motion.Timeline.from_slots(np.arange(n) * 200_000_000, 33_333_333, 0)
    choice = motion.choose_model(MotionConfig(), sparse, smooth, list(range(n)), pts)
    assert choice.model == "none" and choice.triples == 0 and "min_triples" in choice.reason
    fixed = motion.choose_model(MotionConfig(model="none"), timeline, smooth, list(range(n)), pts)
    assert fixed == motion.MotionChoice("none", "none", "target.motion.model=none")


def test_auto_keeps_one_pose_per_set_when_the_target_jumps():
    """The simulator's default moving target takes an independent random pose per set (the
    honesty and depth-prior tests' case): auto measures it far from smooth (0.79-0.89 in
    seeds 0-2) and uses no motion model, no clock offsets."""
    obs, _ = simulate_moving_target(BOARD, ring_rig(5, 1), 60, 1, corner_sigma_px=0.15)
    _, rep = calibrate_moving(obs, BOARD, MovingConfig())
    choice = rep.motion_model
    assert choice.requested == "auto" and choice.model == "none", choice
    assert choice.smooth_ratio > 0.5 and choice.triples > 40, choice
    assert "does not move smoothly" in choice.reason and not rep.time_offsets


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
    for model in ("none", "interpolate", "auto"):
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
    # auto measures the motion smooth (ratio 0.036 here) and solves exactly as interpolate
    auto = errors["auto"][3]["moving_target"]["motion_model"]
    assert auto["requested"] == "auto" and auto["model"] == "interpolate", auto
    assert auto["smooth_ratio"] < 0.1 and "moves smoothly" in auto["reason"]
    assert np.array_equal(errors["auto"][0], mm)
    assert more["moving_target"]["motion_model"] == {
        "requested": "interpolate", "model": "interpolate",
        "reason": "target.motion.model=interpolate",
    }  # fmt: skip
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
