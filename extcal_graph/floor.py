"""The floor seen in one camera's depth map: a RANSAC plane (seeded, so a run repeats bit for
bit) on the back-projected points, with the object and points far from the expected floor
excluded, refined by a weighted least-squares fit, and a covariance of the plane for the graph's
floor factor.

Plane convention (camera frame, metres): {p : normal_cam . p + height_m = 0}, normal_cam the unit
normal pointing from the floor towards the camera, so height_m > 0 is the camera's distance to
the floor. The covariance is over [tilt_1, tilt_2, height]: tilt_k = basis_cam[k] . n for a
perturbed unit normal n (radians for small tilts), basis_cam two unit vectors orthogonal to
normal_cam. See docs/ground.md.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import cv2
import numpy as np

from extcal_graph.camera import PinholeIntrinsics
from extcal_graph.geometry import invert_pose, pinhole_pixels, transform_points
from extcal_graph.markers import MarkerMap


@dataclass(frozen=True)
class FloorConfig:
    """Floor segmentation and the floor factor's noise (ground.floor.* in the configuration)."""

    pixel_stride: int = 4  # use every n-th pixel in u and v (neighbouring ZED pixels correlate)
    confidence_threshold: float = 50.0  # ZED convention: pixels above (less confident) dropped
    min_range_m: float = 0.3
    max_range_m: float = 8.0
    object_margin_m: float = 0.05  # the object's bounding box grown by this is excluded
    expected_band_m: float = 0.15  # keep points this close to the expected floor plane
    ransac_threshold_m: float = 0.02
    ransac_iterations: int = 300
    depth_noise_k_per_m: float = 0.001  # relative weights: depth sigma = k z^2 along the ray
    inlier_sigmas: float = 3.0  # refinement keeps residuals within this many robust sigmas
    min_inliers: int = 500
    min_spread_m: float = 0.2  # the inliers' RMS extent along both in-plane axes
    max_angle_deg: float = 3.0  # fitted vs expected floor normal (initial pose), else rejected
    max_height_diff_m: float = 0.10  # fitted vs expected camera height, else rejected
    blocks: int = 3  # blocks x blocks patches of the inliers for the spatial-consistency term
    tilt_sigma_floor_deg: float = 0.05  # minimum systematic part (a floor is never ideal)
    height_sigma_floor_m: float = 0.002
    huber_k: float = 3.0  # of the floor factor (whitened units)
    seed: int = 0  # the RANSAC's random seed (runs repeat bit for bit)
    # No expected plane (target.moving): the floor is the dominant plane facing the camera's up
    up_tolerance_deg: float = 45.0  # plane normal vs the camera's up (-y), else not the floor
    max_planes: int = 4  # planes peeled off by RANSAC while looking for the floor
    ambiguity_ratio: float = 0.5  # a distinct up-facing plane with this share of the floor's
    #                               inliers makes the floor ambiguous (a table, a platform)


@dataclass
class FloorFit:
    """A floor plane fitted in one camera's depth (camera frame; convention in the module doc)."""

    normal_cam: np.ndarray  # (3,) unit, from the floor towards the camera
    height_m: float  # camera centre's distance to the plane, in measured (scaled) depth units
    basis_cam: np.ndarray  # (2, 3) rows orthogonal to normal_cam: the tilt axes
    covariance: np.ndarray  # (3, 3) over [tilt_1 rad, tilt_2 rad, height m], incl. systematic
    covariance_stat: np.ndarray  # (3, 3) the statistical part only (residual spread, inliers)
    sigma_systematic: tuple[float, float]  # (tilt rad, height m): spatial-consistency part
    n_inliers: int
    n_candidates: int  # points that entered RANSAC (after the exclusions)
    residual_rms_m: float  # RMS point-to-plane distance of the inliers
    spread_m: tuple[float, float]  # RMS extent of the inliers along the two in-plane axes

    @property
    def sigma_tilt_deg(self) -> float:
        return float(np.degrees(np.sqrt(0.5 * (self.covariance[0, 0] + self.covariance[1, 1]))))

    @property
    def sigma_height_m(self) -> float:
        return float(np.sqrt(self.covariance[2, 2]))

    def to_json(self) -> dict:
        return {
            "inliers": self.n_inliers,
            "candidates": self.n_candidates,
            "residual_rms_mm": 1e3 * self.residual_rms_m,
            "normal_cam": [float(v) for v in self.normal_cam],
            "height_m": self.height_m,
            "sigma_tilt_deg": self.sigma_tilt_deg,
            "sigma_height_mm": 1e3 * self.sigma_height_m,
            "sigma_tilt_stat_deg": float(
                np.degrees(np.sqrt(0.5 * (self.covariance_stat[0, 0] + self.covariance_stat[1, 1])))
            ),
            "sigma_height_stat_mm": 1e3 * float(np.sqrt(self.covariance_stat[2, 2])),
            "sigma_tilt_blocks_deg": float(np.degrees(self.sigma_systematic[0])),
            "sigma_height_blocks_mm": 1e3 * self.sigma_systematic[1],
            "spread_m": [float(v) for v in self.spread_m],
        }


def tangent_basis(n: np.ndarray) -> np.ndarray:
    """(2, 3) two unit vectors orthogonal to the unit vector n and to each other."""
    a = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = a - np.dot(a, n) * n
    e1 /= np.linalg.norm(e1)
    return np.vstack([e1, np.cross(n, e1)])


def expected_floor_cam(
    world_from_cam: np.ndarray, up_world: np.ndarray, floor_offset_m: float
) -> tuple[np.ndarray, float]:
    """The floor {x : up . x = offset} in a camera's frame: (normal_cam, height_m)."""
    R, t = world_from_cam[:3, :3], world_from_cam[:3, 3]
    return R.T @ up_world, float(up_world @ t - floor_offset_m)


def object_pixel_mask(
    marker_map: MarkerMap,
    world_from_cam: np.ndarray,
    intrinsics: PinholeIntrinsics,
    margin_m: float,
) -> np.ndarray:
    """(H, W) bool: pixels inside the projected silhouette of the object's bounding box (the
    map's corners' box grown by margin_m, map frame), given the camera pose in the map frame.
    Empty when part of the box is behind the camera (the 3D exclusion in fit_floor still works).
    """
    mask = np.zeros((intrinsics.height, intrinsics.width), dtype=bool)
    lo, hi = object_box(marker_map, margin_m)
    box = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                    for z in (lo[2], hi[2])])  # fmt: skip
    pc = transform_points(invert_pose(world_from_cam), box)
    if np.any(pc[:, 2] < 0.05):
        return mask
    K = intrinsics.K
    uv = pinhole_pixels(K, pc)
    hull = cv2.convexHull(np.clip(uv, -1e5, 1e5).astype(np.float32)).astype(np.int32)
    m8 = np.zeros(mask.shape, np.uint8)
    cv2.fillConvexPoly(m8, hull, 1)
    return m8.astype(bool)


def object_box(marker_map: MarkerMap, margin_m: float) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) of the axis-aligned box (map frame) of all the map's tag corners, grown by
    margin_m: the object that the floor fits exclude."""
    pts = np.concatenate([f.corners_m.reshape(-1, 3) for f in marker_map.faces])
    return pts.min(axis=0) - margin_m, pts.max(axis=0) + margin_m


def floor_points(
    depth_m: np.ndarray,
    confidence: np.ndarray | None,
    intrinsics: PinholeIntrinsics,
    cfg: FloorConfig,
    exclude_mask: np.ndarray | None = None,
    exclude_box_cam: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """(points_cam (N, 3), rays (N, 3)) of the valid, confident, not excluded pixels (strided);
    exclude_box_cam as in fit_floor_or_reason."""
    s = max(int(cfg.pixel_stride), 1)
    z = np.asarray(depth_m, dtype=np.float64)[::s, ::s]
    ok = np.isfinite(z) & (z >= cfg.min_range_m) & (z <= cfg.max_range_m)
    if confidence is not None:
        ok &= np.asarray(confidence)[::s, ::s] <= cfg.confidence_threshold
    if exclude_mask is not None:
        ok &= ~np.asarray(exclude_mask, dtype=bool)[::s, ::s]
    v, u = np.nonzero(ok)
    u = u * s
    v = v * s
    K = intrinsics
    rays = np.column_stack([(u - K.cx) / K.fx, (v - K.cy) / K.fy, np.ones(len(u))])
    pts = rays * z[ok][:, None]
    if exclude_box_cam is not None and len(pts):
        box_from_cam, lo, hi = exclude_box_cam
        pb = transform_points(box_from_cam, pts)
        outside = ~np.all((pb >= lo) & (pb <= hi), axis=1)
        pts, rays = pts[outside], rays[outside]
    return pts, rays


def fit_floor(
    depth_m: np.ndarray,
    confidence: np.ndarray | None,
    intrinsics: PinholeIntrinsics,
    expected_plane_cam: tuple[np.ndarray, float] | None = None,
    exclude_mask: np.ndarray | None = None,
    cfg: FloorConfig | None = None,
    exclude_box_cam: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
) -> FloorFit | None:
    """The floor plane in one depth map, or None when none is found (see fit_floor_or_reason)."""
    out = fit_floor_or_reason(depth_m, confidence, intrinsics, expected_plane_cam, exclude_mask,
                              cfg, exclude_box_cam)  # fmt: skip
    return out if isinstance(out, FloorFit) else None


def fit_floor_or_reason(
    depth_m: np.ndarray,
    confidence: np.ndarray | None,
    intrinsics: PinholeIntrinsics,
    expected_plane_cam: tuple[np.ndarray, float] | None = None,
    exclude_mask: np.ndarray | None = None,
    cfg: FloorConfig | None = None,
    exclude_box_cam: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
) -> FloorFit | str:
    """Fit the floor; returns the fit or the reason no floor was accepted.

    expected_plane_cam: (normal_cam, height_m) predicted from the initial pose; points further
    than cfg.expected_band_m from it are dropped and the fit must agree with it (angle, height).
    exclude_mask: (H, W) pixels to drop (the object's silhouette). exclude_box_cam:
    (box_from_cam 4x4, lo (3,), hi (3,)): points inside that axis-aligned box (box frame, e.g.
    the map frame with box_from_cam = the initial world_from_cam) are dropped too.
    """
    cfg = cfg if cfg is not None else FloorConfig()
    if depth_m is None:
        return "no depth map"
    pts, rays = floor_points(depth_m, confidence, intrinsics, cfg, exclude_mask, exclude_box_cam)
    return _fit_floor_points(pts, rays, expected_plane_cam, cfg)


def _fit_floor_points(
    pts: np.ndarray,
    rays: np.ndarray,
    expected_plane_cam: tuple[np.ndarray, float] | None,
    cfg: FloorConfig,
) -> FloorFit | str:
    """fit_floor_or_reason on the candidate points (and their rays) of floor_points."""
    if expected_plane_cam is not None and len(pts):
        n0, h0 = expected_plane_cam
        near = np.abs(pts @ n0 + h0) <= cfg.expected_band_m
        pts, rays = pts[near], rays[near]
    n_candidates = len(pts)
    if n_candidates < max(cfg.min_inliers, 3):
        return f"only {n_candidates} depth points near the expected floor (need {cfg.min_inliers})"

    rng = np.random.default_rng(int(cfg.seed))
    model, idx = ransac_plane(pts, cfg.ransac_threshold_m, int(cfg.ransac_iterations), rng)
    norm = np.linalg.norm(model[:3])
    if len(idx) < 3 or norm < 1e-12:
        return "RANSAC found no plane"
    n, h = model[:3] / norm, model[3] / norm
    if h < 0:  # orient the normal towards the camera (the camera is above the floor)
        n, h = -n, -h
    inl = np.zeros(n_candidates, dtype=bool)
    inl[np.asarray(idx, dtype=int)] = True

    # Weighted refinement: depth noise sigma_z = k z^2 along the ray is k z^2 |n . ray| off the
    # plane (rays have r_z = 1). Two rounds re-select inliers within inlier_sigmas.
    for _ in range(2):
        sigma = cfg.depth_noise_k_per_m * pts[:, 2] ** 2 * np.maximum(np.abs(rays @ n), 0.05)
        if inl.sum() < 3:
            break
        n, h = _weighted_plane(pts[inl], 1.0 / sigma[inl] ** 2, n)
        r = (pts @ n + h) / sigma
        scale = 1.4826 * np.median(np.abs(r[inl]))
        inl = np.abs(r) <= cfg.inlier_sigmas * max(scale, 1e-9)
    n_inl = int(inl.sum())
    if n_inl < cfg.min_inliers:
        return f"only {n_inl} floor inliers (need {cfg.min_inliers})"

    p = pts[inl]
    w = 1.0 / sigma[inl] ** 2
    basis = tangent_basis(n)
    centred = p - p.mean(axis=0)
    spread = tuple(float(np.sqrt(np.mean((centred @ b) ** 2))) for b in basis)
    if min(spread) < cfg.min_spread_m:
        return (
            f"the floor inliers span too small an area (RMS extent {min(spread):.2f} m, "
            f"need {cfg.min_spread_m} m)"
        )
    res = p @ n + h
    cov_stat = _plane_covariance(p, w, res, basis)
    var_tilt, var_height = _block_systematic(p, w, res, n, basis, cfg.blocks)
    sys = np.diag([var_tilt + np.radians(cfg.tilt_sigma_floor_deg) ** 2] * 2
                  + [var_height + cfg.height_sigma_floor_m**2])  # fmt: skip
    fit = FloorFit(
        normal_cam=n,
        height_m=float(h),
        basis_cam=basis,
        covariance=cov_stat + sys,
        covariance_stat=cov_stat,
        sigma_systematic=(float(np.sqrt(var_tilt)), float(np.sqrt(var_height))),
        n_inliers=n_inl,
        n_candidates=n_candidates,
        residual_rms_m=float(np.sqrt(np.mean(res**2))),
        spread_m=spread,
    )
    if expected_plane_cam is not None:
        n0, h0 = expected_plane_cam
        angle = float(np.degrees(np.arccos(np.clip(n @ n0, -1.0, 1.0))))
        if angle > cfg.max_angle_deg:
            return (
                f"the fitted plane is {angle:.2f} deg off the expected floor (max "
                f"{cfg.max_angle_deg} deg): not the floor the object stands on"
            )
        if abs(h - h0) > cfg.max_height_diff_m:
            return (
                f"the fitted plane is {1e3 * abs(h - h0):.0f} mm off the expected floor height "
                f"(max {1e3 * cfg.max_height_diff_m:.0f} mm)"
            )
    return fit


def ransac_plane(
    pts: np.ndarray, threshold_m: float, iterations: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """The plane [a, b, c, d] (unit normal, a x + b y + c z + d = 0) through 3 of `pts` with the
    most points within threshold_m, least-squares refitted on those, and their indices.

    Our own rather than Open3D's segment_plane: that one draws its samples in OpenMP threads and
    returns a different inlier set from run to run on a loaded machine (the floor moved by up to
    5 um between runs of one session); this one is a pure function of the points and the seed."""
    n_pts = len(pts)
    if n_pts < 3:
        return np.zeros(4), np.zeros(0, dtype=int)
    samples = rng.integers(0, n_pts, size=(max(int(iterations), 1), 3))
    a, b, c = pts[samples[:, 0]], pts[samples[:, 1]], pts[samples[:, 2]]
    normals = np.cross(b - a, c - a)
    norm = np.linalg.norm(normals, axis=1)
    ok = norm > 1e-12
    normals, a = normals[ok] / norm[ok, None], a[ok]
    if not len(normals):
        return np.zeros(4), np.zeros(0, dtype=int)
    offsets = -np.einsum("ij,ij->i", normals, a)
    counts = np.zeros(len(normals), dtype=np.int64)
    for start in range(0, n_pts, 8192):  # (iterations x chunk) distances at a time
        chunk = pts[start : start + 8192]
        counts += (np.abs(chunk @ normals.T + offsets) <= threshold_m).sum(axis=0)
    best = int(np.argmax(counts))  # the first of equals: deterministic
    idx = np.flatnonzero(np.abs(pts @ normals[best] + offsets[best]) <= threshold_m)
    n, h = normals[best], offsets[best]
    if len(idx) >= 3:
        n, h = _weighted_plane(pts[idx], np.ones(len(idx)), normals[best])
    return np.array([*n, h]), idx


def _weighted_plane(p: np.ndarray, w: np.ndarray, n_ref: np.ndarray) -> tuple[np.ndarray, float]:
    """Weighted total-least-squares plane (n, h) with n . p + h = 0, n oriented like n_ref."""
    c = (w[:, None] * p).sum(axis=0) / w.sum()
    d = p - c
    cov = (w[:, None] * d).T @ d
    n = np.linalg.eigh(cov)[1][:, 0]
    if n @ n_ref < 0:
        n = -n
    return n, float(-n @ c)


def _plane_covariance(
    p: np.ndarray, w: np.ndarray, res: np.ndarray, basis: np.ndarray
) -> np.ndarray:
    """Statistical covariance of [tilt_1, tilt_2, height] of a weighted plane fit: the weights'
    scale is taken from the residuals (reduced chi^2), so only relative weights matter."""
    J = np.column_stack([p @ basis[0], p @ basis[1], np.ones(len(p))])
    chi2 = float(np.sum(w * res**2)) / max(len(p) - 3, 1)
    return chi2 * np.linalg.inv(J.T @ (w[:, None] * J))


def _block_systematic(
    p: np.ndarray, w: np.ndarray, res: np.ndarray, n: np.ndarray, basis: np.ndarray, blocks: int
) -> tuple[float, float]:
    """Spatial consistency: (tilt variance rad^2, height variance m^2) beyond statistics.

    The inliers are cut into blocks x blocks patches (in-plane quantiles); each patch's own
    plane should agree with the whole fit within its statistical covariance. The excess
    scatter of the patches' offsets from the whole plane (a warped depth map, an uneven floor)
    becomes a height variance; the excess scatter of their tilts, divided by the number of
    patches, a tilt variance. Zero for a flat floor seen with white depth noise.
    """
    if blocks < 2:
        return 0.0, 0.0
    q = np.linspace(0, 1, blocks + 1)[1:-1]
    a, b = p @ basis[0], p @ basis[1]
    cell = np.searchsorted(np.quantile(a, q), a) * blocks + np.searchsorted(np.quantile(b, q), b)
    tilt_excess, off_excess = [], []
    for k in range(blocks * blocks):
        m = cell == k
        if m.sum() < 30:
            continue
        pk, wk, rk = p[m], w[m], res[m]
        nk, hk = _weighted_plane(pk, wk, n)
        cov_k = _plane_covariance(pk, wk, pk @ nk + hk, basis)
        t = np.array([basis[0] @ nk, basis[1] @ nk])
        tilt_excess.append(float(np.mean(t**2 - np.diag(cov_k)[:2])))
        d = float(np.sum(wk * rk) / np.sum(wk))
        chi2 = float(np.sum(wk * (rk - d) ** 2)) / max(len(rk) - 1, 1)
        off_excess.append(d**2 - chi2 / float(np.sum(wk)))
    if len(off_excess) < 3:
        return 0.0, 0.0
    var_tilt = max(float(np.mean(tilt_excess)), 0.0) / len(tilt_excess)
    return var_tilt, max(float(np.mean(off_excess)), 0.0)


CAMERA_UP = np.array([0.0, -1.0, 0.0])  # an upright camera's up: image up, -y


def find_floor_candidate(
    depth_m: np.ndarray,
    confidence: np.ndarray | None,
    intrinsics: PinholeIntrinsics,
    cfg: FloorConfig | None = None,
    exclude_mask: np.ndarray | None = None,
    exclude_box_cam: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
) -> tuple[np.ndarray, float] | str:
    """The floor without a predicted plane: (normal_cam, height_m) or the reason there is none.

    Planes are peeled off by RANSAC (largest first, up to cfg.max_planes); the floor is the
    largest whose normal is within cfg.up_tolerance_deg of the camera's up (-y). Ambiguous (a
    reason) when another up-facing plane, more than max_angle_deg or max_height_diff_m away from
    it, has at least cfg.ambiguity_ratio of its inliers (a table top, a platform)."""
    cfg = cfg if cfg is not None else FloorConfig()
    if depth_m is None:
        return "no depth map"
    pts, _ = floor_points(depth_m, confidence, intrinsics, cfg, exclude_mask, exclude_box_cam)
    return _floor_candidate(pts, cfg)


def _floor_candidate(pts: np.ndarray, cfg: FloorConfig) -> tuple[np.ndarray, float] | str:
    """find_floor_candidate on the candidate points of floor_points."""
    if len(pts) < max(cfg.min_inliers, 3):
        return f"only {len(pts)} valid depth points (need {cfg.min_inliers})"
    rng = np.random.default_rng(int(cfg.seed))
    cos_tol = np.cos(np.radians(cfg.up_tolerance_deg))
    found: list[tuple[np.ndarray, float, int]] = []  # up-facing planes: (n, h, inliers)
    others: list[str] = []
    rest = pts
    for _ in range(max(int(cfg.max_planes), 1)):
        if len(rest) < max(cfg.min_inliers, 3):
            break
        model, idx = ransac_plane(rest, cfg.ransac_threshold_m, int(cfg.ransac_iterations), rng)
        norm = np.linalg.norm(model[:3])
        if len(idx) < cfg.min_inliers or norm < 1e-12:
            break
        n, h = model[:3] / norm, model[3] / norm
        if h < 0:  # towards the camera
            n, h = -n, -h
        angle = float(np.degrees(np.arccos(np.clip(n @ CAMERA_UP, -1.0, 1.0))))
        if n @ CAMERA_UP >= cos_tol:
            same = [i for i, (n2, h2, _) in enumerate(found) if _same_plane(n, h, n2, h2, cfg)]
            if same:  # the noisy far part of a plane already found (outside the threshold)
                n2, h2, c2 = found[same[0]]
                found[same[0]] = (n2, h2, c2 + len(idx))
            else:
                found.append((n, h, len(idx)))
        else:
            others.append(f"{len(idx)} points at {angle:.0f} deg")
        keep = np.ones(len(rest), dtype=bool)
        keep[np.asarray(idx, dtype=int)] = False
        rest = rest[keep]
    if not found:
        seen = f" (planes found: {', '.join(others)})" if others else ""
        return (
            f"no plane within {cfg.up_tolerance_deg:.0f} deg of the camera's up (-y){seen}: the "
            "floor is not in view, or the camera is not upright (ground.floor.up_tolerance_deg)"
        )
    found.sort(key=lambda f: -f[2])
    n, h, count = found[0]
    if len(found) > 1 and found[1][2] >= cfg.ambiguity_ratio * count:
        n2, h2, c2 = found[1]
        return (
            f"ambiguous floor: two up-facing planes of similar size ({count} and {c2} points, "
            f"{1e3 * abs(h - h2):.0f} mm apart in height, "
            f"{np.degrees(np.arccos(np.clip(n @ n2, -1, 1))):.1f} deg apart)"
        )
    return n, float(h)


def _same_plane(n, h, n2, h2, cfg: FloorConfig) -> bool:
    angle = float(np.degrees(np.arccos(np.clip(n @ n2, -1.0, 1.0))))
    return angle <= cfg.max_angle_deg and abs(h - h2) <= cfg.max_height_diff_m


def fit_floor_without_prior(
    depth_m: np.ndarray,
    confidence: np.ndarray | None,
    intrinsics: PinholeIntrinsics,
    cfg: FloorConfig | None = None,
    exclude_mask: np.ndarray | None = None,
    exclude_box_cam: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
) -> FloorFit | str:
    """find_floor_candidate, then the full fit (band, RANSAC, weighted refinement, covariance,
    checks) of fit_floor_or_reason around that candidate, on the same candidate points."""
    cfg = cfg if cfg is not None else FloorConfig()
    if depth_m is None:
        return "no depth map"
    pts, rays = floor_points(depth_m, confidence, intrinsics, cfg, exclude_mask, exclude_box_cam)
    cand = _floor_candidate(pts, cfg)
    if isinstance(cand, str):
        return cand
    return _fit_floor_points(pts, rays, cand, cfg)


def record_floor_result(
    name: str,
    ci: int,
    out: FloorFit | str,
    fits: dict[int, FloorFit],
    skipped: dict[int, str],
    log: logging.Logger,
) -> None:
    """File camera ci's floor fit (or the reason there is none) and log it on `log`."""
    if isinstance(out, FloorFit):
        fits[ci] = out
        log.info("%s: floor found, %d inliers, residual RMS %.1f mm, height %.3f m", name,
                 out.n_inliers, 1e3 * out.residual_rms_m, out.height_m)  # fmt: skip
    else:
        skipped[ci] = out
        log.info("%s: no floor factor: %s", name, out)
