"""Flat arrays of every measurement that enters the graph, with repeat groups.

A *repeat group* is the same physical quantity measured again in another frame: the same corner
of the same tag in the same static camera, or the same depth pixel. Their errors are mostly
shared (see docs/method.md, "Honest covariances"), so the noise model needs the groups.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from extcal_graph.graph.initialise import CameraInit
from extcal_graph.markers import tag_normal, tag_planes, tag_viewing_cos
from extcal_graph.observations import CameraObservations
from extcal_graph.undistort import directional_scale


@dataclass
class CornerMeasurements:
    cam: np.ndarray  # (K,) camera index
    frame: np.ndarray  # (K,) frame position within the camera's observations
    tag_id: np.ndarray  # (K,)
    corner: np.ndarray  # (K,) 0..3 = TL TR BR BL
    uv_px: np.ndarray  # (K, 2)
    point_m: np.ndarray  # (K, 3) the corner in the marker map (object/world) frame
    group: np.ndarray  # (K,) repeat group id
    sigma_px: np.ndarray  # (K,) graph sigma across the foreshortening (set by the noise model)
    scale: np.ndarray  # (K,) known error scale across the foreshortening: cos(view angle)^-p
    along_px: np.ndarray  # (K, 2) unit image direction in which the tag is foreshortened
    scale_along: np.ndarray  # (K,) known error scale along that direction: cos^-p_along
    sigma_along_px: np.ndarray  # (K,) graph sigma along it (set by the noise model)
    refined: np.ndarray  # (K,) bool: the edge fit refined this corner (else SUBPIX fallback)
    # (K, 2, 2) d(ideal px) / d(raw px) of each corner (FrameObservation.undistort_jacobian,
    # identity for rectified images): the lens' part of `scale` / `scale_along`, and of the
    # edge rows' scale (graph/edges.py)
    undistort_jacobian: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.cam.shape[0])

    def unit_residuals(self, residuals_px: np.ndarray) -> np.ndarray:
        """(K, 2) residuals in units of each corner's error scale: [along, across] the
        foreshortening direction, divided by scale_along and scale."""
        d = self.along_px
        along = np.sum(residuals_px * d, axis=1)
        across = residuals_px[:, 1] * d[:, 0] - residuals_px[:, 0] * d[:, 1]
        return np.column_stack([along / self.scale_along, across / self.scale])

    def covariance_px2(self, k: int) -> np.ndarray:
        """2x2 pixel covariance of measurement k from its sigmas along / across."""
        d = self.along_px[k]
        axes = np.array([[d[0], -d[1]], [d[1], d[0]]])  # columns: along, across
        return axes @ np.diag([self.sigma_along_px[k] ** 2, self.sigma_px[k] ** 2]) @ axes.T


def foreshortening_direction(
    K: np.ndarray, cam_from_world: np.ndarray, point_m: np.ndarray, normal: np.ndarray
) -> np.ndarray:
    """Unit image direction in which a tag at point_m with outward normal is compressed by
    perspective: the image of a small step along the normal (x right, y down)."""
    R, t = cam_from_world[:3, :3], cam_from_world[:3, 3]
    p0 = R @ point_m + t
    p1 = R @ (point_m + 1e-3 * normal) + t
    u0 = (K @ p0)[:2] / p0[2]
    u1 = (K @ p1)[:2] / p1[2]
    d = u1 - u0
    n = np.linalg.norm(d)
    return d / n if n > 1e-12 else np.array([1.0, 0.0])


@dataclass
class DepthMeasurements:
    cam: np.ndarray  # (P,)
    frame: np.ndarray  # (P,)
    tag_id: np.ndarray  # (P,)
    uv_px: np.ndarray  # (P, 2)
    depth_m: np.ndarray  # (P,)
    confidence: np.ndarray  # (P,)
    plane_normal: np.ndarray  # (P, 3) tag plane n.X + d = 0 in the world frame
    plane_offset: np.ndarray  # (P,)
    group: np.ndarray  # (P,)
    base_sigma_m: np.ndarray  # (P,) model sigma from depth and confidence (before scaling)
    sigma_m: np.ndarray  # (P,) per-measurement sigma used in the graph (set by noise model)

    def __len__(self) -> int:
        return int(self.cam.shape[0])


def group_ids(*keys: np.ndarray) -> np.ndarray:
    if len(keys[0]) == 0:
        return np.zeros(0, int)
    combined = np.zeros(len(keys[0]), dtype=np.int64)
    for k in keys:
        k = np.asarray(k, dtype=np.int64)
        k = k - k.min()
        combined = combined * (int(k.max()) + 1) + k
    _, inv = np.unique(combined, return_inverse=True)
    return inv.reshape(-1)


def collect_corners(
    cams: list[CameraObservations],
    inits: list[CameraInit],
    corners_by_id: dict[int, np.ndarray],
    min_cos: float = 0.2,
    unrefined_scale: float = 10.0,
    exponent: float = 1.0,
    exponent_along: float | None = None,
) -> CornerMeasurements:
    """Every kept corner of every frame. A tag seen obliquely is compressed in the image along
    one direction (`foreshortening_direction`); the edges running along it get shorter, so the
    corner error across it grows, with the scale a_k = max(cos, min_cos)^-exponent, while the
    error along it hardly changes (scale max(cos, min_cos)^-exponent_along; default: the same
    as across, an isotropic model). A corner the edge fit could not refine (the detector's
    SUBPIX fallback, ~10x the error on blurred corners: docs/detection.md) carries
    unrefined_scale times both. A corner of a distorted image (FrameObservation
    .undistort_jacobian J) has both scales multiplied by |J^T n| for n across / along: the
    detector's error in the raw image, stretched by the undistortion into the ideal one."""
    exponent_along = exponent if exponent_along is None else exponent_along
    cam_l, frame_l, tag_l, corner_l, uv_l, pt_l, sc_l = [], [], [], [], [], [], []
    dir_l, sa_l, ref_l, jac_l = [], [], [], []
    any_lens = False
    normal_of = {t: tag_normal(c) for t, c in corners_by_id.items()}
    for ci, (cam, init) in enumerate(zip(cams, inits, strict=True)):
        if not init.ok:
            continue
        cos_of = {
            t: tag_viewing_cos(c, init.world_from_cam[:3, 3]) for t, c in corners_by_id.items()
        }
        cam_from_world = np.linalg.inv(init.world_from_cam)
        K = cam.intrinsics.K
        dir_of: dict[tuple[int, int], np.ndarray] = {}
        for fi, (f, m, keep) in enumerate(
            zip(cam.frames, init.tag_inliers, init.corner_keep, strict=True)
        ):
            for i in np.flatnonzero(m):
                tid = int(f.ids[i])
                a = max(cos_of[tid], min_cos) ** -exponent
                a_along = max(cos_of[tid], min_cos) ** -exponent_along
                refined = f.corner_refined[i] if f.corner_refined is not None else None
                for c in np.flatnonzero(keep[i]):
                    if (tid, int(c)) not in dir_of:
                        dir_of[(tid, int(c))] = foreshortening_direction(
                            K, cam_from_world, corners_by_id[tid][c], normal_of[tid]
                        )
                    unrefined = not (refined is None or refined[c])
                    d = dir_of[(tid, int(c))]
                    lens_along = lens_across = 1.0
                    jac = np.eye(2)
                    if f.undistort_jacobian is not None:
                        jac = np.asarray(f.undistort_jacobian[i, c], float)
                        any_lens = True
                        lens_along = float(directional_scale(jac, d))
                        lens_across = float(directional_scale(jac, np.array([-d[1], d[0]])))
                    jac_l.append(jac)
                    dir_l.append(d)
                    ref_l.append(not unrefined)
                    a_al = a_along * lens_along
                    sa_l.append(a_al * unrefined_scale if unrefined else a_al)
                    cam_l.append(ci)
                    frame_l.append(fi)
                    tag_l.append(tid)
                    corner_l.append(int(c))
                    uv_l.append(f.corners_px[i, c])
                    pt_l.append(corners_by_id[tid][c])
                    a_ac = a * lens_across
                    sc_l.append(a_ac * unrefined_scale if unrefined else a_ac)
    k = len(cam_l)
    cam_a = np.asarray(cam_l, int)
    tag_a = np.asarray(tag_l, int)
    corner_a = np.asarray(corner_l, int)
    return CornerMeasurements(
        cam=cam_a,
        frame=np.asarray(frame_l, int),
        tag_id=tag_a,
        corner=corner_a,
        uv_px=np.asarray(uv_l, float).reshape(k, 2),
        point_m=np.asarray(pt_l, float).reshape(k, 3),
        group=group_ids(cam_a, tag_a, corner_a),
        sigma_px=np.ones(k),
        scale=np.asarray(sc_l, float),
        along_px=np.asarray(dir_l, float).reshape(k, 2),
        scale_along=np.asarray(sa_l, float),
        sigma_along_px=np.ones(k),
        refined=np.asarray(ref_l, bool).reshape(k),
        undistort_jacobian=np.asarray(jac_l, float).reshape(k, 2, 2) if any_lens else None,
    )


def collect_depth(
    cams: list[CameraObservations],
    inits: list[CameraInit],
    corners_by_id: dict[int, np.ndarray],
    sigma_k_per_m: float,
    confidence_scale: float,
) -> DepthMeasurements:
    """Depth samples on inlier tags. Model sigma = k * z^2 * (1 + confidence / scale)."""
    planes = tag_planes(corners_by_id)
    parts: dict[str, list] = {k: [] for k in ("cam", "frame", "tag", "uv", "z", "conf")}
    for ci, (cam, init) in enumerate(zip(cams, inits, strict=True)):
        if not init.ok:
            continue
        for fi, (f, m) in enumerate(zip(cam.frames, init.tag_inliers, strict=True)):
            if len(f.depth) == 0:
                continue
            # samples on the detections that agree with the map; a sample without a detection
            # index is kept only if its id appears once in the frame (no ambiguity)
            di = f.depth.det_index
            inlier_det = np.flatnonzero(m)
            sel = np.isin(di, inlier_det)
            uniq, counts = np.unique(f.ids, return_counts=True)
            sel |= (di < 0) & np.isin(f.depth.tag_ids, np.intersect1d(f.ids[m], uniq[counts == 1]))
            if not sel.any():
                continue
            d = f.depth.select(sel)
            parts["cam"].append(np.full(len(d), ci))
            parts["frame"].append(np.full(len(d), fi))
            parts["tag"].append(d.tag_ids)
            parts["uv"].append(d.uv_px)
            parts["z"].append(d.depth_m)
            parts["conf"].append(d.confidence)
    if not parts["cam"]:
        z0 = np.zeros(0)
        return DepthMeasurements(
            z0.astype(int),
            z0.astype(int),
            z0.astype(int),
            np.zeros((0, 2)),
            z0,
            z0,
            np.zeros((0, 3)),
            z0,
            z0.astype(int),
            z0,
            z0,
        )
    cam_a = np.concatenate(parts["cam"]).astype(int)
    tag_a = np.concatenate(parts["tag"]).astype(int)
    uv = np.concatenate(parts["uv"]).astype(float)
    z = np.concatenate(parts["z"]).astype(float)
    conf = np.concatenate(parts["conf"]).astype(float)
    plane_ids = np.array(sorted(planes))
    all_n = np.stack([planes[int(t)][0] for t in plane_ids])
    all_d = np.array([planes[int(t)][1] for t in plane_ids])
    pos = np.searchsorted(plane_ids, tag_a)
    normals, offsets = all_n[pos], all_d[pos]
    base = sigma_k_per_m * z**2 * (1.0 + conf / confidence_scale)
    group = group_ids(cam_a, tag_a, np.rint(uv[:, 0]).astype(int), np.rint(uv[:, 1]).astype(int))
    return DepthMeasurements(
        cam=cam_a,
        frame=np.concatenate(parts["frame"]).astype(int),
        tag_id=tag_a,
        uv_px=uv,
        depth_m=z,
        confidence=conf,
        plane_normal=normals,
        plane_offset=offsets,
        group=group,
        base_sigma_m=base,
        sigma_m=base.copy(),
    )
