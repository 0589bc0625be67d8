"""Per-camera initial poses by PnP, with RANSAC over tags to reject detections that disagree
with the marker map (a spare print of a tag elsewhere in the scene, a misread id).

Static object: the world is the marker map's frame, so PnP gives world_from_cam directly.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from extcal_graph.camera import PinholeIntrinsics
from extcal_graph.geometry import invert_pose, make_pose, project_points
from extcal_graph.observations import CameraObservations


@dataclass(frozen=True)
class InitConfig:
    hypothesis_inlier_px: float = 12.0  # tag mean error to count as inlier of a one-tag hypothesis
    tag_inlier_px: float = 3.0  # tag mean error at the refined pose to keep the detection
    corner_outlier_px: float = 2.0  # a single corner further than this from the pose is dropped
    temporal_outlier_px: float = 1.0  # static scene: corner further than this from its median
    min_corners: int = 4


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
    reference_frame: int = -1
    pnp_rmse_px: float = float("nan")

    @property
    def ok(self) -> bool:
        return self.world_from_cam is not None


def _solve_pnp(obj: np.ndarray, img: np.ndarray, K: np.ndarray) -> np.ndarray | None:
    """cam_from_world by SQPnP + LM refinement over all given correspondences."""
    obj = np.ascontiguousarray(obj, dtype=np.float64).reshape(-1, 1, 3)
    img = np.ascontiguousarray(img, dtype=np.float64).reshape(-1, 1, 2)
    ok, rvec, tvec = cv2.solvePnP(obj, img, K, None, flags=cv2.SOLVEPNP_SQPNP)
    if not ok:
        return None
    rvec, tvec = cv2.solvePnPRefineLM(obj, img, K, None, rvec, tvec)
    R, _ = cv2.Rodrigues(rvec)
    return make_pose(R, tvec.reshape(3))


def _single_tag_hypotheses(obj4: np.ndarray, img4: np.ndarray, K: np.ndarray) -> list[np.ndarray]:
    """Both IPPE solutions for one planar tag (the ambiguity is resolved by the other tags)."""
    try:
        n, rvecs, tvecs, _ = cv2.solvePnPGeneric(
            np.ascontiguousarray(obj4, dtype=np.float64).reshape(-1, 1, 3),
            np.ascontiguousarray(img4, dtype=np.float64).reshape(-1, 1, 2),
            K,
            None,
            flags=cv2.SOLVEPNP_IPPE,
        )
    except cv2.error:
        return []
    return [make_pose(cv2.Rodrigues(r)[0], t.reshape(3)) for r, t in zip(rvecs, tvecs, strict=True)]


def _tag_errors(
    cam_from_world: np.ndarray, K: np.ndarray, obj: np.ndarray, img: np.ndarray
) -> np.ndarray:
    """(M, 4) corner reprojection errors in px; inf for corners behind the camera."""
    pts = obj.reshape(-1, 3)
    z = (pts @ cam_from_world[:3, :3].T + cam_from_world[:3, 3])[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = project_points(K, cam_from_world, pts)
    err = np.linalg.norm(uv - img.reshape(-1, 2), axis=1)
    err[~(z > 1e-6)] = np.inf
    err[~np.isfinite(err)] = np.inf
    return err.reshape(-1, 4)


def initialise_camera(
    cam: CameraObservations,
    corners_by_id: dict[int, np.ndarray],
    cfg: InitConfig,
    static_scene: bool = True,
) -> CameraInit:
    """RANSAC over tags on the richest frame, then refine on every frame's inliers."""
    K = cam.intrinsics.K
    out = CameraInit(name=cam.name, world_from_cam=None)
    known = [np.array([int(i) in corners_by_id for i in f.ids], dtype=bool) for f in cam.frames]
    counts = [int(k.sum()) for k in known]
    if not counts or max(counts) == 0:
        out.reason = "no tag of the marker map was detected in any frame"
        out.tag_inliers = [np.zeros(len(f.ids), bool) for f in cam.frames]
        out.corner_keep = [np.zeros((len(f.ids), 4), bool) for f in cam.frames]
        return out

    ref = int(np.argmax(counts))
    f_ref = cam.frames[ref]
    idx = np.flatnonzero(known[ref])
    obj_ref = np.stack([corners_by_id[int(f_ref.ids[i])] for i in idx])
    img_ref = f_ref.corners_px[idx]

    best, best_score = None, (-1, np.inf)
    for h in range(len(idx)):
        for cam_from_world in _single_tag_hypotheses(obj_ref[h], img_ref[h], K):
            err = _tag_errors(cam_from_world, K, obj_ref, img_ref).mean(axis=1)
            inl = err < cfg.hypothesis_inlier_px
            score = (int(inl.sum()), float(np.sum(np.minimum(err, cfg.hypothesis_inlier_px))))
            if score[0] > best_score[0] or (score[0] == best_score[0] and score[1] < best_score[1]):
                best, best_score = cam_from_world, score
    if best is None:
        out.reason = "PnP failed on every detected tag"
        return out

    cam_from_world = best
    for _ in range(3):
        err = _tag_errors(cam_from_world, K, obj_ref, img_ref).mean(axis=1)
        thresh = cfg.hypothesis_inlier_px if _ == 0 else cfg.tag_inlier_px
        inl = err < thresh
        if inl.sum() == 0:
            break
        refined = _solve_pnp(obj_ref[inl], img_ref[inl], K)
        if refined is not None:
            cam_from_world = refined

    # classify every frame's detections against this pose; refine once more on all of them
    tag_inliers, corner_keep = [], []
    for f, k in zip(cam.frames, known, strict=True):
        m = np.zeros(len(f.ids), bool)
        keep = np.zeros((len(f.ids), 4), bool)
        if k.any():
            ii = np.flatnonzero(k)
            obj = np.stack([corners_by_id[int(f.ids[i])] for i in ii])
            e = _tag_errors(cam_from_world, K, obj, f.corners_px[ii])
            ok_tag = e.mean(axis=1) < cfg.tag_inlier_px * 2.0
            m[ii] = ok_tag
            keep[ii] = ok_tag[:, None]
        tag_inliers.append(m)
        corner_keep.append(keep)

    if static_scene:
        _temporal_consistency(cam, tag_inliers, corner_keep, cfg.temporal_outlier_px)

    obj_all, img_all = [], []
    for f, m, keep in zip(cam.frames, tag_inliers, corner_keep, strict=True):
        for i in np.flatnonzero(m):
            c = keep[i]
            obj_all.append(corners_by_id[int(f.ids[i])][c])
            img_all.append(f.corners_px[i][c])
    if obj_all:
        refined = _solve_pnp(np.concatenate(obj_all), np.concatenate(img_all), K)
        if refined is not None:
            cam_from_world = refined

    # final per-corner decision at the refined pose
    n_tag_rej = n_corner_rej = 0
    sq = []
    for f, k, m, keep in zip(cam.frames, known, tag_inliers, corner_keep, strict=True):
        if not k.any():
            continue
        ii = np.flatnonzero(k)
        obj = np.stack([corners_by_id[int(f.ids[i])] for i in ii])
        e = _tag_errors(cam_from_world, K, obj, f.corners_px[ii])
        tag_ok = m[ii] & (np.median(e, axis=1) < cfg.tag_inlier_px)
        m[ii] = tag_ok
        c_ok = keep[ii] & (e < cfg.corner_outlier_px) & tag_ok[:, None]
        keep[ii] = c_ok
        n_tag_rej += int((~tag_ok).sum())
        n_corner_rej += int((tag_ok[:, None] & ~c_ok).sum())
        sq.append(e[c_ok] ** 2)
    n_tag_rej += sum(int((~k).sum()) for k in known)

    out.world_from_cam = invert_pose(cam_from_world)
    out.tag_inliers = tag_inliers
    out.corner_keep = corner_keep
    out.n_tags_rejected = n_tag_rej
    out.n_corners_rejected = n_corner_rej
    out.reference_frame = ref
    allsq = np.concatenate(sq) if sq else np.zeros(0)
    out.pnp_rmse_px = float(np.sqrt(allsq.mean())) if allsq.size else float("nan")
    n_kept = int(sum(int(k.sum()) for k in corner_keep))
    if n_kept < cfg.min_corners:
        out.reason = f"only {n_kept} corners agree with the marker map (need {cfg.min_corners})"
    return out


def _temporal_consistency(
    cam: CameraObservations,
    tag_inliers: list[np.ndarray],
    corner_keep: list[np.ndarray],
    max_px: float,
) -> None:
    """Static scene: a corner far from its own median over frames is an outlier (in place)."""
    by_id: dict[int, list[tuple[int, int]]] = {}
    for fi, (f, m) in enumerate(zip(cam.frames, tag_inliers, strict=True)):
        for i in np.flatnonzero(m):
            by_id.setdefault(int(f.ids[i]), []).append((fi, int(i)))
    for members in by_id.values():
        if len(members) < 3:
            continue
        pts = np.stack([cam.frames[fi].corners_px[i] for fi, i in members])  # (n, 4, 2)
        med = np.median(pts, axis=0)
        dev = np.linalg.norm(pts - med, axis=2)  # (n, 4)
        for (fi, i), d in zip(members, dev, strict=True):
            corner_keep[fi][i] &= d < max_px


def camera_intrinsics_ok(intr: PinholeIntrinsics) -> bool:
    vals = np.array([intr.fx, intr.fy, intr.cx, intr.cy], dtype=float)
    return bool(np.all(np.isfinite(vals)) and intr.fx > 0 and intr.fy > 0)
