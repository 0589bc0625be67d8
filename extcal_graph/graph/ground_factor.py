"""The floor as a graph factor: a camera's fitted floor plane (its height and tilt above the floor)
against the floor, known (the ground face's plane of the marker map) or a variable (the moving
target's f0 = gtsam.OrientedPlane3 (n_w, d), {x : n_w . x + d = 0}, n_w pointing up, towards the
cameras: `FreeFloor`).

Floor (solve frame = marker map frame): {x : up . x = offset_m}, `up` the unit normal pointing
into the object's side. Camera pose world_from_cam = (R, t) and depth scale s (measured depth =
s * true depth, so a fitted height is s times the true one; normals are unaffected). Predicted in
the camera frame: n_c = R^T up, height h = up . t - offset_m. Residual (3,):
  [e_1 . n_c, e_2 . n_c, s h - h_fit]
with e_1, e_2 orthogonal to the fitted normal (the fit's tilt axes, so the first two entries are
the tilt errors in radians); the noise model is the fit's 3x3 covariance, Huber-robust.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import dataclass, field

import gtsam
import numpy as np

from extcal_graph.floor import FloorFit
from extcal_graph.graph import keys
from extcal_graph.graph.factors import FactorAdder

log = logging.getLogger(__name__)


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


@dataclass
class SolvedFloor:
    """The floor variable after the solve, and what its joint marginals say per camera."""

    normal: np.ndarray  # (3,) unit, up, in the solve world
    offset_m: float  # d of n . x + d = 0
    covariance: np.ndarray | None  # (3, 3) over OrientedPlane3's tangent [b_1, b_2, d]
    sigma_height_m: dict[int, float] = field(default_factory=dict)  # camera height above floor
    sigma_tilt_rad: dict[int, float] = field(default_factory=dict)  # camera vs floor normal

    @property
    def plane(self) -> FloorPlane:
        return FloorPlane(up=self.normal, offset_m=-self.offset_m)


@dataclass
class FreeFloor:
    """The floor as a variable (keys.FLOOR) of the moving target's graph: one floor factor per
    camera whose fit agrees with the most others; `solved` after `on_solved`. `fits` and
    `skipped` (camera index -> fit / reason) are the ground plan's."""

    fits: dict[int, FloorFit]
    skipped: dict[int, str]
    n_cameras: int
    reference: int
    huber_k: float
    max_angle_deg: float
    max_height_diff_m: float
    used: list[int] = field(default_factory=list)  # cameras whose floor factor is in the graph
    solved: SolvedFloor | None = None

    def add_factors(self, graph: gtsam.NonlinearFactorGraph, values: gtsam.Values) -> None:
        """Insert f0 (from the cameras' fits that agree, with the poses in `values`) and one
        floor factor per agreeing camera. A fit that disagrees with the others (a table, a
        platform) is dropped with a reason."""
        self.used = []
        for ci in list(self.skipped):
            if self.skipped[ci].startswith("disagrees"):
                del self.skipped[ci]
        planes = {}
        for ci, fit in self.fits.items():
            x_key, s_key = keys.world_from_cam(ci), keys.depth_scale(ci)
            if not values.exists(x_key):
                continue
            T = values.atPose3(x_key).matrix()
            s = values.atDouble(s_key) if values.exists(s_key) else 1.0
            n = T[:3, :3] @ fit.normal_cam
            planes[ci] = (n, fit.height_m / s - n @ T[:3, 3], T)
        agree = self._consensus(planes)
        if not agree:
            return
        n = np.sum([planes[ci][0] for ci in agree], axis=0)
        n /= np.linalg.norm(n)
        d = float(np.mean([planes[ci][1] for ci in agree]))
        values.insert(keys.FLOOR, gtsam.OrientedPlane3(gtsam.Unit3(n), d))
        for ci in agree:
            s_key = keys.depth_scale(ci) if values.exists(keys.depth_scale(ci)) else None
            graph.add(make_floor_factor(keys.world_from_cam(ci), s_key, self.fits[ci], None,
                                        self.huber_k))  # fmt: skip
        self.used = sorted(agree)

    def _consensus(self, planes: dict) -> list[int]:
        """Cameras whose floor (world) agrees with the most others' (angle, camera height)."""
        best: list[int] = []
        for i, (n_i, d_i, _) in planes.items():
            ok = [
                j
                for j, (n_j, _, T_j) in planes.items()
                if np.degrees(np.arccos(np.clip(n_i @ n_j, -1, 1))) <= self.max_angle_deg
                and abs(n_i @ T_j[:3, 3] + d_i - (planes[j][1] + n_j @ T_j[:3, 3]))
                <= self.max_height_diff_m
            ]
            if len(ok) > len(best) or (len(ok) == len(best) and i == self.reference):
                best = ok
        if len(planes) >= 2 and len(best) < 2:
            for ci in planes:
                self.skipped[ci] = (
                    "disagrees with every other camera's floor (no two cameras see the same "
                    "floor plane): check ground.floor.* and that the floor is in view"
                )
            return []
        n_b, d_b, _ = planes[best[0]]
        for ci in planes:
            if ci not in best:
                n_i, d_i, T = planes[ci]
                ang = np.degrees(np.arccos(np.clip(n_b @ n_i, -1, 1)))
                dh = (n_b @ T[:3, 3] + d_b) - (n_i @ T[:3, 3] + d_i)
                self.skipped[ci] = (
                    f"disagrees with the floor of {len(best)} other cameras by {ang:.1f} deg / "
                    f"{1e3 * abs(dh):.0f} mm (max {self.max_angle_deg} deg, "
                    f"{1e3 * self.max_height_diff_m:.0f} mm): a table or platform?"
                )
        return best

    def on_solved(self, graph: gtsam.NonlinearFactorGraph, values: gtsam.Values) -> None:
        """Read f0 and the joint marginals of (camera, floor): each camera's height and tilt
        sigma relative to the floor (the gauge, the reference camera, cancels out)."""
        if not values.exists(keys.FLOOR):
            self.solved = None
            return
        p = values.atOrientedPlane3(keys.FLOOR)
        n = np.asarray(p.normal().point3(), dtype=float)
        B = np.asarray(p.normal().basis(), dtype=float)
        solved = SolvedFloor(n, float(p.distance()), None)
        try:
            marg = gtsam.Marginals(graph, values)
            solved.covariance = np.asarray(marg.marginalCovariance(keys.FLOOR))
            for ci in range(self.n_cameras):
                x, f = keys.world_from_cam(ci), keys.FLOOR
                if not values.exists(x):
                    continue
                jm = marg.jointMarginalCovariance(gtsam.KeyVector([x, f]))
                C = np.block([[jm.at(x, x), jm.at(x, f)], [jm.at(f, x), jm.at(f, f)]])
                T = values.atPose3(x).matrix()
                R, t = T[:3, :3], T[:3, 3]
                n_c = R.T @ n
                J_h = np.concatenate([np.zeros(3), n_c, t @ B, [1.0]])
                solved.sigma_height_m[ci] = float(np.sqrt(max(J_h @ C @ J_h, 0.0)))
                var = []
                for e in np.linalg.svd(n_c[None, :])[2][1:]:  # two axes orthogonal to n_c
                    J_t = np.concatenate([np.cross(e, n_c), np.zeros(3), e @ R.T @ B, [0.0]])
                    var.append(J_t @ C @ J_t)
                solved.sigma_tilt_rad[ci] = float(np.sqrt(max(np.mean(var), 0.0)))
        except (RuntimeError, IndexError) as exc:
            log.warning("floor marginals failed: %s", str(exc).splitlines()[0][:200])
        self.solved = solved
