"""Intrinsics from a kalibr camchain / TagSLAM `cameras.yaml` (one top-level key per camera).

Per camera: `camera_model: pinhole`, `intrinsics: [fx, fy, cx, cy]`, `distortion_model`
(`radtan` / `plumb_bob` / `none`, `distortion_coeffs` [k1 k2 p1 p2] or [k1 k2 p1 p2 k3]; or
`equidistant` / `equi`, the Kannala-Brandt fisheye model, [k1 k2 k3 k4] as cv2.fisheye takes them);
or `camera_model: omni` (Mei), `intrinsics: [xi, fx, fy, cx, cy]`, `distortion_model` radtan / none,
`resolution: [width, height]`; optional `rostopic` (images) and `tagtopic` (TagSLAM detections).
Other keys (`T_cn_cnm1`, `rig_body`, ...) are ignored.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from extcal_graph.camera import LENS_EQUIDISTANT, LENS_OMNI, LENS_PINHOLE, PinholeIntrinsics
from extcal_graph.errors import InputError

RADTAN_MODELS = ("radtan", "plumb_bob")
EQUIDISTANT_MODELS = ("equidistant", "equi")  # kalibr writes equidistant (`pinhole-equi`)
NO_DISTORTION_MODELS = ("none", "")
FIX_UNSUPPORTED_MODEL = (
    "recalibrate the intrinsics with the pinhole + radtan (plumb_bob) or pinhole + equidistant "
    "model, or undistort the "
    "corners yourself and give zero distortion_coeffs with distortion_model: none"
)


@dataclass(frozen=True)
class CameraYamlEntry:
    """One camera of a cameras.yaml: its intrinsics and the topics named next to them."""

    name: str
    intrinsics: PinholeIntrinsics
    image_topic: str | None = None
    tag_topic: str | None = None


def load_yaml(path: Path) -> object:
    """The parsed YAML file; an unreadable file or bad syntax is an InputError naming it."""
    try:
        return yaml.safe_load(path.read_text())
    except OSError as exc:
        raise InputError(path, f"cannot read the file ({exc.strerror})", "check the path") from exc
    except yaml.YAMLError as exc:
        raise InputError(path, f"not valid YAML ({exc})", "fix the YAML syntax") from exc


def _numbers(path: Path, cam: str, key: str, value: object, sizes: tuple[int, ...]) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        arr = None
    if arr is None or arr.size not in sizes or not np.all(np.isfinite(arr)):
        want = " or ".join(str(s) for s in sizes)
        raise InputError(
            path,
            f"camera '{cam}': `{key}` must be a list of {want} finite numbers, got {value!r}",
            f"write `{key}` as in the kalibr camchain layout, e.g. intrinsics: [fx, fy, cx, cy]",
        )
    return arr


def parse_camera_entry(path: Path, name: str, entry: Mapping) -> CameraYamlEntry:
    """Validate one camera block of a cameras.yaml into a CameraYamlEntry."""
    if not isinstance(entry, Mapping):
        raise InputError(path, f"camera '{name}' is not a mapping", "see docs/detections-input.md")
    cam_model = str(entry.get("camera_model", "pinhole")).lower()
    if cam_model not in ("pinhole", LENS_OMNI):
        raise InputError(
            path,
            f"camera '{name}': camera_model '{cam_model}' is not supported (pinhole or omni)",
            FIX_UNSUPPORTED_MODEL,
        )
    for key in ("intrinsics", "resolution"):
        if key not in entry:
            raise InputError(path, f"camera '{name}' has no `{key}`", f"add `{key}` to '{name}'")
    xi = None
    if cam_model == LENS_OMNI:  # kalibr's omni: [xi, fu, fv, pu, pv]
        if np.size(entry["intrinsics"]) != 5:
            raise InputError(
                path,
                f"camera '{name}': camera_model omni takes intrinsics [xi, fu, fv, pu, pv], "
                f"got {entry['intrinsics']!r}",
                "write kalibr's omni intrinsics (5 values, xi first)",
            )
        xi, fx, fy, cx, cy = _numbers(path, name, "intrinsics", entry["intrinsics"], (5,))
    else:
        fx, fy, cx, cy = _numbers(path, name, "intrinsics", entry["intrinsics"], (4,))
    width, height = _numbers(path, name, "resolution", entry["resolution"], (2,))
    if fx <= 0 or fy <= 0 or width <= 0 or height <= 0:
        raise InputError(
            path,
            f"camera '{name}': focal lengths and resolution must be positive",
            "check `intrinsics: [fx, fy, cx, cy]` and `resolution: [width, height]`",
        )
    dist_model = str(entry.get("distortion_model", "none") or "none").lower()
    coeffs = entry.get("distortion_coeffs", [])
    if dist_model in NO_DISTORTION_MODELS:
        dist = _numbers(path, name, "distortion_coeffs", coeffs or [0, 0, 0, 0, 0], (4, 5))
        if np.any(dist != 0):
            raise InputError(
                path,
                f"camera '{name}': distortion_model is none but distortion_coeffs are non-zero",
                "set distortion_model: radtan (or plumb_bob) for these coefficients",
            )
    elif dist_model in RADTAN_MODELS:
        dist = _numbers(path, name, "distortion_coeffs", coeffs, (4, 5))
    elif dist_model in EQUIDISTANT_MODELS:
        dist = _numbers(path, name, "distortion_coeffs", coeffs, (4,))
    else:
        raise InputError(
            path,
            f"camera '{name}': distortion_model '{dist_model}' is not supported "
            f"(supported: radtan, plumb_bob, equidistant, none)",
            FIX_UNSUPPORTED_MODEL,
        )
    lens = LENS_EQUIDISTANT if dist_model in EQUIDISTANT_MODELS else LENS_PINHOLE
    if xi is not None:
        if lens == LENS_EQUIDISTANT or np.any(dist[4:] != 0):
            raise InputError(
                path,
                f"camera '{name}': camera_model omni takes distortion_model radtan (4 "
                f"distortion_coeffs) or none, got {dist_model} with {dist.size}",
                FIX_UNSUPPORTED_MODEL,
            )
        lens = LENS_OMNI
    if lens == LENS_OMNI:  # cv2.omnidir's radtan terms, then xi
        distortion = np.append(dist[:4], float(xi))
    else:
        distortion = np.zeros(4 if lens == LENS_EQUIDISTANT else 5)
        distortion[: dist.size] = dist
    intr = PinholeIntrinsics(
        width=int(width),
        height=int(height),
        fx=float(fx),
        fy=float(fy),
        cx=float(cx),
        cy=float(cy),
        distortion=distortion,
        lens=lens,
    )
    image_topic = entry.get("rostopic")
    tag_topic = entry.get("tagtopic")
    return CameraYamlEntry(
        name=str(name),
        intrinsics=intr,
        image_topic=None if image_topic is None else str(image_topic),
        tag_topic=None if tag_topic is None else str(tag_topic),
    )


def read_cameras_yaml_entries(path: str | Path) -> dict[str, CameraYamlEntry]:
    """All cameras of a kalibr / TagSLAM cameras.yaml, in file order."""
    path = Path(path)
    data = load_yaml(path)
    if not isinstance(data, Mapping) or not data:
        raise InputError(
            path,
            "expected one top-level key per camera (cam0:, cam1:, ...)",
            "write the file in the kalibr camchain layout (see docs/detections-input.md)",
        )
    return {str(name): parse_camera_entry(path, str(name), entry) for name, entry in data.items()}


def read_cameras_yaml(path: str | Path) -> dict[str, PinholeIntrinsics]:
    """Intrinsics (lens model and its OpenCV distortion) per camera name of a cameras.yaml."""
    return {name: e.intrinsics for name, e in read_cameras_yaml_entries(path).items()}
