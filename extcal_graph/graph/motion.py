"""Camera time offsets and target motion: every view predicted at its own exposure time.

The moving-target graph has one target pose per synced frame set (an epoch, at the set's slot
time tau_k). A camera's frame of that set was exposed at t_v + delta_i: t_v its recorded time,
delta_i the camera's unknown clock offset (ms; a graph variable `keys.time_offset_ms(i)`, prior
0 +- `target.motion.time_offset_sigma_ms`, the reference camera's held at 0: the offsets are
relative to its clock). The target at that time is interpolated on SE(3) between the set's pose
and its neighbour's (the next set when the exposure is after tau_k, else the previous one):

    target_from_world(t) = o_k Exp(s Log(o_k^-1 o_n)), s = (t_v + delta_i - tau_k) / (tau_n - tau_k)

(a constant-screw motion between the two epochs; s outside [0, 1] extrapolates). A set without a
neighbour within `max_gap_frames` frame periods keeps its own pose for every view (no motion, no
offset information). The Jacobians are analytic (GTSAM's between / Logmap / Expmap / compose
derivatives, right perturbations), checked numerically in tests/test_motion.py.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import gtsam
import numpy as np

from extcal_graph.errors import ConfigError
from extcal_graph.geometry import pixels_and_pose_jacobians
from extcal_graph.graph import keys
from extcal_graph.graph.edges import LocalEdges, edge_rows_factor
from extcal_graph.graph.factors import huber_sqrt

MODELS = ("auto", "none", "interpolate")
_HELD_SIGMA_MS = 1e-6


@dataclass(frozen=True)
class MotionConfig:
    """target.motion.*: per-camera clock offsets and the target's motion between sync sets."""

    model: str = "auto"  # "interpolate": each view at its own exposure time; "none": one pose
    #                      per set for all its views; "auto": interpolate when the solved target
    #                      poses move smoothly between neighbouring sets (choose_model)
    time_offset_sigma_ms: float = 30.0  # prior sigma of a camera's clock offset (mean 0: the
    #                                     recorded times); the reference camera's is held at 0
    max_gap_frames: float = 2.5  # no interpolation across sets further apart (frame periods)
    smooth_ratio: float = 0.2  # auto: interpolate when the median ratio of a set's error from
    #                            its neighbours' interpolation to their step is below this
    min_triples: int = 5  # auto: sets with a neighbour on both sides needed to decide

    def __post_init__(self) -> None:
        if self.model not in MODELS:
            raise ConfigError(
                None,
                f"target.motion.model={self.model!r} is not a motion model",
                f"use one of {', '.join(MODELS)}",
            )
        if not 0 < self.smooth_ratio < 1 or self.min_triples < 1:
            raise ConfigError(
                None,
                "target.motion.smooth_ratio must be in (0, 1) and target.motion.min_triples >= 1 "
                f"(got {self.smooth_ratio}, {self.min_triples})",
                "give values in range (defaults 0.2 and 5)",
            )
        if not self.time_offset_sigma_ms > 0 or not self.max_gap_frames > 0:
            raise ConfigError(
                None,
                "target.motion.time_offset_sigma_ms and target.motion.max_gap_frames must be > 0 "
                f"(got {self.time_offset_sigma_ms}, {self.max_gap_frames})",
                "give positive values (defaults 30 and 2.5)",
            )


@dataclass(frozen=True)
class Timeline:
    """Epoch times of the sync sets (ms after t0_ns) and the frame period."""

    epoch_ms: np.ndarray  # (K,) slot time of each sync set
    period_ms: float
    t0_ns: int
    reference_cam: int

    @classmethod
    def from_slots(cls, slot_times_ns: np.ndarray, period_ns: float, reference_cam: int):
        t = np.asarray(slot_times_ns, dtype=np.int64)
        t0 = int(t[0]) if len(t) else 0
        return cls((t - t0).astype(float) / 1e6, float(period_ns) / 1e6, t0, int(reference_cam))

    def ms(self, time_ns: int) -> float:
        return (int(time_ns) - self.t0_ns) / 1e6


@dataclass(frozen=True)
class ViewMotion:
    """Where one view's target pose comes from: its set's epoch and, with motion, a neighbour."""

    epoch: int  # the view's sync set
    neighbour: int | None  # the other epoch of the interpolation (None: no motion)
    cam: int
    time_ms: float  # recorded time of the view (Timeline.ms)
    epoch_ms: float
    neighbour_ms: float = float("nan")

    def factor_keys(self, x_key: int) -> list[int]:
        """[o_k, x_i] and, with motion, [o_n, delta_i]."""
        out = [keys.moving_target(self.epoch), x_key]
        if self.neighbour is not None:
            out += [keys.moving_target(self.neighbour), keys.time_offset_ms(self.cam)]
        return out

    def fraction(self, offset_ms: float) -> tuple[float, float]:
        """(s, ds / d delta) of the interpolation at this camera offset."""
        span = self.neighbour_ms - self.epoch_ms
        return (self.time_ms + offset_ms - self.epoch_ms) / span, 1.0 / span


def _nearest(epoch_ms: np.ndarray, candidates: list[int], t: float) -> int | None:
    return min(candidates, key=lambda n: (abs(epoch_ms[n] - t), n)) if candidates else None


def plan_views(
    timeline: Timeline,
    views: list[tuple[int, int, int]],
    offsets_ms: Mapping[int, float],
    max_gap_frames: float,
) -> dict[tuple[int, int], ViewMotion]:
    """(cam, set) -> the interpolation of each view (set, cam, recorded time ns).

    A view's exposure t = recorded + offset is predicted from its own set's epoch k and the
    nearest other epoch on t's side (the other side when there is none: extrapolation), within
    max_gap_frames periods. Only sets that two or more cameras see take part: a set one camera
    sees fits its pose to that view (no information on motion, offsets or extrinsics), and its
    pose is the target at that camera's exposure, not at the set's epoch; chains of such sets
    interpolated into each other made caliscope's solve ill-conditioned, a pose touched only
    through another set's view at s ~ 0 indeterminate. Views without such a pair, or exposed
    further than that from their epoch, keep their set's pose (neighbour None)."""
    epoch_ms = timeline.epoch_ms
    gap = max_gap_frames * timeline.period_ms
    n_views: dict[int, int] = {}
    for k, _, _ in views:
        n_views[k] = n_views.get(k, 0) + 1
    live = sorted(k for k, n in n_views.items() if n >= 2)
    out = {}
    for k, c, time_ns in views:
        t = timeline.ms(time_ns)
        e = t + offsets_ms.get(c, 0.0)
        tau = float(epoch_ms[k])
        out[(c, k)] = ViewMotion(k, None, c, t, tau)
        if abs(e - tau) > gap or n_views[k] < 2:
            continue
        pool = [n for n in live if n != k and abs(epoch_ms[n] - tau) <= gap]
        side = [n for n in pool if (epoch_ms[n] - tau) * (e - tau) > 0]
        b = _nearest(epoch_ms, side or pool, tau)
        if b is None:
            continue
        out[(c, k)] = ViewMotion(k, b, c, t, tau, float(epoch_ms[b]))
    return out


def interpolate(
    o_k: gtsam.Pose3, o_n: gtsam.Pose3, s: float, jacobians: bool = True
) -> tuple[gtsam.Pose3, tuple[np.ndarray, np.ndarray, np.ndarray] | None]:
    """o_k Exp(s Log(o_k^-1 o_n)) and its derivatives (right perturbations) wrt o_k (6x6), o_n
    (6x6) and s (6,)."""
    Hb_k, Hb_n = np.zeros((6, 6), order="F"), np.zeros((6, 6), order="F")
    between = o_k.between(o_n, Hb_k, Hb_n)
    H_log = np.zeros((6, 6), order="F")
    xi = gtsam.Pose3.Logmap(between, H_log)
    H_exp = np.zeros((6, 6), order="F")
    step = gtsam.Pose3.Expmap(s * xi, H_exp)
    out = o_k.compose(step)
    if not jacobians:
        return out, None
    inner = s * H_exp @ H_log
    d_k = step.inverse().AdjointMap() + inner @ Hb_k
    d_n = inner @ Hb_n
    return out, (d_k, d_n, H_exp @ xi)


def camera_in_target(
    values: gtsam.Values, x_key: int, vm: ViewMotion
) -> tuple[gtsam.Pose3, Callable[[np.ndarray], list[np.ndarray]]]:
    """target_from_cam at the view's exposure, and the map from a Jacobian wrt it to those wrt
    the factor's keys (`ViewMotion.factor_keys` order)."""
    world_from_cam = values.atPose3(x_key)
    o_k = values.atPose3(keys.moving_target(vm.epoch))
    A = world_from_cam.inverse().AdjointMap()
    if vm.neighbour is None:
        return o_k.compose(world_from_cam), lambda J: [J @ A, J]
    o_n = values.atPose3(keys.moving_target(vm.neighbour))
    s, ds = vm.fraction(values.atDouble(keys.time_offset_ms(vm.cam)))
    T, (d_k, d_n, d_s) = interpolate(o_k, o_n, s)

    def chain(J: np.ndarray) -> list[np.ndarray]:
        JA = J @ A
        return [JA @ d_k, J, JA @ d_n, (JA @ d_s * ds).reshape(-1, 1)]

    return T.compose(world_from_cam), chain


def target_at_exposure(vm: ViewMotion, poses: Mapping[int, np.ndarray], offset_ms: float):
    """target_from_world (4x4) at the view's exposure, from solved epoch poses."""
    o_k = gtsam.Pose3(poses[vm.epoch])
    if vm.neighbour is None:
        return o_k.matrix()
    s, _ = vm.fraction(offset_ms)
    return interpolate(o_k, gtsam.Pose3(poses[vm.neighbour]), s, False)[0].matrix()


def edge_factor(
    K: np.ndarray,
    rows: LocalEdges,
    sigma: np.ndarray,
    huber_k: float,
    x_key: int,
    vm: ViewMotion,
) -> gtsam.CustomFactor:
    """A view's tag edge rows (graph/edges.py) predicted at its exposure, Huber per row."""
    return edge_rows_factor(
        K, rows, sigma, huber_k, vm.factor_keys(x_key),
        lambda values: camera_in_target(values, x_key, vm), loss="huber",
    )  # fmt: skip


def point_factor(
    K: np.ndarray,
    points_m: np.ndarray,
    uv_px: np.ndarray,
    sigma_px: float,
    huber_k: float,
    x_key: int,
    vm: ViewMotion,
) -> gtsam.CustomFactor:
    """A view's target points (corners or chessboard points, in the target frame) and their
    pixels, predicted at its exposure; rows u, v per point, Huber per row."""
    pts = np.asarray(points_m, dtype=float).reshape(-1, 3)
    uv = np.asarray(uv_px, dtype=float).reshape(-1, 2)
    inv = 1.0 / float(sigma_px)

    def error(this: gtsam.CustomFactor, values: gtsam.Values, H: list | None) -> np.ndarray:
        C, chain = camera_in_target(values, x_key, vm)
        pred, J = pixels_and_pose_jacobians(C.matrix(), K, pts, jacobians=H is not None)
        robust, d = huber_sqrt(((uv - pred) * inv).reshape(-1), huber_k)
        if H is not None:
            Jr = -J.reshape(-1, 6) * (inv * d)[:, None]
            for i, Hk in enumerate(chain(Jr)):
                H[i] = Hk
        return robust

    noise = gtsam.noiseModel.Unit.Create(2 * len(pts))
    return gtsam.CustomFactor(noise, vm.factor_keys(x_key), error)


def add_offsets(
    graph: gtsam.NonlinearFactorGraph,
    values: gtsam.Values,
    offsets_ms: Mapping[int, float],
    reference_cam: int,
    sigma_ms: float,
) -> None:
    """Each camera's clock offset (ms) with its prior: 0 +- sigma_ms; the reference camera's
    held at 0 (the gauge: offsets are relative to its clock)."""
    for ci, d in offsets_ms.items():
        key = keys.time_offset_ms(ci)
        values.insert(key, float(d))
        s = _HELD_SIGMA_MS if ci == reference_cam else float(sigma_ms)
        graph.add(gtsam.PriorFactorDouble(key, 0.0, gtsam.noiseModel.Isotropic.Sigma(1, s)))


@dataclass(frozen=True)
class CameraTimeOffset:
    """A camera's estimated clock offset (exposure = recorded time + offset_ms)."""

    camera: str
    offset_ms: float
    sigma_ms: float | None  # None: the marginal failed
    views_interpolated: int  # views whose exposure time entered the graph
    reference: bool  # held at 0 (the clock the others are relative to)


def offset_estimates(
    graph: gtsam.NonlinearFactorGraph,
    values: gtsam.Values,
    names: list[str],
    cams: list[int],
    reference_cam: int,
    views_per_cam: Mapping[int, int],
) -> list[CameraTimeOffset]:
    """The solved offsets with their marginal sigmas."""
    try:
        marg = gtsam.Marginals(graph, values)
    except RuntimeError:
        marg = None
    out = []
    for ci in cams:
        key = keys.time_offset_ms(ci)
        if not values.exists(key):
            continue
        sigma = None
        if marg is not None and ci != reference_cam:
            try:
                sigma = float(np.sqrt(marg.marginalCovariance(key)[0, 0]))
            except RuntimeError:
                sigma = None
        elif ci == reference_cam:
            sigma = 0.0
        out.append(
            CameraTimeOffset(
                names[ci],
                float(values.atDouble(key)),
                sigma,
                int(views_per_cam.get(ci, 0)),
                ci == reference_cam,
            )
        )
    return out


@dataclass
class MotionState:
    """The motion model of one calibration: its timeline and the current offset estimates."""

    cfg: MotionConfig
    timeline: Timeline
    offsets_ms: dict[int, float]
    chosen: dict[tuple[int, int], ViewMotion] = field(default_factory=dict)  # (cam, set) ->
    #   the interpolation of the graph last built (plan)

    def plan(self, views: list[tuple[int, int, int]]) -> None:
        """Choose every view's interpolation (set, cam, recorded ns) for the next graph."""
        self.chosen = plan_views(self.timeline, views, self.offsets_ms, self.cfg.max_gap_frames)

    def view(self, set_index: int, cam: int) -> ViewMotion | None:
        """The view's interpolation, or None when it has none (its set's pose)."""
        vm = self.chosen.get((cam, set_index))
        return vm if vm is not None and vm.neighbour is not None else None

    def add_offsets(self, graph: gtsam.NonlinearFactorGraph, values: gtsam.Values) -> None:
        add_offsets(
            graph, values, self.offsets_ms, self.timeline.reference_cam,
            self.cfg.time_offset_sigma_ms,
        )  # fmt: skip

    def update(self, values: gtsam.Values) -> None:
        """Read the solved offsets."""
        for ci in self.offsets_ms:
            if values.exists(keys.time_offset_ms(ci)):
                self.offsets_ms[ci] = float(values.atDouble(keys.time_offset_ms(ci)))

    def target_at(
        self, set_index: int, cam: int, poses: Mapping[int, np.ndarray]
    ) -> np.ndarray | None:
        """target_from_world at the view's exposure under the solved graph's interpolation
        (None: the view used its set's pose)."""
        vm = self.view(set_index, cam)
        if vm is None or vm.epoch not in poses or vm.neighbour not in poses:
            return None
        return target_at_exposure(vm, poses, self.offsets_ms.get(cam, 0.0))


@dataclass(frozen=True)
class MotionChoice:
    """The motion model a calibration used and why (target.motion.model=auto decides)."""

    requested: str  # target.motion.model as configured
    model: str  # "none" or "interpolate": what the graph used
    reason: str
    smooth_ratio: float | None = None  # median interpolation error / neighbour step (auto)
    triples: int = 0  # sets with a neighbour on both sides the ratio was taken over


def smoothness(
    timeline: Timeline,
    target_from_world: Mapping[int, np.ndarray],
    sets: list[int],
    points_m: np.ndarray,
    max_gap_frames: float,
) -> tuple[float | None, int]:
    """(median ratio, triples): for every set k with a neighbour a before and b after it (both
    within max_gap_frames periods), the RMS distance of the target's points between its pose
    and the interpolation of a and b at tau_k, over their RMS distance between a and b. Smooth
    motion sampled finely gives ~0 (the interpolation's error is second order), a target still
    within its pose noise ~0.9, independent poses per set ~0.5 or more. None: no triple."""
    pts = np.asarray(points_m, dtype=float).reshape(-1, 3)
    epoch_ms = timeline.epoch_ms
    gap = max_gap_frames * timeline.period_ms
    order = sorted((k for k in sets if k in target_from_world), key=lambda k: (epoch_ms[k], k))

    def world_points(T: np.ndarray) -> np.ndarray:  # the target's points in the world
        W = np.linalg.inv(T)
        return pts @ W[:3, :3].T + W[:3, 3]

    ratios = []
    for a, k, b in zip(order, order[1:], order[2:], strict=False):
        ta, tk, tb = epoch_ms[a], epoch_ms[k], epoch_ms[b]
        if tk - ta > gap or tb - tk > gap or not tb > ta:
            continue
        o_a, o_b = gtsam.Pose3(target_from_world[a]), gtsam.Pose3(target_from_world[b])
        pred, _ = interpolate(o_a, o_b, (tk - ta) / (tb - ta), jacobians=False)
        p_a, p_b = world_points(o_a.matrix()), world_points(o_b.matrix())
        step = float(np.sqrt(np.mean(np.sum((p_b - p_a) ** 2, axis=1))))
        if step <= 0:
            continue
        d = world_points(pred.matrix()) - world_points(target_from_world[k])
        ratios.append(float(np.sqrt(np.mean(np.sum(d**2, axis=1)))) / step)
    return (float(np.median(ratios)) if ratios else None), len(ratios)


def choose_model(
    cfg: MotionConfig,
    timeline: Timeline,
    target_from_world: Mapping[int, np.ndarray],
    sets: list[int],
    points_m: np.ndarray,
) -> MotionChoice:
    """The model to use: the configured one, or with auto interpolate only when the target's
    solved poses move smoothly between neighbouring sets (smoothness below cfg.smooth_ratio
    over at least cfg.min_triples sets)."""
    if cfg.model != "auto":
        return MotionChoice(cfg.model, cfg.model, f"target.motion.model={cfg.model}")
    ratio, n = smoothness(timeline, target_from_world, sets, points_m, cfg.max_gap_frames)
    if ratio is None or n < cfg.min_triples:
        return MotionChoice(
            "auto", "none",
            f"{n} sync sets seen by two or more cameras have such a set on both sides within "
            f"{cfg.max_gap_frames:g} frame periods (< target.motion.min_triples={cfg.min_triples})"
            ": too few to tell whether the target moves smoothly", ratio, n,
        )  # fmt: skip
    smooth = ratio < cfg.smooth_ratio
    return MotionChoice(
        "auto", "interpolate" if smooth else "none",
        f"a set's pose is {ratio:.2f} of its neighbours' step away from their interpolation "
        f"(median over {n} sets; target.motion.smooth_ratio={cfg.smooth_ratio:g}): the target "
        + ("moves smoothly between sets" if smooth else "does not move smoothly between sets"),
        ratio, n,
    )  # fmt: skip
