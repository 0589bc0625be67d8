"""The benchmark harness's one definition of a camera's error against the truth."""

from __future__ import annotations

import numpy as np
import pytest

from extcal_graph.bench.harness import pose_errors
from extcal_graph.geometry import rodrigues


def test_pose_errors_world_axes():
    true = np.eye(4)
    true[:3, :3] = rodrigues(np.array([0.3, -0.2, 0.9]))
    true[:3, 3] = [2.0, -1.0, 0.5]
    est = np.eye(4)
    # a 0.05 deg rotation about world z, applied on the left (world frame), and a 3 mm shift
    est[:3, :3] = rodrigues(np.array([0.0, 0.0, np.radians(-0.05)])) @ true[:3, :3]
    est[:3, 3] = true[:3, 3] + [0.003, 0.0, -0.001]
    e = pose_errors(est, true)
    np.testing.assert_allclose(e.trans_err_axes_mm, [3.0, 0.0, -1.0], atol=1e-9)
    assert abs(e.trans_err_mm - np.sqrt(10.0)) < 1e-9
    np.testing.assert_allclose(e.rot_err_axes_deg, [0.0, 0.0, 0.05], atol=1e-8)
    assert abs(e.rot_err_deg - 0.05) < 1e-8


def _seed_arrays(seed: int, noise) -> dict:
    """What scripts/bench/seed_job.py records per seed, from the fast simulator."""
    from extcal_graph.baselines.crlb import (
        camera_design,
        corner_error_stats,
        depth_error_stats,
        edge_error_stats,
    )
    from extcal_graph.markers import box_marker_map
    from extcal_graph.sim.observations import simulate_observations
    from extcal_graph.sim.rig import default_rig

    mm = box_marker_map()
    rig = default_rig(mm, 4, seed)
    arrays = {}
    for cam in simulate_observations(mm, rig, 20, noise, seed):
        T = rig.camera(cam.name).world_from_cam
        for k, v in camera_design(cam, T, mm).to_arrays().items():
            arrays[f"design/{cam.name}/{k}"] = v
        stats = (corner_error_stats(cam, T, mm), depth_error_stats(cam, T, mm),
                 edge_error_stats(cam, T, mm))  # fmt: skip
        for tag, st in zip(("corner", "depth", "edge"), stats, strict=True):
            arrays[f"{tag}_stats/{cam.name}/mean"] = st.mean
            arrays[f"{tag}_stats/{cam.name}/count"] = st.count
            arrays[f"{tag}_stats/{cam.name}/within_ss"] = st.within_ss
            arrays[f"{tag}_stats/{cam.name}/keys"] = st.keys
    return arrays


@pytest.mark.slow
def test_pooled_noise_recovers_the_simulated_error_model():
    """Independent corner errors (sigma_b 0.12 px, sigma_e 0.06 px) and depth sigma k Z^2 with
    70 % of the variance static: the pooled model finds them again, and every camera gets a
    finite Cramer-Rao bound under it."""
    from extcal_graph.bench.analysis import bounds, pooled_noise
    from extcal_graph.sim.observations import ObservationNoise

    noise = ObservationNoise(corner_error_model="corners")
    arrays = {s: _seed_arrays(s, noise) for s in (0, 1, 2)}
    models, outliers, info = pooled_noise(arrays)
    core = models["core"]
    assert abs(core.corner_systematic_px - 0.12) < 0.015, core
    assert abs(core.corner_temporal_px - 0.06) < 0.006, core
    assert abs(core.depth_static_k_per_m - 0.001 * np.sqrt(0.7)) < 1.5e-4, core
    assert abs(core.depth_temporal_k_per_m - 0.001 * np.sqrt(0.3)) < 1.0e-4, core
    assert info["corner_outlier_groups"] <= 0.01 * info["corner_groups"]  # Gaussian: no tail
    crlb = bounds(arrays, models, outliers)
    assert len(crlb) == 12
    for b in crlb.values():
        assert 0.0 < b["trans_mse_mm2"] < 4.0 and 0.0 < b["rot_mse_deg2"]
        assert b["trans_mse_corners_only_mm2"] >= b["trans_mse_mm2"]  # depth adds information


def test_percentile_ignores_missing_values():
    from extcal_graph.bench.analysis import percentile

    assert percentile([1.0, None, float("nan"), 3.0], 50) == 2.0
    assert np.isnan(percentile([None], 50))


def test_benchmarks_template_fields_are_plain_names():
    """scripts/bench/report.py fills the page with str.format: every field is a plain name
    (no stray brace, no format expression) and the sections all have their slot."""
    import string
    from pathlib import Path

    text = (
        Path(__file__).resolve().parents[1] / "scripts/bench/benchmarks_template.md"
    ).read_text()
    fields = [f for _, f, spec, conv in string.Formatter().parse(text) if f is not None]
    assert all(f.isidentifier() for f in fields), fields
    for section in ("acc_md", "ocv_md", "crlb_md", "nees_md", "rob_md", "speed_md", "targets"):
        assert fields.count(section) == 1, section
