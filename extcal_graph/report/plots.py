"""The report's figures as PNG bytes: rig in 3D, per-camera overlays, residual histograms,
depth-residual maps, per-camera sigmas against the gates.

Matplotlib is used through `Figure` + the Agg canvas only (never pyplot, never a GUI backend),
overlays through OpenCV: nothing here needs a display. Residuals are recomputed from the poses
given (the JSON's), over every detection of a map tag, including those the solver rejected.
"""

from __future__ import annotations

import io
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import cv2
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import to_hex
from matplotlib.figure import Figure
from mpl_toolkits.mplot3d.art3d import Poly3DCollection

from extcal_graph.camera import PinholeIntrinsics
from extcal_graph.geometry import invert_pose, project_points
from extcal_graph.markers import MarkerMap, tag_planes
from extcal_graph.observations import CameraObservations
from extcal_graph.report.cloud import (
    box_corners,
    camera_colour,
    face_planes,
    object_extent,
    object_window,
)
from extcal_graph.undistort import distort_pixels

DPI = 100


def _png(fig: Figure) -> bytes:
    FigureCanvasAgg(fig)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI)
    return buf.getvalue()


def colour_hex(index: int) -> str:
    return to_hex(camera_colour(index))


# ---------------------------------------------------------------------------------------------
# Residuals


@dataclass
class CameraResiduals:
    """Residuals of one camera at the given pose (measured - predicted)."""

    corner_px: np.ndarray  # (K, 2) every corner of every detected map tag, every frame
    depth_m: np.ndarray  # (P,) every depth sample on a map tag, every frame (scale applied)


def camera_residuals(
    obs: CameraObservations,
    world_from_cam: np.ndarray,
    depth_scale: float | None,
    marker_map: MarkerMap,
) -> CameraResiduals:
    corners_by_id = marker_map.corners_by_id()
    planes = tag_planes(corners_by_id)
    cam_from_world = invert_pose(world_from_cam)
    K = obs.intrinsics.K
    Kinv = np.linalg.inv(K)
    R, t = world_from_cam[:3, :3], world_from_cam[:3, 3]
    scale = 1.0 if depth_scale is None else float(depth_scale)
    res_c, res_d = [], []
    for f in obs.frames:
        ids = np.asarray(f.ids, dtype=int)
        uniq, counts = np.unique(ids, return_counts=True)
        single = set(uniq[counts == 1].tolist()) & set(corners_by_id)
        for i, tid in enumerate(ids):
            if int(tid) not in single:
                continue
            uv = project(K, cam_from_world, corners_by_id[int(tid)])
            res_c.append(f.corners_px[i] - uv)
        d = f.depth
        if len(d):
            sel = np.isin(d.tag_ids, list(single))
            for tid in np.unique(d.tag_ids[sel]):
                m = sel & (d.tag_ids == tid)
                n, off = planes[int(tid)]
                rays = np.column_stack([d.uv_px[m], np.ones(int(m.sum()))]) @ Kinv.T
                with np.errstate(divide="ignore", invalid="ignore"):
                    z_pred = -(n @ t + off) / ((rays @ R.T) @ n)
                res_d.append(d.depth_m[m] - scale * z_pred)
    corner = np.concatenate(res_c) if res_c else np.zeros((0, 2))
    depth = np.concatenate(res_d) if res_d else np.zeros(0)
    return CameraResiduals(corner, depth[np.isfinite(depth)])


def project(K: np.ndarray, cam_from_world: np.ndarray, points_world: np.ndarray) -> np.ndarray:
    """`project_points` without warnings for points in the camera plane (they come out inf)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        return project_points(K, cam_from_world, points_world)


# ---------------------------------------------------------------------------------------------
# The rig in 3D


@dataclass
class RigCamera:
    name: str
    world_from_cam: np.ndarray
    intrinsics: PinholeIntrinsics
    colour: str
    passed: bool


def _frustum(cam: RigCamera, depth_m: float) -> np.ndarray:
    """(5, 3): camera centre and the image corners at depth_m, in the world."""
    k = cam.intrinsics
    uv = np.array(
        [
            [-0.5, -0.5],
            [k.width - 0.5, -0.5],
            [k.width - 0.5, k.height - 0.5],
            [-0.5, k.height - 0.5],
        ]
    )
    pc = np.column_stack([(uv[:, 0] - k.cx) / k.fx, (uv[:, 1] - k.cy) / k.fy, np.ones(4)])
    pts = np.vstack([np.zeros(3), pc * depth_m])
    T = cam.world_from_cam
    return pts @ T[:3, :3].T + T[:3, 3]


def _floor_square(normal: np.ndarray, offset: float, centre: np.ndarray, half: float):
    n = normal / np.linalg.norm(normal)
    a = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(n, a)
    c = centre - (n @ centre - offset) * n  # centre projected on the plane n . x = offset
    return np.array(
        [c + half * (sa * a + sb * b) for sa, sb in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
    )


def _display_basis(up_world: np.ndarray) -> tuple[np.ndarray, list[str]]:
    """Rows (right, page-up of the top view, up) in world coordinates, and their names: the
    plots show the world with `up` vertical whatever axis it is."""
    u = np.asarray(up_world, float) / np.linalg.norm(up_world)
    for axis in np.eye(3):
        r = axis - (axis @ u) * u
        if np.linalg.norm(r) > 0.5:
            break
    r /= np.linalg.norm(r)
    basis = np.array([r, np.cross(u, r), u])
    names = []
    for row in basis:
        k = int(np.argmax(np.abs(row)))
        aligned = abs(abs(row[k]) - 1.0) < 1e-9
        names.append(("-" if row[k] < 0 else "") + "xyz"[k] if aligned else "")
    return basis, names


def rig_png(
    cameras: Sequence[RigCamera],
    marker_map: MarkerMap | None,
    floor: tuple[np.ndarray, float] | None = None,
) -> bytes:
    """3D view and top view: camera frusta with names, the object's tags and extent (when it
    has a fixed place: marker_map in the world frame, else None), the floor (normal n, offset:
    the plane n . x = offset; its normal is drawn up) and the world axes (x red, y green,
    z blue)."""
    up = np.asarray(floor[0], float) if floor is not None else np.array([0.0, 0.0, 1.0])
    B, names = _display_basis(up)
    d = lambda p: np.asarray(p, float) @ B.T  # noqa: E731 - world -> display coordinates
    centres = np.array([c.world_from_cam[:3, 3] for c in cameras]).reshape(-1, 3)
    pts = [centres, np.zeros((1, 3))]
    if marker_map is not None:
        box = box_corners(*object_extent(marker_map))
        pts.append(box)
    pts = d(np.vstack(pts))
    span = max(float(np.max(pts.max(axis=0) - pts.min(axis=0))), 0.5)
    frustum_m = 0.12 * span
    axis_m = 0.15 * span
    fig = Figure(figsize=(12, 5.6))
    fig.subplots_adjust(left=0.0, right=0.97, bottom=0.09, top=0.93, wspace=0.1)
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    top = fig.add_subplot(1, 2, 2)
    mid = 0.5 * (pts.max(axis=0) + pts.min(axis=0))
    if floor is not None:
        centre = B.T @ mid
        sq = _floor_square(np.asarray(floor[0], float), float(floor[1]), centre, 0.6 * span)
        ax.add_collection3d(
            Poly3DCollection([d(sq)], facecolor="#c8c8c8", alpha=0.25, edgecolor="#909090")
        )
    if marker_map is not None:
        quads = [d(c) for f in marker_map.faces for c in f.corners_m]
        ax.add_collection3d(
            Poly3DCollection(quads, facecolor="#404040", alpha=0.6, edgecolor="black")
        )
        for i in range(8):
            for j in range(i + 1, 8):
                if bin(i ^ j).count("1") == 1:  # box corners differing in one coordinate
                    seg = d(box[[i, j]])
                    ax.plot(*seg.T, color="#606060", lw=0.8)
                    top.plot(*seg[:, :2].T, color="#606060", lw=0.8)
        for q in quads:
            top.fill(q[:, 0], q[:, 1], color="#404040", alpha=0.35)
    for k, col in enumerate(("red", "green", "blue")):
        tip = d(np.eye(3)[k] * axis_m)
        ax.quiver(0, 0, 0, *tip, color=col, lw=2, arrow_length_ratio=0.15)
        ax.text(*(tip * 1.15), "xyz"[k], color=col)
        if np.linalg.norm(tip[:2]) > 0.3 * axis_m:  # not the (vertical) up axis
            top.annotate(
                "",
                xy=tip[:2],
                xytext=(0, 0),
                arrowprops={"arrowstyle": "->", "color": col, "lw": 2},
            )
            top.text(*(tip[:2] * 1.2), "xyz"[k], color=col)
    for cam in cameras:
        fr = d(_frustum(cam, frustum_m))
        style = "-" if cam.passed else "--"
        for i in range(1, 5):
            ax.plot(*fr[[0, i]].T, color=cam.colour, ls=style, lw=1.2)
            top.plot(*fr[[0, i], :2].T, color=cam.colour, ls=style, lw=1.0)
        ring = fr[[1, 2, 3, 4, 1]]
        ax.plot(*ring.T, color=cam.colour, ls=style, lw=1.2)
        top.plot(*ring[:, :2].T, color=cam.colour, ls=style, lw=1.0)
        label = cam.name if cam.passed else f"{cam.name} (FAIL)"
        ax.text(*fr[0], f"  {label}", color=cam.colour, fontsize=9, weight="bold")
        top.text(*fr[0, :2], f"  {label}", color=cam.colour, fontsize=9, weight="bold")
    half = 0.55 * span
    ax.set_xlim(mid[0] - half, mid[0] + half)
    ax.set_ylim(mid[1] - half, mid[1] + half)
    ax.set_zlim(mid[2] - half, mid[2] + half)
    ax.set_box_aspect((1, 1, 1))
    label = lambda k: f"{names[k] or 'display ' + 'abc'[k]} [m]"  # noqa: E731
    ax.set_xlabel(label(0))
    ax.set_ylabel(label(1))
    ax.set_zlabel(label(2))
    ax.view_init(elev=28, azim=-60)
    ax.set_title(f"rig in the world frame ({names[2] or 'floor normal'} up)")
    top.set_aspect("equal")
    top.set_xlim(mid[0] - half, mid[0] + half)
    top.set_ylim(mid[1] - half, mid[1] + half)
    top.set_xlabel(label(0))
    top.set_ylabel(label(1))
    top.grid(alpha=0.3)
    top.set_title(f"top view (looking down {names[2] or 'the floor normal'})")
    return _png(fig)


# ---------------------------------------------------------------------------------------------
# Per-camera overlays


def _bgr(image: np.ndarray) -> np.ndarray:
    img = np.asarray(image)
    if img.ndim == 2:
        return cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    if img.shape[2] == 4:
        return cv2.cvtColor(img, cv2.COLOR_BGRA2BGR)
    return img.copy()


def _fixed(p: np.ndarray) -> tuple[int, int]:
    """A point for OpenCV's drawing with shift=4 (1/16 pixel)."""
    return tuple(int(x) for x in np.rint(np.asarray(p) * 16))


def _nice(x: float) -> float:
    """The largest of 1, 2, 5 x 10^k not above x (at least 1)."""
    if x <= 1:
        return 1.0
    e = 10.0 ** np.floor(np.log10(x))
    return float(max(m * e for m in (1, 2, 5) if m * e <= x))


def overlay_png(
    obs: CameraObservations,
    world_from_cam: np.ndarray | None,
    marker_map: MarkerMap | None,
    max_width: int = 960,
) -> tuple[bytes, float] | None:
    """(PNG, magnification) of the representative image with detected corners (green circles),
    the solved projections of the map corners (red crosses) and the residuals magnified
    (yellow lines from the projection). Tags not in the map are outlined in magenta."""
    if obs.verify_image is None:
        return None
    img = _bgr(obs.verify_image)
    frame = next((f for f in obs.frames if f.frame_index == obs.verify_frame_index), None)
    # Corners live in the ideal pinhole image; a distorted recording's image is drawn on with
    # its distortion applied (needs CameraObservations.raw_intrinsics, when the collector
    # keeps the recording's intrinsics).
    raw = getattr(obs, "raw_intrinsics", None)

    def to_raw(p: np.ndarray) -> np.ndarray:
        p = np.asarray(p, float)
        if raw is None or raw.is_rectified or not np.all(np.isfinite(p)):
            return p
        return distort_pixels(p, raw)

    # crop to the detected tags (with a margin) so the corners are large enough to read
    x0, y0 = 0, 0
    if frame is not None and frame.n_tags:
        pts = to_raw(np.asarray(frame.corners_px).reshape(-1, 2))
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        pad = 0.2 * (hi - lo).max() + 40
        x0, y0 = (int(max(v, 0)) for v in np.floor(lo - pad))
        x1 = int(min(np.ceil(hi[0] + pad), img.shape[1]))
        y1 = int(min(np.ceil(hi[1] + pad), img.shape[0]))
        if (x1 - x0) < 0.9 * img.shape[1] or (y1 - y0) < 0.9 * img.shape[0]:
            img = img[y0:y1, x0:x1].copy()
        else:
            x0, y0 = 0, 0
    s = min(1.0, max_width / img.shape[1])
    if s < 1.0:
        img = cv2.resize(img, None, fx=s, fy=s, interpolation=cv2.INTER_AREA)
    corners_by_id = marker_map.corners_by_id() if marker_map is not None else None
    off = np.array([x0, y0], float)

    def to_img(p: np.ndarray) -> np.ndarray:  # full-image pixel -> drawn pixel (centres at ints)
        return (np.asarray(p) - off + 0.5) * s - 0.5

    cam_from_world = None if world_from_cam is None else invert_pose(world_from_cam)
    pairs = []
    if frame is not None:
        for i, tid in enumerate(np.asarray(frame.ids, dtype=int)):
            det = to_raw(frame.corners_px[i])
            if corners_by_id is not None and int(tid) not in corners_by_id:
                q = np.rint(to_img(det) * 16).astype(np.int32)
                cv2.polylines(img, [q], True, (255, 0, 255), 1, cv2.LINE_AA, shift=4)
                continue
            uv = np.full((4, 2), np.nan)  # no pose, or no fixed object: nothing to project
            if corners_by_id is not None and cam_from_world is not None:
                uv = to_raw(project(obs.intrinsics.K, cam_from_world, corners_by_id[int(tid)]))
            pairs.append((int(tid), det, uv))
    res = np.concatenate([d - uv for _, d, uv in pairs]) if pairs else np.zeros((0, 2))
    norms = np.linalg.norm(res, axis=1) if len(res) else np.zeros(0)
    finite = norms[np.isfinite(norms)]
    p95 = float(np.percentile(finite, 95)) if len(finite) else 0.0
    magnify = _nice(40.0 / (s * p95)) if p95 > 0 else 1.0
    r = max(3, int(round(4 * max(s, 0.5))))
    for tid, det, uv in pairs:
        centre = to_img(det.mean(axis=0))
        cv2.putText(
            img,
            str(tid),
            tuple(int(v) for v in centre),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.6,
            (0, 255, 255),
            2,
            cv2.LINE_AA,
        )
        for d, p in zip(det, uv, strict=True):
            cv2.circle(img, _fixed(to_img(d)), r * 16, (0, 200, 0), 1, cv2.LINE_AA, shift=4)
            if not np.all(np.isfinite(p)):
                continue
            a = to_img(p)
            b = a + magnify * s * (d - p)
            cv2.line(img, _fixed(a), _fixed(b), (0, 230, 255), 2, cv2.LINE_AA, shift=4)
            cv2.drawMarker(
                img,
                tuple(int(x) for x in np.rint(a)),
                (0, 0, 255),
                cv2.MARKER_CROSS,
                2 * r,
                1,
                cv2.LINE_AA,
            )
    legend = f"{obs.name} frame {obs.verify_frame_index}, residuals x{magnify:g}"
    cv2.rectangle(img, (0, 0), (img.shape[1], 24), (0, 0, 0), -1)
    cv2.putText(
        img, legend, (6, 17), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA
    )
    ok, buf = cv2.imencode(".png", img)
    if not ok:
        raise RuntimeError("OpenCV could not encode the overlay PNG")
    return buf.tobytes(), magnify


# ---------------------------------------------------------------------------------------------
# Residual histograms, depth-residual maps, sigmas


def histograms_png(residuals: Mapping[str, CameraResiduals], colours: Mapping[str, str]) -> bytes:
    """Reprojection |residual| (px) and depth residual (mm) histograms, one line per camera."""
    fig = Figure(figsize=(12, 4))
    fig.subplots_adjust(left=0.06, right=0.98, bottom=0.14, top=0.96, wspace=0.18)
    a1, a2 = fig.add_subplot(1, 2, 1), fig.add_subplot(1, 2, 2)
    norms = {n: np.linalg.norm(r.corner_px, axis=1) for n, r in residuals.items()}
    norms = {n: v[np.isfinite(v)] for n, v in norms.items()}
    all_c = np.concatenate(list(norms.values())) if norms else np.zeros(0)
    if len(all_c):
        bins = np.linspace(0.0, max(float(np.percentile(all_c, 99.5)), 1e-3), 40)
        for n, v in norms.items():
            if len(v):
                a1.hist(
                    np.minimum(v, bins[-1]),
                    bins=bins,
                    histtype="step",
                    lw=1.5,
                    color=colours[n],
                    label=f"{n} (n={len(v)})",
                )
        a1.legend(fontsize=8)
    a1.set_xlabel("reprojection residual |measured - solved| [px] (last bin: and above)")
    a1.set_ylabel("corners")
    depth_mm = {n: 1e3 * r.depth_m for n, r in residuals.items() if len(r.depth_m)}
    all_d = np.concatenate(list(depth_mm.values())) if depth_mm else np.zeros(0)
    if len(all_d):
        lim = max(float(np.percentile(np.abs(all_d), 99)), 1e-3)
        bins = np.linspace(-lim, lim, 50)
        for n, v in depth_mm.items():
            a2.hist(
                np.clip(v, -lim, lim),
                bins=bins,
                histtype="step",
                lw=1.5,
                color=colours[n],
                label=f"{n} (n={len(v)})",
            )
        a2.legend(fontsize=8)
    else:
        a2.text(0.5, 0.5, "no depth samples", ha="center", transform=a2.transAxes)
    a2.set_xlabel("depth residual measured - scale x solved Z [mm] (clipped at 99 %)")
    a2.set_ylabel("samples")
    return _png(fig)


def depth_residual_map(
    obs: CameraObservations,
    world_from_cam: np.ndarray,
    depth_scale: float | None,
    marker_map: MarkerMap,
    confidence_threshold: float = 50.0,
    step: int = 2,
) -> np.ndarray | None:
    """(H/step, W/step) measured - scale x predicted Z in metres on the object's faces (the box
    faces, not only the tags), NaN elsewhere or where depth is missing / not confident."""
    depth = obs.verify_depth_m
    if depth is None:
        return None
    k = obs.intrinsics
    out = np.full(
        (len(range(0, depth.shape[0], step)), len(range(0, depth.shape[1], step))), np.nan
    )
    # only the object's bounding rectangle in the image can hold a face (the rest stays NaN)
    win_r, win_c = object_window(obs, world_from_cam, marker_map, 0.0)
    (r0, r1, _), (c0, c1, _) = win_r.indices(depth.shape[0]), win_c.indices(depth.shape[1])
    i0, i1, j0, j1 = -(-r0 // step), -(-r1 // step), -(-c0 // step), -(-c1 // step)
    if i1 <= i0 or j1 <= j0:
        return out
    rows, cols = np.mgrid[i0 * step : r1 : step, j0 * step : c1 : step]
    z = depth[i0 * step : r1 : step, j0 * step : c1 : step].astype(np.float64)
    if obs.verify_confidence is not None:
        conf = obs.verify_confidence[i0 * step : r1 : step, j0 * step : c1 : step]
        z = np.where(conf <= confidence_threshold, z, np.nan)
    rx, ry = (cols - k.cx) / k.fx, (rows - k.cy) / k.fy  # camera ray (rx, ry, 1): s is Z
    R, t = world_from_cam[:3, :3], world_from_cam[:3, 3]
    corners = box_corners(*object_extent(marker_map))
    dot = lambda v: v[0] * rx + v[1] * ry + v[2]  # noqa: E731 - (R^T v) . ray, per pixel
    z_pred = np.full(z.shape, np.inf)
    for f in face_planes(marker_map):
        d_cam = f.normal @ t + f.offset_m  # the camera's signed distance to the plane
        if d_cam <= 0:
            continue
        with np.errstate(divide="ignore", invalid="ignore"):
            s_hit = -d_cam / dot(R.T @ f.normal)
            ok = s_hit > 0
            for e in (f.e1, f.e2):
                pe = e @ t + s_hit * dot(R.T @ e)
                ok &= (pe >= (corners @ e).min() - 1e-9) & (pe <= (corners @ e).max() + 1e-9)
        z_pred = np.where(ok & (s_hit < z_pred), s_hit, z_pred)
    scale = 1.0 if depth_scale is None else float(depth_scale)
    with np.errstate(invalid="ignore"):
        out[i0:i1, j0:j1] = np.where(
            np.isfinite(z_pred) & np.isfinite(z), z - scale * z_pred, np.nan
        )
    return out


def _lut(cmap_name: str) -> np.ndarray:
    """(256, 3) BGR uint8 lookup table of a matplotlib colormap."""
    from matplotlib import colormaps

    rgb = colormaps[cmap_name](np.linspace(0.0, 1.0, 256))[:, :3]
    return np.rint(255 * rgb[:, ::-1]).astype(np.uint8)


def depth_map_png(
    obs: CameraObservations,
    residual_m: np.ndarray,
    step: int = 2,
    width: int = 720,
    smooth_px: int = 9,
) -> bytes:
    """The residual map (cropped to the object; outliers beyond 4 robust sigmas left out, then
    the local smooth_px x smooth_px mean) over the dimmed image: blue = measured nearer than
    the solved pose predicts, red = farther; symmetric range with a colour bar."""
    mm = 1e3 * residual_m
    ok = np.isfinite(mm)
    if ok.any():  # outliers (beyond 4 robust sigmas, as in the JSON's depth RMSE) left out
        med0 = np.median(mm[ok])
        sig0 = 1.4826 * np.median(np.abs(mm[ok] - med0))
        with np.errstate(invalid="ignore"):
            ok &= np.abs(mm - med0) <= 4.0 * max(sig0, 1e-6)
    if smooth_px > 1 and ok.any():
        # normalised box filter: the local mean of the valid residuals shows a bias or a tilt
        # (a pose error) that the per-pixel depth noise hides
        ksize = (smooth_px, smooth_px)
        total = cv2.boxFilter(np.where(ok, mm, 0.0), -1, ksize, normalize=False)
        count = cv2.boxFilter(ok.astype(np.float64), -1, ksize, normalize=False)
        with np.errstate(invalid="ignore", divide="ignore"):
            mm = np.where(ok & (count >= 0.5 * smooth_px**2), total / count, np.nan)
        ok = np.isfinite(mm)
    finite = mm[ok]
    if obs.verify_image is not None:
        grey = np.asarray(obs.verify_image)
        grey = grey if grey.ndim == 2 else cv2.cvtColor(grey[..., :3], cv2.COLOR_BGR2GRAY)
        grey = grey[::step, ::step][: mm.shape[0], : mm.shape[1]]
    else:
        grey = np.full(mm.shape, 128, np.uint8)
    # a dimmed, smoothed, 16-level background: context only (and a small PNG)
    grey = cv2.GaussianBlur(grey, (0, 0), 1.5) // 16 * 16
    base = cv2.cvtColor((0.45 * grey + 0.55 * 255).astype(np.uint8), cv2.COLOR_GRAY2BGR)
    lim, med = 1.0, 0.0
    if len(finite):
        med = float(np.median(finite))
        lim = float(max(3.0 * 1.4826 * np.median(np.abs(finite - med)) + abs(med), 1.0))
        idx = np.clip(np.rint((mm[ok] + lim) / (2 * lim) * 63), 0, 63).astype(np.uint8) * 4 + 2
        base[ok] = _lut("RdBu_r")[idx]
        rows, cols = np.nonzero(ok)
        pad = 20
        r0, r1 = max(rows.min() - pad, 0), min(rows.max() + pad + 1, mm.shape[0])
        c0, c1 = max(cols.min() - pad, 0), min(cols.max() + pad + 1, mm.shape[1])
        base = base[r0:r1, c0:c1]
    f = min(width / base.shape[1], 2.0 * 480 / base.shape[0])
    base = cv2.resize(base, None, fx=f, fy=f, interpolation=cv2.INTER_NEAREST)
    h, w = base.shape[:2]
    bar_w, margin, top = 22, 70, 28
    canvas = np.full((h + top + 8, w + bar_w + margin + 12, 3), 255, np.uint8)
    canvas[top : top + h, :w] = base
    bar = _lut("RdBu_r")[np.linspace(255, 0, h).astype(int)]
    canvas[top : top + h, w + 8 : w + 8 + bar_w] = bar[:, None, :]
    font = cv2.FONT_HERSHEY_SIMPLEX
    for frac, val in ((0.0, lim), (0.5, 0.0), (1.0, -lim)):
        y = int(top + frac * (h - 1))
        cv2.putText(
            canvas,
            f"{val:+.1f} mm",
            (w + bar_w + 12, min(max(y + 5, top + 10), top + h)),
            font,
            0.45,
            (0, 0, 0),
            1,
            cv2.LINE_AA,
        )
    title = f"{obs.name}: no confident depth on the object faces"
    if len(finite):
        title = f"{obs.name}: measured - solved depth ({smooth_px}x{smooth_px} mean), "
        title += f"median {med:+.1f} mm"
    cv2.putText(canvas, title, (4, 19), font, 0.55, (0, 0, 0), 1, cv2.LINE_AA)
    ok_enc, buf = cv2.imencode(".png", canvas)
    if not ok_enc:
        raise RuntimeError("OpenCV could not encode the depth map PNG")
    return buf.tobytes()


def sigma_png(
    cameras: Mapping[str, dict], colours: Mapping[str, str], max_rot_deg: float, max_trans_mm: float
) -> bytes:
    """Per-camera 1-sigma of rotation (deg) and translation (mm) per world axis, with the gates."""
    fig = Figure(figsize=(12, 3.8))
    fig.subplots_adjust(left=0.07, right=0.98, bottom=0.09, top=0.96, wspace=0.2)
    names = list(cameras)
    for k, (key, limit, unit) in enumerate(
        (("sigma_rot_deg", max_rot_deg, "deg"), ("sigma_trans_mm", max_trans_mm, "mm"))
    ):
        ax = fig.add_subplot(1, 2, k + 1)
        x = np.arange(len(names))
        top = limit
        for a, alpha in enumerate((1.0, 0.7, 0.4)):
            vals = [float(cameras[n][key][a]) if cameras[n].get(key) else np.nan for n in names]
            top = np.nanmax([top, *vals])
            ax.bar(
                x + (a - 1) * 0.27,
                vals,
                0.25,
                color=[colours[n] for n in names],
                alpha=alpha,
                edgecolor="black",
                label="xyz"[a],
            )
        ax.axhline(limit, color="red", ls="--", label=f"gate {limit:g} {unit}")
        ax.set_xticks(x, names)
        finite = [
            float(cameras[n][key][a])
            for n in names
            for a in range(3)
            if cameras[n].get(key) and cameras[n][key][a] is not None
        ]
        ax.set_yscale("log")
        ax.set_ylim(min([limit, *finite]) / 3.0, 2.0 * top)
        ax.set_ylabel(f"{key} [{unit}], 1 sigma (log)")
        ax.legend(fontsize=8, ncol=4)
    return _png(fig)
