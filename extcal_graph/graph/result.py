"""The graph stage's result, one type for every target (static object, moving board or wand):
per camera the pose, its marginal, the counts of what entered and what was rejected, and the
residual figures; `camera_result` assembles one camera's entry from its residuals."""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from extcal_graph.graph.ambiguity import PoseAmbiguity
from extcal_graph.graph.consider import ConsiderInfo
from extcal_graph.graph.intrinsics import IntrinsicsInfo
from extcal_graph.graph.marginals import CameraMarginal
from extcal_graph.graph.solve import SolveReport
from extcal_graph.observations import CameraObservations

log = logging.getLogger(__name__)


@dataclass
class DepthVerify:
    """The seed's check: measured depth (5x5 median) at projected map corners vs predicted Z."""

    rmse_m: float | None
    n_valid: int


@dataclass
class CameraResult:
    name: str
    serial: str | None
    world_from_cam: np.ndarray | None
    marginal: CameraMarginal | None
    depth_scale: float | None
    n_frames: int
    n_tags: int  # distinct map tags used
    n_corners: int  # corner measurements used (all frames)
    n_corners_distinct: int
    n_tags_rejected: int
    n_corners_rejected: int
    reprojection_rmse_px: float | None
    depth_rmse_m: float | None  # RMSE of the depth residuals that are not outliers
    depth_outlier_fraction: float | None  # residuals beyond 4 robust sigmas
    n_depth_samples: int
    depth_verify_before: DepthVerify
    depth_verify_after: DepthVerify
    failure: str = ""  # why the camera could not be solved / determined
    init_world_from_cam: np.ndarray | None = None
    consider: ConsiderInfo | None = None  # the intrinsics' and map's part of `marginal`
    intrinsics: IntrinsicsInfo | None = None  # treatment, posterior, the data's check
    depth_status: str = ""  # why the depth was not used ("" : it was)
    # the reprojection RMSE the camera's own noise model expects (gates: max_residual_ratio)
    expected_rmse_px: float | None = None
    ambiguity: PoseAmbiguity | None = None  # planar two-fold ambiguity evidence (static object)
    # per map tag: the RMS of its corners' residuals in units of their known scale (static)
    tag_rmse_px: dict[int, float] | None = None


@dataclass
class CalibrationResult:
    cameras: list[CameraResult]
    solve: SolveReport | None
    noise: dict
    timings_s: dict
    graph_size: dict


def inlier_rmse(residuals: np.ndarray, n_sigma: float = 4.0) -> tuple[float, float]:
    """(RMSE of the residuals within n_sigma robust sigmas, fraction beyond)."""
    r = residuals[np.isfinite(residuals)]
    if not len(r):
        return float("nan"), float("nan")
    sigma = 1.4826 * np.median(np.abs(r - np.median(r)))
    inl = np.abs(r - np.median(r)) <= n_sigma * max(sigma, 1e-12)
    return float(np.sqrt(np.mean(r[inl] ** 2))), float(1.0 - inl.mean())


def camera_result(
    cam: CameraObservations,
    world_from_cam: np.ndarray | None,
    *,
    marginal: CameraMarginal | None,
    depth_scale: float | None,
    n_frames: int,
    tags: set[int],
    corners_distinct: set[tuple[int, int]],
    residuals_px: np.ndarray,
    n_tags_rejected: int,
    n_corners_rejected: int,
    depth_residuals_m: np.ndarray | None,
    n_depth_samples: int,
    depth_verify: tuple[DepthVerify, DepthVerify] | None = None,
    failure: str = "",
    init_world_from_cam: np.ndarray | None = None,
    consider: ConsiderInfo | None = None,
    intrinsics: IntrinsicsInfo | None = None,
    depth_status: str = "",
    expected_rmse_px: float | None = None,
    tag_rmse_px: dict[int, float] | None = None,
) -> CameraResult:
    """One camera's result from its final residuals: residuals_px (K, 2) of the corners used
    (their count is n_corners), depth_residuals_m of its depth samples (None: not reported);
    depth_verify (before, after) the solve, None: not checked."""
    solved = world_from_cam is not None
    rmse = (
        float(np.sqrt(np.nanmean(np.sum(residuals_px**2, axis=1))))
        if solved and len(residuals_px)
        else None
    )
    depth_rmse = depth_outliers = None
    if solved and depth_residuals_m is not None and len(depth_residuals_m):
        depth_rmse, depth_outliers = inlier_rmse(depth_residuals_m)
    unchecked = DepthVerify(None, 0)
    before, after = depth_verify if depth_verify is not None else (unchecked, unchecked)
    return CameraResult(
        name=cam.name,
        serial=cam.serial,
        world_from_cam=world_from_cam,
        marginal=marginal,
        depth_scale=depth_scale,
        n_frames=n_frames,
        n_tags=len(tags),
        n_corners=len(residuals_px),
        n_corners_distinct=len(corners_distinct),
        n_tags_rejected=n_tags_rejected,
        n_corners_rejected=n_corners_rejected,
        reprojection_rmse_px=rmse,
        depth_rmse_m=depth_rmse,
        depth_outlier_fraction=depth_outliers,
        n_depth_samples=n_depth_samples,
        depth_verify_before=before,
        depth_verify_after=after,
        failure=failure,
        init_world_from_cam=init_world_from_cam,
        consider=consider,
        intrinsics=intrinsics,
        depth_status=depth_status,
        expected_rmse_px=expected_rmse_px,
        tag_rmse_px=tag_rmse_px,
    )


def depth_status(cam: CameraObservations, use_depth: bool, n_samples: int) -> str:
    """Why a camera's depth did not enter the graph ("" when it did); logged as a warning."""
    if not use_depth:
        return "not used: depth.use=false"
    if n_samples:
        return ""
    d = cam.verify_depth_m
    if cam.n_frames_with_depth == 0 or (cam.n_frames_with_depth is None and d is None):
        why = "not used: the recording holds no depth for this camera"
    else:
        why = "not used: no valid depth at the tags"
        if d is not None and d.size:
            nan, inf = 100 * float(np.mean(np.isnan(d))), 100 * float(np.mean(np.isinf(d)))
            low = 100 * float(np.mean(np.isfinite(d) & (d <= 0)))
            why += (
                f" (frame {cam.verify_frame_index}: {nan:.0f} % NaN, {inf:.0f} % inf, "
                f"{low:.0f} % <= 0; or all above depth.confidence_threshold)"
            )
    log.warning("%s: depth %s; the depth gates are not run", cam.name, why)
    return why
