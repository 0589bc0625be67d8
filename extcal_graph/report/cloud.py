"""The fused point cloud: every camera's depth in the world frame, and how well the clouds agree.

Each camera's representative depth map (`CameraObservations.verify_depth_m`, confidence-filtered,
ZED convention LOW = confident) is back-projected with its ideal pinhole intrinsics, divided by the
camera's solved depth scale and moved into the world with the solved `world_from_cam`. Points are
coloured per camera (the report's palette).

Consistency is the numeric form of the check users do by eye ("do the surfaces of two cameras
coincide?"): for every camera pair and every face of the object that both see, the points of one
camera that lie on the face (within `face_tolerance_m` of its plane and inside the object's
extent) and inside the other camera's footprint on it (an in-plane neighbour within
`overlap_radius_m`) are matched to their nearest neighbour in the other camera's whole cloud.
The median of those distances (both directions pooled) is the pair's figure, in mm. It contains
the depth noise of both cameras as well as any calibration error.
"""

from __future__ import annotations

import dataclasses
import logging
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from extcal_graph.atomic import write_bytes_atomic
from extcal_graph.geometry import pinhole_pixels
from extcal_graph.graph.result import CameraResult
from extcal_graph.markers import MarkerFace, MarkerMap
from extcal_graph.observations import CameraObservations

log = logging.getLogger(__name__)

# The report's camera colours (matplotlib "tab10"), RGB in [0, 1]; camera i gets colour i % 10.
CAMERA_COLOURS = (
    (0.122, 0.467, 0.706),
    (1.000, 0.498, 0.055),
    (0.173, 0.627, 0.173),
    (0.839, 0.153, 0.157),
    (0.580, 0.404, 0.741),
    (0.549, 0.337, 0.294),
    (0.890, 0.467, 0.761),
    (0.498, 0.498, 0.498),
    (0.737, 0.741, 0.133),
    (0.090, 0.745, 0.812),
)


def camera_colour(index: int) -> tuple[float, float, float]:
    return CAMERA_COLOURS[index % len(CAMERA_COLOURS)]


NOT_FIXED = "the object is not fixed in the world frame (target.moving): no consistency"


@dataclass(frozen=True)
class CloudConfig:
    confidence_threshold: float = 50.0  # ZED convention: pixels with a confidence above are dropped
    min_depth_m: float = 0.1
    max_depth_m: float = 20.0
    apply_depth_scale: bool = True  # divide measured depth by the solved per-camera scale
    pixel_stride: int = 2  # the written cloud keeps every n-th pixel of every n-th row
    face_tolerance_m: float = 0.02  # query points: this close to a face plane
    edge_margin_m: float = 0.03  # query points: this far inside the face's edges (floor, corners)
    reference_tolerance_m: float = 0.05  # the points matched against (looser: no truncation)
    overlap_radius_m: float = 0.01  # in-plane distance that puts a point in another's footprint
    min_overlap_points: int = 200  # fewer: the pair does not overlap on that face
    max_query_points_per_face: int = 20_000  # random subsample of the query side (speed)
    seed: int = 0


@dataclass
class FacePlane:
    """A face of the object: n . x + d = 0 (n outward, world frame), with in-plane axes e1, e2."""

    name: str
    normal: np.ndarray
    offset_m: float
    e1: np.ndarray
    e2: np.ndarray


def face_planes(marker_map: MarkerMap) -> list[FacePlane]:
    """One plane per marker-map face (the plane of its tags, outward normal)."""
    out = []
    for f in marker_map.faces:
        n = f.normal
        c = f.centre_m
        e1 = f.corners_m[0, 1] - f.corners_m[0, 0]
        e1 = e1 - (e1 @ n) * n
        e1 /= np.linalg.norm(e1)
        out.append(FacePlane(f.name, n, -float(n @ c), e1, np.cross(n, e1)))
    return out


def marker_map_in_world(world: dict | None, marker_map: MarkerMap) -> MarkerMap | None:
    """The marker map in the result's world frame, from the JSON `world` block: unchanged for
    the default (marker-map) frame, moved by `world_from_map` for a ground-aligned world, None
    when the object has no fixed place in the world (target.moving: world = a camera)."""
    if not world or world.get("frame", "marker_map") == "marker_map":
        return marker_map
    if world.get("world_from_map") is None:
        return None
    W = np.asarray(world["world_from_map"], dtype=float)
    faces = [
        MarkerFace(f.name, f.ids, f.corners_m @ W[:3, :3].T + W[:3, 3]) for f in marker_map.faces
    ]
    return dataclasses.replace(marker_map, faces=faces)


def object_extent(marker_map: MarkerMap) -> tuple[np.ndarray, np.ndarray]:
    """Axis-aligned box (lo, hi) of the object in the world: all tag corners (for the box map:
    the box itself, since each face's tag lies on its face plane)."""
    pts = np.concatenate([f.corners_m.reshape(-1, 3) for f in marker_map.faces])
    return pts.min(axis=0), pts.max(axis=0)


def box_corners(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """(8, 3) corners of the axis-aligned box [lo, hi]; corner i takes hi on axis a when bit
    (2 - a) of i is set, so corners whose indices differ in one bit share an edge."""
    return np.array(
        [[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]
    )


def _dot3(points: np.ndarray, v: np.ndarray) -> np.ndarray:
    # (N, 3) @ (3,) spelled out: BLAS is slow for tall, 3-wide products on some machines
    return points[:, 0] * v[0] + points[:, 1] * v[1] + points[:, 2] * v[2]


def _back_project(
    obs: CameraObservations,
    world_from_cam: np.ndarray,
    depth_scale: float | None,
    cfg: CloudConfig,
    window: tuple[slice, slice] = (slice(None), slice(None)),
) -> np.ndarray:
    """(N, 3) world points of the valid, confident depth pixels in `window` (rows, columns;
    a step keeps every step-th pixel), in row-major order."""
    depth = obs.verify_depth_m
    if depth is None:
        return np.zeros((0, 3))
    rs, cs = (w.indices(n) for w, n in zip(window, depth.shape, strict=True))
    d = depth[slice(*rs), slice(*cs)]
    with np.errstate(invalid="ignore"):
        ok = np.isfinite(d) & (d >= cfg.min_depth_m) & (d <= cfg.max_depth_m)
        if obs.verify_confidence is not None:
            ok &= obs.verify_confidence[slice(*rs), slice(*cs)] <= cfg.confidence_threshold
    flat = np.flatnonzero(ok)
    rows, cols = np.divmod(flat, d.shape[1])
    rows = rs[0] + rs[2] * rows
    cols = cs[0] + cs[2] * cols
    z = d.reshape(-1)[flat].astype(np.float64)
    if cfg.apply_depth_scale and depth_scale is not None and depth_scale > 0:
        z /= depth_scale
    k = obs.intrinsics
    x = (cols - k.cx) * (z / k.fx)
    y = (rows - k.cy) * (z / k.fy)
    R, t = world_from_cam[:3, :3], world_from_cam[:3, 3]
    pts = np.empty((len(z), 3))
    for a in range(3):
        pts[:, a] = R[a, 0] * x + R[a, 1] * y + R[a, 2] * z + t[a]
    return pts


def object_window(
    obs: CameraObservations, world_from_cam: np.ndarray, marker_map: MarkerMap, grow_m: float
) -> tuple[slice, slice]:
    """(rows, columns): the bounding rectangle of the object's (grown) extent in the image; the
    whole image when the object is not entirely in front of the camera."""
    h, w = obs.verify_depth_m.shape
    lo, hi = object_extent(marker_map)
    box = box_corners(lo - grow_m, hi + grow_m)
    R, t = world_from_cam[:3, :3], world_from_cam[:3, 3]
    pc = (box - t) @ R
    if np.any(pc[:, 2] <= 1e-3):
        return slice(None), slice(None)
    u, v = pinhole_pixels(obs.intrinsics.K, pc).T
    c0, c1 = int(np.clip(np.floor(u.min()), 0, w)), int(np.clip(np.ceil(u.max()) + 1, 0, w))
    r0, r1 = int(np.clip(np.floor(v.min()), 0, h)), int(np.clip(np.ceil(v.max()) + 1, 0, h))
    return slice(r0, r1), slice(c0, c1)


def camera_points_world(
    obs: CameraObservations,
    world_from_cam: np.ndarray,
    depth_scale: float | None,
    cfg: CloudConfig,
) -> np.ndarray:
    """(N, 3) world points of the camera's representative depth map (valid, confident pixels;
    depth divided by the solved scale when cfg.apply_depth_scale)."""
    return _back_project(obs, world_from_cam, depth_scale, cfg)


def on_faces(
    points_world: np.ndarray,
    camera_centre_world: np.ndarray,
    faces: list[FacePlane],
    extent: tuple[np.ndarray, np.ndarray],
    normal_tol_m: float,
    inplane_margin_m: float,
) -> np.ndarray:
    """(N,) index of the face each point lies on, -1 for points off the object.

    On face f: within normal_tol_m of its plane, the face turned towards the camera, and inside
    the face's in-plane bounds (the object's extent projected on the face axes) shrunk by
    inplane_margin_m (negative: grown), which keeps the floor and the neighbouring faces out."""
    out = np.full(len(points_world), -1)
    if not len(faces) or not len(points_world):
        return out
    box = box_corners(*extent)
    best_dist = np.full(len(points_world), np.inf)
    for fi, f in enumerate(faces):
        if f.normal @ camera_centre_world + f.offset_m <= 0:
            continue  # the camera is behind this face's plane: it cannot see it
        dist = np.abs(_dot3(points_world, f.normal) + f.offset_m)
        ok = dist <= np.minimum(normal_tol_m, best_dist)
        for e in (f.e1, f.e2):
            s = _dot3(points_world, e)
            lo_e, hi_e = (box @ e).min() + inplane_margin_m, (box @ e).max() - inplane_margin_m
            ok &= (s >= lo_e) & (s <= hi_e)
        out[ok] = fi
        best_dist[ok] = dist[ok]
    return out


@dataclass(frozen=True)
class FusedCloud:
    """The fused cloud: points in the world frame (m) and their colours (RGB in [0, 1])."""

    points_world_m: np.ndarray  # (N, 3) float64
    rgb: np.ndarray  # (N, 3) float64

    def __len__(self) -> int:
        return len(self.points_world_m)


class _Trees:
    """KD-trees (SciPy, exact) of the reference points, built once per (camera, face, in-plane
    or 3D) and reused by every pair that matches against them."""

    def __init__(self) -> None:
        self._trees: dict = {}

    def nn_distance(self, key: tuple, ref: np.ndarray, query: np.ndarray) -> np.ndarray:
        """Distance from every query point to its nearest neighbour in ref."""
        if len(ref) == 0:
            return np.full(len(query), np.inf)
        tree = self._trees.get(key)
        if tree is None:
            from scipy.spatial import cKDTree

            tree = self._trees[key] = cKDTree(np.ascontiguousarray(ref, dtype=np.float64))
        dist, _ = tree.query(np.ascontiguousarray(query, dtype=np.float64), k=1)
        return np.asarray(dist, dtype=np.float64)


def _matched_distances(
    a_query: np.ndarray, b_ref: np.ndarray, b_key: tuple, face: FacePlane, cfg: CloudConfig,
    trees: _Trees,
) -> np.ndarray:  # fmt: skip
    """NN distances (m) from a's face points inside b's in-plane footprint to b's face points
    (b_key: which camera and face b_ref is, for the tree cache)."""
    basis = np.column_stack([face.e1, face.e2])
    flat = lambda p: p @ basis  # noqa: E731 - in-plane coordinates
    sel = trees.nn_distance((*b_key, "plane"), flat(b_ref), flat(a_query)) <= cfg.overlap_radius_m
    if not sel.any():
        return np.zeros(0)
    return trees.nn_distance((*b_key, "3d"), b_ref, a_query[sel])


def cloud_consistency(
    points_by_camera: dict[str, np.ndarray],
    camera_centres_world: dict[str, np.ndarray],
    marker_map: MarkerMap,
    cfg: CloudConfig,
) -> dict:
    """Per camera pair: median nearest-neighbour distance (mm) on the object faces both see,
    pooled over the faces, and per face: a shift along a face is invisible on that face, only
    the faces across it show it, so the worst face is the sharper figure."""
    faces = face_planes(marker_map)
    lo, hi = object_extent(marker_map)
    grow = cfg.reference_tolerance_m + cfg.edge_margin_m
    rng = np.random.default_rng(cfg.seed)
    names = list(points_by_camera)
    query: dict[str, dict[int, np.ndarray]] = {}
    ref: dict[str, dict[int, np.ndarray]] = {}
    for name in names:
        pts = points_by_camera[name]
        pts = pts[np.all((pts >= lo - grow) & (pts <= hi + grow), axis=1)]
        centre = camera_centres_world[name]
        q_idx = on_faces(pts, centre, faces, (lo, hi), cfg.face_tolerance_m, cfg.edge_margin_m)
        r_idx = on_faces(
            pts, centre, faces, (lo, hi), cfg.reference_tolerance_m, -cfg.edge_margin_m
        )
        query[name], ref[name] = {}, {}
        for fi in range(len(faces)):
            q = pts[q_idx == fi]
            if len(q) < cfg.min_overlap_points:
                continue
            if len(q) > cfg.max_query_points_per_face:
                q = q[rng.choice(len(q), cfg.max_query_points_per_face, replace=False)]
            query[name][fi] = q
            ref[name][fi] = pts[r_idx == fi]
    pairs = {}
    trees = _Trees()
    for i, a in enumerate(names):
        for b in names[i + 1 :]:
            per_face, dists = {}, []
            for fi in sorted(set(query[a]) & set(query[b])):
                d = np.concatenate(
                    [
                        _matched_distances(
                            query[a][fi], ref[b][fi], (b, fi), faces[fi], cfg, trees
                        ),
                        _matched_distances(
                            query[b][fi], ref[a][fi], (a, fi), faces[fi], cfg, trees
                        ),
                    ]
                )
                if len(d) < cfg.min_overlap_points:
                    continue
                dists.append(d)
                per_face[faces[fi].name] = {
                    "n_points": int(len(d)),
                    "median_nn_mm": float(1e3 * np.median(d)),
                }
            if not dists:
                continue
            d = np.concatenate(dists)
            pairs[f"{a}|{b}"] = {
                "cameras": [a, b],
                "n_points": int(len(d)),
                "median_nn_mm": float(1e3 * np.median(d)),
                "p90_nn_mm": float(1e3 * np.percentile(d, 90)),
                "max_face_median_nn_mm": max(v["median_nn_mm"] for v in per_face.values()),
                "faces": per_face,
            }
    return {
        "method": "per camera pair: median nearest-neighbour distance between the two clouds on "
        "the object faces both see (points within face_tolerance_mm of a face plane, "
        "edge_margin_mm inside its edges, within overlap_radius_mm in-plane of the other "
        "camera's points), both directions pooled; includes both cameras' depth noise",
        "face_tolerance_mm": 1e3 * cfg.face_tolerance_m,
        "edge_margin_mm": 1e3 * cfg.edge_margin_m,
        "overlap_radius_mm": 1e3 * cfg.overlap_radius_m,
        "confidence_threshold": cfg.confidence_threshold,
        "pairs": pairs,
        "max_median_nn_mm": max((p["median_nn_mm"] for p in pairs.values()), default=None),
        "max_face_median_nn_mm": max(
            (p["max_face_median_nn_mm"] for p in pairs.values()), default=None
        ),
    }


def fused_cloud(
    observations: Sequence[CameraObservations],
    results: Sequence[CameraResult],
    marker_map: MarkerMap | None,
    cfg: CloudConfig | None = None,
) -> tuple[FusedCloud, dict]:
    """(The cloud of every solved camera in the world, coloured per camera; the JSON dict with
    point counts and the per-pair consistency). Cameras without a pose or a depth map are left
    out and listed under "skipped". marker_map must be in the results' world frame
    (`marker_map_in_world`); None: no consistency (the object is not fixed in the world).
    The cloud keeps every cfg.pixel_stride-th pixel of every
    cfg.pixel_stride-th row (file size); the consistency uses every pixel around the object."""
    cfg = CloudConfig() if cfg is None else cfg
    by_name = {r.name: r for r in results}
    points: dict[str, np.ndarray] = {}
    centres: dict[str, np.ndarray] = {}
    colours: dict[str, list[float]] = {}
    skipped = {}
    out_pts, out_rgb = [], []
    grow = cfg.reference_tolerance_m + cfg.edge_margin_m  # as far out as cloud_consistency looks
    for ci, obs in enumerate(observations):
        res = by_name.get(obs.name)
        if res is None or res.world_from_cam is None:
            skipped[obs.name] = "not solved"
            continue
        if obs.verify_depth_m is None:
            skipped[obs.name] = "no depth map (recorded without depth, or a distorted image)"
            continue
        T, scale = res.world_from_cam, res.depth_scale
        # every pixel around the object (the consistency), every pixel_stride-th elsewhere
        if marker_map is not None:
            roi = object_window(obs, T, marker_map, grow)
            points[obs.name] = _back_project(obs, T, scale, cfg, roi)
        centres[obs.name] = T[:3, 3]
        colours[obs.name] = [round(c, 3) for c in camera_colour(ci)]
        step = slice(None, None, cfg.pixel_stride)
        thin = _back_project(obs, T, scale, cfg, (step, step))
        out_pts.append(thin)
        out_rgb.append(np.broadcast_to(camera_colour(ci), thin.shape))
    if out_pts:
        pcd = FusedCloud(np.concatenate(out_pts), np.concatenate(out_rgb).astype(np.float64))
    else:
        pcd = FusedCloud(np.zeros((0, 3)), np.zeros((0, 3)))
    info = {
        "n_points": int(len(pcd)),
        "points_per_camera": {n: int(len(p)) for n, p in zip(colours, out_pts, strict=True)},
        "colours": colours,
        "pixel_stride": cfg.pixel_stride,
        "depth_scale_applied": cfg.apply_depth_scale,
        "skipped": skipped,
        "consistency": (
            cloud_consistency(points, centres, marker_map, cfg)
            if marker_map is not None
            else {
                "pairs": {},
                "max_median_nn_mm": None,
                "max_face_median_nn_mm": None,
                "reason": NOT_FIXED,
            }
        ),
    }
    return pcd, info


def write_ply_atomic(pcd: FusedCloud, path: str | Path) -> Path:
    """Binary little-endian PLY (float32 x y z, uchar red green blue): temp file in the same
    folder, then rename."""
    path = Path(path)
    vertex = np.empty(
        len(pcd),
        dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("r", "u1"), ("g", "u1"), ("b", "u1")],
    )
    xyz = np.asarray(pcd.points_world_m, dtype=np.float32).reshape(-1, 3)
    rgb = np.clip(np.rint(np.asarray(pcd.rgb).reshape(-1, 3) * 255.0), 0, 255).astype(np.uint8)
    for k, name in enumerate("xyz"):
        vertex[name] = xyz[:, k]
    for k, name in enumerate("rgb"):
        vertex[name] = rgb[:, k]
    header = (
        "ply\nformat binary_little_endian 1.0\n"
        f"element vertex {len(pcd)}\n"
        "property float x\nproperty float y\nproperty float z\n"
        "property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n"
    )
    return write_bytes_atomic(path, header.encode("ascii") + vertex.tobytes(), mode=0o644)


def show_preview(pcd: FusedCloud, enabled: bool) -> bool:
    """Open an Open3D window on the cloud only when asked (output.preview=true) and a display
    exists; returns whether a window was opened. The default never opens one (nor imports
    Open3D)."""
    if not enabled:
        return False
    if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        log.warning(
            "output.preview=true but there is no display (DISPLAY / WAYLAND_DISPLAY unset): no "
            "window opened; open report.html or the PLY instead"
        )
        return False
    from extcal_graph.open3d_loader import open3d

    o3d = open3d()
    cloud = o3d.geometry.PointCloud()
    cloud.points = o3d.utility.Vector3dVector(pcd.points_world_m)
    cloud.colors = o3d.utility.Vector3dVector(pcd.rgb)
    o3d.visualization.draw_geometries([cloud], window_name="extcal-graph: fused cloud")
    return True
