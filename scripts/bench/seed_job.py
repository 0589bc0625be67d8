#!/usr/bin/env python3
"""One simulated rig (seed) of the benchmark matrix: docs/benchmarks.md, sections 1-5.

Renders the default rig (4 ZED 2i at 1080p around the 600 mm box, `frames` frames), detects
with our detector, and writes to `out_dir/seeds/seed_XXXX.json` (+ `.npz`):
- every variant of the old method (extcal_graph.baselines.legacy.VARIANTS) and the joint
  graph, per camera: errors against the truth, depth check before/after, iterations, status,
  the graph's covariance and NEES;
- the old method on OpenCV's own corners (`seed_detector`);
- OpenCV calibrateMultiview on the same detections (relative poses to cam0), and ours;
- the detector's corner and depth error statistics against the truth and every camera's
  measurement design (for the Cramer-Rao bound, computed by report.py from the pooled noise);
- for seeds below robustness.seeds: the fault sweep (outlier corners, outlier depth, depth
  scale bias: injected into copies of the observations; duplicate-id prints: rendered).

    uv run python scripts/bench/seed_job.py seed=3
    uv run python scripts/bench/seed_job.py -m seed='range(0,50)' hydra/launcher=joblib \\
        hydra.launcher.n_jobs=2
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # scipy's L-BFGS-B is 10x slower threaded
os.environ.setdefault("OMP_NUM_THREADS", "1")

import copy  # noqa: E402
import dataclasses  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import hydra  # noqa: E402
import numpy as np  # noqa: E402
from omegaconf import DictConfig, OmegaConf  # noqa: E402


def _atomic_write(path: Path, write) -> None:
    from extcal_graph.atomic import atomic_path

    with atomic_path(path, mode=0o644) as tmp:
        write(str(tmp))


def _errors(est: np.ndarray | None, true: np.ndarray) -> dict:
    """Errors of world_from_cam against the truth: norms, world-axis vectors, GTSAM tangent."""
    from extcal_graph.baselines.crlb import tangent_error
    from extcal_graph.bench.harness import pose_errors

    if est is None:
        return {"solved": False}
    e = pose_errors(est, true)
    return {
        "solved": True,
        "rot_err_deg": e.rot_err_deg,
        "trans_err_mm": e.trans_err_mm,
        "trans_err_axes_mm": e.trans_err_axes_mm.tolist(),
        "rot_err_axes_deg": e.rot_err_axes_deg.tolist(),
        "tangent_err": tangent_error(est, true).tolist(),
    }


def _legacy_rows(obs, mm, truth, variants: dict, seed: int, label_suffix: str = "") -> list[dict]:
    from extcal_graph.baselines.legacy import depth_verify_rmse_m, legacy_calibrate_camera

    rows = []
    for name, vcfg in variants.items():
        for cam in obs:
            r = legacy_calibrate_camera(cam, mm, vcfg)
            tags = []
            if r.frame_index >= 0:
                f = next(f for f in cam.frames if f.frame_index == r.frame_index)
                tags = [int(t) for t in f.ids]
            rows.append(
                {
                    "seed": seed,
                    "variant": name + label_suffix,
                    "camera": cam.name,
                    "status": r.status,
                    "message": r.message,
                    "frame_index": r.frame_index,
                    "iterations": r.iterations,
                    "evaluations": r.evaluations,
                    "n_corners": r.n_corners,
                    "n_depth_samples": r.n_depth_samples,
                    "fit_rmse_before_m": r.fit_rmse_before_m,
                    "fit_rmse_after_m": r.fit_rmse_after_m,
                    "depth_verify_before_m": depth_verify_rmse_m(
                        cam, r.pnp_world_from_cam, mm, tags
                    ),
                    "depth_verify_after_m": depth_verify_rmse_m(cam, r.world_from_cam, mm, tags),
                    "wall_s": r.wall_s,
                    **_errors(r.world_from_cam, truth[cam.name]),
                }
            )
    return rows


def _graph_rows(obs, mm, truth, pcfg, seed: int, name: str) -> tuple[list[dict], object]:
    from extcal_graph.baselines.crlb import nees
    from extcal_graph.bench.harness import calibrate_and_compare

    t0 = time.perf_counter()
    res, gates, _ = calibrate_and_compare(obs, mm, truth, pcfg)
    wall = time.perf_counter() - t0
    rows = []
    for c in res.cameras:
        row = {
            "seed": seed,
            "variant": name,
            "camera": c.name,
            "status": "ok" if gates[c.name].passed else "gate_failed",
            "message": "; ".join(gates[c.name].failed)[:300],
            "failure": c.failure,
            "iterations": res.solve.iterations if res.solve else 0,
            "termination": res.solve.termination if res.solve else "",
            "n_corners": c.n_corners,
            "n_depth_samples": c.n_depth_samples,
            "depth_verify_before_m": c.depth_verify_before.rmse_m,
            "depth_verify_after_m": c.depth_verify_after.rmse_m,
            "depth_scale": c.depth_scale,
            "reprojection_rmse_px": c.reprojection_rmse_px,
            "tags_rejected": c.n_tags_rejected,
            "corners_rejected": c.n_corners_rejected,
            "wall_s": wall,
            **_errors(c.world_from_cam, truth[c.name]),
        }
        if c.marginal is not None and c.world_from_cam is not None:
            row["covariance"] = np.asarray(c.marginal.covariance).ravel().tolist()
            row["sigma_trans_mm"] = np.asarray(c.marginal.sigma_trans_mm).tolist()
            row["sigma_rot_deg"] = np.asarray(c.marginal.sigma_rot_deg).tolist()
            row["nees"] = nees(c.world_from_cam, truth[c.name], c.marginal.covariance)
        rows.append(row)
    return rows, res


def _relative_rows(obs, mm, truth, graph_res, seed: int) -> list[dict]:
    """cam_i from cam0 by OpenCV calibrateMultiview and by the joint graph, against the truth."""
    from extcal_graph.baselines.opencv_multiview import calibrate_multiview_opencv
    from extcal_graph.geometry import invert_pose, pose_error

    mv = calibrate_multiview_opencv(obs, mm)
    whole = calibrate_multiview_opencv(obs, mm, pattern="whole_map")  # the documented input
    ours = {c.name: c.world_from_cam for c in graph_res.cameras}
    n0 = obs[0].name
    rows = []
    for cam in obs[1:]:
        true_rel = invert_pose(truth[cam.name]) @ truth[n0]
        row = {
            "seed": seed,
            "camera": cam.name,
            "opencv_rms_px": mv.rms_px,
            "opencv_views": mv.n_views,
            "opencv_wall_s": mv.wall_s,
            "opencv_failure": mv.failure,
        }
        if cam.name in mv.cam_from_cam0:
            r, t = pose_error(mv.cam_from_cam0[cam.name], true_rel)
            row.update(opencv_rot_err_deg=r, opencv_trans_err_mm=t * 1e3)
        row.update(whole_map_rms_px=whole.rms_px, whole_map_failure=whole.failure)
        if cam.name in whole.cam_from_cam0:
            r, t = pose_error(whole.cam_from_cam0[cam.name], true_rel)
            row.update(whole_map_rot_err_deg=r, whole_map_trans_err_mm=t * 1e3)
        if ours.get(cam.name) is not None and ours.get(n0) is not None:
            r, t = pose_error(invert_pose(ours[cam.name]) @ ours[n0], true_rel)
            row.update(ours_rot_err_deg=r, ours_trans_err_mm=t * 1e3)
        rows.append(row)
    return rows


def _inject_depth_outliers(obs, fraction: float, seed: int) -> None:
    """Replace `fraction` of the depth samples (per frame) by Z exp(+-U(0.1, 0.7)), the
    simulator's outlier law, with their confidence left as it was (unflagged)."""
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0xDE9]))
    for cam in obs:
        for f in cam.frames:
            d = f.depth
            if not len(d):
                continue
            hit = rng.random(len(d)) < fraction
            mag = rng.uniform(0.1, 0.7, int(hit.sum())) * rng.choice([-1.0, 1.0], int(hit.sum()))
            z = d.depth_m.copy()
            z[hit] *= np.exp(mag)
            d.depth_m = z


def _scale_depth(obs, bias: float) -> None:
    """Measured Z = (1 + bias) true Z: a stereo baseline / disparity scale error."""
    for cam in obs:
        for f in cam.frames:
            f.depth.depth_m = f.depth.depth_m * (1.0 + bias)
        if cam.verify_depth_m is not None:
            cam.verify_depth_m = cam.verify_depth_m * np.float32(1.0 + bias)


def _fault_rows(obs, mm, truth, pcfg, methods, seed, fault, level) -> list[dict]:
    from extcal_graph.baselines.legacy import VARIANTS

    rows = []
    legacy = {m: VARIANTS[m] for m in methods if m in VARIANTS}
    for r in _legacy_rows(obs, mm, truth, legacy, seed):
        rows.append(r)
    if "graph" in methods:
        rows += _graph_rows(obs, mm, truth, pcfg, seed, "graph")[0]
    keep = (
        "seed",
        "variant",
        "camera",
        "status",
        "solved",
        "trans_err_mm",
        "rot_err_deg",
        "nees",
        "tags_rejected",
        "corners_rejected",
        "depth_scale",
        "message",
    )
    return [{**{k: r.get(k) for k in keep}, "fault": fault, "level": level} for r in rows]


def run_seed(cfg: DictConfig) -> dict:
    from extcal_graph.baselines.crlb import (
        camera_design,
        corner_error_stats,
        depth_error_stats,
        edge_error_stats,
    )
    from extcal_graph.baselines.legacy import VARIANTS
    from extcal_graph.bench.harness import render_session
    from extcal_graph.detect import DetectConfig
    from extcal_graph.graph.build import GraphConfig
    from extcal_graph.markers import box_marker_map
    from extcal_graph.pipeline import PipelineConfig, observe
    from extcal_graph.sim import default_rig, spare_print_distractor
    from extcal_graph.sim.faults import inject_outlier_corners

    seed = int(cfg.seed)
    t_start = time.perf_counter()
    timings: dict[str, float] = {}
    mm = box_marker_map()
    rig = default_rig(mm, int(cfg.cameras), seed)
    t0 = time.perf_counter()
    sess = render_session(mm, rig, int(cfg.frames), seed)
    timings["render"] = time.perf_counter() - t0
    truth = sess.truth.world_from_cam
    scale = sess.truth.depth_scale
    pcfg = PipelineConfig()
    t0 = time.perf_counter()
    obs = observe(sess.streams, pcfg)
    timings["read_detect"] = time.perf_counter() - t0
    n_frames_total = sum(len(s) for s in sess.streams)

    rows = _legacy_rows(obs, mm, truth, VARIANTS, seed)
    t0 = time.perf_counter()
    graph_rows, graph_res = _graph_rows(obs, mm, truth, pcfg, seed, "graph")
    timings["graph"] = time.perf_counter() - t0
    rows += graph_rows
    no_depth = PipelineConfig(
        calibration=dataclasses.replace(pcfg.calibration, graph=GraphConfig(use_depth=False))
    )
    rows += _graph_rows(obs, mm, truth, no_depth, seed, "graph_no_depth")[0]

    # the old method on OpenCV's own corners (no edge refinement)
    t0 = time.perf_counter()
    ocv = PipelineConfig(detect=DetectConfig(refinement=str(cfg.seed_detector)))
    obs_cv = observe(sess.streams, ocv)
    timings["read_detect_opencv"] = time.perf_counter() - t0
    rows += _legacy_rows(
        obs_cv, mm, truth, {"old": VARIANTS["old"]}, seed, f"_opencv_{cfg.seed_detector}"
    )

    t0 = time.perf_counter()
    relative = _relative_rows(obs, mm, truth, graph_res, seed)
    timings["opencv_multiview"] = time.perf_counter() - t0

    arrays: dict[str, np.ndarray] = {}
    stats = {}
    for cam in obs:
        T = truth[cam.name]
        d = camera_design(cam, T, mm, depth_scale=scale[cam.name])
        for k, v in d.to_arrays().items():
            arrays[f"design/{cam.name}/{k}"] = v
        cs = corner_error_stats(cam, T, mm)
        ds = depth_error_stats(cam, T, mm, depth_scale=scale[cam.name])
        es = edge_error_stats(cam, T, mm)
        for tag, st in (("corner", cs), ("depth", ds), ("edge", es)):
            arrays[f"{tag}_stats/{cam.name}/mean"] = st.mean
            arrays[f"{tag}_stats/{cam.name}/count"] = st.count
            arrays[f"{tag}_stats/{cam.name}/within_ss"] = st.within_ss
            arrays[f"{tag}_stats/{cam.name}/keys"] = st.keys
        stats[cam.name] = {"graph_noise": graph_res.noise}

    faults: list[dict] = []
    if seed < int(cfg.robustness.seeds):
        t0 = time.perf_counter()
        methods = list(cfg.robustness.methods)
        for frac in cfg.robustness.corner_outlier_fraction:
            o = copy.deepcopy(obs)
            inject_outlier_corners(o, float(frac), seed)
            faults += _fault_rows(o, mm, truth, pcfg, methods, seed, "corner_outliers", float(frac))
        for frac in cfg.robustness.depth_outlier_fraction:
            o = copy.deepcopy(obs)
            _inject_depth_outliers(o, float(frac), seed)
            faults += _fault_rows(o, mm, truth, pcfg, methods, seed, "depth_outliers", float(frac))
        for bias in cfg.robustness.depth_scale_bias:
            o = copy.deepcopy(obs)
            _scale_depth(o, float(bias))
            faults += _fault_rows(
                o, mm, truth, pcfg, methods, seed, "depth_scale_bias", float(bias)
            )
        top = mm.face_named("top")
        front = mm.face_named("front")
        prints = [
            spare_print_distractor(mm, rig, marker_id=int(top.ids[0]), seed=seed),
            spare_print_distractor(
                mm, rig, marker_id=int(front.ids[0]), seed=seed + 1, distances_m=(1.45, 1.6, 1.75)
            ),
        ]
        for n in cfg.robustness.distractors:
            s2 = render_session(mm, rig, int(cfg.frames), seed, prints[: int(n)])
            o = observe(s2.streams, pcfg)
            faults += _fault_rows(o, mm, truth, pcfg, methods, seed, "duplicate_id_prints", int(n))
        timings["robustness"] = time.perf_counter() - t0

    timings["total"] = time.perf_counter() - t_start
    doc = {
        "seed": seed,
        "config": OmegaConf.to_container(cfg, resolve=True),
        "n_frames_total": n_frames_total,
        "timings_s": timings,
        "rows": rows,
        "relative": relative,
        "faults": faults,
        "stats": stats,
        "truth_depth_scale": scale,
    }
    out = Path(cfg.out_dir) / "seeds"
    _atomic_write(out / f"seed_{seed:04d}.npz", lambda p: _savez(p, arrays))
    _atomic_write(
        out / f"seed_{seed:04d}.json",
        lambda p: Path(p).write_text(json.dumps(doc, default=_jsonable) + "\n"),
    )
    return doc


def _savez(path: str, arrays: dict) -> None:
    with open(path, "wb") as fh:
        np.savez(fh, **arrays)


def _jsonable(v):
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, np.generic):
        return v.item()
    raise TypeError(f"not JSON serialisable: {type(v)}")


@hydra.main(version_base="1.3", config_path="conf", config_name="bench")
def main(cfg: DictConfig) -> None:
    doc = run_seed(cfg)
    t = doc["timings_s"]
    print(
        f"seed {doc['seed']}: {len(doc['rows'])} rows, {len(doc['faults'])} fault rows, "
        f"{t['total']:.1f} s (render {t['render']:.1f}, detect {t['read_detect']:.1f})",
        flush=True,
    )


if __name__ == "__main__":
    main()
