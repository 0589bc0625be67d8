"""validate.folds=K on simulated moving-target rigs (graph/folds.py): the fold scatter agrees
with an honest analytic sigma, exposes a dishonest one, and the gates see the larger."""

from __future__ import annotations

import numpy as np
import pytest

from extcal_graph.errors import ConfigError, InputError
from extcal_graph.graph.folds import ValidateConfig, fold_bounds
from extcal_graph.graph.moving import MovingConfig
from extcal_graph.graph.noise import NoiseConfig
from extcal_graph.pipeline import PipelineConfig, calibrate_with_ground
from extcal_graph.sim.moving import grid_board_map, ring_rig, simulate_moving_target

BOARD = grid_board_map()


def _run(seed: int, view_shift_px: float, view_errors: bool, folds: int = 4):
    obs, _ = simulate_moving_target(BOARD, ring_rig(4, seed), 120, seed, corner_sigma_px=0.15)
    rng = np.random.default_rng(500 + seed)
    for o in obs:  # one 2-D shift shared by all corners of each view
        for f in o.frames:
            if len(f.ids) and view_shift_px:
                f.corners_px[...] = f.corners_px + rng.normal(0.0, view_shift_px, 2)
    noise = NoiseConfig(corner_model="corners", view_errors=view_errors)
    cfg = PipelineConfig(
        moving_target=True,
        moving=MovingConfig(noise=noise),
        validate=ValidateConfig(folds=folds),
    )
    return calibrate_with_ground(obs, BOARD, cfg)


def test_folds_agree_with_an_honest_sigma():
    result, gates, _, extra = _run(0, 0.0, True)
    block = extra["validate"]
    assert block["folds"] == 4 and not block["fold_failures"]
    infl = [c["sigma_inflation"] for c in block["cameras"].values()]
    assert len(infl) == 3 and all(i is not None for i in infl)
    for i in infl:  # 4 folds: the inflation is a noisy chi-square(12) / 12 estimate around 1
        assert 0.4 < i["rot"] < 2.0 and 0.4 < i["trans"] < 2.0, infl
    for c in result.cameras[1:]:  # the gates' sigma is never below the analytic one
        cj = block["cameras"][c.name]
        assert np.all(c.marginal.sigma_trans_mm >= np.array(cj["sigma_trans_mm_analytic"]) - 1e-12)
        assert c.marginal.sigma_trans_mm.max() < 3.0 and gates[c.name].passed


def test_folds_expose_a_sigma_that_ignores_per_view_errors():
    """0.5 px shared by each view's corners, modelled as independent: the folds scatter several
    times the analytic sigma, and the camera's reported sigma becomes the fold one."""
    result, _, _, extra = _run(1, 0.5, False)
    block = extra["validate"]["cameras"]
    for c in result.cameras[1:]:
        b = block[c.name]
        assert b["sigma_inflation"]["trans"] > 2.0, b
        emp = np.array(b["sigma_trans_mm_empirical"])
        assert np.allclose(c.marginal.sigma_trans_mm, emp, rtol=1e-6), (c.name, emp)


def test_fold_settings_and_short_recordings_are_refused():
    with pytest.raises(ConfigError, match="validate.folds=1"):
        ValidateConfig(folds=1)
    obs, _ = simulate_moving_target(BOARD, ring_rig(3, 0), 5, 0)
    with pytest.raises(InputError, match="too few for 8 folds"):
        fold_bounds(obs, 8)
    bounds = fold_bounds(obs, 2)
    assert len(bounds) == 2 and bounds[0][1] == bounds[1][0]
    static = PipelineConfig(validate=ValidateConfig(folds=3))
    with pytest.raises(ConfigError, match="needs a moving target"):
        calibrate_with_ground(obs, BOARD, static)


def test_a_fold_the_reference_camera_does_not_see_is_skipped_with_the_reason():
    from dataclasses import replace

    obs, _ = simulate_moving_target(BOARD, ring_rig(3, 2), 60, 2, corner_sigma_px=0.15)
    t = sorted(f.timestamp_ns for f in obs[0].frames)
    cut = t[3 * len(t) // 4]  # cam0 sees the target only in the last quarter
    obs[0] = replace(obs[0], frames=[f for f in obs[0].frames if f.timestamp_ns >= cut])
    cfg = PipelineConfig(
        moving_target=True,
        moving=MovingConfig(noise=NoiseConfig(corner_model="corners")),
        validate=ValidateConfig(folds=2),
    )
    result, _, _, extra = calibrate_with_ground(obs, BOARD, cfg)
    block = extra["validate"]
    assert "reference camera cam0 sees no target" in block["fold_failures"]["1"]
    assert "world.reference_camera" in block["fold_failures"]["1"]
    for c in result.cameras[1:]:  # one fold left: no inflation, the analytic sigma stands
        assert block["cameras"][c.name]["sigma_inflation"] is None
        assert np.allclose(
            c.marginal.sigma_trans_mm, block["cameras"][c.name]["sigma_trans_mm_analytic"]
        )


def test_folds_judge_the_measurement_noise_and_keep_the_consider_part():
    """Cameras stating an intrinsics sigma (consider part in their covariance): the folds are
    compared on the covariance without it (the folds share the intrinsics), and the honest
    covariance is the measurement part scaled by the inflation plus the consider part."""
    import dataclasses

    from extcal_graph.camera import IntrinsicsSigma
    from extcal_graph.graph.folds import validate_folds
    from extcal_graph.graph.marginals import world_axis_sigmas
    from extcal_graph.graph.moving import calibrate_moving

    obs, _ = simulate_moving_target(BOARD, ring_rig(3, 2), 60, 2, corner_sigma_px=0.15)
    obs = [dataclasses.replace(o, intrinsics_sigma=IntrinsicsSigma(2.0, 2.0, 1.0, 1.0, "test"))
           for o in obs]  # fmt: skip
    cfg = MovingConfig(noise=NoiseConfig(corner_model="corners"))
    result, _ = calibrate_moving(obs, BOARD, cfg)
    folds = validate_folds(obs, BOARD, cfg, result, 3)
    for c in result.cameras[1:]:
        info = c.consider
        assert info.intrinsics_treatment == "considered"
        _, t_without = world_axis_sigmas(c.world_from_cam, info.covariance_without)
        assert np.all(c.marginal.sigma_trans_mm > 1.2 * t_without)  # the consider part matters
        np.testing.assert_allclose(folds.cameras[c.name].sigma_trans_mm_analytic, t_without)
    from extcal_graph.graph.folds import honest_result

    honest = honest_result(result, folds)
    for c, h in zip(result.cameras[1:], honest.cameras[1:], strict=True):
        f = folds.cameras[c.name]
        s = np.r_[np.full(3, max(1.0, f.sigma_inflation_rot)),
                  np.full(3, max(1.0, f.sigma_inflation_trans))]  # fmt: skip
        scaled = c.consider.covariance_without * np.outer(s, s)
        np.testing.assert_allclose(h.consider.covariance_without, scaled, rtol=1e-12)
        np.testing.assert_allclose(  # the consider part rides along unscaled
            h.marginal.covariance - scaled,
            c.marginal.covariance - c.consider.covariance_without,
            rtol=1e-9, atol=1e-18,
        )  # fmt: skip
