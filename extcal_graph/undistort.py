"""Undistort detected corners so the graph can project them with a plain pinhole model.

The corners are moved into the ideal image of a pinhole camera with the same K and zero
distortion (OpenCV plumb_bob [k1 k2 p1 p2 k3]); pixel centres stay at integer coordinates.
"""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np

from extcal_graph.camera import PinholeIntrinsics

# OpenCV's default runs 5 fixed iterations: with k1 = -0.2 on a 1920 px wide, fx = 1066 camera
# that leaves 0.18 px at the image corner. Iterate until the reprojection moves < 1e-9 px.
UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-9)
# Beyond the radius where the polynomial folds back the model cannot be inverted; such points
# come back as NaN (checked by re-distorting them).
MAX_ROUND_TRIP_PX = 0.01


def ideal_pinhole(intrinsics: PinholeIntrinsics) -> PinholeIntrinsics:
    """The same camera without distortion: the model undistorted corners live in."""
    return dataclasses.replace(intrinsics, distortion=np.zeros(5))


def undistort_corners_px(corners_px: np.ndarray, intrinsics: PinholeIntrinsics) -> np.ndarray:
    """Pixels (..., 2) in the distorted image -> pixels (..., 2) of the ideal pinhole with the
    same K. Rectified intrinsics (all-zero distortion) return an unchanged copy. Points where
    the distortion model cannot be inverted (re-distorting misses by > MAX_ROUND_TRIP_PX) are NaN.
    """
    pts = np.asarray(corners_px, dtype=np.float64)
    if pts.shape[-1] != 2:
        raise ValueError(f"corners must have a last axis of 2 (u, v), got shape {pts.shape}")
    if intrinsics.is_rectified or pts.size == 0:
        return pts.copy()
    flat = np.ascontiguousarray(pts.reshape(-1, 1, 2))
    K = intrinsics.K
    dist = np.asarray(intrinsics.distortion, dtype=np.float64).reshape(-1)
    out = cv2.undistortPoints(flat, K, dist, R=None, P=K, criteria=UNDISTORT_CRITERIA)
    out = out.reshape(pts.shape)
    miss = np.linalg.norm(distort_pixels(out, intrinsics) - pts, axis=-1)
    out[~(miss <= MAX_ROUND_TRIP_PX)] = np.nan
    return out


def distort_pixels(ideal_px: np.ndarray, intrinsics: PinholeIntrinsics) -> np.ndarray:
    """Inverse of `undistort_corners_px`: ideal pinhole pixels (..., 2) -> distorted pixels."""
    pts = np.asarray(ideal_px, dtype=np.float64)
    if intrinsics.is_rectified or pts.size == 0:
        return pts.copy()
    xy = (pts.reshape(-1, 2) - [intrinsics.cx, intrinsics.cy]) / [intrinsics.fx, intrinsics.fy]
    rays = np.column_stack([xy, np.ones(len(xy))])
    out, _ = cv2.projectPoints(
        rays, np.zeros(3), np.zeros(3), intrinsics.K, np.asarray(intrinsics.distortion, float)
    )
    return out.reshape(pts.shape)
