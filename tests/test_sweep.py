"""A sweep summary over a multirun (`extcal-graph-compare MULTIRUN_DIR`): four recordings of one
rig, one of them with a camera moved 5 mm, flag exactly that camera in that job."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from extcal_graph.camera import zed2i_1080p
from extcal_graph.compare import sweep_results
from extcal_graph.markers import box_marker_map
from extcal_graph.sim import SimConfig, default_rig, simulate_session
from extcal_graph.sources.folder import write_session
from extcal_graph.tools.compare_cli import main as compare_main

MOVED_JOB, MOVED_CAMERA, SHIFT_M = 2, "cam2", 0.005


@pytest.fixture(scope="module")
def sweep(tmp_path_factory) -> Path:
    """Four recordings (fresh noise each) of one 3-camera rig, calibrated in one multirun."""
    root = tmp_path_factory.mktemp("sweep")
    box = box_marker_map()
    rig = default_rig(box, 3, seed=5, intrinsics=zed2i_1080p())
    paths = []
    for job in range(4):
        r = rig
        if job == MOVED_JOB:  # the camera bumped 5 mm along the world x axis before this recording
            cams = [
                dataclasses.replace(c, world_from_cam=c.world_from_cam + np.pad(
                    [[SHIFT_M], [0.0], [0.0]], ((0, 1), (3, 0))))
                if c.name == MOVED_CAMERA else c
                for c in rig.cameras
            ]  # fmt: skip
            r = dataclasses.replace(rig, cameras=cams)
        session = simulate_session(box, r, SimConfig(n_frames=3, seed=100 + job))
        write_session(root / f"rec{job}", session.streams)
        paths.append(str(root / f"rec{job}"))
    proc = subprocess.run(
        [sys.executable, "-m", "extcal_graph.cli", "-m", "source=folder",
         f"source.path={','.join(paths)}", "output.html=false", "output.cloud=false",
         f"hydra.sweep.dir={root / 'mr'}"],
        cwd=root, capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    return root / "mr"


@pytest.mark.slow
def test_the_sweep_summary_flags_the_moved_camera_in_its_job(sweep, capsys):
    jobs = sorted(sweep.glob("[0-9]*/result.json"))
    summary = sweep_results(jobs)
    assert summary.flagged == [(MOVED_CAMERA, jobs[MOVED_JOB])]
    cam = next(c for c in summary.cameras if c.name == MOVED_CAMERA)
    moved = cam.jobs[MOVED_JOB]
    # the consensus of the other jobs is the unmoved pose: the bump is seen whole (the
    # reference camera, cam0, did not move; the move is expressed in its frame)
    assert moved.trans_diff_mm == pytest.approx(1e3 * SHIFT_M, abs=1.0)
    assert not moved.in_consensus
    others = [j for i, j in enumerate(cam.jobs) if i != MOVED_JOB]
    assert all(j.trans_diff_mm < 1.0 and j.in_consensus for j in others)
    # the command: the folder is a sweep; exit 3 (a camera moved); the JSON says which
    out = sweep.parent / "sweep.json"
    code = compare_main([str(sweep), "--out", str(out)])
    text = capsys.readouterr().out
    assert code == 3
    assert "moved (Mahalanobis" in text and f"{MOVED_CAMERA} in job {MOVED_JOB}" in text
    doc = json.loads(out.read_text())
    assert doc["kind"] == "sweep" and doc["reference_camera"] == "cam0"
    assert doc["flagged"] == [{"camera": MOVED_CAMERA, "job": str(jobs[MOVED_JOB])}]


def test_a_sweep_of_two_results_is_a_usage_error(tmp_path, capsys):
    code = compare_main(["--sweep", str(tmp_path / "a.json"), str(tmp_path / "b.json")])
    assert code == 2
    assert "at least three results" in capsys.readouterr().err


def test_an_empty_folder_is_named(tmp_path, capsys):
    code = compare_main([str(tmp_path)])
    err = capsys.readouterr().err
    assert code == 4 and str(tmp_path) in err and "holds no job folders" in err
