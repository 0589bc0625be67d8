"""What the depth did to each camera's pose, and the seed's depth-unit check.

Depth effect: the static-object solve is repeated with the tag depth factors off
(`depth.use=false`, everything else equal: the same observations, initial poses, noise estimation,
ground plan and floor factors) and each camera's joint pose is compared with that depth-free one.
The change is measured in sigmas of the depth-free pose (Mahalanobis distance under its marginal
covariance): depth "changed the pose" when it moved it by more than one sigma of what the corners
alone determine. Unit check: the verify frame's depth (5x5 median, no range limit) at the solved
pose's projected map corners; healthy below 0.5 m RMSE, a unit mismatch above 100 (millimetres
read as metres). Plain data; the JSON is built in report/json_out.py (docs/output-json.md).
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Iterator, Sequence
from contextlib import contextmanager

import gtsam
import numpy as np

from extcal_graph.checks import DepthEffect, UnitCheck
from extcal_graph.depth_samples import DepthSamplingConfig, median_depth_5x5
from extcal_graph.geometry import invert_pose, pinhole_pixels, rotation_angle_deg, transform_points
from extcal_graph.graph.result import CalibrationResult, DepthVerify
from extcal_graph.ground import WorldFrame
from extcal_graph.markers import MarkerMap
from extcal_graph.observations import CameraObservations
from extcal_graph.pipeline import PipelineConfig, calibrate

log = logging.getLogger(__name__)

CHANGED_POSE_SIGMAS = 1.0  # a change above this many sigmas of the depth-free pose
UNIT_HEALTHY_RMSE_M = 0.5  # the seed's rule: depth_verify RMSE below 0.5 m is healthy
UNIT_MISMATCH_RMSE = 100.0  # above 100 "metres": the depth is most likely in millimetres


@contextmanager
def _quiet() -> Iterator[None]:
    """The repeated solve logs what the first one already said: keep it to errors."""
    logger = logging.getLogger("extcal_graph")
    level = logger.level
    logger.setLevel(logging.ERROR)
    try:
        yield
    finally:
        logger.setLevel(level)


def depth_effects(
    observations: Sequence[CameraObservations],
    marker_map: MarkerMap,
    cfg: PipelineConfig,
    result: CalibrationResult,
) -> dict[str, DepthEffect]:
    """Per camera name, what the depth factors changed (empty when the run used no depth or
    the target moved: the moving graph is not solved twice)."""
    if cfg.moving_target or not cfg.calibration.graph.use_depth:
        return {}
    if not any(c.n_depth_samples for c in result.cameras):  # nothing to compare: no re-solve
        return {c.name: _compare(c, None) for c in result.cameras}
    graph = dataclasses.replace(cfg.calibration.graph, use_depth=False)
    no_depth = dataclasses.replace(
        cfg, calibration=dataclasses.replace(cfg.calibration, graph=graph)
    )
    with _quiet():
        without = calibrate(list(observations), marker_map, no_depth).calibration
    by_name = {c.name: c for c in without.cameras}
    out = {}
    for cam in result.cameras:
        ref = by_name.get(cam.name)
        out[cam.name] = _compare(cam, ref)
        e = out[cam.name]
        if e.change_sigmas is not None:
            log.info(
                "%s: depth moved the pose %.2f deg / %.2f mm = %.1f sigmas of the corners-only "
                "pose", cam.name, e.delta_rotation_deg, e.delta_translation_mm, e.change_sigmas,
            )  # fmt: skip
    return out


def _compare(cam, ref) -> DepthEffect:
    empty = DepthVerify(None, 0)
    after = cam.depth_verify_after
    before = ref.depth_verify_after if ref is not None else empty
    base = DepthEffect(None, None, None, None, before, after, cam.n_depth_samples)
    if cam.world_from_cam is None:
        return dataclasses.replace(base, reason="the camera was not solved")
    if cam.n_depth_samples == 0:
        return dataclasses.replace(base, changed_pose=False, reason="no depth sample entered "
                                   "the graph: the pose is the corners-only one")  # fmt: skip
    if ref is None or ref.world_from_cam is None or ref.marginal is None:
        return dataclasses.replace(base, reason="the corners alone do not determine the pose: "
                                   "no depth-free pose to compare with")  # fmt: skip
    delta_T = invert_pose(ref.world_from_cam) @ cam.world_from_cam
    xi = np.asarray(gtsam.Pose3.Logmap(gtsam.Pose3(delta_T)))  # body frame of the reference
    cov = ref.marginal.covariance
    try:
        d2 = float(xi @ np.linalg.solve(cov, xi))
    except np.linalg.LinAlgError:
        d2 = float("nan")
    sigmas = math.sqrt(d2) if math.isfinite(d2) and d2 >= 0 else None
    return dataclasses.replace(
        base,
        changed_pose=None if sigmas is None else sigmas > CHANGED_POSE_SIGMAS,
        change_sigmas=sigmas,
        delta_rotation_deg=rotation_angle_deg(delta_T[:3, :3]),
        delta_translation_mm=1e3
        * float(np.linalg.norm(cam.world_from_cam[:3, 3] - ref.world_from_cam[:3, 3])),
        sigma_rot_deg_without_depth=[float(v) for v in ref.marginal.sigma_rot_deg],
        sigma_trans_mm_without_depth=[float(v) for v in ref.marginal.sigma_trans_mm],
        reason="" if sigmas is not None else "the depth-free covariance is singular",
    )


def unit_checks(
    observations: Sequence[CameraObservations],
    marker_map: MarkerMap,
    result: CalibrationResult,
    world: WorldFrame | None,
    moving_target: bool = False,
) -> dict[str, UnitCheck]:
    """Per camera name, the seed's unit diagnostic at the solved pose. `world`: the run's world
    frame (its world_from_map when the ground alignment moved the world)."""
    obs = {o.name: o for o in observations}
    world_from_map = np.eye(4)
    if world is not None and world.world_from_map is not None:
        world_from_map = np.asarray(world.world_from_map, dtype=float)
    corners_by_id = marker_map.corners_by_id()
    out = {}
    for cam in result.cameras:
        o = obs.get(cam.name)
        if moving_target:
            out[cam.name] = UnitCheck("not_checked", None, None, 0,
                                      "target.moving: the target has no single pose")  # fmt: skip
        elif o is None or o.verify_depth_m is None:
            out[cam.name] = UnitCheck("no_depth", None, None, 0, "the recording has no depth")
        elif cam.world_from_cam is None:
            out[cam.name] = UnitCheck("not_checked", None, None, 0, "the camera was not solved")
        else:
            out[cam.name] = _unit_check(o, cam.world_from_cam, world_from_map, corners_by_id)
    return out


def _unit_check(o: CameraObservations, world_from_cam, world_from_map, corners_by_id) -> UnitCheck:
    seen = sorted({int(t) for f in o.frames for t in f.ids if int(t) in corners_by_id})
    if not seen:
        return UnitCheck("not_checked", None, None, 0, "no map tag was detected")
    pts = transform_points(world_from_map, np.concatenate([corners_by_id[t] for t in seen]))
    pc = transform_points(invert_pose(world_from_cam), pts)
    pc = pc[pc[:, 2] > 1e-6]
    raw = DepthSamplingConfig(min_depth_m=1e-9, max_depth_m=math.inf)
    z = median_depth_5x5(o.verify_depth_m, pinhole_pixels(o.intrinsics.K, pc), raw)
    ok = np.isfinite(z)
    if not ok.any():
        return UnitCheck("no_depth", None, None, 0,
                         "no valid depth at the projected map corners")  # fmt: skip
    rmse = float(np.sqrt(np.mean((z[ok] - pc[ok, 2]) ** 2)))
    median = float(np.median(z[ok]))
    if rmse < UNIT_HEALTHY_RMSE_M:
        status, reason = "healthy", ""
    elif rmse > UNIT_MISMATCH_RMSE:
        status = "mismatch"
        reason = (f"sampled depth (median {median:.1f}) is far from the predicted Z: the depth "
                  "is most likely in millimetres; fix the recording's depth unit")  # fmt: skip
    else:
        status = "inconclusive"
        reason = "the depth disagrees with the pose by more than 0.5 m but is not a unit error"
    return UnitCheck(status, median, rmse, int(ok.sum()), reason)
