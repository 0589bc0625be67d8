"""Measure tag-corner accuracy and speed of every detection method on the simulator's default rig.

    uv run python scripts/measure_detection.py --seeds 0 1 2 3 4 5 --figures docs/figures

Prints a Markdown table (corner error against the simulator's exact projections), optionally a
speed table (--speed) and writes the before/after figures (--figures DIR). Single-threaded
OpenCV unless --threads says otherwise.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from extcal_graph.atomic import atomic_path, write_text_atomic
from extcal_graph.camera import zed2i_1080p
from extcal_graph.detect import (
    DetectConfig,
    TagTracker,
    cells_across,
    detect_tags,
    refine_corners_edges,
)
from extcal_graph.markers import box_marker_map, tag_viewing_cos
from extcal_graph.sim import SimConfig, default_rig, simulate_session
from extcal_graph.sim.realism import realism_preset

METHODS = ("none", "subpix", "contour", "apriltag", "edges")
LABELS = {
    "none": "OpenCV NONE",
    "subpix": "OpenCV SUBPIX",
    "contour": "OpenCV CONTOUR",
    "apriltag": "OpenCV APRILTAG",
    "edges": "edges (ours)",
}


@dataclass
class MethodStats:
    errors: list = field(default_factory=list)  # (4, 2) per matched tag
    angles: list = field(default_factory=list)  # viewing angle (deg) per matched tag
    refined: list = field(default_factory=list)  # (4,) bool per matched tag
    seconds: list = field(default_factory=list)  # per image
    missed: int = 0
    extra: int = 0
    repeat: list = field(default_factory=list)  # (4,) corner motion frame 0 -> frame 1
    gammas: list = field(default_factory=list)  # (true or nan, estimated) per image
    views: list = field(default_factory=list)  # (view, frame) index per matched tag


@dataclass
class View:
    seed: int
    camera: str
    images: list
    truth: dict
    view_angle_deg: dict  # tag id -> angle between the face normal and the ray to the camera
    true_gamma: float = float("nan")  # the camera's tone curve (realism real), else nan


def simulate_views(
    seeds: list[int],
    cameras: int,
    frames: int,
    scale: float,
    supersample: int | None,
    realism: str = "ideal",
) -> list[View]:
    mm = box_marker_map()
    views = []
    corners_m = mm.corners_by_id()
    for seed in seeds:
        rig = default_rig(mm, cameras, seed, intrinsics=zed2i_1080p().scaled(scale))
        kw = {} if supersample is None else {"supersample": supersample}
        sim_cfg = SimConfig(
            n_frames=frames, seed=seed, with_depth=False, realism=realism_preset(realism), **kw
        )
        session = simulate_session(mm, rig, sim_cfg)
        chain = (session.truth.realism or {}).get("cameras", {})
        for st in session.streams:
            images = [f.image for f in st.frames()]
            eye = session.truth.world_from_cam[st.name][:3, 3]
            angles = {}
            for i in session.truth.corners_px[st.name]:
                cos = tag_viewing_cos(corners_m[i], eye)
                angles[i] = float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))
            truth = session.truth.corners_px[st.name]
            gamma = chain.get(st.name, {}).get("gamma")
            views.append(View(seed, st.name, images, truth, angles, float(gamma or "nan")))
    return views


def encode_gamma(views: list[View], gamma: float) -> None:
    """Gamma-encode the (linear) simulated images in place, as a camera's ISP would."""
    lut = np.clip(np.round(255.0 * (np.arange(256) / 255.0) ** (1.0 / gamma)), 0, 255)
    for v in views:
        v.images = [lut.astype(np.uint8)[img] for img in v.images]


def measure(
    views: list[View],
    methods: list[str],
    edge_gamma: float | str = 1.0,
    border_correction: bool | None = None,
    edge_offset: float | str = 0.0,
    per_camera: bool = False,
) -> dict[str, MethodStats]:
    """Corner errors per method; border_correction None: DetectConfig's default. per_camera:
    each camera's frames through one TagTracker (full search every frame; its per-camera gamma
    and edge offset, as the pipeline's collect stage, measured once both are fixed: the
    tracker first runs over the camera's frames until they are), else detect_tags per image."""
    stats = {m: MethodStats() for m in methods}
    extra = {} if border_correction is None else {"edge_border_correction": border_correction}
    for vi, v in enumerate(views):
        for m in methods:
            cfg = DetectConfig(
                refinement=m, edge_gamma=edge_gamma, edge_offset_px=edge_offset, **extra
            )
            tracker = TagTracker(cfg, full_every=1) if per_camera else None
            for _ in range(20 if tracker is not None and m == "edges" else 0):
                if tracker.settled:
                    break
                for img in v.images:  # warm-up: until the camera's gamma and offset are fixed
                    tracker.detect(img)
            per_frame = []
            for fi, img in enumerate(v.images):
                t0 = time.process_time()
                det = detect_tags(img, cfg) if tracker is None else tracker.detect(img)
                stats[m].seconds.append(time.process_time() - t0)
                stats[m].gammas.append((v.true_gamma, float(det.edge_gamma)))
                per_frame.append(det.by_id())
                found = set(int(i) for i in det.ids)
                stats[m].missed += len(set(v.truth) - found)
                stats[m].extra += len(found - set(v.truth))
                for i, c, ok in zip(det.ids, det.corners_px, det.corner_refined, strict=True):
                    if int(i) in v.truth:
                        stats[m].errors.append(c - v.truth[int(i)])
                        stats[m].angles.append(v.view_angle_deg[int(i)])
                        stats[m].refined.append(ok)
                        stats[m].views.append((vi, fi))
            if len(per_frame) >= 2:
                for i, c in per_frame[0].items():
                    if i in per_frame[1]:
                        stats[m].repeat.append(np.linalg.norm(per_frame[1][i] - c, axis=1))
    return stats


def table(stats: dict[str, MethodStats]) -> str:
    rows = [
        "| method | corners | mean (x, y) px | RMS px | median px | p95 px | max px "
        "| frame-to-frame RMS px | refined by edges | CPU ms / image |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for m, s in stats.items():
        e = np.concatenate(s.errors).reshape(-1, 2)
        r = np.linalg.norm(e, axis=1)
        rep = np.concatenate(s.repeat) if s.repeat else np.array([np.nan])
        refined = np.concatenate(s.refined) if s.refined else np.zeros(0, bool)
        share = f"{100 * refined.mean():.0f} %" if m == "edges" else "-"
        rows.append(
            f"| {LABELS[m]} | {len(r)} | ({e[:, 0].mean():+.3f}, {e[:, 1].mean():+.3f}) "
            f"| {np.sqrt(np.mean(r**2)):.3f} | {np.median(r):.3f} | {np.percentile(r, 95):.3f} "
            f"| {r.max():.3f} | {np.sqrt(np.mean(rep**2)):.3f} | {share} "
            f"| {1000 * np.median(s.seconds):.1f} |"
        )
    missed = {m: (s.missed, s.extra) for m, s in stats.items()}
    rows.append("")
    rows.append(
        "missed / extra tags per method: "
        + ", ".join(f"{m} {a}/{b}" for m, (a, b) in missed.items())
    )
    return "\n".join(rows)


ANGLE_BINS = ((0, 50), (50, 65), (65, 75), (75, 90))


def structure_table(stats: dict[str, MethodStats]) -> str:
    """RMS (2-D px) of the errors' parts, as scripts/measure_real_corners.py splits the
    webcams': each image's mean, each tag's mean about it, what is left within the tag."""
    rows = [
        "| method | image mean | tag mean | within tag |",
        "|---|---|---|---|",
    ]
    for m, s in stats.items():
        e = np.stack(s.errors)  # (T, 4, 2)
        keys = np.array([a * 10_000 + b for a, b in s.views])
        per_view = np.zeros_like(e)
        for k in np.unique(keys):
            sel = keys == k
            per_view[sel] = e[sel].reshape(-1, 2).mean(axis=0)
        rest = e - per_view
        per_tag = rest.mean(axis=1, keepdims=True)

        def rms(x: np.ndarray) -> float:
            return float(np.sqrt(np.mean(np.sum(x.reshape(-1, 2) ** 2, axis=1))))

        per_tag_b = np.broadcast_to(per_tag, rest.shape)
        rows.append(
            f"| {LABELS[m]} | {rms(per_view):.3f} | {rms(per_tag_b):.3f} "
            f"| {rms(rest - per_tag):.3f} |"
        )
    return "\n".join(rows)


def angle_table(stats: dict[str, MethodStats]) -> str:
    """Corner RMS by the tag's viewing angle (face normal vs the direction to the camera)."""
    head = " | ".join(f"{a}-{b} deg" for a, b in ANGLE_BINS)
    rows = [f"| method | {head} |", "|---" * (len(ANGLE_BINS) + 1) + "|"]
    for m, s in stats.items():
        r = np.linalg.norm(np.stack(s.errors), axis=2)  # (tags, 4)
        ang = np.asarray(s.angles)
        cells = []
        for a, b in ANGLE_BINS:
            sel = (ang >= a) & (ang < b)
            if sel.any():
                cells.append(f"{np.sqrt(np.mean(r[sel] ** 2)):.3f} (n={4 * sel.sum()})")
            else:
                cells.append("-")
        rows.append(f"| {LABELS[m]} | " + " | ".join(cells) + " |")
    return "\n".join(rows)


def speed(views: list[View], repeats: int) -> str:
    """CPU ms per frame: full-image detection vs the TagTracker's ROI search (static scene).
    Each repeat gives every camera a fresh TagTracker over its frames, so the mean includes
    its per-camera estimates (gamma, edge offset) once per camera sequence."""
    rows = [
        "| mode | CPU ms / frame (median) | CPU ms / frame (mean) | frames / s |",
        "|---|---|---|---|",
    ]
    imgs = [img for v in views for img in v.images]
    cases = [
        ("full image, inverted=auto (2 passes), edges", DetectConfig(), None),
        (
            "full image, inverted=auto, edges, edge_gamma=1, edge_offset_px=0 (no estimates)",
            DetectConfig(edge_gamma=1.0, edge_offset_px=0.0),
            None,
        ),
        ("full image, inverted=false, edges", DetectConfig(inverted="false"), None),
        (
            "full image, inverted=false, subpix",
            DetectConfig(inverted="false", refinement="subpix"),
            None,
        ),
        ("TagTracker (ROI search, full every 30), auto, edges", DetectConfig(), 30),
        (
            "TagTracker (ROI search, full every 30), edges, edge_gamma=1, edge_offset_px=0 "
            "(no estimates)",
            DetectConfig(edge_gamma=1.0, edge_offset_px=0.0),
            30,
        ),
    ]
    for name, cfg, full_every in cases:
        times = []
        for v in views:
            for _ in range(repeats):
                tracker = TagTracker(cfg, full_every=full_every) if full_every else None
                for img in v.images:
                    t0 = time.process_time()
                    if tracker is None:
                        detect_tags(img, cfg)
                    else:
                        tracker.detect(img)
                    times.append(time.process_time() - t0)
        ms, mean = 1000 * float(np.median(times)), 1000 * float(np.mean(times))
        rows.append(f"| {name} | {ms:.1f} | {mean:.1f} | {1000 / mean:.0f} |")
    rows.append("")
    rows.append(f"({len(imgs)} images x {repeats} repeats, {imgs[0].shape[1]}x{imgs[0].shape[0]})")
    return "\n".join(rows)


def _save_figure(fig, path: Path) -> None:
    with atomic_path(path, suffix=".png", mode=0o644) as tmp:
        fig.savefig(tmp, dpi=110)


def figures(stats: dict[str, MethodStats], views: list[View], out_dir: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written = []
    # 1. Error vectors before/after, and the error distribution of every method.
    fig, axes = plt.subplots(1, 3, figsize=(13, 4.3))
    lim = 1.5
    for ax, m in zip(axes[:2], ("subpix", "edges"), strict=True):
        if m not in stats:
            continue
        e = np.concatenate(stats[m].errors).reshape(-1, 2)
        r = np.linalg.norm(e, axis=1)
        ax.scatter(e[:, 0], e[:, 1], s=6, alpha=0.6)
        ax.set_xlim(-lim, lim)
        ax.set_ylim(-lim, lim)
        ax.set_aspect("equal")
        ax.axhline(0, color="0.7", lw=0.5)
        ax.axvline(0, color="0.7", lw=0.5)
        ax.set_title(f"{LABELS[m]}: RMS {np.sqrt(np.mean(r**2)):.3f} px")
        ax.set_xlabel("corner error x (px)")
        ax.set_ylabel("corner error y (px)")
    ax = axes[2]
    for m, s in stats.items():
        r = np.sort(np.linalg.norm(np.concatenate(s.errors).reshape(-1, 2), axis=1))
        ax.plot(r, np.arange(1, len(r) + 1) / len(r), label=LABELS[m])
    ax.set_xscale("log")
    ax.set_xlabel("corner error (px)")
    ax.set_ylabel("share of corners")
    ax.axvline(0.15, color="k", ls=":", lw=0.8)
    ax.legend(fontsize=8)
    ax.set_title("error distribution (goal 0.15 px dotted)")
    fig.tight_layout()
    p = out_dir / "detection_errors.png"
    _save_figure(fig, p)
    plt.close(fig)
    written.append(p)

    # 2. Zoom on a typical corner: SUBPIX error near its 75th percentile, corner angle 60-120 deg.
    candidates = []
    cfg = DetectConfig()
    n_cells = cells_across(cfg.dictionary)
    for v in views:
        img = v.images[0]
        sub = detect_tags(img, DetectConfig(refinement="subpix"))
        for i, c in zip(sub.ids, sub.corners_px, strict=True):
            t = v.truth.get(int(i))
            if t is None:
                continue
            res = refine_corners_edges(img, c, n_cells, cfg)
            if res is None or not res.refined:
                continue
            for k in range(4):
                u, w = t[k] - t[k - 1], t[(k + 1) % 4] - t[k]
                cos = -float(u @ w) / (np.linalg.norm(u) * np.linalg.norm(w))
                if abs(cos) < 0.5:
                    candidates.append((float(np.linalg.norm(c[k] - t[k])), img, c, t, res, k))
    best = None
    if candidates:
        target = np.percentile([x[0] for x in candidates], 75)
        best = min(candidates, key=lambda x: abs(x[0] - target))
    if best is not None:
        _, img, c, t, res, k = best
        half = 12
        cx, cy = np.round(t[k]).astype(int)
        x0, y0 = cx - half, cy - half
        crop = img[y0 : y0 + 2 * half + 1, x0 : x0 + 2 * half + 1]
        fig, ax = plt.subplots(figsize=(6, 6))
        ax.imshow(
            crop, cmap="gray", extent=(x0 - 0.5, x0 + 2 * half + 0.5, y0 + 2 * half + 0.5, y0 - 0.5)
        )
        for e in ((k - 1) % 4, k):
            pts = res.edge_points_px[e]
            ax.plot(pts[:, 0], pts[:, 1], ".", color="tab:orange", ms=4)
        other = [(k - 1) % 4, (k + 1) % 4]
        for j in other:
            ax.plot(
                [res.corners_px[k][0], res.corners_px[j][0]],
                [res.corners_px[k][1], res.corners_px[j][1]],
                "-",
                color="tab:orange",
                lw=1,
            )
        ax.plot(*t[k], "g+", ms=16, mew=2, label="truth")
        ax.plot(*c[k], "rx", ms=12, mew=2, label=f"SUBPIX ({np.linalg.norm(c[k] - t[k]):.2f} px)")
        err = np.linalg.norm(res.corners_px[k] - t[k])
        ax.plot(
            *res.corners_px[k],
            "o",
            mfc="none",
            mec="tab:blue",
            ms=12,
            mew=2,
            label=f"edges ({err:.2f} px)",
        )
        ax.set_xlim(x0 - 0.5, x0 + 2 * half + 0.5)
        ax.set_ylim(y0 + 2 * half + 0.5, y0 - 0.5)
        ax.legend(loc="lower left", fontsize=9)
        ax.set_title("a typical corner: edge points (orange), fitted edges, corners")
        fig.tight_layout()
        p = out_dir / "detection_corner_zoom.png"
        _save_figure(fig, p)
        plt.close(fig)
        written.append(p)
    return written


def gamma_table(s: MethodStats) -> str:
    """The edge fit's gamma (estimated with edge_gamma=auto) against each camera's true one."""
    g = np.asarray(s.gammas, dtype=float).reshape(-1, 2)
    rel = g[:, 1] / g[:, 0] - 1.0
    return (
        f"tone curve: {len(g)} images, true gamma {g[:, 0].min():.2f}-{g[:, 0].max():.2f}; "
        f"edge fit's gamma / true - 1: median {np.median(rel):+.3f}, "
        f"RMS {np.sqrt(np.mean(rel**2)):.3f}, max |.| {np.max(np.abs(rel)):.3f}"
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4, 5])
    ap.add_argument("--cameras", type=int, default=4)
    ap.add_argument("--frames", type=int, default=2, help="frames per camera (fresh noise)")
    ap.add_argument("--scale", type=float, default=1.0, help="resolution factor of the ZED 2i")
    ap.add_argument("--supersample", type=int, default=None, help="SimConfig.supersample")
    ap.add_argument("--encode-gamma", type=float, default=None, help="gamma-encode the images")
    ap.add_argument(
        "--edge-gamma",
        type=lambda v: v if v.strip().lower() == "auto" else float(v),
        default=1.0,
        help="DetectConfig.edge_gamma (a number or auto)",
    )
    ap.add_argument(
        "--realism", choices=["ideal", "real"], default="ideal", help="SimConfig.realism preset"
    )
    ap.add_argument(
        "--border-correction",
        choices=("on", "off"),
        default=None,
        help="DetectConfig.edge_border_correction (default: its default)",
    )
    ap.add_argument(
        "--edge-offset",
        type=lambda v: v if v.strip().lower() == "auto" else float(v),
        default=0.0,
        help="DetectConfig.edge_offset_px (a number or auto; default 0: none)",
    )
    ap.add_argument(
        "--per-camera",
        action="store_true",
        help="one TagTracker per camera (its gamma and edge offset) instead of per image",
    )
    ap.add_argument("--methods", nargs="+", default=list(METHODS), choices=METHODS)
    ap.add_argument("--threads", type=int, default=1, help="cv2.setNumThreads")
    ap.add_argument("--speed", action="store_true", help="also time full vs ROI detection")
    ap.add_argument("--figures", type=Path, default=None, help="write the PNG figures here")
    ap.add_argument("--json", type=Path, default=None, help="write the raw statistics here")
    args = ap.parse_args(argv)
    cv2.setNumThreads(args.threads)
    views = simulate_views(
        args.seeds, args.cameras, args.frames, args.scale, args.supersample, args.realism
    )
    if args.encode_gamma is not None:
        encode_gamma(views, args.encode_gamma)
    border = None if args.border_correction is None else args.border_correction == "on"
    stats = measure(views, args.methods, args.edge_gamma, border, args.edge_offset, args.per_camera)
    print(table(stats))
    print()
    print(angle_table(stats))
    print()
    print(structure_table(stats))
    if args.realism != "ideal" and "edges" in stats:
        print()
        print(gamma_table(stats["edges"]))
    if args.speed:
        print()
        print(speed(views, repeats=3))
    if args.figures is not None:
        for p in figures(stats, views, args.figures):
            print(f"wrote {p}")
    if args.json is not None:
        data = {
            m: {
                "errors_px": np.concatenate(s.errors).reshape(-1, 2).tolist(),
                "seconds": s.seconds,
                "missed": s.missed,
                "extra": s.extra,
            }
            for m, s in stats.items()
        }
        write_text_atomic(args.json, json.dumps(data), mode=0o644)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
