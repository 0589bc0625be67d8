#!/usr/bin/env python3
"""Speed and scaling (docs/benchmarks.md, section 6).

1. Read + detect: a rendered session (default rig, 4 cameras) is written in the open folder
   format and read back with sources.folder.open_session: frames/s for reading alone, for
   reading + detection + depth sampling (pipeline.observe), and for detection on frames
   already in memory.
2. End to end through the CLI (`extcal-graph`, one subprocess per row: wall, CPU = user + sys
   of that process and its workers, peak RSS from wait4 (the largest single process), the
   stages' split from the log's timestamps): the default run (built-in rig), a .svo2 rig, a
   folder session and a ROS 2 bag (mcap), each from the simulator (inputs written untimed
   first). Rows: --e2e default svo2:4x150 folder:4x150 ...
3. Graph: build, solve and marginals (graph.calibrate.calibrate_observations) against the
   number of frames (4 cameras) and of cameras (100 frames), on the fast simulator
   (sim.observations: no rendering, the corner/depth error model only). Each configuration
   runs in its own process, one after the other (a plain loop, not a parallel Hydra multirun:
   parallel jobs would share the 2 cores and each process's peak RSS is its own high-water
   mark); best of `--repeats` by total time, CPU time beside wall time.

    uv run python scripts/bench/speed.py --out outputs/bench
    uv run python scripts/bench/speed.py --out outputs/bench --only-e2e --e2e default svo2:4x150
    uv run python scripts/bench/speed.py --only-e2e --e2e default --set collect.workers=2
    uv run python scripts/bench/speed.py --only-e2e --e2e --moving 4x400

4. Moving target (--moving [CAMxFRAMES]): graph.moving.calibrate_moving on a simulated
   hand-held board, half the frames then all of them, each in its own process; the whole /
   half ratio (2 = linear; the goal <= 2.5).
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse  # noqa: E402
import json  # noqa: E402
import re  # noqa: E402
import resource  # noqa: E402
import shutil  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

FRAMES = [10, 30, 100, 300, 1000]
E2E = ["default", "svo2:4x150", "folder:4x150", "folder:4x300", "rosbag2:4x300"]
# The goals (issue 18) for each end-to-end kind: wall s, peak RSS MB, frames/s.
# Wall and RSS goals hold for the size only (svo2: 4 x 150); frames/s at any size.
E2E_GOALS = {
    "default": ((4, 10), {"wall_s": 5.0, "peak_rss_mb": 700.0}),
    "svo2": ((4, 150), {"wall_s": 30.0, "peak_rss_mb": 1000.0}),
    "folder": (None, {"read_detect_fps": 60.0}),
    "rosbag2": (None, {"read_detect_fps": 60.0}),
}
CAMERAS = [2, 4, 8, 16]
MOVING = "4x1546"  # the moving-target size (4 cameras x 1,546 frames)


def _rss_mb() -> float:
    """Peak resident memory of this process so far (VmHWM; ru_maxrss would carry the parent's
    high-water mark across fork + exec)."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return float(line.split()[1]) / 1024.0
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _atomic_json(path: Path, doc: dict) -> None:
    from extcal_graph.atomic import write_text_atomic

    write_text_atomic(path, json.dumps(doc, indent=1), mode=0o644)


def one_graph(cameras: int, frames: int, repeats: int, seed: int) -> dict:
    """Time calibrate_observations on fast-simulator observations (run in a fresh process)."""
    import numpy as np

    from extcal_graph.graph.calibrate import CalibrationConfig, calibrate_observations
    from extcal_graph.markers import box_marker_map
    from extcal_graph.sim.observations import ObservationNoise, simulate_observations
    from extcal_graph.sim.rig import default_rig

    rss_import = _rss_mb()
    mm = box_marker_map()
    rig = default_rig(mm, cameras, seed)
    obs = simulate_observations(mm, rig, frames, ObservationNoise(), seed)
    rss_data = _rss_mb()
    runs = []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        res = calibrate_observations(obs, mm, CalibrationConfig())
        runs.append(
            {
                "total_s": time.perf_counter() - t0,
                "cpu_s": time.process_time() - c0,
                **res.timings_s,
            }
        )
    best = min(runs, key=lambda r: r["total_s"])
    err = [
        np.linalg.norm(c.world_from_cam[:3, 3] - rig.camera(c.name).world_from_cam[:3, 3]) * 1e3
        for c in res.cameras
        if c.world_from_cam is not None
    ]
    return {
        "cameras": cameras,
        "frames": frames,
        "graph": res.graph_size,
        "corner_measurements": int(sum(c.n_corners for c in res.cameras)),
        "lm_iterations": res.solve.iterations if res.solve else 0,
        "best_of": repeats,
        "best": best,
        "rss_after_import_mb": rss_import,
        "rss_with_observations_mb": rss_data,
        "peak_rss_mb": _rss_mb(),
        "max_trans_err_mm": float(max(err)) if err else None,
        "loadavg": os.getloadavg(),
    }


def _children_cpu_s() -> float:
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


def read_detect(out: Path, frames: int, seed: int) -> dict:
    """frames/s of reading a folder session, of read + detect (in process, and with the cameras
    in 2 worker processes), and of detect in memory; per core = frames / CPU s."""
    import numpy as np

    from extcal_graph.collect import CollectConfig
    from extcal_graph.markers import box_marker_map
    from extcal_graph.pipeline import PipelineConfig, observe
    from extcal_graph.sim import SimConfig, default_rig, simulate_session
    from extcal_graph.sim.export import write_sim_session
    from extcal_graph.sources.folder import open_session

    mm = box_marker_map()
    rig = default_rig(mm, 4, seed)
    folder = Path(tempfile.mkdtemp(prefix="speed_session_", dir=out))
    try:
        sess = simulate_session(mm, rig, SimConfig(n_frames=frames, seed=seed, lazy=True))
        write_sim_session(folder, sess, overwrite=True)
        n = frames * len(rig.cameras)
        size_mb = sum(p.stat().st_size for p in folder.rglob("*") if p.is_file()) / 1e6
        for s in open_session(folder):  # untimed: every pass below reads from a warm cache
            for _ in s.frames():
                pass
        t0, c0 = time.perf_counter(), time.process_time()
        for s in open_session(folder):
            for _ in s.frames():
                pass
        t_read, c_read = time.perf_counter() - t0, time.process_time() - c0
        t0, c0 = time.perf_counter(), time.process_time()
        obs = observe(open_session(folder), PipelineConfig())
        t_rd, c_rd = time.perf_counter() - t0, time.process_time() - c0
        # the same with the cameras in 2 worker processes (collect.workers=2); CPU counts them
        two = PipelineConfig(collect=CollectConfig(workers=2))
        t0, c0, k0 = time.perf_counter(), time.process_time(), _children_cpu_s()
        obs2 = observe(open_session(folder), two)
        t_rd2 = time.perf_counter() - t0
        c_rd2 = time.process_time() - c0 + _children_cpu_s() - k0
        same = all(
            np.array_equal(f.corners_px, g.corners_px)
            for a, b in zip(obs, obs2, strict=True)
            for f, g in zip(a.frames, b.frames, strict=True)
        )
        mem = simulate_session(mm, rig, SimConfig(n_frames=frames, seed=seed)).streams
        t0, c0 = time.perf_counter(), time.process_time()
        observe(mem, PipelineConfig())
        t_det, c_det = time.perf_counter() - t0, time.process_time() - c0
    finally:
        shutil.rmtree(folder, ignore_errors=True)
    return {
        "cameras": len(rig.cameras),
        "frames_per_camera": frames,
        "frames_total": n,
        "session_mb": size_mb,
        "detections": int(sum(o.n_detections for o in obs)),
        "read": {"wall_s": t_read, "cpu_s": c_read, "fps": n / t_read},
        "read_detect": {"wall_s": t_rd, "cpu_s": c_rd, "fps": n / t_rd, "fps_per_core": n / c_rd},
        "read_detect_2_workers": {
            "wall_s": t_rd2,
            "cpu_s": c_rd2,
            "fps": n / t_rd2,
            "fps_per_core": n / c_rd2,
            "corners_identical": same,
        },
        "detect_in_memory": {
            "wall_s": t_det,
            "cpu_s": c_det,
            "fps": n / t_det,
            "fps_per_core": n / c_det,
        },
        "loadavg": os.getloadavg(),
    }


def write_input(kind: str, cameras: int, frames: int, folder: Path, seed: int) -> Path:
    """A simulated recording of `kind` (default rig, 1920x1080) under folder; its path."""
    import cv2

    from extcal_graph.markers import box_marker_map
    from extcal_graph.sim import SimConfig, default_rig, simulate_session

    mm = box_marker_map()
    rig = default_rig(mm, cameras, seed)
    config = SimConfig(n_frames=frames, seed=seed, lazy=True)
    if kind == "svo2":
        from extcal_graph.sim.session import render_stereo_frames
        from extcal_graph.sim.svo2_writer import ideal_stereo_calib, write_svo2, write_zed_conf

        out = folder / "svo2"
        out.mkdir()
        pairs = render_stereo_frames(mm, rig, config, baseline_m=0.12)
        for cam in rig.cameras:  # the pairs come camera by camera

            def bgr(cam=cam):
                for _ in range(frames):
                    p = next(pairs)
                    assert p.camera_name == cam.name
                    yield (p.timestamp_ns, cv2.cvtColor(p.left, cv2.COLOR_GRAY2BGR),
                           cv2.cvtColor(p.right, cv2.COLOR_GRAY2BGR))  # fmt: skip

            write_svo2(out / f"SN{cam.serial}.svo2", cam.serial, bgr())
            i = cam.intrinsics
            write_zed_conf(
                out, ideal_stereo_calib(i.fx, i.fy, i.cx, i.cy, i.width, i.height, 0.12, cam.serial)
            )
        return out
    sess = simulate_session(mm, rig, config)
    if kind == "folder":
        from extcal_graph.sim.export import write_sim_session

        return write_sim_session(folder / "session", sess)
    if kind == "rosbag2":
        from extcal_graph.sim.rosbag2_writer import BagCamera, write_zed_bag

        cams = [BagCamera(f"/{s.name}/zed_node/", s.intrinsics, s.frames()) for s in sess.streams]
        return write_zed_bag(folder / "rig", cams, storage="mcap")
    raise ValueError(f"unknown end-to-end kind {kind!r}")


_LOG_LINE = re.compile(r"^\[[\d-]+ (\d+):(\d+):(\d+),(\d+)\]\[[^\]]+\]\[INFO\] - (.*)$")


def _stage_split(log_text: str) -> dict[str, float]:
    """Seconds between "<stage> ..." and "<stage>: done in ..." log lines, by stage."""
    begun: dict[str, float] = {}
    out: dict[str, float] = {}
    for line in log_text.splitlines():
        m = _LOG_LINE.match(line)
        if not m:
            continue
        h, mi, sec, ms, msg = m.groups()
        t = int(h) * 3600 + int(mi) * 60 + int(sec) + int(ms) / 1000.0
        if msg.endswith(" ..."):
            begun[msg[:-4]] = t
        elif ": done in " in msg or " frames in " in msg:
            name = msg.split(":")[0]
            if name in begun:
                out[name] = round(t - begun.pop(name), 3)
    return out


def _accuracy(result: dict, cameras: int, seed: int) -> dict:
    """Largest translation / rotation error against the simulated rig, largest sigma_trans."""
    import numpy as np

    from extcal_graph.geometry import pose_error
    from extcal_graph.markers import box_marker_map
    from extcal_graph.sim import default_rig

    rig = default_rig(box_marker_map(), cameras, seed)
    by_key = {c.name: c for c in rig.cameras} | {str(c.serial): c for c in rig.cameras}
    errs = []
    for name, cam in result.get("cameras", {}).items():
        truth = by_key.get(name) or by_key.get(str(cam.get("serial")))
        if truth is None or cam.get("world_from_cam") is None:
            continue
        rot, trans = pose_error(np.asarray(cam["world_from_cam"]), truth.world_from_cam)
        errs.append((trans * 1e3, rot, max(cam.get("sigma_trans_mm") or [float("nan")])))
    if not errs:
        return {}
    return {
        "cameras_solved": len(errs),
        "max_trans_err_mm": max(e[0] for e in errs),
        "max_rot_err_deg": max(e[1] for e in errs),
        "max_sigma_trans_mm": max(e[2] for e in errs),
    }


def end_to_end(spec: str, out: Path, seed: int, overrides: tuple[str, ...] = ()) -> dict:
    """One CLI run: wall, CPU, peak RSS, the stages' split and the read + detect rate.
    overrides: extra CLI overrides for the row (e.g. collect.workers=2). CPU includes the
    run's worker processes; peak RSS is the largest single process (wait4's ru_maxrss)."""
    kind, _, size = spec.partition(":")
    cameras, frames = (int(v) for v in size.split("x")) if size else (4, 10)
    tmp = Path(tempfile.mkdtemp(prefix=f"speed_{kind}_", dir=out))
    try:
        t0 = time.perf_counter()
        args = []
        if kind != "default":
            path = write_input(kind, cameras, frames, tmp, seed)
            args = [f"source={kind}", f"source.path={path}"]
        t_write = time.perf_counter() - t0
        exe = Path(sys.executable).with_name("extcal-graph")
        args += list(overrides)
        cmd = [str(exe), *args, f"hydra.run.dir={tmp / 'run'}"]
        load = os.getloadavg()
        t0 = time.perf_counter()
        with open(tmp / "log.txt", "w") as fh:
            proc = subprocess.Popen(cmd, stdout=fh, stderr=subprocess.STDOUT, cwd=tmp)
            _, status, ru = os.wait4(proc.pid, 0)
        wall = time.perf_counter() - t0
        text = (tmp / "log.txt").read_text()
        code = os.waitstatus_to_exitcode(status)
        timings, accuracy = {}, {}
        if (tmp / "run" / "result.json").exists():
            result = json.loads((tmp / "run" / "result.json").read_text())
            timings = result.get("timings_s", {})
            accuracy = _accuracy(result, cameras, seed)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    n = cameras * frames
    rd = timings.get("read_detect")
    row = {
        "row": spec,
        "kind": kind,
        "cameras": cameras,
        "frames_per_camera": frames,
        "command": " ".join(["extcal-graph", *args]).replace(str(tmp), "<tmp>"),
        "exit_code": code,
        "input_write_s": t_write,
        "wall_s": wall,
        "cpu_s": ru.ru_utime + ru.ru_stime,
        "peak_rss_mb": ru.ru_maxrss / 1024.0,
        "stages_s": _stage_split(text),
        "timings_s": timings,
        "read_detect_fps": n / rd if rd else None,
        "accuracy": accuracy,
        "loadavg_start": load,
    }
    if code not in (0, 3):
        row["log_tail"] = text[-2000:]
    size_goal, goals = E2E_GOALS.get(kind, (None, {}))
    if size_goal is not None and size_goal != (cameras, frames):
        goals = {}  # measured at another size: no verdict
    row["goals"] = goals
    row["goals_met"] = {
        k: (row[k] is not None and (row[k] >= g if k.endswith("fps") else row[k] <= g))
        for k, g in goals.items()
    }
    return row


def moving_scaling(cameras: int, frames: int, seed: int) -> dict:
    """The moving-target solve (graph.moving.calibrate_moving) on a simulated hand-held board
    seen by a ring of cameras: the first half of the frames, then all of them (each in its own
    process: wall, CPU, peak RSS); the whole / half time ratio is 2 for a linear solve."""
    rows = {}
    for part, n in (("half", frames // 2), ("whole", frames)):
        cmd = [sys.executable, __file__, "--one-moving", str(cameras), str(n), "--seed", str(seed)]
        out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
        rows[part] = json.loads(out.strip().splitlines()[-1])
    ratio = rows["whole"]["wall_s"] / max(rows["half"]["wall_s"], 1e-9)
    cpu_ratio = rows["whole"]["cpu_s"] / max(rows["half"]["cpu_s"], 1e-9)
    return {
        "row": f"moving:{cameras}x{frames}",
        **rows,
        "whole_over_half_wall": ratio,
        "whole_over_half_cpu": cpu_ratio,
        "goals": {"wall_s": 30.0, "whole_over_half": 2.5},
        "goals_met": {
            "wall_s": rows["whole"]["wall_s"] <= 30.0,
            "whole_over_half": cpu_ratio <= 2.5,
        },
    }


def one_moving(cameras: int, frames: int, seed: int) -> dict:
    """One moving-target solve in this process (see moving_scaling)."""
    from extcal_graph.graph.moving import MovingConfig, calibrate_moving
    from extcal_graph.sim.moving import grid_board_map, ring_rig, simulate_moving_target

    board = grid_board_map()
    obs, _ = simulate_moving_target(board, ring_rig(cameras, seed), frames, seed)
    before = _rss_mb()
    c0, t0 = time.process_time(), time.perf_counter()
    res, rep = calibrate_moving(obs, board, MovingConfig())
    return {
        "cameras": cameras,
        "frames": frames,
        "views": rep.views,
        "wall_s": time.perf_counter() - t0,
        "cpu_s": time.process_time() - c0,
        "timings_s": dict(res.timings_s),
        "peak_rss_mb": _rss_mb(),
        "peak_minus_before_mb": _rss_mb() - before,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--out", type=Path, default=Path("outputs/bench"))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--detect-frames", type=int, default=20, help="frames per camera to read")
    ap.add_argument("--frames", type=int, nargs="+", default=FRAMES)
    ap.add_argument("--cameras", type=int, nargs="+", default=CAMERAS)
    ap.add_argument("--repeats", type=int, default=3, help="(1 above 300 frames)")
    ap.add_argument(
        "--one-graph", nargs=2, type=int, metavar=("CAMERAS", "FRAMES"), help=argparse.SUPPRESS
    )
    ap.add_argument(
        "--one-moving", nargs=2, type=int, metavar=("CAMERAS", "FRAMES"), help=argparse.SUPPRESS
    )
    ap.add_argument("--e2e", nargs="*", default=E2E, help="end-to-end rows (kind:CAMxFRAMES)")
    ap.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a CLI override for every end-to-end row (repeatable), e.g. collect.workers=2",
    )
    ap.add_argument(
        "--moving",
        nargs="?",
        const=MOVING,
        default=None,
        metavar="CAMxFRAMES",
        help=f"also the moving-target row: half then all frames (default {MOVING})",
    )
    ap.add_argument("--only-e2e", action="store_true", help="just the end-to-end rows")
    ap.add_argument(
        "--only-read-detect", action="store_true", help="the end-to-end rows and read + detect"
    )
    args = ap.parse_args()
    if args.one_moving:
        c, f = args.one_moving
        print(json.dumps(one_moving(c, f, args.seed)))
        return 0
    if args.one_graph:
        c, f = args.one_graph
        print(json.dumps(one_graph(c, f, args.repeats, args.seed)))
        return 0

    t_start = time.perf_counter()
    args.out.mkdir(parents=True, exist_ok=True)
    doc: dict = {
        "loadavg_start": os.getloadavg(),
        "cpu_count": os.cpu_count(),
        "overrides": args.set,
        "end_to_end": [],
        "graph": [],
    }
    for spec in args.e2e:
        row = end_to_end(spec, args.out, args.seed, tuple(args.set))
        doc["end_to_end"].append(row)
        fps = row["read_detect_fps"]
        print(
            f"{spec}: exit {row['exit_code']}, wall {row['wall_s']:.1f} s, CPU "
            f"{row['cpu_s']:.1f} s, peak {row['peak_rss_mb']:.0f} MB, read+detect "
            f"{'-' if fps is None else f'{fps:.1f}'} frames/s, stages {row['stages_s']}, "
            f"accuracy {row['accuracy']}",
            flush=True,
        )
    if args.moving:
        cams, frames = (int(v) for v in args.moving.split("x"))
        doc["moving"] = m = moving_scaling(cams, frames, args.seed)
        print(
            f"moving {args.moving}: half {m['half']['wall_s']:.1f} s, whole "
            f"{m['whole']['wall_s']:.1f} s wall ({m['whole']['cpu_s']:.1f} CPU s, peak "
            f"{m['whole']['peak_rss_mb']:.0f} MB); whole / half {m['whole_over_half_wall']:.2f} "
            f"wall, {m['whole_over_half_cpu']:.2f} CPU",
            flush=True,
        )
    if args.only_e2e:
        doc["wall_s"] = time.perf_counter() - t_start
        _atomic_json(args.out / "speed_e2e.json", doc)
        return 0
    doc["read_detect"] = read_detect(args.out, args.detect_frames, args.seed)
    rd = doc["read_detect"]
    print(
        f"read+detect: {rd['read_detect']['fps']:.1f} frames/s "
        f"({rd['read_detect']['fps_per_core']:.1f} per CPU s); 2 workers "
        f"{rd['read_detect_2_workers']['fps']:.1f} frames/s "
        f"({rd['read_detect_2_workers']['fps_per_core']:.1f} per CPU s)",
        flush=True,
    )
    if args.only_read_detect:
        doc["wall_s"] = time.perf_counter() - t_start
        _atomic_json(args.out / "speed_read_detect.json", doc)
        return 0
    configs = [(4, f) for f in args.frames] + [(c, 100) for c in args.cameras if c != 4]
    for cams, frames in configs:
        reps = args.repeats if frames <= 300 else 1
        cmd = [
            sys.executable,
            __file__,
            "--one-graph",
            str(cams),
            str(frames),
            "--repeats",
            str(reps),
            "--seed",
            str(args.seed),
        ]
        out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
        row = json.loads(out.strip().splitlines()[-1])
        doc["graph"].append(row)
        b = row["best"]
        print(
            f"graph {cams} cameras x {frames} frames: total {b['total_s']:.2f} s (build "
            f"{b['build']:.2f}, solve {b['solve']:.2f}, marginals {b['marginals']:.2f}), peak "
            f"{row['peak_rss_mb']:.0f} MB",
            flush=True,
        )
    doc["wall_s"] = time.perf_counter() - t_start
    _atomic_json(args.out / "speed.json", doc)
    return 0


if __name__ == "__main__":
    sys.exit(main())
