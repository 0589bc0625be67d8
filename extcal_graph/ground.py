"""Ground alignment: the world frame standing on the floor (height 0 at the floor, a
configurable up axis), and the floor seen in each camera's depth as a factor in the graph. The
floor is known (a static object: the ground face, chosen here) or free (a moving target: a floor
variable, graph/ground_factor.FreeFloor). docs/ground.md describes the flow, frame and factor.

Flow: `plan_ground` (before the solve: initial poses, face selection, floor fits, the graph's
`extra_factors`) -> calibrate_observations or calibrate_moving (with `plan.extra_factors`,
`plan.on_solved`) -> `finish_ground` (the result in the aligned world, and the report).
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Sequence
from dataclasses import dataclass, field

import gtsam
import numpy as np

from extcal_graph.errors import ConfigError
from extcal_graph.floor import (
    FloorConfig,
    FloorFit,
    expected_floor_cam,
    fit_floor_or_reason,
    fit_floor_without_prior,
    object_box,
    object_pixel_mask,
    record_floor_result,
)
from extcal_graph.graph.factors import FactorAdder
from extcal_graph.graph.ground_factor import FloorPlane, FreeFloor, SolvedFloor, floor_factor_adders
from extcal_graph.graph.initialise import CameraInit, InitConfig, initialise_camera
from extcal_graph.graph.marginals import CameraMarginal, world_axis_sigmas
from extcal_graph.graph.moving import MovingConfig, reference_index
from extcal_graph.graph.pnp import view_pose
from extcal_graph.graph.result import CalibrationResult, CameraResult
from extcal_graph.ground_frame import (
    camera_attitude,
    floor_world_from_frame,
    ground_from_frame,
    parse_up,
)
from extcal_graph.markers import MarkerFace, MarkerMap
from extcal_graph.observations import CameraObservations

log = logging.getLogger(__name__)

YAW_RULE = (
    "world +X (+Y when up is +-X) is the map's x axis projected onto the floor; the map's y "
    "axis is used instead when its x axis is within 45 deg of vertical"
)
YAW_RULE_MOVING = (
    "world +X (+Y when up is +-X) is the reference camera's x axis projected onto the floor; its "
    "optical axis (z) is used instead when its x axis is within 45 deg of vertical"
)
HEURISTIC_MIN_SCORE = 0.5  # cos 60 deg: below, the cameras are probably not upright
HEURISTIC_AMBIGUITY = 0.1  # best and second-best scores closer than this: warn


@dataclass(frozen=True)
class GroundConfig:
    """ground.* (and world.up) of the configuration."""

    auto_align: bool = False  # opt-in: select a ground face and express the result on the floor
    face: str | None = None  # explicit ground face name (wins over marker_id)
    marker_id: int | None = None  # the face holding this marker is the ground face
    up: str = "+Y"  # world up axis after alignment: +Y (default) or +Z (ROS), any of +-X/Y/Z
    floor_factor: bool = True  # add the floor seen in depth as a factor (needs a ground face)
    floor: FloorConfig = field(default_factory=FloorConfig)


@dataclass
class GroundFace:
    """The face that stands on the floor, and how it was chosen."""

    name: str
    marker_ids: list[int]
    decision: str  # "explicit" | "marker_id" | "heuristic"
    normal_out_map: np.ndarray  # (3,) outward unit normal (points into the floor)
    centre_map: np.ndarray  # (3,) centre of the face's tag corners, on the face plane
    score: float | None = None  # heuristic: cos(outward normal, cameras' mean down direction)

    @property
    def floor(self) -> FloorPlane:
        """The floor in the map frame: the face plane, normal pointing into the object."""
        up = -self.normal_out_map
        return FloorPlane(up=up, offset_m=float(up @ self.centre_map))


def face_plane(face: MarkerFace) -> tuple[np.ndarray, np.ndarray]:
    """(outward unit normal, centre) of a face from all its tag corners (best-fit plane)."""
    pts = np.asarray(face.corners_m, dtype=float).reshape(-1, 3)
    centre = pts.mean(axis=0)
    n = np.linalg.svd(pts - centre)[2][-1]
    return (n if n @ face.normal >= 0 else -n), centre


def _faces_listing(marker_map: MarkerMap) -> str:
    return ", ".join(f"{f.name}={[int(i) for i in f.ids]}" for f in marker_map.faces)


def _face_record(face: MarkerFace, decision: str, score: float | None = None) -> GroundFace:
    n, c = face_plane(face)
    return GroundFace(face.name, [int(i) for i in face.ids], decision, n, c, score)


def select_ground_face(
    marker_map: MarkerMap,
    cfg: GroundConfig,
    cam_down_dirs_world: np.ndarray | None = None,
) -> GroundFace | None:
    """The ground face: explicit face, else the face holding marker_id, else the face whose
    outward normal is most aligned with the cameras' mean down direction (+y of each camera, in
    the map frame; cameras assumed roughly upright). None (with a warning) when the map has no
    face metadata or no camera direction is known. ConfigError for an unknown face or id.
    """
    if not marker_map.has_face_metadata:
        log.warning(
            "Ground alignment skipped: the marker map has no face metadata (name/ids per face); "
            "the result stays in the marker map's frame (see docs/marker-map.md)"
        )
        return None
    listing = _faces_listing(marker_map)
    where = marker_map.source
    if cfg.face is not None:
        face = marker_map.face_named(str(cfg.face))
        if face is None:
            raise ConfigError(
                where,
                f"ground.face={cfg.face!r} is not a face of the marker map; its faces and marker "
                f"ids are: {listing}",
                "set ground.face to one of those face names, or ground.marker_id to one of "
                "those ids (or leave both unset for the heuristic)",
            )
        if cfg.marker_id is not None and int(cfg.marker_id) not in {int(i) for i in face.ids}:
            log.warning("ground.marker_id %s is ignored: ground.face %r takes precedence",
                        cfg.marker_id, face.name)  # fmt: skip
        g = _face_record(face, "explicit")
        log.info("Using explicit ground face '%s' (markers=%s)", g.name, g.marker_ids)
        return g
    if cfg.marker_id is not None:
        try:
            mid = int(cfg.marker_id)
        except (TypeError, ValueError):
            raise ConfigError(where, f"ground.marker_id={cfg.marker_id!r} is not an integer",
                              f"use one of the map's marker ids: {listing}") from None  # fmt: skip
        face = marker_map.face_of_id(mid)
        if face is None:
            raise ConfigError(
                where,
                f"ground.marker_id={mid} is not in the marker map; its faces and marker ids are: "
                f"{listing}",
                "set ground.marker_id to one of those ids, or ground.face to one of those faces",
            )
        g = _face_record(face, "marker_id")
        log.info("Mapped ground-marker-id %d to face '%s' (markers=%s)", mid, g.name, g.marker_ids)
        return g
    dirs = None if cam_down_dirs_world is None else np.asarray(cam_down_dirs_world, float)
    if dirs is None or dirs.size == 0:
        log.warning("Ground alignment skipped: no camera pose to tell which face is down; set "
                    "ground.face or ground.marker_id")  # fmt: skip
        return None
    dirs = dirs.reshape(-1, 3)
    down = (dirs / np.linalg.norm(dirs, axis=1, keepdims=True)).sum(axis=0)
    down /= max(np.linalg.norm(down), 1e-12)
    records = [_face_record(f, "heuristic") for f in marker_map.faces]
    scores = np.array([float(r.normal_out_map @ down) for r in records])
    order = np.argsort(-scores)
    g = records[int(order[0])]
    g.score = float(scores[order[0]])
    log.info("Heuristically detected ground face '%s' (markers=%s)", g.name, g.marker_ids)
    if g.score < HEURISTIC_MIN_SCORE:
        log.warning("ground face '%s' is %.0f deg off the cameras' down direction: are the "
                    "cameras upright? Set ground.face to be sure", g.name,
                    np.degrees(np.arccos(np.clip(g.score, -1, 1))))  # fmt: skip
    elif len(order) > 1 and g.score - scores[order[1]] < HEURISTIC_AMBIGUITY:
        log.warning("ground face '%s' only narrowly beats '%s' (cos %.2f vs %.2f): set "
                    "ground.face to be sure", g.name, records[int(order[1])].name, g.score,
                    scores[order[1]])  # fmt: skip
    return g


def aligned_world_from_map(marker_map: MarkerMap, face: GroundFace, up: str) -> np.ndarray:
    """world_from_map of the ground frame: origin at the ground face's centre, the face in the
    plane height = 0, `up` pointing into the object, yaw by YAW_RULE. `marker_map` is unused
    beyond the face record (kept for a future per-map yaw rule)."""
    del marker_map
    u_m = -np.asarray(face.normal_out_map, dtype=float)
    ref = np.array([1.0, 0.0, 0.0])
    if abs(ref @ u_m) > np.cos(np.radians(45.0)):
        ref = np.array([0.0, 1.0, 0.0])
    return ground_from_frame(up, u_m, ref, np.asarray(face.centre_map, dtype=float))


def realign_result(result: CalibrationResult, world_from_map: np.ndarray) -> CalibrationResult:
    """The result with every pose in the aligned world. Body-frame covariances are unchanged
    (GTSAM perturbs poses on the right); world-axis sigmas are recomputed in the new axes."""
    W = np.asarray(world_from_map, dtype=float)

    def move(c: CameraResult) -> CameraResult:
        T = None if c.world_from_cam is None else W @ c.world_from_cam
        T0 = None if c.init_world_from_cam is None else W @ c.init_world_from_cam
        m = c.marginal
        if m is not None and T is not None:
            m = CameraMarginal(m.covariance.copy(), *world_axis_sigmas(T, m.covariance))
        return dataclasses.replace(c, world_from_cam=T, init_world_from_cam=T0, marginal=m)

    return dataclasses.replace(result, cameras=[move(c) for c in result.cameras])


@dataclass
class GroundPlan:
    """What plan_ground decided before the solve."""

    face: GroundFace | None
    up: str
    world_from_map: np.ndarray | None
    floor_fits: dict[int, FloorFit] = field(default_factory=dict)  # camera index -> fit
    floor_skipped: dict[int, str] = field(default_factory=dict)  # camera index -> reason
    extra_factors: list[FactorAdder] = field(default_factory=list)
    camera_names: list[str] = field(default_factory=list)
    inits: list[CameraInit] | None = None  # the initial PnP it ran (reused by the graph)
    reason: str = ""  # why there is no alignment
    free_floor: FreeFloor | None = None  # a moving target: the floor a variable of the graph
    reference_frame: int | None = None  # a moving target: world.reference_frame

    @property
    def aligned(self) -> bool:
        return self.world_from_map is not None

    @property
    def used(self) -> list[int]:
        """Cameras whose floor factor is in the graph (a free floor: those that agree)."""
        return self.free_floor.used if self.free_floor else sorted(self.floor_fits)

    @property
    def solved(self) -> SolvedFloor | None:
        return self.free_floor.solved if self.free_floor else None

    def on_solved(self, graph: gtsam.NonlinearFactorGraph, values: gtsam.Values) -> None:
        """For calibrate_moving: read the free floor after the solve."""
        if self.free_floor is not None:
            self.free_floor.on_solved(graph, values)


def plan_ground(
    observations: Sequence[CameraObservations],
    marker_map: MarkerMap,
    cfg: GroundConfig,
    init_cfg: InitConfig | None = None,
    moving: MovingConfig | None = None,
) -> GroundPlan:
    """Select the ground face (from the initial PnP poses for the heuristic), fit the floor in
    every camera's depth and build the floor factors; with `moving` (a moving target), a free
    floor instead. No-op plan when auto_align is off."""
    parse_up(cfg.up)
    names = [o.name for o in observations]
    if moving is not None:
        return _plan_free_floor(observations, marker_map, cfg, moving, names)
    if not cfg.auto_align:
        if cfg.face is not None or cfg.marker_id is not None:
            log.warning("ground.face / ground.marker_id are set but ground.auto_align is false: "
                        "no ground alignment")  # fmt: skip
        return GroundPlan(None, cfg.up, None, camera_names=names,
                          reason="ground.auto_align is false")  # fmt: skip
    init_cfg = init_cfg if init_cfg is not None else InitConfig()
    corners_by_id = marker_map.corners_by_id()
    inits = [initialise_camera(o, corners_by_id, init_cfg) for o in observations]
    poses = {ci: init.world_from_cam for ci, init in enumerate(inits) if init.ok}
    down = np.array([T[:3, 1] for T in poses.values()]) if poses else None
    face = select_ground_face(marker_map, cfg, down)
    if face is None:
        reason = ("the marker map has no face metadata" if not marker_map.has_face_metadata
                  else "no camera pose to choose the ground face")  # fmt: skip
        return GroundPlan(None, cfg.up, None, camera_names=names, reason=reason, inits=inits)
    plan = GroundPlan(face, cfg.up, aligned_world_from_map(marker_map, face, cfg.up),
                      camera_names=names, inits=inits)  # fmt: skip
    if not cfg.floor_factor:
        plan.floor_skipped = {ci: "ground.floor_factor is false" for ci in range(len(names))}
        return plan
    floor = face.floor
    fcfg = cfg.floor
    box = object_box(marker_map, fcfg.object_margin_m)
    for ci, o in enumerate(observations):
        T = poses.get(ci)
        if T is None:
            plan.floor_skipped[ci] = "no initial pose"
            continue
        if o.verify_depth_m is None:
            plan.floor_skipped[ci] = "no depth map"
            continue
        out = fit_floor_or_reason(
            o.verify_depth_m,
            o.verify_confidence,
            o.intrinsics,
            expected_plane_cam=expected_floor_cam(T, floor.up, floor.offset_m),
            exclude_mask=object_pixel_mask(marker_map, T, o.intrinsics, fcfg.object_margin_m),
            cfg=fcfg,
            exclude_box_cam=(T, *box),
        )
        record_floor_result(o.name, ci, out, plan.floor_fits, plan.floor_skipped, log)
    plan.extra_factors = floor_factor_adders(plan.floor_fits, floor, fcfg.huber_k)
    return plan


def _plan_free_floor(observations, target: MarkerMap, cfg: GroundConfig, moving: MovingConfig,
                     names: list[str]) -> GroundPlan:  # fmt: skip
    """A moving target's plan: the floor fitted in each camera's depth map with no expected
    plane, the target in that frame masked (its silhouette from the view's PnP, its 3-D box)."""
    plan = GroundPlan(None, cfg.up, None, camera_names=names, reason="ground.auto_align is false")
    if not cfg.auto_align:
        return plan
    if cfg.face is not None or cfg.marker_id is not None:
        log.warning("ground.face / ground.marker_id are ignored with target.moving: the floor "
                    "seen in depth defines the ground")  # fmt: skip
    if not cfg.floor_factor:
        plan.reason = "ground.floor_factor is false (target.moving needs it)"
        return plan
    ref = reference_index(names, moving.reference_camera)
    fcfg = cfg.floor
    plan.reason, plan.reference_frame = "", moving.reference_frame
    plan.free_floor = FreeFloor(
        plan.floor_fits, plan.floor_skipped, len(names), ref, fcfg.huber_k, fcfg.max_angle_deg,
        fcfg.max_height_diff_m,
    )  # fmt: skip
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
                             moving.view_inlier_px)  # fmt: skip
            if pose is not None:
                target_from_cam = pose[0]
                mask = object_pixel_mask(target, target_from_cam, o.intrinsics,
                                         fcfg.object_margin_m)  # fmt: skip
                box = (target_from_cam, lo, hi)
        out = fit_floor_without_prior(o.verify_depth_m, o.verify_confidence, o.intrinsics, fcfg,
                                      mask, box)  # fmt: skip
        record_floor_result(o.name, ci, out, plan.floor_fits, plan.floor_skipped, log)
    if plan.floor_fits:
        plan.extra_factors = [plan.free_floor.add_factors]
    return plan


@dataclass
class CameraGround:
    """One camera on the floor: its attitude in the ground frame, the sigma of its height (and
    tilt), and its floor fit against the solved floor (the JSON's ground.cameras entry)."""

    solved: bool
    attitude: dict[str, float] | None = None  # camera_attitude, when aligned and solved
    sigma_height_mm: float | None = None
    sigma_tilt_deg: float | None = None
    floor_fit: FloorFit | None = None  # the fit whose factor is in the graph, else None
    floor_reason: str = ""  # why there is none
    floor_angle_deg: float | None = None  # fitted floor normal vs the solved floor's
    floor_height_diff_mm: float | None = None  # fitted camera height - scale x solved height


@dataclass
class GroundReport:
    """The ground alignment of a run (the JSON `ground` block; report/ground_json.py)."""

    aligned: bool
    reason: str = ""
    moving: bool = False  # the moving target's floor plane variable
    face: GroundFace | None = None  # static object: the ground face
    floor_factors: int = 0
    floor_sigma_tilt_deg: float | None = None  # moving: the floor variable's marginal
    floor_sigma_offset_mm: float | None = None
    cameras: dict[str, CameraGround] | None = None  # None: nothing was planned


@dataclass
class WorldFrame:
    """The world frame of a result (the JSON `world` block; report/ground_json.py): `frame` is
    marker_map, ground, reference_camera or target; the other fields those frames name."""

    frame: str
    description: str = ""
    up: str | None = None
    origin: str | None = None
    reference_camera: str | None = None
    reference_frame: int | None = None
    face: GroundFace | None = None  # static ground: the ground face
    yaw_rule: str | None = None
    solve_frame: str | None = None  # moving ground: the frame the graph was solved in
    world_from_map: np.ndarray | None = None
    world_from_solve: np.ndarray | None = None


def floor_check(
    fit: FloorFit, world_from_cam: np.ndarray, depth_scale: float | None, up: np.ndarray, h: float
) -> tuple[float, float]:
    """(angle deg between the fitted and the solved floor normal in the camera, fitted height -
    scale x solved height in mm); up: the solved floor normal, h: the solved camera height."""
    n_c = world_from_cam[:3, :3].T @ up
    s = depth_scale if depth_scale is not None else 1.0
    angle = float(np.degrees(np.arccos(np.clip(n_c @ fit.normal_cam, -1.0, 1.0))))
    return angle, 1e3 * (fit.height_m - s * h)


def finish_ground(
    result: CalibrationResult, plan: GroundPlan
) -> tuple[CalibrationResult, WorldFrame | None, GroundReport]:
    """(result in the aligned world, its world frame or None, the ground report).

    Without alignment the result is returned unchanged and the world is None (the default
    frame applies: the marker map's, or the moving target's reference camera or frame)."""
    if plan.free_floor is not None:
        return _finish_free_floor(result, plan)
    if not plan.aligned:
        return result, None, GroundReport(False, plan.reason)
    face = plan.face
    aligned = realign_result(result, plan.world_from_map)
    cams = _camera_grounds(result, aligned, plan, True, plan.floor_fits, face.floor)
    world = WorldFrame(
        "ground",
        description=(
            f"stands on the floor: origin at the centre of ground face '{face.name}', that face "
            f"in the plane height = 0, up axis {plan.up}; metres; cameras x right, y down, "
            "z forward"
        ),
        up=plan.up,
        face=face,
        yaw_rule=YAW_RULE,
        world_from_map=plan.world_from_map,
    )
    ground = GroundReport(True, face=face, floor_factors=len(plan.floor_fits), cameras=cams)
    return aligned, world, ground


def _finish_free_floor(
    result: CalibrationResult, plan: GroundPlan
) -> tuple[CalibrationResult, WorldFrame | None, GroundReport]:
    """finish_ground of a moving target: the ground world from the solved floor variable."""
    free, fl = plan.free_floor, plan.free_floor.solved
    if fl is None:
        reasons = "; ".join(f"{plan.camera_names[ci]}: {r}" for ci, r in
                            sorted(plan.floor_skipped.items()))  # fmt: skip
        reason = f"no camera saw the floor ({reasons})"
        log.warning("Ground alignment skipped: %s", reason)
        return result, None, _free_floor_report(result, result, plan, False, reason)
    ref_cam = result.cameras[free.reference].world_from_cam
    if ref_cam is None:
        return result, None, _free_floor_report(result, result, plan, False,
                                                "reference camera failed")  # fmt: skip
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
            f"stands on the floor seen in depth by {len(free.used)} camera(s): origin at "
            f"{origin_rule}, the floor in the plane height = 0, up axis {plan.up}; metres; "
            "cameras x right, y down, z forward"
        ),
        up=plan.up,
        origin=origin_rule,
        reference_camera=plan.camera_names[free.reference],
        reference_frame=plan.reference_frame,
        yaw_rule=YAW_RULE_MOVING,
        solve_frame="reference_camera" if plan.reference_frame is None else "target",
        world_from_solve=world_from_solve,
    )
    return aligned, world, _free_floor_report(result, aligned, plan, True, "")


def _free_floor_report(result, aligned, plan: GroundPlan, ok: bool, reason: str) -> GroundReport:
    free, fl = plan.free_floor, plan.free_floor.solved
    fits = {ci: plan.floor_fits[ci] for ci in free.used}
    cams = _camera_grounds(result, aligned, plan, ok, fits, fl.plane if fl else None, fl)
    out = GroundReport(ok, reason, moving=True, floor_factors=len(free.used), cameras=cams)
    if ok and fl is not None and fl.covariance is not None:
        tilt_var = 0.5 * np.trace(fl.covariance[:2, :2])
        out.floor_sigma_tilt_deg = float(np.degrees(np.sqrt(tilt_var)))
        out.floor_sigma_offset_mm = 1e3 * float(np.sqrt(fl.covariance[2, 2]))
    return out


def _camera_grounds(result, aligned, plan: GroundPlan, ok: bool, fits: dict[int, FloorFit],
                    floor: FloorPlane | None, solved: SolvedFloor | None = None):  # fmt: skip
    """Per camera: its attitude on the floor, the sigma of its height (of its tilt: from the
    free floor's joint marginals when solved), its floor fit in the graph against `floor`."""
    axis, _ = parse_up(plan.up)
    cams = {}
    for ci, (c_s, c) in enumerate(zip(result.cameras, aligned.cameras, strict=True)):
        entry = CameraGround(c.world_from_cam is not None)
        if ok and c.world_from_cam is not None:
            entry.attitude = camera_attitude(c.world_from_cam, plan.up)
            if solved is not None and ci in solved.sigma_height_m:
                entry.sigma_height_mm = 1e3 * solved.sigma_height_m[ci]
                entry.sigma_tilt_deg = float(np.degrees(solved.sigma_tilt_rad[ci]))
            elif c.marginal is not None:
                entry.sigma_height_mm = float(c.marginal.sigma_trans_mm[axis])
        entry.floor_fit = fits.get(ci)
        entry.floor_reason = plan.floor_skipped.get(ci, "no floor fit")
        if entry.floor_fit is not None and floor is not None and c_s.world_from_cam is not None:
            T = c_s.world_from_cam
            entry.floor_angle_deg, entry.floor_height_diff_mm = floor_check(
                entry.floor_fit, T, c_s.depth_scale, floor.up, floor.height_of(T)
            )
        cams[c.name] = entry
    return cams
