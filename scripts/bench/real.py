#!/usr/bin/env python3
"""Real recordings cut into time halves: is each half's reported covariance honest about the other
half? (docs/accuracy.md, "Real recordings: halves"; issue 14's criteria)

Per recording: read it through its source (caliscope_charuco_calibration: source=video with its
camera_array.toml and timestamps.csv, the inverted ChArUco board, target.moving=true;
tagslam_test4: source=detections from its bag, the wand plus the wall tags as static landmarks of
0.12 m), detect once (pipeline.observe), cut every camera's frames at the median frame time,
calibrate each half with the normal engine (pipeline.calibrate, the configuration of
conf/config.yaml plus the recording's overrides), write each half's result JSON (report.json_out)
and compare the two with extcal-graph-compare's code (relative to a camera both halves determine).

Prints per camera |difference| mm / deg, the predicted sigma of the difference, the Mahalanobis
distance and the verdict, then the two criteria: the share of cameras inside chi-square(6)'s 99 %
quantile (target >= 80 %) and median |difference| / predicted sigma (target >= 0.25).

    python3 -m uv run python scripts/bench/real.py --out outputs/real
    python3 -m uv run extcal-graph-compare outputs/real/caliscope_first.json \\
        outputs/real/caliscope_second.json        # the same comparison, by the command
"""

from __future__ import annotations

import argparse
import pickle
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from extcal_graph.compare import compare_files
from extcal_graph.config import pipeline_config
from extcal_graph.markers import board_marker_map, opencv_board
from extcal_graph.observations import CameraObservations
from extcal_graph.pipeline import PipelineConfig, calibrate, observe
from extcal_graph.report.compare import comparison_table
from extcal_graph.report.json_out import result_json, write_json_atomic

REPO = Path(__file__).resolve().parents[2]
CALISCOPE = REPO.parent / "shared" / "data" / "caliscope_charuco_calibration"
TAGSLAM = REPO / "tests" / "data" / "tagslam_test4"


def engine_config(*overrides: str) -> PipelineConfig:
    """conf/config.yaml (and its default groups) with command-line style overrides."""
    from hydra import compose, initialize_config_dir

    with initialize_config_dir(str(REPO / "conf"), version_base="1.3"):
        cfg = compose("config", list(overrides))
    return pipeline_config(cfg)


def caliscope(path: Path):
    """(observations, marker map, config, inputs) of caliscope's charuco_calibration session."""
    from extcal_graph.sources.discover import open_source

    overrides = ("target.moving=true", "detect.dictionary=DICT_4X4_1000")
    cfg = engine_config(*overrides)
    board = board_marker_map(opencv_board("charuco", 4, 5, 0.0405, 0.054, "DICT_4X4_1000"),
                             "DICT_4X4_1000")  # fmt: skip
    obs = observe(open_source("video", path), cfg, marker_map=board)
    return obs, board, cfg, {"source": "video", "path": str(path), "overrides": list(overrides)}


def tagslam(path: Path):
    """(observations, marker map, config, inputs) of TagSLAM's test_4 (8 cameras, a wand)."""
    from extcal_graph.observations.detections import detections_to_observations, read_apriltag_bag
    from extcal_graph.observations.tagslam import read_tagslam_body

    # cam5 sees the wand in every frame: the world (reference camera) both halves determine
    overrides = (
        "target.moving=true",
        "target.static_tag_size_m=0.12",
        "world.reference_camera=cam5",
    )
    cfg = engine_config(*overrides)
    obs = detections_to_observations(
        read_apriltag_bag(path / "tag_detections.bag.bz2", path / "cameras.yaml")
    )
    wand = read_tagslam_body(path / "tagslam.yaml", "wand")
    inputs = {"source": "detections", "path": str(path / "tag_detections.bag.bz2"),
              "overrides": list(overrides)}  # fmt: skip
    return obs, wand, cfg, inputs


RECORDINGS = {"caliscope": (caliscope, CALISCOPE), "tagslam": (tagslam, TAGSLAM)}


def split_halves(
    observations: list[CameraObservations], target_ids: set[int]
) -> tuple[list[CameraObservations], list[CameraObservations], int]:
    """Every camera's frames before / from one cut time: the median over cameras of each
    camera's median time of its target views (frames showing a tag of the marker map), so each
    camera's views fall about evenly on both sides where the recording allows it (a cut at the
    middle of the recording leaves caliscope's first half with one camera seeing the board)."""
    medians = []
    for o in observations:
        seen = [f.timestamp_ns for f in o.frames if target_ids & set(f.ids.tolist())]
        if seen:
            medians.append(float(np.median(seen)))
    cut = int(np.median(medians))
    first = [replace(o, frames=[f for f in o.frames if f.timestamp_ns < cut]) for o in observations]
    second = [
        replace(o, frames=[f for f in o.frames if f.timestamp_ns >= cut]) for o in observations
    ]
    return first, second, cut


def target_views(observations: list[CameraObservations], target_ids: set[int]) -> str:
    """`cam: n` target views per camera."""
    return ", ".join(
        f"{o.name} {sum(1 for f in o.frames if target_ids & set(f.ids.tolist()))}"
        for o in observations
    )


def calibrate_half(obs, marker_map, cfg, inputs: dict, out: Path) -> tuple[Path, float]:
    """Solve one half with the normal engine and write its result JSON: (path, seconds)."""
    t0 = time.perf_counter()
    run = calibrate(obs, marker_map, cfg)
    world, extra = run.blocks()
    doc = result_json(run.calibration, run.gates, inputs, world=world, extra=extra)
    return write_json_atomic(doc, out), time.perf_counter() - t0


def markdown(name: str, cmp, views: tuple[str, str]) -> str:
    """The docs/accuracy.md table of one recording."""
    lines = [
        f"**{name}**, relative to {cmp.reference}; target views per camera: first half "
        f"{views[0]}; second half {views[1]}.",
        "",
        "| camera | diff mm | diff deg | sigma of diff mm | sigma of diff deg "
        "| Mahalanobis (6-DoF) | verdict |",
        "|---|---|---|---|---|---|---|",
    ]
    for c in cmp.cameras:
        lines.append(
            f"| {c.name} | {c.trans_diff_mm:.1f} | {c.rot_diff_deg:.3f} | {c.sigma_trans_mm:.2f} | "
            f"{c.sigma_rot_deg:.3f} | {c.mahalanobis:.1f} | "
            f"{'consistent' if c.consistent else 'differs'} |"
        )
    lines += [
        "",
        f"Inside chi-square(6) 99 %: {sum(c.consistent for c in cmp.cameras)} of "
        f"{len(cmp.cameras)} cameras ({cmp.share_consistent:.0%}; target >= 80 %). Median "
        f"\\|diff\\| / sigma: {cmp.median_trans_ratio:.2f} translation, {cmp.median_rot_ratio:.2f} "
        "rotation (target >= 0.25).",
    ]
    if cmp.only_in_one:
        lines.append(f"Not determined by both halves: {', '.join(cmp.only_in_one)}.")
    return "\n".join(lines)


def _image_speed_px_s(o: CameraObservations, target_ids: set[int]) -> dict[int, float]:
    """Per frame position: the median speed (px/s) of the target's tag corners between this
    frame and its neighbours in the same camera (nan without a neighbour seeing the same tags)."""
    out = {}
    fr = o.frames
    for i, f in enumerate(fr):
        speeds = []
        for j in (i - 1, i + 1):
            if not 0 <= j < len(fr):
                continue
            g = fr[j]
            common = target_ids & set(f.ids.tolist()) & set(g.ids.tolist())
            if not common:
                continue
            a = np.concatenate([f.corners_px[f.ids == t][0] for t in common])
            b = np.concatenate([g.corners_px[g.ids == t][0] for t in common])
            dt = abs(g.timestamp_ns - f.timestamp_ns) / 1e9
            speeds.append(float(np.median(np.linalg.norm(a - b, axis=1))) / dt)
        out[i] = float(np.mean(speeds)) if speeds else float("nan")
    return out


def residual_structure(obs, marker_map, cfg) -> str:
    """The whole recording's per-view reprojection RMSE against the sync-set time spread and the
    target's image speed (docs/accuracy.md, "Real recordings: what the residuals are")."""
    from scipy.stats import spearmanr

    from extcal_graph.sync import sync_streams

    run = calibrate(obs, marker_map, cfg)
    result, mt = run.calibration, run.moving
    ids = set(marker_map.ids.tolist())
    ts = {o.name: np.array([f.timestamp_ns for f in o.frames], dtype=np.int64) for o in obs}
    sync = sync_streams(ts, cfg.moving.sync_tolerance_ns, min_cameras=1)
    dropped = {(d.camera, d.frame) for d in mt.views_dropped}
    stamps = [[ts[o.name][fi] for o, fi in zip(obs, row, strict=True) if fi >= 0]
              for row in sync.matches]  # fmt: skip
    set_time = np.array([np.mean(t) for t in stamps])
    spread = np.array([np.ptp(t) for t in stamps]) / 1e6
    rows = []  # (camera, set, rmse px, |t - set mean| ms, image speed px/s)
    lines = ["camera | views | view RMSE median / p90 / max px | camera RMSE px"]
    for j, o in enumerate(obs):
        speed = _image_speed_px_s(o, ids)
        cand = [(k, int(fi)) for k, fi in enumerate(sync.matches[:, j]) if fi >= 0
                and ids & set(o.frames[int(fi)].ids.tolist())
                and (o.name, o.frames[int(fi)].frame_index) not in dropped]  # fmt: skip
        rmse = mt.per_view_rmse_px[o.name]
        cam = next(c for c in result.cameras if c.name == o.name)
        q = np.percentile(rmse, [50, 90, 100]) if rmse else [np.nan] * 3
        lines.append(f"{o.name} | {len(rmse)} | {q[0]:.2f} / {q[1]:.2f} / {q[2]:.2f} | "
                     f"{cam.reprojection_rmse_px:.2f}")  # fmt: skip
        if len(cand) != len(rmse):
            lines.append(f"  ({o.name}: {len(cand)} candidate views for {len(rmse)} RMSEs: "
                         "not mapped to sets)")  # fmt: skip
            continue
        for (k, fi), r in zip(cand, rmse, strict=True):
            dt_ms = abs(ts[o.name][fi] - set_time[k]) / 1e6
            rows.append((j, k, r, dt_ms, speed[fi]))
    arr = np.array(rows, dtype=float)
    sp = np.percentile(spread, [50, 90, 100])
    lines.append(f"sync sets {len(spread)}: time spread (max - min) median {sp[0]:.1f} ms, "
                 f"p90 {sp[1]:.1f} ms, max {sp[2]:.1f} ms")  # fmt: skip
    if len(arr):
        r, dt, v = arr[:, 2], arr[:, 3], arr[:, 4]
        ok = np.isfinite(v)
        pred = v * dt / 1e3  # px the target moves between the view and its set's mean time
        lines.append(
            f"views mapped {len(arr)}: Spearman(view RMSE, |t - set mean|) "
            f"{spearmanr(r, dt).statistic:.2f}; (view RMSE, image speed) "
            f"{spearmanr(r[ok], v[ok]).statistic:.2f}; (view RMSE, speed x |dt|) "
            f"{spearmanr(r[ok], pred[ok]).statistic:.2f}"
        )
        lines.append(f"image speed px/s median {np.nanmedian(v):.0f}, p90 "
                     f"{np.nanpercentile(v, 90):.0f}; speed x |dt| px median "
                     f"{np.nanmedian(pred):.2f}, p90 {np.nanpercentile(pred, 90):.2f}")  # fmt: skip
        slow = ok & (v <= np.nanpercentile(v, 33))
        fast = ok & (v >= np.nanpercentile(v, 67))
        lines.append(f"view RMSE median: slowest third {np.median(r[slow]):.2f} px, fastest "
                     f"third {np.median(r[fast]):.2f} px")  # fmt: skip
        n_in_set = {k: sum(1 for x in rows if x[1] == k) for k in {x[1] for x in rows}}
        alone = np.array([n_in_set[int(k)] == 1 for k in arr[:, 1]])
        lines.append(f"views alone in their set (no other camera sees the target): {alone.sum()}, "
                     f"median RMSE {np.median(r[alone]) if alone.any() else np.nan:.2f} px; "
                     f"shared: {(~alone).sum()}, median {np.median(r[~alone]):.2f} px, "
                     f"slowest / fastest third of shared {np.median(r[~alone & slow]):.2f} / "
                     f"{np.median(r[~alone & fast]):.2f} px")  # fmt: skip
        # the same sets bad in every camera: each view against the other cameras' mean in its set
        other = []
        for cam_j, k, rv, _, _ in rows:
            rest = [x[2] for x in rows if x[1] == k and x[0] != cam_j]
            if rest:
                other.append((rv, float(np.mean(rest))))
        if other:
            o_arr = np.array(other)
            lines.append(f"Spearman(view RMSE, other cameras' mean RMSE in the same set) "
                         f"{spearmanr(o_arr[:, 0], o_arr[:, 1]).statistic:.2f} "
                         f"({len(o_arr)} views)")  # fmt: skip
    return "\n".join(lines)


def map_consistency(obs, marker_map, view_inlier_px: float = 3.0) -> str:
    """Per set of target tags seen together in one view: the median / p90 RMSE of that view's
    own PnP fit on the map (docs/moving-target.md, "Refining the target's map"). One tag fits
    its 8 corners with 6 parameters; two tags that fit far worse than one tag each say the map's
    relative placement of the two is off."""
    from extcal_graph.geometry import invert_pose, project_points
    from extcal_graph.graph.pnp import view_pose

    corners = marker_map.corners_by_id()
    by_tags: dict[tuple[int, ...], list[float]] = {}
    for o in obs:
        K = o.intrinsics.K
        for f in o.frames:
            out = view_pose(f.ids, f.corners_px, corners, K, view_inlier_px)
            if out is None or not out[3].all():
                continue
            T, ids, cp, _ = out
            obj = np.concatenate([corners[int(t)] for t in ids])
            err = cp.reshape(-1, 2) - project_points(K, invert_pose(T), obj)
            key = tuple(sorted(int(t) for t in ids))
            by_tags.setdefault(key, []).append(float(np.sqrt(np.mean(np.sum(err**2, axis=1)))))
    lines = ["tags in the view | views | view PnP RMSE median / p90 px"]
    for key, r in sorted(by_tags.items()):
        lines.append(f"{', '.join(map(str, key))} | {len(r)} | {np.median(r):.2f} / "
                     f"{np.percentile(r, 90):.2f}")  # fmt: skip
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--recordings", default="caliscope,tagslam", help="comma-separated")
    ap.add_argument("--caliscope", type=Path, default=CALISCOPE)
    ap.add_argument("--tagslam", type=Path, default=TAGSLAM)
    ap.add_argument("--out", type=Path, default=REPO / "outputs" / "real")
    ap.add_argument("--markdown", action="store_true", help="also print the docs tables")
    ap.add_argument("--cache", type=Path, help="keep each recording's detections here (pickle)")
    ap.add_argument("--residuals", action="store_true",
                    help="also: per-view residuals vs time spread and motion")  # fmt: skip
    ap.add_argument("--map-check", action="store_true",
                    help="also: per tag combination, fit of a view's PnP on the map")  # fmt: skip
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="a configuration override on top of the recording's (repeatable), "
                    "e.g. --set validate.folds=3 --set noise.view_errors=false")  # fmt: skip
    a = ap.parse_args(argv)
    tables = []
    for name in a.recordings.split(","):
        load, _ = RECORDINGS[name]
        path = getattr(a, name)
        if not path.is_dir():
            print(f"error: {name}: {path} not found", file=sys.stderr)
            return 4
        t0 = time.perf_counter()
        cached = a.cache / f"{name}.pickle" if a.cache else None
        if cached is not None and cached.is_file():
            obs, marker_map, _, inputs = pickle.loads(cached.read_bytes())
        else:
            obs, marker_map, cfg, inputs = load(path)
            if cached is not None:
                cached.parent.mkdir(parents=True, exist_ok=True)
                cached.write_bytes(pickle.dumps((obs, marker_map, cfg, inputs)))
        t_read = time.perf_counter() - t0
        # the configuration of today's code (a cached one may predate it), plus --set
        inputs = {**inputs, "overrides": [*inputs["overrides"], *a.set]}
        cfg = engine_config(*inputs["overrides"])
        if a.map_check:
            print(f"== {name}: the target map against single views")
            print(map_consistency(obs, marker_map, cfg.moving.view_inlier_px))
        if a.residuals:
            print(f"== {name}: residual structure of the whole recording")
            print(residual_structure(obs, marker_map, cfg))
        ids = set(marker_map.ids.tolist())
        first, second, cut = split_halves(obs, ids)
        print(f"== {name}: {path} (read + detect {t_read:.0f} s), cut at {cut} ns")
        paths = []
        for half, part in (("first", first), ("second", second)):
            info = {**inputs, "half": half, "cut_ns": cut}
            print(f"{half} half, target views: {target_views(part, ids)}")
            try:
                p, dt = calibrate_half(part, marker_map, cfg, info, a.out / f"{name}_{half}.json")
            except Exception as exc:  # the baseline records engine failures instead of stopping
                print(f"{half} half: the engine failed: {type(exc).__name__}: {exc}")
                break
            print(f"{half} half solved in {dt:.0f} s")
            paths.append(p)
        if len(paths) < 2:
            continue
        (cmp,) = compare_files(paths)
        print(comparison_table([cmp]))
        tables.append(markdown(name, cmp, (target_views(first, ids), target_views(second, ids))))
    if a.markdown:
        print("\n\n".join(tables))
    return 0


if __name__ == "__main__":
    sys.exit(main())
