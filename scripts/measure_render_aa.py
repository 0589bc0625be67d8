#!/usr/bin/env python3
"""The renderer's own anti-aliasing error by off-axis angle, and its time, per supersampling n:
each edge pixel's linear value at n x n sub-samples against a 24 x 24 reference render of the
same view, turned into an edge shift in raw px (value error / the reference image's gradient).
No blur, no noise, no detector. Rigs: the fisheye rig of scripts/eval_fisheye_honesty.py
(4 `camera.fisheye_1080p` cameras turned 0 / 25 / -40 / 50 deg) and the default pinhole rig.
Prints Markdown.

    uv run python scripts/measure_render_aa.py --seeds 1 2 --supersample 3 5 7 9 12
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from extcal_graph.camera import LENS_PINHOLE, fisheye_1080p
from extcal_graph.geometry import make_pose, rodrigues
from extcal_graph.markers import box_marker_map
from extcal_graph.sim import SimConfig, default_rig, make_scene, render_view

YAWS_DEG = (0.0, 25.0, -40.0, 50.0)
THETA_BINS_DEG = ((0, 15), (15, 30), (30, 45), (45, 70))
N_REF = 24


def _rig(seed: int, lens: str):
    mm = box_marker_map()
    rig = default_rig(mm, len(YAWS_DEG), seed)
    if lens != LENS_PINHOLE:
        for cam, yaw in zip(rig.cameras, YAWS_DEG, strict=True):
            cam.intrinsics = fisheye_1080p()
            turn = make_pose(rodrigues(np.radians([0.0, yaw, 0.0])), np.zeros(3))
            cam.world_from_cam = cam.world_from_cam @ turn
    return mm, rig


def _off_axis_deg(intr, shape) -> np.ndarray:
    """(H, W) off-axis angle of each pixel: f-theta for a fisheye, atan(r / f) for a pinhole."""
    v, u = np.mgrid[0 : shape[0], 0 : shape[1]]
    r = np.hypot((u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy)
    return np.degrees(r if intr.lens != LENS_PINHOLE else np.arctan(r))


def measure(seeds: list[int], ns: list[int], lens: str) -> tuple[dict, dict]:
    """({n: (theta deg, edge shift px) rows}, {n: render seconds per view})."""
    shifts: dict[int, list] = {n: [] for n in ns}
    secs: dict[int, list] = {n: [] for n in ns}
    for seed in seeds:
        mm, rig = _rig(seed, lens)
        scene = make_scene(mm, rig, SimConfig(n_frames=1, seed=seed))
        for cam in rig.cameras:
            ref = render_view(scene, cam.intrinsics, cam.world_from_cam, supersample=N_REF)
            gy, gx = np.gradient(ref.linear.astype(np.float64))
            grad = np.hypot(gx, gy)
            theta = _off_axis_deg(cam.intrinsics, ref.linear.shape)
            # edge pixels of the reference with a clear gradient (the tags' and panels' edges)
            sel = ref.supersampled & (grad > 0.05)
            for n in ns:
                t0 = time.perf_counter()
                view = render_view(scene, cam.intrinsics, cam.world_from_cam, supersample=n)
                secs[n].append(time.perf_counter() - t0)
                d = np.abs(view.linear.astype(np.float64) - ref.linear)[sel] / grad[sel]
                shifts[n].append(np.column_stack([theta[sel], d]))
    return {n: np.concatenate(v) for n, v in shifts.items()}, {n: secs[n] for n in ns}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--supersample", type=int, nargs="+", default=[3, 5, 7, 9, 12])
    ap.add_argument("--lens", nargs="+", default=["equidistant", LENS_PINHOLE])
    a = ap.parse_args(argv)
    for lens in a.lens:
        shifts, secs = measure(a.seeds, a.supersample, lens)
        print(f"## {lens}: seeds {a.seeds}, 4 cameras, reference {N_REF} x {N_REF}\n")
        head = " | ".join(f"{lo}-{hi} deg" for lo, hi in THETA_BINS_DEG)
        print(f"| n | render s/view | edge-pixel shift RMS px: {head} |")
        print("|---|---|" + "---|" * len(THETA_BINS_DEG))
        for n in a.supersample:
            s = shifts[n]
            cells = []
            for lo, hi in THETA_BINS_DEG:
                m = s[(s[:, 0] >= lo) & (s[:, 0] < hi), 1]
                cells.append(f"{np.sqrt(np.mean(m**2)):.4f} (n={len(m)})" if len(m) else "-")
            print(f"| {n} | {np.median(secs[n]):.2f} | " + " | ".join(cells) + " |")
        print()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
