"""The configuration's one definition: Hydra structured configs (registered in Hydra's
ConfigStore), and the composed config -> the plain dataclass configs each stage takes.

Every default is a stage dataclass's default (DetectConfig, NoiseConfig, ...); the sections
below only regroup them as the user sees them (depth.* feeds the collector, the noise model
and the graph). conf/config.yaml picks the groups and overrides nothing; docs/configuration.md
lists every field (tests/test_config_docs.py checks it).
"""

from __future__ import annotations

import dataclasses
import typing
from dataclasses import dataclass, field
from typing import Any

from hydra.core.config_store import ConfigStore
from omegaconf import DictConfig, OmegaConf

from extcal_graph.collect import CollectConfig
from extcal_graph.depth_samples import DepthSamplingConfig
from extcal_graph.detect import DetectConfig
from extcal_graph.errors import ConfigError
from extcal_graph.floor import FloorConfig
from extcal_graph.gates import GateConfig
from extcal_graph.graph.build import GraphConfig
from extcal_graph.graph.calibrate import CalibrationConfig
from extcal_graph.graph.consider import ConsiderConfig
from extcal_graph.graph.folds import ValidateConfig
from extcal_graph.graph.initialise import InitConfig
from extcal_graph.graph.motion import MotionConfig
from extcal_graph.graph.moving import MovingConfig
from extcal_graph.graph.noise import NoiseConfig
from extcal_graph.graph.solve import SolverConfig
from extcal_graph.ground import GroundConfig
from extcal_graph.pipeline import PipelineConfig


def _section(name: str, cls: type, exclude: tuple[str, ...] = (), extra: tuple = ()) -> type:
    """A schema dataclass with `cls`'s fields and defaults (nested dataclasses as sections
    too) but those in `exclude` (set from another section), plus `extra` (name, type, field)
    entries. Not frozen, as Hydra needs (the stage configs are)."""
    hints = typing.get_type_hints(cls)
    rows = []
    for f in dataclasses.fields(cls):
        if f.name in exclude:
            continue
        kind = hints[f.name]
        if dataclasses.is_dataclass(kind):
            kind = _section(kind.__name__ + "Section", kind)
            rows.append((f.name, kind, field(default_factory=kind)))
        elif f.default_factory is not dataclasses.MISSING:
            rows.append((f.name, kind, field(default_factory=f.default_factory)))
        else:
            rows.append((f.name, kind, field(default=f.default)))
    section = dataclasses.make_dataclass(name, [*extra, *rows])
    # a module-level name, so a pickled config (the joblib launcher) finds the same class
    section.__module__ = __name__
    globals()[name] = section
    return section


@dataclass
class DepthSection:
    """depth.*: the depth samples, their noise model and the per-camera depth scale."""

    use: bool = GraphConfig.use_depth
    confidence_threshold: float = DepthSamplingConfig.confidence_threshold
    grid_n: int = DepthSamplingConfig.grid_n
    sigma_k_per_m: float = NoiseConfig.depth_sigma_k_per_m
    confidence_scale: float = NoiseConfig.depth_confidence_scale
    estimate_scale: bool = GraphConfig.estimate_depth_scale
    scale_sigma: float = GraphConfig.depth_scale_sigma


@dataclass
class WorldSection:
    """world.*: the result's frame."""

    up: str = GroundConfig.up
    reference_camera: str | None = MovingConfig.reference_camera
    reference_frame: int | None = MovingConfig.reference_frame


@dataclass
class SimSection:
    """sim.*: how imperfect the built-in simulated rig (source=sim) is (docs/simulator.md)."""

    realism: str = "real"  # sim.realism.REALISM_CHOICES: ideal | real
    # camera.LENS_MODELS key for every camera, or a list of them (one per camera): pinhole = the
    # ZED 2i at 1080p, equidistant = camera.fisheye_1080p rendered through cv2.fisheye's model
    lens: Any = "pinhole"


DetectSection = _section("DetectSection", DetectConfig)
InitSection = _section("InitSection", InitConfig)
SolverSection = _section("SolverSection", SolverConfig)
GateSection = _section("GateSection", GateConfig)
ConsiderSection = _section("ConsiderSection", ConsiderConfig)
ValidateSection = _section("ValidateSection", ValidateConfig)
_DEPTH = ("use_depth", "depth_sigma_k_per_m", "depth_confidence_scale", "depth_scale_sigma")
CollectSection = _section("CollectSection", CollectConfig, ("use_depth",))
NoiseSection = _section("NoiseSection", NoiseConfig, _DEPTH)
GraphSection = _section("GraphSection", GraphConfig, (*_DEPTH, "estimate_depth_scale"))
GroundSection = _section("GroundSection", GroundConfig, ("up",))
TargetSection = _section(
    "TargetSection",
    MovingConfig,
    ("reference_camera", "reference_frame", "noise", "graph", "solver", "consider"),
    (
        ("moving", bool, field(default=PipelineConfig.moving_target)),
        # alias (one version) of noise.corner_model, which the moving target now shares
        ("corner_model", str | None, field(default=None)),
    ),
)


@dataclass
class Config:
    """The whole configuration; source, markers and output are yaml groups (conf/)."""

    source: Any = None
    markers: Any = None
    output: Any = None
    sim: SimSection = field(default_factory=SimSection)
    detect: DetectSection = field(default_factory=DetectSection)
    collect: CollectSection = field(default_factory=CollectSection)
    depth: DepthSection = field(default_factory=DepthSection)
    noise: NoiseSection = field(default_factory=NoiseSection)
    graph: GraphSection = field(default_factory=GraphSection)
    init: InitSection = field(default_factory=InitSection)
    target: TargetSection = field(default_factory=TargetSection)
    ground: GroundSection = field(default_factory=GroundSection)
    world: WorldSection = field(default_factory=WorldSection)
    solver: SolverSection = field(default_factory=SolverSection)
    gates: GateSection = field(default_factory=GateSection)
    validate: ValidateSection = field(default_factory=ValidateSection)
    consider: ConsiderSection = field(default_factory=ConsiderSection)
    debug: bool = False


def register_configs() -> None:
    """Put the schema and the solver/gates group options into Hydra's ConfigStore."""
    cs = ConfigStore.instance()
    cs.store(name="extcal_graph_schema", node=Config)
    cs.store(group="solver", name="lm", node=SolverSection)
    cs.store(group="gates", name="default", node=GateSection)


register_configs()


def _values(cfg: DictConfig, name: str) -> dict[str, Any]:
    node = cfg.get(name)
    return {} if node is None else dict(OmegaConf.to_container(node, resolve=True))


def _build(cls: type, values: dict[str, Any], where: str) -> Any:
    try:
        return cls(**values)
    except TypeError as exc:
        fields = ", ".join(cls.__dataclass_fields__)
        raise ConfigError(None, f"bad key in '{where}': {exc}", f"valid keys: {fields}") from None


def pipeline_config(cfg: DictConfig) -> PipelineConfig:
    """The stage configs of a composed configuration (a plain dict config works too: missing
    keys take the schema's defaults)."""
    base = OmegaConf.structured(Config)
    OmegaConf.set_struct(base, False)
    cfg = OmegaConf.merge(base, cfg)
    depth, world, target = _values(cfg, "depth"), _values(cfg, "world"), _values(cfg, "target")
    noise_values = _values(cfg, "noise")
    if target.pop("corner_model", None) is not None:  # the documented alias
        noise_values["corner_model"] = cfg.target.corner_model
    noise = _build(
        NoiseConfig,
        {
            **noise_values,
            "depth_sigma_k_per_m": depth["sigma_k_per_m"],
            "depth_confidence_scale": depth["confidence_scale"],
        },
        "noise",
    )
    graph = _build(
        GraphConfig,
        {
            **_values(cfg, "graph"),
            "use_depth": depth["use"],
            "estimate_depth_scale": depth["estimate_scale"],
            "depth_scale_sigma": depth["scale_sigma"],
        },
        "graph",
    )
    solver = _build(SolverConfig, _values(cfg, "solver"), "solver")
    consider = _build(ConsiderConfig, _values(cfg, "consider"), "consider")
    collect = _values(cfg, "collect")
    best_k = collect.pop("best_k")
    g = _values(cfg, "ground")
    floor = _build(FloorConfig, g.pop("floor") or {}, "ground.floor")
    moving_target = bool(target.pop("moving"))
    target["motion"] = _build(MotionConfig, target.pop("motion") or {}, "target.motion")
    moving = _build(
        MovingConfig,
        {
            **target,
            "reference_camera": world["reference_camera"],
            "reference_frame": world["reference_frame"],
            "noise": noise,
            "graph": graph,
            "solver": solver,
            "consider": consider,
        },
        "target",
    )
    return PipelineConfig(
        moving_target=moving_target,
        moving=moving,
        ground=_build(GroundConfig, {**g, "up": world["up"], "floor": floor}, "ground"),
        detect=_build(DetectConfig, _values(cfg, "detect"), "detect"),
        collect=_build(CollectConfig, {**collect, "use_depth": depth["use"]}, "collect"),
        calibration=CalibrationConfig(
            best_k=best_k,
            init=_build(InitConfig, _values(cfg, "init"), "init"),
            noise=noise,
            graph=graph,
            solver=solver,
            depth_sampling=DepthSamplingConfig(
                grid_n=depth["grid_n"], confidence_threshold=depth["confidence_threshold"]
            ),
            consider=consider,
        ),
        gates=_build(GateConfig, _values(cfg, "gates"), "gates"),
        validate=_build(ValidateConfig, _values(cfg, "validate"), "validate"),
    )
