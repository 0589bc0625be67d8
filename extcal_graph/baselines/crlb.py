"""Cramer-Rao lower bound of a camera pose, and NEES of an estimate with its covariance.

Measurement model (the one docs/method.md states and the simulator has): a measurement k of a
repeat group g (the same corner of the same tag, or the same depth pixel, seen in N_g frames of
a static camera) is  x_k = h_g(theta) + b_g + e_k,  b_g shared by the group (sigma_b), e_k fresh
per frame (sigma_e), all independent Gaussians. The group mean is a sufficient statistic, so
the Fisher information of the whole recording is

    F = sum_g J_g^T J_g / (sigma_b^2 + sigma_e^2 / N_g)   (+ the depth-scale prior)

which does NOT grow like N: N static frames are worth little more than one when sigma_b
dominates. Corners: per image axis, sigma_b / sigma_e in px. Depth: sigma = k z^2 with static
and temporal k (the simulator's `depth_noise_static_k` / `depth_noise_temporal_k`).

Parameters theta = (xi, s): xi the GTSAM Pose3 tangent [rx ry rz tx ty tz] of world_from_cam
(T' = T Exp(xi), body frame, so the bound and the graph's marginals share one chart) and s the
depth scale (measured Z = s Z), a nuisance parameter with the graph's prior 1 +- 1 %.
The CRLB is the pose block of F^-1 (s marginalised).
"""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np

from extcal_graph.geometry import invert_pose, pixels_and_pose_jacobians, project_points
from extcal_graph.graph.marginals import world_axis_sigmas
from extcal_graph.markers import MarkerMap, tag_planes
from extcal_graph.observations import CameraObservations


@dataclass(frozen=True)
class MeasurementModel:
    corner_systematic_px: float
    corner_temporal_px: float
    depth_static_k_per_m: float
    depth_temporal_k_per_m: float
    depth_scale_prior_sigma: float | None = 0.01  # None: the scale is known (not estimated)
    use_depth: bool = True
    # Fisher information (1/px^2, per axis) of one corner group's mean under a non-Gaussian law
    # (student_t_location_information); None: the Gaussian 1 / (sigma_b^2 + sigma_e^2 / N_g)
    corner_group_information: float | None = None
    # corner errors as edge lines (graph/edges.py): the information (1/px^2) of one edge
    # offset / angle group mean at the reference edge length; None: independent corners
    edge_offset_information: float | None = None
    edge_angle_information: float | None = None
    edge_length_exponent: float = 0.5


@dataclass
class CameraDesign:
    """What one camera measured of the map, at the true pose: which corners in how many frames,
    which depth pixels (on which tag plane) in how many frames."""

    name: str
    world_from_cam: np.ndarray
    K: np.ndarray
    depth_scale: float
    corner_points_m: np.ndarray  # (G, 3) world
    corner_counts: np.ndarray  # (G,)
    corner_keys: np.ndarray  # (G, 2) tag id, corner index (0..3 = TL TR BR BL)
    depth_uv_px: np.ndarray  # (D, 2)
    depth_plane_normal: np.ndarray  # (D, 3)
    depth_plane_offset: np.ndarray  # (D,)
    depth_counts: np.ndarray  # (D,)
    tag_ids: np.ndarray | None = None  # (T,) the tags with a corner in the design
    tag_corners_m: np.ndarray | None = None  # (T, 4, 3) their map corners (world)

    def without_corners(self, keys: set[tuple[int, int]]) -> CameraDesign:
        """The design with the given (tag, corner) groups left out (outlier corners)."""
        keep = np.array([(int(t), int(c)) not in keys for t, c in self.corner_keys], dtype=bool)
        return CameraDesign(
            **{
                **self.__dict__,
                "corner_points_m": self.corner_points_m[keep],
                "corner_counts": self.corner_counts[keep],
                "corner_keys": self.corner_keys[keep],
            }
        )

    def to_arrays(self) -> dict[str, np.ndarray]:
        return {k: np.asarray(v) for k, v in self.__dict__.items() if k != "name" and v is not None}

    @staticmethod
    def from_arrays(name: str, a: dict[str, np.ndarray]) -> CameraDesign:
        return CameraDesign(
            name=name,
            **{
                k: np.asarray(a[k])
                for k in (
                    "world_from_cam",
                    "K",
                    "depth_scale",
                    "corner_points_m",
                    "corner_counts",
                    "corner_keys",
                    "depth_uv_px",
                    "depth_plane_normal",
                    "depth_plane_offset",
                    "depth_counts",
                )
            },
            **{k: np.asarray(a[k]) for k in ("tag_ids", "tag_corners_m") if k in a},
        )


@dataclass
class PoseBound:
    covariance: np.ndarray  # (6, 6) body frame [rx ry rz tx ty tz] (rad, m), s marginalised
    fisher: np.ndarray  # (6 or 7, 6 or 7)
    sigma_rot_deg: np.ndarray  # (3,) world axes
    sigma_trans_mm: np.ndarray  # (3,) world axes

    @property
    def trans_mse_mm2(self) -> float:
        """Bound on E|t_est - t_true|^2 (trace is frame-invariant)."""
        return float(np.trace(self.covariance[3:, 3:]) * 1e6)

    @property
    def rot_mse_deg2(self) -> float:
        return float(np.trace(self.covariance[:3, :3]) * np.degrees(1.0) ** 2)


def _truthful(det_px: np.ndarray, true_px: np.ndarray | None, gate_px: float) -> np.ndarray:
    if true_px is None:
        return np.zeros(4, bool)
    return np.linalg.norm(det_px - true_px, axis=1) < gate_px


def true_corners_px(
    marker_map: MarkerMap, world_from_cam: np.ndarray, K: np.ndarray
) -> dict[int, np.ndarray]:
    cfw = invert_pose(world_from_cam)
    return {t: project_points(K, cfw, c) for t, c in marker_map.corners_by_id().items()}


def camera_design(
    cam: CameraObservations,
    world_from_cam: np.ndarray,
    marker_map: MarkerMap,
    depth_scale: float = 1.0,
    depth_sigma_k_per_m: float = 0.001,
    corner_gate_px: float = 1.0,
    depth_gate_sigmas: float = 5.0,
) -> CameraDesign:
    """The design of one camera's observations at its true pose.

    A corner counts if it lies within `corner_gate_px` of the true projection of its map corner
    (a spare print with the same id, or an outlier, does not); a depth sample if it lies on such
    a detection and within `depth_gate_sigmas` (sigma = depth_sigma_k_per_m z^2) of the true Z:
    the bound is for the inlier model.
    """
    K = cam.intrinsics.K
    cbi = marker_map.corners_by_id()
    truth = true_corners_px(marker_map, world_from_cam, K)
    planes = tag_planes(cbi)
    Kinv = np.linalg.inv(K)
    R, t = world_from_cam[:3, :3], world_from_cam[:3, 3]
    corner_n: dict[tuple[int, int], int] = {}
    depth_n: dict[tuple[int, int, int], int] = {}
    for f in cam.frames:
        good_det = np.zeros(len(f.ids), bool)
        for i, tid in enumerate(f.ids):
            ok = _truthful(f.corners_px[i], truth.get(int(tid)), corner_gate_px)
            good_det[i] = ok.all()
            for c in np.flatnonzero(ok):
                corner_n[(int(tid), int(c))] = corner_n.get((int(tid), int(c)), 0) + 1
        d = f.depth
        if not len(d):
            continue
        di = d.det_index
        on_good = np.zeros(len(di), bool)
        known = (di >= 0) & (di < len(good_det))
        on_good[known] = good_det[di[known]]
        sel = np.isin(d.tag_ids, list(planes)) & np.isfinite(d.depth_m) & on_good
        for k in np.flatnonzero(sel):
            tid = int(d.tag_ids[k])
            n, off = planes[tid]
            ray = Kinv @ np.array([d.uv_px[k, 0], d.uv_px[k, 1], 1.0])
            z_true = -(n @ t + off) / ((R.T @ n) @ ray)
            if abs(d.depth_m[k] - depth_scale * z_true) > depth_gate_sigmas * (
                depth_sigma_k_per_m * z_true**2
            ):
                continue
            key = (tid, int(round(d.uv_px[k, 0])), int(round(d.uv_px[k, 1])))
            depth_n[key] = depth_n.get(key, 0) + 1
    ck = sorted(corner_n)
    dk = sorted(depth_n)
    tags = sorted({t for t, _ in ck})
    return CameraDesign(
        name=cam.name,
        world_from_cam=np.asarray(world_from_cam, dtype=float),
        K=K,
        depth_scale=float(depth_scale),
        corner_points_m=np.array([cbi[t][c] for t, c in ck]).reshape(-1, 3),
        corner_counts=np.array([corner_n[k] for k in ck], dtype=int),
        corner_keys=np.array(ck, dtype=int).reshape(-1, 2),
        depth_uv_px=np.array([(u, v) for _, u, v in dk], dtype=float).reshape(-1, 2),
        depth_plane_normal=np.array([planes[t][0] for t, _, _ in dk]).reshape(-1, 3),
        depth_plane_offset=np.array([planes[t][1] for t, _, _ in dk], dtype=float),
        depth_counts=np.array([depth_n[k] for k in dk], dtype=int),
        tag_ids=np.array(tags, dtype=int),
        tag_corners_m=np.array([cbi[t] for t in tags]).reshape(-1, 4, 3),
    )


def corner_jacobians(world_from_cam: np.ndarray, K: np.ndarray, points_m: np.ndarray) -> np.ndarray:
    """(G, 2, 6) d pixel / d xi for world points, xi the body-frame tangent of world_from_cam."""
    return pixels_and_pose_jacobians(world_from_cam, K, points_m)[1]


def depth_jacobians(
    world_from_cam: np.ndarray,
    K: np.ndarray,
    uv_px: np.ndarray,
    normal: np.ndarray,
    offset: np.ndarray,
    scale: float,
) -> tuple[np.ndarray, np.ndarray]:
    """(measured Z model s * z_pred (D,), d/d(xi, s) (D, 7)) for depth pixels on tag planes."""
    R, t = world_from_cam[:3, :3], world_from_cam[:3, 3]
    rays = np.column_stack([uv_px, np.ones(len(uv_px))]) @ np.linalg.inv(K).T
    a = normal @ t + offset
    n_c = normal @ R  # R^T n
    b = np.einsum("ij,ij->i", n_c, rays)
    z = -a / b
    J = np.zeros((len(z), 7))
    J[:, :3] = scale * (-a / b**2)[:, None] * np.cross(n_c, rays)
    J[:, 3:6] = scale * (-n_c / b[:, None])
    J[:, 6] = z
    return scale * z, J


def edge_rows_information(design: CameraDesign, model: MeasurementModel) -> np.ndarray:
    """(6, 6) information of the corners under the edge-line law (graph/edges.py): per tag
    edge with both corners in the design an offset and an angle row, with one an END row
    (variance of the offset + that of the angle); rows independent, each weighted by its
    group information / scale^2, scale = (L / 100 px)^-exponent with L the true edge length."""
    from extcal_graph.geometry import edge_scale, tag_edges

    F = np.zeros((6, 6))
    if design.tag_ids is None or not len(design.corner_counts):
        return F
    present = {(int(t), int(c)) for t, c in design.corner_keys}
    i_off, i_ang = model.edge_offset_information, model.edge_angle_information
    for tid, q in zip(design.tag_ids, design.tag_corners_m, strict=True):
        J = corner_jacobians(design.world_from_cam, design.K, q)  # (4, 2, 6)
        normals, lengths = tag_edges(
            project_points(design.K, invert_pose(design.world_from_cam), q)
        )
        s2 = edge_scale(lengths, model.edge_length_exponent) ** 2
        for e, (a, b) in enumerate(((0, 1), (1, 2), (2, 3), (3, 0))):
            ja, jb = normals[e] @ J[a], normals[e] @ J[b]
            has_a, has_b = (int(tid), a) in present, (int(tid), b) in present
            if has_a and has_b:
                for row, info in ((0.5 * (ja + jb), i_off), (0.5 * (jb - ja), i_ang)):
                    F += np.outer(row, row) * info / s2[e]
            elif has_a or has_b:
                row = ja if has_a else jb
                F += np.outer(row, row) / ((1.0 / i_off + 1.0 / i_ang) * s2[e])
    return F


def fisher_information(design: CameraDesign, model: MeasurementModel) -> np.ndarray:
    """F over (xi, s) (7x7), or over xi (6x6) when the scale is known or depth unused."""
    F = np.zeros((7, 7))
    if model.edge_offset_information is not None and model.edge_angle_information is not None:
        F[:6, :6] += edge_rows_information(design, model)
    elif len(design.corner_counts):
        Jc = corner_jacobians(design.world_from_cam, design.K, design.corner_points_m)
        if model.corner_group_information is not None:
            w = np.full(len(design.corner_counts), model.corner_group_information)
        else:
            w = 1.0 / (
                model.corner_systematic_px**2 + model.corner_temporal_px**2 / design.corner_counts
            )
        F[:6, :6] += np.einsum("gai,gaj,g->ij", Jc, Jc, w)
    with_scale = model.use_depth and model.depth_scale_prior_sigma is not None
    if model.use_depth and len(design.depth_counts):
        zm, Jd = depth_jacobians(
            design.world_from_cam,
            design.K,
            design.depth_uv_px,
            design.depth_plane_normal,
            design.depth_plane_offset,
            float(design.depth_scale),
        )
        k2 = model.depth_static_k_per_m**2 + model.depth_temporal_k_per_m**2 / design.depth_counts
        var = k2 * zm**4
        F += np.einsum("di,dj,d->ij", Jd, Jd, 1.0 / var)
    if with_scale:
        F[6, 6] += 1.0 / model.depth_scale_prior_sigma**2
        return F
    return F[:6, :6]


def cramer_rao_bound(design: CameraDesign, model: MeasurementModel) -> PoseBound:
    F = fisher_information(design, model)
    cov = np.linalg.inv(F)[:6, :6]
    cov = 0.5 * (cov + cov.T)
    r, t = world_axis_sigmas(design.world_from_cam, cov)
    return PoseBound(cov, F, r, t)


def tangent_error(world_from_cam_est: np.ndarray, world_from_cam_true: np.ndarray) -> np.ndarray:
    """xi with est = true * Exp(xi) in GTSAM's chart: [rx ry rz tx ty tz] (rad, m), body frame."""
    a = gtsam.Pose3(gtsam.Rot3(world_from_cam_true[:3, :3]), world_from_cam_true[:3, 3])
    b = gtsam.Pose3(gtsam.Rot3(world_from_cam_est[:3, :3]), world_from_cam_est[:3, 3])
    return np.asarray(a.localCoordinates(b), dtype=float)


def nees(
    world_from_cam_est: np.ndarray, world_from_cam_true: np.ndarray, covariance: np.ndarray
) -> float:
    """Normalised estimation error squared e^T C^-1 e (chi-square(6) if C is honest)."""
    e = tangent_error(world_from_cam_est, world_from_cam_true)
    return float(e @ np.linalg.solve(covariance, e))


def student_t_location_information(samples: np.ndarray) -> tuple[float, float, float]:
    """(nu, scale, Fisher information of the location) of a zero-mean Student-t fitted by
    maximum likelihood to `samples` (e.g. the corner groups' mean errors, both axes pooled).
    For t(nu, s) the information of the location is (nu + 1) / ((nu + 3) s^2); it tends to
    1 / s^2 (the Gaussian) as nu grows."""
    from scipy.stats import t as student_t

    x = np.asarray(samples, dtype=float).ravel()
    nu, _, scale = student_t.fit(x, floc=0.0)
    nu = float(min(nu, 1e6))
    return nu, float(scale), float((nu + 1.0) / ((nu + 3.0) * scale**2))


# ----------------------------------------------------------------------------- error statistics


@dataclass
class GroupErrorStats:
    """Errors against the truth of repeated measurements, per repeat group, for pooling.

    mean: (G, A) mean error of each group over its frames; count: (G,); within_ss: (G, A)
    squared deviations from the group mean, summed over the group's frames; keys: (G, ...)
    group identity.
    """

    mean: np.ndarray
    count: np.ndarray
    within_ss: np.ndarray
    keys: np.ndarray

    @staticmethod
    def concat(parts: list[GroupErrorStats]) -> GroupErrorStats:
        parts = [p for p in parts if len(p.count)]
        if not parts:
            return GroupErrorStats(
                np.zeros((0, 1)), np.zeros(0, int), np.zeros((0, 1)), np.zeros(0)
            )
        return GroupErrorStats(
            np.concatenate([p.mean for p in parts]),
            np.concatenate([p.count for p in parts]),
            np.concatenate([p.within_ss for p in parts]),
            np.concatenate([p.keys for p in parts]),
        )

    def sigmas(
        self, gate: float | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(sigma_b, sigma_e, mean error, inlier mask (G,)) per axis.

        sigma_e^2 = pooled within-group variance; sigma_b^2 = mean squared group mean -
        sigma_e^2 mean(1 / N_g). With `gate`, groups whose mean is beyond gate robust sigmas
        (1.4826 MAD of the group means, any axis) are outliers and left out of both.
        """
        inl = np.ones(len(self.count), bool)
        if gate is not None and len(self.count):
            robust = 1.4826 * np.median(np.abs(self.mean - np.median(self.mean, axis=0)), axis=0)
            inl = np.all(np.abs(self.mean) <= gate * np.maximum(robust, 1e-12), axis=1)
        m, n, ss = self.mean[inl], self.count[inl], self.within_ss[inl]
        dof = float(np.sum(n - 1))
        var_e = ss.sum(axis=0) / max(dof, 1.0)
        ms = np.mean(m**2, axis=0) - var_e * float(np.mean(1.0 / n))
        return np.sqrt(np.maximum(ms, 0.0)), np.sqrt(var_e), np.mean(m, axis=0), inl


def _group_stats(keys: list, values: list[np.ndarray]) -> GroupErrorStats:
    groups: dict = {}
    for k, v in zip(keys, values, strict=True):
        groups.setdefault(k, []).append(v)
    ks = sorted(groups)
    arrs = [np.asarray(groups[k], dtype=float).reshape(len(groups[k]), -1) for k in ks]
    if not arrs:
        return GroupErrorStats(np.zeros((0, 1)), np.zeros(0, int), np.zeros((0, 1)), np.zeros(0))
    mean = np.stack([a.mean(axis=0) for a in arrs])
    ss = np.stack([np.sum((a - a.mean(axis=0)) ** 2, axis=0) for a in arrs])
    return GroupErrorStats(mean, np.array([len(a) for a in arrs]), ss, np.array(ks))


def corner_error_stats(
    cam: CameraObservations,
    world_from_cam: np.ndarray,
    marker_map: MarkerMap,
    gate_px: float = 1.0,
) -> GroupErrorStats:
    """Detected minus true corner (px, per axis), grouped by (tag, corner); corners further than
    gate_px from the truth (outliers, a duplicate print) are left out."""
    keys, vals = [], []
    for tid, err, _ in _detection_errors(cam, world_from_cam, marker_map):
        for c in np.flatnonzero(np.linalg.norm(err, axis=1) < gate_px):
            keys.append((tid, int(c)))
            vals.append(err[c])
    return _group_stats(keys, vals)


def _detection_errors(cam: CameraObservations, world_from_cam: np.ndarray, marker_map: MarkerMap):
    """(tag id, (4, 2) detected - true corners, (4, 2) true corners) of every map-tag detection."""
    truth = true_corners_px(marker_map, world_from_cam, cam.intrinsics.K)
    for f in cam.frames:
        for i, tid in enumerate(f.ids):
            tp = truth.get(int(tid))
            if tp is not None:
                yield int(tid), f.corners_px[i] - tp, tp


def edge_error_stats(
    cam: CameraObservations,
    world_from_cam: np.ndarray,
    marker_map: MarkerMap,
    gate_px: float = 1.0,
    length_exponent: float = 0.5,
) -> GroupErrorStats:
    """Edge line parameters of the detected corners against the truth (graph/edges.py: offset
    = n . (e_a + e_b) / 2, angle = n . (e_b - e_a) / 2, n the true edge normal), in units of the
    row scale (L / 100 px)^-length_exponent, grouped by (tag, edge, kind 0 offset / 1 angle);
    edges with a corner beyond gate_px of the truth are left out."""
    from extcal_graph.geometry import edge_scale, tag_edges

    keys, vals = [], []
    for tid, err, tp in _detection_errors(cam, world_from_cam, marker_map):
        ok = np.linalg.norm(err, axis=1) < gate_px
        normals, lengths = tag_edges(tp)
        scales = edge_scale(lengths, length_exponent)
        for e, (a, b) in enumerate(((0, 1), (1, 2), (2, 3), (3, 0))):
            if not (ok[a] and ok[b]):
                continue
            n, scale = normals[e], scales[e]
            pa, pb = n @ err[a], n @ err[b]
            keys += [(tid, e, 0), (tid, e, 1)]
            vals += [[0.5 * (pa + pb) / scale], [0.5 * (pb - pa) / scale]]
    return _group_stats(keys, vals)


def depth_error_stats(
    cam: CameraObservations,
    world_from_cam: np.ndarray,
    marker_map: MarkerMap,
    depth_scale: float = 1.0,
    gate_rel: float = 0.05,
) -> GroupErrorStats:
    """(measured - s * true Z) / (s Z)^2 per depth pixel (units of k, 1/m), grouped by pixel;
    samples off by more than gate_rel (outliers) are left out."""
    planes = tag_planes(marker_map.corners_by_id())
    Kinv = np.linalg.inv(cam.intrinsics.K)
    R, t = world_from_cam[:3, :3], world_from_cam[:3, 3]
    keys, vals = [], []
    for f in cam.frames:
        d = f.depth
        for k in range(len(d)):
            tid = int(d.tag_ids[k])
            if tid not in planes or not np.isfinite(d.depth_m[k]):
                continue
            n, off = planes[tid]
            ray = Kinv @ np.array([d.uv_px[k, 0], d.uv_px[k, 1], 1.0])
            z = depth_scale * (-(n @ t + off) / ((R.T @ n) @ ray))
            if not z > 0 or abs(d.depth_m[k] - z) > gate_rel * z:
                continue
            keys.append((int(round(d.uv_px[k, 0])), int(round(d.uv_px[k, 1]))))
            vals.append([(d.depth_m[k] - z) / z**2])
    return _group_stats(keys, vals)
