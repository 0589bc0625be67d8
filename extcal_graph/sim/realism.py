"""How imperfect a simulated rig is: `ideal` (the cameras are what their files say, the box is its
map, an affine sensor) or `real` (a rig as imperfect as the real ones measured, docs/simulator.md
"Realism").

`real` draws, per camera, true intrinsics off the stated ones (the streams keep the stated ones),
and per tag, its placement on the object off the map (the session keeps the map); per camera an
image chain fitted to real webcams: optical blur, exposure, a power-law tone curve with gamma in
1.5-3, sharpening, signal-dependent noise and JPEG (DCT block) compression of every frame.
Every draw comes from the session seed; `ideal` draws nothing.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import cv2
import numpy as np

from extcal_graph.camera import IntrinsicsSigma, PinholeIntrinsics
from extcal_graph.geometry import rodrigues
from extcal_graph.markers import MarkerFace, MarkerMap
from extcal_graph.sim.rig import SimCamera

REALISM_CHOICES = ("ideal", "real")
# SeedSequence purposes of the realism draws (session.py uses 1-5).
_P_CAMERA, _P_MAP, _P_JPEG = 11, 12, 13


@dataclass(frozen=True)
class Realism:
    """The imperfections of a simulated rig; the defaults are `ideal` (none)."""

    name: str = "ideal"
    # The cameras: true fx, fy = stated x (1 + N(0, focal_sigma_rel)) (one draw for both),
    # true cx, cy = stated + N(0, principal_sigma_px) each; the streams carry the stated ones.
    focal_sigma_rel: float = 0.0
    principal_sigma_px: float = 0.0
    # The object as built: each tag moved in its face's plane by N(0, sigma) mm per axis and
    # turned about its normal by N(0, sigma) deg (a tag glued by hand); the session keeps the map.
    tag_sigma_trans_mm: float = 0.0
    tag_sigma_rot_deg: float = 0.0
    # Image chain (gamma_range None: SimConfig's affine grey = offset + gain x light).
    gamma_range: tuple[float, float] | None = None  # encoded = light^(1/gamma), per camera
    white_range: tuple[float, float] = (0.75, 0.95)  # lit paper's encoded level, of full scale
    black_grey: float = 0.0  # pedestal, grey levels
    blur_range_px: tuple[float, float] | None = None  # per-camera optical blur sigma (else config)
    sharpen_range: tuple[float, float] = (0.0, 0.0)  # unsharp-mask amount, per camera
    sharpen_sigma_px: float = 1.0
    read_noise_grey: float = 0.0  # noise sigma^2 = read^2 + shot^2 x level / 255 (else config)
    shot_noise_grey: float = 0.0
    jpeg_quality: int | None = None  # every frame through JPEG at this quality (None: no)


IDEAL = Realism()
REAL = Realism(
    name="real",
    focal_sigma_rel=0.002,
    principal_sigma_px=1.0,
    tag_sigma_trans_mm=0.5,
    tag_sigma_rot_deg=0.1,
    gamma_range=(1.5, 3.0),
    white_range=(0.75, 0.95),
    black_grey=2.0,
    blur_range_px=(0.3, 0.6),
    sharpen_range=(0.2, 1.0),
    sharpen_sigma_px=1.0,
    read_noise_grey=1.0,
    shot_noise_grey=2.5,
    jpeg_quality=85,
)


def realism_preset(name: str) -> Realism:
    """The preset named `name` (`ideal` or `real`); ValueError names the choices."""
    presets = {"ideal": IDEAL, "real": REAL}
    if name not in presets:
        raise ValueError(f"unknown sim realism {name!r}: choose one of {', '.join(presets)}")
    return presets[name]


@dataclass(frozen=True)
class CameraImaging:
    """One camera's drawn image chain (gamma None: the ideal affine sensor)."""

    blur_sigma_px: float
    gamma: float | None = None
    exposure: float = 1.0  # linear light x exposure, then the tone curve
    black_grey: float = 0.0
    sharpen: float = 0.0
    sharpen_sigma_px: float = 1.0
    read_noise_grey: float = 0.0
    shot_noise_grey: float = 0.0
    jpeg_quality: int | None = None


def _rng(seed: int, *more: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([int(seed), *map(int, more)]))


def true_intrinsics(
    stated: PinholeIntrinsics, realism: Realism, seed: int, cam_index: int
) -> PinholeIntrinsics:
    """The camera's true intrinsics: `stated` itself for `ideal`, else drawn off it."""
    if realism.focal_sigma_rel == 0.0 and realism.principal_sigma_px == 0.0:
        return stated
    rng = _rng(seed, cam_index, _P_CAMERA, 0)
    f = 1.0 + realism.focal_sigma_rel * rng.standard_normal()
    dc = realism.principal_sigma_px * rng.standard_normal(2)
    return replace(
        stated,
        fx=stated.fx * f,
        fy=stated.fy * f,
        cx=stated.cx + float(dc[0]),
        cy=stated.cy + float(dc[1]),
        distortion=np.asarray(stated.distortion, dtype=float).copy(),
    )


def stated_intrinsics_sigma(stated: PinholeIntrinsics, realism: Realism) -> IntrinsicsSigma | None:
    """The uncertainty a simulated camera states for its intrinsics: the sigmas the preset
    draws its true intrinsics with (origin `sim`); None (exact) when it draws none."""
    if realism.focal_sigma_rel == 0.0 and realism.principal_sigma_px == 0.0:
        return None
    f, c = realism.focal_sigma_rel, realism.principal_sigma_px
    return IntrinsicsSigma(f * stated.fx, f * stated.fy, c, c, origin="sim")


def stated_marker_map(marker_map: MarkerMap, realism: Realism) -> MarkerMap:
    """The map as a simulated session states it: `marker_map` with the preset's tag placement
    sigmas as its `tag_sigma_mm` / `tag_sigma_deg` entries when the preset moves the tags;
    `marker_map` itself otherwise."""
    if realism.tag_sigma_trans_mm == 0.0 and realism.tag_sigma_rot_deg == 0.0:
        return marker_map
    return replace(
        marker_map,
        tag_sigma_mm=realism.tag_sigma_trans_mm,
        tag_sigma_deg=realism.tag_sigma_rot_deg,
    )


def true_camera(cam: SimCamera, realism: Realism, seed: int, cam_index: int) -> SimCamera:
    """The camera as it really is: `cam` itself for `ideal`; else its true intrinsics and a
    depth scale times stated / true fx (stereo Z = f B / d, computed with the stated f)."""
    intr = true_intrinsics(cam.intrinsics, realism, seed, cam_index)
    if intr is cam.intrinsics:
        return cam
    scale = cam.depth_scale * cam.intrinsics.fx / intr.fx
    return replace(cam, intrinsics=intr, depth_scale=float(scale))


def camera_imaging(
    realism: Realism, blur_sigma_px: float, seed: int, cam_index: int
) -> CameraImaging:
    """One camera's image chain; `ideal` (gamma_range None) keeps `blur_sigma_px` and no draw."""
    if realism.gamma_range is None:
        return CameraImaging(blur_sigma_px=blur_sigma_px)
    rng = _rng(seed, cam_index, _P_CAMERA, 1)
    gamma = float(rng.uniform(*realism.gamma_range))
    white = float(rng.uniform(*realism.white_range))
    blur = float(rng.uniform(*realism.blur_range_px)) if realism.blur_range_px else blur_sigma_px
    sharpen = float(rng.uniform(*realism.sharpen_range))
    # lit paper (reflectance 0.85, shading up to 1) reaches `white` of full scale after the curve
    exposure = white**gamma / 0.85
    return CameraImaging(
        blur_sigma_px=blur,
        gamma=gamma,
        exposure=exposure,
        black_grey=realism.black_grey,
        sharpen=sharpen,
        sharpen_sigma_px=realism.sharpen_sigma_px,
        read_noise_grey=realism.read_noise_grey,
        shot_noise_grey=realism.shot_noise_grey,
        jpeg_quality=realism.jpeg_quality,
    )


def encode_light(blurred_linear: np.ndarray, imaging: CameraImaging) -> np.ndarray:
    """Mean grey levels (float32, before noise) of a blurred linear image, by the tone curve."""
    light = np.clip(blurred_linear * np.float32(imaging.exposure), 0.0, 1.0)
    enc = np.power(light, np.float32(1.0 / imaging.gamma), dtype=np.float32)
    grey = np.float32(imaging.black_grey) + np.float32(255.0 - imaging.black_grey) * enc
    if imaging.sharpen > 0:
        soft = cv2.GaussianBlur(
            grey, (0, 0), imaging.sharpen_sigma_px, borderType=cv2.BORDER_REFLECT
        )
        grey = grey + np.float32(imaging.sharpen) * (grey - soft)
    return grey.astype(np.float32)


def noise_sigma_grey(mean_grey: np.ndarray, imaging: CameraImaging) -> np.ndarray:
    """Per-pixel noise sigma (float32): sqrt(read^2 + shot^2 x level / 255)."""
    level = np.clip(mean_grey, 0.0, 255.0) / np.float32(255.0)
    var = np.float32(imaging.read_noise_grey**2) + np.float32(imaging.shot_noise_grey**2) * level
    return np.sqrt(var).astype(np.float32)


def compress(image: np.ndarray, quality: int) -> np.ndarray:
    """The image through JPEG at `quality` (8x8 DCT blocks, the artefacts of intra-coded video)."""
    ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:  # pragma: no cover - OpenCV encodes any uint8 image
        raise RuntimeError("JPEG encoding failed")
    flags = cv2.IMREAD_GRAYSCALE if image.ndim == 2 else cv2.IMREAD_COLOR
    return cv2.imdecode(buf, flags)


def perturbed_marker_map(marker_map: MarkerMap, realism: Realism, seed: int) -> MarkerMap:
    """The object as built: every tag moved in its own plane and turned about its normal (by
    realism's sigmas). `marker_map` itself when both are 0."""
    if realism.tag_sigma_trans_mm == 0.0 and realism.tag_sigma_rot_deg == 0.0:
        return marker_map
    rng = _rng(seed, _P_MAP)
    faces = []
    for f in marker_map.faces:
        corners = np.array(f.corners_m, dtype=float, copy=True)
        for k in range(len(corners)):
            c = corners[k]
            centre = c.mean(axis=0)
            u = c[1] - c[0]
            v = c[3] - c[0]
            n = np.cross(u, v)
            n /= np.linalg.norm(n)
            u /= np.linalg.norm(u)
            v = np.cross(n, u)
            shift = 1e-3 * realism.tag_sigma_trans_mm * rng.standard_normal(2)
            angle = np.radians(realism.tag_sigma_rot_deg) * rng.standard_normal()
            R = rodrigues(n * angle)
            moved = (c - centre) @ R.T + centre + shift[0] * u + shift[1] * v
            corners[k] = moved
        faces.append(MarkerFace(name=f.name, ids=f.ids.copy(), corners_m=corners))
    return replace(marker_map, faces=faces)
