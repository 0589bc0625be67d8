"""The one graph builder: every camera, target and frame, from plain typed rows.

A target is rigid and has one pose per epoch (keys.target_from_world): a moving board one per
synced frame set, a static tag (landmark, or a map tag refined with graph.refine_tag_poses) one
for the whole recording; the static object is the world itself (WORLD: 2-key factors, the fast
path). `GraphRows` lists the variables and the corner / edge / depth rows; `build_graph` turns
them into one factor graph (the floor and other callers' factors through `extra_factors`,
extcal_graph/ground.py, graph/ground_factor.py). `object_rows` makes the rows of the static
object (x<i> = world_from_cam, s<i> depth scale with its prior, l<j> the map's corner points
held by tight priors); graph/moving.py makes those of a moving target.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import gtsam
import gtsam_unstable
import numpy as np

from extcal_graph.camera import PinholeIntrinsics
from extcal_graph.errors import ConfigError
from extcal_graph.geometry import pinhole_pixels, transform_points
from extcal_graph.graph import intrinsics as intrinsics_graph
from extcal_graph.graph import keys
from extcal_graph.graph.edges import EdgeMeasurements, LocalEdges, camera_edges, make_edge_factor
from extcal_graph.graph.factors import (
    DepthPlaneSamples,
    FactorAdder,
    make_depth_factor,
    make_projection_factor,
    projection_noise,
)
from extcal_graph.graph.measurements import CornerMeasurements, DepthMeasurements

POINT_PRIOR_SIGMA_M = 1e-8
MAX_DEPTH_PER_FACTOR = 20_000
WORLD = -1  # the target key of rows on the static object: the world frame itself
_POINT_NOISE = gtsam.noiseModel.Isotropic.Sigma(3, POINT_PRIOR_SIGMA_M)


@dataclass(frozen=True)
class GraphConfig:
    use_depth: bool = True
    estimate_depth_scale: bool = True
    depth_scale_sigma: float = 0.01  # prior 1 +- 1 %
    refine_tag_poses: bool = False  # one pose per tag, prior at its map position
    tag_prior_sigma_mm: float = 1.0
    tag_prior_sigma_deg: float = 0.2
    corner_loss: str = "cauchy"  # robust loss of the reprojection factors: cauchy | huber
    refine_intrinsics: str = "auto"  # auto | off | on: fx, fy, cx, cy as variables (static)

    def __post_init__(self) -> None:
        intrinsics_graph.check_refine_mode(self.refine_intrinsics)
        if self.corner_loss not in ("cauchy", "huber"):
            raise ConfigError(
                None,
                f"graph.corner_loss={self.corner_loss!r} is unknown",
                "use cauchy or huber (docs/method.md)",
            )


@dataclass
class Reprojections:
    """Corner rows: camera cam[k] sees point point_key[k] (a fixed point of target target_key[k],
    in that target's frame; WORLD: the static object) at uv_px[k] with noise[k]."""

    cam: list[int] = field(default_factory=list)
    target_key: list[int] = field(default_factory=list)
    point_key: list[int] = field(default_factory=list)
    uv_px: list[np.ndarray] = field(default_factory=list)
    noise: list[gtsam.noiseModel.Base] = field(default_factory=list)

    def add(self, cam: int, target_key: int, point_key: int, uv_px, noise) -> None:
        self.cam.append(cam)
        self.target_key.append(target_key)
        self.point_key.append(point_key)
        self.uv_px.append(uv_px)
        self.noise.append(noise)

    def __len__(self) -> int:
        return len(self.cam)


@dataclass(frozen=True)
class EdgeBlock:
    """Edge rows of one factor (a camera of the static object, a view of a moving target, a
    static tag in one camera), in the frame of target_key (WORLD: the static object)."""

    cam: int
    target_key: int
    edges: LocalEdges
    sigma_px: np.ndarray
    robust_k: np.ndarray | float
    loss: str


@dataclass(frozen=True)
class DepthBlock:
    """Depth samples of one factor, their planes in the frame of target_key (WORLD: the
    world), with their sigmas and robust thresholds."""

    cam: int
    target_key: int
    samples: DepthPlaneSamples
    sigma_m: np.ndarray
    robust_k: np.ndarray


@dataclass
class GraphRows:
    """Everything one graph holds: the variables with their initial values and priors, and the
    measurement rows. Cameras are indexed as in `intrinsics`."""

    intrinsics: Sequence[PinholeIntrinsics]
    world_from_cam: dict[int, np.ndarray]  # camera -> initial pose
    target_from_world: dict[int, np.ndarray] = field(default_factory=dict)  # target key ->
    #   initial pose (one per target and epoch)
    pose_priors: list[tuple[int, np.ndarray, gtsam.noiseModel.Base]] = field(default_factory=list)
    points: dict[int, np.ndarray] = field(default_factory=dict)  # key -> fixed point, target frame
    reprojections: Reprojections = field(default_factory=Reprojections)
    edges: list[EdgeBlock] = field(default_factory=list)
    depth_scale: dict[int, tuple[float, float]] = field(default_factory=dict)  # camera ->
    #   (initial scale, prior sigma about 1)
    depth: list[DepthBlock] = field(default_factory=list)
    factors: list[gtsam.NonlinearFactor] = field(default_factory=list)  # built elsewhere:
    #   target.motion's views at their exposure (graph/motion.py)
    intrinsics_prior: dict[int, np.ndarray] = field(default_factory=dict)  # camera -> (4,)
    #   fx, fy, cx, cy prior sigmas (px): its calibration a variable (graph/intrinsics.py) in
    #   its corner and edge rows (static object, moving target, static tags) and its static
    #   object's depth rows


def build_graph(
    rows: GraphRows, extra_factors: Sequence[FactorAdder] = ()
) -> tuple[gtsam.NonlinearFactorGraph, gtsam.Values]:
    """The factor graph and initial values of `rows`, then `extra_factors` (the floor)."""
    graph = gtsam.NonlinearFactorGraph()
    values = gtsam.Values()
    for ci in sorted(rows.world_from_cam):
        values.insert(keys.world_from_cam(ci), pose3(rows.world_from_cam[ci]))
    for key, pose, noise in rows.pose_priors:
        graph.add(gtsam.PriorFactorPose3(key, pose3(pose), noise))
    for key, pose in rows.target_from_world.items():
        values.insert(key, pose3(pose))
    refined = rows.intrinsics_prior
    for ci, sigma in refined.items():
        cal = intrinsics_graph.calibration(rows.intrinsics[ci])
        values.insert(keys.intrinsics(ci), cal)
        prior = intrinsics_graph.prior_noise(sigma)
        graph.add(gtsam.PriorFactorCal3_S2(keys.intrinsics(ci), cal, prior))
    for b in rows.edges:
        K = rows.intrinsics[b.cam].K
        o_key = None if b.target_key == WORLD else b.target_key
        x_key = keys.world_from_cam(b.cam)
        if b.cam in refined:
            k_key = keys.intrinsics(b.cam)
            graph.add(intrinsics_graph.make_edge_factor_k(
                b.edges, b.sigma_px, b.robust_k, x_key, k_key, b.loss, o_key))  # fmt: skip
            continue
        graph.add(make_edge_factor(K, b.edges, b.sigma_px, b.robust_k, x_key, o_key, b.loss))
    for key, p in rows.points.items():
        values.insert(key, gtsam.Point3(*p))
        graph.add(gtsam.PriorFactorPoint3(key, gtsam.Point3(*p), _POINT_NOISE))
    r = rows.reprojections
    cal = {ci: _calibration(rows.intrinsics[ci]) for ci in sorted(set(r.cam))}
    for ci, o_key, p_key, uv, noise in zip(r.cam, r.target_key, r.point_key, r.uv_px, r.noise,
                                           strict=True):  # fmt: skip
        x_key = keys.world_from_cam(ci)
        if ci in refined and o_key == WORLD:
            graph.add(gtsam.GeneralSFMFactor2Cal3_S2(
                np.asarray(uv, dtype=float), noise, x_key, p_key, keys.intrinsics(ci)))  # fmt: skip
        elif ci in refined:  # a moving target's or static tag's corner
            graph.add(intrinsics_graph.make_target_projection_factor_k(
                uv, noise, o_key, x_key, p_key, keys.intrinsics(ci)))  # fmt: skip
        elif o_key == WORLD:
            graph.add(make_projection_factor(uv, noise, x_key, p_key, cal[ci]))
        else:  # the camera in the target's frame: target_from_world * world_from_cam
            graph.add(
                gtsam_unstable.ProjectionFactorPPPCal3_S2(
                    np.asarray(uv, dtype=float), noise, o_key, x_key, p_key, cal[ci], False, False
                )
            )
    for ci, (s0, sigma) in rows.depth_scale.items():
        s_key = keys.depth_scale(ci)
        values.insert(s_key, float(s0))
        graph.add(gtsam.PriorFactorDouble(s_key, 1.0, gtsam.noiseModel.Isotropic.Sigma(1, sigma)))
    for d in rows.depth:
        o_key = None if d.target_key == WORLD else d.target_key
        x_key, s_key = keys.world_from_cam(d.cam), keys.depth_scale(d.cam)
        if d.cam in refined:
            _static_only(d.target_key, d.cam)
            graph.add(intrinsics_graph.make_depth_factor_k(
                x_key, s_key, keys.intrinsics(d.cam), d.samples, d.sigma_m, d.robust_k,
                rows.intrinsics[d.cam].K))  # fmt: skip
            continue
        graph.add(make_depth_factor(x_key, s_key, d.samples, d.sigma_m, d.robust_k, o_key))
    for f in rows.factors:
        graph.add(f)
    for add in extra_factors:
        add(graph, values)
    return graph, values


def _static_only(target_key: int, cam: int) -> None:
    if target_key != WORLD:
        raise ValueError(
            f"camera {cam}: refined intrinsics are built for the static object's depth rows only"
        )


def _calibration(intr: PinholeIntrinsics) -> gtsam.Cal3_S2:
    return gtsam.Cal3_S2(intr.fx, intr.fy, 0.0, intr.cx, intr.cy)


@dataclass
class GraphProblem:
    """The static object's graph and what its rows were made of."""

    graph: gtsam.NonlinearFactorGraph
    initial: gtsam.Values
    cam_indices: list[int]  # cameras in the graph
    corners: CornerMeasurements
    depth: DepthMeasurements
    tag_key_of: dict[int, int] = field(default_factory=dict)
    tag_centre_m: dict[int, np.ndarray] = field(default_factory=dict)
    n_projection_factors: int = 0
    n_edge_rows: int = 0
    n_depth_factors: int = 0
    n_depth_samples: int = 0


def _tag_pose_rows(rows: GraphRows, corners, in_graph, cfg: GraphConfig):
    """graph.refine_tag_poses: each seen map tag a static target with its own pose, its prior
    at the map position with sigma about the tag centre.

    The prior is wanted as world_from_tag * Exp(delta), delta ~ N(0, Sigma) in the tag's own
    frame; for the variable tag_from_world that is a right perturbation by -Ad(world_from_tag)
    delta, so its covariance is Ad Sigma Ad^T (GTSAM order [rx ry rz tx ty tz]).
    """
    tag_key_of, tag_centre = {}, {}
    sig = np.r_[
        np.full(3, np.radians(cfg.tag_prior_sigma_deg)), np.full(3, cfg.tag_prior_sigma_mm * 1e-3)
    ]
    for tid in np.unique(corners.tag_id[in_graph]):
        tid = int(tid)
        sel = corners.tag_id == tid
        pts = dict(zip(corners.corner[sel].tolist(), corners.point_m[sel], strict=True))
        if len(pts) == 4:
            centre = np.mean([pts[c] for c in range(4)], axis=0)
        else:
            centre = corners.point_m[sel].mean(axis=0)
        world_from_tag = gtsam.Pose3(gtsam.Rot3(), gtsam.Point3(*centre))
        ad = world_from_tag.AdjointMap()
        cov = ad @ np.diag(sig**2) @ ad.T
        key = keys.tag_pose(tid)
        nominal = world_from_tag.inverse().matrix()
        rows.target_from_world[key] = nominal
        rows.pose_priors.append((key, nominal, gtsam.noiseModel.Gaussian.Covariance(cov)))
        tag_key_of[tid], tag_centre[tid] = key, centre
    return tag_key_of, tag_centre


def refined_corner_points(problem: GraphProblem, values: gtsam.Values) -> np.ndarray:
    """(K, 3) world position of every corner measurement's point after the solve."""
    pts = problem.corners.point_m.copy()
    if not problem.tag_key_of:
        return pts
    for tid, key in problem.tag_key_of.items():
        sel = problem.corners.tag_id == tid
        world_from_tag = values.atPose3(key).inverse().matrix()
        pts[sel] = transform_points(world_from_tag, pts[sel] - problem.tag_centre_m[tid])
    return pts


def pose3(world_from_cam: np.ndarray) -> gtsam.Pose3:
    return gtsam.Pose3(gtsam.Rot3(world_from_cam[:3, :3]), gtsam.Point3(*world_from_cam[:3, 3]))


def object_graph(
    intrinsics: Sequence[PinholeIntrinsics],
    initial_world_from_cam: dict[int, np.ndarray],
    corners: CornerMeasurements,
    depth: DepthMeasurements,
    corner_huber_k: np.ndarray,
    depth_huber_k: np.ndarray,
    cfg: GraphConfig,
    initial_scale: dict[int, float] | None = None,
    extra_factors: Sequence[FactorAdder] = (),
    edges: EdgeMeasurements | None = None,
    edge_robust_k: np.ndarray | None = None,
    intrinsics_prior: dict[int, np.ndarray] | None = None,
) -> GraphProblem:
    """The static object's graph: all cameras in `initial_world_from_cam` with their corner and
    depth measurements (the object is the world: 2-key factors). With `edges` (graph/edges.py),
    the corners of fully seen tags enter as edge line parameters, the others as corners."""
    cams = sorted(initial_world_from_cam)
    rows = GraphRows(intrinsics, {ci: initial_world_from_cam[ci] for ci in cams})
    rows.intrinsics_prior = {ci: s for ci, s in (intrinsics_prior or {}).items() if ci in cams}
    in_graph = np.isin(corners.cam, cams)
    n_edge_rows = 0
    if edges is not None and len(edges):
        if cfg.refine_tag_poses:
            raise ValueError("edge measurements need fixed map points (refine_tag_poses=False)")
        for ci in cams:
            sel, local = camera_edges(edges, corners, ci)
            if not len(sel):
                continue
            robust_k = np.asarray(edge_robust_k, dtype=float)[sel]
            rows.edges.append(
                EdgeBlock(ci, WORLD, local, edges.sigma[sel], robust_k, cfg.corner_loss)
            )
            n_edge_rows += len(sel)
        in_graph &= ~edges.covered
    tag_key_of, tag_centre = {}, {}
    if cfg.refine_tag_poses:
        tag_key_of, tag_centre = _tag_pose_rows(rows, corners, in_graph, cfg)
    point_key_of: dict[tuple[int, int], int] = {}
    for tid, c, p in zip(
        corners.tag_id[in_graph], corners.corner[in_graph], corners.point_m[in_graph], strict=True
    ):
        key = (int(tid), int(c))
        if key not in point_key_of:
            k = point_key_of[key] = keys.map_point(len(point_key_of))
            # tag mode: the corner in its tag's frame (origin at the tag centre, map axes)
            rows.points[k] = p - tag_centre[int(tid)] if cfg.refine_tag_poses else p

    noise_cache: dict[tuple[float, float], gtsam.noiseModel.Base] = {}
    for k in np.flatnonzero(in_graph):
        sig = float(corners.sigma_px[k])
        hk = float(corner_huber_k[k])
        if abs(float(corners.sigma_along_px[k]) - sig) <= 1e-9 * sig:
            nkey = (round(sig, 6), round(hk, 4))
            noise = noise_cache.get(nkey)
            if noise is None:
                noise = noise_cache[nkey] = projection_noise(sig, hk, cfg.corner_loss)
        else:
            noise = projection_noise(corners.covariance_px2(k), hk, cfg.corner_loss)
        tid = int(corners.tag_id[k])
        pk = point_key_of[(tid, int(corners.corner[k]))]
        o_key = tag_key_of[tid] if cfg.refine_tag_poses else WORLD
        rows.reprojections.add(int(corners.cam[k]), o_key, pk, corners.uv_px[k], noise)

    n_depth_s = 0
    if cfg.use_depth and len(depth):
        sigma = cfg.depth_scale_sigma if cfg.estimate_depth_scale else 1e-9
        scale_cams = sorted(set(int(c) for c in depth.cam) & set(cams))
        for ci in scale_cams:
            s0 = 1.0 if initial_scale is None else float(initial_scale.get(ci, 1.0))
            rows.depth_scale[ci] = (s0, sigma)
        # one vectorised factor per camera (chunks bound the Jacobian size)
        for ci in scale_cams:
            idx = np.flatnonzero(depth.cam == ci)
            Kinv = np.linalg.inv(intrinsics[ci].K)
            for chunk in np.array_split(idx, max(1, int(np.ceil(len(idx) / MAX_DEPTH_PER_FACTOR)))):
                if not len(chunk):
                    continue
                rays = np.column_stack([depth.uv_px[chunk], np.ones(len(chunk))]) @ Kinv.T
                samples = DepthPlaneSamples.from_arrays(
                    rays,
                    depth.tag_id[chunk],
                    depth.plane_normal[chunk],
                    depth.plane_offset[chunk],
                    depth.depth_m[chunk],
                )
                sig, hk = depth.sigma_m[chunk], depth_huber_k[chunk]
                rows.depth.append(DepthBlock(ci, WORLD, samples, sig, hk))
                n_depth_s += len(chunk)

    graph, values = build_graph(rows, extra_factors)
    return GraphProblem(
        graph=graph,
        initial=values,
        cam_indices=cams,
        corners=corners,
        depth=depth,
        tag_key_of=tag_key_of,
        tag_centre_m=tag_centre,
        n_projection_factors=len(rows.reprojections),
        n_edge_rows=n_edge_rows,
        n_depth_factors=len(rows.depth),
        n_depth_samples=n_depth_s,
    )


def corner_residuals_px(
    corners: CornerMeasurements, world_from_cam: dict[int, np.ndarray], intrinsics: Sequence
) -> np.ndarray:
    """(K, 2) measured - predicted pixel for every corner measurement (NaN: camera not solved)."""
    out = np.full((len(corners), 2), np.nan)
    for ci, T in world_from_cam.items():
        sel = corners.cam == ci
        if not sel.any():
            continue
        R, t = T[:3, :3], T[:3, 3]
        pc = (corners.point_m[sel] - t) @ R
        K = intrinsics[ci].K
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = pinhole_pixels(K, pc)
        out[sel] = corners.uv_px[sel] - uv
    return out


def depth_residuals_m(
    depth: DepthMeasurements,
    world_from_cam: dict[int, np.ndarray],
    scale: dict[int, float],
    intrinsics: Sequence,
) -> np.ndarray:
    """(P,) measured - scale * predicted Z for every depth sample (NaN: camera not solved)."""
    out = np.full(len(depth), np.nan)
    for ci, T in world_from_cam.items():
        sel = depth.cam == ci
        if not sel.any():
            continue
        Kinv = np.linalg.inv(intrinsics[ci].K)
        rays = np.column_stack([depth.uv_px[sel], np.ones(int(sel.sum()))]) @ Kinv.T
        n = depth.plane_normal[sel]
        a = n @ T[:3, 3] + depth.plane_offset[sel]
        b = np.einsum("ij,ij->i", n @ T[:3, :3], rays)
        with np.errstate(divide="ignore", invalid="ignore"):
            z_pred = -a / b
        out[sel] = depth.depth_m[sel] - scale.get(ci, 1.0) * z_pred
    return out
