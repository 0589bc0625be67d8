"""graph/noise.py on synthetic repeat groups with known sigma_b (systematic, shared by a group) and
sigma_e (temporal, fresh every frame): x_k = a_k (b_g + e_k), docs/method.md "Honest noise".

Every tolerance is set from the estimator's sampling standard error (SE) over the draws used,
written next to it; 4 SE leaves a false-alarm chance of ~6e-5 per check."""

from __future__ import annotations

import numpy as np
import pytest

from extcal_graph.graph.noise import (
    group_means,
    group_sizes,
    per_measurement_sigma,
    shrunk_sigma,
    systematic_mean_square,
    systematic_sigma,
    temporal_sigma,
)


def _groups(rng, sizes, sigma_b, sigma_e, dim=2):
    """(values (K, dim), group (K,)): groups of the given sizes, x = b_g + e_k."""
    sizes = np.asarray(sizes)
    group = np.repeat(np.arange(len(sizes)), sizes)
    b = rng.normal(0.0, sigma_b, (len(sizes), dim))
    return b[group] + rng.normal(0.0, sigma_e, (len(group), dim)), group


def test_group_sizes_and_means_exact():
    group = np.array([0, 1, 1, 2, 2, 2])
    np.testing.assert_array_equal(group_sizes(group), [1, 2, 2, 3, 3, 3])
    v = np.array([[1.0, 0.0], [2.0, 4.0], [4.0, 8.0], [0.0, 3.0], [3.0, 3.0], [6.0, 3.0]])
    np.testing.assert_allclose(group_means(v, group), [[1, 0], [3, 6], [3, 3]])
    assert len(group_sizes(np.zeros(0, int))) == 0


# --- sigma_e: temporal_sigma ----------------------------------------------------------------
# SE of the 1.4826-MAD scale estimate from M independent Gaussian deviations: 1.167 sigma /
# sqrt(M) (its asymptotic variance 1.36 sigma^2 / M). A group of n gives n - 1 independent
# deviations, so M = G (n - 1) dim; over R draws the mean's SE is that / sqrt(R).


@pytest.mark.parametrize("n", [2, 3, 4, 5, 10, 50])
def test_temporal_sigma_is_unbiased_for_small_and_large_groups(n):
    rng = np.random.default_rng(n)
    sigma_b, sigma_e, G, R, dim = 0.7, 1.0, 4000 // n + 200, 5, 2
    est = [temporal_sigma(*_groups(rng, [n] * G, sigma_b, sigma_e, dim)) for _ in range(R)]
    se = 1.167 * sigma_e / np.sqrt(G * (n - 1) * dim * R)
    assert abs(np.mean(est) - sigma_e) < 4 * se, (n, np.mean(est), se)
    # without the sqrt(n / (n - 1)) correction a pair reads sigma_e / sqrt(2): far outside
    assert 4 * se < sigma_e * (1 - np.sqrt((n - 1) / n)) or n >= 10


def test_temporal_sigma_ignores_the_systematic_part_and_singletons():
    rng = np.random.default_rng(1)
    v, g = _groups(rng, [6] * 800, 50.0, 0.2)  # huge shared offsets: not temporal scatter
    v1, g1 = _groups(rng, [1] * 500, 0.0, 9.0)  # singletons carry no temporal information
    s = temporal_sigma(np.concatenate([v, v1]), np.concatenate([g, g1 + 800]))
    se = 1.167 * 0.2 / np.sqrt(800 * 5 * 2)
    assert abs(s - 0.2) < 4 * se, s
    assert temporal_sigma(v1, g1) == 0.0
    assert temporal_sigma(np.zeros((0, 2)), np.zeros(0, int)) == 0.0


def test_temporal_sigma_in_units_of_the_per_measurement_scale():
    rng = np.random.default_rng(2)
    v, g = _groups(rng, [4] * 1500, 0.5, 1.0, dim=1)
    a = np.exp(rng.normal(0, 0.3, 1500))[g]  # a_k: one scale per group (one pixel's depth)
    s = temporal_sigma(v * a[:, None], g, a)
    se = 1.167 / np.sqrt(1500 * 3)
    assert abs(s - 1.0) < 4 * se, s


# --- sigma_b: systematic_mean_square / systematic_sigma ---------------------------------------
# With n_params = 0 (truth known) the group means m_g ~ N(0, v), v = sigma_b^2 + sigma_e^2 / N_g;
# the estimate sum(m^2) / G - sigma_e^2 mean(1 / N_g) is unbiased for sigma_b^2 and its SE is
# v sqrt(2 / (G dim)) per draw (a chi-square with G dim degrees of freedom, scaled).


@pytest.mark.parametrize("n", [2, 3, 10, 50])
def test_systematic_mean_square_unbiased_for_small_and_large_groups(n):
    rng = np.random.default_rng(10 + n)
    sigma_b, sigma_e, G, R, dim = 0.3, 1.0, 1500, 8, 2
    v = sigma_b**2 + sigma_e**2 / n
    est = []
    for _ in range(R):
        x, g = _groups(rng, [n] * G, sigma_b, sigma_e, dim)
        ms, dof = systematic_mean_square(x, g, sigma_e, 0)
        assert dof == G * dim
        est.append(ms)
    se = v * np.sqrt(2.0 / (G * dim * R))
    assert abs(np.mean(est) - sigma_b**2) < 4 * se, (n, np.mean(est), sigma_b**2, se)
    # without the sigma_e^2 / N subtraction the estimate is v: at n <= 10 that is > 4 SE away
    assert n > 10 or sigma_e**2 / n > 4 * se


def test_systematic_mean_square_mixed_group_sizes_subtract_the_mean_of_1_over_n():
    rng = np.random.default_rng(20)
    sizes = rng.choice([2, 3, 5, 20], 3000)
    sigma_b, sigma_e, R = 0.25, 0.8, 6
    v = sigma_b**2 + sigma_e**2 * np.mean(1.0 / sizes)
    est = [systematic_mean_square(*_groups(rng, sizes, sigma_b, sigma_e), sigma_e, 0)[0]
           for _ in range(R)]  # fmt: skip
    se = v * np.sqrt(2.0 / (len(sizes) * 2 * R))
    assert abs(np.mean(est) - sigma_b**2) < 4 * se, (np.mean(est), se)


def test_systematic_mean_square_corrects_for_the_absorbed_parameters():
    """Residuals after a least-squares fit of p parameters to G group means: E[sum r^2] =
    (G dim - p) v, so the estimate divides by G dim - p (dividing by G dim reads 40 % low)."""
    rng = np.random.default_rng(30)
    sigma_b, sigma_e, n, G, p, R = 0.4, 0.5, 5, 20, 24, 300
    v = sigma_b**2 + sigma_e**2 / n
    est = []
    for _ in range(R):
        x, g = _groups(rng, [n] * G, sigma_b, sigma_e, 2)
        m = group_means(x, g).reshape(-1)  # (G*2,) the means as one vector
        X = rng.normal(size=(m.size, p))
        fit = X @ np.linalg.lstsq(X, m, rcond=None)[0]
        resid = x - fit.reshape(G, 2)[g]  # each member keeps its own temporal deviation
        ms, dof = systematic_mean_square(resid, g, sigma_e, p)
        assert dof == G * 2 - p
        est.append(ms)
    se = v * np.sqrt(2.0 / ((G * 2 - p) * R))
    assert abs(np.mean(est) - sigma_b**2) < 4 * se, (np.mean(est), sigma_b**2, se)


def test_core_only_mean_square_is_unbiased_and_ignores_a_heavy_tail():
    # SE of a MAD-based variance: 2 x 1.167 v / sqrt(M) (twice the scale's relative SE)
    rng = np.random.default_rng(40)
    sigma_b, sigma_e, n, G, R = 0.5, 0.4, 4, 2000, 6
    v = sigma_b**2 + sigma_e**2 / n
    est, est_tail = [], []
    for _ in range(R):
        x, g = _groups(rng, [n] * G, sigma_b, sigma_e, 2)
        est.append(systematic_mean_square(x, g, sigma_e, 0, core_only=True)[0])
        bad = rng.random(G) < 0.03
        x[bad[g]] += 25.0  # 3 % of the groups far off: a wrong tag, a reflection
        est_tail.append(systematic_mean_square(x, g, sigma_e, 0, core_only=True)[0])
    se = 2 * 1.167 * v / np.sqrt(G * 2 * R)
    assert abs(np.mean(est) - sigma_b**2) < 4 * se, (np.mean(est), se)
    assert abs(np.mean(est_tail) - sigma_b**2) < 0.15 * sigma_b**2  # the core, not the tail


def test_singleton_groups_are_the_moving_targets_level():
    """A moving target's residuals are singleton groups (sigma_e = 0): unclipped, the estimate
    is the plain mean square over the residuals' share of the degrees of freedom; clipped (the
    static default), one gross outlier barely moves it."""
    rng = np.random.default_rng(51)
    r = 0.4 * rng.standard_normal((2000, 2))
    r[0] = [40.0, -40.0]
    g = np.arange(len(r))
    ms, dof = systematic_mean_square(r, g, 0.0, 12.5, clip=False)
    assert dof == pytest.approx(4000 - 12.5)
    assert ms == pytest.approx(np.sum(r**2) / (4000 - 12.5), rel=1e-12)
    assert ms > 0.16 * 1.5  # the outlier's 3200 px^2 / 4000
    ms_clipped, _ = systematic_mean_square(r, g, 0.0, 12.5)
    assert abs(np.sqrt(ms_clipped) - 0.4) < 0.03


def test_systematic_sigma_is_the_root_with_a_floor():
    rng = np.random.default_rng(50)
    x, g = _groups(rng, [5] * 3000, 0.6, 0.3)
    ms, _ = systematic_mean_square(x, g, 0.3, 0)
    assert systematic_sigma(x, g, 0.3, 0, 0.01) == pytest.approx(np.sqrt(ms), rel=1e-12)
    # SE of sqrt(ms): v / (2 sigma_b) sqrt(2 / (G dim))
    v = 0.36 + 0.09 / 5
    assert abs(np.sqrt(ms) - 0.6) < 4 * v / 1.2 * np.sqrt(2 / 6000)
    # no systematic part and a large claimed sigma_e: the mean square goes negative -> floor
    x0, g0 = _groups(rng, [3] * 500, 0.0, 0.1)
    assert systematic_sigma(x0, g0, 1.0, 0, 0.02) == 0.02
    assert systematic_mean_square(x0, g0, 1.0, 0)[0] == 0.0
    assert systematic_sigma(np.zeros((0, 2)), np.zeros(0, int), 0.1, 0, 0.05) == 0.05


def test_temporal_and_systematic_together_recover_both_levels():
    """The chain the graph runs: sigma_e from the scatter, then sigma_b with that sigma_e."""
    rng = np.random.default_rng(60)
    for sigma_b, sigma_e, n in ((0.12, 0.06, 10), (0.12, 0.5, 3), (0.05, 0.3, 40)):
        x, g = _groups(rng, [n] * 3000, sigma_b, sigma_e)
        se_hat = temporal_sigma(x, g)
        sb_hat = systematic_sigma(x, g, se_hat, 0, 1e-6)
        assert abs(se_hat - sigma_e) < 4 * 1.167 * sigma_e / np.sqrt(3000 * (n - 1) * 2)
        # SE of sb_hat ~ v / (2 sigma_b) sqrt(2 / (G dim)), plus the sigma_e estimate's share
        v = sigma_b**2 + sigma_e**2 / n
        tol = 4 * (v / (2 * sigma_b)) * np.sqrt(2 / 6000) + 4 * 0.05 * sigma_e**2 / n / sigma_b
        assert abs(sb_hat - sigma_b) < tol, (sigma_b, sigma_e, n, sb_hat, tol)


# --- shrinkage towards the pooled level ----------------------------------------------------


def test_shrunk_sigma_is_the_documented_dof_weighted_mean_square():
    # docs/method.md: ms = (dof_own ms_own + dof_0 ms_pool) / (dof_own + dof_0)
    assert shrunk_sigma(4.0, 18, 1.0, 18.0, 0.0) == pytest.approx(np.sqrt(2.5))
    assert shrunk_sigma(0.09, 6, 0.01, 18.0, 0.0) == pytest.approx(np.sqrt((0.54 + 0.18) / 24))
    # a camera with no dof of its own takes the pool; one with many keeps its own level
    assert shrunk_sigma(9.0, 0, 1.0, 18.0, 0.0) == pytest.approx(1.0)
    assert shrunk_sigma(4.0, 100000, 1.0, 18.0, 0.0) == pytest.approx(2.0, rel=1e-3)
    # the camera's own level is used: a worse camera gets a larger sigma than the pool
    assert shrunk_sigma(4.0, 50, 1.0, 18.0, 0.0) > 1.6
    assert shrunk_sigma(0.25, 50, 1.0, 18.0, 0.0) < 0.7
    # no prior weight: the own level exactly
    assert shrunk_sigma(0.49, 7, 5.0, 0.0, 0.0) == pytest.approx(0.7)
    assert shrunk_sigma(0.0, 10, 0.0, 18.0, 0.003) == 0.003  # floor


def test_shrinkage_on_synthetic_cameras_pulls_small_cameras_to_the_pool():
    """Two cameras, one twice as noisy: with many groups each gets its own level; with 3
    groups the noisy one leans on the pool (dof_prior = 18)."""
    rng = np.random.default_rng(70)
    sigma_e, n = 0.05, 10
    levels = {}
    for n_groups in (2000, 3):
        xa, ga = _groups(rng, [n] * n_groups, 0.1, sigma_e)
        xb, gb = _groups(rng, [n] * n_groups, 0.2, sigma_e)
        x, g = np.concatenate([xa, xb]), np.concatenate([ga, gb + n_groups])
        ms_pool, _ = systematic_mean_square(x, g, sigma_e, 0)
        ms_b, dof_b = systematic_mean_square(xb, gb, sigma_e, 0)
        levels[n_groups] = (ms_pool, ms_b, dof_b, shrunk_sigma(ms_b, dof_b, ms_pool, 18.0, 1e-6))
    # SE of sqrt(ms) over 4000 dof: sqrt(1 / (2 * 4000)) = 1.1 % relative; 4 SE = 4.5 %
    ms_pool, _, _, own = levels[2000]
    assert own == pytest.approx(0.2, rel=0.045)  # its own level, not the pool's 0.158
    assert np.sqrt(ms_pool) == pytest.approx(np.sqrt((0.01 + 0.04) / 2), rel=0.045)
    ms_pool3, ms_b3, dof_b3, own3 = levels[3]
    assert dof_b3 == 6
    # 6 dof of its own against 18 of the pool: a quarter of the way from the pool to its own
    assert own3**2 == pytest.approx(ms_pool3 + (ms_b3 - ms_pool3) * 6 / 24)


# --- graph sigmas -----------------------------------------------------------------------------


def test_per_measurement_sigma_gives_the_group_mean_its_true_variance():
    group = np.array([0, 0, 0, 0, 1, 2, 2])
    a = np.array([1.0, 1.0, 1.0, 1.0, 2.0, 0.5, 0.5])
    s, single = per_measurement_sigma(a, group, 0.3, 0.4, True)
    n = np.array([4, 4, 4, 4, 1, 2, 2])
    np.testing.assert_allclose(s, a * np.sqrt(n * 0.09 + 0.16))
    np.testing.assert_allclose(single, a * np.sqrt(0.09 + 0.16))
    # N factors of sigma s carry the information of one of s / sqrt(N): the group mean's variance
    np.testing.assert_allclose(s**2 / n, a**2 * (0.09 + 0.16 / n))
    # independent frames (dishonest baseline): the single sigma for every factor
    s_ind, single_ind = per_measurement_sigma(a, group, 0.3, 0.4, False)
    np.testing.assert_allclose(s_ind, single)
    np.testing.assert_allclose(single_ind, single)
    # a per-measurement sigma_b (each camera's own level)
    sb = np.array([0.1, 0.1, 0.1, 0.1, 0.5, 0.2, 0.2])
    s2, _ = per_measurement_sigma(a, group, sb, 0.4, True)
    np.testing.assert_allclose(s2, a * np.sqrt(n * sb**2 + 0.16))


def test_graph_sigma_is_honest_for_the_group_mean_on_synthetic_groups():
    """Monte Carlo of the model: the weighted mean of a group's N measurements, each with graph
    sigma s, has error / (s / sqrt(N)) of RMS 1 (SE over M means: 1 / sqrt(2 M))."""
    rng = np.random.default_rng(80)
    sigma_b, sigma_e = 0.12, 0.06
    for n in (1, 5, 100):
        x, g = _groups(rng, [n] * 3000, sigma_b, sigma_e, dim=1)
        s, _ = per_measurement_sigma(np.ones(len(g)), g, sigma_b, sigma_e, True)
        z = group_means(x, g)[:, 0] / (s[np.searchsorted(g, np.arange(3000))] / np.sqrt(n))
        assert abs(np.sqrt(np.mean(z**2)) - 1.0) < 4 / np.sqrt(2 * 3000), n


def test_a_noisier_camera_gets_its_own_larger_level_in_the_graph():
    """The whole static calibration (fast simulator): one camera's corner errors 3x the
    others'. With each camera's own level (shrunk towards the pool, docs/method.md) its sigma
    grows most (measured, seed 0: x1.62 against x1.07-1.11 for the others); were its own level
    ignored, every camera would take the same pooled level and grow alike."""
    from extcal_graph.graph.calibrate import CalibrationConfig, calibrate_observations
    from extcal_graph.markers import box_marker_map
    from extcal_graph.sim.observations import ObservationNoise, simulate_observations
    from extcal_graph.sim.rig import default_rig

    box = box_marker_map()
    worse = ObservationNoise(corner_systematic_px=0.36, corner_temporal_px=0.18)
    for seed in (0, 1):
        rig = default_rig(box, 4, seed)
        clean = simulate_observations(box, rig, 10, ObservationNoise(), seed)
        mixed = list(clean)
        mixed[2] = simulate_observations(box, rig, 10, worse, seed)[2]
        s0 = [c.marginal.sigma_trans_mm.max() for c in calibrate_observations(
            clean, box, CalibrationConfig()).cameras]  # fmt: skip
        s1 = [c.marginal.sigma_trans_mm.max() for c in calibrate_observations(
            mixed, box, CalibrationConfig()).cameras]  # fmt: skip
        ratio = np.array(s1) / np.array(s0)
        others = np.delete(ratio, 2)
        assert ratio[2] > 1.3 * others.max(), (seed, ratio)


def test_core_only_mean_square_corrects_for_the_absorbed_parameters():
    """The core (MAD) scale of residuals after a least-squares fit of p parameters reads the
    residual scale, sqrt((n - p) / n) of the truth for n residuals; the estimate scales it back
    by n / (n - p). Here n = 800 means, p = 200: without the correction it reads 25 % low.
    SE of a MAD-based variance: 2 x 1.167 v / sqrt(n - p) per draw, 4 SE over 20 draws = 4.7 %."""
    rng = np.random.default_rng(90)
    sigma_b, sigma_e, n, G, p, R = 0.4, 0.5, 5, 400, 200, 20
    v = sigma_b**2 + sigma_e**2 / n
    X = rng.normal(size=(G * 2, p))
    hat = X @ np.linalg.pinv(X)  # the least-squares fit of the means, one design for all draws
    est = []
    for _ in range(R):
        x, g = _groups(rng, [n] * G, sigma_b, sigma_e, 2)
        fit = hat @ group_means(x, g).reshape(-1)
        ms, dof = systematic_mean_square(x - fit.reshape(G, 2)[g], g, sigma_e, p, core_only=True)
        assert dof == G * 2 - p
        est.append(ms + sigma_e**2 / n)  # the variance of the means, before the subtraction
    se = 2 * 1.167 * v / np.sqrt((G * 2 - p) * R)
    assert abs(np.mean(est) - v) < 4 * se, (np.mean(est), v, se)
