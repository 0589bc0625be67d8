"""Every numeric and boolean configuration value checked before any work (issue 17 item 6):
a wrong type or an out-of-range value is a usage error (exit 2) naming the key, the value, what
it must be and an example, instead of a TypeError / ZeroDivisionError after the read and solve.
Keys absent from the configuration are skipped (each section is optional)."""

from __future__ import annotations

import logging
import math
import shlex
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

from extcal_graph.errors import ConfigError
from extcal_graph.markers import MarkerMap

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Rule:
    kind: str  # number | int | bool
    low: float | None = None  # bound (inclusive unless strict)
    high: float | None = None
    strict_low: bool = False  # low itself not allowed
    nullable: bool = False  # null (None) allowed
    example: str = ""


POS = {"kind": "number", "low": 0.0, "strict_low": True}
RULES: dict[str, Rule] = {
    "gates.required_trans_mm": Rule(**POS, example="9.0"),
    "gates.required_rot_deg": Rule(**POS, example="0.3"),
    "gates.max_residual_ratio": Rule(**POS, example="3.0"),
    "gates.residual_floor_px": Rule("number", 0, example="0.1"),
    "gates.max_tag_ratio": Rule(**POS, nullable=True, example="3.0 (or null: off)"),
    "gates.flip_min_chi2": Rule("number", 0, example="25"),
    "gates.flip_min_rmse_px": Rule("number", 0, example="1.0"),
    "gates.flip_min_angle_deg": Rule("number", 0, 180, example="30"),
    "gates.max_sigma_rot_deg": Rule(**POS, nullable=True, example="0.1 (or null)"),
    "gates.max_sigma_trans_mm": Rule(**POS, nullable=True, example="3.0 (or null)"),
    "gates.max_reprojection_rmse_px": Rule(**POS, nullable=True, example="1.0 (or null: off)"),
    "gates.max_depth_rmse_m": Rule(**POS, example="0.05"),
    "gates.max_depth_scale_dev": Rule(**POS, example="0.015"),
    "gates.min_tags": Rule("int", 1, example="1"),
    "gates.min_corners": Rule("int", 1, example="4"),
    "depth.use": Rule("bool", example="true"),
    "depth.estimate_scale": Rule("bool", example="true"),
    "depth.confidence_threshold": Rule("number", 0, 100, example="50"),
    "depth.grid_n": Rule("int", 1, example="8"),
    "depth.sigma_k_per_m": Rule(**POS, example="0.001"),
    "depth.confidence_scale": Rule(**POS, example="25"),
    "depth.scale_sigma": Rule(**POS, example="0.01"),
    "collect.max_frames": Rule("int", 1, nullable=True, example="300 (or null: all)"),
    "collect.frame_stride": Rule("int", 1, example="1"),
    "collect.max_samples": Rule("int", 1, nullable=True, example="30 (or null: all)"),
    "collect.keep_frames": Rule("int", 1, example="300"),
    "collect.best_k": Rule("int", 1, nullable=True, example="10 (or null: all)"),
    "collect.track": Rule("bool", example="true"),
    "collect.full_search_every": Rule("int", 1, example="30"),
    "collect.workers": Rule("int", 1, example="2"),
    "noise.corner_sigma_px": Rule(**POS, example="0.15"),
    "noise.corner_sigma_floor_px": Rule(**POS, example="0.001"),
    "noise.huber_k": Rule(**POS, example="2.0"),
    "init.tag_inlier_px": Rule(**POS, example="3.0"),
    "init.corner_outlier_px": Rule(**POS, example="2.0"),
    "init.temporal_outlier_px": Rule(**POS, example="1.0"),
    "init.max_view_angle_deg": Rule("number", 0, 90, strict_low=True, example="88"),
    "solver.max_iterations": Rule("int", 1, example="100"),
    "solver.relative_error_tol": Rule("number", 0, example="1e-7"),
    "solver.absolute_error_tol": Rule("number", 0, example="1e-9"),
    "output.html": Rule("bool", example="true"),
    "output.cloud": Rule("bool", example="true"),
    "output.preview": Rule("bool", example="false"),
    "output.cloud_pixel_stride": Rule("int", 1, example="2"),
    "markers.box_size_m": Rule(**POS, example="0.6"),
    "markers.tag_size_m": Rule(**POS, example="0.45"),
    "target.moving": Rule("bool", example="false"),
    "ground.auto_align": Rule("bool", example="true"),
    "ground.floor_factor": Rule("bool", example="true"),
}
SIM_RULES = {  # source=sim only
    "source.cameras": Rule("int", 1, example="4"),
    "source.frames": Rule("int", 1, example="10"),
    "source.seed": Rule("int", 0, example="0"),
}


def _problem(value: Any, rule: Rule) -> str | None:
    """Why `value` breaks `rule`, or None."""
    if value is None:
        return None if rule.nullable else "is null"
    if rule.kind == "bool":
        return None if isinstance(value, bool) else "is not true or false"
    if isinstance(value, bool) or not isinstance(value, int | float):
        return "is not a number"
    if rule.kind == "int" and not isinstance(value, int):
        return "is not a whole number"
    if not math.isfinite(value):
        return "is not finite"
    if rule.low is not None and (value < rule.low or (rule.strict_low and value == rule.low)):
        return f"must be {'>' if rule.strict_low else '>='} {rule.low:g}"
    if rule.high is not None and value > rule.high:
        return f"must be <= {rule.high:g}"
    return None


def check_config(cfg: DictConfig) -> None:
    """Raise ConfigError for the first value that breaks its rule (docs/configuration.md)."""
    rules = dict(RULES)
    if OmegaConf.select(cfg, "source.kind") == "sim":
        rules.update(SIM_RULES)
    for key, rule in rules.items():
        node = OmegaConf.select(cfg, key, default="__absent__", throw_on_missing=False)
        if isinstance(node, str) and node == "__absent__":
            continue
        problem = _problem(node, rule)
        if problem is not None:
            raise ConfigError(
                None,
                f"{key}={node!r} {problem}",
                f"set a valid value, e.g. {key}={rule.example} (docs/configuration.md)",
            )
    box = OmegaConf.select(cfg, "markers.box_size_m")
    tag = OmegaConf.select(cfg, "markers.tag_size_m")
    built_in = not OmegaConf.select(cfg, "markers.path")
    if built_in and isinstance(box, int | float) and isinstance(tag, int | float) and tag >= box:
        problem = f"markers.tag_size_m={tag} is not smaller than markers.box_size_m={box}"
        raise ConfigError(None, problem, "a tag must fit on a face of the box")


VALUE_FLAGS = {"--cfg", "-c", "--package", "-p", "--config-path", "-cp", "--config-name", "-cn",
               "--config-dir", "-cd", "--info", "-i", "--experimental-rerun"}  # fmt: skip


def _quoted(key: str, value: str) -> str:
    """The shell form of key="value" (Hydra's quoted string, then quoted for the shell)."""
    inner = value.replace("\\", "\\\\").replace('"', '\\"')
    return shlex.quote(f'{key}="{inner}"')


def check_overrides(args: Sequence[str]) -> None:
    """Raise ConfigError (exit 2) for a command-line override Hydra's grammar cannot parse,
    with the quoted form to type instead (a path with spaces, quotes or brackets), and for
    values that break their RULES (every value of a sweep; all of them named at once)."""
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from hydra.errors import OverrideParseException

    parser = OverridesParser.create()
    problems: list[tuple[str, str]] = []
    skip = False
    plain: list[str] = []
    for a in args:
        if skip or a.startswith("-"):
            skip = not skip and a in VALUE_FLAGS
            continue
        plain.append(a)
    for i, a in enumerate(plain):
        try:
            (parsed,) = parser.parse_overrides([a])
        except OverrideParseException as exc:
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else "cannot be parsed"
            if "=" not in a and i > 0 and "=" in plain[i - 1]:
                key, value = plain[i - 1].split("=", 1)
                words = [value, a]
                for b in plain[i + 1 :]:
                    if "=" in b:
                        break
                    words.append(b)
                raise ConfigError(
                    None,
                    f"'{a}' is not a key=value override: the value of {key} was cut at a space",
                    f"quote the whole override: {_quoted(key, ' '.join(words))}",
                ) from None
            problem = f"the override {a!r} cannot be parsed ({first})"
            if "=" in a:
                key, value = a.split("=", 1)
                raise ConfigError(
                    None, problem, f"quote the value: {_quoted(key, value)}"
                ) from None
            raise ConfigError(None, problem, "write overrides as key=value") from None
        problems += _override_value_problems(parsed)
    if problems:
        keys = ", ".join(dict.fromkeys(k for k, _ in problems))
        examples = " ".join(
            f"{k}={(RULES.get(k) or SIM_RULES[k]).example}" for k in keys.split(", ")
        )
        raise ConfigError(
            None,
            "; ".join(p for _, p in problems),
            f"set a valid value, e.g. {examples} (docs/configuration.md)",
        )


def _override_value_problems(parsed: Any) -> list[tuple[str, str]]:
    """The typed schema rejects `gates.max_sigma_rot_deg=abc` inside Hydra (exit 1, its own
    message); checking each command-line value against RULES first keeps it a usage error that
    names the key. Every value of a sweep (`a=1,2`) is checked."""
    key = parsed.key_or_group
    rule = RULES.get(key) or SIM_RULES.get(key)
    if rule is None or parsed.is_delete():
        return []
    values = list(parsed.sweep_iterator()) if parsed.is_sweep_override() else [parsed.value()]
    return [(key, f"{key}={v!r} {p}") for v in values if (p := _problem(v, rule)) is not None]


DEFAULT_DICTIONARY = "DICT_APRILTAG_36h11"


def use_map_dictionary(cfg: DictConfig, marker_map: MarkerMap) -> None:
    """detect.dictionary = the marker map's recorded dictionary unless the user set one (on the
    command line; without Hydra's record: a value other than the default)."""
    if not marker_map.dictionary or marker_map.dictionary == cfg.detect.dictionary:
        return
    if HydraConfig.initialized():
        given = any(o.lstrip("+~").startswith("detect.dictionary=")
                    for o in HydraConfig.get().overrides.task)  # fmt: skip
    else:
        given = cfg.detect.dictionary != DEFAULT_DICTIONARY
    if given:
        d = cfg.detect.dictionary
        log.warning("detect.dictionary=%s differs from the marker map's %s: using %s as set",
                    d, marker_map.dictionary, d)  # fmt: skip
        return
    log.info("detecting %s tags, the marker map's dictionary (detect.dictionary=... to change)",
             marker_map.dictionary)  # fmt: skip
    cfg.detect.dictionary = marker_map.dictionary
