"""Stereo depth on demand: region matching equals whole-pair matching where the tags are, and
a half-resolution match measures a plane as well as the full one."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from extcal_graph.camera import PinholeIntrinsics
from extcal_graph.sources.stereo_depth import StereoDepth, StereoDepthConfig, StereoFrame

INTR = PinholeIntrinsics(width=640, height=360, fx=500.0, fy=500.0, cx=319.5, cy=179.5)
BASELINE_M = 0.12


def _plane_pair(z_m: float, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A fronto-parallel textured plane at z_m seen by an ideal rectified pair."""
    rng = np.random.default_rng(seed)
    h, w = INTR.height, INTR.width
    tex = cv2.GaussianBlur(rng.uniform(0, 255, (h, 2 * w)).astype(np.float32), (0, 0), 1.5)
    xs, ys = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    d = np.float32(INTR.fx * BASELINE_M / z_m)
    left = cv2.remap(tex, xs + w / 2, ys, cv2.INTER_LINEAR)
    right = cv2.remap(tex, xs + w / 2 + d, ys, cv2.INTER_LINEAR)
    return np.clip(left, 0, 255).astype(np.uint8), np.clip(right, 0, 255).astype(np.uint8)


QUAD = np.array([[[400.0, 150.0], [460.0, 150.0], [460.0, 210.0], [400.0, 210.0]]])


def test_region_matches_the_whole_pair_inside_and_nothing_outside():
    left, right = _plane_pair(1.5)
    matcher = StereoDepth(INTR.fx, BASELINE_M)
    whole_d, whole_c = matcher.compute(left, right)
    near_d, near_c = matcher.compute_near(left, right, QUAD)
    box = (slice(150, 211), slice(400, 461))
    ok = np.isfinite(whole_d[box])
    assert ok.mean() > 0.9
    assert np.array_equal(np.isfinite(near_d[box]), ok)
    np.testing.assert_allclose(near_d[box][ok], whole_d[box][ok], rtol=2e-3)
    assert np.median(np.abs(near_d[box][ok] - 1.5)) < 0.01
    np.testing.assert_array_equal(near_c[box], whole_c[box])
    m = matcher.config.region_margin_px
    assert np.isnan(near_d[: 150 - m - 1]).all() and np.isnan(near_d[:, 461 + m :]).all()
    assert (near_c[: 150 - m - 1] == 100).all()


def test_stereo_frame_matches_on_demand_and_keeps_the_whole_pair():
    left, right = _plane_pair(1.5)
    matcher = StereoDepth(INTR.fx, BASELINE_M)
    f = StereoFrame(3, 42, left, right, matcher)
    near_d, _ = f.depth_near(QUAD)
    assert np.isnan(near_d[:50]).all()  # only the region was matched
    whole = f.depth_m
    assert f.depth_m is whole and f.confidence.shape == whole.shape  # matched once
    assert f.depth_near(QUAD)[0] is whole  # reused once the whole pair is matched
    assert np.isfinite(f.depth_near(np.zeros((0, 4, 2)))[0]).any()
    no_points = StereoFrame(4, 43, left, right, matcher).depth_near(np.zeros((0, 4, 2)))
    assert np.isnan(no_points[0]).all() and (no_points[1] == 100).all()


@pytest.mark.parametrize("mode", ["HH4", "SGBM_3WAY"])
def test_half_resolution_measures_the_plane(mode):
    left, right = _plane_pair(1.5, seed=2)
    full = StereoDepth(INTR.fx, BASELINE_M, StereoDepthConfig(mode=mode))
    half = StereoDepth(INTR.fx, BASELINE_M, StereoDepthConfig(mode=mode, scale=0.5))
    assert half.num_disparities == full.num_disparities // 2
    d_full, _ = full.compute(left, right)
    d_half, c_half = half.compute(left, right)
    assert d_half.shape == d_full.shape and c_half.shape == d_full.shape
    centre = (slice(60, -60), slice(160, -60))
    ok = np.isfinite(d_half[centre])
    assert ok.mean() > 0.8
    assert abs(np.median(d_half[centre][ok]) - 1.5) < 0.005
    assert np.median(np.abs(d_half[centre][ok] - 1.5)) < 0.015
    near_d, _ = half.compute_near(left, right, QUAD)  # the right image is cut wide enough
    box = (slice(150, 211), slice(400, 461))
    assert np.isfinite(near_d[box]).mean() > 0.8


def test_bad_scale_is_refused():
    with pytest.raises(ValueError, match="scale"):
        StereoDepth(INTR.fx, BASELINE_M, StereoDepthConfig(scale=2.0))


def test_bands_match_the_one_call_result():
    """Whole pairs matched in bands (bounded memory) give the one-call depth on a plane."""
    left, right = _plane_pair(1.5, seed=4)
    one = StereoDepth(INTR.fx, BASELINE_M, StereoDepthConfig(band_rows=0)).compute(left, right)
    bands = StereoDepth(INTR.fx, BASELINE_M, StereoDepthConfig(band_rows=100)).compute(left, right)
    ok = np.isfinite(one[0])
    assert ok.mean() > 0.8
    assert np.array_equal(np.isfinite(bands[0]), ok)
    np.testing.assert_allclose(bands[0][ok], one[0][ok], rtol=2e-3)
    assert np.mean(bands[0][ok] != one[0][ok]) < 0.01
