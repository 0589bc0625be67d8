"""Camera intrinsics from the files other tools write (docs/recordings-video.md).

- `.json`: the open recording format's camera.json (docs/recording-format.md), one camera.
- `.toml`: caliscope's `camera_array.toml` or `config.toml`: tables `[cameras.N]` or `[cam_N]`
  with `size = [w, h]`, `matrix` (3x3 K), `distortions` ([k1 k2 p1 p2 k3]), `rotation_count`.
- `.yaml` / `.yml`: a kalibr camchain / TagSLAM cameras.yaml (one top-level key per camera,
  extcal_graph/sources/kalibr_yaml.py), or one camera's OpenCV FileStorage file (`%YAML:1.0` or
  `%YAML 1.2`, `camera_matrix` + `distortion_coefficients` + `image_width` / `image_height`) or ROS
  camera_calibration file (the same keys, `data:` lists); `distortion_model: equidistant` (or
  `fisheye`) there means the fisheye model with 4 coefficients [k1 k2 k3 k4].

Every reader returns {camera name in the file: PinholeIntrinsics}; `match_camera` picks a
video's camera by name or by the number in it (`cam_0.mp4` <- `[cameras.0]`, `cam0:`, `[cam_0]`).
"""

from __future__ import annotations

import math
import re
import tomllib
from collections.abc import Mapping
from pathlib import Path

import cv2
import numpy as np
import yaml

from extcal_graph.camera import LENS_EQUIDISTANT, LENS_PINHOLE, PinholeIntrinsics
from extcal_graph.errors import InputError
from extcal_graph.sources.folder import read_camera_json
from extcal_graph.sources.kalibr_yaml import parse_camera_entry

SUFFIXES = (".json", ".toml", ".yaml", ".yml")
FIX_FORMATS = (
    "give camera.json (docs/recording-format.md), caliscope's camera_array.toml, a kalibr "
    "cameras.yaml or an OpenCV calibration yaml (docs/recordings-video.md)"
)
OPENCV_K_KEYS = ("camera_matrix", "cameraMatrix", "K")
OPENCV_D_KEYS = ("distortion_coefficients", "dist_coeffs", "distCoeffs", "D")
EQUIDISTANT_NAMES = ("equidistant", "fisheye")  # sensor_msgs/distortion_models.h


def read_intrinsics_file(path: str | Path) -> dict[str, PinholeIntrinsics]:
    """{camera name: intrinsics} of one file (format by suffix); InputError naming the file."""
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "intrinsics file does not exist", "check source.intrinsics")
    suffix = path.suffix.lower()
    if suffix == ".json":
        intr, _ = read_camera_json(path)
        return {path.stem: intr}
    if suffix == ".toml":
        return read_caliscope_toml(path)
    if suffix in (".yaml", ".yml"):
        return read_calibration_yaml(path)
    raise InputError(path, f"unknown intrinsics format {suffix!r}", FIX_FORMATS)


def _distortion(path: Path, cam: str, values: object) -> np.ndarray:
    """OpenCV [k1 k2 p1 p2 k3] from 4, 5 or more coefficients (more only when the rest are 0)."""
    try:
        d = np.asarray(values, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        d = np.zeros(0) + np.nan
    if d.size < 4 or not np.all(np.isfinite(d)) or np.any(d[5:] != 0):
        raise InputError(
            path,
            f"camera {cam!r}: distortion {values!r} is not 4 or 5 finite OpenCV plumb_bob "
            "coefficients [k1 k2 p1 p2 (k3)]",
            "calibrate with OpenCV's 5-term model (rational / fisheye models are not supported)",
        )
    out = np.zeros(5)
    out[: min(5, d.size)] = d[:5]
    return out


def _fisheye_distortion(path: Path, cam: str, values: object) -> np.ndarray:
    """cv2.fisheye's [k1 k2 k3 k4]: exactly 4 finite coefficients."""
    try:
        d = np.asarray(values, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        d = np.zeros(0)
    if d.size != 4 or not np.all(np.isfinite(d)):
        raise InputError(
            path,
            f"camera {cam!r}: distortion {values!r} is not the 4 finite equidistant "
            "coefficients [k1 k2 k3 k4]",
            "write the fisheye calibration's four k's (OpenCV cv2.fisheye / ROS equidistant)",
        )
    return d


def _intrinsics(
    path: Path,
    cam: str,
    size: object,
    K: object,
    dist: object,
    lens: str = LENS_PINHOLE,  # noqa: N803
) -> PinholeIntrinsics:
    try:
        w, h = (int(v) for v in np.asarray(size, dtype=float).reshape(2))
        k = np.asarray(K, dtype=float).reshape(3, 3)
    except (TypeError, ValueError):
        raise InputError(
            path,
            f"camera {cam!r}: size {size!r} or camera matrix {K!r} is malformed",
            "write the image size as [width, height] and K as a 3x3 matrix in pixels",
        ) from None
    fx, fy, cx, cy = float(k[0, 0]), float(k[1, 1]), float(k[0, 2]), float(k[1, 2])
    if w <= 0 or h <= 0 or not all(math.isfinite(v) for v in (fx, fy, cx, cy)) or min(fx, fy) <= 0:
        raise InputError(
            path,
            f"camera {cam!r}: size {w}x{h}, fx {fx}, fy {fy} are not a valid pinhole camera",
            "write a positive image size and focal lengths in pixels",
        )
    if lens == LENS_EQUIDISTANT:
        return PinholeIntrinsics(w, h, fx, fy, cx, cy, _fisheye_distortion(path, cam, dist), lens)
    return PinholeIntrinsics(w, h, fx, fy, cx, cy, _distortion(path, cam, dist))


def read_caliscope_toml(path: str | Path) -> dict[str, PinholeIntrinsics]:
    """caliscope's camera_array.toml / config.toml: {"0": ..., "1": ...} by cam_id."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(path, f"cannot be read ({exc})", "check the file") from None
    except tomllib.TOMLDecodeError as exc:
        raise InputError(path, f"not valid TOML ({exc})", "fix the TOML syntax") from None
    tables: dict[str, Mapping] = {}
    cams = data.get("cameras")
    if isinstance(cams, Mapping):
        tables.update({str(k): v for k, v in cams.items() if isinstance(v, Mapping)})
    for key, value in data.items():
        m = re.fullmatch(r"cam_(\d+)", key)
        if m and isinstance(value, Mapping) and m.group(1) not in tables:
            tables[m.group(1)] = value
    if not tables:
        raise InputError(
            path,
            "holds no camera table ([cameras.N] or [cam_N])",
            "give caliscope's camera_array.toml (or its config.toml) with one table per camera",
        )
    out = {}
    for cam_id, t in tables.items():
        missing = [k for k in ("size", "matrix", "distortions") if k not in t]
        if missing:
            raise InputError(
                path,
                f"camera {cam_id}: missing {', '.join(missing)}",
                "calibrate the camera's intrinsics in caliscope first (size, matrix, distortions)",
            )
        if int(t.get("rotation_count", 0) or 0) % 4:
            raise InputError(
                path,
                f"camera {cam_id}: rotation_count = {t['rotation_count']} (caliscope rotates "
                "this camera's images), which this reader does not apply",
                "re-export the video upright and calibrate it with rotation_count = 0",
            )
        out[cam_id] = _intrinsics(path, cam_id, t["size"], t["matrix"], t["distortions"])
    return out


def _matrix(value: object) -> object:
    """A ROS camera_calibration {rows, cols, data} block as its data list."""
    if isinstance(value, Mapping) and "data" in value:
        return value["data"]
    return value


def _first(d: Mapping, keys: tuple[str, ...]) -> object:
    return next((d[k] for k in keys if k in d), None)


def _read_opencv_storage(path: Path) -> dict:
    """An OpenCV FileStorage YAML (%YAML:1.0, !!opencv-matrix) as plain values."""
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    try:
        out: dict = {}
        for key in fs.root().keys():
            node = fs.getNode(key)
            if node.isMap():
                out[key] = node.mat()
            elif node.isSeq():
                out[key] = [node.at(i).real() for i in range(node.size())]
            elif node.isInt() or node.isReal():
                out[key] = node.real()
            elif node.isString():
                out[key] = node.string()
        return out
    finally:
        fs.release()


def read_calibration_yaml(path: str | Path) -> dict[str, PinholeIntrinsics]:
    """A kalibr cameras.yaml (several cameras) or one camera's OpenCV / ROS calibration yaml."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(path, f"cannot be read ({exc})", "check the file") from None
    if text.lstrip().startswith("%YAML") or "!!opencv-matrix" in text:  # cv2.FileStorage
        try:
            data = _read_opencv_storage(path)
        except cv2.error as exc:
            raise InputError(
                path, f"not a valid OpenCV YAML file ({exc.msg})", FIX_FORMATS
            ) from None
    else:
        try:
            data = yaml.safe_load(text)
        except yaml.YAMLError as exc:
            raise InputError(path, f"not valid YAML ({exc})", "fix the YAML syntax") from None
    if not isinstance(data, Mapping) or not data:
        raise InputError(path, "holds no camera", FIX_FORMATS)
    if all(isinstance(v, Mapping) and "intrinsics" in v for v in data.values()):  # kalibr
        return {str(k): parse_camera_entry(path, str(k), v).intrinsics for k, v in data.items()}
    K = _first(data, OPENCV_K_KEYS)  # noqa: N806
    if K is None:
        raise InputError(
            path,
            f"neither a kalibr camchain (cam0: {{intrinsics: ...}}) nor an OpenCV calibration "
            f"(no {' / '.join(OPENCV_K_KEYS)}); top-level keys: {', '.join(map(str, data))}",
            FIX_FORMATS,
        )
    size = [
        data.get("image_width", data.get("width")),
        data.get("image_height", data.get("height")),
    ]
    if None in size:
        raise InputError(
            path,
            "no image size (image_width / image_height)",
            "add image_width and image_height: the resolution the camera was calibrated at",
        )
    dist = _matrix(_first(data, OPENCV_D_KEYS))
    name = str(data.get("camera_name") or path.stem)
    model = str(data.get("distortion_model") or "").lower()
    if model in EQUIDISTANT_NAMES:
        return {name: _intrinsics(path, name, size, _matrix(K), dist, LENS_EQUIDISTANT)}
    return {name: _intrinsics(path, name, size, _matrix(K), [0.0] * 5 if dist is None else dist)}


def camera_number(name: str) -> int | None:
    """The last integer in a camera name (`cam_0` -> 0, `port_3` -> 3), or None."""
    found = re.findall(r"\d+", name)
    return int(found[-1]) if found else None


def match_camera(
    path: Path, cameras: Mapping[str, PinholeIntrinsics], name: str, single: bool
) -> PinholeIntrinsics:
    """The entry of `cameras` for video `name`: same name, else the same number, else the only
    entry when `single` (one video, one camera in the file)."""
    if name in cameras:
        return cameras[name]
    num = camera_number(name)
    by_num = [k for k in cameras if num is not None and camera_number(k) == num]
    if len(by_num) == 1:
        return cameras[by_num[0]]
    if single and len(cameras) == 1:
        return next(iter(cameras.values()))
    raise InputError(
        path,
        f"has no camera for video {name!r} (cameras in the file: {', '.join(cameras)})",
        "name each video after its camera in the intrinsics file (cam_0.mp4 <- [cameras.0] / "
        "cam0:), or give per-camera files beside the videos (<video name>.json / .yaml)",
    )
