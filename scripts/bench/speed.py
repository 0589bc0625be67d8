#!/usr/bin/env python3
"""Speed and scaling (docs/benchmarks.md, section 6).

1. Read + detect: a rendered session (default rig, 4 cameras) is written in the open folder
   format and read back with sources.folder.open_session: frames/s for reading alone, for
   reading + detection + depth sampling (pipeline.observe), and for detection on frames
   already in memory.
2. Graph: build, solve and marginals (graph.calibrate.calibrate_observations) against the
   number of frames (4 cameras) and of cameras (100 frames), on the fast simulator
   (sim.observations: no rendering, the corner/depth error model only). Each configuration
   runs in its own process, one after the other (a plain loop, not a parallel Hydra multirun:
   parallel jobs would share the 2 cores and each process's peak RSS is its own high-water
   mark); best of `--repeats` by total time, CPU time beside wall time.

    uv run python scripts/bench/speed.py --out outputs/bench
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse  # noqa: E402
import json  # noqa: E402
import resource  # noqa: E402
import shutil  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

FRAMES = [10, 30, 100, 300, 1000]
CAMERAS = [2, 4, 8, 16]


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


def read_detect(out: Path, frames: int, seed: int) -> dict:
    """frames/s of reading a folder session, of read + detect, and of detect in memory."""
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
        "read_detect": {"wall_s": t_rd, "cpu_s": c_rd, "fps": n / t_rd},
        "detect_in_memory": {"wall_s": t_det, "cpu_s": c_det, "fps": n / t_det},
        "loadavg": os.getloadavg(),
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
    args = ap.parse_args()
    if args.one_graph:
        c, f = args.one_graph
        print(json.dumps(one_graph(c, f, args.repeats, args.seed)))
        return 0

    t_start = time.perf_counter()
    args.out.mkdir(parents=True, exist_ok=True)
    doc = {"read_detect": read_detect(args.out, args.detect_frames, args.seed), "graph": []}
    print(f"read+detect: {doc['read_detect']['read_detect']['fps']:.1f} frames/s", flush=True)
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
