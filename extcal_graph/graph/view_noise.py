"""Per-view shared errors of a moving target: the corners of one view share an error component.

Model (docs/moving-target.md, "Per-view errors"): a corner c of view v (one camera, one sync
set) is  r_vc = s_v + w_vc  per image axis, with s_v shared by all corners of the view (sync
offset while the target moves, motion blur, rolling shutter, exposure: sigma_v) and w_vc fresh
per corner (sigma_w). The view mean then has variance sigma_w^2 / n + sigma_v^2 instead of
sigma_w^2 / n, so n corners of a view carry the information of

    n_eff = n / (1 + n sigma_v^2 / sigma_w^2)

independent corners. The graph applies this as one scale factor on the view's rows (the cheap
form of the exact block covariance sigma_w^2 I + sigma_v^2 11^T): sigma_row *= sqrt(f_v) with
f_v = (sigma_w^2 + n sigma_v^2) / level^2 (>= 1), level the camera's corner residual level the
rows already carry. Inflating every direction of the view's information, not only its mean
shift, is deliberate: the real shared errors move the whole target pose of the view.

Estimation, per camera, from the residuals after a solve: sigma_w from the scatter about each
view's mean; sigma_v from the view means of the sync sets that m >= 2 cameras see (a set seen
by one camera fits its target pose to that view and absorbs the mean; with m views the common
pose absorbs 1/m of each), shrunk to the pool of all cameras like the static path's per-camera
levels (graph/noise.py)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from extcal_graph.graph.noise import shrunk_sigma


@dataclass(frozen=True)
class ViewResiduals:
    """One view's corner residuals (px) and where it sits."""

    cam: int
    set_index: int
    residuals_px: np.ndarray  # (n, 2): every corner of the view (marker and chessboard)


@dataclass(frozen=True)
class CameraViewNoise:
    sigma_w_px: float  # per corner, per axis, about the view mean
    sigma_v_px: float  # shared by the view's corners, per axis
    level_px: float  # per corner, per axis: the level the graph's rows carry
    n_shared_views: int  # views of sets >= 2 cameras see (the sigma_v evidence)


def estimate_view_noise(
    views: list[ViewResiduals], floor_px: float, prior_dof: float = 18.0
) -> dict[int, CameraViewNoise]:
    """Per camera: (sigma_w, sigma_v, level) from the views' residuals after a solve."""
    cams_per_set: dict[int, int] = {}
    for v in views:
        cams_per_set[v.set_index] = cams_per_set.get(v.set_index, 0) + 1
    stats: dict[int, dict[str, float]] = {}
    for v in views:
        r = np.asarray(v.residuals_px, dtype=float).reshape(-1, 2)
        n = len(r)
        if n < 2:
            continue
        s = stats.setdefault(v.cam, {"ww": 0.0, "wdof": 0.0, "all": 0.0, "nall": 0.0})
        mean = r.mean(axis=0)
        m = cams_per_set[v.set_index]
        s["ww"] += float(np.sum((r - mean) ** 2))
        # the pose of the set takes 6 dof, 2 of them the mean: 4 / m of the within-view ones
        s["wdof"] += max(2.0 * (n - 1) - 4.0 / m, 1.0)
        s["all"] += float(np.sum(r**2))
        s["nall"] += 2.0 * n
    means: dict[int, list[tuple[float, int, int]]] = {}
    for v in views:
        r = np.asarray(v.residuals_px, dtype=float).reshape(-1, 2)
        m = cams_per_set[v.set_index]
        if len(r) >= 2 and m >= 2 and v.cam in stats:
            ms = float(np.sum(r.mean(axis=0) ** 2)) / 2.0 * m / (m - 1.0)
            means.setdefault(v.cam, []).append((ms, len(r), m))
    sigma_w = {c: np.sqrt(s["ww"] / max(s["wdof"], 1.0)) for c, s in stats.items()}
    own: dict[int, tuple[float, int]] = {}
    for c, rows in means.items():
        ms = np.array([a for a, _, _ in rows])
        n = np.array([b for _, b, _ in rows], dtype=float)
        # clipped at 4.5 robust sigmas, like the static path's systematic level
        cap = 4.5**2 * max(float(np.median(ms)) / 0.455, 1e-12)  # chi2(1) median 0.455
        sv2 = float(np.mean(np.minimum(ms, cap) - sigma_w[c] ** 2 / n))
        own[c] = (max(sv2, 0.0), 2 * len(rows))
    dof_pool = sum(d for _, d in own.values())
    ms_pool = sum(ms * d for ms, d in own.values()) / dof_pool if dof_pool else 0.0
    out = {}
    for c, s in stats.items():
        ms_c, dof_c = own.get(c, (0.0, 0))
        sv = shrunk_sigma(ms_c, dof_c, ms_pool, prior_dof, 0.0) if dof_pool else 0.0
        level = float(np.sqrt(s["all"] / max(s["nall"], 1.0)))
        out[c] = CameraViewNoise(
            max(float(sigma_w[c]), floor_px), sv, max(level, floor_px), dof_c // 2
        )
    return out


def view_sigma_scale(n_corners: int, noise: CameraViewNoise | None) -> float:
    """The factor on a view's row sigmas (>= 1) that leaves it the information of n_eff."""
    if noise is None or n_corners < 1:
        return 1.0
    f = (noise.sigma_w_px**2 + n_corners * noise.sigma_v_px**2) / noise.level_px**2
    return float(np.sqrt(max(f, 1.0)))
