"""The `extcal-graph` command end to end: default simulated run, JSON content, exit codes."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from extcal_graph.geometry import pose_error
from extcal_graph.markers import box_marker_map
from extcal_graph.sim import SimConfig, default_rig, simulate_session

REPO = Path(__file__).resolve().parents[1]


def run_cli(*overrides: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "extcal_graph.cli", *overrides, f"hydra.run.dir={cwd / 'hydra'}"],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=300,
    )


@pytest.fixture(scope="module")
def sim_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("cli")
    out = tmp / "result.json"
    proc = run_cli(
        "source.cameras=3", "source.frames=3", "source.seed=4", f"output.json={out}", cwd=tmp
    )
    return proc, out


def test_default_sim_run_writes_json_close_to_truth(sim_run):
    proc, out = sim_run
    assert proc.returncode == 0, proc.stderr[-3000:]
    doc = json.loads(out.read_text())
    assert doc["schema"] == "extcal-graph/result" and doc["schema_version"] == 1
    assert doc["all_passed"] is True
    mm = box_marker_map()
    truth = simulate_session(mm, default_rig(mm, 3, 4), SimConfig(n_frames=1, seed=4)).truth
    assert set(doc["cameras"]) == set(truth.world_from_cam)
    for name, cam in doc["cameras"].items():
        T = np.array(cam["world_from_cam"])
        assert T.shape == (4, 4)
        rot, trans = pose_error(T, truth.world_from_cam[name])
        assert trans < 0.002 and rot < 0.05, (name, trans, rot)
        assert len(cam["sigma_trans_mm"]) == 3 and len(cam["sigma_rot_deg"]) == 3
        assert np.array(cam["covariance"]).shape == (6, 6)
        assert cam["gates"] == {"passed": True, "failed": []}
        assert cam["depth_verify"]["after"]["n_valid"] > 0
    assert doc["solver"]["termination"] == "converged"
    assert doc["inputs"]["frames"] == {n: 3 for n in truth.world_from_cam}
    # the summary table is printed
    assert "camera" in proc.stdout and "PASS" in proc.stdout


def test_gate_failure_exits_3_with_reasons(tmp_path):
    out = tmp_path / "r.json"
    proc = run_cli(
        "source.cameras=2",
        "source.frames=2",
        "gates.max_sigma_trans_mm=0.001",
        f"output.json={out}",
        cwd=tmp_path,
    )
    assert proc.returncode == 3, proc.stderr[-2000:]
    doc = json.loads(out.read_text())
    for cam in doc["cameras"].values():
        assert not cam["gates"]["passed"]
        assert any("max_sigma_trans_mm" in r for r in cam["gates"]["failed"])
    assert "FAIL" in proc.stdout


def test_missing_marker_map_exits_4_without_traceback(tmp_path):
    missing = tmp_path / "nope.parquet"
    out = tmp_path / "r.json"
    proc = run_cli(f"markers.path={missing}", f"output.json={out}", cwd=tmp_path)
    assert proc.returncode == 4
    assert "nope.parquet" in proc.stderr and "Traceback" not in proc.stderr
    assert not out.exists()


def test_folder_source_without_path_is_a_usage_error(tmp_path):
    proc = run_cli("source=folder", cwd=tmp_path)
    assert proc.returncode == 2
    assert "source.path" in proc.stderr and "Traceback" not in proc.stderr


@pytest.mark.parametrize(
    "override,key",
    [
        ("noise.corner_model=lines", "noise.corner_model"),
        ("graph.corner_loss=l2", "graph.corner_loss"),
    ],
)
def test_an_unknown_model_choice_is_a_usage_error(tmp_path, override, key):
    out = tmp_path / "r.json"
    proc = run_cli(override, f"output.json={out}", cwd=tmp_path)
    assert proc.returncode == 2
    assert key in proc.stderr and "use " in proc.stderr and "Traceback" not in proc.stderr
    assert not out.exists()


def test_multirun_with_the_joblib_launcher(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "extcal_graph.cli", "-m", "hydra/launcher=joblib",
         "hydra.launcher.n_jobs=2", "source.seed=0,1", "source.cameras=2", "source.frames=2",
         "output.html=false", "output.cloud=false", f"hydra.sweep.dir={tmp_path / 'mr'}"],
        cwd=tmp_path, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-2000:]
    docs = [json.loads((tmp_path / "mr" / str(i) / "result.json").read_text()) for i in (0, 1)]
    assert [d["inputs"]["seed"] for d in docs] == [0, 1]
    assert all(d["all_passed"] for d in docs)
