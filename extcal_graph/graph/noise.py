"""Honest noise: per-measurement sigmas for repeated measurements of a static scene.

Model (docs/method.md): a measurement k of repeat group g (same corner or depth pixel, same
camera, N_g frames) is  x_k = truth + a_k * (b_g + e_k)  with a_k a known scale (1 px for
corners; the depth model k z^2 (1 + conf / c) for depth), b_g a systematic error shared by all
frames of the group (sigma_b) and e_k fresh per frame (sigma_e). The mean of the group has
variance a^2 (sigma_b^2 + sigma_e^2 / N_g); giving each of the N_g factors the sigma
    s_k = a_k * sqrt(N_g * sigma_b^2 + sigma_e^2)
makes the graph carry exactly that information, so the marginals do not shrink like 1/sqrt(N)
when the error does not. sigma_e comes from the scatter inside groups; sigma_b from the residuals
of the group means after a first solve (corrected for the parameters they absorbed).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from extcal_graph.errors import ConfigError

CORNER_MODELS = ("edges", "corners")


@dataclass(frozen=True)
class NoiseConfig:
    corner_sigma_px: float = 0.15  # prior systematic corner sigma before residuals are known
    corner_sigma_floor_px: float = 0.001  # never claim corners (or edges) better than this
    depth_sigma_k_per_m: float = 0.001  # depth sigma = k * z^2 * (1 + confidence / scale)
    depth_confidence_scale: float = 25.0
    depth_sigma_floor: float = 0.3  # in units of the depth model sigma
    correlated_repeats: bool = True  # False = treat frames as independent (dishonest baseline)
    corner_model: str = "edges"  # edges: a tag's 4 corners as 4 lines (graph/edges.py) | corners
    edge_length_exponent: float = 0.5  # edge rows' error scale (length / 100 px)^-exponent
    estimate_from_residuals: bool = True
    reestimate_after_solve: bool = True  # sigma_b again at the robust joint solution, re-solve
    huber_k: float = 2.0  # Huber threshold in single-measurement sigmas
    view_angle_weighting: bool = True  # corner error scale cos(viewing angle)^-exponent
    view_angle_exponent: float = 0.5  # across the foreshortening: cos(view angle)^-0.5
    view_angle_exponent_along: float = 0.0  # along it: measured flat (docs/method.md)
    per_camera_corner_sigma: bool = True  # each camera's own corner level, shrunk to the pool
    corner_sigma_prior_dof: float = 18.0  # weight of the pooled level in that shrinkage
    view_errors: bool = True  # moving target: corners of a view share an error (view_noise.py)
    # moving target, edge model: scale each corner's rows by the detector's sigma of it
    # (FrameObservation.corner_sigma_px: refined / fallback, cell size, angle, blur)
    detector_sigmas: bool = False

    def __post_init__(self) -> None:
        if self.corner_model not in CORNER_MODELS:
            raise ConfigError(
                None,
                f"noise.corner_model={self.corner_model!r} is unknown",
                f"use one of {', '.join(CORNER_MODELS)} (docs/method.md)",
            )


def group_sizes(group: np.ndarray) -> np.ndarray:
    """(K,) number of members of each measurement's group."""
    if len(group) == 0:
        return np.zeros(0, int)
    counts = np.bincount(group)
    return counts[group]


def group_means(values: np.ndarray, group: np.ndarray) -> np.ndarray:
    """(G, ...) mean of `values` over each group."""
    n_groups = int(group.max()) + 1 if len(group) else 0
    counts = np.bincount(group, minlength=n_groups).astype(float)
    flat = values.reshape(len(group), -1)
    sums = np.stack(
        [np.bincount(group, weights=flat[:, j], minlength=n_groups) for j in range(flat.shape[1])],
        axis=1,
    )
    return (sums / np.maximum(counts, 1.0)[:, None]).reshape((n_groups,) + values.shape[1:])


def temporal_sigma(values: np.ndarray, group: np.ndarray, scale: np.ndarray | None = None) -> float:
    """Pooled within-group standard deviation (robust: 1.4826 MAD of the deviations from each
    group's mean, scaled by sqrt(n / (n - 1)) so that it is unbiased for every group size n), in
    units of `scale` (per measurement) when given. (Deviations from the group median are not
    Gaussian for n >= 3, the median member's is 0: that read 0.57 sigma at n = 3.) Gross
    outliers are removed before (a corner > 1 px from its own median over frames)."""
    if len(group) == 0:
        return 0.0
    sizes = group_sizes(group)
    multi = sizes >= 2
    if not multi.any():
        return 0.0
    flat = values.reshape(len(group), -1)
    dev = flat - group_means(flat, group)[group]
    if scale is not None:
        dev = dev / np.asarray(scale, dtype=float).reshape(-1, 1)
    n = sizes.astype(float)
    dev = dev[multi] * np.sqrt(n[multi] / (n[multi] - 1.0))[:, None]
    return float(1.4826 * np.median(np.abs(dev)))


def systematic_mean_square(
    residuals: np.ndarray,
    group: np.ndarray,
    sigma_e: float,
    n_params: float,
    core_only: bool = False,
    clip: bool = True,
) -> tuple[float, float]:
    """(mean square of sigma_b, its degrees of freedom) from residuals (already divided by a_k)
    of the group means after a solve, corrected for the n_params they absorbed (a share of
    the parameters may be fractional: several levels estimated from one solve).

    core_only: the scale of the distribution's core (1.4826 MAD), for a redescending loss that
    takes the heavy tail out of the solve; else the mean square clipped at 4.5 robust sigmas
    (clip=False: not clipped, the moving target's Huber-weighted views). Independent
    measurements (a moving target's views) are singleton groups: sigma_e = 0."""
    if len(group) == 0:
        return 0.0, 0
    means = group_means(residuals, group).reshape(int(group.max()) + 1, -1)
    dof = max(means.size - n_params, 1)
    if core_only:
        ms = (1.4826 * np.median(np.abs(means))) ** 2 * means.size / dof
    else:
        robust = 1.4826 * np.median(np.abs(means)) if clip else 0.0
        clipped = np.clip(means, -4.5 * robust, 4.5 * robust) if robust > 0 else means
        ms = float(np.sum(clipped**2)) / dof
    sizes = np.bincount(group).astype(float)
    ms -= sigma_e**2 * float(np.mean(1.0 / sizes))
    return max(ms, 0.0), dof


def systematic_sigma(
    residuals: np.ndarray,
    group: np.ndarray,
    sigma_e: float,
    n_params: int,
    floor: float,
) -> float:
    """sigma_b from residuals (already divided by a_k) of the group means after a solve."""
    if len(group) == 0:
        return floor
    ms, _ = systematic_mean_square(residuals, group, sigma_e, n_params)
    return float(max(np.sqrt(ms), floor))


def regroup(group: np.ndarray) -> np.ndarray:
    """Group labels renumbered 0..G-1 (as systematic_mean_square expects)."""
    _, inv = np.unique(group, return_inverse=True)
    return inv.reshape(-1)


def sigma_levels(
    residuals: np.ndarray,
    group: np.ndarray,
    sigma_e: float,
    n_params: float,
    floor: float,
    core_only: bool = False,
    clip: bool = True,
    cam: np.ndarray | None = None,
    cam_params: float = 6,
    prior_dof: float = 18.0,
) -> np.ndarray:
    """The one sigma_b estimator: (N,) level per residual row (already divided by a_k; rows with
    a non-finite entry are left out of the estimates), the pooled level of all rows after a solve
    that absorbed n_params; with `cam`, each camera's own level (cam_params absorbed, >= 4 rows)
    shrunk towards the pool. Independent measurements (a moving target's views) are singleton
    groups with sigma_e = 0."""
    res = residuals.reshape(len(residuals), -1)
    ok = np.all(np.isfinite(res), axis=1)
    out = np.full(len(res), floor, dtype=float)
    if not ok.any():
        return out
    ms_pool, _ = systematic_mean_square(
        res[ok], regroup(group[ok]), sigma_e, n_params, core_only, clip
    )
    out[:] = max(np.sqrt(ms_pool), floor)
    for ci in [] if cam is None else np.unique(cam[ok]):
        sel = ok & (cam == ci)
        if sel.sum() < 4:
            continue
        ms_c, dof_c = systematic_mean_square(
            res[sel], regroup(group[sel]), sigma_e, cam_params, core_only, clip
        )
        out[cam == ci] = shrunk_sigma(ms_c, dof_c, ms_pool, prior_dof, floor)
    return out


def shrunk_sigma(
    ms_own: float, dof_own: int, ms_pool: float, dof_prior: float, floor: float
) -> float:
    """A camera's own sigma_b estimate shrunk towards the pooled one: the pooled mean square
    counts as dof_prior degrees of freedom (a camera with few corners leans on the pool; one
    with many, or with clearly worse images, gets its own level)."""
    ms = (dof_own * ms_own + dof_prior * ms_pool) / max(dof_own + dof_prior, 1e-9)
    return float(max(np.sqrt(ms), floor))


def per_measurement_sigma(
    scale: np.ndarray,
    group: np.ndarray,
    sigma_b: float | np.ndarray,
    sigma_e: float,
    correlated: bool,
) -> tuple[np.ndarray, np.ndarray]:
    """(graph sigma s_k, single-measurement sigma) per measurement."""
    n = group_sizes(group).astype(float)
    sb2 = np.asarray(sigma_b, dtype=float) ** 2
    single = scale * np.sqrt(sb2 + sigma_e**2)
    if not correlated:
        return single, single
    return scale * np.sqrt(n * sb2 + sigma_e**2), single
