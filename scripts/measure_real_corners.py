#!/usr/bin/env python3
"""Measure tag-corner accuracy on real ChArUco recordings against the board's chessboard saddles.

The saddle points between the black squares (cv2.cornerSubPix, through OpenCV's CharucoDetector)
are an independent reference: per view they are undistorted, one homography board -> ideal image
is fitted to them and predicts every marker corner (views whose saddles fit worse than
--max-fit-px RMS per coordinate are skipped); each detector variant's marker corners
(undistorted the same way) are compared with that prediction. The reference's own error at a
marker corner (the saddles' fit noise carried through the homography) is estimated per corner
and subtracted in quadrature from every RMS ("RMS-ref"). Only markers found by every variant
count, so the variants see the same corners.

Input: a caliscope session folder (cam_N.mp4, camera_array.toml with each camera's K and
distortion, charuco.toml with the board), e.g. ../shared/data/caliscope_charuco_calibration.

    python3 -m uv run python scripts/measure_real_corners.py \
        ../shared/data/caliscope_charuco_calibration --every 1 --json corners.json

Prints Markdown tables: per variant (pooled and on the corners the edge fit refines / falls back
on), per camera, and breakdowns by cell size, viewing angle and blur. Errors are 2-D (radial)
pixel errors in the ideal (undistorted) image; "outward" is the mean error component along the
tag's centre -> corner direction (> 0: the tag is seen too large). Exit codes: docs/exit-codes.md.
"""

from __future__ import annotations

import argparse
import json
import sys
import tomllib
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path

import cv2
import numpy as np

from extcal_graph.atomic import write_text_atomic
from extcal_graph.camera import PinholeIntrinsics
from extcal_graph.detect import (
    DetectConfig,
    TagTracker,
    cells_across,
    detect_charuco_corners,
    detect_tags,
    quad_area,
)
from extcal_graph.errors import ExitCode
from extcal_graph.markers import charuco_spec, opencv_board
from extcal_graph.undistort import undistort_corners_px


@dataclass(frozen=True)
class Variant:
    """One detector setting: its config and a constant shift added to its corners (px)."""

    name: str
    config: DetectConfig
    shift_px: float = 0.0


def variants_for(dictionary: str) -> dict[str, Variant]:
    """The detector variants this script can compare, by name."""
    default = DetectConfig(dictionary=dictionary, refinement="edges", inverted="auto")
    base = replace(default, edge_border_correction=False)
    return {
        v.name: v
        for v in (
            Variant("edges", default),
            Variant(
                "edges-dec2026",
                replace(base, edge_gamma=1.0, edge_fallback="subpix", edge_offset_px=0.0),
            ),
            Variant("edges-g1", replace(base, edge_gamma=1.0)),
            Variant("edges-no-offset", replace(base, edge_offset_px=0.0)),
            Variant("edges-g2.2", replace(base, edge_gamma=2.2)),
            Variant("edges-auto", replace(base, edge_gamma="auto")),
            Variant("edges-border", replace(base, edge_gamma=1.0, edge_border_correction=True)),
            Variant(
                "edges-auto-border", replace(base, edge_gamma="auto", edge_border_correction=True)
            ),
            Variant("subpix", replace(base, refinement="subpix")),
            Variant("apriltag", replace(base, refinement="apriltag")),
            Variant("apriltag-0.5", replace(base, refinement="apriltag"), -0.5),
            Variant("none", replace(base, refinement="none")),
        )
    }


def variant(name: str, dictionary: str) -> Variant | None:
    """A named variant, or "edges-g<gamma>" (the edge fit without the border correction at a
    fixed edge_gamma)."""
    known = variants_for(dictionary)
    if name in known:
        return known[name]
    if name.startswith("edges-g"):
        try:
            g = float(name[len("edges-g") :])
        except ValueError:
            return None
        return Variant(name, replace(known["edges-g1"].config, edge_gamma=g))
    return None


DEFAULT_VARIANTS = ("edges", "edges-g2.2", "subpix", "apriltag", "apriltag-0.5", "none")


@dataclass(frozen=True)
class Board:
    """A ChArUco board: the OpenCV object, its spec, marker corners (id -> (4, 2) m) and
    chessboard corners (K, 2) m in the board plane."""

    board: object
    spec: object
    marker_corners_m: dict[int, np.ndarray]
    saddles_m: np.ndarray
    inverted: bool


class InputProblem(Exception):
    """A bad input: the message names the file, the problem and the fix."""


def load_board(path: Path) -> Board:
    """The board of a caliscope charuco.toml (columns, rows, square size, aruco_scale,
    dictionary)."""
    try:
        d = tomllib.loads(path.read_text())
        cols, rows = int(d["columns"]), int(d["rows"])
        if "square_size_override_cm" in d:
            square_m = float(d["square_size_override_cm"]) / 100.0
        else:
            unit = {"inch": 0.0254, "cm": 0.01, "mm": 0.001}[str(d.get("units", "inch"))]
            square_m = min(float(d["board_width"]) / cols, float(d["board_height"]) / rows) * unit
        marker_m = float(d["aruco_scale"]) * square_m
        dictionary = str(d["dictionary"])
        inverted = bool(d.get("inverted", False))
        board = opencv_board("charuco", cols, rows, marker_m, square_m, dictionary)
    except (OSError, tomllib.TOMLDecodeError, KeyError, ValueError, TypeError) as exc:
        raise InputProblem(
            f"{path}: cannot read the ChArUco board ({exc!r}); it needs columns, rows, "
            "square_size_override_cm (or board_width/height and units), aruco_scale, dictionary"
        ) from exc
    spec = charuco_spec(board, dictionary)
    obj = np.asarray(board.getObjPoints(), dtype=float).reshape(-1, 4, 3)[:, :, :2]
    ids = np.asarray(board.getIds(), dtype=int).reshape(-1)
    return Board(
        board=board,
        spec=spec,
        marker_corners_m=dict(zip(ids.tolist(), obj, strict=True)),
        saddles_m=spec.board_points_m()[:, :2],
        inverted=inverted,
    )


def load_cameras(path: Path) -> dict[int, PinholeIntrinsics]:
    """cam_id -> intrinsics from a caliscope camera_array.toml (matrix, distortions, size)."""
    try:
        d = tomllib.loads(path.read_text())
        out = {}
        for key, c in d["cameras"].items():
            k = np.asarray(c["matrix"], dtype=float)
            w, h = (int(v) for v in c["size"])
            dist = np.asarray(c["distortions"], dtype=float).reshape(5)
            out[int(key)] = PinholeIntrinsics(w, h, k[0, 0], k[1, 1], k[0, 2], k[1, 2], dist)
    except (OSError, tomllib.TOMLDecodeError, KeyError, ValueError, TypeError) as exc:
        raise InputProblem(
            f"{path}: cannot read the cameras ({exc!r}); it needs [cameras.N] tables with "
            "matrix, distortions and size (caliscope's camera_array.toml)"
        ) from exc
    return out


def video_frames(path: Path, every: int, max_frames: int | None = None) -> Iterator[np.ndarray]:
    """Grey frames 0, every, 2 every, ... of a video file."""
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise InputProblem(f"{path}: cannot open the video (is it an mp4 OpenCV can decode?)")
    i = n = 0
    try:
        while max_frames is None or n < max_frames:
            ok, frame = cap.read()
            if not ok:
                break
            if i % every == 0:
                n += 1
                yield cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
            i += 1
    finally:
        cap.release()


def _project_h(h: np.ndarray, pts: np.ndarray) -> np.ndarray:
    p = pts @ h[:2, :2].T + h[:2, 2]
    w = pts @ h[2, :2] + h[2, 2]
    return p / w[:, None]


def _h_jacobian(h: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """(2N, 8) derivatives of the projected points by the 8 free entries (h33 = 1)."""
    x, y = pts[:, 0], pts[:, 1]
    w = h[2, 0] * x + h[2, 1] * y + h[2, 2]
    u = (h[0, 0] * x + h[0, 1] * y + h[0, 2]) / w
    v = (h[1, 0] * x + h[1, 1] * y + h[1, 2]) / w
    z, o = np.zeros_like(x), np.ones_like(x)
    ju = np.stack([x, y, o, z, z, z, -u * x, -u * y], axis=1) / w[:, None]
    jv = np.stack([z, z, z, x, y, o, -v * x, -v * y], axis=1) / w[:, None]
    out = np.empty((2 * len(x), 8))
    out[0::2], out[1::2] = ju, jv
    return out


@dataclass
class Reference:
    """One view's saddle homography: board plane (m) -> ideal pixels, its covariance, fit RMS."""

    h: np.ndarray
    cov: np.ndarray  # (8, 8) of the free entries
    fit_rms_px: float  # RMS residual of the saddles per coordinate (x and y)
    n_saddles: int
    board_from_cam_normal: np.ndarray  # (3,) board normal in the camera frame
    board_points_cam: callable = field(repr=False, default=None)

    def predict(self, pts_m: np.ndarray) -> np.ndarray:
        return _project_h(self.h, pts_m)

    def variance_px2(self, pts_m: np.ndarray) -> np.ndarray:
        """Per point: trace of the 2x2 covariance of the predicted position (px^2)."""
        j = _h_jacobian(self.h, pts_m)
        c = np.einsum("ij,jk,ik->i", j, self.cov, j)
        return c[0::2] + c[1::2]


def fit_reference(
    saddles_px_ideal: np.ndarray, saddles_m: np.ndarray, intr: PinholeIntrinsics
) -> Reference | None:
    """The saddle homography (least squares on the pixel residuals) and its covariance."""
    n = len(saddles_m)
    if n < 8:
        return None
    h, _ = cv2.findHomography(saddles_m, saddles_px_ideal, 0)
    if h is None:
        return None
    h = h / h[2, 2]
    for _ in range(5):  # Gauss-Newton on the pixel residuals
        r = (saddles_px_ideal - _project_h(h, saddles_m)).reshape(-1)
        j = _h_jacobian(h, saddles_m)
        dp = np.linalg.lstsq(j, r, rcond=None)[0]
        h = h + np.append(dp, 0.0).reshape(3, 3)
    r = saddles_px_ideal - _project_h(h, saddles_m)
    j = _h_jacobian(h, saddles_m)
    dof = 2 * n - 8
    sigma2 = float(np.sum(r**2)) / dof  # per coordinate
    cov = sigma2 * np.linalg.inv(j.T @ j)
    obj3 = np.column_stack([saddles_m, np.zeros(n)])
    ok, rvec, tvec = cv2.solvePnP(obj3, saddles_px_ideal, intr.K, np.zeros(5))
    if not ok:
        return None
    rot, _ = cv2.Rodrigues(rvec)
    ref = Reference(
        h=h,
        cov=cov,
        fit_rms_px=float(np.sqrt(np.mean(r**2))),
        n_saddles=n,
        board_from_cam_normal=rot[:, 2],
    )
    ref.board_points_cam = lambda p: np.column_stack([p, np.zeros(len(p))]) @ rot.T + tvec.ravel()
    return ref


@dataclass
class Records:
    """Per matched marker corner: the view, geometry and every variant's error."""

    cam: list = field(default_factory=list)
    view: list = field(default_factory=list)
    marker: list = field(default_factory=list)
    err: list = field(default_factory=list)  # (V, 2) per corner, ideal px
    ref_var: list = field(default_factory=list)  # px^2
    outward: list = field(default_factory=list)  # (2,) unit centre -> corner
    cell_px: list = field(default_factory=list)
    view_deg: list = field(default_factory=list)
    blur_px: list = field(default_factory=list)
    refined: list = field(default_factory=list)  # the "edges" variant refined this corner
    method: list = field(default_factory=list)  # the "edges" variant's corner_method
    fit_rms: list = field(default_factory=list)
    views_used: int = 0
    views_skipped: int = 0
    gamma_by_cam: dict = field(default_factory=dict)  # "auto" variants: the tracker's estimate
    offset_by_cam: dict = field(default_factory=dict)  # likewise its edge offset, px

    def arrays(self) -> dict[str, np.ndarray]:
        return {
            k: np.asarray(getattr(self, k))
            for k in (
                "cam", "view", "marker", "err", "ref_var", "outward", "cell_px", "view_deg",
                "blur_px", "refined", "method", "fit_rms",
            )
        }  # fmt: skip


def measure_view(
    grey: np.ndarray,
    intr: PinholeIntrinsics,
    board: Board,
    variants: list[Variant],
    max_fit_px: float,
    rec: Records,
    cam: int,
    view: int,
    trackers: dict | None = None,
) -> bool:
    """Add one frame's corners to `rec`; False if the view has no usable reference.
    trackers: variant name -> TagTracker of this camera (variants with edge_gamma "auto": the
    per-camera estimate, as the pipeline's collect stage runs it)."""
    dictionary = board.spec.dictionary
    ref_cfg = DetectConfig(dictionary=dictionary, refinement="subpix", inverted="auto")
    ref_tags = detect_tags(grey, ref_cfg)
    chess = detect_charuco_corners(grey, [board.spec], ref_tags)
    if len(chess) < 8:
        return False
    sad_ideal = undistort_corners_px(chess.corners_px, intr)
    good = np.all(np.isfinite(sad_ideal), axis=1)
    ref = fit_reference(sad_ideal[good], board.saddles_m[chess.ids[good]], intr)
    if ref is None or ref.fit_rms_px > max_fit_px:
        rec.views_skipped += 1
        return False
    found = []
    for v in variants:
        if trackers is not None and v.name in trackers:
            det = trackers[v.name].detect(grey)
        else:
            det = detect_tags(grey, v.config, intrinsics=intr)
        found.append(
            {
                int(i): (c + v.shift_px, cr, s, cm)
                for i, c, cr, s, cm in zip(
                    det.ids,
                    det.corners_px,
                    det.corner_refined,
                    det.edge_sigma_px,
                    det.corner_method,
                    strict=True,
                )
            }
        )
    common = set(board.marker_corners_m)
    for f in found:
        common &= set(f)
    n_cells = cells_across(dictionary)
    default = (
        [v.name for v in variants].index("edges")
        if any(v.name == "edges" for v in variants)
        else None
    )
    for mid in sorted(common):
        obj = board.marker_corners_m[mid]
        pred = ref.predict(obj)
        var = ref.variance_px2(obj)
        errs = np.stack([undistort_corners_px(f[mid][0], intr) - pred for f in found], axis=0)
        if not np.all(np.isfinite(errs)):
            continue
        centre = pred.mean(axis=0)
        u = (pred - centre) / np.linalg.norm(pred - centre, axis=1)[:, None]
        cam_pts = ref.board_points_cam(obj)
        ray = cam_pts.mean(axis=0)
        cosv = abs(float(ref.board_from_cam_normal @ ray) / float(np.linalg.norm(ray)))
        cell = np.sqrt(quad_area(found[0][mid][0])) / n_cells
        blur = float(found[default][mid][2]) if default is not None else float("nan")
        refined = found[default][mid][1] if default is not None else np.zeros(4, dtype=bool)
        method = found[default][mid][3] if default is not None else np.full(4, -1)
        for k in range(4):
            rec.cam.append(cam)
            rec.view.append(view)
            rec.marker.append(mid)
            rec.err.append(errs[:, k])
            rec.ref_var.append(var[k])
            rec.outward.append(u[k])
            rec.cell_px.append(cell)
            rec.view_deg.append(float(np.degrees(np.arccos(min(cosv, 1.0)))))
            rec.blur_px.append(blur)
            rec.refined.append(bool(refined[k]))
            rec.method.append(int(method[k]))
            rec.fit_rms.append(ref.fit_rms_px)
    rec.views_used += 1
    return True


def measure_frames(
    frames: Iterable[tuple[int, int, np.ndarray]],
    cameras: dict[int, PinholeIntrinsics],
    board: Board,
    variants: list[Variant],
    max_fit_px: float = 0.2,
) -> Records:
    """Measure every (cam, frame index, grey image)."""
    rec = Records()
    trackers: dict[int, dict[str, TagTracker]] = {}
    for cam, idx, grey in frames:
        if cam not in trackers:
            trackers[cam] = {
                v.name: TagTracker(v.config, full_every=1, intrinsics=cameras[cam])
                for v in variants
                if "auto" in (v.config.edge_gamma, v.config.edge_offset_px)
                and v.config.refinement == "edges"
            }
        measure_view(grey, cameras[cam], board, variants, max_fit_px, rec, cam, idx, trackers[cam])
    rec.gamma_by_cam = {
        int(c): {n: float(t.gamma) for n, t in tr.items()} for c, tr in trackers.items()
    }
    rec.offset_by_cam = {
        int(c): {n: float(t.edge_offset_px) for n, t in tr.items()} for c, tr in trackers.items()
    }
    return rec


def stats(err: np.ndarray, ref_var: np.ndarray, outward: np.ndarray) -> dict:
    """RMS (2-D), RMS with the reference variance removed, median, p95, outward bias."""
    if len(err) == 0:
        return {"n": 0}
    r2 = np.sum(err**2, axis=1)
    r = np.sqrt(r2)
    return {
        "n": int(len(err)),
        "rms_px": float(np.sqrt(r2.mean())),
        "rms_minus_ref_px": float(np.sqrt(max(r2.mean() - ref_var.mean(), 0.0))),
        "ref_rms_px": float(np.sqrt(ref_var.mean())),
        "median_px": float(np.median(r)),
        "p95_px": float(np.percentile(r, 95)),
        "outward_px": float(np.mean(np.sum(err * outward, axis=1))),
        "mean_xy_px": [float(v) for v in err.mean(axis=0)],
    }


CELL_BINS = (0.0, 4.0, 5.0, 6.0, 8.0, np.inf)
ANGLE_BINS = (0.0, 30.0, 45.0, 60.0, 90.0)
BLUR_BINS = (0.0, 0.4, 0.5, 0.6, 0.8, np.inf)


def _bins(values: np.ndarray, edges: tuple) -> list[tuple[str, np.ndarray]]:
    out = []
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        label = (
            f"< {hi:g}" if lo == 0 else (f">= {lo:g}" if not np.isfinite(hi) else f"{lo:g}-{hi:g}")
        )
        out.append((label, (values >= lo) & (values < hi)))
    return out


def error_structure(err: np.ndarray, cam: np.ndarray, view: np.ndarray, marker: np.ndarray) -> dict:
    """RMS (2-D px) of the corner errors' parts: the mean of each view (camera, frame), the
    mean of each tag about its view's, and what is left within each tag (its shape: scale,
    per-edge offsets and angles). The reference's error is smooth over the board, so it sits
    in the first two; the third is the detector's (3/4 of an independent per-corner part)."""

    def group_means(e: np.ndarray, key: np.ndarray) -> np.ndarray:
        _, inv = np.unique(key, return_inverse=True)
        sums = np.zeros((inv.max() + 1, 2))
        np.add.at(sums, inv, e)
        return (sums / np.bincount(inv)[:, None])[inv]

    vkey = cam.astype(np.int64) * 1_000_000 + view
    per_view = group_means(err, vkey)
    rest = err - per_view
    per_tag = group_means(rest, vkey * 10_000 + marker)

    def rms(x: np.ndarray) -> float:
        return float(np.sqrt(np.mean(np.sum(x**2, axis=1))))

    return {
        "view_mean_rms_px": rms(per_view),
        "tag_mean_rms_px": rms(per_tag),
        "within_tag_rms_px": rms(rest - per_tag),
    }


def summarise(rec: Records, names: list[str]) -> dict:
    """Every table of the report as plain data."""
    a = rec.arrays()
    err, rv, ow = a["err"], a["ref_var"], a["outward"]
    out: dict = {
        "views": rec.views_used,
        "views_skipped_fit": rec.views_skipped,
        "corners": int(len(rv)),
        "reference_rms_px": float(np.sqrt(rv.mean())) if len(rv) else float("nan"),
        "saddle_fit_rms_px_median": float(np.median(a["fit_rms"])) if len(rv) else float("nan"),
        "refined_fraction": float(a["refined"].mean()) if len(rv) else float("nan"),
        "gamma_by_cam": rec.gamma_by_cam,
        "edge_offset_by_cam_px": rec.offset_by_cam,
        "variants": {},
    }
    if not len(rv):
        return out
    ref_mask = a["refined"]
    breakdowns = {
        "cell_px": _bins(a["cell_px"], CELL_BINS),
        "view_deg": _bins(a["view_deg"], ANGLE_BINS),
        "blur_px": _bins(np.nan_to_num(a["blur_px"], nan=-1.0), BLUR_BINS)
        + [("unknown", ~np.isfinite(a["blur_px"]))],
    }
    for vi, name in enumerate(names):
        e = err[:, vi]
        v = {
            "structure": error_structure(e, a["cam"], a["view"], a["marker"]),
            "pooled": stats(e, rv, ow),
            "refined": stats(e[ref_mask], rv[ref_mask], ow[ref_mask]),
            "fallback": stats(e[~ref_mask], rv[~ref_mask], ow[~ref_mask]),
            "per_camera": {
                int(c): stats(e[a["cam"] == c], rv[a["cam"] == c], ow[a["cam"] == c])
                for c in np.unique(a["cam"])
            },
        }
        for key, bins in breakdowns.items():
            v[key] = {
                label: {**stats(e[m], rv[m], ow[m]), "refined_fraction": _frac(ref_mask[m])}
                for label, m in bins
                if m.any()
            }
            for part, pm in (("refined", ref_mask), ("fallback", ~ref_mask)):
                v[f"{part}_by_{key}"] = {
                    label: stats(e[m & pm], rv[m & pm], ow[m & pm])
                    for label, m in bins
                    if (m & pm).any()
                }
        out["variants"][name] = v
    return out


def _frac(m: np.ndarray) -> float:
    return float(m.mean()) if len(m) else float("nan")


def _f(x: float) -> str:
    return f"{x:.3f}" if np.isfinite(x) else "-"


def markdown(summary: dict, names: list[str], detail: list[str]) -> str:
    """The report tables."""
    lines = [
        f"{summary['views']} views ({summary['views_skipped_fit']} skipped: saddle fit above the "
        f"limit), {summary['corners']} marker corners found by every variant; reference error "
        f"{_f(summary['reference_rms_px'])} px RMS (median saddle fit "
        f"{_f(summary['saddle_fit_rms_px_median'])} px); the edge fit refines "
        f"{100 * summary['refined_fraction']:.0f} % of the corners.",
        "",
        "| variant | RMS px | RMS-ref | median | p95 | outward | RMS-ref refined | "
        "RMS-ref fallback |",
        "|---|---|---|---|---|---|---|---|",
    ]
    if not summary["corners"]:
        return "\n".join(lines[:1]) + "\n"
    for n in names:
        v = summary["variants"][n]
        p = v["pooled"]
        lines.append(
            f"| {n} | {_f(p['rms_px'])} | {_f(p['rms_minus_ref_px'])} | {_f(p['median_px'])} | "
            f"{_f(p['p95_px'])} | {p['outward_px']:+.3f} | "
            f"{_f(v['refined'].get('rms_minus_ref_px', np.nan))} | "
            f"{_f(v['fallback'].get('rms_minus_ref_px', np.nan))} |"
        )
    for n in names:
        gam = {c: d[n] for c, d in summary.get("gamma_by_cam", {}).items() if n in d}
        if gam:
            lines += [
                "",
                f"{n}: edge_gamma estimated per camera (auto): "
                + ", ".join(f"cam {c} {g:.2f}" for c, g in sorted(gam.items())),
            ]
        off = {c: d[n] for c, d in summary.get("edge_offset_by_cam_px", {}).items() if n in d}
        if off and any(np.isfinite(o) for o in off.values()):
            lines += [
                "",
                f"{n}: edge offset measured per camera (auto, px): "
                + ", ".join(f"cam {c} {o:+.3f}" for c, o in sorted(off.items())),
            ]
    cams = sorted(summary["variants"][names[0]]["per_camera"])
    lines += [
        "",
        "RMS-ref px per camera:",
        "",
        "| variant | " + " | ".join(f"cam {c}" for c in cams) + " |",
    ]
    lines.append("|---|" + "---|" * len(cams))
    for n in names:
        pc = summary["variants"][n]["per_camera"]
        lines.append(f"| {n} | " + " | ".join(_f(pc[c]["rms_minus_ref_px"]) for c in cams) + " |")
    lines += [
        "",
        "Error structure (RMS px, reference error not removed): view mean, tag mean about it, "
        "within the tag:",
        "",
        "| variant | view mean | tag mean | within tag |",
        "|---|---|---|---|",
    ]
    for n in names:
        st = summary["variants"][n]["structure"]
        lines.append(
            f"| {n} | {_f(st['view_mean_rms_px'])} | {_f(st['tag_mean_rms_px'])} "
            f"| {_f(st['within_tag_rms_px'])} |"
        )
    for n in detail:
        v = summary["variants"][n]
        for key, title in (
            ("cell_px", "cell px"),
            ("view_deg", "view deg"),
            ("blur_px", "blur px"),
        ):
            lines += [
                "",
                f"{n} by {title}:",
                "",
                f"| {title} | corners | refined | RMS-ref | outward |",
                "|---|---|---|---|---|",
            ]
            for label, s in v[key].items():
                lines.append(
                    f"| {label} | {s['n']} | {100 * s['refined_fraction']:.0f} % | "
                    f"{_f(s['rms_minus_ref_px'])} | {s['outward_px']:+.3f} |"
                )
    return "\n".join(lines) + "\n"


def session_frames(
    folder: Path, cams: list[int], every: int, max_frames: int | None
) -> Iterator[tuple[int, int, np.ndarray]]:
    for cam in cams:
        path = folder / f"cam_{cam}.mp4"
        for idx, grey in enumerate(video_frames(path, every, max_frames)):
            yield cam, idx * every, grey


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument(
        "session", type=Path, help="caliscope folder: cam_N.mp4, camera_array.toml, charuco.toml"
    )
    ap.add_argument("--every", type=int, default=1, help="use every n-th frame (subsample)")
    ap.add_argument("--max-frames", type=int, default=None, help="per camera")
    ap.add_argument("--cams", type=int, nargs="+", default=None, help="default: all cameras")
    ap.add_argument(
        "--variants",
        nargs="+",
        default=list(DEFAULT_VARIANTS),
        help="of: " + ", ".join(variants_for("DICT_4X4_50")),
    )
    ap.add_argument("--detail", nargs="*", default=["edges"], help="variants with breakdown tables")
    ap.add_argument(
        "--max-fit-px", type=float, default=0.2, help="skip views whose saddle fit is worse"
    )
    ap.add_argument("--json", type=Path, default=None, help="write the statistics here")
    a = ap.parse_args(argv)
    cv2.setNumThreads(1)
    try:
        if a.every < 1:
            raise InputProblem(f"--every {a.every}: must be >= 1")
        board = load_board(a.session / "charuco.toml")
        cameras = load_cameras(a.session / "camera_array.toml")
        known = variants_for(board.spec.dictionary)
        bad = [n for n in a.variants + a.detail if variant(n, board.spec.dictionary) is None]
        if bad:
            raise InputProblem(
                f"unknown variant(s) {bad}: use {', '.join(known)} or edges-g<gamma>"
            )
        detail = [n for n in a.detail if n in a.variants]
        cams = sorted(cameras) if a.cams is None else a.cams
        missing = [
            c for c in cams if c not in cameras or not (a.session / f"cam_{c}.mp4").is_file()
        ]
        if missing:
            raise InputProblem(
                f"{a.session}: camera(s) {missing} have no cam_N.mp4 or no entry in "
                "camera_array.toml"
            )
        variants = [variant(n, board.spec.dictionary) for n in a.variants]
        rec = measure_frames(
            session_frames(a.session, cams, a.every, a.max_frames),
            cameras,
            board,
            variants,
            a.max_fit_px,
        )
    except InputProblem as exc:
        print(f"error: {exc}", file=sys.stderr)
        return int(ExitCode.INPUT)
    summary = summarise(rec, a.variants)
    print(markdown(summary, a.variants, detail), end="")
    if a.json is not None:
        write_text_atomic(a.json, json.dumps(summary, indent=1) + "\n")
    return int(ExitCode.OK) if summary["corners"] else int(ExitCode.NO_DATA)


if __name__ == "__main__":
    sys.exit(main())
