"""Marginal covariances of the camera poses, with cameras the graph cannot determine turned
into reasons instead of exceptions."""

from __future__ import annotations

import re
from dataclasses import dataclass

import gtsam
import numpy as np

from extcal_graph.graph import keys


@dataclass
class CameraMarginal:
    covariance: np.ndarray  # 6x6, GTSAM order [rx ry rz tx ty tz], body frame (rad, m)
    sigma_rot_deg: np.ndarray  # (3,) about world axes
    sigma_trans_mm: np.ndarray  # (3,) along world axes


def world_axis_sigmas(
    world_from_cam: np.ndarray, cov_body: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Rotate a body-frame Pose3 covariance into world axes: (sigma_rot_deg, sigma_trans_mm).

    GTSAM's retract is T * Exp(xi): the rotation part perturbs R on the right, so world-frame
    rotation covariance is R C_rr R^T; the translation perturbation is R v, so R C_tt R^T.
    """
    R = world_from_cam[:3, :3]
    c_rr = R @ cov_body[:3, :3] @ R.T
    c_tt = R @ cov_body[3:, 3:] @ R.T
    return np.degrees(np.sqrt(np.maximum(np.diag(c_rr), 0))), 1e3 * np.sqrt(
        np.maximum(np.diag(c_tt), 0)
    )


def _camera_in_message(msg: str) -> int | None:
    m = re.search(r"Symbol:\s*x(\d+)", msg)
    return int(m.group(1)) if m else None


def camera_marginals(
    graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, cam_indices: list[int]
) -> tuple[dict[int, CameraMarginal], dict[int, str]]:
    """Covariances per camera; cameras that make the system indeterminate get a reason.

    An indeterminate camera is removed (with its factors) and the marginals recomputed, so one
    bad camera does not take the others' covariances with it.
    """
    failures: dict[int, str] = {}
    remaining = list(cam_indices)
    g = graph
    for _ in range(len(cam_indices) + 1):
        try:
            marg = gtsam.Marginals(g, values)
            out = {}
            for ci in remaining:
                cov = np.asarray(marg.marginalCovariance(keys.world_from_cam(ci)))
                T = values.atPose3(keys.world_from_cam(ci)).matrix()
                r, t = world_axis_sigmas(T, cov)
                out[ci] = CameraMarginal(cov, r, t)
            return out, failures
        except (RuntimeError, IndexError) as exc:
            msg = str(exc)
            bad = _camera_in_message(msg)
            if bad is None or bad not in remaining:
                # not attributable to one camera: report it on every remaining camera
                for ci in remaining:
                    failures[ci] = f"marginals failed: {msg.splitlines()[0][:200]}"
                return {}, failures
            failures[bad] = (
                "the graph cannot determine this camera (GTSAM: Indeterminate linear system): "
                "too few or degenerate measurements"
            )
            remaining.remove(bad)
            g = _without_camera(g, bad)
    return {}, failures


def _without_camera(graph: gtsam.NonlinearFactorGraph, ci: int) -> gtsam.NonlinearFactorGraph:
    key, scale_key = keys.world_from_cam(ci), keys.depth_scale(ci)
    out = gtsam.NonlinearFactorGraph()
    for i in range(graph.size()):
        f = graph.at(i)
        if f is None:
            continue
        factor_keys = list(f.keys())
        if key in factor_keys or scale_key in factor_keys:
            continue
        out.add(f)
    return out
