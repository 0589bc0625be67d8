"""Render a simulated rig, observe it, calibrate, and compare every camera with the truth.

One path for every benchmark and evaluation script (docs/benchmarks.md, docs/accuracy.md,
docs/reliability.md): `render_and_observe` -> `calibrate_and_compare`, with `pose_errors` the
single definition of a camera's error against the truth (world axes).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from extcal_graph.gates import GateResult
from extcal_graph.geometry import pose_error
from extcal_graph.graph.result import CalibrationResult, CameraResult
from extcal_graph.markers import MarkerMap
from extcal_graph.observations import CameraObservations
from extcal_graph.pipeline import PipelineConfig, calibrate, observe
from extcal_graph.sim import Distractor, RigSpec, SimConfig, SimSession, simulate_session
from extcal_graph.sim.realism import realism_preset
from extcal_graph.sources.base import CameraStream


@dataclass(frozen=True)
class PoseErrors:
    """A world_from_cam estimate against the truth. Axis vectors are in world axes: translation
    est - true (mm); rotation the small-angle vector of true_R est_R^T (deg)."""

    rot_err_deg: float
    trans_err_mm: float
    trans_err_axes_mm: np.ndarray  # (3,)
    rot_err_axes_deg: np.ndarray  # (3,)


def pose_errors(world_from_cam_est: np.ndarray, world_from_cam_true: np.ndarray) -> PoseErrors:
    """Errors of one camera pose against the truth (norms and world-axis vectors)."""
    est, true = np.asarray(world_from_cam_est), np.asarray(world_from_cam_true)
    rot_deg, trans_m = pose_error(est, true)
    dR = true[:3, :3] @ est[:3, :3].T
    rv = np.array([dR[2, 1] - dR[1, 2], dR[0, 2] - dR[2, 0], dR[1, 0] - dR[0, 1]]) / 2.0
    return PoseErrors(
        rot_err_deg=rot_deg,
        trans_err_mm=trans_m * 1e3,
        trans_err_axes_mm=(est[:3, 3] - true[:3, 3]) * 1e3,
        rot_err_axes_deg=np.degrees(rv),
    )


@dataclass
class CameraComparison:
    """One calibrated camera against the truth. errors: None when the camera was not solved."""

    camera: CameraResult
    gate: GateResult
    errors: PoseErrors | None

    @property
    def name(self) -> str:
        return self.camera.name


def render_session(
    marker_map: MarkerMap,
    rig: RigSpec,
    frames: int,
    seed: int,
    distractors: Sequence[Distractor] = (),
    realism: str = "ideal",
    supersample: int | None = None,
) -> SimSession:
    """Render `frames` frames of `rig` around `marker_map` (seeded), with optional distractors,
    at a realism preset (sim/realism.py: `ideal` exact, `real` a rig as imperfect as real ones)
    and `supersample` x `supersample` anti-aliasing sub-samples per edge pixel (SimConfig; None:
    from each camera's lens)."""
    cfg = SimConfig(
        n_frames=frames,
        seed=seed,
        distractors=tuple(distractors),
        realism=realism_preset(realism),
        supersample=supersample,
    )
    return simulate_session(marker_map, rig, cfg)


def render_and_observe(
    marker_map: MarkerMap,
    rig: RigSpec,
    frames: int,
    seed: int,
    cfg: PipelineConfig,
    distractors: Sequence[Distractor] = (),
    streams_of=None,
    realism: str = "ideal",
    supersample: int | None = None,
) -> tuple[SimSession, list[CameraObservations]]:
    """Render `frames` frames of `rig` around `marker_map` and run read + detect on them.

    streams_of: optional callable mapping the session's streams to the streams to observe
    (e.g. to hand the detector wrong intrinsics)."""
    session = render_session(marker_map, rig, frames, seed, distractors, realism, supersample)
    streams: Sequence[CameraStream] = session.streams
    if streams_of is not None:
        streams = streams_of(session.streams)
    return session, observe(streams, cfg)


def calibrate_and_compare(
    obs: list[CameraObservations],
    marker_map: MarkerMap,
    world_from_cam_true: dict[str, np.ndarray],
    cfg: PipelineConfig,
) -> tuple[CalibrationResult, dict[str, GateResult], list[CameraComparison]]:
    """Calibrate the observations, gate them and compare every camera with the truth."""
    run = calibrate(obs, marker_map, cfg)
    result, gates = run.calibration, run.gates
    rows = []
    for cam in result.cameras:
        solved = cam.world_from_cam is not None and cam.marginal is not None
        errors = pose_errors(cam.world_from_cam, world_from_cam_true[cam.name]) if solved else None
        rows.append(CameraComparison(cam, gates[cam.name], errors))
    return result, gates, rows
