"""The two-fold ambiguity of a planar target, checked directly: what the covariance cannot see.

A camera whose map corners all lie on one plane (one tag, or several tags of one face) has two
poses that fit its corners almost equally well (IPPE's two solutions: the plane tilted one way
or mirrored the other way about the line of sight). The marginal covariance is local to the
solved pose and says nothing about the other one. Here both are fitted to the camera's corners
(median over frames: a static camera's repeated frames share their errors) and the flipped one
is scored against every piece of evidence the camera has:

- corners: the flipped pose's extra reprojection cost, in units of the camera's corner sigma;
- depth: the depth samples on the tags predicted by each pose (the flip tilts the tag plane);
- floor: the camera's fitted floor plane (tilt and height) under each pose.

The gates (gates.py) judge the evidence: resolved when one of them costs the flip at least
`gates.flip_min_chi2` (squared sigmas), and the corners only when the flip is also
`gates.flip_min_rmse_px` off. Static object only (the marker map is the world).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import cv2
import gtsam
import numpy as np

from extcal_graph.floor import FloorFit
from extcal_graph.geometry import invert_pose, make_pose, pinhole_pixels, transform_points
from extcal_graph.graph.ground_factor import FloorPlane, floor_residual
from extcal_graph.graph.marginals import world_axis_sigmas
from extcal_graph.markers import MarkerMap, tag_normal
from extcal_graph.observations import CameraObservations

CORNERS, DEPTH, FLOOR, PLANES, NONE = "corners", "depth", "floor", "planes", ""


@dataclass(frozen=True)
class AmbiguityConfig:
    plane_tolerance_m: float = 0.01  # tags within this of one plane are "one plane"
    tag_inlier_px: float = 3.0  # a tag belongs to the camera's evidence within this at the pose


@dataclass(frozen=True)
class PoseAmbiguity:
    """The evidence on one camera's planar two-fold ambiguity (the gates judge it)."""

    planar: bool  # every corner the camera saw lies on one plane
    n_planes: int  # distinct tag planes seen
    decided_by: str = NONE  # planes (no planar flip possible), else "" (the gates weigh it)
    delta_chi2: dict[str, float] = field(default_factory=dict)  # flip's extra cost, sigma^2
    flip_rot_deg: float | None = None  # the flipped pose's distance from the solved one
    flip_trans_mm: float | None = None
    flip_rmse_px: float | None = None  # the flipped pose's corner RMS error
    # one plane: the pose from the corners alone (world axes), what the gates judge it by (the
    # depth's tilt of a single plane is not trusted: its errors are spatially correlated)
    corners_sigma_rot_deg: np.ndarray | None = None
    corners_sigma_trans_mm: np.ndarray | None = None
    planar_split_deg: float | None = None  # IPPE's two solutions apart (~2x the view angle)


def _median_tracks(
    cam: CameraObservations, world_from_cam: np.ndarray, corners_by_id: dict, inlier_px: float
) -> tuple[np.ndarray, np.ndarray, list[int]]:
    """(N, 3) map corners, (N, 2) their median image corners over frames and the tag ids, of
    the map tags that agree with the solved pose."""
    K = cam.intrinsics.K
    cam_from_world = invert_pose(world_from_cam)
    by_tag: dict[int, list[np.ndarray]] = {}
    for f in cam.frames:
        for tid, c in zip(f.ids, f.corners_px, strict=True):
            obj = corners_by_id.get(int(tid))
            if obj is None:
                continue
            pc = transform_points(cam_from_world, obj)
            if not np.all(pc[:, 2] > 1e-6):
                continue
            if np.median(np.linalg.norm(pinhole_pixels(K, pc) - c, axis=1)) < inlier_px:
                by_tag.setdefault(int(tid), []).append(c)
    ids = sorted(by_tag)
    if not ids:
        return np.zeros((0, 3)), np.zeros((0, 2)), []
    obj = np.concatenate([corners_by_id[t] for t in ids])
    img = np.concatenate([np.median(np.stack(by_tag[t]), axis=0) for t in ids])
    return obj, img, ids


def _n_planes(corners_by_id: dict, ids: list[int], tol_m: float) -> int:
    planes: list[tuple[np.ndarray, float]] = []
    for t in ids:
        c = corners_by_id[t]
        n = tag_normal(c)
        d = float(n @ c.mean(axis=0))
        if not any(abs(float(n @ p[0]) - 1.0) < 1e-3 and abs(d - p[1]) < tol_m for p in planes):
            planes.append((n, d))
    return len(planes)


def _flipped_pair(
    obj: np.ndarray, img: np.ndarray, K: np.ndarray
) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Both planar (IPPE) solutions (cam_from_world) as solved, and each refined by LM on every
    corner (a start that has no minimum of its own converges back to the other)."""
    centre = obj.mean(axis=0)
    local = np.ascontiguousarray(obj - centre).reshape(-1, 1, 3)
    pix = np.ascontiguousarray(img, dtype=np.float64).reshape(-1, 1, 2)
    try:
        _, rvecs, tvecs, _ = cv2.solvePnPGeneric(local, pix, K, None, flags=cv2.SOLVEPNP_IPPE)
    except cv2.error:
        return [], []
    raw, refined = [], []
    shift = make_pose(np.eye(3), -centre)
    for r, t in zip(rvecs, tvecs, strict=True):
        if not (np.all(np.isfinite(r)) and np.all(np.isfinite(t))):
            continue
        raw.append(make_pose(cv2.Rodrigues(r)[0], t.reshape(3)) @ shift)
        r, t = cv2.solvePnPRefineLM(local, pix, K, None, r.copy(), t.copy())
        refined.append(make_pose(cv2.Rodrigues(r)[0], t.reshape(3)) @ shift)
    return raw, refined


def _corner_only_sigmas(
    K: np.ndarray, world_from_cam: np.ndarray, obj: np.ndarray, sigma_px: float
) -> tuple[np.ndarray, np.ndarray]:
    """(sigma_rot_deg, sigma_trans_mm) about / along world axes of the pose fitted to these
    corners alone (each coordinate sigma_px), by the numerical Jacobian of the projection
    under GTSAM's body-frame retraction world_from_cam * Exp([w, v])."""

    def project(delta: np.ndarray) -> np.ndarray:
        T = world_from_cam @ gtsam.Pose3.Expmap(delta).matrix()
        return _project(K, invert_pose(T), obj).reshape(-1)

    h = 1e-6
    J = np.column_stack([(project(h * e) - project(-h * e)) / (2 * h) for e in np.eye(6)])
    info = J.T @ J / max(sigma_px, 1e-6) ** 2
    cov = np.linalg.pinv(info) if np.linalg.cond(info) < 1e14 else np.full((6, 6), np.inf)
    if not np.all(np.isfinite(cov)):
        return np.full(3, np.inf), np.full(3, np.inf)
    return world_axis_sigmas(world_from_cam, cov)


def _project(K: np.ndarray, cam_from_world: np.ndarray, obj: np.ndarray) -> np.ndarray:
    return pinhole_pixels(K, transform_points(cam_from_world, obj))


def _depth_cost(
    cam: CameraObservations,
    cam_from_world: np.ndarray,
    corners_by_id: dict,
    ids: list[int],
    depth_scale: float,
    depth_sigma: Callable[[np.ndarray, np.ndarray], np.ndarray],
) -> float | None:
    """Chi-square of the depth samples on the camera's tags under a pose (median over frames
    per pixel: a static camera's depth errors repeat); None without usable samples."""
    Kinv = np.linalg.inv(cam.intrinsics.K)
    R, t = cam_from_world[:3, :3], cam_from_world[:3, 3]
    samples: dict[tuple[int, int, int], list[tuple[float, float]]] = {}
    for f in cam.frames:
        d = f.depth
        for tid, uv, z, conf in zip(d.tag_ids, d.uv_px, d.depth_m, d.confidence, strict=True):
            if int(tid) in ids and np.isfinite(z) and z > 0:
                key = (int(tid), int(round(uv[0])), int(round(uv[1])))
                samples.setdefault(key, []).append((float(z), float(conf)))
    if len(samples) < 3:
        return None
    cost = 0.0
    for (tid, u, v), zs in samples.items():
        c = corners_by_id[tid]
        n_w = tag_normal(c)
        n_c = R @ n_w  # the tag plane in the camera: n_c . X = n_c . p_c
        p_c = R @ c.mean(axis=0) + t
        ray = Kinv @ np.array([u, v, 1.0])
        denom = float(n_c @ ray)
        if abs(denom) < 1e-9:
            continue
        z_pred = float(n_c @ p_c) / denom
        z, conf = np.median(np.array(zs), axis=0)
        if z_pred <= 0:
            cost += 1e6
            continue
        sigma = float(depth_sigma(np.array([z_pred]), np.array([conf]))[0])
        cost += ((z / depth_scale - z_pred) / max(sigma, 1e-9)) ** 2
    return cost


def pose_ambiguity(
    cam: CameraObservations,
    world_from_cam: np.ndarray,
    corners_by_id: dict[int, np.ndarray],
    corner_sigma_px: float,
    cfg: AmbiguityConfig | None = None,
    depth_scale: float = 1.0,
    depth_sigma: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None,
    floor_chi2: Callable[[np.ndarray], float] | None = None,
) -> PoseAmbiguity | None:
    """The planar ambiguity of a solved camera (static object: world = marker map frame).
    depth_sigma(z_m, confidence) -> sigma_m of a depth sample (None: depth not used);
    floor_chi2(world_from_cam) -> the camera's floor-fit chi-square (None: no floor fit).
    None when the camera has no tag that agrees with its pose."""
    cfg = cfg if cfg is not None else AmbiguityConfig()
    obj, img, ids = _median_tracks(cam, world_from_cam, corners_by_id, cfg.tag_inlier_px)
    if not ids:
        return None
    n_planes = _n_planes(corners_by_id, ids, cfg.plane_tolerance_m)
    if n_planes > 1:
        return PoseAmbiguity(False, n_planes, PLANES)
    K = cam.intrinsics.K
    raw, pair = _flipped_pair(obj, img, K)
    solved = invert_pose(world_from_cam)

    def corner_cost(cam_from_world: np.ndarray) -> float:
        uv = _project(K, cam_from_world, obj)
        return float(np.sum((uv - img) ** 2)) / max(corner_sigma_px, 1e-6) ** 2

    def distance(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
        wa, wb = invert_pose(a), invert_pose(b)
        dr = wa[:3, :3].T @ wb[:3, :3]
        ang = float(np.degrees(np.arccos(np.clip((np.trace(dr) - 1) / 2, -1, 1))))
        return ang, float(np.linalg.norm(wa[:3, 3] - wb[:3, 3]) * 1e3)

    sr, st = _corner_only_sigmas(K, world_from_cam, obj, corner_sigma_px)
    split = distance(raw[0], raw[1])[0] if len(raw) == 2 else 0.0
    if len(pair) < 2:
        return PoseAmbiguity(True, 1, NONE, {}, 0.0, 0.0, None, sr, st, split)
    # the flipped pose: the refined planar solution furthest from the solved pose (~0 deg when
    # the flipped start converges back: no second minimum)
    flip = max(pair, key=lambda p: distance(p, solved)[0])
    rot, trans = distance(flip, solved)
    if rot < 0.5:
        return PoseAmbiguity(True, 1, NONE, {}, rot, trans, None, sr, st, split)
    delta: dict[str, float] = {CORNERS: corner_cost(flip) - corner_cost(solved)}
    if depth_sigma is not None:
        a = _depth_cost(cam, flip, corners_by_id, ids, depth_scale, depth_sigma)
        b = _depth_cost(cam, solved, corners_by_id, ids, depth_scale, depth_sigma)
        if a is not None and b is not None:
            delta[DEPTH] = float(a - b)
    if floor_chi2 is not None:
        delta[FLOOR] = float(floor_chi2(invert_pose(flip)) - floor_chi2(world_from_cam))
    flip_rmse = float(np.sqrt(np.mean(np.sum((_project(K, flip, obj) - img) ** 2, axis=1))))
    return PoseAmbiguity(True, 1, NONE, delta, rot, trans, flip_rmse, sr, st, split)


def attach_ambiguities(
    cameras: Sequence[Any],
    observations: Sequence[CameraObservations],
    marker_map: MarkerMap,
    noise: dict,
    depth_model: tuple[float, float] | None,
    floor_fits: Mapping[int, FloorFit] | None = None,
    floor_plane: FloorPlane | None = None,
) -> None:
    """Set `ambiguity` of every solved camera (graph.calibrate.CameraResult, which imports this
    module: in place; static object, map frame). noise: the
    result's noise block (each camera's corner and depth levels); depth_model: (k_per_m,
    confidence_scale) of the depth sigma k z^2 (1 + conf / scale), None when depth is off."""
    corners_by_id = marker_map.corners_by_id()
    sig_e = float(noise.get("corner_sigma_temporal_px", 0.0))
    sig_e_d = float(noise.get("depth_sigma_temporal_model_units", 0.0))
    levels = noise.get("corner_sigma_systematic_px") or {}
    # one plane's residuals cannot show its own corner level (8 coordinates, 6 parameters per
    # tag): never below the rig's median camera level
    pooled = float(np.median([np.hypot(v, sig_e) for v in levels.values()])) if levels else 0.0
    for ci, (cam, obs) in enumerate(zip(cameras, observations, strict=True)):
        if cam.world_from_cam is None:
            continue
        sig_b = levels.get(cam.name)
        if sig_b is None:
            continue
        depth_sigma = None
        if depth_model is not None and cam.n_depth_samples:
            k, c = depth_model
            lev = float((noise.get("depth_sigma_systematic_model_units") or {}).get(cam.name, 1.0))
            lev = float(np.hypot(lev, sig_e_d))

            def depth_sigma(z, conf, k=k, c=c, lev=lev):
                return lev * k * z**2 * (1.0 + conf / c)

        floor_chi2 = None
        fit = (floor_fits or {}).get(ci)
        if fit is not None and floor_plane is not None:
            s = cam.depth_scale if cam.depth_scale is not None else 1.0
            info = np.linalg.inv(np.asarray(fit.covariance))

            def floor_chi2(world_from_cam, fit=fit, s=s, info=info):
                r, _, _ = floor_residual(gtsam.Pose3(world_from_cam), s, fit, floor_plane)
                return float(r @ info @ r)

        cam.ambiguity = pose_ambiguity(
            obs,
            cam.world_from_cam,
            corners_by_id,
            max(float(np.hypot(sig_b, sig_e)), pooled),
            depth_scale=cam.depth_scale if cam.depth_scale is not None else 1.0,
            depth_sigma=depth_sigma,
            floor_chi2=floor_chi2,
        )
