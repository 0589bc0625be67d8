"""Checks on where a run will write, before any heavy work: never over an input, never among a
recording's files, and a clear usage error (exit 2) for a path that cannot be written."""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterable
from pathlib import Path

from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

from extcal_graph.errors import ConfigError

FIX_PATH = "give output.json a new file path outside the inputs, e.g. output.json=out/result.json"


def output_paths(out_json: Path) -> list[Path]:
    """Every path a run writes for this result path (docs/report.md): the JSON, the cloud, the
    report page and its figure folder."""
    return [out_json, out_json.with_name("cloud.ply"), out_json.parent / "report.html",
            out_json.parent / "figures"]  # fmt: skip


def input_paths(cfg: DictConfig) -> list[Path]:
    """The existing files and folders the configuration reads: markers.path and every path-like
    value under source (source.path, source.intrinsics, source.conf, ...)."""
    values: list = [cfg.get("markers", {}).get("path")]
    source = cfg.get("source")
    if source is not None:
        for key, v in OmegaConf.to_container(source, resolve=False).items():
            if key != "kind":
                values.extend(v if isinstance(v, list) else [v])
    out = []
    for v in values:
        if isinstance(v, str) and v not in ("", "???"):
            p = Path(v)
            if p.exists():
                out.append(p)
    return out


def _inside(path: Path, folder: Path) -> bool:
    try:
        path.resolve().relative_to(folder.resolve())
        return True
    except ValueError:
        return False


def check_output_paths(out_json: Path, inputs: Iterable[Path]) -> None:
    """Raise ConfigError (exit 2) when output.json would overwrite an input, land among a
    recording's files, is a folder, sits under a regular file or cannot be written."""
    inputs = list(inputs)
    where = f"output.json={out_json}"
    for p in output_paths(out_json):
        for src in inputs:
            if src.is_file() and p.exists() and os.path.samefile(p, src):
                raise ConfigError(None, f"{where} would overwrite the input {src}", FIX_PATH)
            if src.is_dir() and _inside(p, src):
                raise ConfigError(
                    None,
                    f"{where} would write {p.name} inside the input {src} (the recording's or "
                    "the inputs' own folder)",
                    FIX_PATH,
                )
    if out_json.is_dir():
        raise ConfigError(None, f"{where} is an existing folder, not a file path",
                          f"name the file: output.json={out_json / 'result.json'}")  # fmt: skip
    for p in output_paths(out_json)[1:3]:
        if p.is_dir():
            raise ConfigError(None, f"{p} is a folder: the run writes a file of that name there",
                              "remove it or choose another output folder")  # fmt: skip
    figures = output_paths(out_json)[3]
    if figures.exists() and not figures.is_dir():
        raise ConfigError(None, f"{figures} is a file: the report writes its figures folder there",
                          "remove it or choose another output folder")  # fmt: skip
    _check_writable(out_json.parent, where)


def _check_writable(folder: Path, where: str) -> None:
    """The first existing ancestor must be a folder we can create files in."""
    probe = folder
    while not probe.exists():
        if probe.parent == probe:
            break
        probe = probe.parent
    if not probe.is_dir():
        raise ConfigError(None, f"{where}: {probe} is a file, so no folder can be made under it",
                          "choose an output path whose folders are folders")  # fmt: skip
    try:
        fd, tmp = tempfile.mkstemp(prefix=".extcal-graph-write-test.", dir=probe)
        os.close(fd)
        os.unlink(tmp)
    except OSError as exc:
        raise ConfigError(
            None,
            f"{where}: cannot write in {probe} ({exc.strerror or exc})",
            "choose a writable folder (check permissions, free space and read-only mounts)",
        ) from None


def checked_output_json(cfg: DictConfig) -> Path:
    """output.json (default: the Hydra run folder's result.json), refused before any work when
    it would overwrite an input or cannot be written (extcal_graph/output_guard.py)."""
    out = cfg.output.get("json")
    if not out:
        base = Path(HydraConfig.get().runtime.output_dir) if HydraConfig.initialized() else Path()
        out = base / "result.json"
    check_output_paths(Path(out), input_paths(cfg))
    return Path(out)
