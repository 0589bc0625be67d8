"""The whole run on plain data: streams + marker map -> observations -> graph -> gates."""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

from extcal_graph.collect import CollectConfig, collect_camera
from extcal_graph.detect import DetectConfig
from extcal_graph.errors import NoDataError
from extcal_graph.gates import GateConfig, GateResult, evaluate_gates
from extcal_graph.graph.calibrate import CalibrationConfig, CalibrationResult, calibrate_observations
from extcal_graph.ground import GroundConfig, finish_ground, plan_ground
from extcal_graph.markers import MarkerMap
from extcal_graph.observations import CameraObservations
from extcal_graph.sources.base import CameraStream

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class PipelineConfig:
    detect: DetectConfig = field(default_factory=DetectConfig)
    collect: CollectConfig = field(default_factory=CollectConfig)
    calibration: CalibrationConfig = field(default_factory=CalibrationConfig)
    gates: GateConfig = field(default_factory=GateConfig)
    ground: GroundConfig = field(default_factory=GroundConfig)


@dataclass
class RunResult:
    calibration: CalibrationResult
    gates: dict[str, GateResult]
    observations: list[CameraObservations]
    timings_s: dict
    world: dict | None = None  # the JSON "world" block when ground alignment changed the frame
    ground: dict | None = None  # the JSON "ground" block

    @property
    def all_passed(self) -> bool:
        return all(g.passed for g in self.gates.values())


def observe(
    streams: Sequence[CameraStream],
    cfg: PipelineConfig,
    progress: Callable[[str, int], None] | None = None,
) -> list[CameraObservations]:
    out = []
    for s in streams:
        cb = (lambda n, name=s.name: progress(name, n)) if progress else None
        out.append(collect_camera(s, cfg.detect, cfg.calibration.depth_sampling, cfg.collect, cb))
        log.info("%s: %d frames read, %d tag detections", s.name, out[-1].n_frames_read,
                 out[-1].n_detections)  # fmt: skip
    return out


def calibrate_from_observations(
    observations: list[CameraObservations],
    marker_map: MarkerMap,
    cfg: PipelineConfig,
    extra_factors: Sequence = (),
) -> tuple[CalibrationResult, dict[str, GateResult]]:
    """Graph + ground + gates on observations (see `calibrate_with_ground` for the world block)."""
    result, gates, _, _ = calibrate_with_ground(observations, marker_map, cfg, extra_factors)
    return result, gates


def calibrate_with_ground(
    observations: list[CameraObservations],
    marker_map: MarkerMap,
    cfg: PipelineConfig,
    extra_factors: Sequence = (),
) -> tuple[CalibrationResult, dict[str, GateResult], dict | None, dict]:
    """(result, gates, JSON world block or None, JSON ground block). Gates are evaluated in the
    final world frame (they use per-world-axis sigmas)."""
    if not any(o.n_detections for o in observations):
        raise NoDataError(
            None,
            "no tag was detected in any frame of any camera",
            f"check that the dictionary ({cfg.detect.dictionary}) matches the printed tags, that "
            "the object is in view and in focus, and that the images are not too dark",
        )
    plan = plan_ground(observations, marker_map, cfg.ground, cfg.calibration.init)
    result = calibrate_observations(
        observations, marker_map, cfg.calibration, [*extra_factors, *plan.extra_factors]
    )
    result, world, ground = finish_ground(result, plan)
    gates = {c.name: evaluate_gates(c, cfg.gates) for c in result.cameras}
    return result, gates, world, ground


def calibrate(
    streams: Sequence[CameraStream],
    marker_map: MarkerMap,
    cfg: PipelineConfig | None = None,
    progress: Callable[[str, int], None] | None = None,
) -> RunResult:
    """Detect, build one graph over all cameras and frames, solve, gate."""
    cfg = PipelineConfig() if cfg is None else cfg
    t0 = time.perf_counter()
    observations = observe(streams, cfg, progress)
    t_obs = time.perf_counter() - t0
    result, gates, world, ground = calibrate_with_ground(observations, marker_map, cfg)
    timings = {"read_detect": t_obs, **result.timings_s}
    return RunResult(result, gates, observations, timings, world, ground)
