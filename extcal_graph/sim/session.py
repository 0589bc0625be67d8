"""Simulated recording sessions: images, depth, confidence and timestamps of every camera, with
the ground truth returned separately (never inside the streams).

Model per camera (see docs/simulator.md): the static scene is ray-cast once (render.py); every
frame is that render blurred (Gaussian), mapped to grey levels and given fresh sensor noise, so
detector errors caused by blur are systematic across frames, like on a real static rig. Depth is
the true Z times the camera's depth_scale plus noise sigma_z = k z^2 (a static per-pixel part that
repeats every frame and a temporal part), outliers, holes, and a ZED-convention confidence map.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from extcal_graph.camera import LENS_EQUIDISTANT, LENS_PINHOLE, PinholeIntrinsics
from extcal_graph.geometry import make_pose, transform_points
from extcal_graph.markers import MarkerMap, tag_viewing_cos
from extcal_graph.sim.realism import (
    IDEAL,
    CameraImaging,
    Realism,
    camera_imaging,
    compress,
    encode_light,
    noise_sigma_grey,
    perturbed_marker_map,
    stated_intrinsics_sigma,
    true_camera,
)
from extcal_graph.sim.render import (
    Distractor,
    RenderedView,
    Scene,
    build_scene,
    cast_pixels,
    floor_basis,
    render_view,
)
from extcal_graph.sim.rig import RigSpec, SimCamera, object_centre
from extcal_graph.sources.base import Frame, InMemoryStream

# SeedSequence "purposes", so each random stream is independent of the others.
_P_STATIC, _P_FRAME, _P_TIMING, _P_STEREO, _P_BANK = 1, 2, 3, 4, 5
_BANK_PAD = 128


class _NoiseBank:
    """Unit white Gaussian noise fields of one image shape, cut as windows at random offsets (and
    signs) out of one pre-drawn field: drawing 2 M normals per frame would dominate the run time.
    A window is white noise; different offsets give independent values at every pixel
    (2 * 128^2 = 32768 distinct fields)."""

    def __init__(self, shape: tuple[int, ...], seed: int) -> None:
        self.shape = tuple(shape)
        rng = np.random.default_rng(np.random.SeedSequence([int(seed), _P_BANK, *self.shape]))
        big = (shape[0] + _BANK_PAD, shape[1] + _BANK_PAD, *shape[2:])
        self._field = rng.standard_normal(big, dtype=np.float32)
        self._neg = -self._field

    def window(self, rng: np.random.Generator) -> np.ndarray:
        oy, ox = (int(v) for v in rng.integers(0, _BANK_PAD, 2))
        src = self._neg if rng.random() < 0.5 else self._field
        return src[oy : oy + self.shape[0], ox : ox + self.shape[1]]


class _Banks:
    """One noise bank per image shape, shared by every camera of a session."""

    def __init__(self, seed: int) -> None:
        self.seed = seed
        self._banks: dict[tuple[int, ...], _NoiseBank] = {}

    def get(self, shape: tuple[int, ...]) -> _NoiseBank:
        key = tuple(shape)
        if key not in self._banks:
            self._banks[key] = _NoiseBank(key, self.seed)
        return self._banks[key]


@dataclass(frozen=True)
class SimConfig:
    """Everything random or tunable about a simulated session (the rig holds the geometry)."""

    n_frames: int = 10
    seed: int = 0
    dictionary: str | None = None  # None: the map's recorded dictionary, else DICT_APRILTAG_36h11
    # Image formation.
    # n x n sub-samples per edge pixel (box-filter anti-aliasing); None: from each camera's lens
    # (render.SUPERSAMPLE_BY_LENS: pinhole 3, equidistant 7)
    supersample: int | None = None
    blur_sigma_px: float = 0.7  # Gaussian optical blur, applied to the anti-aliased image
    noise_grey: float = 1.5  # sensor noise sigma, grey levels, fresh every frame
    grey_offset: float = 12.0  # grey level of reflectance 0
    grey_gain: float = 230.0  # grey levels per unit of reflectance
    color: bool = False  # True: (H, W, 3) BGR images instead of (H, W) grey
    # Depth (Z along the optical axis, float32 metres).
    with_depth: bool = True
    depth_noise_static_k: float = 0.0008  # 1/m, static sigma_z = k z^2 (same every frame)
    depth_noise_temporal_k: float = 0.0006  # 1/m, temporal sigma_z = k z^2 (fresh per frame)
    depth_outlier_fraction: float = 0.02  # of surface pixels, per frame
    depth_outlier_static_share: float = 0.5  # share of outliers that repeat every frame
    depth_outlier_log_range: tuple[float, float] = (0.1, 0.7)  # |ln(measured / true)|
    depth_hole_fraction: float = 0.03  # random NaN pixels, per frame
    depth_edge_jump_rel: float = 0.05  # a neighbour's Z differs by this fraction: discontinuity
    depth_edge_hole_px: int = 1  # holes this wide around discontinuities (0: none)
    depth_min_m: float = 0.3  # closer: -inf (ZED "too close")
    depth_max_m: float = 20.0  # farther or no surface: +inf (ZED "too far")
    # Confidence, ZED convention 1..100, LOW = confident.
    confidence_base: float = 5.0  # good pixel: base + per_m * z (+ edge) + small jitter
    confidence_per_m: float = 3.0
    confidence_edge: float = 12.0  # added within confidence_edge_px of a depth discontinuity
    confidence_edge_px: int = 3
    confidence_outlier_flag_rate: float = 0.93  # outliers given a high (flagged) confidence
    confidence_flagged_range: tuple[float, float] = (60.0, 100.0)
    confidence_threshold: float = 100.0  # like the ZED SDK: depth above it is removed (NaN)
    # Timestamps.
    start_time_ns: int = 1_700_000_000_000_000_000
    timestamp_jitter_ns: float = 1_000_000.0  # sigma of each frame's stamp, ns
    dropped_frame_fraction: float = 0.0
    # Scene.
    distractors: tuple[Distractor, ...] = ()
    lazy: bool = False  # True: streams generate frames on iteration (bounded memory)
    # How imperfect the rig is (sim/realism.py): IDEAL = exactly the above; REAL replaces the
    # image chain, the intrinsics and the tag placement by draws (docs/simulator.md "Realism").
    realism: Realism = IDEAL


@dataclass
class SimTruth:
    """Ground truth of a simulated session (world = the marker map's object frame).

    corners_px[camera][marker_id]: (4, 2) TL TR BR BL exact projections (cv2.projectPoints, with
    distortion if any) of the map's tags that the camera sees whole (facing it, unoccluded,
    inside the image). distractor_corners_px[camera]: [(marker_id, (4, 2))] likewise for the
    distractor prints. frame_numbers[camera]: Frame.index of each emitted frame, the camera's
    frame counter (gaps = dropped frames); nominal_timestamps_ns: start + offset + number *
    period, before jitter.
    """

    world_from_cam: dict[str, np.ndarray]
    intrinsics: dict[str, PinholeIntrinsics]
    serial: dict[str, str | None]
    depth_scale: dict[str, float]
    time_offset_ns: dict[str, int]
    frame_period_ns: dict[str, int]
    corners_px: dict[str, dict[int, np.ndarray]]
    distractor_corners_px: dict[str, list[tuple[int, np.ndarray]]]
    frame_numbers: dict[str, list[int]]
    nominal_timestamps_ns: dict[str, list[int]]
    floor_normal_world: np.ndarray
    floor_offset_m: float
    distractors: list[Distractor] = field(default_factory=list)
    seed: int = 0
    # config.realism other than ideal: its name, the stated intrinsics the streams carry, the
    # true tag corners (object frame, metres) and every camera's drawn image chain
    realism: dict | None = None

    def to_json(self) -> dict:
        """Plain-JSON form (written as truth.json beside a simulated session's camera folders)."""
        cams = {}
        for name in self.world_from_cam:
            cams[name] = {
                "world_from_cam": self.world_from_cam[name].tolist(),
                "intrinsics": self.intrinsics[name].to_json(),
                "serial": self.serial[name],
                "depth_scale": self.depth_scale[name],
                "time_offset_ns": int(self.time_offset_ns[name]),
                "frame_period_ns": int(self.frame_period_ns[name]),
                "corners_px": {
                    str(i): c.tolist() for i, c in sorted(self.corners_px[name].items())
                },
                "distractor_corners_px": [
                    {"marker_id": int(i), "corners_px": c.tolist()}
                    for i, c in self.distractor_corners_px[name]
                ],
                "frame_numbers": [int(n) for n in self.frame_numbers[name]],
                "nominal_timestamps_ns": [int(t) for t in self.nominal_timestamps_ns[name]],
            }
        return {
            "format": "extcal-graph sim truth v1",
            "world_frame": "marker map object frame",
            "pose_convention": "world_from_cam maps camera points (x right, y down, z forward) "
            "into the world",
            "seed": int(self.seed),
            "floor": {
                "normal_world": [float(v) for v in self.floor_normal_world],
                "offset_m": float(self.floor_offset_m),
            },
            "distractors": [
                {
                    "marker_id": int(d.marker_id),
                    "world_from_tag": d.world_from_tag.tolist(),
                    "size_m": float(d.size_m),
                }
                for d in self.distractors
            ],
            "cameras": cams,
            **({"realism": self.realism} if self.realism is not None else {}),
        }

    @staticmethod
    def from_json(data: dict) -> SimTruth:
        cams = data["cameras"]
        return SimTruth(
            world_from_cam={n: np.asarray(c["world_from_cam"]) for n, c in cams.items()},
            intrinsics={n: PinholeIntrinsics.from_json(c["intrinsics"]) for n, c in cams.items()},
            serial={n: c["serial"] for n, c in cams.items()},
            depth_scale={n: float(c["depth_scale"]) for n, c in cams.items()},
            time_offset_ns={n: int(c["time_offset_ns"]) for n, c in cams.items()},
            frame_period_ns={n: int(c["frame_period_ns"]) for n, c in cams.items()},
            corners_px={
                n: {int(i): np.asarray(v) for i, v in c["corners_px"].items()}
                for n, c in cams.items()
            },
            distractor_corners_px={
                n: [
                    (int(d["marker_id"]), np.asarray(d["corners_px"]))
                    for d in c.get("distractor_corners_px", [])
                ]
                for n, c in cams.items()
            },
            frame_numbers={n: list(c["frame_numbers"]) for n, c in cams.items()},
            nominal_timestamps_ns={n: list(c["nominal_timestamps_ns"]) for n, c in cams.items()},
            floor_normal_world=np.asarray(data["floor"]["normal_world"], dtype=float),
            floor_offset_m=float(data["floor"]["offset_m"]),
            distractors=[
                Distractor(int(d["marker_id"]), np.asarray(d["world_from_tag"]), float(d["size_m"]))
                for d in data.get("distractors", [])
            ],
            seed=int(data.get("seed", 0)),
            realism=data.get("realism"),
        )


@dataclass
class SimSession:
    """A simulated session: one stream per camera (names = SimCamera.name) and the truth."""

    streams: list[InMemoryStream | SimStream]
    truth: SimTruth
    marker_map: MarkerMap
    rig: RigSpec
    config: SimConfig

    def stream(self, name: str) -> InMemoryStream | SimStream:
        for s in self.streams:
            if s.name == name:
                return s
        raise KeyError(name)


@dataclass
class StereoPair:
    """One frame of a simulated stereo camera: rectified left and right uint8 images."""

    camera_name: str
    index: int
    timestamp_ns: int
    left: np.ndarray
    right: np.ndarray


# ----------------------------------------------------------------------------- per-camera model


def _rng(config: SimConfig, cam_index: int, purpose: int, *more: int) -> np.random.Generator:
    return np.random.default_rng(
        np.random.SeedSequence([int(config.seed), int(cam_index), purpose, *map(int, more)])
    )


def _mean_grey(view: RenderedView, config: SimConfig, imaging: CameraImaging) -> np.ndarray:
    img = view.linear
    if imaging.blur_sigma_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), imaging.blur_sigma_px, borderType=cv2.BORDER_REFLECT)
    if imaging.gamma is not None:
        return encode_light(img, imaging)
    return (config.grey_offset + config.grey_gain * img).astype(np.float32)


@dataclass
class _Imager:
    """A camera's static image chain: mean grey levels, noise sigma (a map, or the config's
    scalar) and the compression of every frame."""

    mean_grey: np.ndarray
    sigma: np.ndarray | None = None  # None: config.noise_grey everywhere
    jpeg_quality: int | None = None

    @staticmethod
    def of(view: RenderedView, config: SimConfig, imaging: CameraImaging) -> _Imager:
        mean = _mean_grey(view, config, imaging)
        if imaging.gamma is None:
            return _Imager(mean)
        return _Imager(mean, noise_sigma_grey(mean, imaging), imaging.jpeg_quality)


def _noisy_image(
    imager: _Imager, config: SimConfig, rng: np.random.Generator, bank: _NoiseBank
) -> np.ndarray:
    mean_grey = imager.mean_grey
    if imager.sigma is not None:
        img = bank.window(rng) * imager.sigma
        img += mean_grey
    elif config.noise_grey > 0:
        img = bank.window(rng) * np.float32(config.noise_grey)
        img += mean_grey
    else:
        img = mean_grey.copy()
    np.rint(img, out=img)
    np.clip(img, 0, 255, out=img)
    out = img.astype(np.uint8)
    return out if imager.jpeg_quality is None else compress(out, imager.jpeg_quality)


def _timing(
    cam: SimCamera, cam_index: int, config: SimConfig
) -> tuple[list[int], list[int], list[int]]:
    """(frame numbers, nominal stamps, jittered stamps) of the frames a camera emits."""
    rng = _rng(config, cam_index, _P_TIMING)
    numbers = np.arange(config.n_frames)
    keep = rng.random(config.n_frames) >= config.dropped_frame_fraction
    jitter = rng.normal(0.0, 1.0, config.n_frames) * config.timestamp_jitter_ns
    if not np.any(keep) and config.n_frames > 0:
        keep[0] = True
    nominal = config.start_time_ns + cam.time_offset_ns + numbers * cam.frame_period_ns
    stamps = nominal + np.rint(jitter).astype(np.int64)
    return (
        [int(n) for n in numbers[keep]],
        [int(t) for t in nominal[keep]],
        [int(t) for t in stamps[keep]],
    )


@dataclass
class _DepthModel:
    """Per-camera static part of the depth/confidence model."""

    z_meas: np.ndarray  # float32: scaled true Z + static noise, static outliers applied
    z_scaled: np.ndarray  # float32: depth_scale * true Z (no noise), 0 where no surface
    sigma_temporal: np.ndarray  # float32
    conf_static: np.ndarray  # float32: good-pixel confidence, static outliers' own value
    surface_idx: np.ndarray  # flat indices of pixels with a surface within range (candidates
    # for noise, outliers and holes)


def _discontinuity(z: np.ndarray, jump_rel: float) -> np.ndarray:
    """Pixels whose 3x3 neighbourhood spans a relative Z jump > jump_rel (inf counts)."""
    zf = np.where(np.isfinite(z), z, 1e6).astype(np.float32)
    k3 = np.ones((3, 3), np.uint8)
    zmax, zmin = cv2.dilate(zf, k3), cv2.erode(zf, k3)
    return (zmax - zmin) > jump_rel * zmin


def _outlier_values(z: np.ndarray, config: SimConfig, rng: np.random.Generator) -> np.ndarray:
    lo, hi = config.depth_outlier_log_range
    mag = rng.uniform(lo, hi, z.shape)
    sign = np.where(rng.random(z.shape) < 0.5, -1.0, 1.0)
    return (z * np.exp(sign * mag)).astype(np.float32)


def _outlier_confidence(
    good: np.ndarray, config: SimConfig, rng: np.random.Generator
) -> np.ndarray:
    flagged = rng.random(good.shape) < config.confidence_outlier_flag_rate
    lo, hi = config.confidence_flagged_range
    return np.where(flagged, rng.uniform(lo, hi, good.shape), good).astype(np.float32)


def _random_subset(idx: np.ndarray, fraction: float, rng: np.random.Generator) -> np.ndarray:
    """About fraction * len(idx) entries of idx, drawn at random (with replacement)."""
    k = int(rng.binomial(idx.size, min(max(fraction, 0.0), 1.0))) if idx.size else 0
    return idx[rng.integers(0, idx.size, k)] if k else idx[:0]


def _depth_model(
    view: RenderedView, cam: SimCamera, cam_index: int, config: SimConfig, banks: _Banks
) -> _DepthModel:
    rng = _rng(config, cam_index, _P_STATIC)
    z_true = view.depth_z_m
    z_scaled = (z_true * np.float32(cam.depth_scale)).astype(np.float32)
    finite = np.isfinite(z_scaled)
    too_far = ~finite | (z_scaled > config.depth_max_m)
    too_close = finite & (z_scaled < config.depth_min_m)
    disc = _discontinuity(z_true, config.depth_edge_jump_rel)
    edge_holes = np.zeros_like(disc)
    if config.depth_edge_hole_px > 0:
        k = 2 * config.depth_edge_hole_px - 1
        edge_holes = cv2.dilate(disc.astype(np.uint8), np.ones((k, k), np.uint8)) > 0
    invalid = np.full(z_true.shape, np.nan, dtype=np.float32)
    invalid[too_far] = np.inf
    invalid[too_close] = -np.inf
    surface = ~(too_far | too_close | edge_holes)

    zs = np.where(finite, z_scaled, 0.0).astype(np.float32)
    z2 = zs * zs
    bank = banks.get(zs.shape)
    z_meas = zs + np.float32(config.depth_noise_static_k) * z2 * bank.window(rng)
    near_edge = np.zeros_like(disc)
    if config.confidence_edge_px > 0:
        k = 2 * config.confidence_edge_px + 1
        near_edge = cv2.dilate(disc.astype(np.uint8), np.ones((k, k), np.uint8)) > 0
    conf = (
        np.float32(config.confidence_base)
        + np.float32(config.confidence_per_m) * zs
        + np.float32(config.confidence_edge) * near_edge
        + np.float32(1.5) * np.abs(bank.window(rng))
    )
    surface_idx = np.flatnonzero(surface)
    p_static = config.depth_outlier_fraction * config.depth_outlier_static_share
    idx = _random_subset(surface_idx, p_static, rng)
    z_meas.flat[idx] = _outlier_values(zs.flat[idx], config, rng)
    conf.flat[idx] = _outlier_confidence(conf.flat[idx], config, rng)
    # Never-valid pixels: their invalid value, no temporal noise, confidence 100 (after clipping).
    sigma_t = np.float32(config.depth_noise_temporal_k) * z2
    z_meas = np.where(surface, z_meas, invalid).astype(np.float32)
    sigma_t[~surface] = 0.0
    conf[~surface] = 100.0
    return _DepthModel(
        z_meas=z_meas,
        z_scaled=zs,
        sigma_temporal=sigma_t.astype(np.float32),
        conf_static=conf.astype(np.float32),
        surface_idx=surface_idx,
    )


def _depth_frame(
    model: _DepthModel, config: SimConfig, rng: np.random.Generator, bank: _NoiseBank
) -> tuple[np.ndarray, np.ndarray]:
    n = bank.window(rng)
    depth = model.sigma_temporal * n
    depth += model.z_meas  # never-valid pixels keep their NaN / inf (sigma 0 there)
    conf = np.abs(n)
    conf *= np.float32(1.5)
    conf += model.conf_static

    p_out = config.depth_outlier_fraction * (1.0 - config.depth_outlier_static_share)
    idx = _random_subset(model.surface_idx, p_out, rng)
    depth.flat[idx] = _outlier_values(model.z_scaled.flat[idx], config, rng) + (
        model.sigma_temporal.flat[idx] * n.flat[idx]
    )
    conf.flat[idx] = _outlier_confidence(conf.flat[idx], config, rng)
    np.clip(conf, 1.0, 100.0, out=conf)
    holes = _random_subset(model.surface_idx, config.depth_hole_fraction, rng)
    depth.flat[holes] = np.nan
    conf.flat[holes] = 100.0
    if config.confidence_threshold < 100.0:
        depth[conf > config.confidence_threshold] = np.nan
    return depth, conf


@dataclass
class _CameraSim:
    """Everything static about one simulated camera; frames are drawn from it on demand."""

    cam: SimCamera
    cam_index: int
    config: SimConfig
    imager: _Imager
    depth: _DepthModel | None
    frame_numbers: list[int]
    stamps_ns: list[int]
    banks: _Banks

    def frame(self, position: int) -> Frame:
        number = self.frame_numbers[position]
        rng = _rng(self.config, self.cam_index, _P_FRAME, number)
        shape = self.imager.mean_grey.shape
        image = _noisy_image(self.imager, self.config, rng, self.banks.get(shape))
        depth = conf = None
        if self.depth is not None:
            bank = self.banks.get(self.depth.z_meas.shape)
            depth, conf = _depth_frame(self.depth, self.config, rng, bank)
        return Frame(
            index=number,
            timestamp_ns=self.stamps_ns[position],
            image=image,
            depth_m=depth,
            confidence=conf,
        )


class SimStream:
    """A CameraStream that draws its frames on iteration (identical every time, by seed)."""

    def __init__(self, sim: _CameraSim) -> None:
        self._sim = sim
        self.name = sim.cam.name
        self.serial = sim.cam.serial
        self.intrinsics = sim.cam.intrinsics
        # the sigma the realism preset drew the true intrinsics with (None: exact)
        self.intrinsics_sigma = stated_intrinsics_sigma(sim.cam.intrinsics, sim.config.realism)

    def frames(self) -> Iterator[Frame]:
        for k in range(len(self)):
            yield self._sim.frame(k)

    def __len__(self) -> int:
        return len(self._sim.frame_numbers)

    def timestamps_ns(self) -> np.ndarray:
        """Every frame's timestamp without drawing any frame (sync reads these)."""
        return np.asarray(self._sim.stamps_ns, dtype=np.int64)

    def to_in_memory(self) -> InMemoryStream:
        return InMemoryStream(
            self.name, self.intrinsics, list(self.frames()), self.serial, self.intrinsics_sigma
        )


# ----------------------------------------------------------------------------- truth


def _project(cam: SimCamera, pts_world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(pixels (N, 2) by cv2.projectPoints or, for an equidistant lens, cv2.fisheye.projectPoints;
    camera-frame points (N, 3))."""
    cw = cam.cam_from_world
    pts_cam = transform_points(cw, pts_world)
    rvec, _ = cv2.Rodrigues(cw[:3, :3])
    if cam.intrinsics.lens not in (LENS_PINHOLE, LENS_EQUIDISTANT):
        raise ValueError(
            f"the simulator projects pinhole and equidistant lenses, not {cam.intrinsics.lens!r}"
        )
    if cam.intrinsics.lens == LENS_EQUIDISTANT:
        uv, _ = cv2.fisheye.projectPoints(
            np.asarray(pts_world, dtype=np.float64).reshape(-1, 1, 3),
            rvec,
            cw[:3, 3].astype(np.float64).reshape(3, 1),
            cam.intrinsics.K,
            np.asarray(cam.intrinsics.distortion, dtype=np.float64).reshape(4, 1),
        )
        return uv.reshape(-1, 2), pts_cam
    uv, _ = cv2.projectPoints(
        np.asarray(pts_world, dtype=np.float64).reshape(-1, 1, 3),
        rvec,
        cw[:3, 3].astype(np.float64),
        cam.intrinsics.K,
        np.asarray(cam.intrinsics.distortion, dtype=np.float64),
    )
    return uv.reshape(-1, 2), pts_cam


def _visible_corners(
    scene: Scene, cam: SimCamera, corners_world: np.ndarray, panel_label: int
) -> np.ndarray | None:
    """Projected (4, 2) corners if the tag is seen whole by the camera, else None."""
    intr = cam.intrinsics
    centre = corners_world.mean(axis=0)
    if tag_viewing_cos(corners_world, cam.centre_world) <= 0.0:
        return None
    pts = np.vstack([corners_world, centre[None]])
    uv, pc = _project(cam, pts)
    if np.any(pc[:, 2] <= 1e-3):
        return None
    inside = (
        (uv[:, 0] >= -0.5)
        & (uv[:, 0] <= intr.width - 0.5)
        & (uv[:, 1] >= -0.5)
        & (uv[:, 1] <= intr.height - 0.5)
    )
    if not np.all(inside):
        return None
    # Occlusion: the surface hit through each projected corner must be the tag's own panel.
    _, label = cast_pixels(scene, intr, cam.world_from_cam, uv)
    if np.any(label != panel_label):
        return None
    return uv[:4].copy()


def _truth(
    marker_map: MarkerMap, rig: RigSpec, config: SimConfig, scene: Scene, timing: dict
) -> SimTruth:
    panel_of_tag: dict[tuple[str, int], int] = {}
    for k, p in enumerate(scene.panels):
        for t in p.tags:
            panel_of_tag[(p.group, t.marker_id)] = k + 1
    corners_by_id = marker_map.corners_by_id()
    dpanels = [k + 1 for k, p in enumerate(scene.panels) if p.group == "distractor"]
    corners: dict[str, dict[int, np.ndarray]] = {}
    dcorners: dict[str, list[tuple[int, np.ndarray]]] = {}
    for cam in rig.cameras:
        corners[cam.name] = {}
        for marker_id, c in corners_by_id.items():
            label = panel_of_tag.get(("object", marker_id))
            if label is None:
                continue
            uv = _visible_corners(scene, cam, np.asarray(c, dtype=float), label)
            if uv is not None:
                corners[cam.name][marker_id] = uv
        dcorners[cam.name] = []
        for d, label in zip(config.distractors, dpanels, strict=True):
            uv = _visible_corners(scene, cam, d.corners_world(), label)
            if uv is not None:
                dcorners[cam.name].append((int(d.marker_id), uv))
    return SimTruth(
        world_from_cam={c.name: c.world_from_cam.copy() for c in rig.cameras},
        intrinsics={c.name: c.intrinsics for c in rig.cameras},
        serial={c.name: c.serial for c in rig.cameras},
        depth_scale={c.name: float(c.depth_scale) for c in rig.cameras},
        time_offset_ns={c.name: int(c.time_offset_ns) for c in rig.cameras},
        frame_period_ns={c.name: int(c.frame_period_ns) for c in rig.cameras},
        corners_px=corners,
        distractor_corners_px=dcorners,
        frame_numbers={n: t[0] for n, t in timing.items()},
        nominal_timestamps_ns={n: t[1] for n, t in timing.items()},
        floor_normal_world=np.asarray(rig.floor_normal_world, dtype=float).copy(),
        floor_offset_m=float(rig.floor_offset_m),
        distractors=list(config.distractors),
        seed=int(config.seed),
    )


# ----------------------------------------------------------------------------- entry points


def session_dictionary(marker_map: MarkerMap, config: SimConfig) -> str:
    """The tag dictionary a session is printed with."""
    return _printed_dictionary(marker_map, config.dictionary)


def _printed_dictionary(marker_map: MarkerMap, dictionary: str | None) -> str:
    """`dictionary` if given, else the map's recorded one, else DICT_APRILTAG_36h11."""
    return dictionary or marker_map.dictionary or "DICT_APRILTAG_36h11"


def make_scene(marker_map: MarkerMap, rig: RigSpec, config: SimConfig) -> Scene:
    """The ray-casting scene of a session (object, floor, distractors)."""
    return build_scene(
        marker_map,
        rig.floor_normal_world,
        rig.floor_offset_m,
        distractors=config.distractors,
        dictionary=session_dictionary(marker_map, config),
        seed=config.seed,
    )


def _as_built(
    marker_map: MarkerMap, rig: RigSpec, config: SimConfig
) -> tuple[MarkerMap, RigSpec, list[CameraImaging]]:
    """The object and the cameras as they really are (config.realism's draws; `ideal`: the
    map and the rig themselves) and every camera's image chain."""
    real = config.realism
    true_map = perturbed_marker_map(marker_map, real, config.seed)
    cameras = [true_camera(cam, real, config.seed, ci) for ci, cam in enumerate(rig.cameras)]
    true_rig = (
        rig
        if all(a is b for a, b in zip(cameras, rig.cameras, strict=True))
        else replace(rig, cameras=cameras)
    )
    imaging = [
        camera_imaging(real, config.blur_sigma_px, config.seed, ci) for ci in range(len(cameras))
    ]
    return true_map, true_rig, imaging


def simulate_session(
    marker_map: MarkerMap, rig: RigSpec, config: SimConfig | None = None
) -> SimSession:
    """Simulate every camera of `rig` looking at `marker_map`'s object. Deterministic by seed.

    Streams are InMemoryStreams (or lazy SimStreams with config.lazy); frames carry image,
    depth_m (float32 Z, metres) and confidence (ZED convention), or no depth with
    config.with_depth=False. Ground truth is in SimSession.truth only. With config.realism
    `real` the images show the true object and cameras (truth: their intrinsics and tag
    corners) while the streams carry the stated intrinsics and the session the given map.
    """
    config = config if config is not None else SimConfig()
    true_map, true_rig, imaging = _as_built(marker_map, rig, config)
    scene = make_scene(true_map, true_rig, config)
    streams: list[InMemoryStream | SimStream] = []
    timing = {}
    banks = _Banks(config.seed)
    for ci, (cam, true_cam) in enumerate(zip(rig.cameras, true_rig.cameras, strict=True)):
        view = render_view(
            scene, true_cam.intrinsics, cam.world_from_cam, config.supersample, config.color
        )
        numbers, nominal, stamps = _timing(cam, ci, config)
        timing[cam.name] = (numbers, nominal)
        sim = _CameraSim(
            cam=cam,
            cam_index=ci,
            config=config,
            imager=_Imager.of(view, config, imaging[ci]),
            depth=_depth_model(view, true_cam, ci, config, banks) if config.with_depth else None,
            frame_numbers=numbers,
            stamps_ns=stamps,
            banks=banks,
        )
        stream = SimStream(sim)
        streams.append(stream if config.lazy else stream.to_in_memory())
    truth = _truth(true_map, true_rig, config, scene, timing)
    if config.realism.name != "ideal":
        truth.realism = {
            "name": config.realism.name,
            "stated_intrinsics": {c.name: c.intrinsics.to_json() for c in rig.cameras},
            "tag_corners_m": {
                str(i): c.tolist() for i, c in sorted(true_map.corners_by_id().items())
            },
            "cameras": {
                c.name: {
                    "gamma": im.gamma,
                    "blur_sigma_px": im.blur_sigma_px,
                    "sharpen": im.sharpen,
                    "exposure": im.exposure,
                    "jpeg_quality": im.jpeg_quality,
                }
                for c, im in zip(rig.cameras, imaging, strict=True)
            },
        }
    return SimSession(streams=streams, truth=truth, marker_map=marker_map, rig=rig, config=config)


def right_from_left_pose(world_from_left: np.ndarray, baseline_m: float) -> np.ndarray:
    """world_from_cam of the right camera of a rectified pair (+baseline along the left's x)."""
    T = np.eye(4)
    T[0, 3] = baseline_m
    return np.asarray(world_from_left, dtype=float) @ T


def render_stereo_frames(
    marker_map: MarkerMap,
    rig: RigSpec,
    config: SimConfig | None = None,
    baseline_m: float = 0.12,
) -> Iterator[StereoPair]:
    """Rectified (left, right) uint8 image pairs of every camera and frame, camera by camera.

    The left image model is the same as simulate_session's (same render, blur and timestamps;
    its noise is drawn from a separate stream); the right camera is the left one translated by
    +baseline_m along its x axis, with the same intrinsics. Deterministic by seed.
    """
    config = config if config is not None else SimConfig()
    true_map, true_rig, imaging = _as_built(marker_map, rig, config)
    scene = make_scene(true_map, true_rig, config)
    banks = _Banks(config.seed)
    for ci, (cam, true_cam) in enumerate(zip(rig.cameras, true_rig.cameras, strict=True)):
        means = []
        for pose in (cam.world_from_cam, right_from_left_pose(cam.world_from_cam, baseline_m)):
            view = render_view(scene, true_cam.intrinsics, pose, config.supersample, config.color)
            means.append(_Imager.of(view, config, imaging[ci]))
        numbers, _, stamps = _timing(cam, ci, config)
        bank = banks.get(means[0].mean_grey.shape)
        for k, (number, stamp) in enumerate(zip(numbers, stamps, strict=True)):
            rng = _rng(config, ci, _P_STEREO, number)
            yield StereoPair(
                camera_name=cam.name,
                index=k,
                timestamp_ns=stamp,
                left=_noisy_image(means[0], config, rng, bank),
                right=_noisy_image(means[1], config, rng, bank),
            )


def spare_print_distractor(
    marker_map: MarkerMap,
    rig: RigSpec,
    marker_id: int | None = None,
    distances_m: tuple[float, ...] = (0.95, 1.1, 1.25),
    seed: int = 0,
    paper_thickness_m: float = 3e-4,
    dictionary: str | None = None,
) -> Distractor:
    """A spare print of one of the map's tags lying flat on the floor, seen whole by a camera.

    Default marker: the map's "top" face tag (else its first id), at its own size, randomly
    turned (by seed). Candidate spots lie on rings `distances_m` from the object's centre (clear
    of a box's footprint), every 15 deg; the spot most cameras see whole wins.
    """
    dictionary = _printed_dictionary(marker_map, dictionary)
    if marker_id is None:
        top = marker_map.face_named("top")
        marker_id = int(top.ids[0]) if top is not None else int(marker_map.ids[0])
    size = marker_map.tag_size_m(marker_id)
    n = np.asarray(rig.floor_normal_world, dtype=float)
    e1, e2 = floor_basis(n)
    centre = object_centre(marker_map)
    foot = centre - (np.dot(centre, n) - rig.floor_offset_m) * n
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0xD157]))
    yaw = rng.uniform(0.0, 2.0 * np.pi)
    rot = np.cos(yaw) * np.column_stack([e1, e2]) + np.sin(yaw) * np.column_stack([e2, -e1])
    R = np.column_stack([rot[:, 0], rot[:, 1], n])
    best, best_seen = None, 0
    for dist in distances_m:
        for az in np.radians(np.arange(0.0, 360.0, 15.0)):
            pos = foot + dist * (np.cos(az) * e1 + np.sin(az) * e2) + paper_thickness_m * n
            cand = Distractor(int(marker_id), make_pose(R, pos), size)
            scene = build_scene(
                marker_map, n, rig.floor_offset_m, distractors=[cand], dictionary=dictionary
            )
            label = len(scene.panels)  # the distractor is the last panel
            seen = sum(
                _visible_corners(scene, cam, cand.corners_world(), label) is not None
                for cam in rig.cameras
            )
            if seen > best_seen:
                best, best_seen = cand, seen
    if best is None:
        raise ValueError("no spot on the floor where a camera sees the whole spare print")
    return best
