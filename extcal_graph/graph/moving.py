"""Moving-target mode: a hand-held board or wand waved through the rig's shared view.

One Pose3 per synced frame set for the target (o<k> = target_from_world), one per camera
(x<i> = world_from_cam), reprojection by gtsam_unstable.ProjectionFactorPPPCal3_S2 (camera in the
target frame = target_from_world * world_from_cam; corners in the target frame). The world is the
reference camera (a tight prior holds it at the identity, which also fixes the gauge: the
covariances are relative to that camera).

Initialisation that cannot get lost: per (camera, frame) PnP, relative camera poses averaged
robustly per edge of the camera graph (cameras linked by the frames they saw together), then a
maximum-support spanning tree from the reference camera. Cameras outside the reference camera's
connected component are reported with what is missing, never solved into nonsense.
"""

from __future__ import annotations

import dataclasses
import functools
import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import cv2
import gtsam
import numpy as np

from extcal_graph.detect import CORNER_EDGES, corner_sigma_px
from extcal_graph.errors import ConfigError, NoDataError
from extcal_graph.geometry import invert_pose, make_pose, project_points, transform_points
from extcal_graph.graph import intrinsics as intrinsics_graph
from extcal_graph.graph import keys, map_refine, motion
from extcal_graph.graph.build import (
    DepthBlock,
    EdgeBlock,
    GraphConfig,
    GraphRows,
    build_graph,
    pose3,
)
from extcal_graph.graph.consider import (
    ConsiderConfig,
    at_solution,
    camera_intrinsics_sigma,
    consider_marginals,
    target_map_consider,
)
from extcal_graph.graph.edges import (
    ANGLE,
    OFFSET,
    LocalEdges,
    view_edges,
)
from extcal_graph.graph.factors import (
    DepthPlaneSamples,
    FactorAdder,
    depth_plane_residuals,
    lens_projection_noise,
    projection_noise,
)
from extcal_graph.graph.initialise import InitConfig, camera_graph, initialise_camera
from extcal_graph.graph.map_refine import MapRefinement
from extcal_graph.graph.marginals import camera_marginals
from extcal_graph.graph.motion import (
    CameraTimeOffset,
    MotionChoice,
    MotionConfig,
    MotionState,
    Timeline,
)
from extcal_graph.graph.noise import NoiseConfig, sigma_levels
from extcal_graph.graph.pnp import single_tag_hypotheses, tag_errors, view_pose
from extcal_graph.graph.result import CalibrationResult, camera_result, depth_status
from extcal_graph.graph.solve import SolverConfig, solve_passes
from extcal_graph.graph.view_noise import (
    CameraViewNoise,
    ViewResiduals,
    estimate_view_noise,
    view_sigma_scale,
)
from extcal_graph.markers import MarkerMap, tag_planes
from extcal_graph.observations import CameraObservations, DepthSamples, FrameObservation
from extcal_graph.sync import sync_streams

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class MovingConfig:
    """target.* (and world.reference_*) of the configuration; the corner and depth noise
    model, the robust loss and the depth scale prior are the static graph's (noise.*, graph.*,
    depth.*), one definition for both."""

    reference_camera: str | None = None  # world = this camera (default: the first)
    reference_frame: int | None = None  # or: world = the target at this frame (its index)
    sync_tolerance_ns: int | None = None  # default: half a frame period
    view_inlier_px: float = 3.0  # tag corners further from their view's PnP are dropped
    drop_view_rmse_px: float = 1.5  # after the first solve: views worse than this and
    drop_view_factor: float = 4.0  # worse than factor x the median view RMSE are dropped
    min_edge_support: int = 1  # frames two cameras must share to link them
    static_tag_size_m: float | None = None  # tags not on the target: static landmarks this size
    min_strong_support: int = 5  # a camera placed by fewer shared frames is re-located by PnP
    #                              on the static tags (when there are static tags)
    use_chessboard: bool = True  # ChArUco chessboard corners as extra points, where detected
    chessboard_sigma_px: float = 0.3  # prior; re-estimated from residuals as its own level
    motion: MotionConfig = field(default_factory=MotionConfig)  # time offsets, target motion
    noise: NoiseConfig = field(default_factory=NoiseConfig)  # corner_sigma_px (prior), its
    #   floor, huber_k, corner_model, edge_length_exponent, the depth sigma model
    graph: GraphConfig = field(default_factory=GraphConfig)  # use_depth, depth_scale_sigma
    solver: SolverConfig = field(default_factory=SolverConfig)
    consider: ConsiderConfig = field(default_factory=ConsiderConfig)  # the static graph's


@dataclass
class View:
    cam: int
    frame_pos: int  # index into the camera's frames
    set_index: int  # synced frame set
    target_from_cam: np.ndarray
    ids: np.ndarray
    corners_px: np.ndarray  # (M, 4, 2) kept tags
    corner_keep: np.ndarray  # (M, 4)
    depth: DepthSamples | None = None  # samples on the view's (unique) target tags
    rmse_px: float = float("nan")
    chess_ids: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    chess_px: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))  # kept, (P, 2)
    sigma_scale: float = 1.0  # per-view shared errors: factor on its rows' sigmas (view_noise)
    time_ns: int = 0  # the frame's recorded (exposure) time
    target_at_exposure: np.ndarray | None = None  # target.motion: target_from_world at time_ns
    # (M, 4) the detector's corner sigmas relative to DETECTOR_SIGMA_REF_PX (noise.detector_sigmas)
    corner_rel_sigma: np.ndarray | None = None
    # (M, 4, 2, 2) the kept tags' lens Jacobians (FrameObservation.undistort_jacobian), or None
    undistort_jacobian: np.ndarray | None = None
    depth_sigma_m: np.ndarray | None = None  # the depth samples' model sigmas (_depth_base_sigma)


@dataclass
class StaticObs:
    """A tag that is not on the target, seen by a static camera in one frame set."""

    cam: int
    set_index: int
    tag_id: int
    corners_px: np.ndarray  # (4, 2)
    undistort_jacobian: np.ndarray | None = None  # (4, 2, 2) the corners' lens Jacobians


@dataclass(frozen=True)
class DroppedView:
    """A view dropped after a solve for its reprojection RMSE."""

    camera: str
    frame: int  # the camera's frame index
    rmse_px: float


@dataclass(frozen=True)
class CameraEdge:
    """An edge of the camera graph: two cameras linked by the frame sets they both saw."""

    cameras: tuple[str, str]
    shared_frames: int
    inliers: int  # of the relative poses, kept by the robust average


@dataclass
class MovingReport:
    """What the moving-target solve adds to the result (JSON: report/moving_json.py)."""

    reference_camera: str
    sets: int
    views: int
    views_dropped: list[DroppedView]
    edges: list[CameraEdge]
    components: list[list[str]]
    per_view_rmse_px: dict[str, list[float]]
    corner_sigma_px: float
    static_tags: int = 0
    chessboard_points: int = 0  # ChArUco chessboard corner factors in the final graph
    chessboard_points_dropped: int = 0  # detected but > view_inlier_px from their view's PnP
    chessboard_sigma_px: float | None = None  # their own re-estimated pixel sigma
    # corner_model=edges: the (offset, angle) levels at 100 px
    edge_sigma_px: tuple[float, float] | None = None
    view_noise: dict[str, CameraViewNoise] | None = None  # camera -> per-view shared errors
    time_offsets: list[CameraTimeOffset] = field(default_factory=list)  # target.motion
    motion_model: MotionChoice | None = None  # target.motion: the model used and why
    tag_corrections: dict | None = None  # graph.refine_tag_poses: tag -> {trans_mm, rot_deg}


def _names(names: list[str], idx) -> str:
    ns = [names[i] for i in sorted(idx)]
    return ", ".join(ns) if len(ns) <= 4 else f"{ns[0]}-{ns[-1]}"


def calibrate_moving(
    cams: list[CameraObservations],
    target: MarkerMap,
    cfg: MovingConfig,
    extra_factors: Sequence[FactorAdder] = (),
    on_solved: Callable[[gtsam.NonlinearFactorGraph, gtsam.Values], None] | None = None,
) -> tuple[CalibrationResult, MovingReport]:
    """Jointly calibrate the cameras from a moving target (world = the reference camera).

    extra_factors: called with (graph, initial values) after each pass's factors are in (the
    free floor of ground.plan_ground); on_solved: called with the final graph and values."""
    t_start = time.perf_counter()
    timings: dict[str, float] = {}
    names = [c.name for c in cams]
    ref = reference_index(names, cfg.reference_camera)
    corners_by_id = target.corners_by_id()
    chess_by_id = target.chessboard_points_by_id() if cfg.use_chessboard else {}
    n_chess_dropped = 0

    # 1. sync frames across cameras into frame sets
    ts = {c.name: np.array([f.timestamp_ns for f in c.frames], dtype=np.int64) for c in cams}
    sync = sync_streams(ts, cfg.sync_tolerance_ns, min_cameras=1)
    # 2. per-view PnP
    views: list[View] = []
    statics: list[StaticObs] = []
    for k, row in enumerate(sync.matches):
        for ci, fi in enumerate(row):
            if fi < 0:
                continue
            f = cams[ci].frames[int(fi)]
            if not len(f.ids):
                continue
            if cfg.static_tag_size_m:
                ids_list = [int(i) for i in f.ids]
                for i, tid in enumerate(ids_list):
                    if tid not in corners_by_id and ids_list.count(tid) == 1:
                        jac = None if f.undistort_jacobian is None else f.undistort_jacobian[i]
                        statics.append(StaticObs(ci, k, tid, f.corners_px[i], jac))
            out = view_pose(
                f.ids, f.corners_px, corners_by_id, cams[ci].intrinsics.K, cfg.view_inlier_px
            )
            if out is None:
                continue
            T, ids, cp, keep = out
            T, chess_ids, chess_px, n_out = _view_chessboard(
                f, T, ids, cp, keep, corners_by_id, chess_by_id, cams[ci].intrinsics.K, cfg
            )
            n_chess_dropped += n_out
            depth = None
            if cfg.graph.use_depth and len(f.depth):
                uniq, counts = np.unique(f.ids, return_counts=True)
                good = np.intersect1d(ids, uniq[counts == 1])
                sel = np.isin(f.depth.tag_ids, good)
                depth = f.depth.select(sel) if sel.any() else None
            rel = None
            if cfg.noise.detector_sigmas and f.corner_sigma_px is not None:
                known = np.array([int(i) in corners_by_id for i in f.ids], dtype=bool)
                rel = np.asarray(f.corner_sigma_px, float)[known] / DETECTOR_SIGMA_REF_PX
            lens = None
            if f.undistort_jacobian is not None:  # view_pose keeps the known tags, in order
                lens = f.undistort_jacobian[[int(i) in corners_by_id for i in f.ids]]
            views.append(
                View(
                    ci,
                    int(fi),
                    k,
                    T,
                    ids,
                    cp,
                    keep,
                    depth,
                    chess_ids=chess_ids,
                    chess_px=chess_px,
                    time_ns=int(f.timestamp_ns),
                    corner_rel_sigma=rel,
                    undistort_jacobian=lens,
                )  # fmt: skip
            )
    planes = tag_planes(corners_by_id)
    for v in views:
        if v.depth is not None:
            v.depth_sigma_m = _depth_base_sigma(v, cams[v.cam].intrinsics.K, planes, cfg)
    timings["view_pnp"] = time.perf_counter() - t_start
    _check_reference_sees_target(views, names, ref, cfg.reference_camera)

    # 3-4. camera graph (relative poses per edge from shared frame sets), spanning tree
    by_set: dict[int, list[View]] = {}
    for v in views:
        by_set.setdefault(v.set_index, []).append(v)
    cg = camera_graph([(v.cam, v.set_index, v.target_from_cam) for v in views], len(cams), ref,
                      cfg.min_edge_support)  # fmt: skip
    ref_comp = next(c for c in cg.components if ref in c)
    failures: dict[int, str] = {}
    for ci in range(len(cams)):
        if ci in ref_comp:
            continue
        if not any(v.cam == ci for v in views):
            failures[ci] = (
                f"{names[ci]} never saw the target whole enough for a pose: record "
                "the target in its view"
            )
        else:
            failures[ci] = (
                f"{names[ci]} shares no frame with {_names(names, ref_comp)}: record the target "
                f"where {names[ci]} and another camera both see it"
            )
    world_from_cam, support = cg.world_from_cam, cg.support
    timings["camera_graph"] = time.perf_counter() - t_start - timings["view_pnp"]

    # 5. target pose per frame set from its best view among solved cameras
    views = [v for v in views if v.cam in world_from_cam]
    target_from_world = _target_poses(by_set, world_from_cam)

    static_local = (
        _tag_local_corners(corners_by_id, cfg.static_tag_size_m) if cfg.static_tag_size_m else None
    )
    if statics:
        world_from_cam = _relocate_weak_cameras(
            statics, cams, world_from_cam, support, ref, static_local, cfg.min_strong_support
        )
        target_from_world = _target_poses(by_set, world_from_cam)
    tag_from_world = (
        _init_static_tags(statics, cams, world_from_cam, static_local) if statics else {}
    )
    statics = [o for o in statics if o.tag_id in tag_from_world and o.cam in world_from_cam]

    anchor_set = _anchor_set(cfg.reference_frame, sync, cams, ref, target_from_world)
    if anchor_set is not None:  # world = the target at that frame: re-express the initial values
        world_from_target = invert_pose(target_from_world[anchor_set])
        target_from_new = target_from_world[anchor_set]
        world_from_cam = {ci: target_from_new @ T for ci, T in world_from_cam.items()}
        target_from_world = {k: T @ world_from_target for k, T in target_from_world.items()}
        tag_from_world = {t: T @ world_from_target for t, T in tag_from_world.items()}

    # target.motion: the model (auto: interpolate when the target moves smoothly between sets)
    timeline = Timeline.from_slots(sync.slot_times_ns, sync.period_ns, ref)
    target_points = np.concatenate(list(corners_by_id.values()))
    motion_choice = motion.choose_model(
        cfg.motion, timeline, target_from_world, _shared_sets(views), target_points
    )
    log.info("target.motion: %s (%s)", motion_choice.model, motion_choice.reason)
    motion_state = (
        MotionState(cfg.motion, timeline, {ci: 0.0 for ci in sorted(world_from_cam)})
        if motion_choice.model == "interpolate"
        else None
    )
    # graph.refine_tag_poses: a pose correction per map tag (graph/map_refine.py)
    map_ref = (
        MapRefinement.create(corners_by_id, cfg.graph.tag_prior_sigma_mm,
                             cfg.graph.tag_prior_sigma_deg, cfg.noise.corner_model)
        if cfg.graph.refine_tag_poses
        else None
    )  # fmt: skip
    map_original = corners_by_id
    sigma = cfg.noise.corner_sigma_px
    dof = 1.0  # the residuals' share of the degrees of freedom (set by each pass)
    chess_sigma = cfg.chessboard_sigma_px
    # edge model: one level per kind, the corner prior spread over the two line parameters
    edge_sigma = (
        {OFFSET: sigma / np.sqrt(2.0), ANGLE: sigma / np.sqrt(2.0)}
        if cfg.noise.corner_model == "edges"
        else None
    )
    has_chess = any(len(v.chess_ids) for v in views)
    depth_sigma_b = (
        _depth_sigma_b(cams, views, world_from_cam, target_from_world, {}, planes, cfg)
        if cfg.graph.use_depth
        else {}
    )
    depth_scale: dict[int, float] = {}
    dropped: list[DroppedView] = []
    view_noise: dict[int, CameraViewNoise] = {}
    res: dict[int, np.ndarray] = {}
    has_depth = False
    # two or more sigma levels: one more pass for them to settle
    last_pass = 2 if has_chess or edge_sigma is not None else 1

    # graph.refine_intrinsics: the cameras whose fx, fy, cx, cy are graph variables
    intr_sigma = {ci: camera_intrinsics_sigma(cams[ci].intrinsics, cams[ci].intrinsics_sigma,
                                              cfg.consider) for ci in world_from_cam}  # fmt: skip
    # (not with graph.refine_tag_poses' rows: their factors hold a fixed K)
    buildable = map_ref is None
    intr_prior = _moving_intrinsics_prior(intr_sigma, cfg) if buildable else {}
    cams_fit = list(cams)  # the cameras with the graph's intrinsics (residuals, levels)

    def graph_rows(cams_: list[CameraObservations], motion_: MotionState | None,
                   map_: MapRefinement | None = None, target_map: dict | None = None):  # fmt: skip
        """The rows at the current poses and levels: the views (target epochs), the static
        landmark tags (a second, static target) and the depth; (rows, any depth rows).
        target_map: another map of the target (the map's consider term)."""
        tmap = corners_by_id if target_map is None else target_map
        rows = _rows(cams_, views, world_from_cam, target_from_world, tmap, ref, sigma,
                     cfg.noise.huber_k, anchor_set, chess_by_id, chess_sigma, edge_sigma,
                     cfg.noise.edge_length_exponent, motion_, map_,
                     set(intr_prior))  # fmt: skip
        _static_tag_rows(rows, cams_, statics, tag_from_world, static_local, sigma,
                         cfg.noise.huber_k, world_from_cam, edge_sigma,
                         cfg.noise.edge_length_exponent)  # fmt: skip
        rows.intrinsics_prior = {ci: s for ci, s in intr_prior.items() if ci in rows.world_from_cam}
        planes_ = planes if target_map is None else tag_planes(target_map)
        return rows, _depth_rows(rows, cams_, views, target_from_world, planes_, depth_sigma_b, cfg)

    def build(pass_: int):
        nonlocal has_depth
        rows, has_depth = graph_rows(cams, motion_state, map_ref)
        offsets = [] if motion_state is None else [motion_state.add_offsets]
        map_priors = [] if map_ref is None else [map_ref.add_priors]
        graph, initial = build_graph(rows, [*map_priors, *offsets, *extra_factors])
        if (
            pass_ == 1
            and not dropped
            and not has_depth
            and not has_chess
            and not extra_factors
            and edge_sigma is None
            and not cfg.noise.view_errors
        ):
            return graph, None  # same views, one common sigma: the solution is unchanged
        return graph, initial

    def after_solve(pass_: int, values, last: bool) -> bool:
        nonlocal world_from_cam, target_from_world, tag_from_world, depth_scale, depth_sigma_b
        nonlocal res, views, sigma, chess_sigma, view_noise, corners_by_id, cams_fit
        cams_fit = _with_solved_intrinsics(cams, values, intr_prior)
        if map_ref is not None:  # the map at the solved corrections
            map_ref.update(values)
            corners_by_id = map_ref.corners(map_original)
        world_from_cam = _poses(values, keys.world_from_cam, world_from_cam)
        target_from_world = _poses(values, keys.moving_target, target_from_world)
        tag_from_world = _poses(values, keys.tag_pose, tag_from_world)
        if motion_state is not None:
            motion_state.update(values)
            for v in views:
                v.target_at_exposure = motion_state.target_at(v.set_index, v.cam, target_from_world)
        depth_scale = {ci: values.atDouble(keys.depth_scale(ci)) for ci in world_from_cam
                       if values.exists(keys.depth_scale(ci))}  # fmt: skip
        if has_depth and pass_ == 0:
            depth_sigma_b = _depth_sigma_b(cams, views, world_from_cam, target_from_world,
                                           depth_scale, planes, cfg)  # fmt: skip
        res = {id(v): _view_residuals(v, cams_fit, world_from_cam, target_from_world,
                                      corners_by_id) for v in views}  # fmt: skip
        for v in views:
            v.rmse_px = float(np.sqrt(np.mean(np.sum(res[id(v)] ** 2, axis=1))))
        if last:
            return False
        med = float(np.median([v.rmse_px for v in views]))
        limit = max(cfg.drop_view_rmse_px, cfg.drop_view_factor * med)
        dropped.extend(DroppedView(names[v.cam], int(cams[v.cam].frames[v.frame_pos].frame_index),
                                   v.rmse_px) for v in views if v.rmse_px > limit)  # fmt: skip
        views = [v for v in views if v.rmse_px <= limit]
        r = np.concatenate([_raw_units(res[id(v)], v) for v in views])
        res_chess = {id(v): _view_residuals(v, cams_fit, world_from_cam, target_from_world,
                                            chess_by_id, chess=True) for v in views}  # fmt: skip
        rc = np.concatenate([np.zeros((0, 2)), *res_chess.values()])
        unit_e = kind_e = None
        if edge_sigma is not None:
            ve = [
                _view_edges(v, cams_fit, world_from_cam, target_from_world, corners_by_id,
                            cfg.noise.edge_length_exponent)
                for v in views
            ]  # fmt: skip
            unit_e = np.concatenate([np.zeros(0)] + [e.unit_residuals(T, K) for e, T, K in ve])
            kind_e = np.concatenate([np.zeros(0, int)] + [e.kind for e, _, _ in ve])
        n_obs = (r.size if unit_e is None else len(unit_e)) + rc.size
        n_par = 6 * (len(world_from_cam) - 1) + 6 * len(target_from_world)
        n_par += len(motion_state.offsets_ms) - 1 if motion_state is not None else 0
        n_par += 6 * len(map_ref.corrections) if map_ref is not None else 0
        n_par += 4 * len(intr_prior)
        # the degrees of freedom shared out over the levels (corners only: n - p)
        dof = max(n_obs - n_par, 1) / n_obs
        sigma = _level(r, dof, cfg.noise.corner_sigma_floor_px)
        if unit_e is not None:
            for kind in (OFFSET, ANGLE):
                u = unit_e[kind_e == kind]
                if len(u):
                    edge_sigma[kind] = _level(u, dof, cfg.noise.corner_sigma_floor_px)
        if rc.size:
            chess_sigma = _level(rc, dof, cfg.noise.corner_sigma_floor_px)
        if cfg.noise.view_errors:
            view_noise = _set_view_scales(views, res, res_chess, cfg)
        return True

    graph, values, report = solve_passes(build, after_solve, last_pass + 1, cfg.solver)
    timings["solve"] = time.perf_counter() - t_start - sum(timings.values())

    t0 = time.perf_counter()
    marginals, marg_fail = camera_marginals(graph, values, sorted(world_from_cam))
    failures.update(marg_fail)
    time_offsets = []
    if motion_state is not None:
        moved = {}
        for v in views:
            moved[v.cam] = moved.get(v.cam, 0) + (v.target_at_exposure is not None)
        time_offsets = motion.offset_estimates(
            graph, values, names, sorted(world_from_cam), ref, moved
        )
    if on_solved is not None:
        on_solved(graph, values)
    timings["marginals"] = time.perf_counter() - t0

    def measurement_graph(who, intr, c, d, target_map=None):
        """The final pass's graph with other intrinsics or another target map (the cameras
        share the target poses)."""
        moved = [dataclasses.replace(cam, intrinsics=k) for cam, k in zip(cams, intr, strict=True)]
        rows, _ = graph_rows(moved, None, target_map=target_map)
        g, init = build_graph(rows, extra_factors)
        return g, at_solution(init, values)

    t0 = time.perf_counter()
    consider: dict = {}
    if marginals:
        # consider.map: the target map's placement error (graph/consider.py; not when refined)
        intr = [c.intrinsics for c in cams]
        used = {int(t) for v in views for t, k in zip(v.ids, v.corner_keep, strict=True) if k.any()}
        ms, map_params = target_map_consider(
            target, cfg.consider, cfg.graph.refine_tag_poses, used, corners_by_id,
            lambda m: measurement_graph(None, intr, None, None, m),
        )  # fmt: skip
        marginals, consider = consider_marginals(
            values, marginals, intr, [c.intrinsics_sigma for c in cams], None, None, ms,
            cfg.consider, measurement_graph, coupled=True, map_params=map_params,
            refined=set(intr_prior),
        )  # fmt: skip
    intr_info = _moving_intrinsics_info(graph, values, cams, intr_sigma, intr_prior, cfg,
                                        buildable)  # fmt: skip
    timings["consider"] = time.perf_counter() - t0

    results = []
    per_view: dict[str, list[float]] = {n: [] for n in names}
    for v in views:
        per_view[names[v.cam]].append(round(v.rmse_px, 4))
    for ci, cam in enumerate(cams):
        vs = [v for v in views if v.cam == ci]
        T = world_from_cam.get(ci)
        # the final pass's residuals, at the final poses
        r = np.concatenate([res[id(v)] for v in vs]) if vs and T is not None else np.zeros((0, 2))
        tags = {int(i) for v in vs for i in v.ids}
        distinct = {
            (int(i), c)
            for v in vs
            for i, kk in zip(v.ids, v.corner_keep, strict=True)
            for c in np.flatnonzero(kk)
        }
        # static landmarks count too: they also pin the camera down
        st = [o for o in statics if o.cam == ci]
        if st and T is not None:
            K = cams_fit[ci].intrinsics.K
            r = np.concatenate(
                [r, *(_static_residuals(o, K, T, tag_from_world, static_local) for o in st)]
            )
            tags |= {o.tag_id for o in st}
            distinct |= {(o.tag_id, c) for o in st for c in range(4)}
        # a detection is rejected when none of its corners entered (unknown id, no view pose,
        # view dropped); a corner, when its detection entered without it
        used = [v.corner_keep[v.corner_keep.any(axis=1)] for v in vs]
        n_used = sum(len(u) for u in used) + len(st)
        results.append(
            camera_result(
                cam,
                T,
                marginal=marginals.get(ci),
                depth_scale=depth_scale.get(ci),
                n_frames=len(vs),
                tags=tags,
                corners_distinct=distinct,
                residuals_px=r,
                n_tags_rejected=sum(len(f.ids) for f in cam.frames) - n_used,
                n_corners_rejected=sum(int((~u).sum()) for u in used),
                depth_residuals_m=None,
                n_depth_samples=sum(len(v.depth) for v in vs if v.depth is not None),
                failure=failures.get(ci, ""),
                consider=consider.get(ci),
                intrinsics=intr_info.get(ci),
                depth_status=depth_status(
                    cam, cfg.graph.use_depth, sum(len(v.depth) for v in vs if v.depth is not None)
                ),
                # the pooled level's RMSE (2 axes, dof share), as the noise model expects it
                expected_rmse_px=float(sigma * np.sqrt(2.0 * dof)) if len(r) else None,
            )
        )
    camera_edges = [
        CameraEdge((names[i], names[j]), cg.shared[(i, j)], n)
        for (i, j), (_, n) in sorted(cg.edges.items())
    ]
    moving = MovingReport(
        names[ref],
        len(by_set),
        len(views),
        dropped,
        camera_edges,
        [[names[i] for i in sorted(c)] for c in cg.components],
        per_view,
        sigma,
        static_tags=len(tag_from_world),
        chessboard_points=sum(len(v.chess_ids) for v in views),
        chessboard_points_dropped=n_chess_dropped,
        chessboard_sigma_px=chess_sigma if has_chess else None,
        edge_sigma_px=(edge_sigma[OFFSET], edge_sigma[ANGLE]) if edge_sigma else None,
        view_noise={names[c]: n for c, n in sorted(view_noise.items())} or None,
        time_offsets=time_offsets,
        motion_model=motion_choice,
        tag_corrections=map_ref.summary() if map_ref is not None else None,
    )
    noise = {
        "corner_sigma_px": sigma,
        "mode": "moving target: per-view shared errors"
        if view_noise
        else "moving target: frames independent",
    }
    if has_chess:
        noise["chessboard_sigma_px"] = chess_sigma
    if edge_sigma is not None:
        noise["corner_model"] = "edges"
        noise["edge_offset_sigma_px"] = edge_sigma[OFFSET]
        noise["edge_angle_sigma_px"] = edge_sigma[ANGLE]
    size = {
        "projection_factors": graph.size(),
        "target_poses": len(target_from_world),
        "cameras": len(world_from_cam),
    }
    timings["total"] = time.perf_counter() - t_start
    return CalibrationResult(results, report, noise, timings, size), moving


def _moving_intrinsics_prior(intr_sigma: dict, cfg: MovingConfig) -> dict[int, np.ndarray]:
    """graph.refine_intrinsics on the moving target's rows: camera -> its prior sigmas (px).
    on: every camera stating an uncertainty; auto and off: none (auto considers them: refined,
    TagSLAM test_4's halves agree worse, docs/accuracy.md "Intrinsics refined on a moving
    target")."""
    if cfg.graph.refine_intrinsics != "on":
        return {}
    out = {}
    for ci, sig in intr_sigma.items():
        s = intrinsics_graph.sigma_vector(sig)
        if np.any(s > 0):
            out[ci] = s
    return out


def _with_solved_intrinsics(cams, values: gtsam.Values, prior: dict) -> list:
    """The cameras with the solution's intrinsics where they are graph variables."""
    out = list(cams)
    for ci in prior:
        k = keys.intrinsics(ci)
        if values.exists(k):
            intr = intrinsics_graph.intrinsics_from(values.atCal3_S2(k), cams[ci].intrinsics)
            out[ci] = dataclasses.replace(cams[ci], intrinsics=intr)
    return out


def _moving_intrinsics_info(graph, values, cams, intr_sigma, prior, cfg, buildable=True) -> dict:
    """Per camera what its intrinsics got (JSON): refined ones with the posterior and its
    sigmas, and the data's own fx sigma from the posterior information minus the prior's."""
    out = {}
    considered = cfg.consider.intrinsics == "considered"
    marg = None
    if prior:
        try:
            marg = gtsam.Marginals(graph, values)
        except RuntimeError as exc:
            log.warning("refined intrinsics: marginals failed (%s)", str(exc).splitlines()[0])
    for ci, sig in intr_sigma.items():
        stated = intrinsics_graph.sigma_vector(sig)
        info = intrinsics_graph.IntrinsicsInfo(
            "considered" if considered and np.any(stated > 0) else "fixed", cams[ci].intrinsics,
            stated,
        )  # fmt: skip
        k = keys.intrinsics(ci)
        if cfg.graph.refine_intrinsics == "auto" and info.treatment == "considered":
            info.why = "graph.refine_intrinsics=auto: a moving target's are considered, not refined"
        elif not buildable and cfg.graph.refine_intrinsics == "on":
            info.why = "not refined with graph.refine_tag_poses' rows"
        if ci in prior and values.exists(k):
            info.treatment = "refined"
            info.why = f"graph.refine_intrinsics={cfg.graph.refine_intrinsics} (moving target)"
            if marg is not None:
                cov5 = marg.marginalCovariance(k)
                intrinsics_graph.set_posterior(info, values.atCal3_S2(k), cov5)
                p_fx = info.posterior_sigma_px[0] ** 2
                data_info = 1.0 / p_fx - 1.0 / stated[0] ** 2
                data_f = 1.0 / np.sqrt(data_info) if data_info > 0 else np.inf
                info.why += f": the data give fx to {data_f:.2f} px, its calibration to "
                info.why += f"{stated[0]:.2f}"
        out[ci] = info
    return out


def _rows(
    cams,
    views,
    world_from_cam,
    target_from_world,
    corners_by_id,
    ref,
    sigma,
    huber_k,
    anchor_set=None,
    chess_by_id=None,
    chess_sigma=None,
    edge_sigma=None,
    edge_length_exponent=0.5,
    motion_state: MotionState | None = None,
    map_ref: MapRefinement | None = None,
    refined: frozenset[int] | set[int] = frozenset(),
) -> GraphRows:
    """The moving target's rows: one target pose per synced set (epoch), the views' corner or
    edge rows and their chessboard corners (target.motion: the views at their exposure;
    graph.refine_tag_poses: a factor per (view, tag) with the tag's map correction)."""
    rows = GraphRows([c.intrinsics for c in cams], dict(world_from_cam))
    if motion_state is not None:
        motion_state.plan(
            [(v.set_index, v.cam, v.time_ns) for v in views if v.set_index in target_from_world]
        )

    def view_motion(v: View):  # target.motion: the view at its own exposure time, or None
        return None if motion_state is None else motion_state.view(v.set_index, v.cam)

    def add_moved(v: View, vm, points, px, level):  # points seen at the view's exposure time
        x_key = keys.world_from_cam(v.cam)
        if v.cam in refined:  # graph.refine_intrinsics: the calibration a variable
            factor = intrinsics_graph.points_factor_k(
                points, px, level * v.sigma_scale, huber_k, vm.factor_keys(x_key),
                functools.partial(motion.camera_in_target, x_key=x_key, vm=vm),
                keys.intrinsics(v.cam),
            )  # fmt: skip
        else:
            factor = motion.point_factor(cams[v.cam].intrinsics.K, points, px,
                                         level * v.sigma_scale, huber_k, x_key, vm)  # fmt: skip
        rows.factors.append(factor)

    # the gauge: the reference camera, or the target at the reference frame, held in place
    anchor_key, anchor_pose = (
        (keys.world_from_cam(ref), world_from_cam[ref])
        if anchor_set is None
        else (keys.moving_target(anchor_set), target_from_world[anchor_set])
    )
    rows.pose_priors.append((anchor_key, anchor_pose, gtsam.noiseModel.Isotropic.Sigma(6, 1e-6)))
    for k, T in target_from_world.items():
        rows.target_from_world[keys.moving_target(k)] = T
    point_key: dict[tuple[int, int], int] = {}
    for v in views:
        if v.set_index not in target_from_world:
            continue
        noise = projection_noise(sigma * v.sigma_scale, huber_k)
        o_key, x_key = keys.moving_target(v.set_index), keys.world_from_cam(v.cam)
        vm = view_motion(v)
        if edge_sigma is not None:
            e, _, K = _view_edges(v, cams, world_from_cam, target_from_world, corners_by_id,
                                  edge_length_exponent)  # fmt: skip
            if len(e) and map_ref is not None:  # graph.refine_tag_poses: a factor per tag
                sig = _edge_level(e, edge_sigma) * e.scale * v.sigma_scale
                _add_tag_edge_factors(rows.factors, v, e, sig, K, huber_k, x_key, o_key, vm)
            elif len(e):
                sig = _edge_level(e, edge_sigma) * e.scale * v.sigma_scale
                if vm is None:
                    rows.edges.append(EdgeBlock(v.cam, o_key, e, sig, huber_k, "huber"))
                elif v.cam in refined:
                    rows.factors.append(intrinsics_graph.edge_rows_factor_k(
                        e, sig, huber_k, vm.factor_keys(x_key),
                        functools.partial(motion.camera_in_target, x_key=x_key, vm=vm),
                        keys.intrinsics(v.cam)))  # fmt: skip
                else:
                    rows.factors.append(motion.edge_factor(K, e, sig, huber_k, x_key, vm))
            continue
        if vm is not None:
            pts = [corners_by_id[int(t)][kk] for t, kk in zip(v.ids, v.corner_keep, strict=True)]
            add_moved(v, vm, np.concatenate(pts), v.corners_px[v.corner_keep], sigma)
            continue
        for i, tid in enumerate(v.ids):
            for c in np.flatnonzero(v.corner_keep[i]):
                key = (int(tid), int(c))
                if key not in point_key:
                    point_key[key] = keys.map_point(len(point_key))
                    rows.points[point_key[key]] = corners_by_id[int(tid)][c]
                if v.undistort_jacobian is not None:  # the lens stretch (docs/method.md)
                    noise = lens_projection_noise(
                        sigma * v.sigma_scale, v.undistort_jacobian[i, c], huber_k
                    )
                rows.reprojections.add(v.cam, o_key, point_key[key], v.corners_px[i, c], noise)
    # ChArUco chessboard corners: landmarks Q(point id), their own sigma level
    for v in views:
        if v.set_index not in target_from_world or not len(v.chess_ids) or not chess_sigma:
            continue
        vm = view_motion(v)
        if vm is not None:
            add_moved(v, vm, np.stack([chess_by_id[int(i)] for i in v.chess_ids]), v.chess_px,
                      chess_sigma)  # fmt: skip
            continue
        chess_noise = projection_noise(chess_sigma * v.sigma_scale, huber_k)
        for pid, uv in zip(v.chess_ids, v.chess_px, strict=True):
            key = keys.chessboard_point(pid)
            rows.points.setdefault(key, chess_by_id[int(pid)])
            rows.reprojections.add(v.cam, keys.moving_target(v.set_index), key, uv, chess_noise)
    return rows


def _add_tag_edge_factors(factors: list, v: View, e, sig, K, huber_k, x_key, o_key, vm) -> None:
    """A view's edge rows split by tag, each with its tag's map correction (map_refine.py)."""
    corner_tag = np.concatenate(
        [np.full(int(kk.sum()), int(t)) for t, kk in zip(v.ids, v.corner_keep, strict=True)]
    )
    if vm is None:
        base_keys, base = [o_key, x_key], map_refine.target_camera_pose(o_key, x_key)
    else:
        base_keys = vm.factor_keys(x_key)
        base = functools.partial(motion.camera_in_target, x_key=x_key, vm=vm)
    rows_of = map_refine.split_by_tag(e, corner_tag)
    for tid, rows in rows_of.items():
        sel = corner_tag[e.a] == tid
        factors.append(map_refine.tag_edge_factor(K, rows, sig[sel], huber_k, tid, base_keys, base))


def _set_view_scales(views, res, res_chess, cfg):
    """Estimate the per-view shared error levels from the residuals (marker and chessboard
    corners, view id -> (N, 2)) and set each view's sigma scale; camera -> its levels."""
    per_view = [ViewResiduals(v.cam, v.set_index, np.concatenate([res[id(v)], res_chess[id(v)]]))
                for v in views]  # fmt: skip
    levels = estimate_view_noise(
        per_view, cfg.noise.corner_sigma_floor_px, cfg.noise.corner_sigma_prior_dof
    )
    for v, r in zip(views, per_view, strict=True):
        v.sigma_scale = view_sigma_scale(len(r.residuals_px), levels.get(v.cam))
    return levels


def _poses(values: gtsam.Values, key, indices) -> dict[int, np.ndarray]:
    """index -> the solved Pose3 of key(index) as a 4x4 matrix."""
    return {i: values.atPose3(key(i)).matrix() for i in indices}


def _level(residuals: np.ndarray, dof: float, floor_px: float) -> float:
    """A pixel sigma level by the static estimator (noise.sigma_levels), every residual its
    own repeat group (the views are independent): the mean square over their share `dof` of
    the degrees of freedom, never below floor_px."""
    if not len(residuals):
        return floor_px
    share = residuals.size * (1.0 - dof)  # the parameters these residuals absorbed
    groups = np.arange(len(residuals))
    return float(sigma_levels(residuals, groups, 0.0, share, floor_px, clip=False)[0])


def _edge_level(e: LocalEdges, edge_sigma: dict[int, float]) -> np.ndarray:
    """(R,) the level of each row's kind (END: offset and angle variances added)."""
    end = float(np.hypot(edge_sigma[OFFSET], edge_sigma[ANGLE]))
    return np.where(
        e.kind == OFFSET, edge_sigma[OFFSET], np.where(e.kind == ANGLE, edge_sigma[ANGLE], end)
    )


# noise.detector_sigmas: a view's edge rows are scaled by their corners' detector sigma over this
# (per axis, px): an edge-fitted corner of a 6 px cell seen face-on at 0.45 px blur.
DETECTOR_SIGMA_REF_PX = float(corner_sigma_px(CORNER_EDGES, 6.0, 1.0, 0.45))


def _view_edges(v: View, cams, world_from_cam, target_from_world, corners_by_id, length_exponent):
    """(the view's edge rows, its target_from_cam, K) at the current poses."""
    T = _target_pose(v, target_from_world) @ world_from_cam[v.cam]
    K = cams[v.cam].intrinsics.K
    e = view_edges(
        v.ids, v.corners_px, v.corner_keep, corners_by_id, T, K, length_exponent,
        v.undistort_jacobian,
    )  # fmt: skip
    if v.corner_rel_sigma is not None and len(e.a):
        # the rows' corners in view_edges' order (tag by tag, kept corners), their mean factor
        rel = np.concatenate([v.corner_rel_sigma[i][v.corner_keep[i]] for i in range(len(v.ids))])
        e.scale = e.scale * 0.5 * (rel[e.a] + rel[e.b])
    return e, T, K


def _view_chessboard(f, T, ids, cp, keep, corners_by_id, chess_by_id, K, cfg):
    """The view's chessboard corners within view_inlier_px of its PnP pose, and the pose
    refined on its kept tag corners plus those points: (target_from_cam, ids, px, n dropped)."""
    empty = np.zeros(0, dtype=np.int64), np.zeros((0, 2))
    if not chess_by_id or not len(f.chessboard_ids):
        return (T, *empty, 0)
    uniq, counts = np.unique(f.chessboard_ids, return_counts=True)
    once = set(int(i) for i in uniq[counts == 1])
    sel = np.array([int(i) in once and int(i) in chess_by_id for i in f.chessboard_ids], bool)
    pids = np.asarray(f.chessboard_ids, dtype=np.int64)[sel]
    px = np.asarray(f.chessboard_px, dtype=float).reshape(-1, 2)[sel]
    if not len(pids):
        return (T, *empty, 0)
    obj = np.stack([chess_by_id[int(i)] for i in pids])

    def errors(target_from_cam):
        return np.linalg.norm(px - project_points(K, invert_pose(target_from_cam), obj), axis=1)

    ok = errors(T) < cfg.view_inlier_px
    if ok.any():
        tag_obj = np.stack([corners_by_id[int(i)] for i in ids])[keep]
        all_obj = np.concatenate([tag_obj, obj[ok]])
        all_px = np.concatenate([cp[keep], px[ok]])
        cam_from_target = invert_pose(T)
        rvec = cv2.Rodrigues(cam_from_target[:3, :3])[0]
        tvec = cam_from_target[:3, 3].reshape(3, 1).copy()
        try:
            rvec, tvec = cv2.solvePnPRefineLM(
                all_obj.reshape(-1, 1, 3), all_px.reshape(-1, 1, 2), K, None, rvec, tvec
            )
            T_new = invert_pose(make_pose(cv2.Rodrigues(rvec)[0], tvec.reshape(3)))
            if np.all(np.isfinite(T_new)):
                T = T_new
                ok = errors(T) < cfg.view_inlier_px
        except cv2.error:
            pass
    return T, pids[ok], px[ok], int((~ok).sum())


def _raw_units(residuals: np.ndarray, v: View) -> np.ndarray:
    """(N, 2) a view's corner residuals (`_view_residuals`) in raw-image pixels: each through
    the inverse of its corner's lens Jacobian (unchanged without a lens model), so that the
    level estimated from them is the detector's, as the lens-stretched rows expect."""
    if v.undistort_jacobian is None or not len(residuals):
        return residuals
    J = np.asarray(v.undistort_jacobian, float)[v.corner_keep]
    return np.linalg.solve(J, residuals[..., None])[..., 0]


def _view_residuals(v: View, cams, world_from_cam, target_from_world, points_by_id,
                    chess: bool = False) -> np.ndarray:  # fmt: skip
    """(N, 2) measured - predicted px of the view's kept tag corners (chess: its chessboard
    corners) at the current poses; points_by_id: the map's corners (chessboard points)."""
    obj = (
        [points_by_id[int(i)][None] for i in v.chess_ids]
        if chess
        else [points_by_id[int(t)][kk] for t, kk in zip(v.ids, v.corner_keep, strict=True)]
    )
    if not obj or v.set_index not in target_from_world or v.cam not in world_from_cam:
        return np.zeros((0, 2))
    cam_from_target = invert_pose(_target_pose(v, target_from_world) @ world_from_cam[v.cam])
    px = v.chess_px if chess else v.corners_px[v.corner_keep]
    return px - project_points(cams[v.cam].intrinsics.K, cam_from_target, np.concatenate(obj))


def reference_index(names: list[str], reference_camera: str | None) -> int:
    """The reference camera's index (world.reference_camera; default the first camera)."""
    if reference_camera is None:
        return 0
    if reference_camera not in names:
        raise ConfigError(
            None,
            f"world.reference_camera={reference_camera!r} is not a camera of this recording",
            f"use one of {', '.join(names)}",
        )
    return names.index(reference_camera)


def _check_reference_sees_target(views: list[View], names: list[str], ref: int, chosen) -> None:
    """The world is the reference camera: it must see the target (a pose) in some frame."""
    if any(v.cam == ref for v in views):
        return
    if not views:
        raise NoDataError(
            None,
            "no camera saw the target whole enough for a pose (tags of the marker map, corners "
            "consistent with one pose)",
            "check that the marker map (markers.path) is the recorded target and its dictionary "
            "(detect.dictionary) the printed one",
        )
    n = {ci: sum(v.cam == ci for v in views) for ci in range(len(names))}
    best = max(n, key=lambda ci: (n[ci], -ci))
    how = f"world.reference_camera={chosen}" if chosen else "the default: the first camera"
    raise ConfigError(
        None,
        f"the reference camera {names[ref]} ({how}) never saw the target whole enough for a pose, "
        "so it cannot be the world the others are placed in",
        f"set world.reference_camera to a camera that sees the target, e.g. "
        f"world.reference_camera={names[best]} ({n[best]} target views)",
    )


def _shared_sets(views: list[View]) -> list[int]:
    """The sync sets two or more cameras' views see (the ones that carry motion information)."""
    n: dict[int, int] = {}
    for v in views:
        n[v.set_index] = n.get(v.set_index, 0) + 1
    return sorted(k for k, c in n.items() if c >= 2)


def _target_pose(v: View, target_from_world: dict[int, np.ndarray]) -> np.ndarray:
    """target_from_world at the view's exposure (target.motion) or its set's pose."""
    return (
        v.target_at_exposure
        if v.target_at_exposure is not None
        else (target_from_world[v.set_index])
    )


def _anchor_set(reference_frame, sync, cams, ref, target_from_world) -> int | None:
    """The synced frame set holding the reference camera's frame `reference_frame`."""
    if reference_frame is None:
        return None
    col = sync.matches[:, ref]
    for k in np.flatnonzero(col >= 0):
        if cams[ref].frames[int(col[k])].frame_index == int(reference_frame):
            if k not in target_from_world:
                break
            return int(k)
    raise ConfigError(
        None,
        f"world.reference_frame={reference_frame}: the target was not seen in that frame of "
        f"{cams[ref].name}",
        "choose a frame where the reference camera sees the target (see moving_target.per_view_"
        "rmse_px in a previous result) or use world.reference_camera only",
    )


def _target_poses(by_set: dict[int, list[View]], world_from_cam: dict) -> dict[int, np.ndarray]:
    """target_from_world per frame set, from its view with the most kept corners."""
    out = {}
    for k, vs in by_set.items():
        vs = [v for v in vs if v.cam in world_from_cam]
        if vs:
            v = max(vs, key=lambda v: int(v.corner_keep.sum()))
            out[k] = v.target_from_cam @ invert_pose(world_from_cam[v.cam])
    return out


def _tag_local_corners(corners_by_id: dict[int, np.ndarray], size_m: float) -> np.ndarray:
    """(4, 3) corners of a tag of size_m in its own frame (centre origin, z out of the tag),
    in the target map's corner order (so static tags follow the same convention)."""
    c = next(iter(corners_by_id.values()))
    x = c[1] - c[0]
    y = c[3] - c[0]
    x /= np.linalg.norm(x)
    y -= x * (x @ y)
    y /= np.linalg.norm(y)
    z = np.cross(x, y)
    local = (c - c.mean(axis=0)) @ np.column_stack([x, y, z])
    return local * (size_m / np.mean(np.linalg.norm(np.roll(c, -1, axis=0) - c, axis=1)))


def _relocate_weak_cameras(statics, cams, world_from_cam, support, ref, local, min_support):
    """Cameras placed through few shared target frames (cam0 of the TagSLAM set sees the wand
    once) are re-located by the static initialiser (graph/initialise.py: RANSAC over tags) on
    the median corners of the static tags, posed as the well-placed cameras see them; if the
    reference camera is such a camera, everything is re-expressed in its new pose."""
    weak = [ci for ci in world_from_cam if support.get(ci, 0) < min_support]
    strong = {ci: T for ci, T in world_from_cam.items() if ci not in weak}
    if not weak or not strong:
        return world_from_cam
    tags = _init_static_tags([o for o in statics if o.cam in strong], cams, strong, local)
    tag_map = {tid: transform_points(invert_pose(T), local) for tid, T in tags.items()}
    medians = _static_medians([o for o in statics if o.tag_id in tags])
    out = dict(world_from_cam)
    for ci in weak:
        seen = sorted(tid for c, tid in medians if c == ci)
        if len(seen) < 2:
            continue
        frame = FrameObservation(0, 0, np.array(seen), np.stack([medians[(ci, t)] for t in seen]))
        init = initialise_camera(
            dataclasses.replace(cams[ci], frames=[frame]), tag_map, InitConfig()
        )
        if init.ok and sum(int(k.sum()) for k in init.corner_keep) >= 8:
            out[ci] = init.world_from_cam
    if ref in weak:  # the world is the reference camera: re-anchor
        ref_from_world = invert_pose(out[ref])
        out = {ci: ref_from_world @ T for ci, T in out.items()}
    return out


def _init_static_tags(statics, cams, world_from_cam, local) -> dict[int, np.ndarray]:
    """tag_from_world of each static tag: both IPPE solutions of its median corners in every
    camera that sees it; the candidate that most cameras agree with (RMS < 10 px: initial camera
    poses may still be off), then the lowest error among those cameras."""
    by_tag: dict[int, dict[int, list[np.ndarray]]] = {}
    for o in statics:
        if o.cam in world_from_cam:
            by_tag.setdefault(o.tag_id, {}).setdefault(o.cam, []).append(o.corners_px)
    out = {}
    for tid, per_cam in by_tag.items():
        med = {ci: np.median(np.stack(v), axis=0) for ci, v in per_cam.items()}
        best, best_score = None, (-1, np.inf)
        for ci, uv in med.items():
            K = cams[ci].intrinsics.K
            for cam_from_tag in single_tag_hypotheses(local, uv, K):
                world_from_tag = world_from_cam[ci] @ cam_from_tag
                rms = []
                for cj, uvj in med.items():
                    cam_from_world = invert_pose(world_from_cam[cj])
                    e = tag_errors(
                        cam_from_world @ world_from_tag,
                        cams[cj].intrinsics.K,
                        local[None],
                        uvj[None],
                    )
                    rms.append(float(np.sqrt(np.mean(np.minimum(e, 1e3) ** 2))))
                rms = np.array(rms)
                agree = rms < 10.0
                score = (int(agree.sum()), float(rms[agree].sum()))
                if score[0] > best_score[0] or (
                    score[0] == best_score[0] and score[1] < best_score[1]
                ):
                    best, best_score = invert_pose(world_from_tag), score
        if best is not None:
            out[tid] = best
    return out


def _static_tag_rows(
    rows: GraphRows,
    cams,
    statics,
    tag_from_world,
    local,
    sigma,
    huber_k,
    world_from_cam=None,
    edge_sigma=None,
    edge_length_exponent=0.5,
) -> None:
    """Static landmarks: each tag a second, static target (one epoch, no prior). A static
    camera seeing a static tag repeats the same measurement every frame (its error repeats too:
    docs/method.md), so the N repeats enter as their median with the single-frame sigma: the
    information of N factors of sigma * sqrt(N), N times cheaper. With edge_sigma (the edge-line
    model), one edge block per (camera, tag) on its median."""
    if not statics:
        return
    for tid, T in tag_from_world.items():
        rows.target_from_world[keys.tag_pose(tid)] = T
    if edge_sigma is not None:
        lens = _static_jacobians(statics)
        for (ci, tid), uv in _static_medians(statics).items():
            K = cams[ci].intrinsics.K
            T = tag_from_world[tid] @ world_from_cam[ci]
            jac = None if lens[(ci, tid)] is None else lens[(ci, tid)][None]
            e = view_edges(np.array([tid]), uv[None], np.ones((1, 4), bool), {tid: local}, T, K,
                           edge_length_exponent, jac)  # fmt: skip
            sig = _edge_level(e, edge_sigma) * e.scale
            rows.edges.append(EdgeBlock(ci, keys.tag_pose(tid), e, sig, huber_k, "huber"))
        return
    for tid in tag_from_world:
        for c in range(4):
            rows.points[keys.tag_corner_point(tid, c)] = local[c]
    lens = _static_jacobians(statics)
    for (ci, tid), uv in _static_medians(statics).items():
        jac = lens[(ci, tid)]
        for c in range(4):
            p_key = keys.tag_corner_point(tid, c)
            noise = lens_projection_noise(sigma, None if jac is None else jac[c], huber_k)
            rows.reprojections.add(ci, keys.tag_pose(tid), p_key, uv[c], noise)


def _static_medians(statics) -> dict[tuple[int, int], np.ndarray]:
    """(camera, tag) -> median corners over the frames that camera saw the tag in."""
    groups: dict[tuple[int, int], list[np.ndarray]] = {}
    for o in statics:
        groups.setdefault((o.cam, o.tag_id), []).append(o.corners_px)
    return {k: np.median(np.stack(v), axis=0) for k, v in groups.items()}


def _static_jacobians(statics) -> dict[tuple[int, int], np.ndarray | None]:
    """(camera, tag) -> (4, 2, 2) median lens Jacobians of its corners over the frames (a static
    camera sees a static tag in the same place), None without a lens model."""
    groups: dict[tuple[int, int], list[np.ndarray | None]] = {}
    for o in statics:
        groups.setdefault((o.cam, o.tag_id), []).append(o.undistort_jacobian)
    return {
        k: None if any(j is None for j in v) else np.median(np.stack(v), axis=0)
        for k, v in groups.items()
    }


def _static_residuals(o: StaticObs, K, world_from_cam, tag_from_world, local) -> np.ndarray:
    cam_from_tag = invert_pose(world_from_cam) @ invert_pose(tag_from_world[o.tag_id])
    return o.corners_px - project_points(K, cam_from_tag, local)


def _view_depth_samples(v: View, K: np.ndarray, planes) -> DepthPlaneSamples:
    d = v.depth
    rays = np.column_stack([d.uv_px, np.ones(len(d))]) @ np.linalg.inv(K).T
    normals = np.stack([planes[int(t)][0] for t in d.tag_ids])
    offsets = np.array([planes[int(t)][1] for t in d.tag_ids])
    return DepthPlaneSamples.from_arrays(rays, d.tag_ids, normals, offsets, d.depth_m)


def _depth_base_sigma(v: View, K: np.ndarray, planes, cfg: MovingConfig) -> np.ndarray:
    """The depth model sigma k z^2 (1 + confidence / scale) of the view's samples, z the depth
    its PnP pose predicts: at the measured z, samples that noise puts near the camera got a tiny
    sigma and pulled the depth scale to 0 (tests/test_priors.py, 0.3 z^2 depth noise)."""
    res, _, _ = depth_plane_residuals(pose3(v.target_from_cam), 1.0,
                                      _view_depth_samples(v, K, planes), False)  # fmt: skip
    z, n = res + v.depth.depth_m, cfg.noise
    return n.depth_sigma_k_per_m * z**2 * (1.0 + v.depth.confidence / n.depth_confidence_scale)


def _depth_rows(rows: GraphRows, cams, views, target_from_world, planes, sigma_b, cfg) -> bool:
    """Depth rows, one block per view; each camera's depth scale with its prior. The target
    moves, so views are independent: sigma = model sigma x the camera's measured level sigma_b."""
    used = False
    for v in views:
        if v.depth is None or not len(v.depth) or v.set_index not in target_from_world:
            continue
        rows.depth_scale.setdefault(v.cam, (1.0, cfg.graph.depth_scale_sigma))
        samples = _view_depth_samples(v, cams[v.cam].intrinsics.K, planes)
        sig = v.depth_sigma_m * sigma_b.get(v.cam, 1.0)
        hk = np.full(len(sig), cfg.noise.huber_k)
        rows.depth.append(DepthBlock(v.cam, keys.moving_target(v.set_index), samples, sig, hk))
        used = True
    return used


def _depth_sigma_b(cams, views, world_from_cam, target_from_world, scale, planes, cfg):
    """Per camera: the level of the depth residuals in units of the depth model sigma, by the
    static estimator (noise.sigma_levels: core scale, the views independent singleton groups),
    at the given poses and depth scales (camera -> s; 1 when absent).

    Estimated at the initial values too, as the static graph does: with the model's prior level
    a camera whose depth is far noisier than the model says (tests/test_priors.py, 0.3 z^2)
    pulls its scale to ~0 in the first solve, and a level read there sees z_meas, not noise."""
    r, cam = [], []
    for v in views:
        if v.depth is None or not len(v.depth) or v.set_index not in target_from_world:
            continue
        samples = _view_depth_samples(v, cams[v.cam].intrinsics.K, planes)
        C = pose3(_target_pose(v, target_from_world) @ world_from_cam[v.cam])
        res, _, _ = depth_plane_residuals(C, scale.get(v.cam, 1.0), samples, False)
        r.append(res / v.depth_sigma_m)
        cam.append(np.full(len(res), v.cam))
    if not r:
        return {}
    r, cam = np.concatenate(r), np.concatenate(cam)
    out = {}
    for ci in np.unique(cam):  # each camera its own level (its depth noise is its own)
        sel = cam == ci
        out[int(ci)] = float(sigma_levels(r[sel], np.arange(int(sel.sum())), 0.0, 0, 0.05,
                                          core_only=True)[0])  # fmt: skip
    return out
