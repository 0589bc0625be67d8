#!/usr/bin/env python3
"""Stereo depth: accuracy against the simulator's truth and time, by SGBM mode, resolution and
region (docs/benchmarks.md, speed section).

A default rig (4 cameras, 1920x1080, 120 mm baseline) is rendered as stereo pairs, written as
.svo2 files + SN<serial>.conf (sim.svo2_writer: H.264, crf 12) and read back with Svo2Stream
(decode, rectify). Each variant matches the same rectified pairs; per variant:
- depth error at the depth sampler's own samples (sample_tag_depth on the true tag corners, the
  pixels the graph uses): median (bias) and 1.4826 MAD (spread) in mm, share of samples valid;
- depth error on every box-face pixel with confidence <= 50 (median, MAD, share valid);
- CPU and wall seconds per pair (other jobs share the machine: walls are upper bounds);
- the rig calibrated from those frames (pipeline.calibrate): max translation / rotation error
  against the truth, max sigma_trans_mm, gates.

    uv run python scripts/bench/stereo_depth.py --out outputs/bench --frames 3
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from dataclasses import replace  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

# name -> (StereoDepthConfig changes, region-only matching on tag frames)
VARIANTS = {
    "HH4 full": ({}, False),
    "HH4 tag region": ({}, True),
    "SGBM_3WAY full": ({"mode": "SGBM_3WAY"}, False),
    "SGBM_3WAY tag region": ({"mode": "SGBM_3WAY"}, True),
    "HH4 half resolution": ({"scale": 0.5}, False),
    "HH4 half resolution, tag region": ({"scale": 0.5}, True),
    "SGBM_3WAY half resolution": ({"mode": "SGBM_3WAY", "scale": 0.5}, False),
}


def _record(folder: Path, seed: int, frames: int, baseline_m: float):
    from extcal_graph.markers import box_marker_map
    from extcal_graph.sim.rig import default_rig
    from extcal_graph.sim.session import SimConfig, render_stereo_frames
    from extcal_graph.sim.svo2_writer import ideal_stereo_calib, write_svo2, write_zed_conf

    mm = box_marker_map()
    rig = default_rig(mm, n_cameras=4, seed=seed)
    config = SimConfig(n_frames=frames, seed=seed)
    by_cam: dict[str, list] = {}
    for pair in render_stereo_frames(mm, rig, config, baseline_m=baseline_m):
        by_cam.setdefault(pair.camera_name, []).append(pair)
    for cam in rig.cameras:
        bgr = [
            (p.timestamp_ns, cv2.cvtColor(p.left, cv2.COLOR_GRAY2BGR),
             cv2.cvtColor(p.right, cv2.COLOR_GRAY2BGR))
            for p in by_cam[cam.name]
        ]  # fmt: skip
        write_svo2(folder / f"SN{cam.serial}.svo2", cam.serial, iter(bgr))
        i = cam.intrinsics
        calib = ideal_stereo_calib(
            i.fx, i.fy, i.cx, i.cy, i.width, i.height, baseline_m, cam.serial
        )
        write_zed_conf(folder, calib)
    return mm, rig, config


def _truth(mm, rig, config):
    """Per camera (serial): true Z map, box-face mask, true tag corners by id."""
    from extcal_graph.sim.render import render_view
    from extcal_graph.sim.session import make_scene

    scene = make_scene(mm, rig, config)
    corners = mm.corners_by_id()
    out = {}
    for cam in rig.cameras:
        view = render_view(scene, cam.intrinsics, cam.world_from_cam, 1, False)
        faces = np.isin(view.label, [k for k, n in enumerate(view.label_names) if n != "floor"])
        faces &= view.label > 0
        uv = {}
        for tid, c in corners.items():
            pts = (cam.cam_from_world @ np.c_[c, np.ones(4)].T).T[:, :3]
            if np.any(pts[:, 2] <= 0):
                continue
            K = cam.intrinsics.K
            px = (K @ pts.T).T
            px = px[:, :2] / px[:, 2:3]
            if np.all((px >= 8) & (px < [cam.intrinsics.width - 8, cam.intrinsics.height - 8])):
                uv[tid] = px
        out[cam.serial] = (view.depth_z_m, faces, uv)
    return out


def _errors(depth, conf, truth, seen_ids) -> dict:
    from extcal_graph.depth_samples import DepthSamplingConfig, sample_tag_depth

    z_true, faces, uv = truth
    ids = np.array([t for t in uv if t in seen_ids], dtype=int)
    corners = np.array([uv[t] for t in ids]).reshape(-1, 4, 2)
    cfg = DepthSamplingConfig()
    s = sample_tag_depth(ids, corners, depth, conf, cfg)
    n_grid = len(ids) * (cfg.grid_n**2 + (4 if cfg.include_corners else 0))
    col, row = s.uv_px[:, 0].astype(int), s.uv_px[:, 1].astype(int)
    e_tag = (s.depth_m - z_true[row, col]) * 1e3
    ok = faces & np.isfinite(depth) & (conf <= 50)
    e_face = (depth[ok] - z_true[ok]) * 1e3
    return {"tag": e_tag, "tag_total": n_grid, "face": e_face, "face_total": int(faces.sum())}


def _robust(e: np.ndarray) -> tuple[float, float]:
    if not e.size:
        return float("nan"), float("nan")
    med = float(np.median(e))
    return med, float(1.4826 * np.median(np.abs(e - med)))


def run(out: Path, seed: int, frames: int, variants: list[str]) -> dict:
    from extcal_graph.detect import detect_tags
    from extcal_graph.geometry import pose_error
    from extcal_graph.pipeline import calibrate
    from extcal_graph.sources.base import Frame, InMemoryStream
    from extcal_graph.sources.stereo_depth import StereoDepth, StereoFrame
    from extcal_graph.sources.svo2 import Svo2Stream

    baseline_m = 0.12
    with tempfile.TemporaryDirectory(prefix="stereo_bench_", dir=out) as tmp:
        folder = Path(tmp)
        t0 = time.perf_counter()
        mm, rig, config = _record(folder, seed, frames, baseline_m)
        t_record = time.perf_counter() - t0
        streams = [Svo2Stream(p) for p in sorted(folder.glob("*.svo2"))]
        pairs = {s.name: [(f.index, f.timestamp_ns, f.image, f.right) for f in s.frames()]
                 for s in streams}  # fmt: skip
    truth = _truth(mm, rig, config)
    seen = {n: {int(i) for i in detect_tags(p[0][2]).ids} for n, p in pairs.items()}
    rows = []
    for name in variants:
        changes, region = VARIANTS[name]
        errs: dict[str, list] = {"tag": [], "face": []}
        totals = {"tag": 0, "face": 0}
        cpu = wall = 0.0
        n_pairs = 0
        cached = []
        for s in streams:
            cfg = replace(s.stereo_config, **changes)
            matcher = StereoDepth(s.intrinsics.fx, s.rectification.baseline_m, cfg)
            frames_out = []
            for index, ts, left, right in pairs[s.name]:
                det = detect_tags(left)
                c0, w0 = time.process_time(), time.perf_counter()
                if region:
                    depth, conf = matcher.compute_near(left, right, det.corners_px)
                else:
                    depth, conf = matcher.compute(left, right)
                cpu += time.process_time() - c0
                wall += time.perf_counter() - w0
                n_pairs += 1
                e = _errors(depth, conf, truth[s.name], seen[s.name])
                for k in ("tag", "face"):
                    errs[k].append(e[k])
                    totals[k] += e[f"{k}_total"]
                # The calibration sees exactly this depth on every frame; the verify frame
                # (floor, checks) gets the whole pair, as collect does.
                if region:
                    frames_out.append(StereoFrame(index, ts, left, right, matcher))
                else:
                    frames_out.append(Frame(index, ts, left, depth, conf))
            cached.append(InMemoryStream(s.name, s.intrinsics, frames_out, s.serial))
        t0, c0 = time.perf_counter(), time.process_time()
        res = calibrate(cached, mm)
        t_cal, c_cal = time.perf_counter() - t0, time.process_time() - c0
        cams = []
        for c in res.calibration.cameras:
            cam = next(k for k in rig.cameras if k.serial == c.name)
            rot_deg, trans_m = pose_error(c.world_from_cam, cam.world_from_cam)
            cams.append(
                {
                    "camera": c.name,
                    "rot_err_deg": float(rot_deg),
                    "trans_err_mm": float(trans_m * 1e3),
                    "sigma_trans_mm": [float(v) for v in c.marginal.sigma_trans_mm],
                    "depth_scale": float(c.depth_scale),
                    "gates_passed": bool(res.gates[c.name].passed),
                }
            )
        tag = np.concatenate(errs["tag"])
        face = np.concatenate(errs["face"])
        row = {
            "variant": name,
            "config": changes,
            "region": region,
            "pairs": n_pairs,
            "cpu_s_per_pair": cpu / n_pairs,
            "wall_s_per_pair": wall / n_pairs,
            "tag_samples_bias_mm": _robust(tag)[0],
            "tag_samples_mad_mm": _robust(tag)[1],
            "tag_samples_abs_p90_mm": float(np.percentile(np.abs(tag), 90)),
            "tag_samples_valid": tag.size / max(totals["tag"], 1),
            "face_px_bias_mm": _robust(face)[0],
            "face_px_mad_mm": _robust(face)[1],
            "face_px_valid": face.size / max(totals["face"], 1),
            "calibration": cams,
            "max_trans_err_mm": max(c["trans_err_mm"] for c in cams),
            "max_rot_err_deg": max(c["rot_err_deg"] for c in cams),
            "max_sigma_trans_mm": max(max(c["sigma_trans_mm"]) for c in cams),
            "all_gates_passed": all(c["gates_passed"] for c in cams),
            "calibrate_wall_s": t_cal,
            "calibrate_cpu_s": c_cal,
        }
        rows.append(row)
        print(
            f"{name:34s} {row['cpu_s_per_pair']:.3f} CPU s/pair ({row['wall_s_per_pair']:.3f} "
            f"wall) | tag samples bias {row['tag_samples_bias_mm']:+.2f} mm, MAD "
            f"{row['tag_samples_mad_mm']:.2f}, p90 {row['tag_samples_abs_p90_mm']:.2f}, valid "
            f"{row['tag_samples_valid']:.0%} | faces bias {row['face_px_bias_mm']:+.2f} MAD "
            f"{row['face_px_mad_mm']:.2f} valid {row['face_px_valid']:.0%} | rig max "
            f"{row['max_trans_err_mm']:.2f} mm / {row['max_rot_err_deg']:.3f} deg, sigma <= "
            f"{row['max_sigma_trans_mm']:.2f} mm, gates "
            f"{'pass' if row['all_gates_passed'] else 'FAIL'}",
            flush=True,
        )
    return {
        "seed": seed,
        "frames_per_camera": frames,
        "cameras": len(streams),
        "image": [rig.cameras[0].intrinsics.width, rig.cameras[0].intrinsics.height],
        "record_s": t_record,
        "loadavg_start": os.getloadavg(),
        "variants": rows,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--out", type=Path, default=Path("outputs/bench"))
    ap.add_argument("--seed", type=int, nargs="+", default=[0])
    ap.add_argument("--frames", type=int, default=3, help="frames per camera")
    ap.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    doc = {"loadavg_start": os.getloadavg(), "rigs": []}
    for seed in args.seed:
        print(f"rig seed {seed}", flush=True)
        doc["rigs"].append(run(args.out, seed, args.frames, args.variants))
    from extcal_graph.atomic import write_text_atomic

    write_text_atomic(args.out / "stereo_depth.json", json.dumps(doc, indent=1), mode=0o644)
    return 0


if __name__ == "__main__":
    sys.exit(main())
