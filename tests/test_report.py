"""The HTML report, the fused cloud and the progress helper, on the default simulated rig
(4 ZED 2i cameras at 1080p, 3 frames each): the page's numbers against the JSON file, the page in
a real headless Chromium (console errors, the rig plot on screen), the cloud's cross-camera
consistency against the 5 mm target (and a shifted camera that must break it)."""

from __future__ import annotations

import base64
import copy
import io
import json
import logging
import os
import re
import shutil
import socket
import struct
import subprocess
import time
import urllib.request
from html.parser import HTMLParser
from pathlib import Path

import cv2
import numpy as np
import pytest

from extcal_graph.camera import zed2i_1080p
from extcal_graph.gates import GateConfig, evaluate_gates
from extcal_graph.graph.result import inlier_rmse
from extcal_graph.ground import GroundConfig
from extcal_graph.markers import box_marker_map
from extcal_graph.open3d_loader import open3d
from extcal_graph.pipeline import PipelineConfig, RunResult, calibrate, calibrate_with_ground
from extcal_graph.progress import Progress, expand_flags, stage, stream_totals
from extcal_graph.report.cloud import (
    CloudConfig,
    camera_points_world,
    cloud_consistency,
    fused_cloud,
    marker_map_in_world,
    show_preview,
    write_ply_atomic,
)
from extcal_graph.report.html import write_report
from extcal_graph.report.json_out import result_json, write_json_atomic
from extcal_graph.report.plots import camera_residuals
from extcal_graph.sim.rig import RigSpec, camera_looking_at, default_rig
from extcal_graph.sim.session import SimConfig, simulate_session

MAP = box_marker_map()
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


@pytest.fixture(scope="module")
def run_out(tmp_path_factory):
    """One calibrated default rig, with the JSON, the cloud and the report written as the CLI
    writes them."""
    rig = default_rig(MAP, n_cameras=4, seed=0)
    session = simulate_session(MAP, rig, SimConfig(n_frames=3, seed=0))
    run = calibrate(session.streams, MAP)
    out = tmp_path_factory.mktemp("run")
    pcd, cloud = fused_cloud(run.observations, run.calibration.cameras, MAP)
    cloud["ply"] = write_ply_atomic(pcd, out / "cloud.ply").name
    doc = result_json(run.calibration, run.gates, {"source": "sim"}, extra={"cloud": cloud})
    write_json_atomic(doc, out / "result.json")
    page = write_report(doc, run, MAP, out, GateConfig())
    return {"run": run, "rig": rig, "out": out, "page": page, "pcd": pcd, "truth": session.truth}


# ---------------------------------------------------------------------------------------------
# Page content against the JSON


class _Cells(HTMLParser):
    """Every element with data-field: (attributes, text inside it); and every <img>."""

    def __init__(self) -> None:
        super().__init__()
        self.cells: list[tuple[dict, str]] = []
        self.imgs: list[dict] = []
        self._open: list[tuple[str, dict, list[str]]] = []

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "img":
            self.imgs.append(a)
        elif "data-field" in a:
            self._open.append((tag, a, []))

    def handle_data(self, data):
        for _, _, buf in self._open:
            buf.append(data)

    def handle_endtag(self, tag):
        if self._open and self._open[-1][0] == tag:
            _, a, buf = self._open.pop()
            self.cells.append((a, "".join(buf).strip()))


def _cells(page: Path) -> list[tuple[dict, str]]:
    parser = _Cells()
    parser.feed(page.read_text())
    return parser.cells


def _resolve(cam: dict, field: str):
    v = cam
    for part in field.split("."):
        if v is None:
            return None
        if part == "max":
            v = max(v)
        elif part.isdigit():
            v = v[int(part)]
        else:
            v = v[part]
    return v


# shown as value * scale
SCALES = {
    "depth_rmse_m": 1e3,
    "depth_outlier_fraction": 100.0,
    "depth_verify.before.rmse_m": 1e3,
    "depth_verify.after.rmse_m": 1e3,
}
REQUIRED = (
    "counts.tags",
    "counts.corners_distinct",
    "reprojection_rmse_px",
    "depth_rmse_m",
    "sigma_rot_deg.max",
    "sigma_trans_mm.max",
    "sigma_rot_deg.0",
    "sigma_trans_mm.2",
    "gates.passed",
    "depth_scale",
)


def _check_page_against_json(page: Path, doc: dict) -> _Cells:
    parser = _Cells()
    parser.feed(page.read_text())
    cams = doc["cameras"]
    seen = set()
    for attrs, text in parser.cells:
        if "data-camera" not in attrs or attrs["data-field"] == "gates.failed":
            continue
        name, field = attrs["data-camera"], attrs["data-field"]
        expected = _resolve(cams[name], field)
        assert json.loads(attrs["data-value"]) == expected, (name, field)
        if isinstance(expected, bool):
            assert text == ("PASS" if expected else "FAIL"), (name, field, text)
        elif isinstance(expected, int):
            assert int(text) == expected, (name, field, text)
        elif expected is not None:
            shown = float(text)
            decimals = len(text.split(".")[1]) if "." in text else 0
            assert abs(shown - expected * SCALES.get(field, 1.0)) <= 0.51 * 10**-decimals, (
                name,
                field,
                text,
                expected,
            )
        seen.add((name, field))
    for name in cams:
        for field in REQUIRED:
            assert (name, field) in seen, f"{name} {field} not on the page"
    return parser


def test_page_numbers_match_the_json_file(run_out):
    doc = json.loads((run_out["out"] / "result.json").read_text())
    assert len(doc["cameras"]) == 4
    _check_page_against_json(run_out["page"], doc)
    pairs = doc["cloud"]["consistency"]["pairs"]
    assert pairs
    cells = {
        (a["data-pair"], a["data-field"]): (a["data-value"], t)
        for a, t in _cells(run_out["page"])
        if "data-pair" in a
    }
    for key, p in pairs.items():
        for field in ("median_nn_mm", "max_face_median_nn_mm", "p90_nn_mm"):
            value, shown = cells[(key, field)]
            assert json.loads(value) == p[field]
            assert float(shown) == pytest.approx(p[field], abs=0.0051)


def test_failed_gates_are_shown_with_their_reasons(run_out, tmp_path):
    run = copy.copy(run_out["run"])
    strict = GateConfig(max_reprojection_rmse_px=0.001, max_sigma_trans_mm=0.01)
    run.gates = {c.name: evaluate_gates(c, strict) for c in run.calibration.cameras}
    doc = result_json(run.calibration, run.gates, {"source": "sim"})
    page = write_report(doc, run, MAP, tmp_path, strict)
    parser = _check_page_against_json(page, doc)
    reasons = [(a["data-camera"], t) for a, t in parser.cells if a["data-field"] == "gates.failed"]
    expected = [(n, r) for n, c in doc["cameras"].items() for r in c["gates"]["failed"]]
    assert expected and sorted(reasons) == sorted(expected)
    assert "4 CAMERA(S) FAILED" in page.read_text()


def test_page_is_self_contained_and_figures_are_saved_beside_it(run_out):
    out, page = run_out["out"], run_out["page"]
    text = page.read_text()
    assert page.parent == out and (out / "result.json").is_file()
    assert not re.search(r'(src|href)="(https?:)?//', text), "the page must not need the network"
    assert "<script" not in text
    parser = _Cells()
    parser.feed(text)
    names = {Path(i["data-file"]).name for i in parser.imgs}
    assert {"rig.png", "residuals.png", "sigma.png"} <= names
    assert {f"overlay_cam{i}.png" for i in range(4)} <= names
    assert {f"depth_cam{i}.png" for i in range(4)} <= names
    for img in parser.imgs:
        prefix = "data:image/png;base64,"
        assert img["src"].startswith(prefix)
        png = base64.b64decode(img["src"][len(prefix) :])
        assert png == (out / img["data-file"]).read_bytes()
        assert cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR).shape[1] > 300
    assert not list(out.glob(".*.tmp")) and not list(out.glob("figures/.*"))


def test_report_residuals_agree_with_the_solver(run_out):
    """The figures recompute residuals from the JSON's poses: with no rejected corners in this
    simulation, their RMSE is the solver's own."""
    doc = json.loads((run_out["out"] / "result.json").read_text())
    run = run_out["run"]
    for obs in run.observations:
        cam = doc["cameras"][obs.name]
        res = camera_residuals(obs, np.asarray(cam["world_from_cam"]), cam["depth_scale"], MAP)
        assert len(res.corner_px) == cam["counts"]["corners"]
        rmse = float(np.sqrt(np.mean(np.sum(res.corner_px**2, axis=1))))
        assert rmse == pytest.approx(cam["reprojection_rmse_px"], rel=1e-6)
        assert len(res.depth_m) == cam["counts"]["depth_samples"]
        # the same samples as the solver's, with the same 4-robust-sigma inlier RMSE
        assert inlier_rmse(res.depth_m)[0] == pytest.approx(cam["depth_rmse_m"], rel=1e-6)


# ---------------------------------------------------------------------------------------------
# The page in a real browser


class _DevTools:
    """The Chrome DevTools protocol over a minimal RFC 6455 websocket client (stdlib only)."""

    def __init__(self, ws_url: str, timeout_s: float = 30.0) -> None:
        m = re.match(r"ws://([^:/]+):(\d+)(/.*)", ws_url)
        assert m, ws_url
        self.sock = socket.create_connection((m.group(1), int(m.group(2))), timeout=timeout_s)
        key = base64.b64encode(os.urandom(16)).decode()
        self.sock.sendall(
            (
                f"GET {m.group(3)} HTTP/1.1\r\nHost: {m.group(1)}:{m.group(2)}\r\n"
                "Upgrade: websocket\r\nConnection: Upgrade\r\n"
                f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n"
            ).encode()
        )
        head = b""
        while b"\r\n\r\n" not in head:
            head += self.sock.recv(1)
        assert head.startswith(b"HTTP/1.1 101"), head
        self.next_id = 0
        self.events: list[dict] = []

    def _recv_exact(self, n: int) -> bytes:
        buf = bytearray()
        while len(buf) < n:
            chunk = self.sock.recv(n - len(buf))
            if not chunk:
                raise ConnectionError("DevTools closed the connection")
            buf += chunk
        return bytes(buf)

    def _recv_message(self) -> dict:
        payload = b""
        while True:
            b0, b1 = self._recv_exact(2)
            n = b1 & 0x7F
            if n == 126:
                n = struct.unpack(">H", self._recv_exact(2))[0]
            elif n == 127:
                n = struct.unpack(">Q", self._recv_exact(8))[0]
            data = self._recv_exact(n)
            if b0 & 0x0F == 8:
                raise ConnectionError("DevTools closed the websocket")
            payload += data
            if b0 & 0x80:
                return json.loads(payload)

    def call(self, method: str, **params) -> dict:
        self.next_id += 1
        msg = json.dumps({"id": self.next_id, "method": method, "params": params}).encode()
        n = len(msg)
        head = bytes([0x81]) + (
            bytes([0x80 | n]) if n < 126 else bytes([0x80 | 126]) + struct.pack(">H", n)
        )
        mask = os.urandom(4)
        self.sock.sendall(head + mask + bytes(b ^ mask[i % 4] for i, b in enumerate(msg)))
        while True:
            reply = self._recv_message()
            if reply.get("id") == self.next_id:
                assert "error" not in reply, reply
                return reply["result"]
            self.events.append(reply)

    def wait_event(self, method: str, timeout_s: float = 30.0) -> dict:
        t0 = time.monotonic()
        for e in self.events:
            if e.get("method") == method:
                return e
        while time.monotonic() - t0 < timeout_s:
            e = self._recv_message()
            self.events.append(e)
            if e.get("method") == method:
                return e
        raise TimeoutError(method)

    def problems(self) -> list[str]:
        out = []
        for e in self.events:
            m, p = e.get("method"), e.get("params", {})
            if m == "Runtime.consoleAPICalled" and p.get("type") in ("error", "assert"):
                out.append("console: " + " ".join(str(a.get("value")) for a in p["args"]))
            elif m == "Runtime.exceptionThrown":
                out.append("exception: " + json.dumps(p["exceptionDetails"])[:300])
            elif m == "Log.entryAdded" and p["entry"]["level"] == "error":
                out.append(f"log ({p['entry']['source']}): {p['entry']['text']}")
        return out


@pytest.fixture(scope="module")
def browser(tmp_path_factory):
    if CHROMIUM is None:
        pytest.skip("chromium is not installed (apt-get install chromium; .ci/run installs it)")
    profile = tmp_path_factory.mktemp("chromium-profile")
    proc = subprocess.Popen(
        [
            CHROMIUM,
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-quic",
            "--no-first-run",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            f"--user-data-dir={profile}",
            "--remote-debugging-port=0",
            "--window-size=1300,1000",
            "about:blank",
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        port_file = profile / "DevToolsActivePort"
        t0 = time.monotonic()
        while not (port_file.is_file() and len(port_file.read_text().split()) >= 2):
            assert proc.poll() is None, "chromium exited at start-up"
            assert time.monotonic() - t0 < 30, "chromium did not open its DevTools port"
            time.sleep(0.05)
        port = int(port_file.read_text().split()[0])
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=10) as r:
            targets = json.load(r)
        page = next(t for t in targets if t["type"] == "page")
        yield _DevTools(page["webSocketDebuggerUrl"])
    finally:
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def _load(dt: _DevTools, path: Path) -> list[str]:
    dt.events.clear()
    for domain in ("Page", "Runtime", "Log"):
        dt.call(f"{domain}.enable")
    dt.call("Page.navigate", url=path.resolve().as_uri())
    dt.wait_event("Page.loadEventFired")
    dt.call("Runtime.evaluate", expression="1", awaitPromise=False)  # flush pending events
    return dt.problems()


def test_console_errors_are_caught(browser, tmp_path):
    """The browser check can fail: a page that logs an error and throws is reported."""
    bad = tmp_path / "bad.html"
    bad.write_text(
        '<html><body><script>console.error("boom"); nope();</script>'
        '<img src="missing.png"></body></html>'
    )
    problems = _load(browser, bad)
    assert any("boom" in p for p in problems)
    assert any("exception" in p for p in problems)
    assert any("missing.png" in p or "ERR_FILE_NOT_FOUND" in p for p in problems)


def test_report_loads_in_chromium_without_errors_and_shows_the_rig(browser, run_out, tmp_path):
    assert _load(browser, run_out["page"]) == []
    state = browser.call(
        "Runtime.evaluate",
        returnByValue=True,
        expression="""(() => {
        const img = document.querySelector('#rig-plot img');
        const r = img.getBoundingClientRect();
        return {complete: img.complete, w: img.naturalWidth, shown: r.width,
                x: r.x + window.scrollX, y: r.y + window.scrollY, h: r.height,
                broken: [...document.images].filter(i => !(i.complete && i.naturalWidth)).length,
                status: document.querySelector('#status').textContent};
    })()""",
    )["result"]["value"]
    assert state["complete"] and state["w"] > 800 and state["shown"] > 600, state
    assert state["broken"] == 0 and state["status"] == "ALL CAMERAS PASSED", state
    shot = browser.call(
        "Page.captureScreenshot",
        format="png",
        captureBeyondViewport=True,
        clip={
            "x": state["x"],
            "y": state["y"],
            "width": state["shown"],
            "height": state["h"],
            "scale": 1,
        },
    )
    png = base64.b64decode(shot["data"])
    (tmp_path / "rig_on_screen.png").write_bytes(png)
    img = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR).astype(int)
    # every camera's frustum is drawn in its colour (tab10: blue, orange, green, red)
    for rgb in ((31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40)):
        near = np.abs(img - np.array(rgb[::-1])).sum(axis=2) < 40
        assert near.sum() > 100, rgb
    assert not _load(browser, run_out["page"])  # and again, from the cache: still clean


# ---------------------------------------------------------------------------------------------
# Fused cloud


def test_fused_cloud_is_consistent_below_5_mm_on_the_object(run_out):
    info = json.loads((run_out["out"] / "result.json").read_text())["cloud"]
    pairs = info["consistency"]["pairs"]
    assert len(pairs) >= 5  # cameras spread around the box: most pairs share a face
    for key, p in pairs.items():
        assert p["n_points"] > 10_000, key
        assert 0.5 < p["median_nn_mm"] < 5.0, (key, p)
    assert info["consistency"]["max_median_nn_mm"] < 5.0
    assert info["consistency"]["max_face_median_nn_mm"] < 5.0  # every shared face, too
    assert set(info["points_per_camera"]) == {f"cam{i}" for i in range(4)}


def test_a_shifted_camera_breaks_the_consistency(run_out):
    """10 mm along the normal of a face two cameras share is visible on that face."""
    run = run_out["run"]
    cfg = CloudConfig()
    cams = {c.name: c for c in run.calibration.cameras}
    obs = {o.name: o for o in run.observations}
    pairs = json.loads((run_out["out"] / "result.json").read_text())["cloud"]["consistency"]
    key, pair = next((k, p) for k, p in pairs["pairs"].items() if set(p["faces"]) - {"top"})
    a, b = pair["cameras"]
    face = next(f for f in pair["faces"] if f != "top")
    shift = np.eye(4)
    shift[:3, 3] = 0.010 * MAP.face_named(face).normal
    pts, centres = {}, {}
    for n, T in ((a, shift @ cams[a].world_from_cam), (b, cams[b].world_from_cam)):
        pts[n] = camera_points_world(obs[n], T, cams[n].depth_scale, cfg)
        centres[n] = T[:3, 3]
    moved = cloud_consistency(pts, centres, MAP, cfg)["pairs"][key]
    assert pair["faces"][face]["median_nn_mm"] < 5.0
    assert moved["faces"][face]["median_nn_mm"] > 6.0, moved


def test_ply_holds_every_camera_in_its_colour(run_out):
    o3d = open3d()
    back = o3d.io.read_point_cloud(str(run_out["out"] / "cloud.ply"))
    pcd = run_out["pcd"]
    assert len(back.points) == len(pcd) > 100_000
    np.testing.assert_allclose(np.asarray(back.points), pcd.points_world_m, atol=1e-5)
    rgb = np.rint(np.asarray(back.colors) * 255).astype(np.int64)
    assert len(np.unique(rgb[:, 0] * 65536 + rgb[:, 1] * 256 + rgb[:, 2])) == 4
    # the box top (z = +0.3 m) is where every camera's points meet
    z = np.asarray(back.points)[:, 2]
    assert np.sum(np.abs(z - 0.3) < 0.01) > 10_000


def test_preview_never_opens_a_window_unless_asked_and_possible(run_out, monkeypatch):
    assert show_preview(run_out["pcd"], enabled=False) is False
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    assert show_preview(run_out["pcd"], enabled=True) is False


# ---------------------------------------------------------------------------------------------
# Progress


class _Stream:
    def __init__(self, name: str, n: int) -> None:
        self.name, self.n = name, n

    def __len__(self) -> int:
        return self.n


def test_progress_logs_plain_lines_when_not_a_tty(caplog):
    totals = stream_totals([_Stream("a", 30), _Stream("b", 70)], max_frames=50)
    assert totals == {"a": 30, "b": 50}
    caplog.set_level(logging.INFO, logger="extcal_graph.progress")
    with Progress("reading", totals, tty=False, stream=io.StringIO(), log_every_s=1e9) as p:
        assert not p.is_tty
        for name, n in (("a", 30), ("b", 50)):
            for _ in range(n):
                p(name, 1)
    lines = [r.getMessage() for r in caplog.records]
    # one line per 10 % of 80 frames, then the final one
    assert len(lines) == 11, lines
    assert lines[0].startswith("reading: 8/80 frames (10 %, a 8/30)")
    assert "left" in lines[0]
    assert re.match(r"reading: 80 frames in \d+ s", lines[-1])


def test_progress_draws_a_bar_on_a_tty(caplog):
    buf = io.StringIO()
    with Progress("detecting", {"cam0": 5}, tty=True, stream=buf, refresh_s=0) as p:
        for _ in range(5):
            p("cam0", 1)
    assert "detecting" in buf.getvalue() and "5/5" in buf.getvalue()


def test_stage_logs_start_heartbeat_and_end(caplog):
    caplog.set_level(logging.INFO, logger="extcal_graph.progress")
    with stage("solving", heartbeat_s=0.05):
        time.sleep(0.2)
    lines = [r.getMessage() for r in caplog.records]
    assert lines[0] == "solving ..."
    assert any("still running" in x for x in lines[1:-1])
    assert lines[-1].startswith("solving: done in")


def test_convenience_flags_become_overrides():
    assert expand_flags(["--debug", "source=sim", "--no-preview"]) == [
        "debug=true",
        "source=sim",
        "output.preview=false",
    ]


def test_report_of_a_degenerate_run_without_depth(tmp_path):
    """A camera that sees no tag (no pose), one that sees a single face, no depth at all: the
    page still renders, shows "-" for what does not exist and matches the JSON."""
    intr = zed2i_1080p().scaled(0.5)
    rig = default_rig(MAP, n_cameras=2, seed=1, intrinsics=intr)
    away = camera_looking_at("away", np.array([3.0, 0, 1.0]), np.array([6.0, 0, 1.0]), intr)
    one = camera_looking_at("oneface", np.array([0, -2.5, 0.0]), np.zeros(3), intr)
    rig = RigSpec([*rig.cameras, away, one], rig.floor_normal_world, rig.floor_offset_m)
    session = simulate_session(MAP, rig, SimConfig(n_frames=2, seed=0, with_depth=False))
    run = calibrate(session.streams, MAP)
    pcd, cloud = fused_cloud(run.observations, run.calibration.cameras, MAP)
    assert len(pcd) == 0 and cloud["consistency"]["pairs"] == {}
    assert cloud["skipped"]["away"] == "not solved"
    doc = json.loads(
        json.dumps(result_json(run.calibration, run.gates, {}, extra={"cloud": cloud}))
    )
    page = write_report(doc, run, MAP, tmp_path, GateConfig())
    _check_page_against_json(page, doc)
    text = page.read_text()
    assert doc["cameras"]["away"]["world_from_cam"] is None
    assert "not drawn (no pose): away" in text
    assert 'data-camera="away" data-field="reprojection_rmse_px" data-value="null">-<' in text
    assert "no depth samples" not in text  # that text is inside the PNG, not the page
    assert "No depth map for this camera." in text
    assert "gates not run (neither passed nor failed)" in text  # the depth gates


def test_ground_aligned_world(run_out, tmp_path):
    """ground.auto_align: the object, the floor and the cloud are drawn and checked in the
    floor frame (the map moved by world.world_from_map), with the same residuals and figures."""
    run = run_out["run"]
    cfg = PipelineConfig(ground=GroundConfig(auto_align=True))
    result, gates, world, extra = calibrate_with_ground(run.observations, MAP, cfg)
    assert world["frame"] == "ground" and world["up"] == "+Y"
    world_map = marker_map_in_world(world, MAP)
    assert np.min(np.concatenate([f.corners_m[:, :, 1] for f in world_map.faces])) == (
        pytest.approx(0.0, abs=1e-9)
    )  # the box stands on height 0
    pcd, cloud = fused_cloud(run.observations, result.cameras, world_map)
    assert 0.5 < cloud["consistency"]["max_median_nn_mm"] < 5.0
    doc = result_json(result, gates, {}, world=world, extra={**extra, "cloud": cloud})
    doc = json.loads(json.dumps(doc))
    for obs in run.observations:
        cam = doc["cameras"][obs.name]
        res = camera_residuals(
            obs, np.asarray(cam["world_from_cam"]), cam["depth_scale"], world_map
        )
        rmse = float(np.sqrt(np.mean(np.sum(res.corner_px**2, axis=1))))
        assert rmse == pytest.approx(cam["reprojection_rmse_px"], rel=1e-6)
    page = write_report(
        doc,
        RunResult(result, gates, run.observations, {}),
        MAP,
        tmp_path,
        GateConfig(),
    )
    _check_page_against_json(page, doc)
    assert "the floor (ground-aligned world, up +Y)" in page.read_text()
    assert len(list((tmp_path / "figures").glob("depth_*.png"))) == 4
