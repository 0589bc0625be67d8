"""Ground alignment in the moving-target mode (ground.py, a free floor): a simulated ring rig on
a floor (sim/moving.py draws the floor and the waved board into each camera's depth map); the floor
plane variable against the simulator's floor, cameras without a floor, the pipeline's world."""

from __future__ import annotations

import dataclasses
import re

import gtsam
import numpy as np
import pytest

from extcal_graph.camera import PinholeIntrinsics, zed2i_1080p
from extcal_graph.floor import FloorConfig, find_floor_candidate, fit_floor_without_prior
from extcal_graph.gates import GateConfig, evaluate_gates
from extcal_graph.geometry import pose_error
from extcal_graph.graph.build import GraphConfig
from extcal_graph.graph.ground_factor import floor_plane_residual
from extcal_graph.graph.moving import MovingConfig, calibrate_moving
from extcal_graph.ground import GroundConfig, finish_ground, plan_ground
from extcal_graph.ground_frame import camera_attitude, up_vector
from extcal_graph.pipeline import PipelineConfig, calibrate_with_ground
from extcal_graph.report.ground_json import ground_json, world_json
from extcal_graph.sim.moving import grid_board_map, ring_rig, simulate_moving_target

BOARD = grid_board_map()
FLOOR = (np.array([0.0, 0.0, 1.0]), 0.0)  # the ring rig's world: +Z up, floor at z = 0
INTR = zed2i_1080p().scaled(0.5)  # 960 x 540: a quarter of the pixels, same field of view


def _sim(seed=0, n_frames=50, floor=FLOOR, depth_scales=None):
    rig = ring_rig(4, seed, intrinsics=INTR)
    for name, s in (depth_scales or {}).items():
        cam = next(c for c in rig.cameras if c.name == name)
        cam.depth_scale = s
    return simulate_moving_target(BOARD, rig, n_frames, seed, depth_k_per_m=0.001, floor=floor)


@pytest.fixture(scope="module")
def solved():
    """4 cameras x 50 frames, cam2 with a 0.5 % depth scale error; with and without the floor."""
    obs, truth = _sim(depth_scales={"cam2": 1.005})
    mc = MovingConfig()
    plan = plan_ground(obs, BOARD, GroundConfig(auto_align=True), moving=mc)
    res, _ = calibrate_moving(obs, BOARD, mc, plan.extra_factors, plan.on_solved)
    res0, _ = calibrate_moving(obs, BOARD, mc)
    aligned, world, ground = finish_ground(res, plan)
    world, ground = world_json(world), ground_json(ground)
    return obs, truth, plan, res, res0, aligned, world, ground


def _true_height(truth, name):
    T = truth.world_from_cam[name]
    return float(truth.floor_up @ T[:3, 3] - truth.floor_offset_m)


def test_floor_plane_jacobians_match_numerical():
    fit = fit_floor_without_prior(*_plane_depth([(np.array([0.0, -0.96, -0.28]), 1.5)]), None)
    assert not isinstance(fit, str), fit
    rng = np.random.default_rng(3)
    pose = gtsam.Pose3(gtsam.Rot3.Expmap(rng.normal(0, 0.3, 3)), rng.normal(0, 1, 3))
    plane = gtsam.OrientedPlane3(gtsam.Unit3(np.array([0.1, -0.2, 0.97])), -0.7)
    s = 1.01
    r0, J = floor_plane_residual(pose, s, plane, fit, True)
    eps = 1e-6
    for k in range(6):
        dv = np.zeros(6)
        dv[k] = eps
        r1, _ = floor_plane_residual(pose.retract(dv), s, plane, fit)
        np.testing.assert_allclose((r1 - r0) / eps, J[0][:, k], atol=1e-5)
    r1, _ = floor_plane_residual(pose, s + eps, plane, fit)
    np.testing.assert_allclose((r1 - r0) / eps, J[1][:, 0], atol=1e-5)
    for k in range(3):
        dv = np.zeros(3)
        dv[k] = eps
        r1, _ = floor_plane_residual(pose, s, plane.retract(dv), fit)
        np.testing.assert_allclose((r1 - r0) / eps, J[2][:, k], atol=1e-5)


def test_world_up_heights_and_tilts_against_truth(solved):
    obs, truth, plan, res, res0, aligned, world, ground = solved
    assert plan.used == [0, 1, 2, 3] and ground["floor_factors"] == 4
    # the floor variable's normal is the true floor normal (both in the reference camera frame)
    angle = np.degrees(np.arccos(np.clip(plan.solved.normal @ truth.floor_up, -1, 1)))
    assert angle < 0.1, angle  # measured 0.002 deg
    W = np.asarray(world["world_from_solve"])
    up_err = np.degrees(np.arccos(np.clip((W[:3, :3] @ truth.floor_up) @ up_vector("+Y"), -1, 1)))
    assert up_err < 0.1, up_err
    print(
        f"\nfloor normal error {angle:.4f} deg, world up error {up_err:.4f} deg, floor sigma "
        f"{ground['floor_sigma_tilt_deg']:.4f} deg / {ground['floor_sigma_offset_mm']:.2f} mm"
    )
    for c in aligned.cameras:
        att = camera_attitude(c.world_from_cam, "+Y")
        err_mm = 1e3 * (att["height_m"] - _true_height(truth, c.name))
        sigma_mm = ground["cameras"][c.name]["sigma_height_mm"]
        # measured |err| <= 0.3 mm; sigma 1.2-1.4 mm (the floor fit's assumed 2 mm minimum)
        assert abs(err_mm) < 2.0 and abs(err_mm) < 3 * sigma_mm, (c.name, err_mm, sigma_mm)
        T = truth.world_from_cam[c.name]
        true_tilt = np.degrees(np.arccos(np.clip(-(T[:3, 1] @ truth.floor_up), -1, 1)))
        assert abs(att["tilt_deg"] - true_tilt) < 0.05, (c.name, att["tilt_deg"], true_tilt)
        print(
            f"{c.name}: height error {err_mm:+.3f} mm (sigma {sigma_mm:.2f} mm), tilt error "
            f"{att['tilt_deg'] - true_tilt:+.4f} deg (sigma "
            f"{ground['cameras'][c.name]['sigma_tilt_deg']:.4f} deg)"
        )
        assert evaluate_gates(c, GateConfig()).passed
    # the depth scale error of cam2 is absorbed by its scale, not by its height
    assert abs(res.cameras[2].depth_scale - 1.005) < 0.002
    assert abs(ground["cameras"]["cam2"]["floor"]["height_diff_mm"]) < 3.0


def test_relative_poses_not_worse_with_the_floor(solved):
    _, truth, _, res, res0, _, _, _ = solved
    for c, c0 in zip(res.cameras, res0.cameras, strict=True):
        rot, trans = pose_error(c.world_from_cam, truth.world_from_cam[c.name])
        rot0, trans0 = pose_error(c0.world_from_cam, truth.world_from_cam[c.name])
        print(c.name, f"{1e3 * trans0:.3f} -> {1e3 * trans:.3f} mm, {rot0:.4f} -> {rot:.4f} deg")
        assert trans < 0.002 and rot < 0.05, (c.name, trans, rot)
        assert trans <= trans0 + 1e-4 and rot <= rot0 + 0.005, (c.name, trans, trans0, rot, rot0)


def test_ground_frame_origin_and_yaw(solved):
    _, _, _, _, _, aligned, world, _ = solved
    assert world["frame"] == "ground" and world["up"] == "+Y"
    assert world["solve_frame"] == "reference_camera"
    ref = aligned.cameras[0].world_from_cam
    # origin = the reference camera's foot: the camera stands straight above it
    np.testing.assert_allclose(ref[[0, 2], 3], 0.0, atol=1e-9)
    # yaw: the reference camera's x axis lies in the world's x-y plane (up = +Y), along +X
    x = ref[:3, 0]
    assert x[0] > 0.99 and abs(x[2]) < 1e-9


def _plane_depth(planes, intr=None):
    """A depth map of the nearest of planes (normal_cam towards the camera, height) and intr."""
    intr = intr or PinholeIntrinsics(320, 240, 250.0, 250.0, 159.5, 119.5)
    v, u = np.mgrid[0 : intr.height, 0 : intr.width]
    rays = np.stack([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, np.ones(u.shape)], -1)
    z = np.full(u.shape, np.inf)
    for n, h in planes:
        zp = -h / (rays @ n)
        z = np.where((zp > 0) & (zp < z), zp, z)
    z = np.where(np.isfinite(z) & (z < 8), z, np.nan)
    rng = np.random.default_rng(0)
    return (z + rng.normal(0, 1, z.shape) * 1e-3 * z**2).astype(np.float32), None, intr


def test_floor_candidate_reasons():
    cfg = FloorConfig(pixel_stride=2, min_inliers=200)
    wall = (np.array([0.0, 0.0, -1.0]), 3.0)  # a wall 3 m ahead: normal towards the camera
    out = find_floor_candidate(*_plane_depth([wall]), cfg)
    assert isinstance(out, str) and out.startswith("no plane within 45 deg of the camera's up")
    # tilted more than the tolerance: a camera pitched 60 deg down sees the floor as a "wall"
    c, s = np.cos(np.radians(60)), np.sin(np.radians(60))
    steep = (np.array([0.0, -c, -s]), 1.5)
    assert isinstance(find_floor_candidate(*_plane_depth([steep]), cfg), str)
    out = find_floor_candidate(
        *_plane_depth([steep]), dataclasses.replace(cfg, up_tolerance_deg=70)
    )
    assert not isinstance(out, str) and abs(out[1] - 1.5) < 0.01
    # floor (lower half) plus a table top 0.7 m higher over part of it: two up-facing planes
    floor, table = (np.array([0.0, -1.0, 0.0]), 1.5), (np.array([0.0, -1.0, 0.0]), 0.8)
    d, conf, intr = _plane_depth([floor])
    d_table, _, _ = _plane_depth([table])
    d = d.copy()
    d[:, : intr.width // 2] = d_table[:, : intr.width // 2]
    out = find_floor_candidate(d, conf, intr, cfg)
    assert isinstance(out, str) and out.startswith("ambiguous floor"), out
    d[:, : intr.width // 6] = d_table[:, : intr.width // 6]
    d[:, intr.width // 6 :] = _plane_depth([floor])[0][:, intr.width // 6 :]
    out = find_floor_candidate(d, conf, intr, cfg)  # a small table: the floor dominates
    assert not isinstance(out, str) and abs(out[1] - 1.5) < 0.01, out


def test_camera_without_floor_gets_a_reason_and_calibrates():
    obs, truth = _sim(seed=1, n_frames=40)
    wall = _plane_depth([(np.array([0.0, 0.0, -1.0]), 3.0)], INTR)[0]
    obs[1].verify_depth_m = wall
    obs[1].verify_confidence = None
    # cam3 sees a platform 0.4 m above the floor instead (same frames: the same seed)
    raised, _ = _sim(seed=1, n_frames=40, floor=(FLOOR[0], 0.4))
    obs[3].verify_depth_m = raised[3].verify_depth_m
    mc = MovingConfig()
    plan = plan_ground(obs, BOARD, GroundConfig(auto_align=True, up="+Z"), moving=mc)
    res, _ = calibrate_moving(obs, BOARD, mc, plan.extra_factors, plan.on_solved)
    aligned, world, ground = finish_ground(res, plan)
    world, ground = world_json(world), ground_json(ground)
    assert plan.used == [0, 2]
    floor = {n: c["floor"] for n, c in ground["cameras"].items()}
    assert floor["cam0"]["used"] and floor["cam2"]["used"]
    assert floor["cam1"]["reason"].startswith("no plane within 45 deg"), floor["cam1"]
    assert floor["cam3"]["reason"].startswith("disagrees with the floor of 2"), floor["cam3"]
    # the platform is 400 mm above the floor in the simulation; the height difference is read
    # off two fitted planes in cameras placed to ~1 mm (below): within 5 mm of the truth
    m = re.search(r"by ([0-9.]+) deg / ([0-9]+) mm", floor["cam3"]["reason"])
    assert m and float(m.group(1)) < 1.0 and abs(int(m.group(2)) - 400) <= 5, floor["cam3"]
    assert world is not None and world["up"] == "+Z"
    for c in res.cameras:  # 960 x 540, 40 frames: the floor-free solve is at 0.1-1.2 mm
        rot, trans = pose_error(c.world_from_cam, truth.world_from_cam[c.name])
        assert trans < 0.002 and rot < 0.05, (c.name, trans, rot)
        assert evaluate_gates(c, GateConfig()).passed
    for c in aligned.cameras:  # two cameras' floor defines the ground for all
        err = camera_attitude(c.world_from_cam, "+Z")["height_m"] - _true_height(truth, c.name)
        assert abs(err) < 0.002, (c.name, err)
        print(f"{c.name}: height error with 2 floor cameras {1e3 * err:+.3f} mm")
    obs[2].verify_depth_m = None
    plan = plan_ground(obs, BOARD, GroundConfig(auto_align=True), moving=mc)
    assert plan.floor_skipped[2].startswith("no depth map")


def test_pipeline_moving_ground_world_block_and_reference_frame():
    obs, truth = _sim(seed=2, n_frames=40)
    base = PipelineConfig(moving_target=True, ground=GroundConfig(auto_align=True, up="+Z"))
    result, gates, world, extra = calibrate_with_ground(obs, BOARD, base)
    assert world["frame"] == "ground" and world["up"] == "+Z"
    assert extra["ground"]["aligned"] and extra["ground"]["floor_factors"] == 4
    assert "moving_target" in extra and all(g.passed for g in gates.values())
    for c in result.cameras:
        h = extra["ground"]["cameras"][c.name]["height_m"]
        assert abs(h - c.world_from_cam[2, 3]) < 1e-12
        assert abs(h - _true_height(truth, c.name)) < 0.002
    # world.reference_frame: the origin is the target's origin at that frame, on the floor
    k = next(f.frame_index for f in obs[0].frames if len(f.ids) >= 8)
    # (and no depth factors: the floor factors then carry no depth-scale key)
    cfg = dataclasses.replace(
        base, moving=MovingConfig(reference_frame=k, graph=GraphConfig(use_depth=False))
    )
    result, _, world, extra = calibrate_with_ground(obs, BOARD, cfg)
    assert world["solve_frame"] == "target" and world["reference_frame"] == k
    assert all(c.depth_scale is None for c in result.cameras)
    ref_from_target = truth.world_from_target[k]
    true_target_h = truth.floor_up @ ref_from_target[:3, 3] - truth.floor_offset_m
    # the camera's position relative to the target's foot, true vs solved in the ground frame
    foot = ref_from_target[:3, 3] - true_target_h * truth.floor_up
    cam0 = result.cameras[0].world_from_cam
    assert abs(np.linalg.norm(cam0[:3, 3]) - np.linalg.norm(foot)) < 0.003
    assert abs(cam0[2, 3] - _true_height(truth, "cam0")) < 0.003
    # without auto_align the moving output is unchanged: no ground block, reference camera world
    plain = dataclasses.replace(base, ground=GroundConfig())
    _, _, world, extra = calibrate_with_ground(obs, BOARD, plain)
    assert world["frame"] == "reference_camera" and "ground" not in extra
