"""validate.folds=K (moving target): re-solve on K disjoint, time-contiguous blocks of the
recording and set the fold scatter beside the analytic sigma (docs/moving-target.md, "Folds").

Each fold is the frames of one time block (boundaries at the quantiles of the times of the
frames with detections, so each fold holds about 1/K of the target views; a sync set is never
split unless its frames straddle a boundary by less than the sync tolerance). Every fold is
calibrated by the same graph (calibrate_moving, no floor). Per camera and fold, z_f is the
fold's pose relative to the full solution (6-DoF, the full pose's body frame, GTSAM order), and
D_f = C_f - C_full its predicted covariance (a fold's data are part of the full data; when that
is not positive definite, C_f (1 - 1/K)). Per 3-DoF block (rotation, translation)

    sigma_inflation^2 = mean over folds of z_f^T D_f^-1 z_f / 3

is 1 when the analytic covariance is honest about what the folds do not share; the empirical
sigma is the analytic one times it. The honest covariance (what the gates judge) scales the
analytic one by max(1, inflation) per block.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field, replace

import gtsam
import numpy as np

from extcal_graph.errors import ConfigError, InputError
from extcal_graph.geometry import invert_pose
from extcal_graph.graph.marginals import CameraMarginal, world_axis_sigmas
from extcal_graph.graph.moving import MovingConfig, calibrate_moving
from extcal_graph.graph.result import CalibrationResult
from extcal_graph.markers import MarkerMap
from extcal_graph.observations import CameraObservations

log = logging.getLogger(__name__)


def _pose_log(T: np.ndarray) -> np.ndarray:
    """(6,) GTSAM Pose3 tangent [rx ry rz tx ty tz] of a 4x4 pose."""
    return np.asarray(gtsam.Pose3.Logmap(gtsam.Pose3(T)), dtype=float)


@dataclass(frozen=True)
class ValidateConfig:
    """validate.*: cross-validation of the reported sigmas."""

    folds: int = 0  # moving target: K >= 2 time blocks re-solved (K more solves); 0 = off

    def __post_init__(self) -> None:
        if self.folds == 1 or self.folds < 0:
            raise ConfigError(
                None,
                f"validate.folds={self.folds} is not a number of folds",
                "use validate.folds=0 (off) or K >= 2 (docs/moving-target.md, 'Folds')",
            )


@dataclass
class CameraFolds:
    """One camera's fold check."""

    n_folds: int  # folds that solved this camera
    sigma_inflation_rot: float | None  # None: fewer than 2 folds
    sigma_inflation_trans: float | None
    sigma_rot_deg_analytic: np.ndarray  # the measurement noise alone (no consider parts)
    sigma_trans_mm_analytic: np.ndarray
    sigma_rot_deg_empirical: np.ndarray | None
    sigma_trans_mm_empirical: np.ndarray | None
    fold_diff_mm: list[float] = field(default_factory=list)  # |z_f| translation per fold
    fold_diff_deg: list[float] = field(default_factory=list)


@dataclass
class FoldValidation:
    folds: int
    fold_bounds_ns: list[tuple[int, int]]
    fold_failures: dict[int, str]  # fold -> why it did not solve
    cameras: dict[str, CameraFolds]


def fold_bounds(observations: list[CameraObservations], k: int) -> list[tuple[int, int]]:
    """K [start, end) time blocks holding about equal numbers of frames with detections."""
    t = np.sort(
        np.array([f.timestamp_ns for o in observations for f in o.frames if f.n_tags], np.int64)
    )
    if len(t) < 2 * k:
        raise InputError(
            None,
            f"validate.folds={k}: only {len(t)} frames with detections, too few for {k} folds",
            "lower validate.folds or record longer",
        )
    edges = [int(t[min(int(round(i * len(t) / k)), len(t) - 1)]) for i in range(1, k)]
    lo = [int(t[0])] + edges
    hi = edges + [int(t[-1]) + 1]
    return list(zip(lo, hi, strict=True))


def _split(observations, lo: int, hi: int) -> list[CameraObservations]:
    return [
        replace(o, frames=[f for f in o.frames if lo <= f.timestamp_ns < hi]) for o in observations
    ]


def _inflation(z: list[np.ndarray], d: list[np.ndarray], block: slice) -> float | None:
    """sqrt(mean_f z_f^T D_f^-1 z_f / 3) over one 3-DoF block; None when no D_f is usable."""
    m = []
    for zz, dd in zip(z, d, strict=True):
        b = dd[block, block]
        if np.all(np.isfinite(b)) and np.linalg.cond(b) < 1e12:
            m.append(float(zz[block] @ np.linalg.solve(b, zz[block])))
    return float(np.sqrt(np.mean(m) / 3.0)) if m else None


def measurement_cov(c) -> np.ndarray:
    """A camera's covariance without the consider parts (graph/consider.py), else its own."""
    if c.consider is not None and c.consider.covariance_without is not None:
        return c.consider.covariance_without
    return c.marginal.covariance


def _fold_cov(c_fold: np.ndarray, c_full: np.ndarray, k: int) -> np.ndarray:
    d = c_fold - c_full
    if np.min(np.linalg.eigvalsh(0.5 * (d + d.T))) <= 0:
        return c_fold * (1.0 - 1.0 / k)
    return d


def validate_folds(
    observations: list[CameraObservations],
    marker_map: MarkerMap,
    cfg: MovingConfig,
    result: CalibrationResult,
    k: int,
) -> FoldValidation:
    """Re-solve on k time folds; per camera the fold scatter against the full result's
    analytic covariance (poses relative to the reference camera)."""
    bounds = fold_bounds(observations, k)
    names = [c.name for c in result.cameras]
    ref = names.index(cfg.reference_camera) if cfg.reference_camera else 0
    full = {c.name: c for c in result.cameras}
    failures: dict[int, str] = {}
    z: dict[str, list[np.ndarray]] = {n: [] for n in names}
    d: dict[str, list[np.ndarray]] = {n: [] for n in names}
    target_ids = set(int(i) for i in marker_map.ids)
    # the folds share the full solution's intrinsics and map: their errors do not scatter the
    # folds, so folds and full solution are compared on the measurement noise alone
    fold_cfg = replace(cfg, consider=replace(cfg.consider, intrinsics="fixed", map="fixed"))
    for i, (lo, hi) in enumerate(bounds):
        part = _split(observations, lo, hi)
        if not any(target_ids & set(f.ids.tolist()) for f in part[ref].frames):
            failures[i] = (
                f"the reference camera {names[ref]} sees no target in this fold: set "
                "world.reference_camera to a camera that sees the target throughout"
            )
            log.warning("fold %d of %d skipped: %s", i + 1, k, failures[i])
            continue
        try:
            fold, _ = calibrate_moving(part, marker_map, fold_cfg)
        except (ValueError, InputError, RuntimeError) as exc:  # a fold the graph cannot solve
            failures[i] = str(exc).splitlines()[0][:200]
            log.warning("fold %d of %d did not solve: %s", i + 1, k, failures[i])
            continue
        ref_T = fold.cameras[ref].world_from_cam
        for c in fold.cameras:
            fc = full[c.name]
            if c.world_from_cam is None or c.marginal is None or ref_T is None:
                continue
            if fc.world_from_cam is None or fc.marginal is None:
                continue
            ref_from_cam = invert_pose(ref_T) @ c.world_from_cam
            full_ref = full[names[ref]].world_from_cam
            full_ref_from_cam = invert_pose(full_ref) @ fc.world_from_cam
            z[c.name].append(_pose_log(invert_pose(full_ref_from_cam) @ ref_from_cam))
            d[c.name].append(_fold_cov(c.marginal.covariance, measurement_cov(fc), k))
    cams = {}
    for n in names:
        fc = full[n]
        if fc.marginal is None or n == names[ref]:
            continue
        zs = z[n]
        ir = it = None
        er = et = None
        # the analytic sigma the folds judge: the measurement noise's (as compared above)
        ar, at = world_axis_sigmas(fc.world_from_cam, measurement_cov(fc))
        if len(zs) >= 2:
            ir, it = _inflation(zs, d[n], slice(0, 3)), _inflation(zs, d[n], slice(3, 6))
            if ir is None or it is None:
                ir = it = None
            else:
                er, et = ar * ir, at * it
        cams[n] = CameraFolds(
            len(zs), ir, it, ar, at, er, et,
            [float(1e3 * np.linalg.norm(v[3:])) for v in zs],
            [float(np.degrees(np.linalg.norm(v[:3]))) for v in zs],
        )  # fmt: skip
    return FoldValidation(k, bounds, failures, cams)


def honest_result(result: CalibrationResult, folds: FoldValidation) -> CalibrationResult:
    """The result with each camera's covariance scaled by max(1, inflation) per block: the
    larger of the analytic and the empirical sigma, what the gates then judge."""
    cams = []
    for c in result.cameras:
        f = folds.cameras.get(c.name)
        if f is None or f.sigma_inflation_rot is None or c.marginal is None:
            cams.append(c)
            continue
        s = np.r_[np.full(3, max(1.0, f.sigma_inflation_rot)),
                  np.full(3, max(1.0, f.sigma_inflation_trans))]  # fmt: skip
        # the measurement noise scaled, the consider parts (shared by the folds) as they are
        without = measurement_cov(c)
        honest = without * np.outer(s, s)
        cov = honest + (c.marginal.covariance - without)
        rot, trans = world_axis_sigmas(c.world_from_cam, cov)
        # the JSON's covariance_without_consider (what extcal-graph-compare uses) is the honest one
        info = None if c.consider is None else replace(c.consider, covariance_without=honest)
        cams.append(replace(c, marginal=CameraMarginal(cov, rot, trans), consider=info))
    return replace(result, cameras=cams)
