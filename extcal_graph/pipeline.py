"""The whole run on plain data: streams + marker map -> observations -> graph -> gates."""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path

from extcal_graph.collect import CollectConfig, collect_camera
from extcal_graph.collect_parallel import fork_available, run_parallel
from extcal_graph.detect import DetectConfig
from extcal_graph.errors import ConfigError, NoDataError
from extcal_graph.gates import GateConfig, GateResult, evaluate_gates
from extcal_graph.graph.ambiguity import attach_ambiguities
from extcal_graph.graph.calibrate import (
    CalibrationConfig,
    calibrate_observations,
)
from extcal_graph.graph.folds import FoldValidation, ValidateConfig, honest_result, validate_folds
from extcal_graph.graph.moving import MovingConfig, MovingReport, calibrate_moving
from extcal_graph.graph.result import CalibrationResult
from extcal_graph.ground import GroundConfig, GroundReport, WorldFrame, finish_ground, plan_ground
from extcal_graph.markers import MarkerMap
from extcal_graph.observations import CameraObservations
from extcal_graph.progress import stage
from extcal_graph.report.ground_json import run_blocks
from extcal_graph.sources.base import CameraStream

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class PipelineConfig:
    detect: DetectConfig = field(default_factory=DetectConfig)
    collect: CollectConfig = field(default_factory=CollectConfig)
    calibration: CalibrationConfig = field(default_factory=CalibrationConfig)
    gates: GateConfig = field(default_factory=GateConfig)
    ground: GroundConfig = field(default_factory=GroundConfig)
    moving_target: bool = False  # target.moving: a hand-held board/wand, one pose per frame
    moving: MovingConfig = field(default_factory=MovingConfig)
    validate: ValidateConfig = field(default_factory=ValidateConfig)  # validate.folds


@dataclass
class RunResult:
    """A run's typed result; its JSON blocks: `blocks`."""

    calibration: CalibrationResult
    gates: dict[str, GateResult]
    observations: list[CameraObservations]
    timings_s: dict
    world: WorldFrame | None = None  # None: the marker map's frame
    ground: GroundReport | None = None  # static object: always; moving: with ground.auto_align
    moving: MovingReport | None = None  # target.moving
    folds: FoldValidation | None = None  # validate.folds

    @property
    def all_passed(self) -> bool:
        return all(g.passed for g in self.gates.values())

    def blocks(self) -> tuple[dict | None, dict]:
        """(the JSON `world` block or None, the other top-level blocks: moving_target,
        validate, ground)."""
        return run_blocks(self.world, self.ground, self.moving, self.folds)


def observe(
    streams: Sequence[CameraStream],
    cfg: PipelineConfig,
    progress: Callable[[str, int], None] | None = None,
    marker_map: MarkerMap | None = None,
) -> list[CameraObservations]:
    """Detect every stream; with a marker_map holding ChArUco boards their chessboard corners
    are detected too. collect.workers > 1: cameras in parallel processes (the same result)."""
    charuco = marker_map.charuco if marker_map is not None else []
    jobs = [
        partial(collect_camera, s, cfg.detect, cfg.calibration.depth_sampling, cfg.collect,
                charuco=charuco)
        for s in streams
    ]  # fmt: skip
    ticks = [(lambda n, name=s.name: progress(name, n)) if progress else None for s in streams]
    if cfg.collect.workers > 1 and len(streams) > 1 and fork_available():
        out = run_parallel(jobs, cfg.collect.workers, ticks)
    else:
        out = [job(tick) for job, tick in zip(jobs, ticks, strict=True)]
    for o in out:
        log.info("%s: %d frames read, %d tag detections", o.name, o.n_frames_read, o.n_detections)
    return out


def calibrate_from_observations(
    observations: list[CameraObservations],
    marker_map: MarkerMap,
    cfg: PipelineConfig,
    extra_factors: Sequence = (),
) -> tuple[CalibrationResult, dict[str, GateResult]]:
    """Deprecated (one version): `calibrate(observations, ...)`; (result, gates)."""
    run = calibrate(observations, marker_map, cfg, extra_factors=extra_factors)
    return run.calibration, run.gates


PROBE_DICTIONARIES = (
    "DICT_APRILTAG_36h11", "DICT_APRILTAG_25h9", "DICT_APRILTAG_16h5", "DICT_4X4_1000",
    "DICT_5X5_1000", "DICT_6X6_1000", "DICT_7X7_1000", "DICT_ARUCO_ORIGINAL",
)  # fmt: skip


def _other_dictionaries(observations: list[CameraObservations], detect: DetectConfig) -> list[str]:
    """Dictionaries whose tags appear in the cameras' first frames (when ours found none)."""
    from dataclasses import replace

    from extcal_graph.detect import detect_tags

    found = []
    for name in PROBE_DICTIONARIES:
        if name == detect.dictionary:
            continue
        probe = replace(detect, dictionary=name, refinement="none")
        if any(o.verify_image is not None and len(detect_tags(o.verify_image, probe).ids)
               for o in observations):  # fmt: skip
            found.append(name)
    return found


def calibrate_with_ground(
    observations: list[CameraObservations],
    marker_map: MarkerMap,
    cfg: PipelineConfig,
    extra_factors: Sequence = (),
) -> tuple[CalibrationResult, dict[str, GateResult], dict | None, dict]:
    """Deprecated (one version): `calibrate(observations, ...)`; (result, gates, JSON world
    block or None, extra JSON blocks)."""
    run = calibrate(observations, marker_map, cfg, extra_factors=extra_factors)
    return run.calibration, run.gates, *run.blocks()


def _solve(
    observations: list[CameraObservations],
    marker_map: MarkerMap,
    cfg: PipelineConfig,
    extra_factors: Sequence = (),
) -> RunResult:
    """The run on observations (no timings of its own). Static object: with the
    ground plan (docs/ground.md); target.moving: the moving-target graph (docs/moving-target.md).
    Gates are evaluated in the final world frame (they use per-world-axis sigmas)."""
    if not any(o.n_detections for o in observations):
        names = ", ".join(f"{o.name} ({o.n_frames_read} frames)" for o in observations)
        others = _other_dictionaries(observations, cfg.detect)
        hint = (
            f"the images hold tags of {', '.join(others)}: set detect.dictionary={others[0]}"
            if others
            else f"check that the dictionary ({cfg.detect.dictionary}) matches the printed tags, "
            "that the object is in view and in focus, and that the images are not too dark"
        )
        sources = sorted({o.source for o in observations if o.source})
        raise NoDataError(
            Path(sources[0]) if len(sources) == 1 else None,
            f"no tag of {cfg.detect.dictionary} was detected in any frame of any camera: {names}",
            hint,
        )
    if cfg.validate.folds and not cfg.moving_target:
        raise ConfigError(
            None,
            f"validate.folds={cfg.validate.folds} needs a moving target (target.moving=true)",
            "drop validate.folds for a static object: its repeated frames are one scene, "
            "the noise model already counts them (docs/method.md)",
        )
    if cfg.moving_target:
        run = _calibrate_moving_target(observations, marker_map, cfg)
    else:
        plan = plan_ground(observations, marker_map, cfg.ground, cfg.calibration.init)
        result = calibrate_observations(
            observations,
            marker_map,
            cfg.calibration,
            [*extra_factors, *plan.extra_factors],
            inits=plan.inits,
        )
        noise = cfg.calibration.noise
        attach_ambiguities(  # in the map frame, before the ground alignment
            result.cameras, observations, marker_map, result.noise,
            (noise.depth_sigma_k_per_m, noise.depth_confidence_scale)
            if cfg.calibration.graph.use_depth else None,
            plan.floor_fits, plan.face.floor if plan.face is not None else None,
        )  # fmt: skip
        result, world, ground = finish_ground(result, plan)
        run = RunResult(result, {}, observations, {}, world, ground)
    run.gates = {c.name: evaluate_gates(c, cfg.gates) for c in run.calibration.cameras}
    return run


def _calibrate_moving_target(
    observations: list[CameraObservations], marker_map: MarkerMap, cfg: PipelineConfig
) -> RunResult:
    """The moving-target graph with its floor plan (gates not yet evaluated); without a ground
    alignment the world is the reference camera or the target at moving.reference_frame."""
    floor = plan_ground(observations, marker_map, cfg.ground, moving=cfg.moving)
    result, moving = calibrate_moving(
        observations, marker_map, cfg.moving, floor.extra_factors, floor.on_solved
    )
    folds = None
    if cfg.validate.folds:
        with stage(f"validating on {cfg.validate.folds} folds"):
            folds = validate_folds(observations, marker_map, cfg.moving, result, cfg.validate.folds)
        result = honest_result(result, folds)
    result, world, ground = finish_ground(result, floor)
    run = RunResult(result, {}, observations, {}, world, None, moving, folds)
    if cfg.ground.auto_align:
        run.ground = ground
    if world is not None:
        return run
    ref, frame = moving.reference_camera, cfg.moving.reference_frame
    if frame is None:
        world = WorldFrame(
            "reference_camera",
            description=f"the camera frame of {ref} (x right, y down, z forward); covariances "
            "are relative to it",
            reference_camera=ref,
        )
    else:
        world = WorldFrame(
            "target",
            description=f"the target's frame (the marker map's) at frame {frame} of {ref}; "
            "covariances are relative to it",
            reference_camera=ref,
            reference_frame=int(frame),
        )
    run.world = world
    return run


def calibrate(
    inputs: Sequence[CameraStream] | Sequence[CameraObservations],
    marker_map: MarkerMap,
    cfg: PipelineConfig | None = None,
    progress: Callable[[str, int], None] | None = None,
    extra_factors: Sequence = (),
) -> RunResult:
    """The run after `observe`: one graph over all cameras and frames, the ground, the gates.
    inputs: image streams (detected first, `observe`) or their observations (from `observe`,
    a detections reader, the simulator). extra_factors: more graph factors (static object)."""
    cfg = PipelineConfig() if cfg is None else cfg
    timings: dict = {}
    if inputs and not isinstance(inputs[0], CameraObservations):
        t0 = time.perf_counter()
        observations = observe(inputs, cfg, progress, marker_map)
        timings["read_detect"] = time.perf_counter() - t0
    else:
        observations = list(inputs)
    with stage("solving"):
        run = _solve(observations, marker_map, cfg, extra_factors)
    run.timings_s = {**timings, **run.calibration.timings_s}
    return run
