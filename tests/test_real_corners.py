"""Corner accuracy on real webcam frames against the ChArUco saddle reference
(scripts/measure_real_corners.py on an excerpt of the caliscope session in tests/data)."""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
DATA = REPO / "tests" / "data" / "caliscope_excerpt"


def _script():
    spec = importlib.util.spec_from_file_location(
        "measure_real_corners", REPO / "scripts" / "measure_real_corners.py"
    )
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # dataclasses resolve their module
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def measured():
    m = _script()
    board = m.load_board(DATA / "charuco.toml")
    cams = m.load_cameras(DATA / "camera_array.toml")
    frames, crops = [], {}
    for k, f in enumerate(json.loads((DATA / "frames.json").read_text())["frames"]):
        grey = cv2.imread(str(DATA / f["file"]), cv2.IMREAD_GRAYSCALE)
        c = cams[f["cam"]]
        # one pseudo-camera per crop: the principal point moves with the crop
        crops[k] = dataclasses.replace(
            c,
            cx=c.cx - f["crop_x0"],
            cy=c.cy - f["crop_y0"],
            width=grey.shape[1],
            height=grey.shape[0],
        )
        frames.append((k, f["frame_index"], grey))
    names = ["edges", "edges-g1", "subpix", "apriltag", "apriltag-0.5"]
    known = m.variants_for(board.spec.dictionary)
    rec = m.measure_frames(frames, crops, board, [known[n] for n in names])
    return m, rec, m.summarise(rec, names), names


def test_reference_is_an_order_better_than_the_detectors(measured):
    _, rec, s, _ = measured
    assert rec.views_used == 3 and s["corners"] >= 100  # of 3 x 10 markers x 4 corners
    assert s["saddle_fit_rms_px_median"] < 0.2
    assert 0.03 < s["reference_rms_px"] < 0.2


def test_edge_fit_beats_opencv_where_it_refines(measured):
    _, _, s, _ = measured
    v = s["variants"]
    assert 0.1 < s["refined_fraction"] < 0.9  # the excerpt holds refined and fallback corners
    edges = v["edges"]["refined"]["rms_minus_ref_px"]
    assert edges < 0.3
    assert edges < 0.75 * v["subpix"]["refined"]["rms_minus_ref_px"]
    # OpenCV's APRILTAG refinement is offset by about half a pixel in x and y
    mx, my = v["apriltag"]["pooled"]["mean_xy_px"]
    assert 0.3 < mx < 0.6 and 0.3 < my < 0.6
    assert v["apriltag-0.5"]["pooled"]["rms_px"] < 0.7 * v["apriltag"]["pooled"]["rms_px"]


def test_default_removes_the_outward_bias(measured):
    """These webcams encode light with gamma ~1.5-2.7 (1.1-2.5 from the excerpt's few tags):
    edge_gamma=1 (the default before Dec 2026) sees the white-on-black tags too large; the
    default, the gamma estimated per camera from the tags' border widths, removes most of it."""
    _, rec, s, _ = measured
    v = s["variants"]
    gam = [d["edges"] for d in rec.gamma_by_cam.values()]
    assert all(1.0 <= g < 4.0 for g in gam) and np.median(gam) > 1.3, gam
    assert v["edges-g1"]["refined"]["outward_px"] > 0.08
    assert abs(v["edges"]["refined"]["outward_px"]) < 0.5 * v["edges-g1"]["refined"]["outward_px"]
    assert v["edges"]["refined"]["rms_px"] < v["edges-g1"]["refined"]["rms_px"]


def test_report_and_bad_inputs(measured, tmp_path, capsys):
    m, _, s, names = measured
    text = m.markdown(s, names, ["edges"])
    assert "| edges |" in text and "edges by blur px:" in text
    bad = tmp_path / "session"
    bad.mkdir()
    (bad / "charuco.toml").write_text("columns = 4\n")
    assert m.main([str(bad)]) == 4
    assert "charuco.toml" in capsys.readouterr().err
