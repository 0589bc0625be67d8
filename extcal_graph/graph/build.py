"""Build the one factor graph: every camera and frame, reprojection and depth factors.

Variables: x<i> = world_from_cam of camera i (Pose3); s<i> its depth scale (double, prior
1 +- depth_scale_sigma); l<j> = the map's corner points (Point3 held by tight priors, so the
fast built-in projection factor can be used). Ground / floor factors are added by callers
through `extra_factors` (extcal_graph/ground.py, extcal_graph/graph/ground_factor.py).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import gtsam
import gtsam_unstable
import numpy as np

from extcal_graph.errors import ConfigError
from extcal_graph.geometry import pinhole_pixels, transform_points
from extcal_graph.graph import keys
from extcal_graph.graph.edges import EdgeMeasurements, camera_edges, make_edge_factor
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


@dataclass(frozen=True)
class GraphConfig:
    use_depth: bool = True
    estimate_depth_scale: bool = True
    depth_scale_sigma: float = 0.01  # prior 1 +- 1 %
    refine_tag_poses: bool = False  # one pose per tag, prior at its map position
    tag_prior_sigma_mm: float = 1.0
    tag_prior_sigma_deg: float = 0.2
    corner_loss: str = "cauchy"  # robust loss of the reprojection factors: cauchy | huber

    def __post_init__(self) -> None:
        if self.corner_loss not in ("cauchy", "huber"):
            raise ConfigError(
                None,
                f"graph.corner_loss={self.corner_loss!r} is unknown",
                "use cauchy or huber (docs/method.md)",
            )


@dataclass
class GraphProblem:
    graph: gtsam.NonlinearFactorGraph
    initial: gtsam.Values
    cam_indices: list[int]  # cameras in the graph
    corners: CornerMeasurements
    depth: DepthMeasurements
    point_key_of: dict[tuple[int, int], int] = field(default_factory=dict)
    tag_key_of: dict[int, int] = field(default_factory=dict)
    tag_centre_m: dict[int, np.ndarray] = field(default_factory=dict)
    n_projection_factors: int = 0
    n_edge_rows: int = 0
    n_depth_factors: int = 0
    n_depth_samples: int = 0


def _add_tag_poses(graph, values, corners, in_graph, cfg: GraphConfig):
    """tag_from_world variables with a prior at the map position, sigma about the tag centre.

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
        nominal = world_from_tag.inverse()
        values.insert(key, nominal)
        graph.add(gtsam.PriorFactorPose3(key, nominal, gtsam.noiseModel.Gaussian.Covariance(cov)))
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


def build_graph(
    intrinsics: Sequence,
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
) -> GraphProblem:
    """All cameras in `initial_world_from_cam` with their corner and depth measurements.
    With `edges` (graph/edges.py; static object only), the corners of fully seen tags enter as
    edge line parameters and only the other corners as projection factors."""
    graph = gtsam.NonlinearFactorGraph()
    values = gtsam.Values()
    cams = sorted(initial_world_from_cam)
    for ci in cams:
        values.insert(keys.world_from_cam(ci), pose3(initial_world_from_cam[ci]))

    in_graph = np.isin(corners.cam, cams)
    n_edge_rows = 0
    if edges is not None and len(edges):
        if cfg.refine_tag_poses:
            raise ValueError("edge measurements need fixed map points (refine_tag_poses=False)")
        for ci in cams:
            rows, local = camera_edges(edges, corners, ci)
            if not len(rows):
                continue
            graph.add(
                make_edge_factor(
                    intrinsics[ci].K,
                    local,
                    edges.sigma[rows],
                    np.asarray(edge_robust_k, dtype=float)[rows],
                    keys.world_from_cam(ci),
                    loss=cfg.corner_loss,
                )
            )
            n_edge_rows += len(rows)
        in_graph &= ~edges.covered
    tag_key_of, tag_centre = {}, {}
    if cfg.refine_tag_poses:
        tag_key_of, tag_centre = _add_tag_poses(graph, values, corners, in_graph, cfg)
    point_key_of: dict[tuple[int, int], int] = {}
    point_noise = gtsam.noiseModel.Isotropic.Sigma(3, POINT_PRIOR_SIGMA_M)
    for tid, c, p in zip(
        corners.tag_id[in_graph], corners.corner[in_graph], corners.point_m[in_graph], strict=True
    ):
        key = (int(tid), int(c))
        if key not in point_key_of:
            k = keys.map_point(len(point_key_of))
            point_key_of[key] = k
            # tag mode: the corner in its tag's frame (origin at the tag centre, map axes)
            q = p - tag_centre[int(tid)] if cfg.refine_tag_poses else p
            values.insert(k, gtsam.Point3(*q))
            graph.add(gtsam.PriorFactorPoint3(k, gtsam.Point3(*q), point_noise))

    cal = {
        ci: gtsam.Cal3_S2(intr.fx, intr.fy, 0.0, intr.cx, intr.cy)
        for ci, intr in enumerate(intrinsics)
    }
    noise_cache: dict[tuple[float, float], gtsam.noiseModel.Base] = {}
    n_proj = 0
    for k in np.flatnonzero(in_graph):
        ci = int(corners.cam[k])
        sig = float(corners.sigma_px[k])
        hk = float(corner_huber_k[k])
        if abs(float(corners.sigma_along_px[k]) - sig) <= 1e-9 * sig:
            nkey = (round(sig, 6), round(hk, 4))
            noise = noise_cache.get(nkey)
            if noise is None:
                noise = noise_cache[nkey] = projection_noise(sig, hk, cfg.corner_loss)
        else:
            noise = projection_noise(corners.covariance_px2(k), hk, cfg.corner_loss)
        pk = point_key_of[(int(corners.tag_id[k]), int(corners.corner[k]))]
        if cfg.refine_tag_poses:
            graph.add(
                gtsam_unstable.ProjectionFactorPPPCal3_S2(
                    np.asarray(corners.uv_px[k], dtype=float),
                    noise,
                    tag_key_of[int(corners.tag_id[k])],
                    keys.world_from_cam(ci),
                    pk,
                    cal[ci],
                    False,
                    False,
                )
            )
        else:
            x_key = keys.world_from_cam(ci)
            graph.add(make_projection_factor(corners.uv_px[k], noise, x_key, pk, cal[ci]))
        n_proj += 1

    n_depth_f = n_depth_s = 0
    if cfg.use_depth and len(depth):
        scale_cams = sorted(set(int(c) for c in depth.cam) & set(cams))
        for ci in scale_cams:
            s0 = 1.0 if initial_scale is None else float(initial_scale.get(ci, 1.0))
            s_key = keys.depth_scale(ci)
            values.insert(s_key, s0)
            sigma = cfg.depth_scale_sigma if cfg.estimate_depth_scale else 1e-9
            graph.add(
                gtsam.PriorFactorDouble(s_key, 1.0, gtsam.noiseModel.Isotropic.Sigma(1, sigma))
            )
        # static mode: one vectorised factor per camera (chunks bound the Jacobian size)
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
                x_key, s_key = keys.world_from_cam(ci), keys.depth_scale(ci)
                sig, hk = depth.sigma_m[chunk], depth_huber_k[chunk]
                graph.add(make_depth_factor(x_key, s_key, samples, sig, hk))
                n_depth_f += 1
                n_depth_s += len(chunk)

    for add in extra_factors:
        add(graph, values)

    return GraphProblem(
        graph=graph,
        initial=values,
        cam_indices=cams,
        corners=corners,
        depth=depth,
        point_key_of=point_key_of,
        tag_key_of=tag_key_of,
        tag_centre_m=tag_centre,
        n_projection_factors=n_proj,
        n_edge_rows=n_edge_rows,
        n_depth_factors=n_depth_f,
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
