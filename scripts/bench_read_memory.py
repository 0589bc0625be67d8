#!/usr/bin/env python3
"""Peak memory of read + detect as the recording grows (issue 5: it must stay flat).

Writes a simulated 1080p camera (grey images, float32 depth and confidence) of each length in
the open folder format, then reads and detects it in a fresh process (pipeline.observe on
sources.folder) and reports that process's peak RSS (VmHWM).

    python3 -m uv run python scripts/bench_read_memory.py --frames 20 80 320
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

CHILD = """
import json, sys, time
from extcal_graph.pipeline import PipelineConfig, observe
from extcal_graph.sources.folder import open_session
t = time.perf_counter()
obs = observe(open_session(sys.argv[1]), PipelineConfig())
wall = time.perf_counter() - t
hwm = [l for l in open('/proc/self/status') if l.startswith('VmHWM')][0].split()[1]
print(json.dumps({"frames": obs[0].n_frames_read, "kept": len(obs[0].frames),
                  "peak_rss_mb": int(hwm) / 1024, "wall_s": wall}))
"""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--frames", type=int, nargs="+", default=[20, 80, 320])
    args = ap.parse_args()
    from extcal_graph.markers import box_marker_map
    from extcal_graph.sim import SimConfig, default_rig, simulate_session
    from extcal_graph.sources.folder import write_session

    mm = box_marker_map()
    rig = default_rig(mm, 1, 0)
    rows = []
    for n in args.frames:
        with tempfile.TemporaryDirectory() as tmp:
            sess = simulate_session(mm, rig, SimConfig(n_frames=n, seed=0, lazy=True))
            write_session(Path(tmp), sess.streams)
            out = subprocess.run([sys.executable, "-c", CHILD, tmp], capture_output=True,
                                 text=True, check=True)  # fmt: skip
            rows.append(json.loads(out.stdout.strip().splitlines()[-1]))
            print(rows[-1], flush=True)
    print(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
