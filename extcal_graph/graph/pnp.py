"""PnP helpers shared by both initialisers: one camera's pose from tag corners (SQPnP + LM),
the two IPPE hypotheses of one planar tag, per-corner reprojection errors, and one view's pose
of a moving target with its corner inliers."""

from __future__ import annotations

import cv2
import numpy as np

from extcal_graph.geometry import invert_pose, make_pose, pinhole_pixels, transform_points


def about_centroid(obj: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N, 1, 3) points relative to their centroid, for OpenCV, and local_from_world (the shift):
    a pose solved for them times local_from_world is the pose for the original points."""
    obj = np.asarray(obj, dtype=np.float64).reshape(-1, 3)
    centre = obj.mean(axis=0)
    return np.ascontiguousarray(obj - centre).reshape(-1, 1, 3), make_pose(np.eye(3), -centre)


def solve_pnp(obj: np.ndarray, img: np.ndarray, K: np.ndarray) -> np.ndarray | None:
    """cam_from_world by SQPnP + LM refinement over all given correspondences; None when the
    points cannot determine a pose."""
    # relative to their centroid: OpenCV 5.1's SQPnP misses the pose of one tag on an
    # axis-aligned plane off the origin (~0.6 % of single box tags, tests/test_properties.py)
    obj, local_from_world = about_centroid(obj)
    img = np.ascontiguousarray(img, dtype=np.float64).reshape(-1, 1, 2)
    try:
        ok, rvec, tvec = cv2.solvePnP(obj, img, K, None, flags=cv2.SOLVEPNP_SQPNP)
        if not ok:
            return None
        rvec, tvec = cv2.solvePnPRefineLM(obj, img, K, None, rvec, tvec)
    except cv2.error:  # degenerate input (e.g. 2 distinct points repeated): SQPnP asserts
        return None
    R, _ = cv2.Rodrigues(rvec)
    return make_pose(R, tvec.reshape(3)) @ local_from_world


def single_tag_hypotheses(obj4: np.ndarray, img4: np.ndarray, K: np.ndarray) -> list[np.ndarray]:
    """Both IPPE solutions for one planar tag (the ambiguity is resolved by the other tags)."""
    # OpenCV 5.1's IPPE returns wrong poses (errors of ~100 px) for points on an axis-aligned
    # plane off the origin, e.g. the box's top tag (z = 0.3, normal +z): solve with the corners
    # relative to the tag centre, then move the poses back (tests/test_properties.py).
    obj, local_from_world = about_centroid(obj4)
    try:
        n, rvecs, tvecs, _ = cv2.solvePnPGeneric(
            obj,
            np.ascontiguousarray(img4, dtype=np.float64).reshape(-1, 1, 2),
            K,
            None,
            flags=cv2.SOLVEPNP_IPPE,
        )
    except cv2.error:
        return []
    poses = [make_pose(cv2.Rodrigues(r)[0], t.reshape(3)) @ local_from_world
             for r, t in zip(rvecs, tvecs, strict=True)]  # fmt: skip
    poses = [p for p in poses if np.all(np.isfinite(p))]
    if not poses:  # IPPE gives NaN for an exactly fronto-parallel view
        p = solve_pnp(obj4, img4, K)
        poses = [] if p is None else [p]
    return poses


def tag_errors(
    cam_from_world: np.ndarray, K: np.ndarray, obj: np.ndarray, img: np.ndarray
) -> np.ndarray:
    """(M, 4) corner reprojection errors in px; inf for corners behind the camera."""
    pc = transform_points(cam_from_world, obj.reshape(-1, 3))
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = pinhole_pixels(K, pc)
    err = np.linalg.norm(uv - img.reshape(-1, 2), axis=1)
    err[~(pc[:, 2] > 1e-6)] = np.inf
    err[~np.isfinite(err)] = np.inf
    return err.reshape(-1, 4)


def view_pose(
    ids: np.ndarray,
    corners_px: np.ndarray,
    corners_by_id: dict[int, np.ndarray],
    K: np.ndarray,
    inlier_px: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
    """(target_from_cam, known ids, their corners, (M, 4) corner keep mask) of one view of a
    moving target, or None.

    All corners at once first (IPPE when they are coplanar, as on a board; SQPnP otherwise);
    per-tag hypotheses only when that fit leaves corners unexplained (a misread tag)."""
    known = np.array([int(i) in corners_by_id for i in ids], dtype=bool)
    if not known.any():
        return None
    ids, corners_px = ids[known], corners_px[known]
    obj = np.stack([corners_by_id[int(i)] for i in ids])
    pts = obj.reshape(-1, 3)
    centred = pts - pts.mean(axis=0)
    planar = np.linalg.svd(centred, compute_uv=False)[-1] < 1e-6 * max(1.0, len(pts))
    best = None
    try:
        flag = cv2.SOLVEPNP_IPPE if planar else cv2.SOLVEPNP_SQPNP
        ok, rvec, tvec = cv2.solvePnP(
            np.ascontiguousarray(pts.reshape(-1, 1, 3)),
            np.ascontiguousarray(corners_px.reshape(-1, 1, 2)),
            K,
            None,
            flags=flag,
        )
        if ok:
            best = make_pose(cv2.Rodrigues(rvec)[0], tvec.reshape(3))
    except cv2.error:
        best = None
    if best is None or not np.all(tag_errors(best, K, obj, corners_px) < inlier_px):
        best_n = -1
        for h in range(len(ids)):
            for cfw in single_tag_hypotheses(obj[h], corners_px[h], K):
                n = int((tag_errors(cfw, K, obj, corners_px) < 4 * inlier_px).sum())
                if n > best_n:
                    best, best_n = cfw, n
        if best is None:
            return None
        for thr in (4 * inlier_px, inlier_px):
            keep = tag_errors(best, K, obj, corners_px) < thr
            if keep.sum() < 4:
                return None
            refined = solve_pnp(obj[keep], corners_px[keep], K)
            if refined is not None:
                best = refined
    keep = tag_errors(best, K, obj, corners_px) < inlier_px
    if keep.sum() < 4:
        return None
    return invert_pose(best), ids, corners_px, keep
