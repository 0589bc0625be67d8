"""Undistort detected corners so the graph can project them with a plain pinhole model.

The corners are moved into the ideal image of a pinhole camera with the same K and zero
distortion; pixel centres stay at integer coordinates. Lens models (camera.LENS_MODELS):
"pinhole" (OpenCV plumb_bob [k1 k2 p1 p2 k3], cv2.undistortPoints / cv2.projectPoints),
"equidistant" (cv2.fisheye [k1 k2 k3 k4], cv2.fisheye.undistortPoints / projectPoints) and
"omni" (Mei, cv2.omnidir [k1 k2 p1 p2] and xi, cv2.omnidir.undistortPoints / projectPoints).

The ideal image stretches a fisheye's periphery (pinhole radius f tan(theta) against the lens'
f theta_d), so a corner's pixel error grows there: `undistort_jacobians` gives the local
d(ideal px) / d(raw px) and `directional_scale` the factor on a detector sigma along a direction.
"""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np

from extcal_graph.camera import LENS_EQUIDISTANT, LENS_OMNI, LENS_PINHOLE, PinholeIntrinsics

# OpenCV's default runs 5 fixed iterations: with k1 = -0.2 on a 1920 px wide, fx = 1066 camera
# that leaves 0.18 px at the image corner. Iterate until the reprojection moves < 1e-9 px.
UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-9)
# Beyond the radius where the polynomial folds back the model cannot be inverted; such points
# come back as NaN (checked by re-distorting them).
MAX_ROUND_TRIP_PX = 0.01
# Rays farther than this from the optical axis have no usable place in a pinhole image (radius
# f tan(theta): 11.4 f at 85 deg, a 0.2 px corner error becomes ~26 px radially there): NaN.
MAX_PINHOLE_ANGLE_DEG = 85.0
# Step of the central differences of `undistort_jacobians`, ideal pixels.
_JACOBIAN_STEP_PX = 1e-3


def ideal_pinhole(intrinsics: PinholeIntrinsics) -> PinholeIntrinsics:
    """The same camera without distortion: the model undistorted corners live in."""
    return dataclasses.replace(intrinsics, distortion=np.zeros(5), lens=LENS_PINHOLE)


def undistort_corners_px(corners_px: np.ndarray, intrinsics: PinholeIntrinsics) -> np.ndarray:
    """Pixels (..., 2) in the distorted image -> pixels (..., 2) of the ideal pinhole with the
    same K. Rectified intrinsics (all-zero pinhole distortion) return an unchanged copy. Points
    where the lens model cannot be inverted (re-distorting misses by > MAX_ROUND_TRIP_PX) or
    whose ray is more than MAX_PINHOLE_ANGLE_DEG off the axis are NaN.
    """
    pts = np.asarray(corners_px, dtype=np.float64)
    if pts.shape[-1] != 2:
        raise ValueError(f"corners must have a last axis of 2 (u, v), got shape {pts.shape}")
    if intrinsics.is_rectified or pts.size == 0:
        return pts.copy()
    flat = np.ascontiguousarray(pts.reshape(-1, 1, 2))
    K = intrinsics.K
    dist = np.asarray(intrinsics.distortion, dtype=np.float64).reshape(-1)
    if intrinsics.lens == LENS_EQUIDISTANT:
        out = cv2.fisheye.undistortPoints(
            flat, K, dist.reshape(4, 1), R=np.eye(3), P=K, criteria=UNDISTORT_CRITERIA
        )
    elif intrinsics.lens == LENS_OMNI:
        xy = cv2.omnidir.undistortPoints(
            flat.reshape(1, -1, 2), K, dist[:4].reshape(1, 4), np.array([[dist[4]]]), np.eye(3)
        ).reshape(-1, 2)
        out = xy * [intrinsics.fx, intrinsics.fy] + [intrinsics.cx, intrinsics.cy]
    else:
        out = cv2.undistortPoints(flat, K, dist, R=None, P=K, criteria=UNDISTORT_CRITERIA)
    out = out.reshape(pts.shape)
    miss = np.linalg.norm(distort_pixels(out, intrinsics) - pts, axis=-1)
    xy = (out - [intrinsics.cx, intrinsics.cy]) / [intrinsics.fx, intrinsics.fy]
    wide = np.linalg.norm(xy, axis=-1) > np.tan(np.radians(MAX_PINHOLE_ANGLE_DEG))
    out[~(miss <= MAX_ROUND_TRIP_PX) | wide] = np.nan
    return out


def distort_pixels(ideal_px: np.ndarray, intrinsics: PinholeIntrinsics) -> np.ndarray:
    """Inverse of `undistort_corners_px`: ideal pinhole pixels (..., 2) -> distorted pixels."""
    pts = np.asarray(ideal_px, dtype=np.float64)
    if intrinsics.is_rectified or pts.size == 0:
        return pts.copy()
    xy = (pts.reshape(-1, 2) - [intrinsics.cx, intrinsics.cy]) / [intrinsics.fx, intrinsics.fy]
    rays = np.column_stack([xy, np.ones(len(xy))])
    dist = np.asarray(intrinsics.distortion, float)
    if intrinsics.lens == LENS_EQUIDISTANT:
        out, _ = cv2.fisheye.projectPoints(
            rays.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), intrinsics.K, dist.reshape(4, 1)
        )
    elif intrinsics.lens == LENS_OMNI:
        out, _ = cv2.omnidir.projectPoints(
            rays.reshape(1, -1, 3), np.zeros(3), np.zeros(3), intrinsics.K, float(dist[4]),
            dist[:4].reshape(1, 4),
        )  # fmt: skip
    else:
        out, _ = cv2.projectPoints(rays, np.zeros(3), np.zeros(3), intrinsics.K, dist)
    return out.reshape(pts.shape)


def undistort_jacobians(ideal_px: np.ndarray, intrinsics: PinholeIntrinsics) -> np.ndarray:
    """(..., 2, 2) d(ideal pinhole px) / d(raw image px) at ideal pixels (..., 2): the inverse of
    the distortion's Jacobian (central differences of `distort_pixels`). Identity for rectified
    intrinsics; NaN where the point is NaN."""
    pts = np.asarray(ideal_px, dtype=np.float64)
    shape = pts.shape[:-1]
    if intrinsics.is_rectified or pts.size == 0:
        return np.broadcast_to(np.eye(2), shape + (2, 2)).copy()
    flat = pts.reshape(-1, 2)
    h = _JACOBIAN_STEP_PX
    cols = []
    for step in (np.array([h, 0.0]), np.array([0.0, h])):
        plus = distort_pixels(flat + step, intrinsics)
        minus = distort_pixels(flat - step, intrinsics)
        cols.append((plus - minus) / (2.0 * h))
    d_raw_d_ideal = np.stack(cols, axis=-1)  # (N, 2, 2): [d raw_i / d ideal_j]
    out = np.full_like(d_raw_d_ideal, np.nan)
    ok = np.all(np.isfinite(d_raw_d_ideal), axis=(1, 2))
    ok[ok] = np.abs(np.linalg.det(d_raw_d_ideal[ok])) > 1e-12
    out[ok] = np.linalg.inv(d_raw_d_ideal[ok])
    return out.reshape(shape + (2, 2))


def directional_scale(jacobians: np.ndarray, unit_dir: np.ndarray) -> np.ndarray:
    """(...,) factor on an isotropic raw-image sigma for the error of the ideal point projected
    on unit_dir (..., 2): |J^T n| (the standard deviation of n . (J e) for e ~ N(0, I))."""
    J = np.asarray(jacobians, dtype=float)
    n = np.asarray(unit_dir, dtype=float)
    return np.linalg.norm(np.einsum("...ji,...j->...i", J, n), axis=-1)
