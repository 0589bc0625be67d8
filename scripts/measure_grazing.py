#!/usr/bin/env python3
"""Corner errors of grazing tags on the rendered simulator, against what the edge model gives them.

Renders issue 20's rig (4 cameras 2.4-2.6 m from the 600 mm box, 1080p; `grazer` sees the front
tag at ~24 deg and the top and right tags at ~82 deg) over a few seeds, detects, and compares each
detected corner with the true projection. Per viewing-angle bin: corners, share beyond 1 px (what
init.corner_outlier_px-style rejection would drop), the RMS of the per-corner systematic error
(median over frames), and that RMS divided by the edge model's known scale (L / 100 px)^-1/2 of
the corner's two edges (L: their mean length in px). A flat last column means the edge model
gives grazing tags the noise they have.

    python3 -m uv run python scripts/measure_grazing.py --seeds 0 1 2
"""

from __future__ import annotations

import argparse

import numpy as np

from extcal_graph.camera import zed2i_1080p
from extcal_graph.geometry import invert_pose, project_points
from extcal_graph.markers import box_marker_map, tag_viewing_cos
from extcal_graph.pipeline import PipelineConfig, observe
from extcal_graph.sim import RigSpec, SimConfig, camera_looking_at, default_rig, simulate_session

BINS = ((0, 60), (60, 75), (75, 80), (80, 85), (85, 90))


def corner_rows(seed: int) -> list[tuple[float, float, float]]:
    """(view angle deg, systematic error px, edge-model scale) per detected corner."""
    box = box_marker_map()
    intr = zed2i_1080p()
    d = np.array([0.27, -1.0, 0.27])
    eye = 2.5 * d / np.linalg.norm(d)
    others = default_rig(box, 3, seed=seed, intrinsics=intr, distance_range_m=(2.4, 2.6)).cameras
    rig = RigSpec([camera_looking_at("grazer", eye, np.zeros(3), intr), *others],
                  floor_offset_m=-0.3)  # fmt: skip
    session = simulate_session(box, rig, SimConfig(n_frames=4, seed=seed))
    obs = observe(session.streams, PipelineConfig())
    cbi = box.corners_by_id()
    rows = []
    for o in obs:
        T = session.truth.world_from_cam[o.name]
        eye_w = T[:3, 3]
        errs: dict[int, list[np.ndarray]] = {}
        for f in o.frames:
            for tid, c in zip(f.ids, f.corners_px, strict=True):
                if int(tid) in cbi:
                    truth = project_points(o.intrinsics.K, invert_pose(T), cbi[int(tid)])
                    errs.setdefault(int(tid), []).append(c - truth)
        for tid, e in errs.items():
            ang = float(np.degrees(np.arccos(np.clip(tag_viewing_cos(cbi[tid], eye_w), -1, 1))))
            uv = project_points(o.intrinsics.K, invert_pose(T), cbi[tid])
            sys_err = np.median(np.stack(e), axis=0)  # (4, 2)
            for k in range(4):
                la = np.linalg.norm(uv[(k + 1) % 4] - uv[k])
                lb = np.linalg.norm(uv[k] - uv[(k - 1) % 4])
                scale = (0.5 * (la + lb) / 100.0) ** -0.5
                rows.append((ang, float(np.linalg.norm(sys_err[k])), float(scale)))
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    args = ap.parse_args()
    rows = np.array([r for s in args.seeds for r in corner_rows(s)])
    print("| view angle (deg) | corners | share > 1 px | RMS systematic error, core (px) |"
          " mean edge-model scale | RMS / scale (px) |")  # fmt: skip
    print("|---|---|---|---|---|---|")
    for lo, hi in BINS:
        sel = (rows[:, 0] >= lo) & (rows[:, 0] < hi)
        if not sel.any():
            print(f"| {lo}-{hi} | 0 | - | - | - | - |")
            continue
        err, scale = rows[sel, 1], rows[sel, 2]
        core = err < 1.0
        rms = float(np.sqrt(np.mean(err[core] ** 2))) if core.any() else float("nan")
        ratio = float(np.sqrt(np.mean((err[core] / scale[core]) ** 2))) if core.any() else np.nan
        print(f"| {lo}-{hi} | {int(sel.sum())} | {float(np.mean(~core)):.2f} | {rms:.4f} |"
              f" {float(np.mean(scale)):.2f} | {ratio:.4f} |")  # fmt: skip


if __name__ == "__main__":
    main()
