"""Hydra's own launchers beyond joblib, exercised here: a local Ray instance and submitit_local.

submitit_local runs each job through the same submitit code path (pickled job, submission folder,
result pickle) that `hydra/launcher=submitit_slurm` uses on a cluster; only the executor differs.
Both launchers come with the `ray` / `slurm` extras, which the dev group installs, so the test run
of the README exercises them; without an extra the test skips and names the install command.
"""

from __future__ import annotations

import importlib.util
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

LAUNCHERS = {
    # launcher: (plugin module, extra, launcher-specific overrides)
    "submitit_local": (
        "hydra_plugins.hydra_submitit_launcher",
        "slurm",
        ["hydra.launcher.timeout_min=10"],
    ),
    "ray": (
        "hydra_plugins.hydra_ray_launcher",
        "ray",
        [
            "+hydra.launcher.ray.init.num_cpus=2",
            "+hydra.launcher.ray.init.include_dashboard=false",
            "+hydra.launcher.ray.init._node_ip_address=127.0.0.1",
        ],
    ),
}


def _ray_env(ray_tmp: Path) -> dict[str, str]:
    """A private Ray session (its own temp dir: short, Ray's sockets live there and AF_UNIX
    paths stop at 107 bytes) without usage reporting; a generous start-up wait because the test
    shares two cores with the rest of the suite. Ray's uv hook is off: under `uv run pytest ...`
    it would start every worker through that same pytest command line, and they never register
    (the workers run this venv's python, which has the package)."""
    env = dict(os.environ)
    env.update(
        RAY_ENABLE_UV_RUN_RUNTIME_ENV="0",
        RAY_USAGE_STATS_ENABLED="0",
        RAY_raylet_start_wait_time_s="120",
        RAY_TMPDIR=str(ray_tmp),
    )
    return env


@pytest.mark.slow
@pytest.mark.parametrize("launcher", sorted(LAUNCHERS))
def test_a_two_job_sweep_through_the_launcher(tmp_path, launcher):
    module, extra, overrides = LAUNCHERS[launcher]
    if importlib.util.find_spec(module) is None:
        pytest.skip(f"the {launcher} launcher is not installed: python3 -m uv sync --extra {extra}")
    sweep = tmp_path / "mr"
    ray_tmp = Path(tempfile.mkdtemp(prefix="ecg-ray-", dir="/tmp"))
    env = _ray_env(ray_tmp) if launcher == "ray" else dict(os.environ)
    try:
        proc = subprocess.run(
            [sys.executable, "-m", "extcal_graph.cli", "-m", f"hydra/launcher={launcher}",
             *overrides, "source.seed=0,1", "source.cameras=2", "source.frames=2",
             "sim.realism=ideal",
             "output.html=false", "output.cloud=false", f"hydra.sweep.dir={sweep}"],
            cwd=tmp_path, capture_output=True, text=True, timeout=480, env=env,
        )  # fmt: skip
    finally:
        shutil.rmtree(ray_tmp, ignore_errors=True)
    assert proc.returncode == 0, proc.stderr[-3000:]
    docs = [json.loads((sweep / str(i) / "result.json").read_text()) for i in (0, 1)]
    # Each job got its own overrides and solved its own rig: different seeds, different poses.
    assert [d["inputs"]["seed"] for d in docs] == [0, 1]
    assert all(d["all_passed"] for d in docs)
    poses = [[c["world_from_cam"] for c in d["cameras"].values()] for d in docs]
    assert poses[0] != poses[1]
    # Jobs wrote only inside their own folders.
    assert sorted(p.name for p in sweep.iterdir() if p.is_dir() and not p.name.startswith(".")) == [
        "0",
        "1",
    ]
