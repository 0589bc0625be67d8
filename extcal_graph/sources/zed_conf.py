"""ZED factory calibration files (SN<serial>.conf) and the stereo rectification they define.

Layout (Stereolabs' zed-opencv-native and zed-open-capture samples, and the writer in
zed-opencv-calibration): INI sections `[LEFT_CAM_<RES>]` / `[RIGHT_CAM_<RES>]` with fx fy cx cy and
(older files) k1 k2 p1 p2 k3 per resolution, and (ZED 2/2i/X factory files, Stereolabs' writer) one
`[LEFT_DISTO]` / `[RIGHT_DISTO]` with the 8-term OpenCV rational model k1 k2 p1 p2 k3 k4 k5 k6.
When both exist the 8-term model is used: it is the SDK 5.x's raw distortion, and with it
stereoRectify reproduces the SDK's rectified camera of a real ZED 2i to 0.003 px (the 5-term
k's: 0.8 px off); `[STEREO]` with Baseline, TY, TZ in
millimetres and per-resolution RX_<RES>, CV_<RES>, RZ_<RES> (a Rodrigues vector, radians).
The writer stores OpenCV stereoCalibrate's right_from_left (R, T) as Baseline = -T[0], TY = T[1],
TZ = T[2], (RX, CV, RZ) = Rodrigues(R); this module inverts exactly that.
"""

from __future__ import annotations

import configparser
import logging
import re
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from extcal_graph.camera import PinholeIntrinsics
from extcal_graph.errors import InputError

log = logging.getLogger(__name__)

MM_TO_M = 1e-3

# Single-image size of each ZED resolution mode -> the conf file's section suffix.
ZED_MODES: dict[tuple[int, int], str] = {
    (2208, 1242): "2K",
    (1920, 1080): "FHD",
    (1280, 720): "HD",
    (672, 376): "VGA",
    (1920, 1200): "FHD1200",
    (960, 600): "SVGA",
    (3840, 2160): "4K",  # Stereolabs' writer spells the section [LEFT_CAM_4k]
    (3200, 1800): "QHDPLUS",  # a centred crop of 4K (saveCalibZED)
}
# Modes a non-native size may be scaled from (same aspect ratio), preferred first.
_SCALE_FROM = ["HD", "FHD", "2K", "VGA", "FHD1200", "SVGA", "4K", "QHDPLUS"]
_MODE_SIZE = {v: k for k, v in ZED_MODES.items()}


@dataclass(frozen=True)
class CameraCalib:
    """One eye's raw (unrectified) pinhole + OpenCV distortion (5 or 8 terms)."""

    fx: float
    fy: float
    cx: float
    cy: float
    distortion: np.ndarray

    @property
    def K(self) -> np.ndarray:  # noqa: N802
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def scaled(self, factor: float) -> CameraCalib:
        return CameraCalib(
            fx=self.fx * factor,
            fy=self.fy * factor,
            cx=(self.cx + 0.5) * factor - 0.5,
            cy=(self.cy + 0.5) * factor - 0.5,
            distortion=self.distortion.copy(),
        )


@dataclass(frozen=True)
class StereoCalib:
    """A stereo pair's factory calibration at one image size.

    right_from_left_R / right_from_left_t_m: OpenCV stereoCalibrate's convention,
    x_right = R x_left + t.
    """

    serial: str | None
    width: int
    height: int
    resolution: str
    left: CameraCalib
    right: CameraCalib
    right_from_left_R: np.ndarray
    right_from_left_t_m: np.ndarray
    source: Path | None = None

    @property
    def baseline_m(self) -> float:
        return float(np.linalg.norm(self.right_from_left_t_m))


@dataclass
class Rectification:
    """Rectification maps of both eyes and the rectified left intrinsics + baseline."""

    intrinsics: PinholeIntrinsics
    baseline_m: float
    map_left: tuple[np.ndarray, np.ndarray]
    map_right: tuple[np.ndarray, np.ndarray]

    def rectify(self, left: np.ndarray, right: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        left_r = cv2.remap(left, *self.map_left, interpolation=cv2.INTER_LINEAR)
        right_r = cv2.remap(right, *self.map_right, interpolation=cv2.INTER_LINEAR)
        return left_r, right_r


def find_conf_file(conf: str | Path, serial: str | None) -> Path:
    """Resolve `conf` (a SN<serial>.conf file, or a folder holding them) for `serial`."""
    p = Path(conf)
    if p.is_file():
        m = re.fullmatch(r"SN(\d+)\.conf", p.name, flags=re.IGNORECASE)
        if serial is not None and m is not None and m.group(1) != str(serial):
            log.warning("%s is named for serial %s but the recording is %s", p, m.group(1), serial)
        return p
    if p.is_dir():
        if serial is None:
            raise InputError(
                p,
                "the recording's camera serial is unknown, so no SN<serial>.conf can be chosen",
                "pass the calibration file itself (source.conf=/path/SN12345.conf)",
            )
        for cand in (p / f"SN{serial}.conf", p / f"sn{serial}.conf"):
            if cand.is_file():
                return cand
        raise InputError(
            p,
            f"no factory calibration file SN{serial}.conf in this folder",
            f"copy SN{serial}.conf from /usr/local/zed/settings/ (Linux) or "
            "C:/ProgramData/Stereolabs/settings/ of the recording machine, or download it from "
            f"Stereolabs' calibration server for serial {serial}",
        )
    raise InputError(
        p,
        "calibration file or folder does not exist",
        "point source.conf at SN<serial>.conf or at a folder of them",
    )


def _read_sections(path: Path) -> dict[str, configparser.SectionProxy]:
    """The file's sections by upper-case name (Stereolabs' writer spells `[LEFT_CAM_4k]`)."""
    cp = configparser.ConfigParser(strict=False, interpolation=None)
    try:
        cp.read_string(path.read_text(encoding="utf-8", errors="replace"), source=str(path))
    except configparser.Error as exc:
        raise InputError(
            path, f"not an INI-style ZED calibration file ({exc})", "use the factory file"
        ) from None
    return {name.upper(): cp[name] for name in cp.sections()}


def calibrated_sizes(conf: str | Path, serial: str | None = None) -> set[tuple[int, int]]:
    """Single-eye image sizes of the ZED modes the file has a [LEFT_CAM_<mode>] section for."""
    sections = _read_sections(find_conf_file(conf, serial))
    return {size for size, res in ZED_MODES.items() if f"LEFT_CAM_{res}" in sections}


def _num(section: configparser.SectionProxy, key: str, path: Path) -> float:
    raw = section.get(key)
    if raw is None:
        raise InputError(path, f"[{section.name}] has no '{key}'", "use an unmodified factory file")
    try:
        return float(raw.strip())
    except ValueError:
        raise InputError(
            path,
            f"[{section.name}] {key} = {raw!r} is not a number",
            "use an unmodified factory file (decimal point '.', not ',')",
        ) from None


def _opt(section: configparser.SectionProxy | None, key: str, default: float, path: Path) -> float:
    """An optional number: default when absent, else read (and checked) like _num."""
    if section is None or section.get(key) is None:
        return default
    return _num(section, key, path)


def _resolution_for(
    width: int, height: int, sections: dict, path: Path, resolution: str | None
) -> tuple[str, float]:
    """The conf section suffix to read and the factor scaling it to width x height."""
    if resolution is not None:
        res = resolution.upper()
        w0, h0 = _MODE_SIZE.get(res, (width, height))
        return res, width / w0
    res = ZED_MODES.get((width, height))
    if res is not None and (f"LEFT_CAM_{res}" in sections) != (f"RIGHT_CAM_{res}" in sections):
        have, lack = ("LEFT", "RIGHT") if f"LEFT_CAM_{res}" in sections else ("RIGHT", "LEFT")
        raise InputError(
            path,
            f"no [{lack}_CAM_{res}] section for {width}x{height} images (the file has "
            f"[{have}_CAM_{res}] only)",
            "use the camera's unmodified factory SN<serial>.conf: Stereolabs writes both eyes "
            "of every mode",
        )
    if res is not None and f"LEFT_CAM_{res}" in sections:
        return res, 1.0
    for cand in _SCALE_FROM:
        w0, h0 = _MODE_SIZE[cand]
        if f"LEFT_CAM_{cand}" in sections and abs(w0 * height - h0 * width) <= max(w0, h0) // 100:
            log.warning(
                "%s: the file has no section for %dx%d images; SCALING [LEFT_CAM_%s] (%dx%d) by "
                "%.4f. This is right only for a resized image, not for a cropped sensor mode: "
                "check source.resolution, or use the camera's own SN<serial>.conf",
                path,
                width,
                height,
                cand,
                w0,
                h0,
                width / w0,
            )
            return cand, width / w0
    have = sorted(s for s in sections if s.startswith("LEFT_CAM_"))
    raise InputError(
        path,
        f"no calibration section for a {width}x{height} image (sections: {', '.join(have)})",
        "use the SN<serial>.conf of the camera that made the recording",
    )


def _eye(sections: dict, side: str, res: str, path: Path) -> CameraCalib:
    """One eye at one mode: fx fy cx cy of [<side>_CAM_<res>]; the lens model the ZED SDK 5.x uses:
    [<side>_DISTO] (8-term OpenCV rational model, k1 k2 p1 p2 k3 k4 k5 k6) when the file has it,
    else the section's own 5-term k1 k2 p1 p2 k3 (older files)."""
    sec = sections.get(f"{side}_CAM_{res}")
    if sec is None:
        raise InputError(path, f"no [{side}_CAM_{res}] section", "use an unmodified factory file")
    fx, fy, cx, cy = (_num(sec, k, path) for k in ("fx", "fy", "cx", "cy"))
    disto = sections.get(f"{side}_DISTO")
    if disto is not None and disto.get("p1") is None and disto.get("k4") is not None:
        raise InputError(
            path,
            f"[{side}_DISTO] holds a fisheye model, which this reader does not support",
            "open the recording with the ZED SDK (source=zed_sdk)",
        )
    if disto is not None:
        keys = ("k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6")
        dist = [_opt(disto, k, 0.0, path) for k in keys]
        if not any(dist[5:]):
            dist = dist[:5]
    elif sec.get("k1") is not None:
        dist = [_opt(sec, k, 0.0, path) for k in ("k1", "k2", "p1", "p2", "k3")]
    else:
        dist = [0.0] * 5
        log.warning("%s: [%s_CAM_%s] has no distortion terms; assuming none", path, side, res)
    return CameraCalib(fx=fx, fy=fy, cx=cx, cy=cy, distortion=np.asarray(dist, dtype=float))


def read_zed_conf(
    conf: str | Path,
    width: int,
    height: int,
    serial: str | None = None,
    resolution: str | None = None,
) -> StereoCalib:
    """Read the factory calibration for one single-eye image size (e.g. 1280x720 -> [*_CAM_HD]).

    `conf` may be the file or a folder holding SN<serial>.conf files. A size that is not a ZED mode
    of the file is served by scaling a section of the same aspect ratio (logged as a warning).
    """
    path = find_conf_file(conf, serial)
    sections = _read_sections(path)
    if "STEREO" not in sections:
        raise InputError(path, "no [STEREO] section", "use an unmodified factory SN<serial>.conf")
    res, factor = _resolution_for(width, height, sections, path, resolution)
    left = _eye(sections, "LEFT", res, path)
    right = _eye(sections, "RIGHT", res, path)
    if factor != 1.0:
        left, right = left.scaled(factor), right.scaled(factor)
    st = sections["STEREO"]
    baseline_mm = _num(st, "Baseline", path)
    ty_mm = _opt(st, f"TY_{res}", _opt(st, "TY", 0.0, path), path)
    tz_mm = _opt(st, f"TZ_{res}", _opt(st, "TZ", 0.0, path), path)
    rvec = np.array([_opt(st, f"{k}_{res}", 0.0, path) for k in ("RX", "CV", "RZ")])
    R, _ = cv2.Rodrigues(rvec)
    t_m = np.array([-baseline_mm, ty_mm, tz_mm]) * MM_TO_M
    if not 0.01 < abs(baseline_mm) * MM_TO_M < 1.0:
        raise InputError(
            path,
            f"Baseline = {baseline_mm} is not a stereo baseline in millimetres",
            "use an unmodified factory file",
        )
    m = re.fullmatch(r"SN(\d+)\.conf", path.name, flags=re.IGNORECASE)
    return StereoCalib(
        serial=serial if serial is not None else (m.group(1) if m else None),
        width=width,
        height=height,
        resolution=res,
        left=left,
        right=right,
        right_from_left_R=R,
        right_from_left_t_m=t_m,
        source=path,
    )


def rectify_transforms(
    calib: StereoCalib,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(R1, R2, P1, P2) as Stereolabs' SDK-free samples compute them:
    cv2.stereoRectify(..., CALIB_ZERO_DISPARITY, alpha=0)."""
    size = (calib.width, calib.height)
    R1, R2, P1, P2, _Q, _roi1, _roi2 = cv2.stereoRectify(
        calib.left.K,
        calib.left.distortion,
        calib.right.K,
        calib.right.distortion,
        size,
        np.asarray(calib.right_from_left_R, dtype=float),
        np.asarray(calib.right_from_left_t_m, dtype=float).reshape(3, 1),
        flags=cv2.CALIB_ZERO_DISPARITY,
        alpha=0,
        newImageSize=size,
    )
    return R1, R2, P1, P2


def stereo_rectification(calib: StereoCalib) -> Rectification:
    """Rectification maps, rectified intrinsics and baseline (see rectify_transforms)."""
    size = (calib.width, calib.height)
    R1, R2, P1, P2 = rectify_transforms(calib)
    map_l = cv2.initUndistortRectifyMap(
        calib.left.K, calib.left.distortion, R1, P1, size, cv2.CV_32FC1
    )
    map_r = cv2.initUndistortRectifyMap(
        calib.right.K, calib.right.distortion, R2, P2, size, cv2.CV_32FC1
    )
    intr = PinholeIntrinsics(
        width=calib.width,
        height=calib.height,
        fx=float(P1[0, 0]),
        fy=float(P1[1, 1]),
        cx=float(P1[0, 2]),
        cy=float(P1[1, 2]),
    )
    baseline_m = float(-P2[0, 3] / P2[0, 0])
    return Rectification(intrinsics=intr, baseline_m=baseline_m, map_left=map_l, map_right=map_r)
