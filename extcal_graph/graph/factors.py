"""Factor constructors. Reprojection uses GTSAM's built-in projection factor (fast); depth is a
vectorised CustomFactor per (camera, frame) on the measured Z of pixels on known tag planes.

Depth model, camera pose world_from_cam = (R, t), tag plane n.X + d = 0 (world), pixel ray
r = K^-1 [u, v, 1] (r_z = 1, so the ray parameter is Z):  z_pred = -(n.t + d) / ((R^T n) . r),
and the measurement is z_meas = s * z_pred + noise with s the camera's depth scale.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import gtsam
import numpy as np


def huber_sqrt(e: np.ndarray, k: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
    """Residual whose square is 2 * Huber(e), and its derivative d/de (IRLS-free robust cost)."""
    a = np.abs(e)
    outlier = a > k
    out = e.copy()
    d = np.ones_like(e)
    if outlier.any():
        kk = k[outlier] if np.ndim(k) else k
        root = np.sqrt(np.maximum(2.0 * kk * a[outlier] - kk * kk, 1e-24))
        out[outlier] = np.sign(e[outlier]) * root
        d[outlier] = kk / root
    return out, d


def _cross_rows(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross product of (P, 3) arrays (np.cross is slow on small arrays)."""
    out = np.empty_like(b)
    out[:, 0] = a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1]
    out[:, 1] = a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2]
    out[:, 2] = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    return out


@dataclass
class DepthPlaneSamples:
    """Depth samples of one camera grouped by tag plane, with precomputed pixel rays."""

    rays: np.ndarray  # (P, 3), K^-1 [u v 1]
    plane_index: np.ndarray  # (P,) index into normals / offsets
    normals: np.ndarray  # (U, 3) world-frame plane normals
    offsets: np.ndarray  # (U,)
    depth_m: np.ndarray  # (P,)

    @staticmethod
    def from_arrays(
        rays: np.ndarray,
        plane_ids: np.ndarray,
        normals: np.ndarray,
        offsets: np.ndarray,
        depth_m: np.ndarray,
    ) -> DepthPlaneSamples:
        """plane_ids (P,): samples with the same id share one plane (normals/offsets per sample)."""
        _, first, index = np.unique(plane_ids, return_index=True, return_inverse=True)
        return DepthPlaneSamples(
            np.ascontiguousarray(rays, dtype=float),
            index.reshape(-1),
            np.ascontiguousarray(normals[first]),
            np.ascontiguousarray(offsets[first]),
            np.asarray(depth_m, dtype=float),
        )


def depth_plane_residuals(
    world_from_cam: gtsam.Pose3,
    scale: float,
    samples: DepthPlaneSamples,
    want_jacobians: bool,
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    """Unwhitened residuals s*z_pred - z_meas, and Jacobians wrt the pose (P x 6) and scale.

    With GTSAM's retract T * Exp([w, v]): n_c = R^T n becomes n_c - w x n_c and t becomes
    t + R v, so dz/dw = -a (n_c x r) / b^2 and dz/dv = -n_c / b, with a = n.t + d, b = n_c.r.
    """
    R = world_from_cam.rotation().matrix()
    t = world_from_cam.translation()
    nc_u = samples.normals @ R  # (U, 3) rows R^T n
    a_u = samples.normals @ t + samples.offsets
    idx = samples.plane_index
    b = (samples.rays @ nc_u.T)[np.arange(len(idx)), idx]
    b = np.where(np.abs(b) < 1e-9, np.copysign(1e-9, b), b)
    a = a_u[idx]
    z_pred = -a / b
    res = scale * z_pred - samples.depth_m
    if not want_jacobians:
        return res, None, None
    n_c = nc_u[idx]
    H_pose = np.empty((len(idx), 6))
    H_pose[:, :3] = _cross_rows(n_c, samples.rays) * (-scale * a / (b * b))[:, None]
    H_pose[:, 3:] = n_c * (-scale / b)[:, None]
    return res, H_pose, z_pred[:, None]


def _robust_whitened(
    res: np.ndarray, inv_sigma: np.ndarray, huber_k: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(robust whitened residuals, (P, 1) factor turning residual Jacobians into theirs)."""
    robust, d = huber_sqrt(res * inv_sigma, huber_k)
    return robust, (d * inv_sigma)[:, None]


def object_from_cam(
    values: gtsam.Values, pose_key: int, target_key: int | None = None
) -> tuple[gtsam.Pose3, Callable[[np.ndarray], list[np.ndarray]]]:
    """The camera pose in the frame the factor's points live in, and the map from a Jacobian
    wrt that pose to the Jacobians wrt the factor's pose keys (`pose_keys` order).

    Static object: world_from_cam itself. Moving target (or a static tag): C =
    target_from_world * world_from_cam; with right perturbations d/d(world_from_cam) = d/dC
    and d/d(target_from_world) = d/dC Ad(world_from_cam^-1)."""
    world_from_cam = values.atPose3(pose_key)
    if target_key is None:
        return world_from_cam, lambda J: [J]
    C = values.atPose3(target_key).compose(world_from_cam)
    return C, lambda J: [J @ world_from_cam.inverse().AdjointMap(), J]


def pose_keys(pose_key: int, target_key: int | None = None) -> list[int]:
    """The keys of a factor on a camera pose, with the target's pose first when there is one."""
    return [pose_key] if target_key is None else [target_key, pose_key]


def make_depth_factor(
    pose_key: int,
    scale_key: int,
    samples: DepthPlaneSamples,
    sigma_m: np.ndarray,
    huber_k: np.ndarray,
    target_key: int | None = None,
) -> gtsam.CustomFactor:
    """Many depth samples of one camera (or, with target_key, of one view of a moving target:
    planes in the target frame), Huber-robust per sample. Keys: pose_keys(...) + [scale_key]."""
    inv_sigma = 1.0 / np.asarray(sigma_m, dtype=float)

    def error(this: gtsam.CustomFactor, values: gtsam.Values, H: list | None) -> np.ndarray:
        C, chain = object_from_cam(values, pose_key, target_key)
        res, Hc, Hs = depth_plane_residuals(C, values.atDouble(scale_key), samples, H is not None)
        robust, w = _robust_whitened(res, inv_sigma, huber_k)
        if H is not None:
            for i, Hk in enumerate(chain(Hc * w)):
                H[i] = Hk
            H[-1] = Hs * w
        return robust

    n = len(samples.depth_m)
    keys = pose_keys(pose_key, target_key) + [scale_key]
    return gtsam.CustomFactor(gtsam.noiseModel.Unit.Create(n), keys, error)


def projection_noise(
    sigma_px: float | np.ndarray, k: float, loss: str = "huber"
) -> gtsam.noiseModel.Base:
    """Pixel noise (a sigma, isotropic, or a 2x2 covariance in px^2) with a robust loss of
    threshold k (whitened units)."""
    if np.ndim(sigma_px) == 2:
        base = gtsam.noiseModel.Gaussian.Covariance(np.asarray(sigma_px, dtype=float))
    else:
        base = gtsam.noiseModel.Isotropic.Sigma(2, float(sigma_px))
    m = gtsam.noiseModel.mEstimator
    estimator = m.Cauchy.Create(k) if loss == "cauchy" else m.Huber.Create(k)
    return gtsam.noiseModel.Robust.Create(estimator, base)


def lens_projection_noise(
    sigma_px: float, undistort_jacobian: np.ndarray | None, k: float, loss: str = "huber"
) -> gtsam.noiseModel.Base:
    """`projection_noise` of a corner whose detector error is sigma_px per axis in the raw
    (distorted) image, expressed in the ideal pinhole image through its (2, 2) undistortion
    Jacobian J (FrameObservation.undistort_jacobian): covariance sigma^2 J J^T (docs/method.md
    "Lens models"). None: isotropic sigma_px."""
    if undistort_jacobian is None:
        return projection_noise(sigma_px, k, loss)
    J = np.asarray(undistort_jacobian, dtype=float).reshape(2, 2)
    return projection_noise(float(sigma_px) ** 2 * (J @ J.T), k, loss)


def make_projection_factor(
    uv_px: np.ndarray, noise: gtsam.noiseModel.Base, pose_key: int, point_key: int, K: gtsam.Cal3_S2
) -> gtsam.GenericProjectionFactorCal3_S2:
    """Built-in reprojection factor; cheirality does not throw (a point behind the camera
    yields a large constant error instead of aborting the solve)."""
    return gtsam.GenericProjectionFactorCal3_S2(
        np.asarray(uv_px, dtype=float), noise, pose_key, point_key, K, False, False
    )


FactorAdder = Callable[[gtsam.NonlinearFactorGraph, gtsam.Values], None]
