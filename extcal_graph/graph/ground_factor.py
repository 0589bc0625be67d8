"""The floor as a graph factor: a camera's fitted floor plane (its height and tilt above the floor)
against the floor, known (the ground face's plane of the marker map) or a variable (the moving
target's f0 = gtsam.OrientedPlane3 (n_w, d), {x : n_w . x + d = 0}).

Floor (solve frame = marker map frame): {x : up . x = offset_m}, `up` the unit normal pointing
into the object's side. Camera pose world_from_cam = (R, t) and depth scale s (measured depth =
s * true depth, so a fitted height is s times the true one; normals are unaffected). Predicted in
the camera frame: n_c = R^T up, height h = up . t - offset_m. Residual (3,):
  [e_1 . n_c, e_2 . n_c, s h - h_fit]
with e_1, e_2 orthogonal to the fitted normal (the fit's tilt axes, so the first two entries are
the tilt errors in radians); the noise model is the fit's 3x3 covariance, Huber-robust.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import gtsam
import numpy as np

from extcal_graph.floor import FloorFit
from extcal_graph.graph import keys
from extcal_graph.graph.factors import FactorAdder


@dataclass(frozen=True)
class FloorPlane:
    """The floor in the solve frame: {x : up . x = offset_m}, up a unit vector."""

    up: np.ndarray
    offset_m: float

    def height_of(self, world_from_cam: np.ndarray) -> float:
        return float(self.up @ world_from_cam[:3, 3] - self.offset_m)


def floor_residual(
    world_from_cam: gtsam.Pose3,
    scale: float,
    fit: FloorFit,
    plane: FloorPlane,
    want_jacobians: bool = False,
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    """Unwhitened residual (3,) and its Jacobians wrt the pose (3 x 6) and the scale (3 x 1).

    GTSAM's retract T * Exp([w, v]): n_c becomes n_c + n_c x w, so d(e . n_c)/dw = (e x n_c)^T;
    t becomes t + R v, so dh/dv = (R^T up)^T = n_c^T.
    """
    R = world_from_cam.rotation().matrix()
    t = np.asarray(world_from_cam.translation(), dtype=float)
    n_c = R.T @ plane.up
    h = float(plane.up @ t - plane.offset_m)
    e1, e2 = fit.basis_cam
    res = np.array([e1 @ n_c, e2 @ n_c, scale * h - fit.height_m])
    if not want_jacobians:
        return res, None, None
    H_pose = np.zeros((3, 6))
    H_pose[0, :3] = np.cross(e1, n_c)
    H_pose[1, :3] = np.cross(e2, n_c)
    H_pose[2, 3:] = scale * n_c
    H_scale = np.array([[0.0], [0.0], [h]])
    return res, H_pose, H_scale


def floor_noise(fit: FloorFit, huber_k: float | None) -> gtsam.noiseModel.Base:
    """The fit's 3x3 covariance [tilt_1, tilt_2, height], Huber-robust when huber_k is set."""
    noise: gtsam.noiseModel.Base = gtsam.noiseModel.Gaussian.Covariance(np.asarray(fit.covariance))
    if huber_k:
        noise = gtsam.noiseModel.Robust.Create(
            gtsam.noiseModel.mEstimator.Huber.Create(huber_k), noise
        )
    return noise


def floor_plane_residual(
    world_from_cam: gtsam.Pose3,
    scale: float,
    plane: gtsam.OrientedPlane3,
    fit: FloorFit,
    want_jacobians: bool = False,
) -> tuple[np.ndarray, list[np.ndarray] | None]:
    """Unwhitened residual (3,) and Jacobians wrt the pose (3x6), the scale (3x1), the plane
    (3x3). Plane retract: n -> n + B v[:2] (B = n.basis()), d -> d + v[2]; residual and pose,
    scale Jacobians: `floor_residual` of the floor {x : n . x = -d}."""
    n_w = np.asarray(plane.normal().point3(), dtype=float)
    floor = FloorPlane(up=n_w, offset_m=-float(plane.distance()))
    res, H_pose, H_scale = floor_residual(world_from_cam, scale, fit, floor, want_jacobians)
    if not want_jacobians:
        return res, None
    R = world_from_cam.rotation().matrix()
    t = np.asarray(world_from_cam.translation(), dtype=float)
    e1, e2 = fit.basis_cam
    B = np.asarray(plane.normal().basis(), dtype=float)  # (3, 2)
    H_plane = np.zeros((3, 3))
    H_plane[0, :2] = e1 @ R.T @ B
    H_plane[1, :2] = e2 @ R.T @ B
    H_plane[2, :2] = scale * (t @ B)
    H_plane[2, 2] = scale
    return res, [H_pose, H_scale, H_plane]


def make_floor_factor(
    pose_key: int,
    scale_key: int | None,
    fit: FloorFit,
    plane: FloorPlane | None,
    huber_k: float | None = 3.0,
) -> gtsam.CustomFactor:
    """One 3-dimensional factor on a camera pose (and its depth scale, when it has one). The
    floor is `plane` when it is known (the static object's ground face), else the variable
    keys.FLOOR (a moving target: the floor is solved with the cameras)."""
    noise = floor_noise(fit, huber_k)

    def error(this: gtsam.CustomFactor, values: gtsam.Values, H: list | None) -> np.ndarray:
        pose = values.atPose3(pose_key)
        s = values.atDouble(scale_key) if scale_key is not None else 1.0
        if plane is not None:
            res, Hp, Hs = floor_residual(pose, s, fit, plane, H is not None)
            J = [Hp, Hs]
        else:
            floor = values.atOrientedPlane3(keys.FLOOR)
            res, J = floor_plane_residual(pose, s, floor, fit, H is not None)
        if H is not None:
            H[0] = J[0]
            if scale_key is not None:
                H[1] = J[1]
            if plane is None:
                H[len(key_list) - 1] = J[2]
        return res

    key_list = [pose_key] if scale_key is None else [pose_key, scale_key]
    if plane is None:
        key_list.append(keys.FLOOR)
    return gtsam.CustomFactor(noise, key_list, error)


def floor_factor_adders(
    fits: Mapping[int, FloorFit], plane: FloorPlane, huber_k: float | None = 3.0
) -> list[FactorAdder]:
    """`extra_factors` for calibrate_observations: one floor factor per camera index with a fit.

    A camera that is not in the graph is skipped; the factor also binds the camera's depth scale
    s<i> when the graph estimates one (floor heights are measured in that camera's depth).
    """

    def adder(ci: int, fit: FloorFit) -> FactorAdder:
        def add(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values) -> None:
            if not values.exists(keys.world_from_cam(ci)):
                return
            scale_key = keys.depth_scale(ci) if values.exists(keys.depth_scale(ci)) else None
            graph.add(make_floor_factor(keys.world_from_cam(ci), scale_key, fit, plane, huber_k))

        return add

    return [adder(ci, fit) for ci, fit in sorted(fits.items())]
