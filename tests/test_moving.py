"""Moving-target mode on simulated hand-held board rigs: accuracy relative to the reference
camera, sigma honesty, disconnected cameras reported, frames that do not fit dropped."""

from __future__ import annotations

import re

import numpy as np
import pytest
from honesty_bands import check_honest, normalised_errors

from extcal_graph.gates import GateConfig, evaluate_gates
from extcal_graph.geometry import pose_error
from extcal_graph.graph.moving import MovingConfig, calibrate_moving
from extcal_graph.graph.noise import NoiseConfig
from extcal_graph.observations import FrameObservation
from extcal_graph.sim.moving import grid_board_map, ring_rig, simulate_moving_target

BOARD = grid_board_map()


@pytest.mark.parametrize("n_cameras,n_frames,seed", [(4, 60, 0), (6, 120, 1), (8, 200, 2)])
def test_board_rig_within_1mm_and_0_05deg(n_cameras, n_frames, seed):
    rig = ring_rig(n_cameras, seed)
    obs, truth = simulate_moving_target(BOARD, rig, n_frames, seed)
    res, rep = calibrate_moving(obs, BOARD, MovingConfig())
    assert rep.reference_camera == "cam0"
    for c in res.cameras:
        rot, trans = pose_error(c.world_from_cam, truth.world_from_cam[c.name])
        assert trans < 0.001 and rot < 0.05, (c.name, trans, rot)
        assert evaluate_gates(c, GateConfig()).passed


@pytest.mark.slow
def test_moving_sigma_honesty_over_seeds():
    """12 rigs, 48 non-reference cameras: per world axis RMS(error / sigma) inside the
    chi-square band of 48 cameras (0.68-1.35) and the 1-, 2-, 3-sigma coverage inside their
    binomial bands, translation and rotation (tests/honesty_bands.py has the derivation; the
    old check, sigma / RMS error in 0.5-3, let a doubled sigma pass)."""
    zt, zr = [], []
    for seed in range(12):
        rig = ring_rig(5, seed)
        obs, truth = simulate_moving_target(BOARD, rig, 60, seed, corner_sigma_px=0.15)
        res, _ = calibrate_moving(obs, BOARD, MovingConfig())
        t, r = normalised_errors(res.cameras[1:], truth.world_from_cam.__getitem__)
        zt.append(t)
        zr.append(r)
    check_honest(np.concatenate(zt), "moving target, translation")
    check_honest(np.concatenate(zr), "moving target, rotation")


def test_camera_sharing_no_frame_is_reported_not_solved():
    rig = ring_rig(5, 3)
    obs, _ = simulate_moving_target(BOARD, rig, 80, 3)
    # cam4 sees the board only in frames no other camera sees
    seen4 = [i for i, f in enumerate(obs[4].frames) if len(f.ids)]
    assert len(seen4) > 5
    for o in obs[:4]:
        for i in seen4:
            f = o.frames[i]
            o.frames[i] = FrameObservation(
                f.frame_index, f.timestamp_ns, np.zeros(0, int), np.zeros((0, 4, 2))
            )
    res, rep = calibrate_moving(obs, BOARD, MovingConfig())
    bad = res.cameras[4]
    assert bad.world_from_cam is None
    assert "cam4 shares no frame with cam0, cam1, cam2, cam3" in bad.failure
    assert "record the target where cam4 and another camera both see it" in bad.failure
    assert not evaluate_gates(bad, GateConfig()).passed
    assert all(evaluate_gates(c, GateConfig()).passed for c in res.cameras[:4])
    assert ["cam4"] in rep.components


def test_desynchronised_views_are_dropped():
    rig = ring_rig(4, 5)
    obs, truth = simulate_moving_target(BOARD, rig, 80, 5)
    # cam2's frames 10-14 really show the board 10 frames later (a sync glitch)
    f2 = obs[2].frames
    for k in range(10, 15):
        late = f2[k + 10]
        f2[k] = FrameObservation(f2[k].frame_index, f2[k].timestamp_ns, late.ids, late.corners_px)
    # and one corner of a cam1 detection is 25 px off (a misdetection)
    k1 = next(k for k, f in enumerate(obs[1].frames) if len(f.ids) >= 3)
    obs[1].frames[k1].corners_px[0, 2] += 25.0
    res, rep = calibrate_moving(obs, BOARD, MovingConfig())
    dropped = {(d.camera, d.frame) for d in rep.views_dropped}
    glitched = {("cam2", k) for k in range(10, 15) if len(f2[k].ids)}
    assert glitched and glitched <= dropped, (glitched, dropped)
    # the counts are real: a dropped view's detections are rejected, the bad corner too
    n_glitched = sum(len(f2[k].ids) for _, k in glitched)
    assert res.cameras[2].n_tags_rejected >= n_glitched
    assert res.cameras[1].n_corners_rejected >= 1
    # every cam1 view has a pose: its rejected detections are those of its dropped views
    in_dropped = [len(f.ids) for f in obs[1].frames if ("cam1", f.frame_index) in dropped]
    assert res.cameras[1].n_tags_rejected == sum(in_dropped)
    c = res.cameras[2]
    rot, trans = pose_error(c.world_from_cam, truth.world_from_cam["cam2"])
    assert trans < 0.001 and rot < 0.05


def test_moving_target_depth_recovers_a_depth_scale_bias():
    rig = ring_rig(4, 7)
    rig.cameras[2].depth_scale = 1.006
    obs, truth = simulate_moving_target(BOARD, rig, 60, 7, depth_k_per_m=0.001)
    res, _ = calibrate_moving(obs, BOARD, MovingConfig())
    assert abs(res.cameras[2].depth_scale - 1.006) < 0.001
    assert abs(res.cameras[1].depth_scale - 1.0) < 0.001
    for c in res.cameras:
        rot, trans = pose_error(c.world_from_cam, truth.world_from_cam[c.name])
        assert trans < 0.001 and rot < 0.05
        assert c.n_depth_samples > 0


def test_world_can_be_the_target_at_a_chosen_frame():
    from extcal_graph.geometry import invert_pose

    rig = ring_rig(4, 8)
    obs, truth = simulate_moving_target(BOARD, rig, 60, 8)
    k = next(i for i, f in enumerate(obs[0].frames) if len(f.ids))
    res, _ = calibrate_moving(
        obs, BOARD, MovingConfig(reference_frame=obs[0].frames[k].frame_index)
    )
    target_from_ref = invert_pose(truth.world_from_target[k])  # truth world = cam0
    for c in res.cameras:
        expected = target_from_ref @ truth.world_from_cam[c.name]
        rot, trans = pose_error(c.world_from_cam, expected)
        # one view of the board defines the world: mm-level, and inside the reported sigma
        assert trans < 0.005 and rot < 0.1, (c.name, trans, rot)
        d_mm = (c.world_from_cam[:3, 3] - expected[:3, 3]) * 1e3
        assert np.all(np.abs(d_mm) < 3.5 * c.marginal.sigma_trans_mm), (d_mm, c.marginal)
        assert c.marginal.sigma_trans_mm.max() > 0.1  # no camera is the gauge now


def test_edge_model_is_honest_on_edge_line_corner_noise():
    """Corner noise made by fitted edge lines (what AprilTag and our detector show): the default
    edge model's sigmas match the errors, the per-corner model's are larger
    (scripts/eval_moving_corner_models.py has the figures over more seeds)."""
    from extcal_graph.sim.observations import ObservationNoise, corner_errors

    ratios = {"edges": [], "corners": []}
    for seed in range(5):
        obs, truth = simulate_moving_target(BOARD, ring_rig(4, seed), 40, seed, 0.0)
        rng = np.random.default_rng(100 + seed)
        for o in obs:
            for f in o.frames:
                for i in range(len(f.ids)):
                    f.corners_px[i] = f.corners_px[i] + corner_errors(
                        rng, f.corners_px[i], 0.15, ObservationNoise()
                    )
        for model in ratios:
            res, _ = calibrate_moving(
                obs, BOARD, MovingConfig(noise=NoiseConfig(corner_model=model))
            )
            for c in res.cameras[1:]:
                err_mm = (c.world_from_cam[:3, 3] - truth.world_from_cam[c.name][:3, 3]) * 1e3
                ratios[model].append(err_mm / c.marginal.sigma_trans_mm)
    rms = {m: float(np.sqrt(np.mean(np.square(r)))) for m, r in ratios.items()}
    print(f"\nRMS(error / sigma): {rms}")
    assert 0.7 < rms["edges"] < 1.4, rms
    assert rms["corners"] < rms["edges"], rms  # the per-corner model overstates the sigma


def test_detector_sigmas_weight_the_corners_the_detector_trusts():
    """Half the tags of every view carry 8x the corner noise of the others, and the detector
    says so (FrameObservation.corner_sigma_px): with noise.detector_sigmas the graph weights
    them down and the cameras land closer to the truth than with equal weights."""
    from extcal_graph.sim.observations import ObservationNoise, corner_errors

    err = {False: [], True: []}
    for seed in range(2):
        obs, truth = simulate_moving_target(BOARD, ring_rig(4, seed), 40, seed, 0.0)
        rng = np.random.default_rng(200 + seed)
        for o in obs:
            for f in o.frames:
                sig = np.where((f.ids % 2 == 0)[:, None], 0.8, 0.1) * np.ones((1, 4))
                for i in range(len(f.ids)):
                    f.corners_px[i] = f.corners_px[i] + corner_errors(
                        rng, f.corners_px[i], float(sig[i, 0]), ObservationNoise()
                    )
                f.corner_sigma_px = sig
        for flag in err:
            res, _ = calibrate_moving(
                obs, BOARD, MovingConfig(noise=NoiseConfig(detector_sigmas=flag))
            )
            for c in res.cameras[1:]:
                err[flag].append(pose_error(c.world_from_cam, truth.world_from_cam[c.name])[0])
    assert np.sqrt(np.mean(np.square(err[True]))) < 0.7 * np.sqrt(np.mean(np.square(err[False])))


def test_a_moving_solve_logs_its_passes(caplog):
    """issue 17 item 14: a moving-target run over 1,500 frames was silent for minutes between
    sync and the cloud: each build -> solve -> re-weight pass logs pass k of n and the time."""
    obs, _ = simulate_moving_target(BOARD, ring_rig(3, 4), 30, 4)
    with caplog.at_level("INFO", logger="extcal_graph.progress"):
        calibrate_moving(obs, BOARD, MovingConfig())
    lines = [r.getMessage() for r in caplog.records if r.name == "extcal_graph.progress"]
    passes = [x for x in lines if x.startswith("solving: pass ")]
    assert len(passes) >= 2, lines
    n = passes[0].split(" of at most ")[1].split()[0]
    assert [x.split()[2] for x in passes] == [str(k) for k in range(1, len(passes) + 1)]
    assert all(f" of at most {n} done (" in x and " s elapsed)" in x for x in passes), passes
    elapsed = [float(x.rsplit("; ", 1)[1].split()[0]) for x in passes]
    assert elapsed == sorted(elapsed)


def test_reference_camera_without_target_is_a_user_error_naming_the_fix():
    """The world is the reference camera: when it never sees the target the engine stops with
    the camera, the key and a camera that would do (was a bare ValueError from the solve)."""
    from extcal_graph.errors import ConfigError, ExitCode

    obs, _ = simulate_moving_target(BOARD, ring_rig(4, 0), 20, 0)
    empty = (np.zeros(0, int), np.zeros((0, 4, 2)))
    obs[0].frames = [FrameObservation(f.frame_index, f.timestamp_ns, *empty) for f in obs[0].frames]
    with pytest.raises(ConfigError) as err:
        calibrate_moving(obs, BOARD, MovingConfig())
    msg = str(err.value)
    assert err.value.exit_code == ExitCode.USAGE
    assert "the reference camera cam0 (the default: the first camera) never saw the target" in msg
    assert re.search(
        r"fix: set world.reference_camera to a camera that sees the target, e.g. "
        r"world.reference_camera=cam[123] \(\d+ target views\)",
        msg,
    ), msg
    with pytest.raises(ConfigError, match=r"reference camera cam0 \(world.reference_camera=cam0"):
        calibrate_moving(obs, BOARD, MovingConfig(reference_camera="cam0"))
    with pytest.raises(ConfigError, match=r"(?s)'cam9' is not a camera.*cam0, cam1, cam2, cam3"):
        calibrate_moving(obs, BOARD, MovingConfig(reference_camera="cam9"))
