"""Rigid-transform helpers on 4x4 numpy matrices. Naming: `a_from_b` maps points in b to a."""

from __future__ import annotations

import numpy as np


def make_pose(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.asarray(t, dtype=float).reshape(3)
    return T


def invert_pose(a_from_b: np.ndarray) -> np.ndarray:
    R = a_from_b[:3, :3]
    t = a_from_b[:3, 3]
    return make_pose(R.T, -R.T @ t)


def transform_points(a_from_b: np.ndarray, points_b: np.ndarray) -> np.ndarray:
    """Apply a 4x4 transform to (..., 3) points."""
    pts = np.asarray(points_b, dtype=float)
    return pts @ a_from_b[:3, :3].T + a_from_b[:3, 3]


def rodrigues(rotvec: np.ndarray) -> np.ndarray:
    """Rotation matrix of an axis-angle vector (radians)."""
    rv = np.asarray(rotvec, dtype=float).reshape(3)
    theta = float(np.linalg.norm(rv))
    if theta < 1e-12:
        return np.eye(3) + skew(rv)
    k = rv / theta
    Kx = skew(k)
    return np.eye(3) + np.sin(theta) * Kx + (1.0 - np.cos(theta)) * (Kx @ Kx)


def rotation_angle_deg(R: np.ndarray) -> float:
    """Angle of a rotation matrix in degrees (robust near 0 and 180)."""
    c = (np.trace(R) - 1.0) / 2.0
    s = np.linalg.norm(np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])) / 2.0
    return float(np.degrees(np.arctan2(s, c)))


def skew(v: np.ndarray) -> np.ndarray:
    x, y, z = np.asarray(v, dtype=float).reshape(3)
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray) -> np.ndarray:
    """world_from_cam for a camera (x right, y down, z forward) at `eye` looking at `target`."""
    eye = np.asarray(eye, dtype=float)
    z = np.asarray(target, dtype=float) - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, dtype=float))
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return make_pose(np.column_stack([x, y, z]), eye)


def pose_error(
    world_from_cam_est: np.ndarray, world_from_cam_true: np.ndarray
) -> tuple[float, float]:
    """(rotation error deg, translation error m) between an estimate and the truth."""
    dR = world_from_cam_est[:3, :3].T @ world_from_cam_true[:3, :3]
    dt = world_from_cam_est[:3, 3] - world_from_cam_true[:3, 3]
    return rotation_angle_deg(dR), float(np.linalg.norm(dt))


def pinhole_pixels(K: np.ndarray, points_cam: np.ndarray) -> np.ndarray:
    """Pinhole projection (no distortion, no skew) of (N, 3) camera-frame points to (N, 2) px."""
    pc = np.asarray(points_cam, dtype=float)
    return pc[:, :2] / pc[:, 2:3] * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]


def project_points(
    K: np.ndarray, cam_from_world: np.ndarray, points_world: np.ndarray
) -> np.ndarray:
    """Pinhole projection (no distortion) of (N, 3) world points; returns (N, 2) pixels."""
    return pinhole_pixels(K, transform_points(cam_from_world, points_world))


def pixels_and_pose_jacobians(
    world_from_cam: np.ndarray,
    K: np.ndarray,
    points_world: np.ndarray,
    min_z: float = 1e-6,
    jacobians: bool = True,
) -> tuple[np.ndarray, np.ndarray | None]:
    """(N, 2) pinhole pixels of world points and (N, 2, 6) their derivative wrt the camera
    pose in GTSAM's tangent [w, v] (right perturbation world_from_cam * Exp(xi)).

    p_c = R^T (p - t); with R' = R Exp(w), t' = t + R v: d p_c = p_c x w - v. Points with
    z < min_z are clamped there (a point behind the camera: large, finite values)."""
    R, t = world_from_cam[:3, :3], world_from_cam[:3, 3]
    pc = (np.asarray(points_world, dtype=float) - t) @ R
    z = np.maximum(pc[:, 2], min_z)
    iz = 1.0 / z
    fx, fy = K[0, 0], K[1, 1]
    uv = np.column_stack([fx * pc[:, 0] * iz + K[0, 2], fy * pc[:, 1] * iz + K[1, 2]])
    if not jacobians:
        return uv, None
    du = np.zeros((len(pc), 2, 3))
    du[:, 0, 0] = fx * iz
    du[:, 0, 2] = -fx * pc[:, 0] * iz * iz
    du[:, 1, 1] = fy * iz
    du[:, 1, 2] = -fy * pc[:, 1] * iz * iz
    sk = np.zeros((len(pc), 3, 3))
    sk[:, 0, 1], sk[:, 0, 2] = -pc[:, 2], pc[:, 1]
    sk[:, 1, 0], sk[:, 1, 2] = pc[:, 2], -pc[:, 0]
    sk[:, 2, 0], sk[:, 2, 1] = -pc[:, 1], pc[:, 0]
    return uv, np.concatenate([du @ sk, -du], axis=2)


EDGE_REFERENCE_PX = 100.0  # the edge length at which an edge row's error scale is 1


def tag_edges(uv_px: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """((4, 2) unit image normals, (4,) lengths in px) of a tag's edges, edge e running from
    corner e to corner e + 1 (TL TR BR BL): n = [-t_y, t_x] / |t|, the convention of every row."""
    uv = np.asarray(uv_px, dtype=float)
    t = uv[_NEXT_CORNER if len(uv) == 4 else np.arange(1, len(uv) + 1) % len(uv)] - uv
    length = np.hypot(t[:, 0], t[:, 1])
    normals = np.empty_like(t)
    normals[:, 0], normals[:, 1] = -t[:, 1], t[:, 0]
    return normals / np.maximum(length, 1e-9)[:, None], length


_NEXT_CORNER = np.array([1, 2, 3, 0])


def edge_scale(length_px: np.ndarray | float, exponent: float = 0.5) -> np.ndarray:
    """The known error scale of an edge row: (L / EDGE_REFERENCE_PX)^-exponent, L >= 1 px."""
    return (np.maximum(length_px, 1.0) / EDGE_REFERENCE_PX) ** -exponent
