"""The joint graph on fast simulated observations (true projections + the corner/depth error
model of the rendered simulator): accuracy, outlier rejection, honest sigmas, degenerate cameras."""

from __future__ import annotations

import copy

import gtsam
import numpy as np
import pytest
from honesty_bands import check_honest, normalised_errors

from extcal_graph.gates import GateConfig, evaluate_gates
from extcal_graph.geometry import pose_error
from extcal_graph.graph.ambiguity import attach_ambiguities
from extcal_graph.graph.build import pose3
from extcal_graph.graph.calibrate import CalibrationConfig, calibrate_observations
from extcal_graph.graph.factors import DepthPlaneSamples, depth_plane_residuals
from extcal_graph.graph.noise import NoiseConfig
from extcal_graph.markers import box_marker_map
from extcal_graph.observations import FrameObservation
from extcal_graph.sim.observations import ObservationNoise, simulate_observations
from extcal_graph.sim.rig import default_rig

MAP = box_marker_map()


def _run(
    seed: int, n_frames: int = 10, noise=ObservationNoise(), cfg=CalibrationConfig(), mutate=None
):
    rig = default_rig(MAP, 4, seed)
    obs = simulate_observations(MAP, rig, n_frames, noise, seed)
    if mutate is not None:
        mutate(obs, np.random.default_rng(1000 + seed))
    res = calibrate_observations(obs, MAP, cfg)
    return rig, res


def _errors(rig, res):
    out = {}
    for c in res.cameras:
        if c.world_from_cam is None:
            continue
        out[c.name] = pose_error(c.world_from_cam, rig.camera(c.name).world_from_cam)
    return out


def test_depth_factor_jacobian_matches_numerical():
    rng = np.random.default_rng(0)
    T = gtsam.Pose3(gtsam.Rot3.RzRyRx(0.3, -0.2, 0.1), gtsam.Point3(0.5, -2.0, 1.0))
    n = rng.normal(size=(5, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    rays = np.column_stack([rng.normal(0, 0.3, (5, 2)), np.ones(5)])
    offs = rng.normal(0, 0.5, 5)
    samples = DepthPlaneSamples.from_arrays(rays, np.arange(5), n, offs, np.full(5, 2.0))
    _, H, Hs = depth_plane_residuals(T, 1.01, samples, True)
    eps = 1e-7
    num = np.zeros((5, 6))
    for j in range(6):
        d = np.zeros(6)
        d[j] = eps
        rp, _, _ = depth_plane_residuals(T.retract(d), 1.01, samples, False)
        rm, _, _ = depth_plane_residuals(T.retract(-d), 1.01, samples, False)
        num[:, j] = (rp - rm) / (2 * eps)
    np.testing.assert_allclose(H, num, rtol=1e-5, atol=1e-6)
    rp, _, _ = depth_plane_residuals(T, 1.01 + eps, samples, False)
    rm, _, _ = depth_plane_residuals(T, 1.01 - eps, samples, False)
    np.testing.assert_allclose(Hs[:, 0], (rp - rm) / (2 * eps), rtol=1e-6)


def test_accuracy_and_sigma_honesty_over_seeds():
    """30 rigs, 120 cameras: the reported sigma is neither too small nor too large. Per world
    axis RMS(error / sigma) inside the chi-square band of 120 cameras (0.79-1.22) and the 1-,
    2-, 3-sigma coverage inside their binomial bands (tests/honesty_bands.py has the
    derivation); the old one-sided checks (coverage >= 95 %, sigma <= 3 x RMS) let a doubled
    sigma pass."""
    zt, zr = [], []
    for seed in range(30):
        rig, res = _run(seed)
        t, r = normalised_errors(res.cameras, lambda n, rig=rig: rig.camera(n).world_from_cam)
        zt.append(t)
        zr.append(r)
    check_honest(np.concatenate(zt), "static fast sim, translation")
    check_honest(np.concatenate(zr), "static fast sim, rotation")


def test_independent_frames_would_shrink_sigma_dishonestly():
    """With correlated_repeats=False the sigma falls like 1/sqrt(N) while the error does not."""
    dishonest = CalibrationConfig(noise=NoiseConfig(correlated_repeats=False))
    _, res10 = _run(3, 10, cfg=dishonest)
    _, res100 = _run(3, 100, cfg=dishonest)
    _, honest100 = _run(3, 100)
    s10 = np.mean([c.marginal.sigma_trans_mm.max() for c in res10.cameras])
    s100 = np.mean([c.marginal.sigma_trans_mm.max() for c in res100.cameras])
    h100 = np.mean([c.marginal.sigma_trans_mm.max() for c in honest100.cameras])
    assert s100 < s10 / 2.5  # ~1/sqrt(10)
    assert h100 > 3 * s100


def _inject_outliers(fraction: float, with_duplicate: bool):
    def mutate(obs, rng):
        for cam in obs:
            for f in cam.frames:
                if len(f.ids) == 0:
                    continue
                hit = rng.random(f.corners_px.shape[:2]) < fraction
                offset = rng.uniform(3.0, 15.0, hit.sum())
                ang = rng.uniform(0, 2 * np.pi, hit.sum())
                f.corners_px[hit] += np.column_stack([np.cos(ang), np.sin(ang)]) * offset[:, None]
            if with_duplicate:
                # a spare print of the first tag lying elsewhere: same id, other place
                for f in cam.frames:
                    if len(f.ids) == 0:
                        continue
                    fake = f.corners_px[0] + np.array([350.0, 120.0])
                    f.ids = np.append(f.ids, f.ids[0])
                    f.corners_px = np.concatenate([f.corners_px, fake[None]])

    return mutate


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_outliers_and_duplicate_id_do_not_pull_poses(seed):
    rig, clean = _run(seed)
    _, dirty = _run(seed, mutate=_inject_outliers(0.15, True))
    e_clean, e_dirty = _errors(rig, clean), _errors(rig, dirty)
    for name, (r0, t0) in e_clean.items():
        r1, t1 = e_dirty[name]
        # 1.5x the clean error, with a floor of 0.1 mm / 0.005 deg for near-perfect clean cases
        assert t1 <= max(1.5 * t0, t0 + 1e-4), (name, t0, t1)
        assert r1 <= max(1.5 * r0, r0 + 0.005), (name, r0, r1)
    assert all(c.n_tags_rejected > 0 for c in dirty.cameras)
    assert all(c.n_corners_rejected > 0 for c in dirty.cameras)


def test_camera_with_two_corners_fails_its_gate_and_others_are_solved():
    def mutate(obs, rng):
        cam = obs[2]
        for f in cam.frames:
            f.ids = f.ids[:1]
            f.corners_px = f.corners_px[:1].copy()
            f.corners_px[0, 2:] += 40.0  # two corners disagree: only 2 remain
            f.depth = f.depth.select(np.zeros(len(f.depth), bool))

    rig, res = _run(5, mutate=mutate)
    gates = {c.name: evaluate_gates(c, GateConfig()) for c in res.cameras}
    bad = res.cameras[2]
    assert not gates[bad.name].passed
    assert any("undetermined" in r or "corners" in r for r in gates[bad.name].failed)
    for c in res.cameras[:2] + res.cameras[3:]:
        assert gates[c.name].passed, gates[c.name].failed
        r, t = pose_error(c.world_from_cam, rig.camera(c.name).world_from_cam)
        assert t < 0.003 and r < 0.1


def test_camera_without_tags_and_single_tag_camera():
    def mutate(obs, rng):
        for f in obs[0].frames:
            f.ids = np.zeros(0, int)
            f.corners_px = np.zeros((0, 4, 2))
        for f in obs[1].frames:
            f.ids = f.ids[:1]
            f.corners_px = f.corners_px[:1]

    rig = default_rig(MAP, 4, 6)
    obs = simulate_observations(MAP, rig, 10, ObservationNoise(), 6)
    mutate(obs, None)
    res = calibrate_observations(obs, MAP, CalibrationConfig())
    noise = NoiseConfig()
    attach_ambiguities(res.cameras, obs, MAP, res.noise,
                       (noise.depth_sigma_k_per_m, noise.depth_confidence_scale))  # fmt: skip
    g0 = evaluate_gates(res.cameras[0], GateConfig())
    g1 = evaluate_gates(res.cameras[1], GateConfig())
    assert not g0.passed and any("no tag of the marker map" in r for r in g0.failed)
    # one tag (with depth): no count veto; the flip is ruled out and the covariance decides
    # (3 sigma 5.1 mm of the 9 mm required), and the camera is inside what it claims
    c1 = res.cameras[1]
    assert c1.n_tags == 1 and c1.ambiguity.planar
    assert any("ruled out by" in e for e in g1.evidence), g1.evidence
    assert g1.passed and 1.0 < g1.margin < 3.0, g1
    rot, trans = pose_error(c1.world_from_cam, rig.camera(c1.name).world_from_cam)
    assert trans * 1e3 < 3 * np.max(c1.marginal.sigma_trans_mm) < 9.0, trans
    assert rot < 3 * np.max(c1.marginal.sigma_rot_deg) < 0.3, rot
    # a stricter requirement fails it, saying by how much
    strict = evaluate_gates(c1, GateConfig(required_trans_mm=2.0))
    assert not strict.passed and "mm > 2 mm required" in strict.failed[0]
    assert evaluate_gates(res.cameras[2], GateConfig()).passed


def test_bad_initial_pose_with_points_behind_camera_does_not_crash():
    """Cheirality: a frame whose corners imply a pose facing away must not abort the solve."""

    def mutate(obs, rng):
        cam = obs[0]
        f0 = cam.frames[0]
        flipped = copy.deepcopy(f0)
        flipped.corners_px = flipped.corners_px[:, ::-1, :].copy()  # mirrored winding
        cam.frames.append(FrameObservation(99, 0, flipped.ids, flipped.corners_px))

    rig, res = _run(7, mutate=mutate)
    r, t = pose_error(res.cameras[0].world_from_cam, rig.camera(res.cameras[0].name).world_from_cam)
    assert t < 0.003
    assert res.solve.termination == "converged"


def test_depth_scale_bias_is_estimated():
    rig = default_rig(MAP, 4, 11)
    rig.cameras[0].depth_scale = 1.006
    obs = simulate_observations(MAP, rig, 10, ObservationNoise(), 11)
    res = calibrate_observations(obs, MAP, CalibrationConfig())
    assert abs(res.cameras[0].depth_scale - 1.006) < 0.0015
    assert abs(res.cameras[1].depth_scale - 1.0) < 0.0015


def test_pose3_roundtrip():
    T = default_rig(MAP, 1, 0).cameras[0].world_from_cam
    np.testing.assert_allclose(pose3(T).matrix(), T, atol=1e-12)


def _shifted_map(shift_mm: float, seed: int):
    """The real object: every tag displaced by ~shift_mm in its plane and rotated a little."""
    from extcal_graph.markers import MarkerFace, MarkerMap

    rng = np.random.default_rng(seed)
    faces = []
    for f in MAP.faces:
        c = f.corners_m[0]
        u, v = c[1] - c[0], c[3] - c[0]
        u, v = u / np.linalg.norm(u), v / np.linalg.norm(v)
        d = (rng.normal(size=2) / np.sqrt(2)) * shift_mm * 1e-3
        faces.append(MarkerFace(f.name, f.ids, (c + d[0] * u + d[1] * v)[None]))
    return MarkerMap(faces)


def test_tag_pose_refinement_absorbs_a_hand_built_box():
    """Tags sit ~3 mm off their map positions: refining tag poses with all cameras together
    reduces the camera errors."""
    from dataclasses import replace

    from extcal_graph.graph.build import GraphConfig

    base, refined = [], []
    for seed in range(4):
        real = _shifted_map(3.0, seed)
        rig = default_rig(MAP, 4, seed)
        obs = simulate_observations(real, rig, 10, ObservationNoise(), seed)
        cfg_tags = replace(
            CalibrationConfig(), graph=GraphConfig(refine_tag_poses=True, tag_prior_sigma_mm=3.0)
        )
        for cfg, out in ((CalibrationConfig(), base), (cfg_tags, refined)):
            res = calibrate_observations(copy.deepcopy(obs), MAP, cfg)
            out += [
                pose_error(c.world_from_cam, rig.camera(c.name).world_from_cam)[1]
                for c in res.cameras
            ]
    assert np.median(refined) < 0.8 * np.median(base), (np.median(base), np.median(refined))


def test_moving_depth_factor_jacobians_match_numerical():
    from extcal_graph.graph.factors import make_depth_factor

    rng = np.random.default_rng(1)
    n = rng.normal(size=(6, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    rays = np.column_stack([rng.normal(0, 0.3, (6, 2)), np.ones(6)])
    samples = DepthPlaneSamples.from_arrays(
        rays, np.arange(6), n, rng.normal(0, 0.5, 6), np.full(6, 2.0)
    )
    f = make_depth_factor(2, 3, samples, np.full(6, 0.01), np.full(6, 1e9), target_key=1)
    v = gtsam.Values()
    v.insert(1, gtsam.Pose3(gtsam.Rot3.RzRyRx(0.1, 0.2, -0.3), gtsam.Point3(0.2, 0.1, -0.4)))
    v.insert(2, gtsam.Pose3(gtsam.Rot3.RzRyRx(-0.2, 0.1, 0.05), gtsam.Point3(1.0, -2.0, 0.5)))
    v.insert(3, 1.003)
    lin = f.linearize(v)
    A, b = lin.jacobian()
    eps = 1e-6
    num = []
    for key, dim in ((1, 6), (2, 6), (3, 1)):
        for j in range(dim):
            d = np.zeros(dim)
            d[j] = eps
            vp, vm = gtsam.Values(v), gtsam.Values(v)
            if key == 3:
                vp.update(3, v.atDouble(3) + eps)
                vm.update(3, v.atDouble(3) - eps)
            else:
                vp.update(key, v.atPose3(key).retract(d))
                vm.update(key, v.atPose3(key).retract(-d))
            num.append((f.unwhitenedError(vp) - f.unwhitenedError(vm)) / (2 * eps))
    np.testing.assert_allclose(A, np.column_stack(num), rtol=1e-4, atol=1e-4)
