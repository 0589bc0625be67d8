"""Ground alignment in the moving-target mode: the floor seen in every camera's depth becomes one
floor-plane variable of the moving graph, and the result is re-expressed in a ground frame.

Flow (docs/ground.md, "Moving target"): `plan_moving_ground` (floor fit per camera, no expected
plane: the target's pixels and box are masked with the view's PnP) -> calibrate_moving with
`plan.add_factors` / `plan.on_solved` -> `finish_moving_ground` (ground world, report).

Floor variable f0 = gtsam.OrientedPlane3 (n_w, d) in the solve world (the reference camera, or
the target at the reference frame): {x : n_w . x + d = 0}, n_w pointing up (towards the
cameras). Per camera with a fit, a CustomFactor on (x<i>, [s<i>], f0), world_from_cam = (R, t):
n_c = R^T n_w, h = n_w . t + d, residual [e_1 . n_c, e_2 . n_c, s h - h_fit]: the static
object's floor factor (graph/ground_factor.py, `make_floor_factor` with the plane a variable).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, field

import gtsam
import numpy as np

from extcal_graph.floor import (
    FloorFit,
    fit_floor_without_prior,
    object_box,
    object_pixel_mask,
    record_floor_result,
)
from extcal_graph.graph import keys
from extcal_graph.graph.ground_factor import make_floor_factor
from extcal_graph.graph.moving import MovingConfig
from extcal_graph.graph.pnp import view_pose
from extcal_graph.graph.result import CalibrationResult
from extcal_graph.ground import (
    CameraGround,
    GroundConfig,
    GroundReport,
    WorldFrame,
    floor_check,
    realign_result,
)
from extcal_graph.ground_frame import camera_attitude, floor_world_from_frame, parse_up
from extcal_graph.markers import MarkerMap
from extcal_graph.observations import CameraObservations

log = logging.getLogger(__name__)

YAW_RULE_MOVING = (
    "world +X (+Y when up is +-X) is the reference camera's x axis projected onto the floor; its "
    "optical axis (z) is used instead when its x axis is within 45 deg of vertical"
)


@dataclass
class SolvedFloor:
    """The floor variable after the solve, and what its joint marginals say per camera."""

    normal: np.ndarray  # (3,) unit, up, in the solve world
    offset_m: float  # d of n . x + d = 0
    covariance: np.ndarray | None  # (3, 3) over OrientedPlane3's tangent [b_1, b_2, d]
    sigma_height_m: dict[int, float] = field(default_factory=dict)  # camera height above floor
    sigma_tilt_rad: dict[int, float] = field(default_factory=dict)  # camera vs floor normal


@dataclass
class MovingGroundPlan:
    """Floor fits per camera and the hooks that put the floor into the moving graph."""

    up: str
    camera_names: list[str]
    reference: int
    reference_frame: int | None
    huber_k: float
    max_angle_deg: float
    max_height_diff_m: float
    floor_fits: dict[int, FloorFit] = field(default_factory=dict)
    floor_skipped: dict[int, str] = field(default_factory=dict)
    used: list[int] = field(default_factory=list)  # cameras whose floor factor is in the graph
    solved: SolvedFloor | None = None
    enabled: bool = True
    reason: str = ""

    @property
    def extra_factors(self) -> list:
        return [self.add_factors] if self.enabled and self.floor_fits else []

    def add_factors(self, graph: gtsam.NonlinearFactorGraph, values: gtsam.Values) -> None:
        """Insert f0 (from the cameras' fits that agree, with the poses in `values`) and one
        floor factor per agreeing camera. A fit that disagrees with the others (a table, a
        platform) is dropped with a reason."""
        self.used = []
        for ci in list(self.floor_skipped):
            if self.floor_skipped[ci].startswith("disagrees"):
                del self.floor_skipped[ci]
        planes = {}
        for ci, fit in self.floor_fits.items():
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
            fit = self.floor_fits[ci]
            graph.add(make_floor_factor(keys.world_from_cam(ci), s_key, fit, None, self.huber_k))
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
                self.floor_skipped[ci] = (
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
                self.floor_skipped[ci] = (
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
            for ci in range(len(self.camera_names)):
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


def plan_moving_ground(
    observations: Sequence[CameraObservations],
    target: MarkerMap,
    cfg: GroundConfig,
    moving_cfg: MovingConfig,
) -> MovingGroundPlan:
    """Fit the floor in each camera's depth map (verify_depth_m) with no expected plane; the
    target in that frame is masked (its box's silhouette from the view's PnP, and its box in
    3D). A disabled plan (no-op hooks) when ground.auto_align is off."""
    parse_up(cfg.up)
    names = [o.name for o in observations]
    ref = names.index(moving_cfg.reference_camera) if moving_cfg.reference_camera else 0
    fcfg = cfg.floor
    plan = MovingGroundPlan(cfg.up, names, ref, moving_cfg.reference_frame, fcfg.huber_k,
                            fcfg.max_angle_deg, fcfg.max_height_diff_m)  # fmt: skip
    if not cfg.auto_align:
        plan.enabled, plan.reason = False, "ground.auto_align is false"
        return plan
    if cfg.face is not None or cfg.marker_id is not None:
        log.warning("ground.face / ground.marker_id are ignored with target.moving: the floor "
                    "seen in depth defines the ground")  # fmt: skip
    if not cfg.floor_factor:
        plan.enabled, plan.reason = False, "ground.floor_factor is false (target.moving needs it)"
        return plan
    corners_by_id = target.corners_by_id()
    lo, hi = object_box(target, fcfg.object_margin_m)
    for ci, o in enumerate(observations):
        if o.verify_depth_m is None:
            plan.floor_skipped[ci] = "no depth map (or a distorted stream: rectified depth only)"
            continue
        mask = box = None
        frame = next((f for f in o.frames if f.frame_index == o.verify_frame_index), None)
        if frame is not None and len(frame.ids):
            pose = view_pose(frame.ids, frame.corners_px, corners_by_id, o.intrinsics.K,
                              moving_cfg.view_inlier_px)  # fmt: skip
            if pose is not None:
                target_from_cam = pose[0]
                mask = object_pixel_mask(target, target_from_cam, o.intrinsics,
                                         fcfg.object_margin_m)  # fmt: skip
                box = (target_from_cam, lo, hi)
        out = fit_floor_without_prior(o.verify_depth_m, o.verify_confidence, o.intrinsics, fcfg,
                                      mask, box)  # fmt: skip
        record_floor_result(o.name, ci, out, plan.floor_fits, plan.floor_skipped, log)
    return plan


def finish_moving_ground(
    result: CalibrationResult, plan: MovingGroundPlan
) -> tuple[CalibrationResult, WorldFrame | None, GroundReport]:
    """(result in the ground world, its world frame or None, the ground report). Unchanged
    result and world None when there is no solved floor."""
    if not plan.enabled:
        return result, None, GroundReport(False, plan.reason)
    fl = plan.solved
    if fl is None:
        reasons = "; ".join(f"{plan.camera_names[ci]}: {r}" for ci, r in
                            sorted(plan.floor_skipped.items()))  # fmt: skip
        reason = f"no camera saw the floor ({reasons})"
        log.warning("Ground alignment skipped: %s", reason)
        return result, None, _ground_report(result, result, plan, False, reason)
    ref_cam = result.cameras[plan.reference].world_from_cam
    if ref_cam is None:
        return result, None, _ground_report(result, result, plan, False, "reference camera failed")
    if plan.reference_frame is None:
        origin, origin_rule = ref_cam[:3, 3], "the reference camera's centre projected on the floor"
    else:
        origin = np.zeros(3)
        origin_rule = (
            f"the target's origin at frame {plan.reference_frame} of the reference camera, "
            "projected on the floor"
        )
    world_from_solve = floor_world_from_frame(
        fl.normal, fl.offset_m, origin, ref_cam[:3, 0], plan.up, fallback_heading=ref_cam[:3, 2]
    )
    aligned = realign_result(result, world_from_solve)
    world = WorldFrame(
        "ground",
        description=(
            f"stands on the floor seen in depth by {len(plan.used)} camera(s): origin at "
            f"{origin_rule}, the floor in the plane height = 0, up axis {plan.up}; metres; "
            "cameras x right, y down, z forward"
        ),
        up=plan.up,
        origin=origin_rule,
        reference_camera=plan.camera_names[plan.reference],
        reference_frame=plan.reference_frame,
        yaw_rule=YAW_RULE_MOVING,
        solve_frame="reference_camera" if plan.reference_frame is None else "target",
        world_from_solve=world_from_solve,
    )
    return aligned, world, _ground_report(result, aligned, plan, True, "")


def _ground_report(result, aligned, plan: MovingGroundPlan, ok: bool, reason: str) -> GroundReport:
    axis, _ = parse_up(plan.up)
    fl = plan.solved
    cams = {}
    for ci, (c_s, c) in enumerate(zip(result.cameras, aligned.cameras, strict=True)):
        entry = CameraGround(c.world_from_cam is not None)
        if ok and c.world_from_cam is not None:
            entry.attitude = camera_attitude(c.world_from_cam, plan.up)
            if ci in fl.sigma_height_m:
                entry.sigma_height_mm = 1e3 * fl.sigma_height_m[ci]
                entry.sigma_tilt_deg = float(np.degrees(fl.sigma_tilt_rad[ci]))
            elif c.marginal is not None:
                entry.sigma_height_mm = float(c.marginal.sigma_trans_mm[axis])
        entry.floor_fit = plan.floor_fits.get(ci) if ci in plan.used else None
        entry.floor_reason = plan.floor_skipped.get(ci, "no floor fit")
        if entry.floor_fit is not None and fl is not None and c_s.world_from_cam is not None:
            T = c_s.world_from_cam
            entry.floor_angle_deg, entry.floor_height_diff_mm = floor_check(
                entry.floor_fit, T, c_s.depth_scale, fl.normal, fl.normal @ T[:3, 3] + fl.offset_m
            )
        cams[c.name] = entry
    out = GroundReport(ok, reason, moving=True, floor_factors=len(plan.used), cameras=cams)
    if ok and fl is not None and fl.covariance is not None:
        tilt_var = 0.5 * np.trace(fl.covariance[:2, :2])
        out.floor_sigma_tilt_deg = float(np.degrees(np.sqrt(tilt_var)))
        out.floor_sigma_offset_mm = 1e3 * float(np.sqrt(fl.covariance[2, 2]))
    return out
