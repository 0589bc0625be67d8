"""Hydra/OmegaConf config -> the plain dataclass configs each stage takes."""

from __future__ import annotations

from typing import Any

from omegaconf import DictConfig, OmegaConf

from extcal_graph.collect import CollectConfig
from extcal_graph.depth_samples import DepthSamplingConfig
from extcal_graph.detect import DetectConfig
from extcal_graph.errors import ConfigError
from extcal_graph.floor import FloorConfig
from extcal_graph.gates import GateConfig
from extcal_graph.graph.build import GraphConfig
from extcal_graph.graph.calibrate import CalibrationConfig
from extcal_graph.graph.initialise import InitConfig
from extcal_graph.graph.moving import MovingConfig
from extcal_graph.graph.noise import NoiseConfig
from extcal_graph.graph.solve import SolverConfig
from extcal_graph.ground import GroundConfig
from extcal_graph.pipeline import PipelineConfig


def _section(cfg: DictConfig, name: str) -> dict[str, Any]:
    node = cfg.get(name)
    return {} if node is None else dict(OmegaConf.to_container(node, resolve=True))


def _build(cls: type, values: dict[str, Any], where: str) -> Any:
    try:
        return cls(**values)
    except TypeError as exc:
        fields = ", ".join(cls.__dataclass_fields__)
        raise ConfigError(None, f"bad key in '{where}': {exc}", f"valid keys: {fields}") from None


def pipeline_config(cfg: DictConfig) -> PipelineConfig:
    depth = _section(cfg, "depth")
    noise = _section(cfg, "noise")
    use_depth = bool(depth.get("use", True))
    depth_sigma_k_per_m = float(depth.get("sigma_k_per_m", 0.001))
    depth_confidence_scale = float(depth.get("confidence_scale", 25.0))
    depth_scale_sigma = float(depth.get("scale_sigma", 0.01))
    world = _section(cfg, "world")
    collect = _section(cfg, "collect")
    best_k = collect.pop("best_k", None)
    g = _section(cfg, "ground")
    floor = dict(g.pop("floor", None) or {})
    ground = _build(
        GroundConfig,
        {
            **g,
            "up": str(world.get("up", "+Y")),
            "floor": _build(FloorConfig, floor, "ground.floor"),
        },
        "ground",
    )
    target = _section(cfg, "target")
    solver = _build(SolverConfig, _section(cfg, "solver"), "solver")
    moving = _build(
        MovingConfig,
        {
            **{k: v for k, v in target.items() if k != "moving"},
            "reference_camera": world.get("reference_camera"),
            "reference_frame": world.get("reference_frame"),
            "solver": solver,
            "use_depth": use_depth,
            "depth_sigma_k_per_m": depth_sigma_k_per_m,
            "depth_confidence_scale": depth_confidence_scale,
            "depth_scale_sigma": depth_scale_sigma,
        },
        "target",
    )
    return PipelineConfig(
        moving_target=bool(target.get("moving", False)),
        moving=moving,
        ground=ground,
        detect=_build(DetectConfig, _section(cfg, "detect"), "detect"),
        collect=_build(CollectConfig, {**collect, "use_depth": use_depth}, "collect"),
        calibration=CalibrationConfig(
            best_k=None if best_k is None else int(best_k),
            init=_build(InitConfig, _section(cfg, "init"), "init"),
            noise=_build(
                NoiseConfig,
                {
                    **noise,
                    "depth_sigma_k_per_m": depth_sigma_k_per_m,
                    "depth_confidence_scale": depth_confidence_scale,
                },
                "noise",
            ),
            graph=_build(
                GraphConfig,
                {
                    **_section(cfg, "graph"),
                    "use_depth": use_depth,
                    "estimate_depth_scale": bool(depth.get("estimate_scale", True)),
                    "depth_scale_sigma": depth_scale_sigma,
                },
                "graph",
            ),
            solver=solver,
            depth_sampling=DepthSamplingConfig(
                grid_n=int(depth.get("grid_n", 8)),
                confidence_threshold=float(depth.get("confidence_threshold", 50.0)),
            ),
        ),
        gates=_build(GateConfig, _section(cfg, "gates"), "gates"),
    )
