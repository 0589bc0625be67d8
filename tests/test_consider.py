"""Consider covariances (graph/consider.py) on the fast simulator: intrinsics errors of the stated
size are covered by the reported sigma, a focal error with depth is no longer a 70-sigma error,
and the consider term equals the finite difference of a re-solve."""

from __future__ import annotations

import dataclasses

import gtsam
import numpy as np
import pytest

from extcal_graph.camera import IntrinsicsSigma, PinholeIntrinsics
from extcal_graph.graph.build import GraphConfig
from extcal_graph.graph.calibrate import CalibrationConfig, calibrate_observations
from extcal_graph.graph.consider import ConsiderConfig
from extcal_graph.graph.marginals import world_axis_sigmas
from extcal_graph.graph.noise import NoiseConfig
from extcal_graph.markers import box_marker_map
from extcal_graph.sim.observations import ObservationNoise, simulate_observations
from extcal_graph.sim.rig import default_rig

MAP = box_marker_map()
F_REL, C_PX = 0.003, 2.0  # the stated sigma of the coverage test


def _with_intrinsics(obs, ci, fx=0.0, fy=0.0, cx=0.0, cy=0.0, sigma=None):
    """Camera ci's observations with its intrinsics moved by (fx, fy, cx, cy) px: the graph
    then believes wrong intrinsics, the corners stay where the true camera saw them."""
    o = obs[ci]
    i = o.intrinsics
    wrong = PinholeIntrinsics(i.width, i.height, i.fx + fx, i.fy + fy, i.cx + cx, i.cy + cy)
    obs[ci] = dataclasses.replace(o, intrinsics=wrong, intrinsics_sigma=sigma)


def _world_errors(cam, truth):
    """(rotation error deg, translation error mm) per world axis."""
    T = cam.world_from_cam
    dR = T[:3, :3] @ truth[:3, :3].T
    rot = np.degrees(gtsam.Rot3(dR).ypr()[::-1])  # small angles: about x, y, z
    return rot, 1e3 * (T[:3, 3] - truth[:3, 3])


def _run(seed: int, perturb: bool, cfg=CalibrationConfig(), n_cams: int = 4):
    rig = default_rig(MAP, n_cams, seed)
    obs = simulate_observations(MAP, rig, 5, ObservationNoise(), seed)
    rng = np.random.default_rng(500 + seed)
    for ci, o in enumerate(obs):
        i = o.intrinsics
        sig = IntrinsicsSigma(F_REL * i.fx, F_REL * i.fy, C_PX, C_PX, "test")
        d = rng.normal(0, 1, 4) * [sig.fx_px, sig.fy_px, C_PX, C_PX] if perturb else np.zeros(4)
        _with_intrinsics(obs, ci, *d, sigma=sig)
    return rig, calibrate_observations(obs, MAP, cfg)


CONSIDERED = CalibrationConfig(graph=GraphConfig(refine_intrinsics="off"))


def test_intrinsics_errors_of_the_stated_size_are_covered():
    """>= 60 cameras with intrinsics drawn from the stated sigma: 3-sigma coverage of the world
    axes >= 97 % with the consider part; without it (the covariance before) far below."""
    z_with, z_without = [], []
    for seed in range(15):
        rig, res = _run(seed, perturb=True, cfg=CONSIDERED)
        for c in res.cameras:
            assert c.consider is not None and c.consider.intrinsics_treatment == "considered"
            rot, trans = _world_errors(c, rig.camera(c.name).world_from_cam)
            r0, t0 = world_axis_sigmas(c.world_from_cam, c.consider.covariance_without)
            z_with.append(np.r_[rot / c.marginal.sigma_rot_deg, trans / c.marginal.sigma_trans_mm])
            z_without.append(np.r_[rot / r0, trans / t0])
    z_with, z_without = np.abs(np.array(z_with)), np.abs(np.array(z_without))
    assert len(z_with) >= 60
    cover_with = float(np.mean(z_with <= 3.0))
    cover_without = float(np.mean(z_without <= 3.0))
    print(f"3-sigma coverage: {cover_with:.3f} with, {cover_without:.3f} without the consider part")
    assert cover_with >= 0.97
    assert cover_without < 0.8
    # not inflated beyond use: the normalised errors' RMS is not tiny
    assert np.sqrt(np.mean(z_with**2)) > 0.3


def test_focal_one_percent_with_depth_is_inside_its_sigma():
    """fx, fy 1 % too large with depth (the depth scale absorbs it): the error was tens of
    sigmas; with a stated focal sigma of 0.5 % it is about 2 sigma along the worst axis."""
    rig = default_rig(MAP, 4, 3)
    obs = simulate_observations(MAP, rig, 5, ObservationNoise(), 3)
    i = obs[0].intrinsics
    sig = IntrinsicsSigma(0.005 * i.fx, 0.005 * i.fy, 2.0, 2.0, "test")
    _with_intrinsics(obs, 0, 0.01 * i.fx, 0.01 * i.fy, sigma=sig)
    res = calibrate_observations(obs, MAP, CONSIDERED)
    cam = res.cameras[0]
    assert cam.n_depth_samples > 0 and cam.depth_scale is not None
    _, trans = _world_errors(cam, rig.camera(cam.name).world_from_cam)
    _, t0 = world_axis_sigmas(cam.world_from_cam, cam.consider.covariance_without)
    before = float(np.max(np.abs(trans) / t0))
    after = float(np.max(np.abs(trans) / cam.marginal.sigma_trans_mm))
    print(f"error {np.linalg.norm(trans):.1f} mm: {before:.1f} sigma before, {after:.2f} after")
    assert np.linalg.norm(trans) > 10.0  # the error is real
    assert before > 15.0
    assert after < 3.0


def test_intrinsics_errors_of_the_stated_size_are_covered_when_refined():
    """The same cameras with graph.refine_intrinsics=auto (the default): the cameras whose data
    give fx at least as well as the stated sigma are refined (their calibration a variable of
    the graph), the others considered; 3-sigma coverage of the world axes >= 97 % still, and
    the refined focal lengths within 3 posterior sigmas of the truth for >= 97 %."""
    z, zf, treatments = [], [], []
    for seed in range(15):
        rig, res = _run(seed, perturb=True)
        for c in res.cameras:
            treatments.append(c.intrinsics.treatment)
            rot, trans = _world_errors(c, rig.camera(c.name).world_from_cam)
            z.append(np.r_[rot / c.marginal.sigma_rot_deg, trans / c.marginal.sigma_trans_mm])
            if c.intrinsics.treatment == "refined":
                true_fx = rig.camera(c.name).intrinsics.fx
                sigma_fx = c.intrinsics.posterior_sigma_px[0]
                zf.append((c.intrinsics.posterior.fx - true_fx) / sigma_fx)
    z = np.abs(np.array(z))
    n_refined = treatments.count("refined")
    print(f"{n_refined} of {len(treatments)} refined; 3-sigma coverage {np.mean(z <= 3):.3f}")
    assert n_refined >= 10 and set(treatments) <= {"refined", "considered"}
    assert float(np.mean(z <= 3.0)) >= 0.97
    assert float(np.mean(np.abs(zf) <= 3.0)) >= 0.97


@pytest.mark.parametrize("which", ["fx", "cx"])
def test_consider_term_matches_the_finite_difference_of_a_re_solve(which):
    """One stated sigma on one intrinsic: the consider part's sigmas equal the pose change of
    re-solving with that intrinsic moved by the sigma (fixed noise weights: the derivative)."""
    cfg = CalibrationConfig(noise=NoiseConfig(estimate_from_residuals=False))
    rig = default_rig(MAP, 3, 7)
    base = simulate_observations(MAP, rig, 5, ObservationNoise(), 7)
    i = base[1].intrinsics
    step = 0.0005 * i.fx if which == "fx" else 0.5
    sig = IntrinsicsSigma(step if which == "fx" else 0, 0, step if which == "cx" else 0, 0, "t")
    obs = list(base)
    _with_intrinsics(obs, 1, sigma=sig)
    res = calibrate_observations(obs, MAP, cfg)
    moved = list(base)
    _with_intrinsics(moved, 1, **{which: step})
    res2 = calibrate_observations(moved, MAP, cfg)
    T0, T1 = res.cameras[1].world_from_cam, res2.cameras[1].world_from_cam
    xi = gtsam.Pose3.Logmap(gtsam.Pose3(np.linalg.inv(T0) @ T1))  # body frame [w, v]
    part = res.cameras[1].consider.covariance_intrinsics
    predicted = np.sqrt(np.diag(part))
    # a single parameter: the part is s s^T, so its diagonal's roots are |shift|
    big = np.argsort(np.abs(xi))[-3:]
    assert np.linalg.norm(xi[3:]) > 1e-4  # the move is measurable (> 0.1 mm)
    np.testing.assert_allclose(predicted[big], np.abs(xi[big]), rtol=0.1)
    # the other cameras hold no intrinsics sigma of their own: nothing added there
    assert res.cameras[0].consider.covariance_intrinsics is None


def test_focal_consider_moves_fx_and_fy_together():
    """fx and fy are one consider parameter, the focal scale: its part equals the re-solve with
    both moved by their sigmas at once (independent fx, fy terms would give sqrt(a^2 + b^2)
    per axis instead of |a + b|, 30 % short where their effects are alike)."""
    cfg = CalibrationConfig(noise=NoiseConfig(estimate_from_residuals=False))
    rig = default_rig(MAP, 3, 7)
    base = simulate_observations(MAP, rig, 5, ObservationNoise(), 7)
    i = base[1].intrinsics
    step = 0.0005 * i.fx
    obs = list(base)
    _with_intrinsics(obs, 1, sigma=IntrinsicsSigma(step, step, 0, 0, "t"))
    res = calibrate_observations(obs, MAP, cfg)
    moved = list(base)
    _with_intrinsics(moved, 1, fx=step, fy=step)
    res2 = calibrate_observations(moved, MAP, cfg)
    T0, T1 = res.cameras[1].world_from_cam, res2.cameras[1].world_from_cam
    xi = gtsam.Pose3.Logmap(gtsam.Pose3(np.linalg.inv(T0) @ T1))  # body frame [w, v]
    info = res.cameras[1].consider
    assert set(info.shifts) == {"cam1.f"}  # one focal parameter (cx, cy: no sigma stated)
    predicted = np.sqrt(np.diag(info.covariance_intrinsics))
    big = np.argsort(np.abs(xi))[-3:]
    assert np.linalg.norm(xi[3:]) > 1e-4  # the move is measurable (> 0.1 mm)
    np.testing.assert_allclose(predicted[big], np.abs(xi[big]), rtol=0.1)
    np.testing.assert_allclose(np.abs(info.shifts["cam1.f"][big]), np.abs(xi[big]), rtol=0.1)


def _floor_adders(rig, cams, height_sigma_m=5e-4, tilt_sigma_rad=2e-4):
    """Floor factors of `cams` from the rig's true floor (fits as exact as a large floor gives)."""
    from extcal_graph.floor import FloorFit, expected_floor_cam, tangent_basis
    from extcal_graph.graph.ground_factor import FloorPlane, floor_factor_adders

    cov = np.diag([tilt_sigma_rad**2, tilt_sigma_rad**2, height_sigma_m**2])
    fits = {}
    for ci in cams:
        n, h = expected_floor_cam(rig.cameras[ci].world_from_cam, rig.floor_normal_world,
                                  rig.floor_offset_m)  # fmt: skip
        fits[ci] = FloorFit(n, h, tangent_basis(n), cov, cov, (0.0, 0.0), 10_000, 10_000, 0.005,
                            (1.0, 1.0))  # fmt: skip
    return floor_factor_adders(fits, FloorPlane(rig.floor_normal_world, rig.floor_offset_m))


def test_consider_re_solves_hold_the_floor_factors():
    """With floor factors in the graph (ground.auto_align), the consider part of a focal sigma
    is the pose change of a re-solve that holds the floor too; the floor changes it (it pins
    the camera's height and tilt), so a re-solve without it would be wrong."""
    cfg = CalibrationConfig(noise=NoiseConfig(estimate_from_residuals=False))
    rig = default_rig(MAP, 3, 7)
    base = simulate_observations(MAP, rig, 5, ObservationNoise(), 7)
    floor = _floor_adders(rig, range(3))
    step = 0.0005 * base[1].intrinsics.fx  # small: the re-solve is linear in it
    obs = list(base)
    _with_intrinsics(obs, 1, sigma=IntrinsicsSigma(step, 0, 0, 0, "t"))
    res = calibrate_observations(obs, MAP, cfg, extra_factors=floor)
    moved = list(base)
    _with_intrinsics(moved, 1, fx=step)
    res2 = calibrate_observations(moved, MAP, cfg, extra_factors=floor)
    no_floor = calibrate_observations(obs, MAP, cfg)
    T0, T1 = res.cameras[1].world_from_cam, res2.cameras[1].world_from_cam
    xi = gtsam.Pose3.Logmap(gtsam.Pose3(np.linalg.inv(T0) @ T1))  # body frame [w, v]
    with_floor = np.sqrt(np.diag(res.cameras[1].consider.covariance_intrinsics))
    without = np.sqrt(np.diag(no_floor.cameras[1].consider.covariance_intrinsics))
    # one parameter: the part is s s^T, so its diagonal's roots are |shift|
    err_with = np.linalg.norm(with_floor - np.abs(xi)) / np.linalg.norm(xi)
    err_without = np.linalg.norm(without - np.abs(xi)) / np.linalg.norm(xi)
    print(f"consider part against the re-solve with the floor: {err_with:.1%} off (floor in the "
          f"re-solves), {err_without:.1%} off (floor left out)")  # fmt: skip
    assert np.linalg.norm(xi[3:]) > 3e-4  # the move is measurable (> 0.3 mm)
    assert err_with < 0.1
    assert err_without > 0.2  # the floor changes what the focal error does


def test_fixed_treatment_and_unstated_sigma_add_nothing():
    rig = default_rig(MAP, 3, 2)
    obs = simulate_observations(MAP, rig, 5, ObservationNoise(), 2)
    i = obs[0].intrinsics
    _with_intrinsics(obs, 0, sigma=IntrinsicsSigma(0.01 * i.fx, 0.01 * i.fy, 5, 5, "test"))
    fixed = calibrate_observations(obs, MAP, CalibrationConfig(consider=ConsiderConfig("fixed")))
    cam = fixed.cameras[0]
    assert cam.consider.intrinsics_treatment == "fixed"
    np.testing.assert_array_equal(cam.marginal.covariance, cam.consider.covariance_without)
    # no stated sigma (a stream in memory): exact, and said so
    res = calibrate_observations(obs, MAP, CalibrationConfig())
    other = res.cameras[1]
    assert other.consider.intrinsics_treatment == "fixed"
    assert other.consider.intrinsics_sigma.origin == "none"
    # a global override reaches every camera
    override = ConsiderConfig(sigma_f_rel=0.002, sigma_c_px=1.0)
    over = CalibrationConfig(graph=GraphConfig(refine_intrinsics="off"), consider=override)
    res = calibrate_observations(obs, MAP, over)
    s = res.cameras[1].consider.intrinsics_sigma
    assert s.origin == "config" and s.cx_px == 1.0
    assert s.fx_px == pytest.approx(0.002 * obs[1].intrinsics.fx)
    assert res.cameras[1].consider.intrinsics_treatment == "considered"


def test_camera_json_intrinsics_sigma_is_read_and_checked(tmp_path):
    from extcal_graph.errors import InputError
    from extcal_graph.sources.folder import read_intrinsics_sigma

    path = tmp_path / "camera.json"
    path.write_text('{"model": "pinhole"}')
    assert read_intrinsics_sigma(path) is None  # not stated: exact
    path.write_text('{"intrinsics_sigma": {"fx": 1.5, "fy": 1.5, "cx": 2, "cy": 3}}')
    s = read_intrinsics_sigma(path)
    assert (s.fx_px, s.cy_px, s.origin) == (1.5, 3.0, "camera.json")
    path.write_text('{"intrinsics_sigma": {"fx": -1, "fy": 1, "cx": 2, "cy": 3}}')
    with pytest.raises(InputError) as e:
        read_intrinsics_sigma(path)
    assert "intrinsics_sigma.fx" in str(e.value) and "camera.json" in str(e.value)


def test_map_placement_sigma_from_metadata_default_and_config(tmp_path):
    from extcal_graph.errors import InputError
    from extcal_graph.graph.consider import map_sigma
    from extcal_graph.markers import load_marker_map, save_marker_map

    box = map_sigma(MAP, ConsiderConfig())
    assert (box.tag_sigma_mm, box.tag_sigma_deg) == (0.5, 0.1) and "box" in box.origin
    stated = dataclasses.replace(MAP, tag_sigma_mm=1.0, tag_sigma_deg=None)
    save_marker_map(stated, tmp_path / "m.parquet")
    back = load_marker_map(tmp_path / "m.parquet")
    assert back.tag_sigma_mm == 1.0 and back.tag_sigma_deg is None
    ms = map_sigma(back, ConsiderConfig())
    assert (ms.tag_sigma_mm, ms.tag_sigma_deg, ms.origin) == (1.0, 0.1, "marker map metadata")
    assert map_sigma(back, ConsiderConfig(tag_sigma_mm=0.2)).tag_sigma_mm == 0.2
    # a malformed entry names the file
    import json

    import pyarrow.parquet as pq

    table = pq.read_table(tmp_path / "m.parquet")
    meta = dict(table.schema.metadata)
    key = next(iter(meta))
    info = json.loads(meta[key])
    info["tag_sigma_mm"] = "x"
    info.pop("content_sha256")  # a hand-edited map without our content hash (docs/marker-map.md)
    pq.write_table(table.replace_schema_metadata({key: json.dumps(info)}), tmp_path / "bad.parquet")
    with pytest.raises(InputError) as e:
        load_marker_map(tmp_path / "bad.parquet")
    assert "tag_sigma_mm" in str(e.value) and "bad.parquet" in str(e.value)


def test_tag_placement_errors_are_covered_by_the_map_consider():
    """Tags displaced by the stated placement sigma (the truth), the nominal map in the graph:
    with consider.map=considered the 3-sigma coverage holds; without, it does not."""
    rng = np.random.default_rng(11)
    mm, deg = 0.5, 0.1
    faces = []
    for f in MAP.faces:
        moved = []
        for c in f.corners_m:
            R = gtsam.Rot3.Expmap(np.radians(rng.normal(0, deg, 3))).matrix()
            centre = c.mean(axis=0)
            moved.append(centre + (c - centre) @ R.T + rng.normal(0, mm * 1e-3, 3))
        faces.append(dataclasses.replace(f, corners_m=np.array(moved)))
    truth_map = dataclasses.replace(MAP, faces=faces)
    cfg = CalibrationConfig(consider=ConsiderConfig(map="considered"))
    z_with, z_without = [], []
    for seed in range(6):
        rig = default_rig(MAP, 4, seed)
        obs = simulate_observations(truth_map, rig, 5, ObservationNoise(), seed)
        res = calibrate_observations(obs, MAP, cfg)
        for c in res.cameras:
            assert c.consider.map_treatment == "considered"
            rot, trans = _world_errors(c, rig.camera(c.name).world_from_cam)
            r0, t0 = world_axis_sigmas(c.world_from_cam, c.consider.covariance_without)
            z_with.append(np.r_[rot / c.marginal.sigma_rot_deg, trans / c.marginal.sigma_trans_mm])
            z_without.append(np.r_[rot / r0, trans / t0])
    z_with, z_without = np.abs(np.array(z_with)), np.abs(np.array(z_without))
    cover_with, cover_without = float(np.mean(z_with <= 3)), float(np.mean(z_without <= 3))
    print(f"map: 3-sigma coverage {cover_with:.3f} with, {cover_without:.3f} without")
    assert cover_with >= 0.97
    assert cover_without < 0.97


def test_moving_target_consider_matches_a_re_solve_and_reaches_the_other_cameras():
    """Moving board: the cameras share the target poses, so one camera's focal error moves the
    others too; the consider part of both equals the re-solve with fx moved by its sigma."""
    from extcal_graph.graph.moving import MovingConfig, calibrate_moving
    from extcal_graph.sim.moving import grid_board_map, ring_rig, simulate_moving_target

    board = grid_board_map()
    obs, _ = simulate_moving_target(board, ring_rig(4, 3), 40, 3)
    step = 0.002 * obs[1].intrinsics.fx
    stated = list(obs)
    _with_intrinsics(stated, 1, sigma=IntrinsicsSigma(step, 0, 0, 0, "test"))
    res, _ = calibrate_moving(stated, board, MovingConfig())
    moved = list(obs)
    _with_intrinsics(moved, 1, fx=step)
    res2, _ = calibrate_moving(moved, board, MovingConfig())
    for ci in (1, 2):
        T0, T1 = res.cameras[ci].world_from_cam, res2.cameras[ci].world_from_cam
        xi = gtsam.Pose3.Logmap(gtsam.Pose3(np.linalg.inv(T0) @ T1))
        predicted = np.sqrt(np.diag(res.cameras[ci].consider.covariance_intrinsics))
        big = np.argsort(np.abs(xi))[-3:]
        assert np.linalg.norm(xi[3:]) > 1e-3  # millimetres: measurable
        np.testing.assert_allclose(predicted[big], np.abs(xi[big]), rtol=0.05)
    assert res.cameras[1].consider.intrinsics_treatment == "considered"
    assert res.cameras[2].consider.intrinsics_treatment == "fixed"  # its own: none stated


def _moved_tag(board, tid: int, dz_m: float):
    """The board with tag `tid` moved by dz_m along the board normal (target frame z)."""
    f = board.faces[0]
    corners = f.corners_m.copy()
    corners[list(f.ids).index(tid), :, 2] += dz_m
    return dataclasses.replace(board, faces=[dataclasses.replace(f, corners_m=corners)])


def test_moving_target_map_consider_matches_a_re_solve():
    """Moving board, consider.map=considered: a tag's one-sigma shift of every camera (the
    JSON's error_budget.shifts) equals the central difference of two full re-solves with that
    tag moved by +- its sigma in the map; the shifts make up the map's covariance part."""
    from extcal_graph.graph.moving import MovingConfig, calibrate_moving
    from extcal_graph.sim.moving import grid_board_map, ring_rig, simulate_moving_target

    board = grid_board_map(2, 2)
    obs, _ = simulate_moving_target(board, ring_rig(3, 3), 30, 3)
    # 0.1 mm: 0.04 px at 2.5 m, inside the robust loss's linear range (the whole engine at
    # 1 mm re-weights the tag's corners and is not linear in the move any more)
    sigma_mm = 0.1
    consider = ConsiderConfig(intrinsics="fixed", map="considered", tag_sigma_mm=sigma_mm)
    res, _ = calibrate_moving(obs, board, MovingConfig(consider=consider))
    ends = [
        calibrate_moving(obs, _moved_tag(board, 1, sign * sigma_mm * 1e-3), MovingConfig())[0]
        for sign in (1, -1)
    ]
    for ci in (1, 2):
        info = res.cameras[ci].consider
        assert info.map_treatment == "considered" and info.map_sigma.origin == "config"
        assert len(info.shifts) == 4 * 6  # every tag, every axis
        T0 = res.cameras[ci].world_from_cam
        xi = [gtsam.Pose3.Logmap(gtsam.Pose3(np.linalg.inv(T0) @ e.cameras[ci].world_from_cam))
              for e in ends]  # fmt: skip
        central = (xi[0] - xi[1]) / 2
        assert np.linalg.norm(central[3:]) > 2e-5  # 20 um or more: measurable
        big = np.argsort(np.abs(central))[-3:]
        np.testing.assert_allclose(info.shifts["tag1.tz"][big], central[big], rtol=0.08)
        summed = sum(np.outer(s, s) for s in info.shifts.values())
        np.testing.assert_allclose(info.covariance_map, summed, rtol=1e-9)
        np.testing.assert_allclose(
            res.cameras[ci].marginal.covariance, info.covariance_without + summed, rtol=1e-9
        )


def test_moving_target_map_auto_considers_a_hand_built_map_only():
    """consider.map=auto (the default): a moving hand-built target (several faces) gets the
    map's consider part at the hand-built default, a printed board (one face) does not."""
    from extcal_graph.graph.moving import MovingConfig, calibrate_moving
    from extcal_graph.sim.moving import grid_board_map, ring_rig, simulate_moving_target

    assert ConsiderConfig().map == "auto"
    two_faces = grid_board_map(1, 2)
    f = two_faces.faces[0]
    two_faces = dataclasses.replace(
        two_faces,
        faces=[dataclasses.replace(f, name=f"f{k}", ids=f.ids[k : k + 1],
                                   corners_m=f.corners_m[k : k + 1]) for k in range(2)],
    )  # fmt: skip
    for target, want in ((two_faces, "considered"), (grid_board_map(1, 2), "fixed")):
        obs, _ = simulate_moving_target(target, ring_rig(3, 1), 30, 1)
        res, _ = calibrate_moving(obs, target, MovingConfig())
        info = res.cameras[1].consider
        assert info.map_treatment == want
        if want == "considered":
            assert (info.map_sigma.tag_sigma_mm, info.map_sigma.tag_sigma_deg) == (0.5, 0.1)
            assert info.map_sigma.origin == "default for a hand-built box"
            assert len(info.shifts) == 2 * 6
            assert np.trace(info.covariance_map[3:, 3:]) > 0.1 * np.trace(
                info.covariance_without[3:, 3:]
            )
        else:
            assert info.shifts == {} and info.covariance_map is None


@pytest.mark.slow
def test_moving_hand_built_map_errors_are_covered_by_the_default():
    """A hand-built 200 mm cube on the moving path, every tag displaced by the documented
    hand-built level (0.5 mm, 0.1 deg per axis), the nominal map in the graph, 6 seeds x 3
    cameras. Measured: 3-sigma coverage of the world axes 0.870 with the map fixed (RMS of
    error / sigma 2.72), 0.991 with the default consider.map=auto (RMS 1.01)."""
    from extcal_graph.graph.motion import MotionConfig
    from extcal_graph.graph.moving import MovingConfig, calibrate_moving
    from extcal_graph.sim.moving import ring_rig, simulate_moving_target

    cube = box_marker_map(box_size_m=0.2, tag_size_m=0.12)
    z: dict[str, list] = {"fixed": [], "auto": []}
    for seed in range(6):
        rng = np.random.default_rng(100 + seed)
        faces = []
        for f in cube.faces:
            moved = []
            for c in f.corners_m:
                R = gtsam.Rot3.Expmap(np.radians(rng.normal(0, 0.1, 3))).matrix()
                centre = c.mean(axis=0)
                moved.append(centre + (c - centre) @ R.T + rng.normal(0, 0.5e-3, 3))
            faces.append(dataclasses.replace(f, corners_m=np.array(moved)))
        truth_map = dataclasses.replace(cube, faces=faces)
        obs, truth = simulate_moving_target(truth_map, ring_rig(4, seed), 60, seed,
                                            corner_sigma_px=0.15)  # fmt: skip
        for mode, zs in z.items():
            cfg = MovingConfig(motion=MotionConfig(model="none"), consider=ConsiderConfig(map=mode))
            res, _ = calibrate_moving(obs, cube, cfg)
            for c in res.cameras[1:]:
                assert c.consider.map_treatment == ("considered" if mode == "auto" else "fixed")
                rot, trans = _world_errors(c, truth.world_from_cam[c.name])
                zs.append(np.r_[rot / c.marginal.sigma_rot_deg, trans / c.marginal.sigma_trans_mm])
    cover = {m: float(np.mean(np.abs(np.array(v)) <= 3)) for m, v in z.items()}
    print("moving cube, 3-sigma coverage", cover)
    assert len(z["auto"]) == 18
    assert cover["auto"] >= 0.97
    assert cover["fixed"] < 0.9


def test_perturbed_intrinsics_keep_the_lens_model():
    """A fisheye camera's consider re-solves project through its own lens model."""
    from extcal_graph.camera import fisheye_1080p
    from extcal_graph.graph.consider import perturbed_intrinsics

    i = fisheye_1080p()
    moved = perturbed_intrinsics(i, "fx", 1.5)
    assert (moved.lens, moved.fx, moved.fy) == (i.lens, i.fx + 1.5, i.fy)
    np.testing.assert_array_equal(moved.distortion, i.distortion)
    with pytest.raises(ValueError, match="fz"):
        perturbed_intrinsics(i, "fz", 1.0)
