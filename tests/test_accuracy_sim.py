"""The whole pipeline on the rendered simulator (default rig: 4 ZED 2i at 1080p, 2-3 m from a
600 mm box, blur and depth noise) against ground truth. The full >= 50-seed figures are in
docs/accuracy.md (scripts/eval_accuracy.py); here a smaller sweep keeps the suite fast.

These test the estimator against exact truth, so the simulator is `ideal` (exact intrinsics and
map, affine sensor); the `real` preset's figures (docs/accuracy.md, "The realistic simulator")
are tested in tests/test_sim_realism.py and tests/test_cli.py."""

from __future__ import annotations

import numpy as np
import pytest
from honesty_bands import check_honest

from extcal_graph.bench.accuracy import run_seed
from extcal_graph.pipeline import PipelineConfig

SEEDS = range(100, 110)


@pytest.fixture(scope="module")
def clean_rows():
    return {s: run_seed(s, 3, False, PipelineConfig(), realism="ideal") for s in SEEDS}


@pytest.fixture(scope="module")
def faulty_rows():
    return {s: run_seed(s, 3, True, PipelineConfig(), realism="ideal") for s in SEEDS[:4]}


def test_every_camera_within_2mm_and_0_05deg(clean_rows):
    rows = [r for rs in clean_rows.values() for r in rs]
    assert all("trans_err_mm" in r for r in rows)
    assert max(r["trans_err_mm"] for r in rows) < 2.0
    assert max(r["rot_err_deg"] for r in rows) < 0.05
    assert all(r["passed"] for r in rows), [r["reasons"] for r in rows if not r["passed"]]


@pytest.mark.slow
def test_reported_sigma_is_honest(clean_rows):
    """40 rendered cameras: per world axis RMS(error / sigma) inside the chi-square band of 40
    cameras (0.65-1.38) and the 1-, 2-, 3-sigma coverage inside their binomial bands
    (tests/honesty_bands.py); the old one-sided checks (coverage >= 95 %, sigma <= 3 x RMS)
    let a doubled sigma pass."""
    rows = [r for rs in clean_rows.values() for r in rs]
    assert all("trans_err_axes_mm" in r for r in rows)
    zt = np.array([np.divide(r["trans_err_axes_mm"], r["sigma_trans_mm"]) for r in rows])
    zr = np.array([np.divide(r["rot_err_axes_deg"], r["sigma_rot_deg"]) for r in rows])
    check_honest(zt, "rendered static box, translation")
    check_honest(zr, "rendered static box, rotation")


def test_outliers_and_duplicate_id_within_1_5x_clean(clean_rows, faulty_rows):
    for seed, rows in faulty_rows.items():
        clean = {r["camera"]: r for r in clean_rows[seed]}
        for r in rows:
            c = clean[r["camera"]]
            # 1.5x the clean error, floor 0.1 mm / 0.003 deg where the clean error is ~0
            assert r["trans_err_mm"] <= max(1.5 * c["trans_err_mm"], c["trans_err_mm"] + 0.1)
            assert r["rot_err_deg"] <= max(1.5 * c["rot_err_deg"], c["rot_err_deg"] + 0.003)
        assert sum(r["corners_rejected"] for r in rows) > 0
    # the spare print (same id as the top tag) was seen and rejected by at least one camera
    assert any(r["tags_rejected"] > 0 for rows in faulty_rows.values() for r in rows)
    assert np.isfinite([r["trans_err_mm"] for rows in faulty_rows.values() for r in rows]).all()
