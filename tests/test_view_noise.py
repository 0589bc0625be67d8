"""Per-view shared errors of a moving target (graph/view_noise.py): the levels recovered from
residuals with a known structure, and the view scale they give."""

from __future__ import annotations

import numpy as np

from extcal_graph.graph.view_noise import (
    CameraViewNoise,
    ViewResiduals,
    estimate_view_noise,
    view_sigma_scale,
)


def _views(sigma_v: float, sigma_w: float, n_sets: int = 300, seed: int = 0):
    """3 cameras see every set with 24 corners; the set's common pose takes the mean over its
    views (what a fitted target pose does to independent per-view shifts)."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n_sets):
        r = rng.normal(0.0, sigma_v, (3, 1, 2)) + rng.normal(0.0, sigma_w, (3, 24, 2))
        r -= r.mean(axis=(0, 1))  # the common pose absorbs the mean over the views
        for cam in range(3):
            out.append(ViewResiduals(cam, k, r[cam]))
    return out


def test_shared_and_within_view_levels_are_recovered():
    levels = estimate_view_noise(_views(0.5, 0.2), floor_px=0.001)
    for c in range(3):
        assert abs(levels[c].sigma_v_px - 0.5) < 0.05, levels[c]
        assert abs(levels[c].sigma_w_px - 0.2) < 0.01, levels[c]
        assert levels[c].n_shared_views == 300
    # 24 corners sharing 0.5 px against 0.2 px each: about 6x the sigma of independent corners
    lv = levels[0]
    s = view_sigma_scale(24, lv)
    expected = np.sqrt((lv.sigma_w_px**2 + 24 * lv.sigma_v_px**2) / lv.level_px**2)
    assert 4.5 < s < 7.0 and abs(s - expected) < 1e-9, s


def test_independent_corners_keep_their_sigma():
    levels = estimate_view_noise(_views(0.0, 0.2, seed=1), floor_px=0.001)
    for c in range(3):
        assert levels[c].sigma_v_px < 0.02, levels[c]
        assert view_sigma_scale(24, levels[c]) < 1.05


def test_single_camera_sets_are_no_evidence_of_shared_errors():
    """A set one camera sees fits its pose to the view: its mean says nothing about sigma_v."""
    rng = np.random.default_rng(2)
    views = [ViewResiduals(0, k, rng.normal(0.0, 0.2, (24, 2)) + 3.0) for k in range(50)]
    levels = estimate_view_noise(views, floor_px=0.001)
    assert levels[0].sigma_v_px == 0.0 and levels[0].n_shared_views == 0
    assert view_sigma_scale(24, None) == 1.0
    assert view_sigma_scale(24, CameraViewNoise(0.2, 0.0, 0.2, 0)) == 1.0
