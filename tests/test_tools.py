"""The console scripts `extcal-graph-map` and `extcal-graph-sim`, run as installed (subprocess):
their usage synopsis, the files they write, and their errors (exit code 2, nothing written)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from extcal_graph.markers import load_marker_map

BIN = Path(sys.executable).parent


def tool(name: str, *args: str, cwd: Path) -> subprocess.CompletedProcess:
    exe = BIN / name
    assert exe.is_file(), f"{exe} missing: run `python3 -m uv sync` (pyproject [project.scripts])"
    return subprocess.run([str(exe), *args], cwd=cwd, capture_output=True, text=True, timeout=600)


def test_map_usage(tmp_path):
    p = tool("extcal-graph-map", "--help", cwd=tmp_path)
    assert p.returncode == 0
    assert "extcal-graph-map box [--box-size-mm 600]" in p.stdout
    assert "extcal-graph-map board --kind grid|charuco" in p.stdout
    p = tool("extcal-graph-map", cwd=tmp_path)
    assert p.returncode == 2 and "usage:" in p.stderr


@pytest.mark.slow
def test_map_box_writes_map_and_faces(tmp_path):
    out = tmp_path / "maps" / "b.parquet"
    p = tool("extcal-graph-map", "box", "--out", str(out), "--box-size-mm", "300",
             "--tag-size-mm", "220", "--ids", "top=3,front=4", cwd=tmp_path)  # fmt: skip
    assert p.returncode == 0, p.stderr
    assert "2 faces, 2 tags" in p.stdout
    m = load_marker_map(out)
    assert sorted(m.ids.tolist()) == [3, 4]
    assert m.tag_size_m(3) == pytest.approx(0.22)
    assert m.face_named("top").corners_m[0, :, 2] == pytest.approx([0.15] * 4)
    pdf = out.with_name("b_faces.pdf").read_bytes()
    assert pdf.startswith(b"%PDF") and pdf.count(b"/Type /Page\n") + pdf.count(b"/Type /Page ") >= 2


def test_map_board_charuco_and_png(tmp_path):
    out, png = tmp_path / "board.parquet", tmp_path / "board.png"
    p = tool("extcal-graph-map", "board", "--kind", "charuco", "--cols", "7", "--rows", "5",
             "--square-mm", "40", "--marker-mm", "30", "--dictionary", "DICT_4X4_1000",
             "--out", str(out), "--png", str(png), cwd=tmp_path)  # fmt: skip
    assert p.returncode == 0, p.stderr
    assert "17 markers, ids 0..16, 24 chessboard corners" in p.stdout
    m = load_marker_map(out)
    assert len(m.ids) == 17 and len(m.chessboard_points_by_id()) == 24
    img = cv2.imread(str(png), cv2.IMREAD_GRAYSCALE)
    # 280 x 200 mm at 10 px/mm (+ margins); the tags are found in the print
    assert img.shape[0] >= 2000 and img.shape[1] >= 2800
    det = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_1000))
    _, ids, _ = det.detectMarkers(cv2.resize(img, None, fx=0.25, fy=0.25))
    assert sorted(np.asarray(ids).ravel().tolist()) == list(range(17))


def test_map_board_errors_write_nothing(tmp_path):
    out = tmp_path / "g.parquet"
    p = tool("extcal-graph-map", "board", "--kind", "grid", "--cols", "4", "--rows", "3",
             "--marker-mm", "80", "--out", str(out), cwd=tmp_path)  # fmt: skip
    assert p.returncode == 2 and "--separation-mm is required for --kind grid" in p.stderr
    p = tool("extcal-graph-map", "box", "--out", str(out), "--tag-size-mm", "650", cwd=tmp_path)
    assert p.returncode == 2 and "does not fit on a 600 mm face" in p.stderr
    assert not out.exists() and not list(tmp_path.iterdir())


@pytest.mark.slow
def test_sim_writes_a_session_the_cli_calibrates(tmp_path):
    from extcal_graph.sim import SimTruth
    from extcal_graph.sources.folder import open_session

    out = tmp_path / "sess"
    p = tool("extcal-graph-sim", str(out), "--cameras", "2", "--frames", "2", "--scale", "0.25",
             cwd=tmp_path)  # fmt: skip
    assert p.returncode == 0, p.stderr
    truth = SimTruth.from_json(json.loads((out / "truth.json").read_text()))
    streams = open_session(out)
    assert sorted(s.name for s in streams) == sorted(truth.world_from_cam)
    assert sorted(load_marker_map(out / "marker_map.parquet").ids) == [21, 22, 23, 24, 25, 26]
    frame = next(iter(streams[0].frames()))
    assert frame.image.shape == (270, 480) and frame.depth_m.dtype == np.float32
    # a second run into the same folder refuses and leaves it as it was
    before = sorted(q.relative_to(out) for q in out.rglob("*"))
    p = tool("extcal-graph-sim", str(out), "--frames", "1", cwd=tmp_path)
    assert p.returncode == 2 and "exists and is not empty" in p.stderr and "--overwrite" in p.stderr
    assert sorted(q.relative_to(out) for q in out.rglob("*")) == before


def test_sim_usage_and_bad_arguments(tmp_path):
    p = tool("extcal-graph-sim", "--help", cwd=tmp_path)
    assert p.returncode == 0 and "extcal-graph-sim OUT_DIR [--cameras 4]" in p.stdout
    p = tool("extcal-graph-sim", str(tmp_path / "s"), "--frames", "0", cwd=tmp_path)
    assert p.returncode == 2 and "--frames must be >= 1" in p.stderr
    assert not (tmp_path / "s").exists()
