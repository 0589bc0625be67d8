"""Exact ray casting of the calibration object, the floor it stands on and distractor prints.

The scene is a set of planar rectangles (`Panel`s: the box faces, or one rectangle per marker face
of an arbitrary map, plus distractor prints) above an infinite-looking floor disc. Each pixel covers
the area [u-0.5, u+0.5] x [v-0.5, v+0.5] (pixel centres at integer coordinates, OpenCV). A first
pass casts one ray through every pixel centre (depth, surface label, shade); pixels where the shade
or the label changes within their 5x5 neighbourhood are re-cast with n x n sub-samples over their
area and averaged (box-filter anti-aliasing). Tag cells are looked up exactly per sub-sample (no
texture filtering), so cell edges are exact geometry. Lens distortion: rays go through the
undistorted directions of the pixel coordinates, so the image is distorted like a real lens'
(pinhole: OpenCV's plumb_bob model; equidistant: cv2.fisheye's Kannala-Brandt model, pixels
whose ray is more than MAX_RAY_ANGLE_DEG off the axis show the background).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from extcal_graph.camera import LENS_EQUIDISTANT, LENS_PINHOLE, PinholeIntrinsics
from extcal_graph.geometry import invert_pose, transform_points
from extcal_graph.markers import BOX_FACE_FRAMES, MarkerMap, tag_corners_on_face

LABEL_BACKGROUND = -1
LABEL_FLOOR = 0
_NEAR_M = 1e-3
# Rays are cast as (x, y, 1): a fisheye pixel looking this far off the axis or more is background.
MAX_RAY_ANGLE_DEG = 89.5


@dataclass
class Distractor:
    """A flat spare print of tag `marker_id` (NOT part of the map) lying somewhere in the scene.

    world_from_tag: 4x4; the tag lies in its x-y plane, +z out of the printed side, x to the
    right and y up as the tag is read. size_m: side of the outer black square. The print has a
    white paper margin of `margin_frac` * size_m on every side.
    """

    marker_id: int
    world_from_tag: np.ndarray
    size_m: float
    margin_frac: float = 0.15

    def __post_init__(self) -> None:
        self.world_from_tag = np.asarray(self.world_from_tag, dtype=float).reshape(4, 4)

    def corners_world(self) -> np.ndarray:
        """TL, TR, BR, BL of the outer black square in the world (4, 3)."""
        local = tag_corners_on_face(np.zeros(3), (0.0, 0.0, 1.0), (0.0, 1.0, 0.0), self.size_m)
        return transform_points(self.world_from_tag, local)


@dataclass
class TagPrint:
    """A printed tag: corners (4, 3) TL TR BR BL of its outer black square, and its cells
    (n, n) bool, True = white, row 0 along TL->TR (cv2.aruco.generateImageMarker layout)."""

    marker_id: int
    corners_world: np.ndarray
    cells_white: np.ndarray


@dataclass
class Panel:
    """A planar rectangle centre + a*axis_u + b*axis_v, |a| <= half_u_m, |b| <= half_v_m.

    The front side (normal_world points towards the viewer) is paper of reflectance `albedo`
    carrying `tags`; the back side is plain `back_albedo`.
    """

    name: str
    centre_world: np.ndarray
    axis_u_world: np.ndarray
    axis_v_world: np.ndarray
    half_u_m: float
    half_v_m: float
    tags: list[TagPrint] = field(default_factory=list)
    albedo: float = 0.85
    back_albedo: float = 0.45
    group: str = "object"

    @property
    def normal_world(self) -> np.ndarray:
        n = np.cross(self.axis_u_world, self.axis_v_world)
        return n / np.linalg.norm(n)

    def outline_world(self, per_edge: int = 16) -> np.ndarray:
        """Points along the rectangle's boundary (4 * per_edge, 3)."""
        s = np.linspace(-1.0, 1.0, per_edge)
        one = np.ones_like(s)
        a = np.concatenate([s, one, -s, -one]) * self.half_u_m
        b = np.concatenate([-one, s, one, -s]) * self.half_v_m
        return self.centre_world + a[:, None] * self.axis_u_world + b[:, None] * self.axis_v_world


@dataclass
class Scene:
    """Everything the renderer draws. Reflectances are linear, 0..1 (1 = white paper, lit)."""

    panels: list[Panel]
    floor_normal_world: np.ndarray
    floor_offset_m: float
    floor_albedo: float = 0.40
    floor_radius_m: float = 8.0
    # (K, 4): spatial frequency (1/m) along the floor's e1, e2, phase (rad), relative amplitude.
    floor_texture: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))
    background: float = 0.22
    ink_reflectance: float = 0.05
    light_dir_world: np.ndarray = field(default_factory=lambda: np.array([0.35, -0.5, 1.0]))
    ambient: float = 0.6
    # BGR tints per surface kind, used only for colour renders.
    tint_floor: tuple[float, float, float] = (0.80, 0.95, 1.10)
    tint_background: tuple[float, float, float] = (1.05, 1.0, 0.92)
    tint_object: tuple[float, float, float] = (1.0, 1.0, 1.0)

    @property
    def label_names(self) -> list[str]:
        """Name of surface label k (0 = floor, 1 + i = panel i); -1 is the background."""
        return ["floor"] + [p.name for p in self.panels]


@dataclass
class RenderedView:
    """One camera's noiseless render.

    linear: (H, W) float32 (or (H, W, 3) BGR) 0..1, anti-aliased, before blur and noise.
    depth_z_m: (H, W) float32 true Z along the optical axis at pixel centres; +inf on background.
    label: (H, W) int16 surface hit at the pixel centre (-1 background, 0 floor, 1 + panel index).
    supersampled: (H, W) bool, pixels rendered with n x n sub-samples.
    """

    linear: np.ndarray
    depth_z_m: np.ndarray
    label: np.ndarray
    supersampled: np.ndarray
    label_names: list[str]


# ----------------------------------------------------------------------------- scene building


def marker_cells(dictionary: int | str, marker_id: int) -> np.ndarray:
    """(n, n) bool cells (True = white) of a marker, its black border included (n = bits + 2)."""
    d = cv2.aruco.getPredefinedDictionary(_dictionary_id(dictionary))
    n = int(d.markerSize) + 2
    img = cv2.aruco.generateImageMarker(d, int(marker_id), n, borderBits=1)
    return img > 127


def _dictionary_id(dictionary: int | str) -> int:
    if isinstance(dictionary, str):
        name = dictionary if dictionary.startswith("DICT_") else "DICT_" + dictionary
        if not hasattr(cv2.aruco, name):
            raise ValueError(f"unknown ArUco dictionary {dictionary!r}")
        return int(getattr(cv2.aruco, name))
    return int(dictionary)


def _unit(v: np.ndarray) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    return v / np.linalg.norm(v)


def _box_half_size(marker_map: MarkerMap) -> float | None:
    """Half side of the box if the map is a box map (faces named and placed like
    box_marker_map's), else None."""
    if not marker_map.has_face_metadata or not marker_map.faces:
        return None
    halves = []
    for f in marker_map.faces:
        if f.name not in BOX_FACE_FRAMES:
            return None
        n_expected = np.asarray(BOX_FACE_FRAMES[f.name][0])
        if float(np.dot(f.normal, n_expected)) < 0.999:
            return None
        pts = f.corners_m.reshape(-1, 3)
        halves.append(float(np.mean(pts @ n_expected)))
    if max(halves) - min(halves) > 1e-4 or min(halves) <= 0:
        return None
    return float(np.mean(halves))


def build_scene(
    marker_map: MarkerMap,
    floor_normal_world: np.ndarray,
    floor_offset_m: float,
    distractors: tuple[Distractor, ...] | list[Distractor] = (),
    dictionary: int | str = "DICT_APRILTAG_36h11",
    seed: int = 0,
) -> Scene:
    """The scene of a marker map on the floor plus distractors.

    Box maps (see `box_marker_map`) become a closed cube (so the object occludes itself); any
    other map becomes one paper rectangle per MarkerFace (its tags' extent plus a margin).
    `seed` only drives the floor's low-frequency texture.
    """
    tags_by_face: dict[str, list[TagPrint]] = {}
    for f in marker_map.faces:
        tags_by_face[f.name] = [
            TagPrint(int(i), np.asarray(c, dtype=float), marker_cells(dictionary, int(i)))
            for i, c in zip(f.ids, f.corners_m, strict=True)
        ]
    panels: list[Panel] = []
    h = _box_half_size(marker_map)
    if h is not None:
        for name, (normal, up) in BOX_FACE_FRAMES.items():
            n = np.asarray(normal, dtype=float)
            v = np.asarray(up, dtype=float)
            u = np.cross(v, n)  # "right" as seen from outside, like tag_corners_on_face
            panels.append(Panel(name, n * h, u, v, h, h, tags_by_face.get(name, [])))
    else:
        for f in marker_map.faces:
            n = f.normal
            c0 = f.corners_m[0]
            u = c0[1] - c0[0]
            u = _unit(u - np.dot(u, n) * n)
            v = np.cross(n, u)
            pts = f.corners_m.reshape(-1, 3) - f.centre_m
            a, b = pts @ u, pts @ v
            margin = 0.15 * float(np.mean(np.linalg.norm(c0[1] - c0[0])))
            centre = f.centre_m + 0.5 * (a.max() + a.min()) * u + 0.5 * (b.max() + b.min()) * v
            half_u = 0.5 * (a.max() - a.min()) + margin
            half_v = 0.5 * (b.max() - b.min()) + margin
            panels.append(Panel(f.name, centre, u, v, half_u, half_v, tags_by_face[f.name]))
    for k, d in enumerate(distractors):
        R = d.world_from_tag[:3, :3]
        half = 0.5 * d.size_m * (1.0 + 2.0 * d.margin_frac)
        tag = TagPrint(d.marker_id, d.corners_world(), marker_cells(dictionary, d.marker_id))
        panels.append(
            Panel(
                f"distractor{k}_id{d.marker_id}",
                d.world_from_tag[:3, 3].copy(),
                R[:, 0].copy(),
                R[:, 1].copy(),
                half,
                half,
                [tag],
                group="distractor",
            )
        )
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0xF100]))
    k = 4
    freq = rng.uniform(0.4, 1.5, size=k)  # cycles per metre: wavelengths 0.7-2.5 m
    ang = rng.uniform(0, 2 * np.pi, size=k)
    texture = np.column_stack(
        [freq * np.cos(ang), freq * np.sin(ang), rng.uniform(0, 2 * np.pi, k), np.full(k, 0.04)]
    )
    return Scene(
        panels=panels,
        floor_normal_world=_unit(floor_normal_world),
        floor_offset_m=float(floor_offset_m),
        floor_texture=texture,
    )


# ----------------------------------------------------------------------------- ray casting


def floor_basis(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit in-plane axes (e1, e2) of the plane with unit normal n; e1 x e2 = n."""
    a = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = _unit(a - np.dot(a, n) * n)
    return e1, np.cross(n, e1)


def _homography_to_unit_square(src_ab: np.ndarray) -> np.ndarray:
    """3x3 H with H @ (a, b, 1) ~ (s, t, 1), mapping src (TL TR BR BL) to the unit square."""
    dst = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    A = np.zeros((8, 8))
    rhs = np.zeros(8)
    for i, ((a, b), (s, t)) in enumerate(zip(src_ab, dst, strict=True)):
        A[2 * i] = [a, b, 1, 0, 0, 0, -s * a, -s * b]
        A[2 * i + 1] = [0, 0, 0, a, b, 1, -t * a, -t * b]
        rhs[2 * i], rhs[2 * i + 1] = s, t
    h = np.linalg.solve(A, rhs)
    return np.append(h, 1.0).reshape(3, 3)


def _f(v) -> tuple[float, ...]:
    """Plain Python floats (weak scalars: they keep float32 arrays float32 under NEP 50)."""
    return tuple(float(x) for x in np.asarray(v, dtype=float).reshape(-1))


def _newton_undistort(xd, yd, x, y, dist: np.ndarray, steps: int = 3):
    """Polish undistorted normalised coordinates (x, y) so that OpenCV's plumb_bob model maps
    them onto the distorted (xd, yd) to ~1e-12 (cv2.undistortPoints alone stops earlier)."""
    k1, k2, p1, p2, k3 = (list(dist) + [0.0] * 5)[:5]
    for _ in range(steps):
        r2 = x * x + y * y
        radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
        dradial = k1 + r2 * (2 * k2 + 3 * k3 * r2)  # d radial / d r2
        fx = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x) - xd
        fy = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y - yd
        jxx = radial + 2 * x * x * dradial + 2 * p1 * y + 6 * p2 * x
        jxy = 2 * x * y * dradial + 2 * p1 * x + 2 * p2 * y  # the Jacobian is symmetric
        jyy = radial + 2 * y * y * dradial + 6 * p1 * y + 2 * p2 * x
        det = jxx * jyy - jxy * jxy
        x = x - (jyy * fx - jxy * fy) / det
        y = y - (jxx * fy - jxy * fx) / det
    return x, y


def equidistant_rays(xd: np.ndarray, yd: np.ndarray, dist: np.ndarray, steps: int = 30):
    """Undistorted normalised coordinates (x, y) of distorted ones (xd, yd) under cv2.fisheye's
    model theta_d = theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6 + k4 theta^8), theta solved by
    Newton to ~1e-15 rad; NaN where theta >= MAX_RAY_ANGLE_DEG or the polynomial folds back."""
    k1, k2, k3, k4 = (float(v) for v in np.asarray(dist, dtype=float).reshape(4))
    theta_d = np.hypot(xd, yd)
    th = theta_d.copy()
    with np.errstate(over="ignore", invalid="ignore"):
        for _ in range(steps):
            t2 = th * th
            f = th * (1 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4)))) - theta_d
            df = 1 + t2 * (3 * k1 + t2 * (5 * k2 + t2 * (7 * k3 + 9 * k4 * t2)))
            th = np.clip(th - f / df, 0.0, np.pi / 2)
        ok = (th < np.radians(MAX_RAY_ANGLE_DEG)) & (df > 0) & (np.abs(f) < 1e-9)
        scale = np.where(theta_d > 1e-15, np.tan(th) / np.maximum(theta_d, 1e-300), 1.0)
    scale = np.where(ok, scale, np.nan)
    return xd * scale, yd * scale


@dataclass
class _CamPanel:
    """A panel expressed in one camera's frame, ready for vectorised intersection."""

    index: int
    normal: tuple[float, ...]
    plane_d: float  # normal . X = plane_d on the plane
    axis_u: tuple[float, ...]
    axis_v: tuple[float, ...]
    centre_u: float  # centre . axis_u
    centre_v: float
    half_u: float
    half_v: float
    tag_h: list[np.ndarray]  # per tag: H mapping (a, b) to its unit square
    tag_cells: list[np.ndarray]
    front_reflectance: float
    back_reflectance: float
    paper: float
    ink: float
    bbox: tuple[int, int, int, int] | None  # x0, x1, y0, y1 (inclusive-exclusive), None = all


class _Caster:
    """Casts rays of one camera (directions (x, y, 1) in the camera frame) into a scene."""

    def __init__(self, scene: Scene, intrinsics: PinholeIntrinsics, world_from_cam: np.ndarray):
        self.scene = scene
        self.intr = intrinsics
        cam_from_world = invert_pose(world_from_cam)
        R = cam_from_world[:3, :3]
        C = world_from_cam[:3, 3]
        self.R_cw = R
        light = _unit(scene.light_dir_world)
        amb = scene.ambient

        def lit(n_world: np.ndarray) -> float:
            return amb + (1.0 - amb) * max(0.0, float(np.dot(n_world, light)))

        # Floor.
        nf = scene.floor_normal_world
        self.floor_n = _f(R @ nf)
        self.floor_d = float(scene.floor_offset_m - np.dot(nf, C))
        e1, e2 = floor_basis(nf)
        o = scene.floor_offset_m * nf  # the floor's origin: foot of the world origin
        self.floor_e1, self.floor_e2 = _f(R @ e1), _f(R @ e2)
        self.floor_c1, self.floor_c2 = float(np.dot(C - o, e1)), float(np.dot(C - o, e2))
        self.floor_reflectance = scene.floor_albedo * lit(nf)

        self.panels: list[_CamPanel] = []
        for i, p in enumerate(scene.panels):
            n_w = p.normal_world
            c_cam = R @ (p.centre_world - C)
            u_c, v_c = R @ p.axis_u_world, R @ p.axis_v_world
            n_c = R @ n_w
            tag_h, tag_cells = [], []
            for tag in p.tags:
                rel = tag.corners_world - p.centre_world
                ab = np.column_stack([rel @ p.axis_u_world, rel @ p.axis_v_world])
                tag_h.append(_homography_to_unit_square(ab))
                tag_cells.append(tag.cells_white)
            self.panels.append(
                _CamPanel(
                    index=i,
                    normal=_f(n_c),
                    plane_d=float(np.dot(n_c, c_cam)),
                    axis_u=_f(u_c),
                    axis_v=_f(v_c),
                    centre_u=float(np.dot(c_cam, u_c)),
                    centre_v=float(np.dot(c_cam, v_c)),
                    half_u=p.half_u_m,
                    half_v=p.half_v_m,
                    tag_h=tag_h,
                    tag_cells=tag_cells,
                    front_reflectance=lit(n_w),
                    back_reflectance=p.back_albedo * lit(-n_w),
                    paper=p.albedo,
                    ink=scene.ink_reflectance,
                    bbox=self._bbox(p, cam_from_world),
                )
            )

    def _bbox(self, p: Panel, cam_from_world: np.ndarray) -> tuple[int, int, int, int] | None:
        if not self.intr.is_rectified:
            return None  # distorted projections of far-off points can fold back: no culling
        pts = transform_points(cam_from_world, p.outline_world())
        if np.any(pts[:, 2] <= _NEAR_M):
            return None
        u = self.intr.fx * pts[:, 0] / pts[:, 2] + self.intr.cx
        v = self.intr.fy * pts[:, 1] / pts[:, 2] + self.intr.cy
        x0 = int(np.clip(np.floor(u.min()) - 2, 0, self.intr.width))
        x1 = int(np.clip(np.ceil(u.max()) + 3, 0, self.intr.width))
        y0 = int(np.clip(np.floor(v.min()) - 2, 0, self.intr.height))
        y1 = int(np.clip(np.ceil(v.max()) + 3, 0, self.intr.height))
        return x0, x1, y0, y1

    def directions(self, u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Ray directions (x, y, 1) in the camera frame through pixel coordinates (u, v)."""
        intr = self.intr
        if intr.is_rectified:
            x = (np.asarray(u, dtype=np.float64) - intr.cx) / intr.fx
            y = (np.asarray(v, dtype=np.float64) - intr.cy) / intr.fy
            return x.astype(np.float32), y.astype(np.float32)
        uu, vv = np.broadcast_arrays(np.asarray(u, np.float64), np.asarray(v, np.float64))
        dist = np.asarray(intr.distortion, dtype=np.float64)
        if intr.lens not in (LENS_PINHOLE, LENS_EQUIDISTANT):
            raise ValueError(
                f"the renderer draws pinhole and equidistant lenses, not {intr.lens!r}"
            )
        if intr.lens == LENS_EQUIDISTANT:
            x, y = equidistant_rays((uu - intr.cx) / intr.fx, (vv - intr.cy) / intr.fy, dist)
            return x.astype(np.float32), y.astype(np.float32)
        pts = np.stack([uu, vv], axis=-1).reshape(-1, 1, 2)
        crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 30, 1e-10)
        und = cv2.undistortPoints(pts, intr.K, dist, criteria=crit).reshape(-1, 2)
        xd = (uu.reshape(-1) - intr.cx) / intr.fx
        yd = (vv.reshape(-1) - intr.cy) / intr.fy
        x, y = _newton_undistort(xd, yd, und[:, 0], und[:, 1], dist)
        return x.reshape(uu.shape).astype(np.float32), y.reshape(uu.shape).astype(np.float32)

    def cast(
        self, x: np.ndarray, y: np.ndarray, use_bbox: bool = False
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(Z depth, label, reflectance) of the nearest surface along rays (x, y, 1).

        With use_bbox, x must be (1, W) or (H, W) and y (H, 1) or (H, W) over the full image grid,
        and each panel is only tested inside its projected bounding box.
        """
        shape = np.broadcast_shapes(x.shape, y.shape)
        label = np.full(shape, LABEL_BACKGROUND, dtype=np.int16)

        # Floor disc.
        den = self.floor_n[0] * x + self.floor_n[1] * y + self.floor_n[2]
        with np.errstate(divide="ignore", invalid="ignore"):
            t = self.floor_d / den
        f1 = t * (self.floor_e1[0] * x + self.floor_e1[1] * y + self.floor_e1[2]) + self.floor_c1
        f2 = t * (self.floor_e2[0] * x + self.floor_e2[1] * y + self.floor_e2[2]) + self.floor_c2
        hit = (t > _NEAR_M) & (f1 * f1 + f2 * f2 <= self.scene.floor_radius_m**2)
        tex = np.full(shape, self.floor_reflectance, dtype=np.float32)
        # rays parallel to the floor give t = inf and NaN texture coordinates: never a hit
        f1 = np.where(hit, f1, 0.0)
        f2 = np.where(hit, f2, 0.0)
        for fx, fy, ph, amp in self.scene.floor_texture.tolist():
            tex += (amp * self.floor_reflectance) * np.sin(
                (2 * np.pi * fx) * f1 + (2 * np.pi * fy) * f2 + ph
            )
        best = np.where(hit, t, np.float32(np.inf))
        label[hit] = LABEL_FLOOR
        refl = np.where(hit, tex, np.float32(self.scene.background))

        for p in self.panels:
            if use_bbox and p.bbox is not None:
                x0, x1, y0, y1 = p.bbox
                if x1 <= x0 or y1 <= y0:
                    continue
                sl = (slice(y0, y1), slice(x0, x1))
                xs = x[:, x0:x1] if x.shape[0] == 1 else x[sl]
                ys = y[y0:y1, :] if y.shape[1] == 1 else y[sl]
                self._panel(p, xs, ys, best[sl], label[sl], refl[sl])
            else:
                self._panel(p, x, y, best, label, refl)
        return best, label, refl

    @staticmethod
    def _panel(p: _CamPanel, x, y, best, label, refl) -> None:
        """Intersect rays with one panel; update best/label/refl (views) in place."""
        den = p.normal[0] * x + p.normal[1] * y + p.normal[2]
        # rays parallel to the panel: t = inf, a and b NaN; the comparisons below reject them
        with np.errstate(divide="ignore", invalid="ignore"):
            t = p.plane_d / den
            a = t * (p.axis_u[0] * x + p.axis_u[1] * y + p.axis_u[2]) - p.centre_u
            b = t * (p.axis_v[0] * x + p.axis_v[1] * y + p.axis_v[2]) - p.centre_v
        hit = (t > _NEAR_M) & (t < best) & (np.abs(a) <= p.half_u) & (np.abs(b) <= p.half_v)
        if not np.any(hit):
            return
        a, b, front = a[hit], b[hit], den[hit] < 0.0
        r = np.full(a.shape, p.paper, dtype=np.float32)
        for H, cells in zip(p.tag_h, p.tag_cells, strict=True):
            h = _f(H)
            w = h[6] * a + h[7] * b + h[8]
            s = (h[0] * a + h[1] * b + h[2]) / w
            q = (h[3] * a + h[4] * b + h[5]) / w
            inside = (s >= 0.0) & (s < 1.0) & (q >= 0.0) & (q < 1.0)
            n = cells.shape[0]
            col = np.clip((s[inside] * n).astype(np.int64), 0, n - 1)
            row = np.clip((q[inside] * n).astype(np.int64), 0, n - 1)
            r[inside] = np.where(cells[row, col], p.paper, p.ink)
        r = np.where(front, r * p.front_reflectance, np.float32(p.back_reflectance))
        best[hit] = t[hit]
        label[hit] = p.index + 1
        refl[hit] = r


def _tint_table(scene: Scene) -> np.ndarray:
    """(n_labels + 1, 3) BGR tint; row 0 = background, row 1 = floor, 2.. = panels."""
    rows = [scene.tint_background, scene.tint_floor] + [scene.tint_object] * len(scene.panels)
    return np.asarray(rows, dtype=np.float32)


def sample_offsets(n: int) -> tuple[np.ndarray, np.ndarray]:
    """(du, dv) offsets (n*n,) of a pixel's sub-samples from its centre: the regular n x n grid
    over the pixel's area (symmetric, so it adds no bias to edge positions)."""
    off = (np.arange(n) + 0.5) / n - 0.5
    du, dv = np.meshgrid(off, off)
    return du.ravel(), dv.ravel()


# n of the n x n anti-aliasing sub-samples per edge pixel when the caller gives none, by lens.
# Pinhole: 3 (0.09 px RMS edge-pixel error, scripts/measure_render_aa.py). Equidistant: 7. The
# per-pixel error is the same at every off-axis angle (1/n coverage steps), but a fisheye's tags
# are a few pixels per cell, so an edge fit averages few pixels and the error repeats in every
# frame; at 3 it made the fisheye rig's sigmas over-confident (worst 4.7 sigma), at 7 they are
# honest (docs/simulator.md "Fisheye lenses").
SUPERSAMPLE_BY_LENS = {LENS_PINHOLE: 3, LENS_EQUIDISTANT: 7}


def default_supersample(intrinsics: PinholeIntrinsics) -> int:
    """The renderer's anti-aliasing n for this lens when none is given (SUPERSAMPLE_BY_LENS)."""
    return SUPERSAMPLE_BY_LENS.get(intrinsics.lens, SUPERSAMPLE_BY_LENS[LENS_PINHOLE])


def render_view(
    scene: Scene,
    intrinsics: PinholeIntrinsics,
    world_from_cam: np.ndarray,
    supersample: int | None = None,
    color: bool = False,
    edge_threshold: float = 0.01,
) -> RenderedView:
    """Ray-cast one camera: anti-aliased linear image, true Z at pixel centres, surface labels.

    supersample: n for the n x n sub-samples of pixels near an edge (1 = no anti-aliasing;
    None = chosen from the lens, default_supersample).
    edge_threshold: reflectance change in a pixel's 3x3 neighbourhood that marks it as an edge.
    """
    if supersample is None:
        supersample = default_supersample(intrinsics)
    if supersample < 1:
        raise ValueError("supersample must be >= 1")
    caster = _Caster(scene, intrinsics, np.asarray(world_from_cam, dtype=float))
    H, W = intrinsics.height, intrinsics.width
    u = np.arange(W, dtype=np.float64)[None, :]
    v = np.arange(H, dtype=np.float64)[:, None]
    if intrinsics.is_rectified:
        x, y = caster.directions(u, v)
    else:
        x, y = caster.directions(np.broadcast_to(u, (H, W)), np.broadcast_to(v, (H, W)))
    z, label, refl = caster.cast(x, y, use_bbox=True)

    refl32 = refl.astype(np.float32)
    k3 = np.ones((3, 3), np.uint8)
    edge = cv2.dilate(refl32, k3) - cv2.erode(refl32, k3)
    lab_max, lab_min = cv2.dilate(label, k3), cv2.erode(label, k3)
    # The floor's texture is smooth: only label changes need anti-aliasing there.
    edge = ((edge > edge_threshold) & (lab_max > LABEL_FLOOR)) | (lab_max != lab_min)
    edge = cv2.dilate(edge.astype(np.uint8), k3) > 0
    if supersample == 1:
        edge[:] = False

    tints = _tint_table(scene)
    if color:
        linear = refl32[..., None] * tints[label + 1]
    else:
        linear = refl32.copy()
    vs, us = np.nonzero(edge)
    if vs.size:
        du, dv = sample_offsets(supersample)
        su = us[:, None].astype(np.float64) + du.reshape(1, -1)
        sv = vs[:, None].astype(np.float64) + dv.reshape(1, -1)
        # Chunk to bound memory on very large edge sets.
        chunk = max(1, 400_000 // (supersample * supersample))
        for start in range(0, vs.size, chunk):
            sl = slice(start, start + chunk)
            sx, sy = caster.directions(su[sl], sv[sl])
            _, slab, srefl = caster.cast(sx, sy)
            if color:
                val = (srefl[..., None] * tints[slab + 1]).mean(axis=1)
                linear[vs[sl], us[sl]] = val
            else:
                linear[vs[sl], us[sl]] = srefl.mean(axis=1)
    depth = np.where(label >= 0, z, np.inf).astype(np.float32)
    return RenderedView(
        linear=np.clip(linear, 0.0, 1.0).astype(np.float32),
        depth_z_m=depth,
        label=label,
        supersampled=edge,
        label_names=scene.label_names,
    )


def cast_pixels(
    scene: Scene, intrinsics: PinholeIntrinsics, world_from_cam: np.ndarray, uv_px: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(Z depth (N,), label (N,)) of the nearest surface at arbitrary pixel coordinates (N, 2)."""
    caster = _Caster(scene, intrinsics, np.asarray(world_from_cam, dtype=float))
    uv = np.asarray(uv_px, dtype=np.float64).reshape(-1, 2)
    x, y = caster.directions(uv[:, 0], uv[:, 1])
    z, label, _ = caster.cast(x, y)
    return z, label
