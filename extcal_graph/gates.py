"""Acceptance gates: per camera, pass or fail with reasons, built on the marginal covariances."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from extcal_graph.graph.result import CameraResult


@dataclass(frozen=True)
class GateConfig:
    max_sigma_rot_deg: float = 0.1  # largest per-axis rotation sigma (world axes)
    max_sigma_trans_mm: float = 3.0  # largest per-axis translation sigma (world axes)
    max_reprojection_rmse_px: float = 1.0
    min_tags: int = 2
    min_corners: int = 8  # distinct map corners seen
    max_depth_rmse_m: float = 0.05  # depth residual RMSE in the graph (skipped without depth)
    max_depth_scale_dev: float = 0.015  # |depth_scale - 1|: depth and image disagree on distance


@dataclass
class GateResult:
    """passed: no gate failed; not_run: the gates that could not be checked, with why (they
    are neither passed nor failed, docs/gates.md)."""

    passed: bool
    failed: list[str] = field(default_factory=list)
    not_run: list[str] = field(default_factory=list)

    def to_json(self) -> dict:
        return asdict(self)


def _over(value: float, limit: float) -> bool:
    """A value fails its gate above the limit, and when it is not finite (NaN never passes)."""
    return not np.isfinite(value) or value > limit


def evaluate_gates(cam: CameraResult, cfg: GateConfig) -> GateResult:
    """Every gate is checked (not just the first failure), so the user sees all reasons."""
    reasons: list[str] = []
    if cam.failure:
        reasons.append(cam.failure)
    if cam.n_tags < cfg.min_tags:
        reasons.append(
            f"saw {cam.n_tags} tag(s) of the marker map (min_tags {cfg.min_tags}): a single planar"
            " tag gives an ambiguous, weak pose; record where the camera sees more faces"
        )
    if cam.n_corners_distinct < cfg.min_corners:
        reasons.append(
            f"saw {cam.n_corners_distinct} distinct corners (min_corners {cfg.min_corners})"
        )
    if cam.marginal is None and not cam.failure:
        reasons.append("no covariance: the camera was not solved")
    if cam.marginal is not None:
        r = float(np.max(cam.marginal.sigma_rot_deg))
        t = float(np.max(cam.marginal.sigma_trans_mm))
        if _over(r, cfg.max_sigma_rot_deg):
            reasons.append(f"sigma_rot_deg {r:.4f} > max_sigma_rot_deg {cfg.max_sigma_rot_deg}")
        if _over(t, cfg.max_sigma_trans_mm):
            reasons.append(f"sigma_trans_mm {t:.2f} > max_sigma_trans_mm {cfg.max_sigma_trans_mm}")
    if cam.reprojection_rmse_px is not None and _over(
        cam.reprojection_rmse_px, cfg.max_reprojection_rmse_px
    ):
        reasons.append(
            f"reprojection_rmse_px {cam.reprojection_rmse_px:.3f} > max_reprojection_rmse_px "
            f"{cfg.max_reprojection_rmse_px}"
        )
    if cam.depth_rmse_m is not None and _over(cam.depth_rmse_m, cfg.max_depth_rmse_m):
        reasons.append(
            f"depth_rmse_m {cam.depth_rmse_m:.4f} > max_depth_rmse_m {cfg.max_depth_rmse_m}"
        )
    if cam.depth_scale is not None and _over(abs(cam.depth_scale - 1.0), cfg.max_depth_scale_dev):
        reasons.append(
            f"depth_scale {cam.depth_scale:.4f}: depth and image disagree on the distance by "
            f"{100 * abs(cam.depth_scale - 1.0):.1f} % (max_depth_scale_dev "
            f"{cfg.max_depth_scale_dev}): check the intrinsics (focal length, resolution) and the "
            "depth units"
        )
    return GateResult(passed=not reasons, failed=reasons, not_run=gates_not_run(cam))


def gates_not_run(cam: CameraResult) -> list[str]:
    """The gates this camera's result cannot check, each with the reason."""
    out = []
    if cam.marginal is None:
        why = "no covariance"
        out += [f"max_sigma_rot_deg: {why}", f"max_sigma_trans_mm: {why}"]
    if cam.reprojection_rmse_px is None:
        out.append("max_reprojection_rmse_px: the camera was not solved")
    if cam.depth_rmse_m is None or cam.depth_scale is None:
        solved = cam.world_from_cam is not None
        why = cam.depth_status or (
            "no depth residuals computed (target.moving)" if solved else "the camera was not solved"
        )
        if cam.depth_rmse_m is None:
            out.append(f"max_depth_rmse_m: {why}")
        if cam.depth_scale is None:
            out.append(f"max_depth_scale_dev: {why}")
    return out
