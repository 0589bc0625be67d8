#!/usr/bin/env python3
"""The fit behind `sim.realism=real` (docs/simulator.md, "Realism: the fit").

1. Sensor noise of the real webcams (--caliscope DIR; DATA = ../shared/data): per camera, the
   frame-to-frame difference of static pixels (those whose 90th-percentile deviation from their
   median over the first 40 frames is under 6 grey levels), / sqrt(2), pooled and by level.
2. The sharpening sweep: the rendered `real` chain with the unsharp-mask amount drawn from each
   range given (--sharpen lo,hi ...), every other draw as the preset; the edge fit
   (edge_gamma=auto and 1.0) against the true corners: radial RMS, mean outward offset, the
   detector's median measured blur. The preset's range is the one whose RMS matches the real
   webcams' 0.213 px (docs/detection.md, reference error removed).
3. The structure of the preset's corner errors (per edge, frame 0 vs 1): a shared per-camera
   outward offset, the per-edge scatter about it, the angle part; REAL_NOISE copies it.

    uv run python scripts/fit_sim_realism.py --caliscope DATA/caliscope_charuco_calibration
    uv run python scripts/fit_sim_realism.py --seeds 0 1 --sharpen 0,0 0,0.6 0.2,1.0 0.5,1.5
    uv run python scripts/fit_sim_realism.py --structure --seeds 0 1 2 4 5
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np

from extcal_graph.detect import DetectConfig, detect_tags
from extcal_graph.graph.edges import tag_edges
from extcal_graph.markers import box_marker_map
from extcal_graph.sim import SimConfig, default_rig, simulate_session
from extcal_graph.sim.realism import REAL, Realism


def caliscope_noise(folder: Path, n_frames: int = 40) -> None:
    print("| camera | static pixels | noise sigma, grey | by level 0-40 / 40-80 / 80-140 / 140+ |")
    print("|---|---|---|---|")
    for video in sorted(folder.glob("cam_*.mp4")):
        cap = cv2.VideoCapture(str(video))
        frames = []
        while len(frames) < n_frames:
            ok, f = cap.read()
            if not ok:
                break
            frames.append(cv2.cvtColor(f, cv2.COLOR_BGR2GRAY).astype(np.float32))
        a = np.stack(frames)
        med = np.median(a, axis=0)
        static = np.percentile(np.abs(a - med), 90, axis=0) < 6
        d = np.diff(a, axis=0)[:, static]
        level = med[static]
        bins = []
        for lo, hi in ((0, 40), (40, 80), (80, 140), (140, 256)):
            m = (level >= lo) & (level < hi)
            bins.append(f"{d[:, m].std() / np.sqrt(2):.2f}" if m.sum() > 1000 else "-")
        print(
            f"| {video.stem} | {static.mean():.0%} | {d.std() / np.sqrt(2):.2f} | "
            f"{' / '.join(bins)} |"
        )


def _sessions(realism: Realism, seeds: list[int], frames: int):
    mm = box_marker_map()
    for seed in seeds:
        rig = default_rig(mm, 4, seed)
        cfg = SimConfig(n_frames=frames, seed=seed, with_depth=False, realism=realism)
        yield seed, simulate_session(mm, rig, cfg)


def _outward(truth: np.ndarray) -> np.ndarray:
    d = truth - truth.mean(axis=0)
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def sharpen_sweep(ranges: list[tuple[float, float]], seeds: list[int]) -> None:
    print(
        "| sharpen amount | edge fit auto: RMS px | outward px | gamma 1: RMS px | outward px "
        "| measured blur px |"
    )
    print("|---|---|---|---|---|---|")
    for lo, hi in ranges:
        realism = replace(REAL, sharpen_range=(lo, hi))
        out = {}
        for gamma in ("auto", 1.0):
            err, outward, blur = [], [], []
            for _, s in _sessions(realism, seeds, 1):
                for st in s.streams:
                    image = next(iter(st.frames())).image
                    det = detect_tags(image, DetectConfig(edge_gamma=gamma))
                    truth = s.truth.corners_px[st.name]
                    for i, c, sig in zip(det.ids, det.corners_px, det.edge_sigma_px, strict=True):
                        t = truth[int(i)]
                        err.append(np.linalg.norm(c - t, axis=1))
                        outward.append(np.sum((c - t) * _outward(t), axis=1))
                        blur.append(sig)
            e = np.concatenate(err)
            out[gamma] = (np.sqrt(np.mean(e**2)), np.mean(np.concatenate(outward)), np.median(blur))
        a, g1 = out["auto"], out[1.0]
        print(
            f"| U({lo:g}, {hi:g}) | {a[0]:.3f} | {a[1]:+.3f} | {g1[0]:.3f} | {g1[1]:+.3f} | "
            f"{a[2]:.2f} |"
        )


def structure(seeds: list[int]) -> None:
    rows = []  # camera key, frame, offset along the outward normal, end half-difference
    for seed, s in _sessions(REAL, seeds, 2):
        for ci, st in enumerate(s.streams):
            truth = s.truth.corners_px[st.name]
            for k, f in enumerate(st.frames()):
                det = detect_tags(f.image, DetectConfig(edge_gamma="auto"))
                for i, c in zip(det.ids, det.corners_px, strict=True):
                    t = truth[int(i)]
                    e = c - t
                    n, _ = tag_edges(t)
                    for ed in range(4):
                        a, b = ed, (ed + 1) % 4
                        mid = 0.5 * (t[a] + t[b]) - t.mean(axis=0)
                        nn = n[ed] * np.sign(n[ed] @ mid)
                        oa, ob = e[a] @ nn, e[b] @ nn
                        rows.append((100 * seed + ci, k, 0.5 * (oa + ob), 0.5 * (ob - oa)))
    r = np.asarray(rows)
    r0, r1 = r[r[:, 1] == 0], r[r[:, 1] == 1]
    cams = np.unique(r0[:, 0])
    cam_mean = {c: r0[r0[:, 0] == c, 2].mean() for c in cams}
    means = np.array(list(cam_mean.values()))
    scatter = r0[:, 2] - np.array([cam_mean[c] for c in r0[:, 0]])
    print(f"{len(r0)} edges of {len(cams)} cameras (edge fit, edge_gamma=auto, frame 0):")
    print(
        f"- per-camera mean outward offset: mean {means.mean():+.3f} px, sd {means.std():.3f}, "
        f"RMS {np.sqrt(np.mean(means**2)):.3f}"
    )
    print(f"- per-edge offset about its camera's mean: sd {scatter.std():.3f} px")
    print(f"- angle part (end displacement): sd {r0[:, 3].std():.3f} px")
    if len(r1) == len(r0):
        d_off = (r1[:, 2] - r0[:, 2]).std() / np.sqrt(2)
        d_ang = (r1[:, 3] - r0[:, 3]).std() / np.sqrt(2)
        print(f"- frame to frame: offset {d_off:.3f} px, angle {d_ang:.3f} px")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--caliscope", type=Path, default=None, help="caliscope session folder")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--sharpen", nargs="*", default=[], help="ranges lo,hi of the amount")
    ap.add_argument("--structure", action="store_true", help="the error structure of `real`")
    args = ap.parse_args(argv)
    cv2.setNumThreads(1)
    if args.caliscope is not None:
        caliscope_noise(args.caliscope)
    if args.sharpen:
        sharpen_sweep([tuple(float(v) for v in r.split(",")) for r in args.sharpen], args.seeds)
    if args.structure:
        structure(args.seeds)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
