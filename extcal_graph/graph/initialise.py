"""Per-camera initial poses by PnP, with RANSAC over tags to reject detections that disagree
with the marker map (a spare print of a tag elsewhere in the scene, a misread id).

Static object: the world is the marker map's frame, so PnP gives world_from_cam directly.
Moving target (`camera_graph`): per-view PnP poses link the cameras that saw the same epoch;
relative poses averaged robustly per edge, then a maximum-support spanning tree from the
reference camera.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from extcal_graph.geometry import invert_pose, make_pose
from extcal_graph.graph.pnp import single_tag_hypotheses, solve_pnp, tag_errors
from extcal_graph.markers import tag_viewing_cos
from extcal_graph.observations import CameraObservations


@dataclass(frozen=True)
class InitConfig:
    hypothesis_inlier_px: float = 12.0  # tag mean error to count as inlier of a one-tag hypothesis
    tag_inlier_px: float = 3.0  # tag mean error at the refined pose to keep the detection
    corner_outlier_px: float = 2.0  # a single corner further than this from the pose is dropped
    temporal_outlier_px: float = 1.0  # static scene: corner further than this from its median
    min_corners: int = 4
    max_view_angle_deg: float = 88.0  # tags seen more obliquely are rejected (grazing tags up
    # to here are kept with their edge-model noise, dropped only when they do not fit)


@dataclass
class CameraInit:
    """Initial pose and the inlier decisions for one camera."""

    name: str
    world_from_cam: np.ndarray | None
    reason: str = ""
    # per frame: (M,) bool tag inlier mask and (M, 4) bool corner keep mask
    tag_inliers: list[np.ndarray] = field(default_factory=list)
    corner_keep: list[np.ndarray] = field(default_factory=list)
    n_tags_rejected: int = 0
    n_corners_rejected: int = 0

    @property
    def ok(self) -> bool:
        return self.world_from_cam is not None


@dataclass
class _Track:
    """One physical tag seen by a static camera: detections of one id at one place."""

    tag_id: int
    members: list[tuple[int, int]]  # (frame position, detection index)
    corners_px: np.ndarray  # (4, 2) median over the members (robust to corner outliers)


def _tracks(cam: CameraObservations, known: list[np.ndarray], radius_px: float) -> list[_Track]:
    """Group detections by id and image location (a spare print of the same id elsewhere in
    the scene becomes a track of its own), with median corners over frames."""
    tracks: list[_Track] = []
    centres: list[np.ndarray] = []
    for fi, (f, k) in enumerate(zip(cam.frames, known, strict=True)):
        for i in np.flatnonzero(k):
            c = np.median(f.corners_px[i], axis=0)
            match = None
            for t, (tr, ctr) in enumerate(zip(tracks, centres, strict=True)):
                if tr.tag_id == int(f.ids[i]) and np.linalg.norm(ctr - c) < radius_px:
                    match = t
                    break
            if match is None:
                tracks.append(_Track(int(f.ids[i]), [(fi, int(i))], np.zeros((4, 2))))
                centres.append(c)
            else:
                tracks[match].members.append((fi, int(i)))
    for tr in tracks:
        tr.corners_px = np.median(
            np.stack([cam.frames[fi].corners_px[i] for fi, i in tr.members]), axis=0
        )
    return tracks


def _hypotheses(obj: np.ndarray, img: np.ndarray, K: np.ndarray) -> list[np.ndarray]:
    """Candidate cam_from_world poses: both IPPE solutions of every tag, and a RANSAC PnP over
    all corners (for tags whose own corners include an outlier)."""
    hyps = []
    for h in range(len(obj)):
        hyps += single_tag_hypotheses(obj[h], img[h], K)
    if len(obj) >= 2:
        try:
            ok, rvec, tvec, _ = cv2.solvePnPRansac(
                np.ascontiguousarray(obj.reshape(-1, 1, 3)),
                np.ascontiguousarray(img.reshape(-1, 1, 2)),
                K,
                None,
                iterationsCount=200,
                reprojectionError=4.0,
                confidence=0.999,
                flags=cv2.SOLVEPNP_SQPNP,
            )
            if ok:
                hyps.append(make_pose(cv2.Rodrigues(rvec)[0], tvec.reshape(3)))
        except cv2.error:
            pass
    return hyps


def initialise_camera(
    cam: CameraObservations,
    corners_by_id: dict[int, np.ndarray],
    cfg: InitConfig,
    static_scene: bool = True,
) -> CameraInit:
    """RANSAC over tags (on median corners of each static tag track), refine, then decide per
    frame which detections and corners agree with the pose."""
    K = cam.intrinsics.K
    out = CameraInit(name=cam.name, world_from_cam=None)
    known = [np.array([int(i) in corners_by_id for i in f.ids], dtype=bool) for f in cam.frames]
    out.tag_inliers = [np.zeros(len(f.ids), bool) for f in cam.frames]
    out.corner_keep = [np.zeros((len(f.ids), 4), bool) for f in cam.frames]
    if not any(k.any() for k in known):
        out.reason = "no tag of the marker map was detected in any frame"
        return out

    if static_scene:
        tracks = _tracks(cam, known, radius_px=cfg.hypothesis_inlier_px * 2)
    else:
        ref = int(np.argmax([int(k.sum()) for k in known]))
        tracks = [
            _Track(int(cam.frames[ref].ids[i]), [(ref, int(i))], cam.frames[ref].corners_px[i])
            for i in np.flatnonzero(known[ref])
        ]
    obj = np.stack([corners_by_id[t.tag_id] for t in tracks])
    img = np.stack([t.corners_px for t in tracks])

    best, best_score = None, (-1, np.inf)
    for cam_from_world in _hypotheses(obj, img, K):
        err = tag_errors(cam_from_world, K, obj, img)
        inl = err < cfg.hypothesis_inlier_px
        score = (int(inl.sum()), float(np.sum(np.minimum(err, cfg.hypothesis_inlier_px))))
        if score[0] > best_score[0] or (score[0] == best_score[0] and score[1] < best_score[1]):
            best, best_score = cam_from_world, score
    if best is None:
        out.reason = "PnP failed on every detected tag"
        return out

    cam_from_world = best
    for thresh in (cfg.hypothesis_inlier_px, cfg.tag_inlier_px, cfg.corner_outlier_px):
        inl = tag_errors(cam_from_world, K, obj, img) < thresh
        if inl.sum() < 4:
            break
        refined = solve_pnp(obj[inl], img[inl], K)
        if refined is not None:
            cam_from_world = refined

    # per track: the physical tag agrees with the map when most of its corners do
    track_err = tag_errors(cam_from_world, K, obj, img)
    track_ok = np.median(track_err, axis=1) < cfg.tag_inlier_px
    eye = invert_pose(cam_from_world)[:3, 3]
    min_cos = np.cos(np.radians(cfg.max_view_angle_deg))
    track_ok &= np.array([tag_viewing_cos(o, eye) >= min_cos for o in obj])
    n_tag_rej = n_corner_rej = 0
    for tr, ok in zip(tracks, track_ok, strict=True):
        for fi, i in tr.members:
            f = cam.frames[fi]
            if not ok:
                n_tag_rej += 1
                continue
            e = tag_errors(
                cam_from_world, K, corners_by_id[tr.tag_id][None], f.corners_px[i][None]
            )[0]
            keep = e < cfg.corner_outlier_px
            if static_scene and len(tr.members) >= 3:
                keep &= np.linalg.norm(f.corners_px[i] - tr.corners_px, axis=1) < (
                    cfg.temporal_outlier_px
                )
            out.tag_inliers[fi][i] = True
            out.corner_keep[fi][i] = keep
            n_corner_rej += int((~keep).sum())
    n_tag_rej += sum(int((~k).sum()) for k in known)

    # final refinement on every kept corner of every frame
    obj_all, img_all = [], []
    for f, m, keep in zip(cam.frames, out.tag_inliers, out.corner_keep, strict=True):
        for i in np.flatnonzero(m):
            obj_all.append(corners_by_id[int(f.ids[i])][keep[i]])
            img_all.append(f.corners_px[i][keep[i]])
    n_kept = int(sum(len(o) for o in obj_all))
    if n_kept >= 4:
        refined = solve_pnp(np.concatenate(obj_all), np.concatenate(img_all), K)
        if refined is not None:
            cam_from_world = refined

    out.world_from_cam = invert_pose(cam_from_world)
    out.n_tags_rejected = n_tag_rej
    out.n_corners_rejected = n_corner_rej
    if n_kept < cfg.min_corners:
        out.reason = f"only {n_kept} corners agree with the marker map (need {cfg.min_corners})"
    return out


@dataclass
class CameraGraph:
    """Cameras linked by the target epochs they saw together, and the initial poses a
    maximum-support spanning tree from the reference camera gives them."""

    world_from_cam: dict[int, np.ndarray]  # the cameras the tree reached (reference: identity)
    support: dict[int, float]  # shared epochs on the tree edge that placed each camera
    edges: dict[tuple[int, int], tuple[np.ndarray, int]]  # (i < j) -> (cam_i_from_cam_j, inliers)
    shared: dict[tuple[int, int], int]  # (i < j) -> epochs both cameras saw
    components: list[set[int]]  # connected components, ordered by their lowest camera


def camera_graph(
    view_poses: list[tuple[int, int, np.ndarray]], n_cameras: int, ref: int, min_edge_support: int
) -> CameraGraph:
    """view_poses: (camera, epoch, target_from_cam) per view. An edge needs min_edge_support
    shared epochs; the tree grows along the edge with the most inliers first."""
    by_epoch: dict[int, list[tuple[int, np.ndarray]]] = {}
    for ci, k, T in view_poses:
        by_epoch.setdefault(k, []).append((ci, T))
    rel: dict[tuple[int, int], list[np.ndarray]] = {}
    for vs in by_epoch.values():
        for ca, T_a in vs:
            for cb, T_b in vs:
                if ca < cb:  # cam_a_from_cam_b
                    rel.setdefault((ca, cb), []).append(invert_pose(T_a) @ T_b)
    edges = {e: _average_poses(p) for e, p in rel.items() if len(p) >= min_edge_support}
    world_from_cam = {ref: np.eye(4)}
    support: dict[int, float] = {ref: np.inf}
    while True:
        best = None
        for (i, j), (T_ij, n) in edges.items():
            if (i in world_from_cam) != (j in world_from_cam):
                if best is None or n > best[2]:
                    best = (i, j, n, T_ij)
        if best is None:
            break
        i, j, n, T_ij = best
        if i in world_from_cam:
            world_from_cam[j] = world_from_cam[i] @ T_ij
            support[j] = n
        else:
            world_from_cam[i] = world_from_cam[j] @ invert_pose(T_ij)
            support[i] = n
    shared = {e: len(p) for e, p in rel.items()}
    return CameraGraph(world_from_cam, support, edges, shared, _components(n_cameras, edges))


def _average_poses(poses: list[np.ndarray]) -> tuple[np.ndarray, int]:
    """Robust mean of rigid transforms: drop those > 3 robust sigmas from the median, then the
    chordal mean rotation (SVD projection) and the mean translation of the rest."""
    P = np.stack(poses)
    t = P[:, :3, 3]
    med_t = np.median(t, axis=0)
    R0 = P[int(np.argmin(np.linalg.norm(t - med_t, axis=1))), :3, :3]
    ang = np.array([np.linalg.norm(cv2.Rodrigues(R0.T @ p[:3, :3])[0]) for p in P])
    dt = np.linalg.norm(t - med_t, axis=1)
    ok = np.ones(len(P), bool)
    for d in (ang, dt):
        s = 1.4826 * np.median(np.abs(d - np.median(d))) + 1e-9
        ok &= d <= np.median(d) + 3 * s
    M = P[ok, :3, :3].sum(axis=0)
    u, _, vt = np.linalg.svd(M)
    R = u @ np.diag([1, 1, np.linalg.det(u @ vt)]) @ vt
    return make_pose(R, t[ok].mean(axis=0)), int(ok.sum())


def _components(n: int, edges: dict[tuple[int, int], object]) -> list[set[int]]:
    parent = list(range(n))

    def find(a):
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    for i, j in edges:
        parent[find(i)] = find(j)
    comps: dict[int, set[int]] = {}
    for i in range(n):
        comps.setdefault(find(i), set()).add(i)
    return sorted(comps.values(), key=lambda c: min(c))
