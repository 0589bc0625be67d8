"""SIGINT / SIGTERM: the run stops with exit 130, says what it finished, and leaves no result or
temporary file (extcal_graph/interrupt.py, the atomic writers)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from extcal_graph.camera import zed2i_1080p
from extcal_graph.errors import ExitCode
from extcal_graph.interrupt import Interrupted, StageLog, signals_as_interrupt, signals_deferred
from extcal_graph.markers import box_marker_map
from extcal_graph.report.json_out import write_json_atomic
from extcal_graph.sim import SimConfig, default_rig, simulate_session
from extcal_graph.sources.folder import write_session

REPO = Path(__file__).resolve().parents[1]
FRAMES_CAM1 = 400  # a long second camera: the signal lands while it is being read


def _send_self(signum: int) -> None:
    os.kill(os.getpid(), signum)
    for _ in range(40):  # the handler runs between bytecodes of the main thread
        time.sleep(0.005)


# ----------------------------------------------------------------------------- in process


def test_sigterm_becomes_interrupted_and_the_handlers_are_restored():
    before = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    for signum, name in ((signal.SIGTERM, "SIGTERM"), (signal.SIGINT, "SIGINT")):
        with pytest.raises(Interrupted) as info, signals_as_interrupt():
            _send_self(signum)
        assert isinstance(info.value, KeyboardInterrupt)
        assert info.value.signal_name == name and info.value.signum == signum
    assert {s: signal.getsignal(s) for s in before} == before


def test_a_deferred_signal_arrives_after_the_block_completes():
    finished = []
    with pytest.raises(Interrupted) as info, signals_as_interrupt():
        with signals_deferred():
            _send_self(signal.SIGTERM)
            finished.append("write")
        finished.append("after")  # never reached: the held signal is delivered first
    assert finished == ["write"] and info.value.signal_name == "SIGTERM"
    # nothing held: the block runs and nothing is raised
    with signals_as_interrupt(), signals_deferred():
        finished.append("quiet")
    assert finished[-1] == "quiet"


def test_signals_are_left_alone_outside_the_main_thread():
    seen = []

    def worker() -> None:
        with signals_as_interrupt(), signals_deferred():
            seen.append(signal.getsignal(signal.SIGTERM))

    before = signal.getsignal(signal.SIGTERM)
    t = threading.Thread(target=worker)
    t.start()
    t.join()
    assert seen == [before]


def test_stage_log_says_what_finished():
    log = StageLog()
    assert "finished: nothing" in log.interrupted_message()
    log.begin("loading the marker map", "marker map loaded")
    log.begin("reading the recording", "recording read")
    msg = log.interrupted_message(Interrupted(signal.SIGINT))
    assert msg.splitlines()[0] == "interrupted by SIGINT while reading the recording"
    assert "finished: marker map loaded\n" in msg and "no output was written" in msg
    log.begin("writing the result", "result written")
    log.wrote("/tmp/x/result.json")
    msg = log.interrupted_message(Interrupted(signal.SIGTERM))
    assert msg.splitlines()[0] == "interrupted by SIGTERM"
    assert "finished: marker map loaded; recording read; result written" in msg
    assert "complete outputs: /tmp/x/result.json" in msg


class _InterruptingDict(dict):
    """A JSON document whose serialisation is interrupted half-way (as a signal would)."""

    def items(self):
        for n, kv in enumerate(super().items()):
            if n == 3:
                raise Interrupted(signal.SIGTERM)
            yield kv


def test_an_interrupted_json_write_leaves_neither_the_file_nor_a_temporary(tmp_path):
    doc = _InterruptingDict({f"k{i}": list(range(1000)) for i in range(10)})
    target = tmp_path / "out" / "result.json"
    with pytest.raises(Interrupted):
        write_json_atomic(doc, target)
    assert list(target.parent.iterdir()) == []
    # an existing result is kept whole, not truncated
    write_json_atomic({"old": 1}, target)
    with pytest.raises(Interrupted):
        write_json_atomic(doc, target)
    assert target.read_text() == '{\n  "old": 1\n}\n'
    assert [p.name for p in target.parent.iterdir()] == ["result.json"]


# ----------------------------------------------------------------------------- the command


@pytest.fixture(scope="module")
def long_session(tmp_path_factory) -> Path:
    """cam0: 3 frames; cam1: the same 3 images repeated as FRAMES_CAM1 frames (hard links)."""
    root = tmp_path_factory.mktemp("interrupt") / "session"
    mm = box_marker_map()
    rig = default_rig(mm, 2, seed=1, intrinsics=zed2i_1080p().scaled(0.5))
    write_session(root, simulate_session(mm, rig, SimConfig(n_frames=3, seed=1)).streams)
    cam1 = root / "cam1"
    rows = (cam1 / "frames.csv").read_text().splitlines()[1:]
    t0 = int(rows[0].split(",")[1])
    for k in range(3, FRAMES_CAM1):
        for sub, ext in (("image", "png"), ("depth", "npy"), ("confidence", "npy")):
            src = cam1 / sub / f"{k % 3:06d}.{ext}"
            os.link(src, cam1 / sub / f"{k:06d}.{ext}")
    csv = "index,timestamp_ns\n" + "".join(
        f"{k},{t0 + k * 33_333_333}\n" for k in range(FRAMES_CAM1)
    )
    (cam1 / "frames.csv").write_text(csv)
    return root


def _signal_when(cmd: list[str], cwd: Path, signum: int, logs_to_stderr: bool = False):
    """Start `cmd`, wait for it to log that cam0 was read, send `signum`; (exit code, stderr,
    the log stream's lines)."""
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(cmd, cwd=cwd, env=env, text=True, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE)  # fmt: skip
    watchdog = threading.Timer(240, proc.kill)
    watchdog.start()
    lines = []
    try:
        for line in proc.stderr if logs_to_stderr else proc.stdout:
            lines.append(line)
            if "cam0: 3 frames read" in line:
                proc.send_signal(signum)
                break
        rest_out, err = proc.communicate(timeout=120)
    finally:
        watchdog.cancel()
        if proc.poll() is None:
            proc.kill()
    if logs_to_stderr:
        return proc.returncode, "".join(lines) + err, lines
    return proc.returncode, err, [*lines, *rest_out.splitlines()]


def _interrupt_cli(session: Path, tmp_path: Path, signum: int) -> tuple[int, str, list[str]]:
    """Start the command, wait for it to log that cam0 was read, send `signum`."""
    out = tmp_path / "out" / "result.json"
    cmd = [sys.executable, "-m", "extcal_graph.cli", "source=folder", f"source.path={session}",
           f"hydra.run.dir={tmp_path / 'hydra'}", f"output.json={out}"]  # fmt: skip
    return _signal_when(cmd, tmp_path, signum)


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_the_command_stops_cleanly_mid_run(long_session, tmp_path, signum):
    code, err, out_lines = _interrupt_cli(long_session, tmp_path, signum)
    assert any("cam0: 3 frames read" in line for line in out_lines), out_lines
    assert code == ExitCode.INTERRUPTED, err[-3000:]
    assert "Traceback" not in err
    name = signal.Signals(signum).name
    lines = err.strip().splitlines()
    assert lines[0] == f"interrupted by {name} while reading, detecting and solving (2 cameras)"
    assert lines[1] == "  finished: marker map loaded; recording opened"
    assert "no output was written" in lines[2]
    assert not any("cam1:" in line and "frames read" in line for line in out_lines)
    # no result, no temporary file anywhere under the run's folders
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())
    written = [p for p in tmp_path.rglob("*") if p.is_file()]  # .hydra/*.yaml and cli.log only
    assert not [
        p
        for p in written
        if p.name.startswith(".") or p.suffix in (".tmp", ".json", ".ply", ".html")
    ]


def test_the_legacy_command_stops_cleanly_on_sigterm(long_session, tmp_path):
    """calibrate-extrinsics shares the command's guarded run: SIGTERM like Ctrl-C, what it
    finished, exit 130, no output."""
    out = tmp_path / "extrinsics.json"
    cmd = [sys.executable, "-m", "extcal_graph.legacy_cli", "--source", "folder",
           "--svo", str(long_session), "--markers", str(tmp_path / "box.parquet"),
           "--output", str(out)]  # fmt: skip
    from extcal_graph.markers import save_marker_map

    save_marker_map(box_marker_map(), tmp_path / "box.parquet")
    code, err, _ = _signal_when(cmd, tmp_path, signal.SIGTERM, logs_to_stderr=True)
    assert code == ExitCode.INTERRUPTED, err[-3000:]
    assert "interrupted by SIGTERM" in err and "Traceback" not in err
    assert "finished: marker map loaded; recording opened" in err
    assert not out.exists()


# A SIGINT that arrives just as cloud.ply is written (issue 17 item 11): the run in a child
# process whose write_ply_atomic sends the signal to itself, then calls the real writer.
_CLOUD_SIGINT = """
import os, signal, sys
import extcal_graph.report.cloud as cloud
real_write = cloud.write_ply_atomic
def write_as_interrupted(pcd, path):
    os.kill(os.getpid(), signal.SIGINT)  # Ctrl-C lands as the write starts
    return real_write(pcd, path)
cloud.write_ply_atomic = write_as_interrupted
from extcal_graph.cli import main
sys.argv = ["extcal_graph", *sys.argv[1:]]
main()
"""


@pytest.fixture(scope="module")
def short_session(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("interrupt_cloud") / "session"
    mm = box_marker_map()
    rig = default_rig(mm, 2, seed=2, intrinsics=zed2i_1080p().scaled(0.5))
    write_session(root, simulate_session(mm, rig, SimConfig(n_frames=2, seed=2)).streams)
    return root


def test_sigint_as_the_cloud_is_written_leaves_it_whole_and_listed(short_session, tmp_path):
    out = tmp_path / "out" / "result.json"
    cmd = [sys.executable, "-c", _CLOUD_SIGINT, "source=folder", f"source.path={short_session}",
           f"hydra.run.dir={tmp_path / 'hydra'}", f"output.json={out}",
           "output.html=false"]  # fmt: skip
    proc = subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, timeout=240)
    assert proc.returncode == ExitCode.INTERRUPTED, proc.stderr[-3000:]
    assert "Traceback" not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    ply = out.with_name("cloud.ply")
    # the signal was held while the cloud was written and delivered after it was listed
    assert lines[0] == "interrupted by SIGINT", lines  # between stages: the cloud was finished
    assert lines[1].endswith("; point cloud written"), lines
    assert lines[2] == f"  complete outputs: {ply}"
    assert "no output was written" not in proc.stderr
    # the cloud is whole (its header's vertex count matches its size), no result, no temporary
    data = ply.read_bytes()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    n = int(data[:end].decode().split("element vertex ")[1].split()[0])
    assert n > 1000 and len(data) == end + 15 * n
    assert not out.exists()
    assert sorted(p.name for p in out.parent.iterdir()) == ["cloud.ply"]
