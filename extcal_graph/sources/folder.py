"""The open recording format: one folder per camera (spec: docs/recording-format.md).

camera.json and frames.csv are checked when a camera is opened (cheap); every image, depth and
confidence file is checked when its frame is read, and a bad file raises InputError naming it.
Depth .npy must already be float32 metres; depth .png is uint16 millimetres and is the one unit
conversion this reader does (0 mm -> NaN).
"""

from __future__ import annotations

import csv
import json
import logging
import math
import os
import shutil
import threading
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

import cv2
import numpy as np

from extcal_graph.atomic import atomic_path
from extcal_graph.camera import (
    LENS_EQUIDISTANT,
    LENS_MODELS,
    LENS_OMNI,
    LENS_PINHOLE,
    IntrinsicsSigma,
    PinholeIntrinsics,
)
from extcal_graph.errors import InputError, permission_denied
from extcal_graph.sources.base import CameraStream, Frame

logger = logging.getLogger(__name__)

FRAMES_HEADER = ("index", "timestamp_ns")
MAX_INDEX = 999_999  # file names carry a 6-digit index
METRES_MEDIAN_LIMIT_M = 100.0  # a valid-depth median above this is millimetres, not metres
CONFIDENCE_RANGE = (1.0, 100.0)  # ZED MEASURE.CONFIDENCE, LOW = confident
MIN_FRAME_STEP_NS = 100_000  # a median step below 0.1 ms means the unit is not nanoseconds
DEPTH_FORMATS = ("npy", "png")
CAMERA_KEYS = {"model", "width", "height", "fx", "fy", "cx", "cy", "distortion", "serial"}
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
NPY_SIGNATURE = b"\x93NUMPY"
_SUBSAMPLE = 8  # statistics (median, convention guesses) use every 8th pixel in x and y

LAYOUT_FIX = (
    "a session folder holds one sub-folder per camera (its name is the camera's name); each camera "
    "folder holds camera.json, frames.csv and image/NNNNNN.png, optionally depth/ and confidence/ "
    "(see docs/recording-format.md)"
)


class _Invalid(Exception):
    """A check failed: `problem` and `fix`, wrapped by the caller with the file it concerns."""

    def __init__(self, problem: str, fix: str) -> None:
        super().__init__(problem)
        self.problem = problem
        self.fix = fix


Warn = Callable[[str, str], None]  # (key for once-only reporting, message)


def _ignore_warning(key: str, message: str) -> None:
    return None


# ----------------------------------------------------------------------------- camera.json


def _is_number(value: object) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


MAX_IMAGE_SIDE_PX = 65535  # image width / height beyond this are not a camera's
MAX_FOCAL_PER_SIDE = 100.0  # fx / width beyond this: a field of view under 0.6 deg


def parse_camera_json(
    data: object, warn: Warn = _ignore_warning
) -> tuple[PinholeIntrinsics, str | None]:
    """Intrinsics and serial from the decoded camera.json; raises _Invalid."""
    if not isinstance(data, dict):
        raise _Invalid(
            f"top level is a JSON {type(data).__name__}, expected an object",
            'write {"model": "pinhole", "width": W, "height": H, "fx": .., "fy": .., '
            '"cx": .., "cy": .., "distortion": [k1, k2, p1, p2, k3]}',
        )
    missing = [k for k in ("model", "width", "height", "fx", "fy", "cx", "cy") if k not in data]
    if missing:
        raise _Invalid(
            f"missing key(s) {', '.join(missing)}",
            "camera.json needs model, width, height, fx, fy, cx, cy (pixels); distortion and "
            "serial are optional",
        )
    unknown = sorted(set(data) - CAMERA_KEYS)
    if unknown:
        warn("camera-keys", f"ignoring unknown key(s) {', '.join(unknown)}")
    lens = data["model"]
    if lens not in LENS_MODELS:
        raise _Invalid(
            f"model {lens!r} is not supported (supported: {', '.join(LENS_MODELS)})",
            'use "model": "pinhole" with OpenCV distortion [k1, k2, p1, p2, k3] (rectified '
            'images: zeros), "model": "equidistant" with cv2.fisheye\'s [k1, k2, k3, k4], or '
            '"model": "omni" (Mei) with [k1, k2, p1, p2, xi]',
        )
    for key in ("width", "height"):
        v = data[key]
        if not isinstance(v, int) or isinstance(v, bool) or v <= 0:
            raise _Invalid(
                f"{key} = {v!r} is not a positive integer",
                f"write {key} as the image {key} in pixels",
            )
        if v > MAX_IMAGE_SIDE_PX:
            raise _Invalid(
                f"{key} = {v} is implausibly large (more than {MAX_IMAGE_SIDE_PX} pixels)",
                f"write {key} as the image {key} in pixels (a ZED 2i at 1080p: 1920 x 1080)",
            )
    width, height = int(data["width"]), int(data["height"])
    for key in ("fx", "fy", "cx", "cy"):
        v = data[key]
        if not _is_number(v) or not math.isfinite(v):
            raise _Invalid(
                f"{key} = {v!r} is not a finite number",
                f"write {key} in pixels (from the camera's calibration for {width}x{height})",
            )
    for key, size in (("fx", width), ("fy", height)):
        v = float(data[key])
        if v <= 0:
            raise _Invalid(
                f"{key} = {v} is not positive", f"write {key} as a positive focal length in pixels"
            )
        if v > MAX_FOCAL_PER_SIDE * size:
            raise _Invalid(
                f"{key} = {v:g} is implausibly large for a {width}x{height} image (a field of "
                f"view below {math.degrees(2 * math.atan(0.5 / MAX_FOCAL_PER_SIDE)):.2f} deg)",
                f"write {key} in pixels (a ZED 2i at 1920x1080 has fx ~ 1066)",
            )
        if v < 0.05 * size:
            raise _Invalid(
                f"{key} = {v} is implausibly small for a {width}x{height} image: looks like "
                "normalised intrinsics (divided by the image size) or a focal length in mm",
                f"write {key} in pixels (a ZED 2i at 1920x1080 has fx ~ 1066)",
            )
    for key, size in (("cx", width), ("cy", height)):
        v = float(data[key])
        if not -0.5 <= v <= size - 0.5:
            warn(key, f"{key} = {v} lies outside the image (0..{size - 1}); check the intrinsics")
    n_dist = LENS_MODELS[lens]
    terms = {
        LENS_PINHOLE: "[k1, k2, p1, p2, k3]",
        LENS_EQUIDISTANT: "[k1, k2, k3, k4]",
        LENS_OMNI: "[k1, k2, p1, p2, xi]",
    }[lens]
    distortion = np.zeros(n_dist)
    if lens != LENS_PINHOLE and data.get("distortion") is None:
        raise _Invalid(
            f'model "{lens}" needs "distortion": {terms}',
            f"write the lens' {n_dist} coefficients {terms}",
        )
    if "distortion" in data and data["distortion"] is not None:
        d = data["distortion"]
        if not isinstance(d, list) or len(d) != n_dist:
            n = len(d) if isinstance(d, list) else type(d).__name__
            fix = (
                "write OpenCV's five plumb_bob coefficients; rectified images use zeros"
                if lens == LENS_PINHOLE
                else f"write the {n_dist} coefficients {terms}"
            )
            raise _Invalid(
                f"distortion has {n} values, expected {n_dist} for model {lens!r} ({terms})", fix
            )
        if not all(_is_number(v) and math.isfinite(v) for v in d):
            raise _Invalid(
                f"distortion {d!r} holds a value that is not a finite number",
                f"write {n_dist} finite numbers {terms}",
            )
        distortion = np.array(d, dtype=float)
    serial = data.get("serial")
    if serial is not None:
        if isinstance(serial, bool) or not isinstance(serial, str | int):
            raise _Invalid(
                f"serial {serial!r} is not a string or integer", 'write "serial": "12345678"'
            )
        serial = str(serial) or None
    intrinsics = PinholeIntrinsics(
        width=width,
        height=height,
        fx=float(data["fx"]),
        fy=float(data["fy"]),
        cx=float(data["cx"]),
        cy=float(data["cy"]),
        distortion=distortion,
        lens=lens,
    )
    return intrinsics, serial


SIGMA_FIX = (
    'write "intrinsics_sigma": {"fx": 1.0, "fy": 1.0, "cx": 2.0, "cy": 2.0} (1-sigma, px, each '
    ">= 0), or leave it out: the intrinsics are then taken as exact (docs/recording-format.md)"
)


def read_intrinsics_sigma(path: Path) -> IntrinsicsSigma | None:
    """camera.json's optional `intrinsics_sigma` (px); None when absent; InputError naming the
    file when malformed. The file itself was already read by `read_camera_json`."""
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None  # read_camera_json reported it
    v = data.get("intrinsics_sigma") if isinstance(data, dict) else None
    if v is None:
        return None
    keys = ("fx", "fy", "cx", "cy")
    if not isinstance(v, dict) or set(v) != set(keys):
        raise InputError(path, f"intrinsics_sigma {v!r} is not an object with {keys}", SIGMA_FIX)
    for k in keys:
        x = v[k]
        if isinstance(x, bool) or not _is_number(x) or not math.isfinite(x) or x < 0:
            raise InputError(path, f"intrinsics_sigma.{k} = {x!r} is not a sigma", SIGMA_FIX)
    return IntrinsicsSigma(*(float(v[k]) for k in keys), origin="camera.json")


def read_camera_json(
    path: Path, warn: Warn = _ignore_warning
) -> tuple[PinholeIntrinsics, str | None]:
    """Read and validate camera.json; raises InputError naming the file."""
    if not path.is_file():
        raise InputError(
            path, "missing file", f"every camera folder needs camera.json; {LAYOUT_FIX}"
        )
    try:
        data = json.loads(path.read_text(encoding="utf-8-sig"))
    except json.JSONDecodeError as e:
        raise InputError(
            path, f"not valid JSON ({e})", "fix the JSON syntax at that position"
        ) from None
    except UnicodeDecodeError:
        raise InputError(path, "not a UTF-8 text file", "write camera.json as UTF-8 JSON") from None
    except PermissionError:
        raise permission_denied(path) from None
    except OSError as e:
        raise InputError(path, f"cannot be read ({e.strerror})", "check the file") from None
    try:
        return parse_camera_json(data, lambda k, m: warn(k, f"{path}: {m}"))
    except _Invalid as e:
        raise InputError(path, e.problem, e.fix) from None


# ----------------------------------------------------------------------------- frames.csv


def _parse_int(text: str) -> int:
    text = text.strip()
    if not text or not text.lstrip("-").isdigit():
        raise ValueError(text)
    return int(text)


def read_frames_csv(path: Path, warn: Warn = _ignore_warning) -> tuple[np.ndarray, np.ndarray]:
    """(indices, timestamps_ns) as int64 arrays in file order; raises InputError naming the file.

    Gaps in the index are fine (dropped frames: a warning); a duplicate or decreasing index and
    timestamps that do not strictly increase are errors naming the lines.
    """
    if not path.is_file():
        raise InputError(
            path,
            "missing file",
            f"write frames.csv with the header index,timestamp_ns; {LAYOUT_FIX}",
        )
    fmt_fix = (
        "frames.csv: header index,timestamp_ns then one row per frame, e.g. 0,1718000000000000000"
    )
    try:
        with open(path, newline="", encoding="utf-8-sig") as f:
            rows = [
                (n, r) for n, r in enumerate(csv.reader(f), start=1) if any(c.strip() for c in r)
            ]
    except UnicodeDecodeError:
        raise InputError(path, "not a UTF-8 text file", fmt_fix) from None
    except PermissionError:
        raise permission_denied(path) from None
    except (OSError, csv.Error) as e:
        raise InputError(path, f"cannot be read ({e})", fmt_fix) from None
    if not rows:
        raise InputError(path, "empty file", fmt_fix)
    header = tuple(c.strip() for c in rows[0][1][:2])
    if header != FRAMES_HEADER:
        try:
            [_parse_int(c) for c in rows[0][1][:2]]
            problem = f"line {rows[0][0]} is data: the header line is missing"
        except ValueError:
            problem = f"header is {','.join(rows[0][1])!r}, expected 'index,timestamp_ns'"
        raise InputError(path, problem, fmt_fix)
    body = rows[1:]
    if not body:
        raise InputError(
            path,
            "lists no frames (header only)",
            "record at least one frame, or remove this camera",
        )
    lines = np.empty(len(body), dtype=np.int64)
    indices = np.empty(len(body), dtype=np.int64)
    stamps = np.empty(len(body), dtype=np.int64)
    for k, (line, row) in enumerate(body):
        if len(row) < 2:
            raise InputError(path, f"line {line} has {len(row)} field(s), expected 2", fmt_fix)
        try:
            index = _parse_int(row[0])
        except ValueError:
            raise InputError(
                path, f"line {line}: index {row[0]!r} is not an integer", fmt_fix
            ) from None
        try:
            stamp = _parse_int(row[1])
        except ValueError:
            hint = ""
            try:
                float(row[1])
                hint = ": looks like seconds"
            except ValueError:
                pass
            raise InputError(
                path,
                f"line {line}: timestamp_ns {row[1]!r} is not an integer{hint}",
                "write timestamps as integer UNIX nanoseconds",
            ) from None
        if not 0 <= index <= MAX_INDEX:
            raise InputError(
                path,
                f"line {line}: index {index} is outside 0..{MAX_INDEX}",
                "number frames 0..999999 (6-digit file names)",
            )
        if stamp < 0:
            raise InputError(
                path, f"line {line}: timestamp_ns {stamp} is negative", "write UNIX nanoseconds"
            )
        lines[k], indices[k], stamps[k] = line, index, stamp

    def where(mask: np.ndarray, what: Callable[[int], str]) -> str:
        ks = np.flatnonzero(mask) + 1  # row k vs row k-1 -> report row k
        shown = ", ".join(what(int(k)) for k in ks[:5])
        more = f" and {len(ks) - 5} more" if len(ks) > 5 else ""
        return f"{shown}{more}"

    first_line: dict[int, int] = {}
    dups = []
    for line, index in zip(lines.tolist(), indices.tolist(), strict=True):
        if index in first_line:
            dups.append(f"index {index} on lines {first_line[index]} and {line}")
        else:
            first_line[index] = line
    if dups:
        more = f" and {len(dups) - 5} more" if len(dups) > 5 else ""
        raise InputError(
            path,
            f"duplicate index: {', '.join(dups[:5])}{more}",
            "each frame appears once; remove the repeated rows",
        )
    step = np.diff(indices)
    if np.any(step < 0):
        msg = where(
            step < 0, lambda k: f"line {lines[k]} (index {indices[k]} after {indices[k - 1]})"
        )
        raise InputError(
            path, f"index goes backwards at {msg}", "list the frames in recording order"
        )
    dstamp = np.diff(stamps)
    if np.any(dstamp <= 0):
        msg = where(
            dstamp <= 0,
            lambda k: f"line {lines[k]} (index {indices[k]}: {stamps[k]} after {stamps[k - 1]})",
        )
        raise InputError(
            path,
            f"timestamps not increasing at {msg}",
            "timestamp_ns must strictly increase (UNIX nanoseconds of each image); ZED "
            "uncompressed SVOs report 0: take the timestamps from another source",
        )
    if len(dstamp) and float(np.median(dstamp)) < MIN_FRAME_STEP_NS:
        med = float(np.median(dstamp))
        unit = "milliseconds" if med < 1000 else "microseconds"
        raise InputError(
            path,
            f"median step between timestamps is {med:g}: looks like {unit}, not nanoseconds",
            "write timestamp_ns as integer UNIX nanoseconds (a 30 fps camera steps ~33333333)",
        )
    if np.any(step > 1):
        gaps = step > 1
        n_missing = int(np.sum(step[gaps] - 1))
        msg = where(gaps, lambda k: f"{indices[k - 1]} -> {indices[k]} at line {lines[k]}")
        warn(
            "gaps",
            f"{path}: index has {int(gaps.sum())} gap(s), {n_missing} frame(s) missing: {msg}",
        )
    return indices, stamps


# ----------------------------------------------------------------------------- frame arrays


def check_image(
    image: np.ndarray, intr: PinholeIntrinsics, warn: Warn = _ignore_warning
) -> np.ndarray:
    """The image as (H, W) grey or (H, W, 3) BGR uint8; raises _Invalid."""
    if image.dtype != np.uint8:
        raise _Invalid(
            f"image is {image.dtype}, expected 8-bit (uint8) grey or BGR",
            "save 8-bit images (e.g. scale 16-bit with cv2.convertScaleAbs or >> 8)",
        )
    if image.ndim == 3 and image.shape[2] == 4:
        warn("bgra", "image has 4 channels (BGRA, as ZED retrieve_image gives): alpha is dropped")
        image = np.ascontiguousarray(image[:, :, :3])
    if not (image.ndim == 2 or (image.ndim == 3 and image.shape[2] in (1, 3))):
        raise _Invalid(
            f"image has shape {image.shape}, expected (H, W) grey or (H, W, 3) BGR",
            "save the left image as 8-bit grey or BGR",
        )
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[:, :, 0]
    h, w = image.shape[:2]
    if (w, h) != (intr.width, intr.height):
        raise _Invalid(
            f"image is {w}x{h} but camera.json says {intr.width}x{intr.height}",
            "write camera.json for the resolution the images were recorded at (intrinsics scale "
            "with resolution), or save images at that resolution",
        )
    return image


def _shape_problem(kind: str, arr: np.ndarray, intr: PinholeIntrinsics) -> _Invalid | None:
    if arr.shape == (intr.height, intr.width):
        return None
    hint = ""
    if arr.ndim == 3 and arr.shape[2] in (3, 4):
        hint = " (looks like a point cloud or colour image)"
    return _Invalid(
        f"{kind} has shape {arr.shape}{hint}, expected (H, W) = ({intr.height}, {intr.width}) "
        "from camera.json",
        f"save one {kind} value per pixel of the left image, at the image's resolution",
    )


def _subsample(arr: np.ndarray) -> np.ndarray:
    return arr[::_SUBSAMPLE, ::_SUBSAMPLE]


def check_depth_m(
    depth: np.ndarray, intr: PinholeIntrinsics, warn: Warn = _ignore_warning
) -> np.ndarray:
    """Depth as (H, W) float32 metres (from a .npy or from memory); raises _Invalid.

    Never rescales: a valid-pixel median above 100 m is an error ("looks like millimetres").
    """
    if not np.issubdtype(depth.dtype, np.floating):
        looks = (
            ": looks like millimetres" if depth.dtype in (np.uint16, np.int32, np.uint32) else ""
        )
        raise _Invalid(
            f"depth .npy is {depth.dtype}{looks}; .npy depth must be float32 metres",
            "save float32 metres in depth/NNNNNN.npy, or uint16 millimetres as depth/NNNNNN.png",
        )
    if depth.dtype != np.float32:
        warn("depth-dtype", f"depth is {depth.dtype}, converted to float32 metres")
        depth = depth.astype(np.float32)
    bad = _shape_problem("depth", depth, intr)
    if bad is not None:
        raise bad
    sample = _subsample(depth)
    valid = sample[np.isfinite(sample) & (sample > 0)]
    if valid.size:
        median = float(np.median(valid))
        if median > METRES_MEDIAN_LIMIT_M:
            raise _Invalid(
                f"depth median over valid pixels is {median:.1f}, above {METRES_MEDIAN_LIMIT_M:g} "
                "m: looks like millimetres (the reader never divides .npy depth)",
                "save metres in .npy (ZED: InitParameters.coordinate_units = sl.UNIT.METER, and "
                "do not divide elsewhere), or save uint16 millimetres as depth/NNNNNN.png",
            )
    return depth


def depth_png_to_m(depth_mm: np.ndarray, intr: PinholeIntrinsics) -> np.ndarray:
    """uint16 millimetres (0 invalid) -> float32 metres (NaN invalid); raises _Invalid."""
    if depth_mm.dtype != np.uint16:
        looks = (
            ": looks like a depth visualisation, not a measurement"
            if depth_mm.dtype == np.uint8
            else ""
        )
        raise _Invalid(
            f"depth PNG is {depth_mm.dtype}{looks}; expected 16-bit (uint16) millimetres",
            "save depth as uint16 millimetres (0 = invalid) in PNG, or float32 metres in .npy",
        )
    if depth_mm.ndim != 2:
        raise _Invalid(
            f"depth PNG has shape {depth_mm.shape}, expected one channel",
            "save depth as a single-channel uint16 PNG",
        )
    bad = _shape_problem("depth", depth_mm, intr)
    if bad is not None:
        raise bad
    sample = _subsample(depth_mm)
    valid = sample[sample > 0]
    if valid.size and int(valid.max()) <= 100:
        raise _Invalid(
            f"depth PNG values are at most {int(valid.max())}: looks like metres rounded to "
            "integers, expected millimetres",
            "save uint16 millimetres in depth PNG (or float32 metres in .npy)",
        )
    depth_m = depth_mm.astype(np.float32) / np.float32(1000.0)
    depth_m[depth_mm == 0] = np.nan
    return depth_m


def depth_m_to_png_mm(depth_m: np.ndarray) -> np.ndarray:
    """float32 metres -> uint16 millimetres for depth PNG: invalid, < 0.5 mm or > 65.535 m -> 0."""
    mm = np.rint(np.asarray(depth_m, dtype=np.float64) * 1000.0)
    ok = np.isfinite(mm) & (mm > 0) & (mm <= np.iinfo(np.uint16).max)
    return np.where(ok, mm, 0).astype(np.uint16)


def _confidence_convention(lo: float, hi: float) -> str:
    if hi <= 1.0:
        return (
            "looks like a 0..1 map (a normalised confidence or probability, often HIGH = confident)"
        )
    if 100.0 < hi <= 255.0:
        return "looks like an 8-bit 0..255 image (e.g. the ZED confidence view, not the measure)"
    if lo < 1.0 and hi <= 100.0:
        return "looks like a 0..100 scale"
    return "matches no known convention"


def check_confidence(
    conf: np.ndarray,
    intr: PinholeIntrinsics,
    depth_m: np.ndarray | None = None,
    warn: Warn = _ignore_warning,
) -> np.ndarray:
    """Confidence as (H, W) float32, ZED convention 1..100, LOW = confident; raises _Invalid."""
    fix = (
        "save ZED's MEASURE.CONFIDENCE as is (float32 1..100, LOW = confident); a map where 1 "
        "means confident converts with 1 + 99 * (1 - c)"
    )
    if conf.dtype == np.bool_ or not (
        np.issubdtype(conf.dtype, np.floating) or np.issubdtype(conf.dtype, np.integer)
    ):
        raise _Invalid(f"confidence is {conf.dtype}, expected float32 1..100", fix)
    if conf.dtype != np.float32:
        warn("confidence-dtype", f"confidence is {conf.dtype}, converted to float32")
    conf = conf.astype(np.float32, copy=False)
    bad = _shape_problem("confidence", conf, intr)
    if bad is not None:
        raise bad
    lo, hi = float(conf.min()), float(conf.max())
    if math.isnan(lo) or math.isnan(hi):  # NaN (unknown) is allowed; ranges ignore it
        finite = conf[np.isfinite(conf)]
        if finite.size != np.count_nonzero(~np.isnan(conf)):
            raise _Invalid("confidence holds +-inf", fix)
        lo, hi = (float(finite.min()), float(finite.max())) if finite.size else (1.0, 1.0)
    elif math.isinf(lo) or math.isinf(hi):
        raise _Invalid("confidence holds +-inf", fix)
    low, high = CONFIDENCE_RANGE
    if lo < low or hi > high:
        raise _Invalid(
            f"confidence ranges {lo:g}..{hi:g}, expected the ZED convention {low:g}..{high:g} "
            f"(LOW = confident): {_confidence_convention(lo, hi)}",
            fix,
        )
    if depth_m is not None:
        d, c = _subsample(depth_m), _subsample(conf)
        has_depth = np.isfinite(d) & (d > 0)
        c_valid, c_invalid = c[has_depth], c[~has_depth & np.isfinite(c)]
        # ZED drops depth where confidence exceeds its threshold: valid depth has LOW values.
        if c_valid.size >= 100 and c_invalid.size >= 100:
            m_valid, m_invalid = float(np.median(c_valid)), float(np.median(c_invalid))
            if m_valid > m_invalid + 20.0:
                warn(
                    "confidence-inverted",
                    f"confidence is higher where depth is valid (median {m_valid:g}) than where "
                    f"it is not ({m_invalid:g}): looks inverted (HIGH = confident?); expected "
                    "LOW = confident",
                )
    return conf


# ----------------------------------------------------------------------------- files


def _describe_unreadable(path: Path, signature: bytes, kind: str) -> str:
    """Why a file could not be decoded: missing, empty, wrong type or truncated."""
    if not path.exists():
        return "missing file"
    if path.is_dir():
        return "a folder, not a file"
    size = path.stat().st_size
    if size == 0:
        return "empty file (0 bytes)"
    with open(path, "rb") as f:
        head = f.read(len(signature))
    if head != signature:
        if kind == "PNG" and head[:3] == b"\xff\xd8\xff":
            return "a JPEG file, not a PNG (images must be lossless PNG)"
        return f"not a {kind} file (starts with {head!r})"
    return f"truncated or corrupt {kind} ({size} bytes)"


def _load_npy(path: Path, kind: str) -> np.ndarray:
    try:
        arr = np.load(path, allow_pickle=False)
    except FileNotFoundError:
        raise InputError(
            path, "missing file", f"write the {kind} file or remove the frame"
        ) from None
    except PermissionError:
        raise permission_denied(path) from None
    except (ValueError, OSError, EOFError) as e:
        problem = _describe_unreadable(path, NPY_SIGNATURE, ".npy")
        if problem.startswith("truncated"):
            problem = f"{problem}: {e}"
        raise InputError(
            path, problem, f"re-export this {kind} file (np.save of a float32 array)"
        ) from None
    if not isinstance(arr, np.ndarray):
        arr.close()
        raise InputError(path, "an .npz archive, not a .npy array", f"save the {kind} with np.save")
    return arr


def _read_png(path: Path, kind: str) -> np.ndarray:
    """Decode a PNG by content, refusing other formats (cv2 would decode a JPEG named .png)."""
    fix = f"re-export this {kind} file as a complete PNG"
    try:
        data = np.fromfile(path, dtype=np.uint8)
    except FileNotFoundError:
        raise InputError(path, "missing file", fix) from None
    except PermissionError:
        raise permission_denied(path) from None
    except OSError as e:
        raise InputError(path, f"cannot be read ({e.strerror})", fix) from None
    if data[: len(PNG_SIGNATURE)].tobytes() != PNG_SIGNATURE:
        raise InputError(path, _describe_unreadable(path, PNG_SIGNATURE, "PNG"), fix)
    img = cv2.imdecode(data, cv2.IMREAD_UNCHANGED)
    if img is None:
        raise InputError(path, _describe_unreadable(path, PNG_SIGNATURE, "PNG"), fix)
    return img


def _atomic_write_bytes(path: Path, data: bytes | memoryview) -> None:
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def _atomic_save_npy(path: Path, arr: np.ndarray) -> None:
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        np.save(f, np.ascontiguousarray(arr), allow_pickle=False)


def _list_names(folder: Path) -> set[str]:
    with os.scandir(folder) as it:
        return {e.name for e in it if not e.name.startswith(".")}


def _examples(names: Iterable[str], n: int = 3) -> str:
    return ", ".join(sorted(names)[:n])


# ----------------------------------------------------------------------------- reader


class FolderCameraStream:
    """One camera folder of the open recording format, read lazily frame by frame.

    `frames()` decodes up to `prefetch` frames ahead in `workers` background threads (cv2 and
    numpy release the GIL, so decoding overlaps the consumer's work); `prefetch=0` reads in the
    caller's thread. Warnings (index gaps, missing optional files, converted dtypes) collect in
    `warnings`.
    """

    def __init__(self, folder: str | Path, prefetch: int = 2, workers: int = 1) -> None:
        self.folder = Path(folder)
        self.name = self.folder.resolve().name
        if not _is_text(self.name):  # a name the JSON, the report and the log can all show
            shown = os.fsencode(self.folder).decode("utf-8", "backslashreplace")
            raise InputError(shown, "the camera folder's name is not valid UTF-8 text",
                             "rename the folder (e.g. to cam0): its name becomes the camera's "
                             "name in the result")  # fmt: skip
        self.prefetch = int(prefetch)
        self.workers = max(1, int(workers))
        self.warnings: list[str] = []
        self._warned: set[str] = set()
        self._lock = threading.Lock()
        if not self.folder.is_dir():
            raise InputError(self.folder, "not a folder", LAYOUT_FIX)
        self.intrinsics, self.serial = read_camera_json(self.folder / "camera.json", self._warn)
        self.intrinsics_sigma = read_intrinsics_sigma(self.folder / "camera.json")
        self.indices, self.timestamps_ns = read_frames_csv(self.folder / "frames.csv", self._warn)
        self._check_images()
        self.depth_format, self._has_depth = self._scan_optional("depth", DEPTH_FORMATS)
        conf_format, self._has_confidence = self._scan_optional("confidence", ("npy",))
        self.has_confidence = conf_format is not None

    @property
    def has_depth(self) -> bool:
        return self.depth_format is not None

    def __len__(self) -> int:
        return len(self.indices)

    def __repr__(self) -> str:
        return f"FolderCameraStream({str(self.folder)!r}, frames={len(self)})"

    def _warn(self, key: str, message: str) -> None:
        with self._lock:
            if key in self._warned:
                return
            self._warned.add(key)
            self.warnings.append(message)
        logger.warning(message)

    def image_path(self, index: int) -> Path:
        return self.folder / "image" / f"{index:06d}.png"

    def depth_path(self, index: int) -> Path | None:
        if self.depth_format is None:
            return None
        return self.folder / "depth" / f"{index:06d}.{self.depth_format}"

    def confidence_path(self, index: int) -> Path:
        return self.folder / "confidence" / f"{index:06d}.npy"

    def _check_images(self) -> None:
        image_dir = self.folder / "image"
        if not image_dir.is_dir():
            raise InputError(
                image_dir,
                "missing folder",
                f"save the left images as image/NNNNNN.png; {LAYOUT_FIX}",
            )
        names = _list_names(image_dir)
        expected = {f"{i:06d}.png": i for i in self.indices.tolist()}
        missing = [n for n in expected if n not in names]
        if missing:
            found = names - set(expected)
            seen = f"; the folder holds e.g. {_examples(found)}" if found else ""
            raise InputError(
                image_dir,
                f"{len(missing)} of {len(expected)} images listed in frames.csv are missing "
                f"(e.g. {_examples(missing)}){seen}",
                "every row of frames.csv needs image/NNNNNN.png (6-digit index, PNG); remove the "
                "rows of frames that were not saved",
            )
        extra = names - set(expected)
        if extra:
            self._warn(
                "extra-images",
                f"{image_dir}: {len(extra)} file(s) not listed in frames.csv are ignored "
                f"(e.g. {_examples(extra)})",
            )

    def _scan_optional(self, sub: str, formats: tuple[str, ...]) -> tuple[str | None, np.ndarray]:
        """Which format sub/ uses and which frames have a file; errors on mixed formats."""
        folder = self.folder / sub
        none = np.zeros(len(self), dtype=bool)
        if not folder.is_dir():
            return None, none
        names = _list_names(folder)
        stems = [f"{i:06d}" for i in self.indices.tolist()]
        present = {fmt: np.array([f"{s}.{fmt}" in names for s in stems]) for fmt in formats}
        used = [fmt for fmt in formats if present[fmt].any()]
        if len(used) > 1:
            raise InputError(
                folder,
                f"mixes {' and '.join('.' + f for f in used)} files",
                f"use one format per camera: {sub}/NNNNNN.npy (float32 metres) or "
                f"{sub}/NNNNNN.png (uint16 mm); remove stale files",
            )
        if not used:
            if names:
                allowed = " or ".join(f"NNNNNN.{f}" for f in formats)
                raise InputError(
                    folder,
                    f"none of its {len(names)} file(s) is named {allowed} for an index in "
                    f"frames.csv (e.g. {_examples(names)})",
                    f"name {sub} files by the 6-digit frame index, e.g. {stems[0]}.{formats[0]}",
                )
            self._warn(f"{sub}-empty", f"{folder}: empty folder, no {sub}")
            return None, none
        fmt = used[0]
        has = present[fmt]
        if not has.all():
            missing = [f"{s}.{fmt}" for s, h in zip(stems, has, strict=True) if not h]
            self._warn(
                f"{sub}-missing",
                f"{folder}: {len(missing)} of {len(stems)} frames have no {sub} file "
                f"(e.g. {_examples(missing)}); those frames are read without {sub}",
            )
        return fmt, has

    def _position(self, position: int) -> int:
        p = int(position)
        if not 0 <= p < len(self):
            raise IndexError(f"{self.name}: frame position {p} outside 0..{len(self) - 1}")
        return p

    def read_frame(self, position: int) -> Frame:
        """The frame on row `position` (0-based) of frames.csv; raises InputError on a bad file."""
        p = self._position(position)
        index = int(self.indices[p])
        intr = self.intrinsics
        depth_m = confidence = None
        path = self.image_path(index)  # the file being checked, named by a failed check
        try:
            image = check_image(_read_png(path, "image"), intr, self._file_warn(path))
            if self._has_depth[p]:
                path = self.depth_path(index)
                assert path is not None
                if self.depth_format == "png":
                    depth_m = depth_png_to_m(_read_png(path, "depth"), intr)
                else:
                    depth_m = check_depth_m(_load_npy(path, "depth"), intr, self._file_warn(path))
            if self._has_confidence[p]:
                path = self.confidence_path(index)
                confidence = check_confidence(
                    _load_npy(path, "confidence"), intr, depth_m, self._file_warn(path)
                )
        except _Invalid as e:
            raise InputError(path, e.problem, e.fix) from None
        return Frame(
            index=index,
            timestamp_ns=int(self.timestamps_ns[p]),
            image=image,
            depth_m=depth_m,
            confidence=confidence,
        )

    def _file_warn(self, path: Path) -> Warn:
        return lambda key, message: self._warn(key, f"{path}: {message}")

    def frames(self, positions: Iterable[int] | None = None) -> Iterator[Frame]:
        """Frames in order (all, or the given 0-based rows of frames.csv), read one at a time."""
        todo = iter(
            range(len(self)) if positions is None else [self._position(p) for p in positions]
        )
        if self.prefetch <= 0:
            for p in todo:
                yield self.read_frame(p)
            return
        pool = ThreadPoolExecutor(max_workers=self.workers, thread_name_prefix=f"read-{self.name}")
        pending: deque[Future[Frame]] = deque()
        try:
            for p in todo:
                pending.append(pool.submit(self.read_frame, p))
                if len(pending) > self.prefetch:
                    yield pending.popleft().result()
            while pending:
                yield pending.popleft().result()
        finally:
            for fut in pending:
                fut.cancel()
            pool.shutdown(wait=True, cancel_futures=True)


def open_session(path: str | Path, prefetch: int = 2, workers: int = 1) -> list[FolderCameraStream]:
    """All cameras of a session folder (sorted by name), or the one camera of a camera folder.

    `prefetch` and `workers` are passed to every FolderCameraStream.
    """
    root = Path(path)
    if not root.exists():
        raise InputError(
            root, "does not exist", f"give the recording's session folder; {LAYOUT_FIX}"
        )
    if not root.is_dir():
        raise InputError(root, "is a file, not a folder", f"give the session folder; {LAYOUT_FIX}")
    if (root / "camera.json").is_file():
        return [FolderCameraStream(root, prefetch, workers)]
    entries = [e for e in root.iterdir() if not e.name.startswith(".")]
    if not entries:
        raise InputError(root, "empty folder: no cameras", LAYOUT_FIX)
    camera_dirs = []
    for sub in sorted((e for e in entries if e.is_dir()), key=lambda e: e.name):
        if (sub / "camera.json").is_file():
            camera_dirs.append(sub)
        elif (sub / "frames.csv").exists() or (sub / "image").is_dir():
            raise InputError(
                sub / "camera.json",
                "missing file: the folder holds frames.csv or image/ but no camera.json (writers "
                "write camera.json last, so the recording may be incomplete)",
                "write camera.json with this camera's intrinsics, or re-export the recording",
            )
    if not camera_dirs:
        deeper = sorted({p.parent.parent for p in root.glob("*/*/camera.json")})
        hint = f"; camera folders are one level further down, in {deeper[0]}" if deeper else ""
        raise InputError(
            root, f"no camera.json in this folder or its sub-folders{hint}", LAYOUT_FIX
        )
    streams = [FolderCameraStream(d, prefetch, workers) for d in camera_dirs]
    by_serial: dict[str, str] = {}
    for s in streams:
        if s.serial is None:
            continue
        if s.serial in by_serial:
            raise InputError(
                s.folder / "camera.json",
                f"serial {s.serial} is also the serial of camera {by_serial[s.serial]!r}",
                "each camera folder must hold a different camera's recording; fix the copied "
                "folder or its serial",
            )
        by_serial[s.serial] = s.name
    return streams


# ----------------------------------------------------------------------------- writer

_WRITTEN = ("camera.json", "frames.csv", "image", "depth", "confidence")


def _is_text(name: str) -> bool:
    """False for a file name that is not valid UTF-8 (Python decodes it with surrogates)."""
    try:
        name.encode("utf-8")
    except UnicodeEncodeError:
        return False
    return True


def _check_camera_name(name: str) -> None:
    if not name or name in (".", "..") or name.startswith(".") or "/" in name or os.sep in name:
        raise ValueError(f"camera name {name!r} cannot be a folder name")


def write_camera(
    out_dir: str | Path,
    stream: CameraStream,
    depth_format: str = "npy",
    overwrite: bool = False,
    png_compression: int | None = None,
) -> Path:
    """Write one camera as out_dir/<stream.name>/ and return that folder.

    Streams frames one at a time; each file is written atomically and camera.json last, so an
    interrupted write leaves a folder the reader reports as incomplete. The arrays go through the
    reader's checks first (ValueError on bad data). `png_compression` (0..9, None = OpenCV's
    default): 0 decodes 1.6-2.5x faster and makes 2.5-2.9x larger files (docs/recording-format.md).
    """
    if depth_format not in DEPTH_FORMATS:
        raise ValueError(f"depth_format {depth_format!r}: expected one of {DEPTH_FORMATS}")
    _check_camera_name(stream.name)
    intr = stream.intrinsics
    try:
        camera_json = {
            **intr.to_json(),
            **({"serial": str(stream.serial)} if stream.serial else {}),
        }
        parse_camera_json(camera_json)
    except _Invalid as e:
        raise ValueError(f"camera {stream.name!r}: {e.problem}") from None
    folder = Path(out_dir) / stream.name
    if folder.exists() and any(folder.iterdir()):
        if not overwrite:
            raise FileExistsError(f"{folder} exists and is not empty (pass overwrite=True)")
        for item in _WRITTEN:  # camera.json first: an interrupted overwrite reads as incomplete
            target = folder / item
            if target.is_dir():
                shutil.rmtree(target)
            else:
                target.unlink(missing_ok=True)
    (folder / "image").mkdir(parents=True, exist_ok=True)
    params = [] if png_compression is None else [cv2.IMWRITE_PNG_COMPRESSION, int(png_compression)]
    rows: list[tuple[int, int]] = []
    last: tuple[int, int] | None = None
    for frame in stream.frames():
        index, stamp = int(frame.index), int(frame.timestamp_ns)
        where = f"camera {stream.name!r} frame {index}"
        if not 0 <= index <= MAX_INDEX or stamp < 0:
            raise ValueError(f"{where}: index must be 0..{MAX_INDEX} and timestamp_ns >= 0")
        if last is not None and (index <= last[0] or stamp <= last[1]):
            raise ValueError(f"{where}: index and timestamp_ns must increase (previous {last})")
        last = (index, stamp)
        try:
            image = check_image(np.asarray(frame.image), intr)
            depth = (
                None if frame.depth_m is None else check_depth_m(np.asarray(frame.depth_m), intr)
            )
            conf = (
                None
                if frame.confidence is None
                else check_confidence(np.asarray(frame.confidence), intr)
            )
        except _Invalid as e:
            raise ValueError(f"{where}: {e.problem}") from None
        ok, png = cv2.imencode(".png", image, params)
        if not ok:
            raise ValueError(f"{where}: cv2.imencode failed")
        _atomic_write_bytes(folder / "image" / f"{index:06d}.png", png.data)
        if depth is not None:
            (folder / "depth").mkdir(exist_ok=True)
            target = folder / "depth" / f"{index:06d}.{depth_format}"
            if depth_format == "npy":
                _atomic_save_npy(target, depth)
            else:
                ok, png = cv2.imencode(".png", depth_m_to_png_mm(depth), params)
                if not ok:
                    raise ValueError(f"{where}: cv2.imencode failed on depth")
                _atomic_write_bytes(target, png.data)
        if conf is not None:
            (folder / "confidence").mkdir(exist_ok=True)
            _atomic_save_npy(folder / "confidence" / f"{index:06d}.npy", conf)
        rows.append((index, stamp))
    csv_text = "index,timestamp_ns\n" + "".join(f"{i},{t}\n" for i, t in rows)
    _atomic_write_bytes(folder / "frames.csv", csv_text.encode())
    _atomic_write_bytes(folder / "camera.json", (json.dumps(camera_json, indent=2) + "\n").encode())
    return folder


def write_session(
    out_dir: str | Path,
    streams: list[CameraStream],
    depth_format: str = "npy",
    overwrite: bool = False,
    png_compression: int | None = None,
) -> None:
    """Write every stream as a camera folder of the session folder `out_dir`."""
    names = [s.name for s in streams]
    if len(set(names)) != len(names):
        raise ValueError(f"camera names must be unique, got {names}")
    for name in names:
        _check_camera_name(name)
    Path(out_dir).mkdir(parents=True, exist_ok=True)
    for stream in streams:
        write_camera(out_dir, stream, depth_format, overwrite, png_compression)
