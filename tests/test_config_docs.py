"""docs/configuration.md lists exactly the configuration's keys, each with its real default
(the composed Hydra config: the structured configs of extcal_graph/config.py plus the default
groups), and the documented CLI overrides compose."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from extcal_graph.cli import conf_dir
from extcal_graph.config import pipeline_config

DOC = Path(__file__).resolve().parents[1] / "docs" / "configuration.md"


def _compose(*overrides: str):
    with initialize_config_dir(config_dir=conf_dir(), version_base="1.3"):
        return compose(config_name="config", overrides=list(overrides))


def _leaves(node: dict, prefix: str = ""):
    for k, v in node.items():
        if isinstance(v, dict):
            yield from _leaves(v, f"{prefix}{k}.")
        else:
            yield f"{prefix}{k}", v


def _parse(cell: str):
    cell = cell.strip().strip("`")
    if cell in ("null", "-"):
        return None
    if cell in ("true", "false"):
        return cell == "true"
    try:
        return float(cell)
    except ValueError:
        return cell


def _documented() -> dict[str, object]:
    out: dict[str, object] = {}
    for line in DOC.read_text().splitlines():
        m = re.match(r"\| (`[^|]+) \| ([^|]+) \| .* \|$", line)
        if not m:
            continue
        keys = re.findall(r"`([^`]+)`", m.group(1))
        values = [v.strip() for v in m.group(2).split(",")]
        assert len(keys) == len(values), f"{line}: {len(keys)} keys, {len(values)} defaults"
        for k, v in zip(keys, values, strict=True):
            assert k not in out, f"{k} listed twice"
            out[k] = _parse(v)
    return out


def test_docs_list_every_key_with_its_default():
    cfg = OmegaConf.to_container(_compose())
    real = {k: v for k, v in _leaves(cfg) if not k.startswith(("hydra.", "source."))}
    doc = _documented()
    listed = {k for k in doc if k != "source" and not k.startswith("source.")}
    assert sorted(set(real) - listed) == [], "keys missing from docs/configuration.md"
    assert sorted(listed - set(real)) == [], "docs/configuration.md lists keys the code lacks"
    for k, v in real.items():
        d = doc[k]
        if isinstance(v, bool) or v is None or isinstance(v, str):
            assert d == v, (k, d, v)
        else:
            assert d == pytest.approx(float(v), rel=1e-12), (k, d, v)
    # the default source's documented keys too
    sim = OmegaConf.to_container(_compose().source)
    assert doc["source"] == sim["kind"]
    for k in ("cameras", "frames", "seed"):
        assert doc[f"source.{k}"] == sim[k]


def test_documented_moving_target_overrides_compose():
    """docs/moving-target.md's keys are accepted; the old target.corner_model is an alias."""
    cfg = pipeline_config(
        _compose("target.moving=true", "target.use_chessboard=false", "target.corner_model=corners")
    )
    assert cfg.moving_target and not cfg.moving.use_chessboard
    assert cfg.moving.noise.corner_model == "corners" == cfg.calibration.noise.corner_model
    # one definition: the moving graph takes the same noise, depth and solver settings
    cfg = pipeline_config(_compose("noise.huber_k=3", "depth.scale_sigma=0.02", "depth.use=false"))
    assert cfg.moving.noise is cfg.calibration.noise and cfg.moving.noise.huber_k == 3.0
    assert cfg.moving.graph.depth_scale_sigma == 0.02 and not cfg.moving.graph.use_depth
    assert not cfg.collect.use_depth and cfg.moving.solver is cfg.calibration.solver


def test_unknown_key_is_rejected_by_the_schema():
    from hydra.errors import ConfigCompositionException

    with pytest.raises(ConfigCompositionException, match="use_chessbord"):
        _compose("target.use_chessbord=false")
