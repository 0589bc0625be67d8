"""Intrinsics in the graph (issue 15, option a) and the check that the data agree with them.

A camera's fx, fy, cx, cy become one GTSAM Cal3_S2 variable (keys.intrinsics; skew held at 0
by a tight prior) with a prior at the stated values and the stated sigmas. Its static-object
rows then use factors with the calibration as a key: GTSAM's GeneralSFMFactor2Cal3_S2 for
corners, and the edge / depth factors of graph/edges.py and graph/factors.py with the
Jacobian wrt the calibration added (`make_edge_factor_k`, `make_depth_factor_k`).

The check: per camera, the same rows with the intrinsics free (a prior far wider than any
calibration's, `FREE_SIGMA_REL`) give the data's own intrinsics x_d with covariance P_d. With
the stated values x_s and stated covariance S, d = x_d - x_s has covariance P_d + S when the
calibration is right, so  m = sqrt(d^T (P_d + S)^-1 d)  (4 dof) measures in sigmas how far the
data contradict it; `gates.max_intrinsics_sigmas` fails a camera beyond it. A fronto-parallel
single face cannot tell focal length from distance: there P_d is huge and m stays small (the
consider covariance is then what must cover the error). docs/method.md, "Error budget".
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import gtsam
import numpy as np

from extcal_graph.camera import IntrinsicsSigma, PinholeIntrinsics
from extcal_graph.errors import ConfigError
from extcal_graph.geometry import pixels_and_pose_jacobians
from extcal_graph.graph import keys
from extcal_graph.graph.edges import ANGLE, LocalEdges, cauchy_sqrt, edge_rows
from extcal_graph.graph.factors import (
    DepthPlaneSamples,
    depth_plane_residuals,
    huber_sqrt,
    object_from_cam,
    pose_keys,
)

REFINE_MODES = ("auto", "off", "on")
SKEW_SIGMA_PX = 1e-6  # Cal3_S2's skew: held at 0
FREE_SIGMA_REL = 0.2  # the check's free fit: a prior of 20 % of f on every term (uninformative)
PARAMS = ("fx", "fy", "cx", "cy")
_CAL_INDEX = (0, 1, 3, 4)  # fx, fy, cx, cy in Cal3_S2's tangent [fx, fy, s, u0, v0]


def check_refine_mode(mode: str) -> None:
    if mode not in REFINE_MODES:
        raise ConfigError(
            None,
            f"graph.refine_intrinsics={mode!r} is unknown",
            "use auto, off or on (docs/configuration.md)",
        )


def calibration(intr: PinholeIntrinsics) -> gtsam.Cal3_S2:
    return gtsam.Cal3_S2(intr.fx, intr.fy, 0.0, intr.cx, intr.cy)


def prior_noise(sigma_px: np.ndarray) -> gtsam.noiseModel.Base:
    """Diagonal prior on a Cal3_S2 from (fx, fy, cx, cy) sigmas in px (skew held at 0)."""
    s = np.asarray(sigma_px, dtype=float)
    return gtsam.noiseModel.Diagonal.Sigmas(np.array([s[0], s[1], SKEW_SIGMA_PX, s[2], s[3]]))


def sigma_vector(sigma: IntrinsicsSigma) -> np.ndarray:
    return np.array([sigma.fx_px, sigma.fy_px, sigma.cx_px, sigma.cy_px], dtype=float)


def free_sigma(intr: PinholeIntrinsics) -> np.ndarray:
    f = FREE_SIGMA_REL * max(intr.fx, intr.fy)
    return np.full(4, f)


def intrinsics_from(cal: gtsam.Cal3_S2, like: PinholeIntrinsics) -> PinholeIntrinsics:
    return PinholeIntrinsics(like.width, like.height, cal.fx(), cal.fy(), cal.px(), cal.py(),
                             distortion=like.distortion, lens=like.lens)  # fmt: skip


def covariance_4(cov5: np.ndarray) -> np.ndarray:
    """The (fx, fy, cx, cy) block of a Cal3_S2 marginal covariance."""
    i = np.array(_CAL_INDEX)
    return np.asarray(cov5, dtype=float)[np.ix_(i, i)]


def _k_pixel_jacobian(world_from_cam: np.ndarray, points_m: np.ndarray) -> np.ndarray:
    """(N, 2, 5) d(pixel)/d(Cal3_S2 tangent [fx, fy, s, u0, v0]) of the points' projections."""
    R, t = world_from_cam[:3, :3], world_from_cam[:3, 3]
    pc = (np.asarray(points_m, dtype=float) - t) @ R
    z = np.maximum(pc[:, 2], 1e-6)
    xn, yn = pc[:, 0] / z, pc[:, 1] / z
    J = np.zeros((len(pc), 2, 5))
    J[:, 0, 0], J[:, 0, 3] = xn, 1.0  # skew: held at 0 and not in the pinhole rows
    J[:, 1, 1], J[:, 1, 4] = yn, 1.0
    return J


def edge_rows_k_jacobian(world_from_cam: np.ndarray, rows: LocalEdges) -> np.ndarray:
    """(R, 5) Jacobian of the edge rows' residuals (measured - predicted) wrt the calibration."""
    Jp = _k_pixel_jacobian(world_from_cam, rows.points_m)
    ca = np.where(rows.kind == ANGLE, -0.5, 0.5)  # half difference; else the mean
    ja = np.einsum("rk,rkj->rj", rows.normal_px, Jp[rows.a])
    jb = np.einsum("rk,rkj->rj", rows.normal_px, Jp[rows.b])
    return -(ca[:, None] * ja + 0.5 * jb)


def make_edge_factor_k(
    rows: LocalEdges,
    sigma: np.ndarray,
    robust_k: np.ndarray | float,
    pose_key: int,
    cal_key: int,
    loss: str = "cauchy",
    target_key: int | None = None,
) -> gtsam.CustomFactor:
    """The edge-row factor (graph/edges.py) with the camera's calibration a variable: keys
    [pose_key = world_from_cam, cal_key]; with target_key (a view of the moving target or a
    static tag, points in its frame) [target_key, pose_key, cal_key]."""
    return edge_rows_factor_k(
        rows,
        sigma,
        robust_k,
        pose_keys(pose_key, target_key),
        lambda values: object_from_cam(values, pose_key, target_key),
        cal_key,
        loss,
    )


def edge_rows_factor_k(
    rows: LocalEdges,
    sigma: np.ndarray,
    robust_k: np.ndarray | float,
    pose_keys_: list[int],
    camera_pose: Callable,
    cal_key: int,
    loss: str = "huber",
) -> gtsam.CustomFactor:
    """graph/edges.py's edge_rows_factor with the calibration a variable: keys pose_keys_ +
    [cal_key]; camera_pose(values) -> (camera pose in the points' frame, Jacobian map), e.g.
    the moving target at a view's exposure (graph/motion.py camera_in_target)."""
    inv_sigma = 1.0 / np.asarray(sigma, dtype=float)
    robustify: Callable = cauchy_sqrt if loss == "cauchy" else huber_sqrt

    def error(this: gtsam.CustomFactor, values: gtsam.Values, H: list | None) -> np.ndarray:
        C, chain = camera_pose(values)
        T = C.matrix()
        res, J = edge_rows(T, values.atCal3_S2(cal_key).K(), rows, H is not None)
        robust, d = robustify(res * inv_sigma, robust_k)
        if H is not None:
            w = (inv_sigma * d)[:, None]
            Hs = chain(J * w)
            for i, Hk in enumerate(Hs):
                H[i] = Hk
            H[len(Hs)] = edge_rows_k_jacobian(T, rows) * w
        return robust

    keys_ = [*pose_keys_, cal_key]
    return gtsam.CustomFactor(gtsam.noiseModel.Unit.Create(len(rows)), keys_, error)


def points_factor_k(
    points_m: np.ndarray,
    uv_px: np.ndarray,
    sigma_px: float,
    huber_k: float,
    pose_keys_: list[int],
    camera_pose: Callable,
    cal_key: int,
) -> gtsam.CustomFactor:
    """graph/motion.py's point_factor (a view's points at its exposure, Huber per row) with the
    calibration a variable: keys pose_keys_ + [cal_key]."""
    pts = np.asarray(points_m, dtype=float).reshape(-1, 3)
    uv = np.asarray(uv_px, dtype=float).reshape(-1, 2)
    inv = 1.0 / float(sigma_px)

    def error(this: gtsam.CustomFactor, values: gtsam.Values, H: list | None) -> np.ndarray:
        C, chain = camera_pose(values)
        T = C.matrix()
        K = values.atCal3_S2(cal_key).K()
        pred, J = pixels_and_pose_jacobians(T, K, pts, jacobians=H is not None)
        robust, d = huber_sqrt(((uv - pred) * inv).reshape(-1), huber_k)
        if H is not None:
            w = (inv * d)[:, None]
            Hs = chain(-J.reshape(-1, 6) * w)
            for i, Hk in enumerate(Hs):
                H[i] = Hk
            H[len(Hs)] = -_k_pixel_jacobian(T, pts).reshape(-1, 5) * w
        return robust

    noise = gtsam.noiseModel.Unit.Create(2 * len(pts))
    return gtsam.CustomFactor(noise, [*pose_keys_, cal_key], error)


def make_target_projection_factor_k(
    uv_px: np.ndarray,
    noise: gtsam.noiseModel.Base,
    target_key: int,
    pose_key: int,
    point_key: int,
    cal_key: int,
) -> gtsam.CustomFactor:
    """A corner of the moving target (or a static tag) with the calibration a variable: the
    calibration-keyed ProjectionFactorPPPCal3_S2 (camera in the target's frame: target_from_world
    * world_from_cam). Keys [target_key, pose_key, point_key, cal_key]."""
    uv = np.asarray(uv_px, dtype=float)

    def error(this: gtsam.CustomFactor, values: gtsam.Values, H: list | None) -> np.ndarray:
        C, chain = object_from_cam(values, pose_key, target_key)
        camera = gtsam.PinholeCameraCal3_S2(C, values.atCal3_S2(cal_key))
        Hp, Hq, Hk = (np.zeros((2, n), order="F") for n in (6, 3, 5))
        pred = camera.project(values.atPoint3(point_key), Hp, Hq, Hk)
        if H is not None:
            H[0], H[1] = chain(Hp)
            H[2], H[3] = Hq, Hk
        return np.asarray(pred, dtype=float) - uv

    return gtsam.CustomFactor(noise, [target_key, pose_key, point_key, cal_key], error)


def make_depth_factor_k(
    pose_key: int,
    scale_key: int,
    cal_key: int,
    samples: DepthPlaneSamples,
    sigma_m: np.ndarray,
    huber_k: np.ndarray,
    K0: np.ndarray,
) -> gtsam.CustomFactor:
    """The static object's depth factor (graph/factors.py) with the pixel rays K^-1 [u v 1]
    from the calibration variable; `samples.rays` were made with K0. Keys [pose, scale, cal].
    dz/dr = -z n_c / (n_c . r); dr/dfx = [-r_x / fx, 0, 0], dr/dcx = [-1 / fx, 0, 0] (y alike)."""
    inv_sigma = 1.0 / np.asarray(sigma_m, dtype=float)
    u = samples.rays[:, 0] * K0[0, 0] + K0[0, 2]
    v = samples.rays[:, 1] * K0[1, 1] + K0[1, 2]

    def error(this: gtsam.CustomFactor, values: gtsam.Values, H: list | None) -> np.ndarray:
        cal = values.atCal3_S2(cal_key)
        fx, fy, cx, cy = cal.fx(), cal.fy(), cal.px(), cal.py()
        rays = np.column_stack([(u - cx) / fx, (v - cy) / fy, np.ones(len(u))])
        s = DepthPlaneSamples(rays, samples.plane_index, samples.normals, samples.offsets,
                              samples.depth_m)  # fmt: skip
        pose = values.atPose3(pose_key)
        scale = values.atDouble(scale_key)
        res, Hc, z_pred = depth_plane_residuals(pose, scale, s, H is not None)
        robust, d = huber_sqrt(res * inv_sigma, huber_k)
        if H is not None:
            w = (d * inv_sigma)[:, None]
            n_c = s.normals[s.plane_index] @ pose.rotation().matrix()
            b = np.einsum("ij,ij->i", n_c, rays)
            b = np.where(np.abs(b) < 1e-9, np.copysign(1e-9, b), b)
            dz_dr = -(scale * z_pred[:, 0] / b)[:, None] * n_c  # d(s z)/dr
            Hk = np.zeros((len(u), 5))
            Hk[:, 0] = dz_dr[:, 0] * (-rays[:, 0] / fx)
            Hk[:, 1] = dz_dr[:, 1] * (-rays[:, 1] / fy)
            Hk[:, 3] = dz_dr[:, 0] * (-1.0 / fx)
            Hk[:, 4] = dz_dr[:, 1] * (-1.0 / fy)
            H[0], H[1], H[2] = Hc * w, z_pred * w, Hk * w
        return robust

    keys = [pose_key, scale_key, cal_key]
    return gtsam.CustomFactor(gtsam.noiseModel.Unit.Create(len(u)), keys, error)


@dataclass
class IntrinsicsInfo:
    """What a camera's intrinsics got (for the JSON and the gates)."""

    treatment: str  # refined | considered | fixed
    stated: PinholeIntrinsics
    stated_sigma_px: np.ndarray  # (4,) fx, fy, cx, cy
    posterior: PinholeIntrinsics | None = None  # refined: the graph's estimate
    posterior_sigma_px: np.ndarray | None = None  # refined: the marginal's sigmas
    data: PinholeIntrinsics | None = None  # the check's free fit
    data_sigma_px: np.ndarray | None = None
    disagreement_sigmas: float | None = None  # m of the module docstring
    focal_sigmas: float | None = None  # z of the mean focal ratio alone (1 dof)
    why: str = ""  # why this treatment (auto)

    @property
    def focal_disagreement_rel(self) -> float | None:
        if self.data is None:
            return None
        return 0.5 * (self.data.fx / self.stated.fx + self.data.fy / self.stated.fy) - 1.0

    def describe_disagreement(self) -> str:
        """The data's intrinsics against the stated ones, in words."""
        d = self.data
        if d is None:
            return ""
        return (
            f"focal {100 * self.focal_disagreement_rel:+.2f} %, cx {d.cx - self.stated.cx:+.1f}"
            f" px, cy {d.cy - self.stated.cy:+.1f} px"
        )


def disagreement(
    data: PinholeIntrinsics,
    data_cov: np.ndarray,
    stated: PinholeIntrinsics,
    stated_sigma: np.ndarray,
) -> float:
    """sqrt(d^T (P_d + S)^-1 d) over fx, fy, cx, cy (module docstring)."""
    d = np.array([data.fx - stated.fx, data.fy - stated.fy, data.cx - stated.cx,
                  data.cy - stated.cy])  # fmt: skip
    C = np.asarray(data_cov, dtype=float) + np.diag(np.asarray(stated_sigma, dtype=float) ** 2)
    try:
        chi2 = float(d @ np.linalg.solve(C, d))
    except np.linalg.LinAlgError:
        return float("nan")
    return math.sqrt(max(chi2, 0.0))


def focal_z(
    data: PinholeIntrinsics,
    data_cov: np.ndarray,
    stated: PinholeIntrinsics,
    stated_sigma: np.ndarray,
) -> float:
    """The mean focal ratio (fx / fx_s + fy / fy_s) / 2 - 1 in units of its sigma, with the
    principal point taken as stated (within its stated sigma): the free fit conditioned on
    c = c_s +- S_c (f_c = f_d + P_fc (P_cc + S_c)^-1 (c_s - c_d), P_c = P_ff - P_fc (P_cc +
    S_c)^-1 P_cf), against the stated focal (variance P_c + S_f). A scale error of both focals
    is the one a depth camera cannot show; conditioning on the principal point removes the
    part of the focal's data sigma that its correlation with cx, cy adds."""
    P = np.asarray(data_cov, dtype=float)
    S = np.asarray(stated_sigma, dtype=float) ** 2
    f_d = np.array([data.fx, data.fy])
    dc = np.array([stated.cx - data.cx, stated.cy - data.cy])
    try:
        gain = P[:2, 2:] @ np.linalg.inv(P[2:, 2:] + np.diag(S[2:]))
    except np.linalg.LinAlgError:
        return float("nan")
    f_c = f_d + gain @ dc
    P_c = P[:2, :2] - gain @ P[2:, :2] + np.diag(S[:2])
    g = np.array([0.5 / stated.fx, 0.5 / stated.fy])
    var = float(g @ P_c @ g)
    d = 0.5 * (f_c[0] / stated.fx + f_c[1] / stated.fy) - 1.0
    return d / math.sqrt(var) if var > 0 else float("nan")


def solve_lm(graph: gtsam.NonlinearFactorGraph, start: gtsam.Values, iterations: int = 30):
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(iterations)
    params.setRelativeErrorTol(1e-10)
    params.setAbsoluteErrorTol(1e-12)
    return gtsam.LevenbergMarquardtOptimizer(graph, start, params).optimize()


GraphOf = Callable[
    [list[int], dict[int, np.ndarray]], tuple[gtsam.NonlinearFactorGraph, gtsam.Values]
]


def data_intrinsics(
    ci: int, intr: PinholeIntrinsics, graph_of: GraphOf
) -> tuple[PinholeIntrinsics, np.ndarray] | None:
    """Camera ci's intrinsics as its own rows give them (a free fit: module docstring) and their
    (4, 4) covariance; None when the fit or its marginal fails."""
    graph, start = graph_of([ci], {ci: free_sigma(intr)})
    try:
        sol = solve_lm(graph, start)
        cov = gtsam.Marginals(graph, sol).marginalCovariance(keys.intrinsics(ci))
    except RuntimeError:
        return None
    return intrinsics_from(sol.atCal3_S2(keys.intrinsics(ci)), intr), covariance_4(cov)


def plan_intrinsics(
    cams: list[int],
    intrinsics: list[PinholeIntrinsics],
    sigmas: dict[int, IntrinsicsSigma],
    mode: str,
    considered: bool,
    graph_of: GraphOf | None,
) -> dict[int, IntrinsicsInfo]:
    """Per camera its treatment and the check's free fit. graph_of(cams, priors): the
    static object's rows of those cameras with those calibration priors, at the solution (None:
    the rows cannot hold a calibration variable, e.g. graph.refine_tag_poses: no refinement, no
    check). refined: mode on, or auto (with consider.intrinsics=considered) and the data give
    the focal length at least as well as its stated sigma; a camera stating exact intrinsics is
    never refined (a zero prior)."""
    out = {}
    for ci in cams:
        intr = intrinsics[ci]
        stated = sigma_vector(sigmas[ci])
        info = IntrinsicsInfo("considered" if considered else "fixed", intr, stated)
        if not np.any(stated > 0):
            info.treatment, info.why = "fixed", "the source states exact intrinsics"
        fit = data_intrinsics(ci, intr, graph_of) if graph_of is not None else None
        if fit is not None:
            info.data, cov = fit
            info.data_sigma_px = np.sqrt(np.clip(np.diag(cov), 0.0, None))
            info.disagreement_sigmas = disagreement(info.data, cov, intr, stated)
            info.focal_sigmas = focal_z(info.data, cov, intr, stated)
        # consider.intrinsics=fixed takes them as exact: refined only when asked (on)
        if (
            np.any(stated > 0)
            and graph_of is not None
            and (mode == "on" or (mode == "auto" and considered))
        ):
            data_f = info.data_sigma_px[0] if info.data_sigma_px is not None else np.inf
            if mode == "on" or data_f <= stated[0]:
                info.treatment = "refined"
                info.why = "graph.refine_intrinsics=" + mode + (
                    f": the data give fx to {data_f:.2f} px, its calibration to {stated[0]:.2f}"
                    if mode == "auto" else ""
                )  # fmt: skip
            else:
                info.why = (
                    f"graph.refine_intrinsics=auto: the data give fx to {data_f:.2f} px only, "
                    f"its calibration to {stated[0]:.2f}"
                )
        out[ci] = info
    return out


def set_posterior(info: IntrinsicsInfo, cal: gtsam.Cal3_S2, cov5: np.ndarray) -> None:
    info.posterior = intrinsics_from(cal, info.stated)
    info.posterior_sigma_px = np.sqrt(np.clip(np.diag(covariance_4(cov5)), 0.0, None))
