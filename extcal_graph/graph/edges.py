"""Tag edges as the measurements: the corner error model of an edge-fitting detector.

Our detector (docs/detection.md) fits a line to each of a tag's four edges and takes the
corners as the lines' intersections. A fitted line has two independent errors: its offset
(position at the edge's centre) and its angle; an angle error moves the two end corners in
opposite directions. So the four corners of a tag are correlated (adjacent corners' errors
along the shared edge's normal: about -0.5), and a per-corner independent noise model
overstates how badly the tag's mean position is known and understates its shape.

This module re-expresses the corner measurements of every (camera, frame, tag) with all four
corners as eight line parameters, which are independent under that model. For edge e from
corner a to corner b (TL->TR->BR->BL->TL) with unit image normal n_e and the corner residuals
r = measured - projected (px):

    offset_e = n_e . (r_a + r_b) / 2        angle_e = n_e . (r_b - r_a) / 2

(angle_e is the angle error times half the edge length: the displacement it causes at the
ends). A line fitted to m edge samples of noise sigma has offset and end-displacement sigmas
proportional to sigma / sqrt(m), and m grows with the edge length L in pixels, so both carry
the known scale (L / 100 px)^-1/2 (`geometry.edge_scale`); their levels are estimated from the
residuals separately (docs/method.md). Corners independent and isotropic, the two levels come
out equal and the model reduces to the per-corner one.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import gtsam
import numpy as np

from extcal_graph.geometry import edge_scale, pixels_and_pose_jacobians, tag_edges
from extcal_graph.graph.factors import huber_sqrt, object_from_cam, pose_keys
from extcal_graph.graph.measurements import CornerMeasurements, group_ids
from extcal_graph.undistort import directional_scale

OFFSET, ANGLE, END = 0, 1, 2
_EDGE_CORNERS = ((0, 1), (1, 2), (2, 3), (3, 0))  # top, right, bottom, left


@dataclass
class EdgeMeasurements:
    """Line-parameter rows of tag edges; each row refers to one or two corner measurements."""

    cam: np.ndarray  # (R,)
    frame: np.ndarray  # (R,)
    tag_id: np.ndarray  # (R,)
    edge: np.ndarray  # (R,) 0..3 = top, right, bottom, left
    kind: np.ndarray  # (R,) OFFSET, ANGLE, or END (one corner of an edge whose other is missing)
    corner_a: np.ndarray  # (R,) row in CornerMeasurements of the edge's first corner
    corner_b: np.ndarray  # (R,) ... and of its second (END rows: the same corner twice)
    normal_px: np.ndarray  # (R, 2) unit image normal of the edge (from the initial pose)
    length_px: np.ndarray  # (R,)
    scale: np.ndarray  # (R,) known error scale (length / 100 px)^-exponent (edge_scale)
    group: np.ndarray  # (R,) repeat group: same camera, tag, edge, kind and corner
    sigma: np.ndarray  # (R,) graph sigma (px), set by the noise model
    covered: np.ndarray  # (K,) bool: corner measurements represented by these rows

    def __len__(self) -> int:
        return int(self.cam.shape[0])

    def residuals(self, corner_residuals_px: np.ndarray) -> np.ndarray:
        """(R,) line-parameter residuals (px) from (K, 2) corner residuals."""
        pa = np.sum(self.normal_px * corner_residuals_px[self.corner_a], axis=1)
        pb = np.sum(self.normal_px * corner_residuals_px[self.corner_b], axis=1)
        return _coefficient_a(self.kind) * pa + 0.5 * pb


# An edge row's error relative to the corner level sigma (sim/observations.py corner_errors):
# offset sigma/2, end displacement (angle) sigma sqrt(3)/2, END the corner's own sigma
_KIND_LEVEL = np.array([0.5, np.sqrt(3.0) / 2.0, 1.0])  # indexed by OFFSET, ANGLE, END


def tag_unit_rms(
    edges: EdgeMeasurements, corner_residuals_px: np.ndarray, cam: int
) -> dict[int, float]:
    """Per tag of camera `cam`: the RMS of its edge rows' residuals in units of their known
    scale and their kind's level, times sqrt(2) (a corner's 2-D RMS at that level): a grazing
    tag, whose corners are intersections of nearly parallel edges, reads as its edges do."""
    rows = np.flatnonzero(edges.cam == cam)
    res = edges.residuals(corner_residuals_px)[rows]
    unit = res / (edges.scale[rows] * _KIND_LEVEL[edges.kind[rows]])
    tags = edges.tag_id[rows]
    out = {}
    for t in np.unique(tags):
        u = unit[(tags == t) & np.isfinite(unit)]
        if len(u):
            out[int(t)] = float(np.sqrt(2.0 * np.mean(u**2)))
    return out


def corner_scale2(edges: EdgeMeasurements, n_corners: int) -> np.ndarray:
    """(n_corners,) the squared 2-D error scale the edge model gives each corner measurement:
    the corner is where its two edges meet, each moved along its normal by an error of its
    scale (offset and end displacement together), so trace(A^-1 diag(s_in^2, s_out^2) A^-T)
    with A the two normals (2 for a head-on tag of 100 px edges; large where the edges are
    nearly parallel). NaN for a corner that does not end two fully measured edges."""
    normals: dict[int, list] = {}
    for r in np.flatnonzero(edges.kind == OFFSET):
        for k in (int(edges.corner_a[r]), int(edges.corner_b[r])):
            normals.setdefault(k, []).append((edges.normal_px[r], float(edges.scale[r])))
    out = np.full(n_corners, np.nan)
    for k, pairs in normals.items():
        if len(pairs) != 2:
            continue
        A = np.stack([pairs[0][0], pairs[1][0]])
        if abs(np.linalg.det(A)) < 1e-6:
            continue
        Ai = np.linalg.inv(A)
        out[k] = float(np.trace(Ai @ np.diag([pairs[0][1] ** 2, pairs[1][1] ** 2]) @ Ai.T))
    return out


def _coefficient_a(kind: np.ndarray) -> np.ndarray:
    """Weight of the first corner's normal residual (the second's is 1/2): offset = mean,
    angle = half difference, END (a == b) = the corner's own normal residual."""
    return np.where(kind == ANGLE, -0.5, 0.5)


def tag_rows(at: dict[int, int], predicted_uv_px: np.ndarray, rows: dict[str, list]) -> None:
    """Append one tag's line-parameter rows to `rows` (lists "a", "b", "edge", "kind",
    "normal", "length"). at: corner index 0..3 -> the measurement's row of that corner (only the
    corners measured); predicted_uv_px: the tag's 4 corners projected (normals, lengths)."""
    normals, lengths = tag_edges(predicted_uv_px)
    for ei, (ca, cb) in enumerate(_EDGE_CORNERS):
        normal, length = normals[ei], float(lengths[ei])
        if ca in at and cb in at:
            pairs = [(at[ca], at[cb], OFFSET), (at[ca], at[cb], ANGLE)]
        elif ca in at or cb in at:
            c = at.get(ca, at.get(cb))
            pairs = [(c, c, END)]
        else:
            continue
        for a, b, kind in pairs:
            rows["a"].append(a)
            rows["b"].append(b)
            rows["edge"].append(ei)
            rows["kind"].append(kind)
            rows["normal"].append(normal)
            rows["length"].append(length)


def collect_edges(
    corners: CornerMeasurements,
    predicted_uv_px: dict[tuple[int, int], np.ndarray],
    length_exponent: float = 0.5,
) -> EdgeMeasurements:
    """Line-parameter rows for every (camera, frame, tag): an edge with both corners measured
    gives an OFFSET and an ANGLE row, an edge with one gives an END row (that corner's
    displacement along the edge normal: offset +- angle, variance the sum of theirs).

    Only corners refined by the edge fit enter (the others stay per-corner measurements,
    `covered` False). predicted_uv_px[(cam, tag)]: the tag's 4 corners projected with the
    initial pose, for the edges' normals and lengths (also where a corner is missing).
    Scale of a row: `geometry.edge_scale`(L, length_exponent)."""
    key = (corners.cam.astype(np.int64) * 1_000_003 + corners.frame) * 100_003 + corners.tag_id
    usable = corners.refined
    order = np.flatnonzero(usable)[np.lexsort((corners.corner[usable], key[usable]))]
    k_sorted = key[order]
    starts = np.flatnonzero(np.r_[True, np.diff(k_sorted) != 0]) if len(order) else []
    ends = np.r_[starts[1:], len(order)] if len(order) else []
    rows: dict[str, list] = {n: [] for n in ("a", "b", "edge", "kind", "normal", "length")}
    covered = np.zeros(len(corners), bool)
    for s, e in zip(starts, ends, strict=True):
        idx = order[s:e]
        at = {int(corners.corner[i]): int(i) for i in idx}
        pred = predicted_uv_px.get((int(corners.cam[idx[0]]), int(corners.tag_id[idx[0]])))
        if pred is None:
            continue
        covered[idx] = True
        tag_rows(at, pred, rows)
    a = np.asarray(rows["a"], int)
    b = np.asarray(rows["b"], int)
    edge = np.asarray(rows["edge"], int)
    kind = np.asarray(rows["kind"], int)
    length = np.asarray(rows["length"], float)
    cam = corners.cam[a]
    tag = corners.tag_id[a]
    return EdgeMeasurements(
        cam=cam,
        frame=corners.frame[a],
        tag_id=tag,
        edge=edge,
        kind=kind,
        corner_a=a,
        corner_b=b,
        normal_px=np.asarray(rows["normal"], float).reshape(-1, 2),
        length_px=length,
        scale=lens_edge_scale(
            corners.undistort_jacobian,
            a,
            b,
            np.asarray(rows["normal"], float).reshape(-1, 2),
            length,
            length_exponent,
        ),
        group=(group_ids(cam, tag, edge, kind, corners.corner[a]) if len(a) else np.zeros(0, int)),
        sigma=np.ones(len(a)),
        covered=covered,
    )


def lens_edge_scale(
    jacobians: np.ndarray | None,
    a: np.ndarray,
    b: np.ndarray,
    normal_px: np.ndarray,
    length_px: np.ndarray,
    length_exponent: float = 0.5,
) -> np.ndarray:
    """(R,) error scale of edge rows in the ideal image. Without a lens Jacobian (rectified
    images): `edge_scale`(L). With J = d(ideal) / d(raw) (mean of the row's two corners): the
    edge was fitted in the raw image, length L_raw = L |J^-1 t| (t the unit edge direction),
    and its normal error is stretched by |J^T n|: edge_scale(L_raw) |J^T n|."""
    length = np.asarray(length_px, float)
    if jacobians is None or not len(a):
        return edge_scale(length, length_exponent)
    J = 0.5 * (jacobians[a] + jacobians[b])
    n = np.asarray(normal_px, float)
    t = np.column_stack([-n[:, 1], n[:, 0]])
    raw_len = length * np.linalg.norm(np.linalg.solve(J, t[..., None])[..., 0], axis=1)
    return edge_scale(raw_len, length_exponent) * directional_scale(J, n)


def cauchy_sqrt(e: np.ndarray, k: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
    """Residual whose square is 2 * Cauchy(e) = k^2 log(1 + (e/k)^2), and its derivative."""
    u2 = (e / k) ** 2
    out = np.sign(e) * k * np.sqrt(np.log1p(u2))
    small = np.abs(out) < 1e-12
    d = np.where(small, 1.0, (e / (1.0 + u2)) / np.where(small, 1.0, out))
    return out, d


@dataclass
class LocalEdges:
    """Edge rows of one factor (one camera of a static object, one view of a moving target, one
    static tag in one camera) with their own corners: the object points in the frame the
    factor's pose maps from, and the measured pixels."""

    points_m: np.ndarray  # (C, 3)
    uv_px: np.ndarray  # (C, 2) measured
    a: np.ndarray  # (R,) rows' first corner, into points_m / uv_px
    b: np.ndarray  # (R,) rows' second corner (END rows: a == b)
    kind: np.ndarray  # (R,)
    normal_px: np.ndarray  # (R, 2)
    scale: np.ndarray  # (R,)

    def __len__(self) -> int:
        return int(self.kind.shape[0])

    def unit_residuals(self, object_from_cam: np.ndarray, K: np.ndarray) -> np.ndarray:
        """(R,) residuals in units of their scale at a pose."""
        return edge_rows(object_from_cam, K, self, want_jacobian=False)[0] / self.scale


def edge_rows(
    object_from_cam: np.ndarray, K: np.ndarray, rows: LocalEdges, want_jacobian: bool = True
) -> tuple[np.ndarray, np.ndarray | None]:
    """(R,) line-parameter residuals (px, unwhitened) of the rows and their (R, 6) Jacobian wrt
    the pose (GTSAM tangent [w, v], right perturbation T Exp(xi))."""
    ca = _coefficient_a(rows.kind)
    pred, J = pixels_and_pose_jacobians(object_from_cam, K, rows.points_m, jacobians=want_jacobian)
    r = rows.uv_px - pred
    pa = np.sum(rows.normal_px * r[rows.a], axis=1)
    pb = np.sum(rows.normal_px * r[rows.b], axis=1)
    res = ca * pa + 0.5 * pb
    if not want_jacobian:
        return res, None
    ja = np.einsum("rk,rkj->rj", rows.normal_px, J[rows.a])
    jb = np.einsum("rk,rkj->rj", rows.normal_px, J[rows.b])
    return res, -(ca[:, None] * ja + 0.5 * jb)


def camera_edges(
    edges: EdgeMeasurements, corners: CornerMeasurements, ci: int
) -> tuple[np.ndarray, LocalEdges]:
    """(indices of camera ci's rows in `edges`, those rows with their own corners)."""
    rows = np.flatnonzero(edges.cam == ci)
    used, local = np.unique(np.r_[edges.corner_a[rows], edges.corner_b[rows]], return_inverse=True)
    return rows, LocalEdges(
        points_m=np.ascontiguousarray(corners.point_m[used], dtype=float),
        uv_px=np.asarray(corners.uv_px[used], dtype=float),
        a=local[: len(rows)],
        b=local[len(rows) :],
        kind=edges.kind[rows],
        normal_px=edges.normal_px[rows],
        scale=edges.scale[rows],
    )


def group_leverages(
    edges: EdgeMeasurements,
    corners: CornerMeasurements,
    poses: dict[int, np.ndarray],
    intrinsics,
) -> np.ndarray:
    """(R,) leverage of each row's repeat group in its camera's pose fit (the same for every
    row of a group). A group's mean residual has variance sigma_g^2 (1 - h_g): the pose absorbs
    that share (mostly from the offsets: a shifted tag looks like a moved camera), so the
    residuals are divided by sqrt(1 - h_g) before their scale is estimated."""
    h = np.zeros(len(edges))
    if not len(edges):
        return h
    n = np.bincount(edges.group).astype(float)
    for ci, T in poses.items():
        rows, local = camera_edges(edges, corners, ci)
        if len(rows) < 7:
            continue
        _, J = edge_rows(T, intrinsics[ci].K, local)
        g, inv = np.unique(edges.group[rows], return_inverse=True)
        Jg = np.zeros((len(g), 6))
        np.add.at(Jg, inv, J)
        Jg /= np.bincount(inv)[:, None]
        sigma_g = np.zeros(len(g))
        sigma_g[inv] = edges.sigma[rows] / np.sqrt(n[edges.group[rows]])
        Jw = Jg / np.maximum(sigma_g, 1e-12)[:, None]
        info = Jw.T @ Jw
        try:
            hg = np.einsum("gi,ij,gj->g", Jw, np.linalg.inv(info), Jw)
        except np.linalg.LinAlgError:
            continue
        h[rows] = np.clip(hg[inv], 0.0, 0.95)
    return h


def make_edge_factor(
    K: np.ndarray,
    rows: LocalEdges,
    sigma: np.ndarray,
    robust_k: np.ndarray | float,
    pose_key: int,
    target_key: int | None = None,
    loss: str = "cauchy",
) -> gtsam.CustomFactor:
    """One factor for edge rows, robust per row (Cauchy or Huber, threshold robust_k in whitened
    units). Static object: keys [pose_key = world_from_cam], points in the world. Moving target
    or static tag: keys [target_key = target_from_world, pose_key], points in the target frame
    (`factors.object_from_cam`)."""
    return edge_rows_factor(
        K, rows, sigma, robust_k, pose_keys(pose_key, target_key),
        lambda values: object_from_cam(values, pose_key, target_key), loss,
    )  # fmt: skip


def edge_rows_factor(
    K: np.ndarray,
    rows: LocalEdges,
    sigma: np.ndarray,
    robust_k: np.ndarray | float,
    keys: list[int],
    camera_pose: Callable,
    loss: str = "cauchy",
) -> gtsam.CustomFactor:
    """The edge-row factor on `keys`: camera_pose(values) gives (the camera pose in the points'
    frame, a function mapping the (rows, 6) pose Jacobian to one Jacobian per key); used by
    make_edge_factor and by the target-motion factor (graph/motion.py)."""
    inv_sigma = 1.0 / np.asarray(sigma, dtype=float)
    robustify = cauchy_sqrt if loss == "cauchy" else huber_sqrt

    def error(this: gtsam.CustomFactor, values: gtsam.Values, H: list | None) -> np.ndarray:
        C, chain = camera_pose(values)
        res, J = edge_rows(C.matrix(), K, rows, H is not None)
        robust, d = robustify(res * inv_sigma, robust_k)
        if H is not None:
            for i, Hk in enumerate(chain(J * (inv_sigma * d)[:, None])):
                H[i] = Hk
        return robust

    return gtsam.CustomFactor(gtsam.noiseModel.Unit.Create(len(rows)), keys, error)


@dataclass
class EdgeCorrelation:
    """Frame-to-frame corner scatter of static tags, along each edge's normal."""

    along_normal: np.ndarray  # (4,) corr(n . dev_a, n . dev_b) per edge (top, right, bottom, left)
    control: float  # corr(t . dev_a, n . dev_b): the edge direction against the normal (~0)
    n_groups: int  # (camera, tag) groups used
    n_samples: int  # frame pairs per edge (median over the edges)
    sigma_px: np.ndarray  # (4,) 1.4826 MAD of the normal deviations per edge


def temporal_edge_correlation(
    cams,
    exclude_ids: set[int] = frozenset(),
    min_frames: int = 10,
    max_motion_px: float = 2.0,
    gate_sigmas: float = 5.0,
) -> EdgeCorrelation:
    """Does a detector's corner noise have the edge-line structure this module models?

    For every (camera, tag) seen in >= min_frames frames without moving (every corner within
    max_motion_px of its median: a static tag in a static camera), the corners' deviations from
    their medians are projected on each edge's normal; under the edge-line model (fitted lines,
    independent offset and angle) the two end corners of an edge correlate negatively,
    (s_o^2 - s_a^2) / (s_o^2 + s_a^2), -0.5 for evenly spread edge samples; for independent
    corners 0. Deviations beyond gate_sigmas robust sigmas are left out."""
    pairs: dict[int, list] = {e: [] for e in range(4)}
    control: list = []
    n_groups = 0
    for cam in cams:
        by: dict[int, list] = {}
        for f in cam.frames:
            for i, t in enumerate(f.ids):
                if int(t) not in exclude_ids:
                    by.setdefault(int(t), []).append(f.corners_px[i])
        for lst in by.values():
            if len(lst) < min_frames:
                continue
            a = np.asarray(lst, dtype=float)
            med = np.median(a, axis=0)
            if np.max(np.linalg.norm(a - med, axis=2)) > max_motion_px:
                continue
            n_groups += 1
            dev = a - med
            for e, (ca, cb) in enumerate(_EDGE_CORNERS):
                d = med[cb] - med[ca]
                d = d / np.linalg.norm(d)
                n = np.array([-d[1], d[0]])
                pairs[e] += list(zip(dev[:, ca] @ n, dev[:, cb] @ n, strict=True))
                control += list(zip(dev[:, ca] @ d, dev[:, cb] @ n, strict=True))

    def corr(v) -> tuple[float, float, int]:
        v = np.asarray(v, dtype=float).reshape(-1, 2)
        if len(v) < 4:
            return float("nan"), float("nan"), len(v)
        s = 1.4826 * np.median(np.abs(v))
        core = np.all(np.abs(v) <= gate_sigmas * max(s, 1e-12), axis=1)
        return float(np.corrcoef(v[core].T)[0, 1]), float(s), int(core.sum())

    per_edge = [corr(pairs[e]) for e in range(4)]
    return EdgeCorrelation(
        along_normal=np.array([c[0] for c in per_edge]),
        control=corr(control)[0],
        n_groups=n_groups,
        n_samples=int(np.median([c[2] for c in per_edge])),
        sigma_px=np.array([c[1] for c in per_edge]),
    )


def view_edges(
    ids: np.ndarray,
    corners_px: np.ndarray,
    corner_keep: np.ndarray,
    corners_by_id: dict[int, np.ndarray],
    target_from_cam: np.ndarray,
    K: np.ndarray,
    length_exponent: float = 0.5,
    undistort_jacobian: np.ndarray | None = None,
) -> LocalEdges:
    """Edge rows of one view: every kept tag's edges, normals from the pose's projection.
    undistort_jacobian (M, 4, 2, 2): the corners' lens Jacobians (`lens_edge_scale`)."""
    cam_from_target = np.linalg.inv(target_from_cam)
    rows: dict[str, list] = {n: [] for n in ("a", "b", "edge", "kind", "normal", "length")}
    pts, uv, jac = [], [], []
    for i, tid in enumerate(ids):
        keep = np.flatnonzero(corner_keep[i])
        if not len(keep):
            continue
        q = corners_by_id[int(tid)]
        at = {}
        for c in keep:
            at[int(c)] = len(pts)
            pts.append(q[c])
            uv.append(corners_px[i, c])
            if undistort_jacobian is not None:
                jac.append(undistort_jacobian[i, c])
        pc = q @ cam_from_target[:3, :3].T + cam_from_target[:3, 3]
        pred = pc[:, :2] / pc[:, 2:3] * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]
        tag_rows(at, pred, rows)
    length = np.asarray(rows["length"], float)
    a, b = np.asarray(rows["a"], int), np.asarray(rows["b"], int)
    normal = np.asarray(rows["normal"], float).reshape(-1, 2)
    jacobians = np.asarray(jac, float).reshape(-1, 2, 2) if undistort_jacobian is not None else None
    return LocalEdges(
        points_m=np.asarray(pts, float).reshape(-1, 3),
        uv_px=np.asarray(uv, float).reshape(-1, 2),
        a=a,
        b=b,
        kind=np.asarray(rows["kind"], int),
        normal_px=normal,
        scale=lens_edge_scale(jacobians, a, b, normal, length, length_exponent),
    )
