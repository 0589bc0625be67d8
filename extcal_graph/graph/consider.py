"""Consider covariances: what errors of quantities the graph holds fixed (intrinsics, tag
placement on the object) do to the camera poses (the Schmidt / consider covariance).

For a fixed parameter p with stated sigma s_p the pose estimate moves by S_p dp, S_p =
d(estimate)/dp at the optimum. The graph's measurement factors are rebuilt with p moved by
+- h (h = min(s_p, 0.5 px or 0.1 mm / 0.1 mrad)) and re-solved from the solution
(Levenberg-Marquardt, a few iterations):

    S_p s_p = (x(p + h) - x(p - h)) s_p / 2h      (tangent of each camera pose, body frame)

and the pose covariance grows by sum_p (S_p s_p)(S_p s_p)^T (independent parameters). A
camera's fx and fy are one parameter, the focal scale (both moved by their sigmas together):
a calibration's focal error is one error of the focal length, the pixel aspect ratio is fixed. A
single Gauss-Newton step was tried first: on the simulator it disagreed with the re-solve by
10 % (fx) to several times (cx), so the re-solve it is. The rebuilt graph holds the floor
factors (`extra_factors`) too: the floor pins a camera's height and tilt, which changes what an
intrinsics error does to it.
docs/method.md ("Error budget") and docs/accuracy.md give the figures.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import gtsam
import numpy as np

from extcal_graph.camera import IntrinsicsSigma, PinholeIntrinsics
from extcal_graph.errors import ConfigError
from extcal_graph.graph import keys
from extcal_graph.graph.marginals import CameraMarginal, world_axis_sigmas
from extcal_graph.graph.measurements import CornerMeasurements, DepthMeasurements
from extcal_graph.markers import MarkerMap

TREATMENTS = ("considered", "fixed")
MAP_TREATMENTS = ("auto", "considered", "fixed")


@dataclass(frozen=True)
class ConsiderConfig:
    """consider.*: which fixed inputs enter the covariance, and their stated sigmas."""

    intrinsics: str = "considered"  # considered | fixed (taken as exact)
    sigma_f_rel: float | None = None  # all cameras: relative sigma of fx, fy (None: per source)
    sigma_c_px: float | None = None  # all cameras: sigma of cx, cy in px (None: per source)
    # tag placement on the object: auto (considered for a moving target's hand-built map,
    # else fixed) | considered | fixed
    map: str = "auto"
    tag_sigma_mm: float | None = None  # per tag and axis (None: the map's entry or its default)
    tag_sigma_deg: float | None = None  # per tag and axis (None: the map's entry or default)

    def __post_init__(self) -> None:
        for key, allowed in (("intrinsics", TREATMENTS), ("map", MAP_TREATMENTS)):
            if getattr(self, key) not in allowed:
                raise ConfigError(
                    None,
                    f"consider.{key}={getattr(self, key)!r} is unknown",
                    f"use {' or '.join(allowed)} (docs/configuration.md)",
                )
        for key in ("sigma_f_rel", "sigma_c_px", "tag_sigma_mm", "tag_sigma_deg"):
            v = getattr(self, key)
            if v is not None and not (math.isfinite(v) and v >= 0):
                raise ConfigError(
                    None, f"consider.{key}={v} is not a sigma", "give a number >= 0 or null"
                )


@dataclass(frozen=True)
class MapSigma:
    """Stated placement error of every tag of the map (per axis, about the tag's centre)."""

    tag_sigma_mm: float
    tag_sigma_deg: float
    origin: str  # where the figure comes from: config | map metadata | default for the kind


@dataclass
class ConsiderInfo:
    """What one camera's covariance holds besides the measurement noise (for the JSON)."""

    intrinsics_treatment: str
    intrinsics_sigma: IntrinsicsSigma | None
    map_treatment: str
    map_sigma: MapSigma | None
    covariance_without: np.ndarray | None = None  # 6x6 body frame, measurement noise only
    covariance_intrinsics: np.ndarray | None = None  # 6x6, the intrinsics' part
    covariance_map: np.ndarray | None = None  # 6x6, the tag placement's part
    # per considered parameter: this camera's one-sigma shift (tangent of world_from_cam, body
    # frame, [rx ry rz tx ty tz] rad / m); two results sharing the parameter compare with these
    shifts: dict[str, np.ndarray] = field(default_factory=dict)


@dataclass(frozen=True)
class ConsiderParameter:
    """One fixed scalar: `factors(delta)` is the measurement graph with it moved by delta, and
    the values to start its re-solve from (the solution's, with the graph's own point keys)."""

    name: str
    sigma: float
    group: str  # "intrinsics" | "map"
    factors: Callable[[float], tuple[gtsam.NonlinearFactorGraph, gtsam.Values]]
    step: float  # largest finite-difference step (units of the parameter)


@dataclass
class ConsiderResult:
    """Per parameter the joint pose shift of one sigma; per camera the summed covariances."""

    shift: dict[str, dict[int, np.ndarray]] = field(default_factory=dict)  # name -> cam -> (6,)
    covariance: dict[str, dict[int, np.ndarray]] = field(default_factory=dict)  # group -> cam


# Tag placement defaults (per tag and axis): a box glued by hand, a printed board (one sheet).
BOX_TAG_SIGMA = (0.5, 0.1)  # mm, deg
BOARD_TAG_SIGMA = (0.1, 0.02)  # mm, deg


def is_printed(marker_map: MarkerMap) -> bool:
    """One face or a ChArUco board: one printed sheet (else a hand-built object)."""
    return len(marker_map.faces) <= 1 or bool(marker_map.charuco)


def map_sigma(marker_map: MarkerMap, cfg: ConsiderConfig) -> MapSigma:
    """The tag placement sigma: the config's, else the map's metadata entry, else the default
    of its kind (one face or a ChArUco board: printed; several faces: a hand-built box)."""
    printed = is_printed(marker_map)
    mm, deg = BOARD_TAG_SIGMA if printed else BOX_TAG_SIGMA
    origin = "default for a printed board" if printed else "default for a hand-built box"
    if marker_map.tag_sigma_mm is not None or marker_map.tag_sigma_deg is not None:
        origin = "marker map metadata"
        mm = marker_map.tag_sigma_mm if marker_map.tag_sigma_mm is not None else mm
        deg = marker_map.tag_sigma_deg if marker_map.tag_sigma_deg is not None else deg
    if cfg.tag_sigma_mm is not None or cfg.tag_sigma_deg is not None:
        origin = "config"
        mm = cfg.tag_sigma_mm if cfg.tag_sigma_mm is not None else mm
        deg = cfg.tag_sigma_deg if cfg.tag_sigma_deg is not None else deg
    return MapSigma(float(mm), float(deg), origin)


def camera_intrinsics_sigma(
    intr: PinholeIntrinsics, stated: IntrinsicsSigma | None, cfg: ConsiderConfig
) -> IntrinsicsSigma:
    """The sigma a camera's intrinsics get: the config's override, else what the source
    stated, else the default for an unknown source (camera.DEFAULT_INTRINSICS_SIGMA)."""
    base = stated if stated is not None else IntrinsicsSigma.default(intr, "none")
    f_rel = cfg.sigma_f_rel
    return IntrinsicsSigma(
        fx_px=base.fx_px if f_rel is None else f_rel * intr.fx,
        fy_px=base.fy_px if f_rel is None else f_rel * intr.fy,
        cx_px=base.cx_px if cfg.sigma_c_px is None else cfg.sigma_c_px,
        cy_px=base.cy_px if cfg.sigma_c_px is None else cfg.sigma_c_px,
        origin=base.origin if f_rel is None and cfg.sigma_c_px is None else "config",
    )


def perturbed_intrinsics(intr: PinholeIntrinsics, which: str, delta: float) -> PinholeIntrinsics:
    """`intr` with one of fx, fy, cx, cy moved by delta px."""
    if which not in ("fx", "fy", "cx", "cy"):
        raise ValueError(f"{which!r} is not one of fx, fy, cx, cy")
    return dataclasses.replace(intr, **{which: getattr(intr, which) + delta})  # keeps the lens


def _resolve(graph: gtsam.NonlinearFactorGraph, start: gtsam.Values) -> gtsam.Values:
    """Levenberg-Marquardt from `start` (the solution: a few iterations), tight tolerances."""
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(10)
    params.setRelativeErrorTol(1e-10)
    params.setAbsoluteErrorTol(1e-15)
    return gtsam.LevenbergMarquardtOptimizer(graph, start, params).optimize()


def consider_shifts(
    values: gtsam.Values,
    cam_keys: dict[int, int],
    params: Sequence[ConsiderParameter],
) -> ConsiderResult:
    """Each parameter's one-sigma joint shift of the camera poses (tangent, body frame) and
    the summed covariance per group and camera: the central difference of two re-solves with
    the parameter moved by +- one sigma (module docstring)."""
    out = ConsiderResult()
    for p in params:
        if p.sigma <= 0:
            continue
        # the derivative at the solution: a step of at most p.step (the robust losses are not
        # linear over a large sigma), scaled to one sigma
        h = min(p.sigma, p.step)
        ends = []
        for sign in (1.0, -1.0):
            graph, start = p.factors(sign * h)
            ends.append(_resolve(graph, start))
        shift = {}
        for ci, key in cam_keys.items():
            if not ends[0].exists(key):
                continue  # a camera this parameter's graph does not hold: unmoved
            T0 = values.atPose3(key)
            xi = [gtsam.Pose3.Logmap(T0.between(v.atPose3(key))) for v in ends]
            shift[ci] = (xi[0] - xi[1]) * (p.sigma / (2 * h))
        out.shift[p.name] = shift
        cov = out.covariance.setdefault(p.group, {})
        for ci, s in shift.items():
            cov[ci] = cov.get(ci, np.zeros((6, 6))) + np.outer(s, s)
    return out


def intrinsics_parameters(
    cam_index: int,
    sigma: IntrinsicsSigma,
    factors: Callable[[PinholeIntrinsics], tuple[gtsam.NonlinearFactorGraph, gtsam.Values]],
    intr: PinholeIntrinsics,
) -> list[ConsiderParameter]:
    """One camera's intrinsics as consider parameters: `f`, the focal scale (fx and fy moved
    together by their sigmas: one error of the focal length, docs/method.md "Error budget"),
    then cx and cy; `factors(intrinsics)` builds that camera's measurement factors with the
    given intrinsics. `f` is in units of its sigma (1), its step 0.5 px on the larger axis."""
    out = []
    s_fx, s_fy = float(sigma.fx_px), float(sigma.fy_px)
    if max(s_fx, s_fy) > 0:

        def focal(d, s_fx=s_fx, s_fy=s_fy):
            moved = perturbed_intrinsics(perturbed_intrinsics(intr, "fx", d * s_fx), "fy", d * s_fy)
            return factors(moved)

        step = 0.5 / max(s_fx, s_fy)
        out.append(ConsiderParameter(f"cam{cam_index}.f", 1.0, "intrinsics", focal, step=step))
    for which, s in (("cx", sigma.cx_px), ("cy", sigma.cy_px)):
        out.append(
            ConsiderParameter(
                f"cam{cam_index}.{which}",
                float(s),
                "intrinsics",
                lambda d, w=which: factors(perturbed_intrinsics(intr, w, d)),
                step=0.5,
            )
        )
    return out


def moved_points(points_m: np.ndarray, centre_m: np.ndarray, axis: int, delta: float):
    """Points of a tag moved rigidly about its centre: axis 0-2 rotation (rad) about world
    x, y, z; 3-5 translation (m) along them."""
    if axis >= 3:
        out = points_m.copy()
        out[:, axis - 3] += delta
        return out
    w = np.zeros(3)
    w[axis] = delta
    R = gtsam.Rot3.Expmap(w).matrix()
    return centre_m + (points_m - centre_m) @ R.T


def moved_plane(normal: np.ndarray, offset: np.ndarray, centre_m, axis: int, delta: float):
    """(normal, offset) of planes n.X + d = 0 after the rigid move of `moved_points`."""
    if axis >= 3:
        t = np.zeros(3)
        t[axis - 3] = delta
        return normal, offset - normal @ t
    w = np.zeros(3)
    w[axis] = delta
    R = gtsam.Rot3.Expmap(w).matrix()
    n2 = normal @ R.T
    return n2, offset + normal @ centre_m - n2 @ centre_m


def tag_axis_sigmas(ms: MapSigma) -> list[float]:
    """Per rigid-move axis (rotation x y z in rad, translation x y z in m)."""
    return [math.radians(ms.tag_sigma_deg)] * 3 + [ms.tag_sigma_mm * 1e-3] * 3


def target_map_consider(
    target: MarkerMap,
    cfg: ConsiderConfig,
    refined: bool,
    tag_ids: set[int],
    corners_by_id: dict[int, np.ndarray],
    rebuild_map: Callable[[dict[int, np.ndarray]], tuple[gtsam.NonlinearFactorGraph, gtsam.Values]],
) -> tuple[MapSigma | None, list[ConsiderParameter]]:
    """A moving target's map consider term: (its sigma, its parameters), or (None, []) when
    `consider.map=fixed` (`auto`: a printed board), or the map is refined
    (graph.refine_tag_poses: the corrections are graph variables with this prior, their
    marginal is in the covariance already)."""
    on = cfg.map == "considered" or (cfg.map == "auto" and not is_printed(target))
    if not on or refined:
        return None, []
    ms = map_sigma(target, cfg)
    used = sorted(t for t in tag_ids if t in corners_by_id)
    return ms, target_map_parameters(corners_by_id, used, ms, rebuild_map)


def add_consider(cov: np.ndarray, result: ConsiderResult, ci: int, groups: Sequence[str]):
    """cov plus the groups' consider parts of camera ci."""
    out = np.array(cov, dtype=float)
    for g in groups:
        part = result.covariance.get(g, {}).get(ci)
        if part is not None:
            out = out + part
    return out


Rebuild = Callable[
    [Sequence[int], Sequence[PinholeIntrinsics], CornerMeasurements, DepthMeasurements],
    tuple[gtsam.NonlinearFactorGraph, gtsam.Values],
]


def _is_point(key: int) -> bool:
    return chr(gtsam.Symbol(key).chr()) in "lpq"


def at_solution(initial: gtsam.Values, solution: gtsam.Values) -> gtsam.Values:
    """A subgraph's own values (its point keys) with every pose and scale of the solution."""
    out = gtsam.Values(initial)
    for key in initial.keys():
        if _is_point(key) or not solution.exists(key):
            continue
        kind = chr(gtsam.Symbol(key).chr())
        if kind in "xo":
            out.update(key, solution.atPose3(key))
        elif kind == "s":
            out.update(key, solution.atDouble(key))
        elif kind == "f":
            out.update(key, solution.atOrientedPlane3(key))
    return out


def _map_parameters(corners, depth, cams: set[int], intrinsics, ms: MapSigma, rebuild):
    """6 rigid-move parameters per tag the solved cameras see."""
    out = []
    seen = corners.tag_id[np.isin(corners.cam, list(cams))]
    for tid in np.unique(seen):
        tid = int(tid)
        rows = corners.tag_id == tid
        drows = depth.tag_id == tid
        centre = corners.point_m[rows].mean(axis=0)
        who = sorted({int(c) for c in corners.cam[rows]} & cams)

        def factors(d, axis, rows=rows, drows=drows, centre=centre, who=who):
            pts = corners.point_m.copy()
            pts[rows] = moved_points(pts[rows], centre, axis, d)
            n, off = depth.plane_normal.copy(), depth.plane_offset.copy()
            n[drows], off[drows] = moved_plane(n[drows], off[drows], centre, axis, d)
            moved_c = dataclasses.replace(corners, point_m=pts)
            moved_d = dataclasses.replace(depth, plane_normal=n, plane_offset=off)
            return rebuild(who, intrinsics, moved_c, moved_d)

        for axis, sig in enumerate(tag_axis_sigmas(ms)):
            move = lambda d, a=axis, f=factors: f(d, a)  # noqa: E731
            out.append(ConsiderParameter(f"tag{tid}.{AXES[axis]}", sig, "map", move, step=1e-4))
    return out


AXES = ("rx", "ry", "rz", "tx", "ty", "tz")


def target_map_parameters(
    corners_by_id: dict[int, np.ndarray],
    tag_ids: Sequence[int],
    ms: MapSigma,
    rebuild_map: Callable[[dict[int, np.ndarray]], tuple[gtsam.NonlinearFactorGraph, gtsam.Values]],
) -> list[ConsiderParameter]:
    """6 rigid-move parameters per tag of a moving target's map (the tags its views use):
    `rebuild_map(corners_by_id)` is the measurement graph with that map (target frame, m).
    A ChArUco board's chessboard corners are not moved (docs/method.md, "Error budget")."""
    out = []
    for tid in sorted(int(t) for t in tag_ids):
        pts = np.asarray(corners_by_id[tid], dtype=float)
        centre = pts.mean(axis=0)

        def factors(d, axis, tid=tid, pts=pts, centre=centre):
            moved = dict(corners_by_id)
            moved[tid] = moved_points(pts, centre, axis, d)
            return rebuild_map(moved)

        for axis, sig in enumerate(tag_axis_sigmas(ms)):
            move = lambda d, a=axis, f=factors: f(d, a)  # noqa: E731
            out.append(ConsiderParameter(f"tag{tid}.{AXES[axis]}", sig, "map", move, step=1e-4))
    return out


def consider_marginals(
    values: gtsam.Values,
    marginals: dict[int, CameraMarginal],
    intrinsics: Sequence[PinholeIntrinsics],
    stated: Sequence[IntrinsicsSigma | None],
    corners: CornerMeasurements | None,
    depth: DepthMeasurements | None,
    map_sigma: MapSigma | None,
    cfg: ConsiderConfig,
    rebuild: Rebuild,
    coupled: bool = False,
    refined: set[int] = frozenset(),
    map_params: Sequence[ConsiderParameter] = (),
) -> tuple[dict[int, CameraMarginal], dict[int, ConsiderInfo]]:
    """The marginals with the consider parts added, and per camera what was added.
    `rebuild(cams, intrinsics, corners, depth)`: the measurement factors of those cameras.
    coupled: the cameras share variables (a moving target): every parameter re-solves all of
    them (static object: its own camera only). refined: cameras whose intrinsics are graph
    variables (graph/intrinsics.py): their covariance holds them already. map_params: the map's
    parameters built by the caller (a moving target, `target_map_parameters`) instead of from
    `corners`."""
    cams = set(marginals)
    sig = {ci: camera_intrinsics_sigma(intrinsics[ci], stated[ci], cfg) for ci in cams}
    params: list[ConsiderParameter] = []
    if cfg.intrinsics == "considered":
        for ci in sorted(cams - set(refined)):

            def cam_factors(intr, ci=ci):
                changed = list(intrinsics)
                changed[ci] = intr
                # static object: cameras are coupled only through the map, held fixed
                return rebuild(sorted(cams) if coupled else [ci], changed, corners, depth)

            params += intrinsics_parameters(ci, sig[ci], cam_factors, intrinsics[ci])
    # the static object: `auto` is fixed (docs/method.md, "Tag placement")
    use_map = cfg.map == "considered" and map_sigma is not None and corners is not None
    if use_map:
        params += _map_parameters(corners, depth, cams, intrinsics, map_sigma, rebuild)
    elif map_params:
        use_map = True
        params += list(map_params)
    result = consider_shifts(values, {ci: keys.world_from_cam(ci) for ci in cams}, params)
    out, info = {}, {}
    for ci, m in marginals.items():
        parts = {g: result.covariance.get(g, {}).get(ci) for g in ("intrinsics", "map")}
        cov = add_consider(m.covariance, result, ci, ("intrinsics", "map"))
        T = values.atPose3(keys.world_from_cam(ci)).matrix()
        r, t = world_axis_sigmas(T, cov)
        out[ci] = CameraMarginal(cov, r, t)
        info[ci] = ConsiderInfo(
            intrinsics_treatment=(
                "refined" if ci in refined else cfg.intrinsics if not sig[ci].is_zero else "fixed"
            ),
            intrinsics_sigma=sig[ci],
            map_treatment="considered" if use_map else "fixed",
            map_sigma=map_sigma,
            covariance_without=m.covariance,
            covariance_intrinsics=parts["intrinsics"],
            covariance_map=parts["map"],
            shifts={n: s[ci] for n, s in result.shift.items() if ci in s},
        )
    return out, info
