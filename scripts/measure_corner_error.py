"""Measure OpenCV ArucoDetector corner errors on the simulator against its exact true corners.

For each cornerRefinementMethod (NONE, SUBPIX, CONTOUR, APRILTAG), over the default rig and a
few seeds: mean (x, y) error, RMS and max of the corner error against the truth, and the
frame-to-frame repeatability (std of one corner across frames with fresh noise) next to the
error of that corner's mean over frames (the systematic part). Prints a Markdown table.

    uv run python scripts/measure_corner_error.py --seeds 0 1 2 --frames 5

With --geometry it instead measures the renderer itself: unblurred, noiseless renders at several
supersampling factors, corners located from the anti-aliased straight edges (sim.edgefit) against
the projected truth (how much the anti-aliasing quantisation moves an edge-fitted corner).
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace

import cv2
import numpy as np

from extcal_graph.camera import zed2i_1080p
from extcal_graph.markers import box_marker_map, tag_viewing_cos
from extcal_graph.sim import SimConfig, default_rig, make_scene, render_view, simulate_session
from extcal_graph.sim.edgefit import rendered_corner_offsets
from extcal_graph.sim.render import _dictionary_id
from extcal_graph.sim.session import session_dictionary

METHODS = {
    "NONE": cv2.aruco.CORNER_REFINE_NONE,
    "SUBPIX": cv2.aruco.CORNER_REFINE_SUBPIX,
    "CONTOUR": cv2.aruco.CORNER_REFINE_CONTOUR,
    "APRILTAG": cv2.aruco.CORNER_REFINE_APRILTAG,
}


def detector(dictionary: str, method: int) -> cv2.aruco.ArucoDetector:
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = method
    d = cv2.aruco.getPredefinedDictionary(_dictionary_id(dictionary))
    return cv2.aruco.ArucoDetector(d, params)


def measure(seeds: list[int], n_frames: int, n_cameras: int, config: SimConfig) -> dict:
    """Per method: errors (K, 2) of every matched corner of every frame, and per-corner tracks."""
    out = {m: {"err": [], "inc": [], "tracks": {}, "missed": 0, "expected": 0} for m in METHODS}
    marker_map = box_marker_map()
    corners_m = marker_map.corners_by_id()
    dictionary = session_dictionary(marker_map, config)
    detectors = {mname: detector(dictionary, mval) for mname, mval in METHODS.items()}
    for seed in seeds:
        rig = default_rig(marker_map, n_cameras=n_cameras, seed=seed)
        cfg = replace(config, seed=seed, n_frames=n_frames, with_depth=False)
        session = simulate_session(marker_map, rig, cfg)
        for stream in session.streams:
            truth = session.truth.corners_px[stream.name]
            eye = session.truth.world_from_cam[stream.name][:3, 3]
            incidence = {}
            for marker_id in truth:
                cos = tag_viewing_cos(corners_m[marker_id], eye)
                incidence[marker_id] = float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))
            for frame in stream.frames():
                for mname, det in detectors.items():
                    corners, ids, _ = det.detectMarkers(frame.image)
                    found = {}
                    if ids is not None:
                        for c, i in zip(corners, ids.ravel(), strict=True):
                            found[int(i)] = c.reshape(4, 2).astype(float)
                    rec = out[mname]
                    for marker_id, true_uv in truth.items():
                        rec["expected"] += 1
                        if marker_id not in found:
                            rec["missed"] += 1
                            continue
                        e = found[marker_id] - true_uv
                        rec["err"].append(e)
                        rec["inc"].append(np.full(4, incidence[marker_id]))
                        for k in range(4):
                            key = (seed, stream.name, marker_id, k)
                            rec["tracks"].setdefault(key, []).append(e[k])
    return out


def summarise(out: dict) -> list[dict]:
    rows = []
    for mname, rec in out.items():
        if not rec["err"]:
            rows.append({"method": mname, "n": 0})
            continue
        e = np.concatenate(rec["err"]).reshape(-1, 2)
        norm = np.linalg.norm(e, axis=1)
        tracks = [np.asarray(t) for t in rec["tracks"].values() if len(t) >= 2]
        rep = np.array([np.linalg.norm(t.std(axis=0, ddof=1)) for t in tracks])
        sys_err = np.array([np.linalg.norm(t.mean(axis=0)) for t in tracks])
        rows.append(
            {
                "method": mname,
                "n": int(e.shape[0]),
                "missed": f"{rec['missed']}/{rec['expected']}",
                "mean": e.mean(axis=0),
                "rms": float(np.sqrt(np.mean(norm**2))),
                "median": float(np.median(norm)),
                "p95": float(np.percentile(norm, 95)),
                "max": float(norm.max()),
                "repeat_rms": float(np.sqrt(np.mean(rep**2))) if rep.size else float("nan"),
                "repeat_med": float(np.median(rep)) if rep.size else float("nan"),
                "sys_rms": float(np.sqrt(np.mean(sys_err**2))) if sys_err.size else float("nan"),
                "sys_med": float(np.median(sys_err)) if sys_err.size else float("nan"),
            }
        )
    return rows


INCIDENCE_BINS = [(0.0, 50.0), (50.0, 65.0), (65.0, 75.0), (75.0, 90.0)]


def incidence_table(out: dict) -> str:
    """Corner error RMS by the tag's viewing angle (0 deg = seen head-on)."""
    head = " | ".join(f"{lo:.0f}-{hi:.0f} deg" for lo, hi in INCIDENCE_BINS)
    lines = [
        f"| cornerRefinementMethod | {head} |",
        "|---|" + "---|" * len(INCIDENCE_BINS),
    ]
    for mname, rec in out.items():
        if not rec["err"]:
            continue
        norm = np.linalg.norm(np.concatenate(rec["err"]).reshape(-1, 2), axis=1)
        inc = np.concatenate(rec["inc"])
        cells = []
        for lo, hi in INCIDENCE_BINS:
            sel = (inc >= lo) & (inc < hi)
            cells.append(
                f"{np.sqrt(np.mean(norm[sel] ** 2)):.2f} (n={sel.sum()})" if sel.any() else "-"
            )
        lines.append(f"| {mname} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def table(rows: list[dict]) -> str:
    lines = [
        "| cornerRefinementMethod | corners | tags missed | mean error (x, y) px | RMS px "
        "| median px | p95 px | max px | frame-to-frame std px, median / RMS "
        "| error of the corner's frame mean px, median / RMS |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        if r["n"] == 0:
            lines.append(f"| {r['method']} | 0 | | | | | | | | |")
            continue
        mx, my = r["mean"]
        lines.append(
            f"| {r['method']} | {r['n']} | {r['missed']} | ({mx:+.2f}, {my:+.2f}) | {r['rms']:.2f} "
            f"| {r['median']:.2f} | {r['p95']:.2f} | {r['max']:.1f} "
            f"| {r['repeat_med']:.3f} / {r['repeat_rms']:.2f} "
            f"| {r['sys_med']:.2f} / {r['sys_rms']:.2f} |"
        )
    return "\n".join(lines)


def measure_geometry(seeds: list[int], supersamples: list[int], n_cameras: int) -> str:
    """Markdown table: edge-fitted corners of unblurred renders vs the projected truth."""
    marker_map = box_marker_map()
    lines = [
        "| supersample | corners | mean offset (x, y) px | RMS px | max px |",
        "|---|---|---|---|---|",
    ]
    for n in supersamples:
        errs = []
        for seed in seeds:
            rig = default_rig(marker_map, n_cameras, seed, intrinsics=zed2i_1080p().scaled(0.5))
            cfg = SimConfig(n_frames=1, seed=seed, with_depth=False)
            truth = simulate_session(marker_map, rig, cfg).truth
            scene = make_scene(marker_map, rig, cfg)
            for cam in rig.cameras:
                view = render_view(scene, cam.intrinsics, cam.world_from_cam, supersample=n)
                errs.append(rendered_corner_offsets(view.linear, truth.corners_px[cam.name]))
        e = np.concatenate(errs)
        d = np.linalg.norm(e, axis=1)
        lines.append(
            f"| {n} | {len(d)} | ({e[:, 0].mean():+.4f}, {e[:, 1].mean():+.4f}) "
            f"| {np.sqrt(np.mean(d**2)):.3f} | {d.max():.3f} |"
        )
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--frames", type=int, default=5)
    ap.add_argument("--cameras", type=int, default=4)
    ap.add_argument("--blur", type=float, default=SimConfig.blur_sigma_px)
    ap.add_argument("--noise", type=float, default=SimConfig.noise_grey)
    ap.add_argument("--supersample", type=int, default=SimConfig.supersample)
    ap.add_argument(
        "--geometry",
        type=int,
        nargs="*",
        default=None,
        metavar="N",
        help="measure the renderer at these supersampling factors (960x540) instead",
    )
    args = ap.parse_args()
    if args.geometry is not None:
        t0 = time.perf_counter()
        table_md = measure_geometry(args.seeds, args.geometry or [1, 3, 5, 8, 12], args.cameras)
        print(
            f"seeds {args.seeds}, {args.cameras} cameras at 960x540, no blur, no noise "
            f"({time.perf_counter() - t0:.1f} s)\n"
        )
        print(table_md)
        return
    cfg = SimConfig(blur_sigma_px=args.blur, noise_grey=args.noise, supersample=args.supersample)
    t0 = time.perf_counter()
    out = measure(args.seeds, args.frames, args.cameras, cfg)
    print(
        f"seeds {args.seeds}, {args.cameras} cameras, {args.frames} frames, blur sigma "
        f"{args.blur} px, noise {args.noise} grey, supersample {args.supersample}, "
        f"OpenCV {cv2.__version__} ({time.perf_counter() - t0:.1f} s)\n"
    )
    print(table(summarise(out)))
    print("\nCorner error RMS px by the tag's viewing angle (angle between the face normal and")
    print("the direction to the camera; n = corners):\n")
    print(incidence_table(out))


if __name__ == "__main__":
    main()
