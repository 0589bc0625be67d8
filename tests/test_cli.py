"""The `extcal-graph` command end to end: default simulated run, JSON content, exit codes."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from extcal_graph.geometry import pose_error
from extcal_graph.sim import SimConfig, default_rig, simulate_session

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def sim_run(tmp_path_factory, run_cli):
    tmp = tmp_path_factory.mktemp("cli")
    out = tmp / "result.json"
    proc = run_cli(
        tmp,
        "source.cameras=3",
        "source.frames=3",
        "source.seed=4",
        "sim.realism=ideal",  # the estimator against exact truth
        f"output.json={out}",
    )
    return proc, out


def test_default_realistic_run_has_errors_inside_its_sigmas(tmp_path, run_cli, box_map):
    """The default run's rig (`sim.realism=real`): true intrinsics and tags off the stated
    ones, a webcam-like image chain; the streams state the preset's intrinsics sigma (0.2 % /
    1 px), which the graph considers or refines. Every camera lies within 3 x its reported
    sigma of the truth, and a camera the gates refuse is refused only by the precision
    requirement (its honest 3-sigma is beyond 9 mm): measured on this rig (seed 4), with fx and
    fy considered as one focal error (graph/consider.py): errors 4.4-5.1 mm, largest per-axis
    sigma 3.4-5.3 mm, all three fail at 10.1 / 12.2 / 16.0 mm 3-sigma (all three considered:
    their 3 frames give fx less well than 0.2 %; a 0.2 % focal error alone moves a camera
    2.4 m away by 4.8 mm along its ray)."""
    out = tmp_path / "result.json"
    args = ("source.cameras=3", "source.frames=3", "source.seed=4", "output.html=false")
    proc = run_cli(tmp_path, *args, f"output.json={out}")
    doc = json.loads(out.read_text())
    assert proc.code == (0 if doc["all_passed"] else 3), proc.err[-3000:]
    assert doc["inputs"]["realism"] == "real"
    rig = default_rig(box_map, 3, 4)  # the poses do not depend on the realism
    for name, cam in doc["cameras"].items():
        # graph.refine_intrinsics=auto: refined where the camera's data give fx at least as
        # well as the stated 0.2 %, considered elsewhere
        assert cam["error_budget"]["intrinsics"]["treatment"] in ("considered", "refined")
        assert cam["error_budget"]["intrinsics"]["sigma_px"]["origin"] == "sim"
        rot, trans = pose_error(np.array(cam["world_from_cam"]), rig.camera(name).world_from_cam)
        sigma_mm = float(np.linalg.norm(cam["sigma_trans_mm"]))
        assert trans * 1e3 < 3.0 * sigma_mm, (name, trans * 1e3, sigma_mm)
        assert trans > 5e-4  # not the exact rig: 0.5 mm is below every realistic error here
        for reason in cam["gates"]["failed"]:
            assert "mm required" in reason, (name, reason)
        # the detector's tone model, estimated from the tags (the image chain's tone curve)
        assert 1.2 < cam["detector"]["edge_gamma"] < 4.0, cam["detector"]


def test_default_sim_run_writes_json_close_to_truth(sim_run, box_map):
    proc, out = sim_run
    assert proc.code == 0, proc.err[-3000:]
    doc = json.loads(out.read_text())
    assert doc["schema"] == "extcal-graph/result" and doc["schema_version"] == 1
    assert doc["all_passed"] is True
    mm = box_map
    truth = simulate_session(mm, default_rig(mm, 3, 4), SimConfig(n_frames=1, seed=4)).truth
    assert set(doc["cameras"]) == set(truth.world_from_cam)
    for name, cam in doc["cameras"].items():
        T = np.array(cam["world_from_cam"])
        assert T.shape == (4, 4)
        rot, trans = pose_error(T, truth.world_from_cam[name])
        assert trans < 0.002 and rot < 0.05, (name, trans, rot)
        assert len(cam["sigma_trans_mm"]) == 3 and len(cam["sigma_rot_deg"]) == 3
        assert np.array(cam["covariance"]).shape == (6, 6)
        assert cam["gates"]["passed"] is True and cam["gates"]["failed"] == []
        assert cam["gates"]["verdict"].startswith("passes with") and cam["gates"]["margin"] > 1
        assert cam["gates"]["not_run"] == []
        assert cam["depth_verify"]["after"]["n_valid"] > 0
    assert doc["solver"]["termination"] == "converged"
    assert doc["inputs"]["frames"] == {n: 3 for n in truth.world_from_cam}
    # the summary table is printed
    assert "camera" in proc.out and "PASS" in proc.out


def test_gate_failure_exits_3_with_reasons(tmp_path, run_cli):
    out = tmp_path / "r.json"
    proc = run_cli(
        tmp_path,
        "source.cameras=2",
        "source.frames=2",
        "gates.max_sigma_trans_mm=0.001",
        f"output.json={out}",
    )
    assert proc.code == 3, proc.err[-2000:]
    doc = json.loads(out.read_text())
    for cam in doc["cameras"].values():
        assert not cam["gates"]["passed"]
        # the old key is an alias: max_sigma_trans_mm=0.001 requires 3-sigma within 0.003 mm
        assert any("mm > 0.003 mm required" in r for r in cam["gates"]["failed"])
    assert "FAIL" in proc.out


def test_missing_marker_map_exits_4_without_traceback(tmp_path, run_cli):
    missing = tmp_path / "nope.parquet"
    out = tmp_path / "r.json"
    proc = run_cli(tmp_path, f"markers.path={missing}", f"output.json={out}")
    assert proc.code == 4
    assert "nope.parquet" in proc.err and "Traceback" not in proc.err
    assert not out.exists()


def test_folder_source_without_path_is_a_usage_error(tmp_path, run_cli):
    proc = run_cli(tmp_path, "source=folder")
    assert proc.code == 2
    assert "source.path" in proc.err and "Traceback" not in proc.err


@pytest.mark.parametrize(
    "override,key",
    [
        ("noise.corner_model=lines", "noise.corner_model"),
        ("graph.corner_loss=l2", "graph.corner_loss"),
    ],
)
def test_an_unknown_model_choice_is_a_usage_error(tmp_path, override, key, run_cli):
    out = tmp_path / "r.json"
    proc = run_cli(tmp_path, override, f"output.json={out}")
    assert proc.code == 2
    assert key in proc.err and "use " in proc.err and "Traceback" not in proc.err
    assert not out.exists()


def test_an_unknown_sim_realism_is_a_usage_error(tmp_path, run_cli):
    out = tmp_path / "r.json"
    proc = run_cli(tmp_path, "sim.realism=perfect", f"output.json={out}")
    assert proc.code == 2
    assert "sim.realism='perfect'" in proc.err and "ideal or real" in proc.err
    assert "Traceback" not in proc.err and not out.exists()


def test_multirun_with_the_joblib_launcher(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "extcal_graph.cli", "-m", "hydra/launcher=joblib",
         "hydra.launcher.n_jobs=2", "source.seed=0,1", "source.cameras=2", "source.frames=2",
         "sim.realism=ideal",
         "output.html=false", "output.cloud=false", f"hydra.sweep.dir={tmp_path / 'mr'}"],
        cwd=tmp_path, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-2000:]
    docs = [json.loads((tmp_path / "mr" / str(i) / "result.json").read_text()) for i in (0, 1)]
    assert [d["inputs"]["seed"] for d in docs] == [0, 1]
    assert all(d["all_passed"] for d in docs)


def test_source_detections_reads_the_observations_layer(tmp_path, capsys, run_cli, box_map):
    """source=detections: our own detections of a rendered rig, written as a detections
    parquet, calibrate through the observations layer to the truth (in-process run)."""
    from extcal_graph.observations.detections import (
        CameraDetections,
        DetectionRecord,
        write_detections_parquet,
    )
    from extcal_graph.pipeline import PipelineConfig, observe

    sess = simulate_session(box_map, default_rig(box_map, 2, 6), SimConfig(n_frames=3, seed=6))
    cams = [
        CameraDetections(o.name, o.intrinsics, [
            DetectionRecord(f.frame_index, f.timestamp_ns, f.ids, f.corners_px) for f in o.frames
        ]) for o in observe(sess.streams, PipelineConfig())
    ]  # fmt: skip
    path = write_detections_parquet(tmp_path / "det.parquet", cams)
    run = run_cli(tmp_path, "source=detections", f"source.path={path}", "output.html=false",
                  "output.cloud=false", capsys=capsys)  # fmt: skip
    assert run.code == 0, run.err[-3000:]
    doc = json.loads(run.json.read_text())
    assert doc["inputs"]["source"] == "detections" and doc["inputs"]["path"] == str(path)
    assert doc["inputs"]["frames"] == {c.name: 3 for c in cams}
    assert "read_detect" not in doc["timings_s"]  # no image was read
    for name, cam in doc["cameras"].items():
        rot, trans = pose_error(np.array(cam["world_from_cam"]), sess.truth.world_from_cam[name])
        assert trans < 0.002 and rot < 0.05, (name, trans, rot)
