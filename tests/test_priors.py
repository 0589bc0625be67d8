"""Priors and scalings where they matter: cameras whose depth cannot fix their own depth scale
(static and moving), the edge rows' length scale against the rendered detector on tags of two
sizes, and the reported depth RMSE recomputed from scratch."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import median_abs_deviation

from extcal_graph.gates import GateConfig, evaluate_gates
from extcal_graph.geometry import edge_scale, invert_pose
from extcal_graph.graph.calibrate import CalibrationConfig, calibrate_observations
from extcal_graph.markers import box_marker_map
from extcal_graph.sim.observations import ObservationNoise, simulate_observations
from extcal_graph.sim.rig import default_rig

MAP = box_marker_map()
DEV = GateConfig().max_depth_scale_dev  # 1.5 %: a healthy camera must stay inside


def test_static_depth_poor_cameras_keep_their_scale_at_the_prior():
    """Depth noise 0.05 z^2 (~30 cm at 2.5 m) on a 2 x 2 grid per tag: the depth says almost
    nothing about the scale, so the 1 +- 1 % prior must hold it. Measured: with the prior every
    camera within 0.7 % of 1 (4 seeds, 16 cameras); without it (prior sigma 1e6) down to 0.87,
    and 10 of 16 cameras would fail the 1.5 % depth-scale gate on a healthy rig."""
    noise = ObservationNoise(depth_k_per_m=0.05, depth_grid_n=2)
    for seed in range(4):
        rig = default_rig(MAP, 4, seed)
        res = calibrate_observations(simulate_observations(MAP, rig, 10, noise, seed), MAP,
                                     CalibrationConfig())  # fmt: skip
        for c in res.cameras:
            assert c.n_depth_samples > 0
            assert abs(c.depth_scale - 1.0) < DEV, (seed, c.name, c.depth_scale)
            # the depth RMSE gate fails, rightly (~0.16 m of depth noise); the scale gate not
            failed = evaluate_gates(c, GateConfig()).failed
            assert not [r for r in failed if r.startswith("depth_scale")], (seed, c.name, failed)


def test_moving_depth_poor_cameras_keep_their_scale_at_the_prior():
    """Moving target, depth noise 0.3 z^2: without the scale prior the scales spread over
    0.988-1.025 (2 seeds, measured with depth_scale_sigma=1e6: seed 0's cam2 outside 1.5 %);
    with it all stay within 1 %."""
    from extcal_graph.graph.moving import MovingConfig, calibrate_moving
    from extcal_graph.sim.moving import grid_board_map, ring_rig, simulate_moving_target

    board = grid_board_map()
    for seed in (0, 1):
        obs, _ = simulate_moving_target(board, ring_rig(4, seed), 20, seed, depth_k_per_m=0.3)
        res, _ = calibrate_moving(obs, board, MovingConfig())
        for c in res.cameras:
            assert c.n_depth_samples > 0, (seed, c.name)
            assert abs(c.depth_scale - 1.0) < DEV, (seed, c.name, c.depth_scale)


def test_moving_noisy_depth_does_not_bias_the_scale_without_its_prior():
    """The same depth-poor rig with the scale prior off (depth_scale_sigma=1e6): the depth alone
    must not drag a scale away from the truth (1). With the model sigma read at the measured
    depth, noisy near readings got tiny sigmas: seed 1's scales ran to 0.70, 0.67, 0.57, 0.93;
    at the PnP-predicted depth they stay within 0.988-1.025 (measured, seeds 0 and 1)."""
    from extcal_graph.graph.build import GraphConfig
    from extcal_graph.graph.moving import MovingConfig, calibrate_moving
    from extcal_graph.sim.moving import grid_board_map, ring_rig, simulate_moving_target

    board = grid_board_map()
    cfg = MovingConfig(graph=GraphConfig(depth_scale_sigma=1e6))
    for seed in (0, 1):
        obs, _ = simulate_moving_target(board, ring_rig(4, seed), 20, seed, depth_k_per_m=0.3)
        res, _ = calibrate_moving(obs, board, cfg)
        for c in res.cameras:
            assert c.n_depth_samples > 0, (seed, c.name)
            assert abs(c.depth_scale - 1.0) < 0.05, (seed, c.name, c.depth_scale)


def _edge_offsets_rendered(tag_size_m: float, seed: int, frames: int):
    """(offset errors px, edge lengths px) of every edge our detector finds on the rendered
    simulator: the normal displacement of the edge's mid-point, detected minus true, averaged
    over frames (the systematic part the edge rows carry)."""
    from extcal_graph.pipeline import PipelineConfig, observe
    from extcal_graph.sim import SimConfig, simulate_session

    mm = box_marker_map(tag_size_m=tag_size_m)
    sess = simulate_session(mm, default_rig(mm, 4, seed), SimConfig(n_frames=frames, seed=seed))
    offsets, lengths = [], []
    for cam in observe(sess.streams, PipelineConfig()):
        truth = sess.truth.corners_px[cam.name]
        errs: dict[int, list] = {}
        for f in cam.frames:
            for tid, uv in zip(f.ids, f.corners_px, strict=True):
                if int(tid) in truth:
                    errs.setdefault(int(tid), []).append(uv - truth[int(tid)])
        for tid, e in errs.items():
            e, t = np.mean(e, axis=0), truth[tid]
            for k in range(4):
                d = t[(k + 1) % 4] - t[k]
                n = np.array([-d[1], d[0]]) / np.linalg.norm(d)
                offsets.append(n @ (e[k] + e[(k + 1) % 4]) / 2)
                lengths.append(np.linalg.norm(d))
    return np.array(offsets), np.array(lengths)


@pytest.mark.slow
def test_edge_row_scale_follows_the_rendered_detector_on_two_tag_sizes():
    """450 mm and 200 mm tags on the same rig (edges ~170 and ~75 px): the detector's edge
    offsets are larger on the short edges (measured RMS 0.020 vs 0.079 px, seed 1), so the
    graph's row scale must grow as the edge shortens, and not by more than the detector shows
    (the model's L^-1/2 predicts x1.5; the detector is steeper). A flipped exponent predicts
    x0.66 and fails."""
    big, l_big = _edge_offsets_rendered(0.45, 1, 2)
    small, l_small = _edge_offsets_rendered(0.20, 1, 2)
    assert len(big) >= 24 and len(small) >= 24
    measured = np.sqrt(np.mean(small**2)) / np.sqrt(np.mean(big**2))
    model = float(edge_scale(np.median(l_small)) / edge_scale(np.median(l_big)))
    assert measured > 1.5, measured  # the independent fact: short edges are worse
    assert 1.2 < model <= measured, (model, measured)


def _tag_planes_cam(world_from_cam: np.ndarray):
    """tag id -> (unit normal, offset) of its plane n . p = d in the camera frame, from the map's
    corners (not the graph's plane helpers)."""
    cam_from_world = invert_pose(world_from_cam)
    out = {}
    for tid, c in MAP.corners_by_id().items():
        p = c @ cam_from_world[:3, :3].T + cam_from_world[:3, 3]
        n = np.cross(p[1] - p[0], p[3] - p[0])
        n /= np.linalg.norm(n)
        out[tid] = (n, float(n @ p[0]))
    return out


def _independent_inlier_rmse(r: np.ndarray) -> tuple[float, float]:
    """RMSE of residuals within 4 robust sigmas of their median, and the share beyond; the
    robust sigma from scipy (normal-consistent MAD), the selection by sorting."""
    r = np.sort(r[np.isfinite(r)])
    med = np.median(r)
    sigma = median_abs_deviation(r, scale="normal")
    lo = np.searchsorted(r, med - 4 * sigma, side="left")  # first r >= med - 4 sigma
    hi = np.searchsorted(r, med + 4 * sigma, side="right")  # past the last r <= med + 4 sigma
    kept = r[lo:hi]
    return float(np.linalg.norm(kept) / np.sqrt(len(kept))), 1.0 - len(kept) / len(r)


def test_reported_depth_rmse_recomputed_from_scratch():
    """Depth residuals (measured Z - scale x the Z where the pixel's ray meets its tag's plane
    at the solved pose) recomputed from the observations and the map, 5 % of them made gross
    outliers (x1.5): the reported depth_rmse_m is the RMSE of the inliers, and its outlier share
    is the injected 5 %. (inlier_rmse keeping the outliers would read ~0.3 m here.)"""
    rig = default_rig(MAP, 4, 3)
    obs = simulate_observations(MAP, rig, 5, ObservationNoise(), 3)
    rng = np.random.default_rng(7)
    for cam in obs:
        for f in cam.frames:
            hit = rng.random(len(f.depth.depth_m)) < 0.05
            f.depth.depth_m[hit] *= 1.5
    res = calibrate_observations(obs, MAP, CalibrationConfig())
    for cam, c in zip(obs, res.cameras, strict=True):
        planes = _tag_planes_cam(c.world_from_cam)
        Kinv = np.linalg.inv(cam.intrinsics.K)
        r = []
        for f in cam.frames:
            rays = np.column_stack([f.depth.uv_px, np.ones(len(f.depth.uv_px))]) @ Kinv.T
            n = np.array([planes[int(t)][0] for t in f.depth.tag_ids])
            d = np.array([planes[int(t)][1] for t in f.depth.tag_ids])
            z_pred = d / np.einsum("ij,ij->i", n, rays)
            r.append(f.depth.depth_m - c.depth_scale * z_pred)
        rmse, outliers = _independent_inlier_rmse(np.concatenate(r))
        assert c.n_depth_samples == len(np.concatenate(r)), c.name
        assert c.depth_rmse_m == pytest.approx(rmse, rel=1e-6), (c.name, c.depth_rmse_m, rmse)
        assert c.depth_outlier_fraction == pytest.approx(outliers, abs=1e-9)
        assert 0.03 < outliers < 0.07, outliers
        assert c.depth_rmse_m < 0.02  # inliers: the simulated noise, 1 mm / m^2 x z^2


def test_inlier_rmse_centres_its_window_on_the_median():
    """A camera whose depth residuals sit 10 cm off zero (a depth offset the scale cannot take)
    with 5 % outliers: the inlier window is centred on the median (docs/gates.md: outliers are
    beyond 4 robust sigmas), so the RMSE keeps the offset and drops only the outliers; the same
    figures as the independent implementation above."""
    from extcal_graph.graph.result import inlier_rmse

    rng = np.random.default_rng(11)
    r = 0.1 + rng.normal(0, 0.01, 4000)
    r[:200] += rng.choice([-1, 1], 200) * rng.uniform(0.3, 1.0, 200)
    rmse, share = inlier_rmse(r)
    ref_rmse, ref_share = _independent_inlier_rmse(r)
    assert rmse == pytest.approx(ref_rmse, rel=1e-9)
    assert share == pytest.approx(ref_share, abs=1e-12)
    assert share == pytest.approx(0.05, abs=0.002)
    assert rmse == pytest.approx(np.hypot(0.1, 0.01), rel=0.02)


def test_moving_pixel_level_recovers_the_simulated_corner_noise():
    """Moving target with few observations per pose (3 cameras, a board of 2 tags: the poses
    absorb a large share of the residuals' degrees of freedom): the re-estimated pixel level of
    the per-corner model equals the simulated 0.2 px. Per-seed spread measured 0.006 px, so the
    SE of the 6-seed mean is 0.0025 px and the bound is 4 SE = 0.01 px; the level without its
    dof share reads 0.161 px."""
    from extcal_graph.graph.moving import MovingConfig, calibrate_moving
    from extcal_graph.graph.noise import NoiseConfig
    from extcal_graph.sim.moving import grid_board_map, ring_rig, simulate_moving_target

    board = grid_board_map(1, 2, tag_size_m=0.15)
    est = []
    for seed in range(6):
        obs, _ = simulate_moving_target(board, ring_rig(3, seed), 40, seed, corner_sigma_px=0.2)
        _, rep = calibrate_moving(
            obs, board, MovingConfig(noise=NoiseConfig(corner_model="corners"))
        )
        est.append(rep.corner_sigma_px)
    assert abs(np.mean(est) - 0.2) < 0.01, est
