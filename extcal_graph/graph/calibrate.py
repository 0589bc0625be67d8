"""The graph stage end to end: initialise, weight honestly, build, solve, re-weight, solve,
marginals, per-camera diagnostics. Input: CameraObservations + marker map; output: plain data."""

from __future__ import annotations

import dataclasses
import logging
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import gtsam
import numpy as np

from extcal_graph.depth_samples import DepthSamplingConfig, median_depth_5x5
from extcal_graph.geometry import invert_pose, pinhole_pixels, transform_points
from extcal_graph.graph import keys
from extcal_graph.graph.build import (
    GraphConfig,
    corner_residuals_px,
    depth_residuals_m,
    object_graph,
    refined_corner_points,
)
from extcal_graph.graph.consider import (
    ConsiderConfig,
    at_solution,
    camera_intrinsics_sigma,
    consider_marginals,
    map_sigma,
)
from extcal_graph.graph.edges import (
    ANGLE,
    END,
    OFFSET,
    EdgeMeasurements,
    collect_edges,
    corner_scale2,
    group_leverages,
    tag_unit_rms,
)
from extcal_graph.graph.factors import FactorAdder
from extcal_graph.graph.frame_select import keep_best_frames
from extcal_graph.graph.initialise import CameraInit, InitConfig, initialise_camera
from extcal_graph.graph.intrinsics import plan_intrinsics, set_posterior, solve_lm
from extcal_graph.graph.marginals import CameraMarginal, camera_marginals
from extcal_graph.graph.measurements import collect_corners, collect_depth
from extcal_graph.graph.noise import (
    NoiseConfig,
    per_measurement_sigma,
    regroup,
    sigma_levels,
    systematic_sigma,
    temporal_sigma,
)
from extcal_graph.graph.result import CalibrationResult, DepthVerify, camera_result, depth_status
from extcal_graph.graph.solve import SolverConfig, solve_passes
from extcal_graph.markers import MarkerMap
from extcal_graph.observations import CameraObservations

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class CalibrationConfig:
    init: InitConfig = field(default_factory=InitConfig)
    noise: NoiseConfig = field(default_factory=NoiseConfig)
    graph: GraphConfig = field(default_factory=GraphConfig)
    solver: SolverConfig = field(default_factory=SolverConfig)
    depth_sampling: DepthSamplingConfig = field(default_factory=DepthSamplingConfig)
    min_corners_in_graph: int = 4
    best_k: int | None = None  # keep the best K frames per camera after initialisation
    consider: ConsiderConfig = field(default_factory=ConsiderConfig)


def _depth_verify(
    cam: CameraObservations,
    world_from_cam: np.ndarray | None,
    tag_ids: set[int],
    corners_by_id: dict[int, np.ndarray],
    cfg: DepthSamplingConfig,
) -> DepthVerify:
    if world_from_cam is None or cam.verify_depth_m is None or not tag_ids:
        return DepthVerify(None, 0)
    pts = np.concatenate([corners_by_id[t] for t in sorted(tag_ids)])
    pc = transform_points(invert_pose(world_from_cam), pts)
    front = pc[:, 2] > 1e-6
    pc = pc[front]
    K = cam.intrinsics.K
    uv = pinhole_pixels(K, pc)
    z_meas = median_depth_5x5(cam.verify_depth_m, uv, cfg)
    ok = np.isfinite(z_meas)
    if not ok.any():
        return DepthVerify(None, 0)
    err = z_meas[ok] - pc[ok, 2]
    return DepthVerify(float(np.sqrt(np.mean(err**2))), int(ok.sum()))


def _weights(corners, depth, cfg: NoiseConfig, sigma_b_corner, sigma_b_depth, sig_e_c, sig_e_d):
    corners.sigma_px, single_c = per_measurement_sigma(
        corners.scale, corners.group, sigma_b_corner, sig_e_c, cfg.correlated_repeats
    )
    corners.sigma_along_px, _ = per_measurement_sigma(
        corners.scale_along, corners.group, sigma_b_corner, sig_e_c, cfg.correlated_repeats
    )
    depth.sigma_m, single_d = per_measurement_sigma(
        depth.base_sigma_m, depth.group, sigma_b_depth, sig_e_d, cfg.correlated_repeats
    )
    return cfg.huber_k * single_c / corners.sigma_px, cfg.huber_k * single_d / np.maximum(
        depth.sigma_m, 1e-12
    )


def calibrate_observations(
    cams: Sequence[CameraObservations],
    marker_map: MarkerMap,
    cfg: CalibrationConfig,
    extra_factors: Sequence[FactorAdder] = (),
    inits: Sequence[CameraInit] | None = None,
) -> CalibrationResult:
    """Jointly calibrate every camera in one graph (static object = world). `inits`: initial
    PnP results already computed with cfg.init for these cameras (e.g. by the ground plan)."""
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    corners_by_id = marker_map.corners_by_id()
    if inits is None:
        inits = [initialise_camera(c, corners_by_id, cfg.init) for c in cams]
    inits = list(inits)
    if cfg.best_k is not None:
        pairs = [
            keep_best_frames(c, i, corners_by_id, cfg.best_k)
            for c, i in zip(cams, inits, strict=True)
        ]
        cams = [p[0] for p in pairs]
        inits = [p[1] for p in pairs]
    timings["initialise"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    corners = collect_corners(
        list(cams),
        inits,
        corners_by_id,
        min_cos=float(np.cos(np.radians(cfg.init.max_view_angle_deg)))
        if cfg.noise.view_angle_weighting
        else 1.0,
        exponent=cfg.noise.view_angle_exponent,
        exponent_along=cfg.noise.view_angle_exponent_along,
    )
    depth = collect_depth(
        list(cams),
        inits,
        corners_by_id,
        cfg.noise.depth_sigma_k_per_m,
        cfg.noise.depth_confidence_scale,
    )
    intrinsics = [c.intrinsics for c in cams]
    edges = (
        collect_edges(
            corners, _predicted_corners(cams, inits, corners_by_id), cfg.noise.edge_length_exponent
        )
        if cfg.noise.corner_model == "edges" and not cfg.graph.refine_tag_poses
        else None
    )

    # cameras that cannot enter the graph at all
    failures: dict[int, str] = {}
    for ci, init in enumerate(inits):
        if not init.ok:
            failures[ci] = init.reason
            continue
        distinct = {
            (t, c)
            for t, c in zip(
                corners.tag_id[corners.cam == ci], corners.corner[corners.cam == ci], strict=True
            )
        }
        if len(distinct) < cfg.min_corners_in_graph:
            failures[ci] = (
                f"only {len(distinct)} distinct corners agree with the marker map: the pose is "
                f"undetermined (need >= {cfg.min_corners_in_graph})"
            )
    solvable = {ci: inits[ci].world_from_cam for ci in range(len(cams)) if ci not in failures}

    # temporal scatter inside repeat groups
    sig_e_c = temporal_sigma(corners.unit_residuals(corners.uv_px), corners.group)
    sig_e_d = temporal_sigma(depth.depth_m, depth.group, np.maximum(depth.base_sigma_m, 1e-12))
    sig_e_e = None
    sigma_b_c = np.full(len(corners), cfg.noise.corner_sigma_px)
    sigma_b_d = np.ones(len(depth))
    sigma_b_e = None
    if edges is not None:
        sig_e_e = _edge_temporal_sigmas(edges, _edge_unit_residuals(edges, corners, solvable,
                                                                    intrinsics))  # fmt: skip
        # an isotropic corner sigma s puts s / sqrt(2) on each line parameter
        sigma_b_e = np.full(len(edges), cfg.noise.corner_sigma_px / np.sqrt(2.0))
        sigma_b_e[edges.kind == END] = cfg.noise.corner_sigma_px
    sig_e = (sig_e_c, sig_e_d, sig_e_e)
    # the prior weights first: the edge leverages of the first estimate use them
    hk_c, hk_d, hk_e = _all_weights(corners, depth, edges, cfg.noise, sigma_b_c, sigma_b_d,
                                    sigma_b_e, sig_e)  # fmt: skip

    # sigma_b from the residuals at the initial poses: in the static mode each initial pose is
    # already the reprojection least-squares optimum of its camera (PnP refined on all inliers)
    scale0: dict[int, float] = {}
    if cfg.noise.estimate_from_residuals and solvable:
        scale0 = _initial_depth_scales(depth, solvable, intrinsics)
        sigma_b_c, sigma_b_d, sigma_b_e = _estimate_levels(
            corners, depth, edges, solvable, scale0, intrinsics, sig_e, cfg
        )
        hk_c, hk_d, hk_e = _all_weights(corners, depth, edges, cfg.noise, sigma_b_c, sigma_b_d,
                                        sigma_b_e, sig_e)  # fmt: skip
    timings["measurements"] = time.perf_counter() - t0

    problem = None
    world_from_cam: dict[int, np.ndarray] = {}
    scale: dict[int, float] = {}
    poses, initial_scale = solvable, scale0

    def build(pass_: int):
        nonlocal problem
        problem = object_graph(
            intrinsics,
            poses,
            corners,
            depth,
            hk_c,
            hk_d,
            cfg.graph,
            initial_scale=initial_scale or None,
            extra_factors=extra_factors,
            edges=edges,
            edge_robust_k=hk_e,
        )
        return problem.graph, problem.initial

    def after_solve(pass_: int, values, last: bool) -> bool:
        nonlocal world_from_cam, scale, sigma_b_c, sigma_b_d, sigma_b_e, hk_c, hk_d, hk_e
        nonlocal poses, initial_scale
        world_from_cam = {
            ci: values.atPose3(keys.world_from_cam(ci)).matrix() for ci in problem.cam_indices
        }
        scale = {
            ci: values.atDouble(keys.depth_scale(ci))
            for ci in problem.cam_indices
            if values.exists(keys.depth_scale(ci))
        }
        again = cfg.noise.estimate_from_residuals and (
            problem.tag_key_of or cfg.noise.reestimate_after_solve
        )
        if last or not again:
            return False
        # the initial poses are least-squares fits, pulled by the heavy tail of the corner
        # errors, and map errors were part of their residuals: re-estimate sigma_b at the
        # robust joint solution (with the refined tags), then solve again
        moved = dataclasses.replace(corners, point_m=refined_corner_points(problem, values))
        sigma_b_c, sigma_b_d, sigma_b_e = _estimate_levels(
            moved, depth, edges, world_from_cam, scale, intrinsics, sig_e, cfg,
            extra_params=6 * len(problem.tag_key_of),
        )  # fmt: skip
        hk_c, hk_d, hk_e = _all_weights(corners, depth, edges, cfg.noise, sigma_b_c, sigma_b_d,
                                        sigma_b_e, sig_e)  # fmt: skip
        poses, initial_scale = world_from_cam, scale
        return True

    _, values, report = solve_passes(build, after_solve, 2 if solvable else 0, cfg.solver, timings)

    t0 = time.perf_counter()
    intr_info: dict = {}
    if problem is not None and world_from_cam:
        # graph.refine_intrinsics (graph/intrinsics.py): the check's free fits, then the
        # refined cameras' calibration as variables of the one graph, re-solved from here
        intr_info, problem, values = _intrinsics_hook(
            cams, intrinsics, problem, values, world_from_cam, scale, corners, depth, edges,
            (hk_c, hk_d, hk_e), extra_factors, cfg,
        )  # fmt: skip
        world_from_cam = {
            ci: values.atPose3(keys.world_from_cam(ci)).matrix() for ci in problem.cam_indices
        }
        scale = {ci: values.atDouble(keys.depth_scale(ci)) for ci in problem.cam_indices
                 if values.exists(keys.depth_scale(ci))}  # fmt: skip
    timings["intrinsics"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    marginals: dict[int, CameraMarginal] = {}
    if problem is not None:
        marginals, marg_fail = camera_marginals(problem.graph, values, problem.cam_indices)
        failures.update(marg_fail)
    timings["marginals"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    consider: dict = {}
    if problem is not None and marginals:
        refined = {ci: i.stated_sigma_px for ci, i in intr_info.items() if i.treatment == "refined"}

        def measurement_factors(who, intr, c, d, poses=world_from_cam, hk=(hk_c, hk_d, hk_e)):
            # with the floor factors: the floor constrains what an intrinsics error does
            sub = object_graph(intr, {ci: poses[ci] for ci in who}, c, d, hk[0], hk[1], cfg.graph,
                               extra_factors=extra_factors, edges=edges,
                               edge_robust_k=hk[2], intrinsics_prior=refined)  # fmt: skip
            return sub.graph, at_solution(sub.initial, values)

        # refined tags carry their own prior: no map consider on top
        tags = None if cfg.graph.refine_tag_poses else map_sigma(marker_map, cfg.consider)
        marginals, consider = consider_marginals(
            values, marginals, intrinsics, [c.intrinsics_sigma for c in cams],
            corners, depth, tags, cfg.consider, measurement_factors, refined=set(refined),
        )  # fmt: skip
    timings["consider"] = time.perf_counter() - t0

    if problem is not None and problem.tag_key_of:
        corners = dataclasses.replace(corners, point_m=refined_corner_points(problem, values))
    # refined cameras: their residuals with the graph's intrinsics
    used = list(intrinsics)
    for ci, info in intr_info.items():
        if info.posterior is not None:
            used[ci] = info.posterior
    res_c = corner_residuals_px(corners, world_from_cam, used)
    res_d = depth_residuals_m(depth, world_from_cam, scale, used)
    scale2_c = corner_scale2(edges, len(corners.cam)) if edges is not None else None
    results = []
    for ci, cam in enumerate(cams):
        sel = corners.cam == ci
        tags = {int(t) for t in corners.tag_id[sel]}
        T = world_from_cam.get(ci)
        rc = res_c[sel]
        rd = res_d[depth.cam == ci]
        rd = rd[np.isfinite(rd)]
        init_T = inits[ci].world_from_cam
        results.append(
            camera_result(
                cam,
                T,
                marginal=marginals.get(ci),
                depth_scale=scale.get(ci),
                n_frames=len(cam.frames),
                tags=tags,
                corners_distinct=set(zip(corners.tag_id[sel], corners.corner[sel], strict=True)),
                residuals_px=rc,
                n_tags_rejected=inits[ci].n_tags_rejected,
                n_corners_rejected=inits[ci].n_corners_rejected,
                depth_residuals_m=rd,
                n_depth_samples=int((depth.cam == ci).sum()),
                depth_verify=(
                    _depth_verify(cam, init_T, tags, corners_by_id, cfg.depth_sampling),
                    _depth_verify(cam, T, tags, corners_by_id, cfg.depth_sampling),
                ),
                failure=failures.get(ci, ""),
                init_world_from_cam=init_T,
                consider=consider.get(ci),
                intrinsics=intr_info.get(ci),
                depth_status=depth_status(cam, cfg.graph.use_depth, int((depth.cam == ci).sum())),
                expected_rmse_px=(
                    _expected_rmse_px(corners, sel, sigma_b_c, sig_e_c, scale2_c)
                    if T is not None and sel.any()
                    else None
                ),
                tag_rmse_px=(
                    _tag_rmse_px(corners, sel, res_c, edges, ci) if T is not None else None
                ),
            )
        )
    noise = {
        "corner_sigma_systematic_px": {
            cams[ci].name: float(np.median(sigma_b_c[corners.cam == ci]))
            for ci in world_from_cam
            if (corners.cam == ci).any()
        },
        "corner_sigma_temporal_px": float(sig_e_c),
        "depth_sigma_temporal_model_units": float(sig_e_d),
        "depth_sigma_systematic_model_units": {
            cams[ci].name: float(np.median(sigma_b_d[depth.cam == ci]))
            for ci in world_from_cam
            if (depth.cam == ci).any()
        },
        "correlated_repeats": cfg.noise.correlated_repeats,
        "corner_model": "edges" if edges is not None else "corners",
    }
    if edges is not None and len(edges):
        for label, kind in (("offset", OFFSET), ("angle", ANGLE)):
            sel = edges.kind == kind
            noise[f"edge_{label}_sigma_temporal_px"] = float(sig_e_e[sel][0]) if sel.any() else 0.0
            noise[f"edge_{label}_sigma_systematic_px"] = {
                cams[ci].name: float(np.median(sigma_b_e[sel & (edges.cam == ci)]))
                for ci in world_from_cam
                if (sel & (edges.cam == ci)).any()
            }
    size = {
        "projection_factors": problem.n_projection_factors if problem else 0,
        "edge_rows": problem.n_edge_rows if problem else 0,
        "depth_factors": problem.n_depth_factors if problem else 0,
        "depth_samples": problem.n_depth_samples if problem else 0,
        "cameras": len(problem.cam_indices) if problem else 0,
    }
    return CalibrationResult(results, report, noise, timings, size)


def _intrinsics_hook(cams, intrinsics, problem, values, world_from_cam, scale, corners, depth,
                     edges, hk, extra_factors, cfg: CalibrationConfig):  # fmt: skip
    """(per camera IntrinsicsInfo, the problem and values to go on with): the free fits of the
    check, and when a camera is refined the one graph rebuilt with its calibration a variable
    and re-solved from the solution (graph/intrinsics.py)."""
    cam_ids = problem.cam_indices
    sigmas = {ci: camera_intrinsics_sigma(intrinsics[ci], cams[ci].intrinsics_sigma, cfg.consider)
              for ci in cam_ids}  # fmt: skip

    def rows(who, prior, extra=()):
        return object_graph(intrinsics, {ci: world_from_cam[ci] for ci in who}, corners, depth,
                            hk[0], hk[1], cfg.graph, initial_scale=scale, extra_factors=extra,
                            edges=edges, edge_robust_k=hk[2], intrinsics_prior=prior)  # fmt: skip

    def graph_of(who, prior):
        sub = rows(who, prior)
        return sub.graph, at_solution(sub.initial, values)

    static_rows = not cfg.graph.refine_tag_poses
    info = plan_intrinsics(cam_ids, intrinsics, sigmas, cfg.graph.refine_intrinsics,
                           cfg.consider.intrinsics == "considered",
                           graph_of if static_rows else None)  # fmt: skip
    prior = {ci: i.stated_sigma_px for ci, i in info.items() if i.treatment == "refined"}
    if not prior:
        return info, problem, values
    refined = rows(cam_ids, prior, extra_factors)
    start = at_solution(refined.initial, values)
    solved = solve_lm(refined.graph, start)
    try:
        marg = gtsam.Marginals(refined.graph, solved)
        for ci in prior:
            k = keys.intrinsics(ci)
            set_posterior(info[ci], solved.atCal3_S2(k), marg.marginalCovariance(k))
    except RuntimeError as exc:
        log.warning("refined intrinsics: marginals failed (%s)", str(exc).splitlines()[0])
    return info, refined, solved


def _tag_rmse_px(corners, sel: np.ndarray, res_px: np.ndarray, edges=None, ci: int = -1):
    """Per tag of the selected corners: the RMS (2-D) of the residuals divided by their known
    scales: with edge rows, those of camera ci's edges (graph/edges.py tag_unit_rms), else
    the corners' across / along the foreshortening (a grazing tag's larger errors taken out)."""
    if edges is not None and len(edges):
        return tag_unit_rms(edges, res_px, ci)
    unit = corners.unit_residuals(res_px)[sel]
    tags = corners.tag_id[sel]
    out = {}
    for t in np.unique(tags):
        u = unit[tags == t]
        u = u[np.all(np.isfinite(u), axis=1)]
        if len(u):
            out[int(t)] = float(np.sqrt(np.mean(np.sum(u**2, axis=1))))
    return out


def _expected_rmse_px(
    corners, sel: np.ndarray, sigma_b: np.ndarray, sigma_e: float, scale2=None
) -> float:
    """The reprojection RMSE (2-D, px) the noise model expects of the selected corners: each
    corner's level sqrt(sigma_b^2 (1 - 6 / 2G) + sigma_e^2) (the fit absorbs 6 pose parameters
    of the 2G coordinates of G distinct corners) times its known scales across and along, or
    (scale2, graph/edges.py corner_scale2) the scale its two edges give it where they meet."""
    n_distinct = len(set(zip(corners.tag_id[sel], corners.corner[sel], strict=True)))
    absorbed = max(1.0 - 6.0 / max(2 * n_distinct, 7), 1.0 / 7.0)
    level2 = sigma_b[sel] ** 2 * absorbed + sigma_e**2
    scale2_corner = corners.scale[sel] ** 2 + corners.scale_along[sel] ** 2
    scale2 = scale2_corner if scale2 is None else np.asarray(scale2)[sel]
    scale2 = np.where(np.isfinite(scale2), scale2, scale2_corner)
    return float(np.sqrt(np.mean(scale2 * level2)))


def _initial_depth_scales(depth, poses: dict, intrinsics) -> dict[int, float]:
    """Robust per-camera ratio measured / predicted Z at the initial poses."""
    unit = {ci: 1.0 for ci in poses}
    pred = depth.depth_m - depth_residuals_m(depth, poses, unit, intrinsics)
    out = {}
    for ci in poses:
        sel = (depth.cam == ci) & np.isfinite(pred) & (pred > 0)
        out[ci] = float(np.median(depth.depth_m[sel] / pred[sel])) if sel.sum() > 10 else 1.0
    return out


def _systematic_sigmas(
    corners,
    depth,
    poses,
    scale,
    intrinsics,
    sig_e_c,
    sig_e_d,
    cfg,
    extra_params: int = 0,
    corner_loss: str = "huber",
):
    """Corner sigma_b per measurement (px; each camera's own level shrunk towards the pooled
    one, docs/method.md) and per-camera depth sigma_b (model units), from residuals."""
    res_c = corners.unit_residuals(corner_residuals_px(corners, poses, intrinsics))
    sigma_b_c = sigma_levels(
        res_c, corners.group, sig_e_c, 6 * len(poses) + extra_params, cfg.corner_sigma_floor_px,
        core_only=corner_loss == "cauchy", cam=corners.cam if cfg.per_camera_corner_sigma else None,
        prior_dof=cfg.corner_sigma_prior_dof,
    )  # fmt: skip
    res_d = depth_residuals_m(depth, poses, scale, intrinsics) / np.maximum(
        depth.base_sigma_m, 1e-12
    )
    sigma_b_d = np.ones(len(depth))
    for ci in poses:
        sel = (depth.cam == ci) & np.isfinite(res_d)
        if sel.sum() > 10:
            sigma_b_d[depth.cam == ci] = systematic_sigma(
                res_d[sel], regroup(depth.group[sel]), sig_e_d, 4, cfg.depth_sigma_floor
            )
    return sigma_b_c, sigma_b_d


def _predicted_corners(cams, inits, corners_by_id) -> dict[tuple[int, int], np.ndarray]:
    """(camera, tag) -> the tag's 4 map corners projected with the camera's initial pose."""
    out = {}
    for ci, (cam, init) in enumerate(zip(cams, inits, strict=True)):
        if not init.ok:
            continue
        cam_from_world = invert_pose(init.world_from_cam)
        for tid, c in corners_by_id.items():
            pc = transform_points(cam_from_world, c)
            if np.all(pc[:, 2] > 1e-6):
                out[(ci, int(tid))] = pinhole_pixels(cam.intrinsics.K, pc)
    return out


def _all_weights(corners, depth, edges, cfg: NoiseConfig, sigma_b_c, sigma_b_d, sigma_b_e, sig_e):
    """Set every measurement's graph sigma from its levels; return the robust thresholds of
    corners, depth samples and edge rows (None without edges). sig_e: (corner, depth, edge)."""
    hk_c, hk_d = _weights(corners, depth, cfg, sigma_b_c, sigma_b_d, sig_e[0], sig_e[1])
    hk_e = _edge_weights(edges, cfg, sigma_b_e, sig_e[2]) if edges is not None else None
    return hk_c, hk_d, hk_e


def _estimate_levels(
    corners, depth, edges, poses, scale, intrinsics, sig_e, cfg: CalibrationConfig,
    extra_params: int = 0,
):  # fmt: skip
    """(sigma_b of the corners, of the depth samples, of the edge rows or None) from the
    residuals at `poses` (docs/method.md, "Honest covariances")."""
    sigma_b_c, sigma_b_d = _systematic_sigmas(
        corners, depth, poses, scale, intrinsics, sig_e[0], sig_e[1], cfg.noise,
        extra_params=extra_params, corner_loss=cfg.graph.corner_loss,
    )  # fmt: skip
    sigma_b_e = None
    if edges is not None:
        unit_e = _edge_unit_residuals(edges, corners, poses, intrinsics, standardise=True)
        sigma_b_e = _edge_systematic(edges, unit_e, sig_e[2], cfg.noise)
    return sigma_b_c, sigma_b_d, sigma_b_e


def _edge_unit_residuals(
    edges: EdgeMeasurements, corners, poses, intrinsics, standardise: bool = False
) -> np.ndarray:
    """(R,) edge line-parameter residuals in units of their scale (NaN: camera not posed);
    standardise: divided by sqrt(1 - leverage) of their group (`edges.group_leverages`)."""
    res = edges.residuals(corner_residuals_px(corners, poses, intrinsics)) / edges.scale
    if standardise:
        res = res / np.sqrt(1.0 - group_leverages(edges, corners, poses, intrinsics))
    return res


def _edge_temporal_sigmas(edges: EdgeMeasurements, unit_res: np.ndarray) -> np.ndarray:
    """(R,) sigma_e per row: the within-group scatter, pooled per kind (offset, angle)."""
    out = np.zeros(len(edges))
    level = {}
    for kind in (OFFSET, ANGLE):
        sel = (edges.kind == kind) & np.isfinite(unit_res)
        level[kind] = temporal_sigma(unit_res[sel], regroup(edges.group[sel])) if sel.any() else 0
        out[edges.kind == kind] = level[kind]
    out[edges.kind == END] = np.hypot(level[OFFSET], level[ANGLE])
    return out


def _edge_systematic(
    edges: EdgeMeasurements, unit_res: np.ndarray, sig_e: np.ndarray, cfg
) -> np.ndarray:
    """(R,) sigma_b per row in units of the row's scale: per kind, each camera's level shrunk
    towards the pooled one, as for corners (core scale: the loss is redescending)."""
    floor = cfg.corner_sigma_floor_px
    sigma_b = np.full(len(edges), floor)
    for kind in (OFFSET, ANGLE):
        of_kind = edges.kind == kind
        if of_kind.any():
            sigma_b[of_kind] = sigma_levels(
                unit_res[of_kind], edges.group[of_kind], float(sig_e[of_kind][0]), 0, floor,
                core_only=True, cam=edges.cam[of_kind] if cfg.per_camera_corner_sigma else None,
                cam_params=0, prior_dof=cfg.corner_sigma_prior_dof,
            )  # fmt: skip
    # an END row is one corner's displacement: offset +- angle, their variances add
    for ci in np.unique(edges.cam[edges.kind == END]):
        of_cam = edges.cam == ci
        levels = [sigma_b[of_cam & (edges.kind == k)] for k in (OFFSET, ANGLE)]
        pooled = [sigma_b[edges.kind == k] for k in (OFFSET, ANGLE)]
        lv = [float(v[0]) if len(v) else (float(p[0]) if len(p) else floor)
              for v, p in zip(levels, pooled, strict=True)]  # fmt: skip
        sigma_b[of_cam & (edges.kind == END)] = np.hypot(*lv)
    return sigma_b


def _edge_weights(edges: EdgeMeasurements, cfg, sigma_b: np.ndarray, sig_e: np.ndarray):
    """Set the edge rows' graph sigmas; return their robust thresholds (whitened units)."""
    edges.sigma, single = per_measurement_sigma(
        edges.scale, edges.group, sigma_b, sig_e, cfg.correlated_repeats
    )
    return cfg.huber_k * single / np.maximum(edges.sigma, 1e-12)
