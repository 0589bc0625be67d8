"""ZED SDK playback of .svo / .svo2 recordings through pyzed.sl (installed by the SDK itself).

pyzed.sl is imported lazily, inside the functions that need it: without the SDK (no CUDA) the
rest of the package works and the user is pointed at the SDK-free .svo2 reader. The PyPI package
named "pyzed" is an unrelated project; the SDK's one comes from its get_python_api.py.
Settings that the SDK defaults differently across versions are set explicitly:
coordinate_units = METER (the default is MILLIMETER; nothing here divides by 1000),
confidence thresholds, self-calibration off, no real-time playback.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from types import ModuleType

import numpy as np

from extcal_graph.camera import IntrinsicsSigma, PinholeIntrinsics
from extcal_graph.errors import InputError
from extcal_graph.sources.base import Frame
from extcal_graph.sources.svo2 import log_depth_sanity

log = logging.getLogger(__name__)

NO_SDK_FIX = (
    "install the ZED SDK and its Python API (the SDK's get_python_api.py; NOT `pip install "
    "pyzed`, an unrelated package), or read .svo2 files without the SDK: source=svo2 with "
    "the camera's factory calibration file (source.conf=SN<serial>.conf)"
)


def import_pyzed(path: str | Path | None = None) -> ModuleType:
    """pyzed.sl, or an InputError that explains how to get it or avoid it."""
    try:
        import pyzed.sl as sl  # lazy on purpose: the SDK is optional
    except ImportError as exc:
        try:
            import pyzed  # noqa: F401
        except ImportError:
            problem = "the ZED SDK's Python API (pyzed.sl) is not installed"
        else:
            problem = (
                f"a 'pyzed' package is installed but has no pyzed.sl ({exc}): probably the "
                "unrelated PyPI package, not the ZED SDK's API"
            )
        raise InputError(path, problem, NO_SDK_FIX) from None
    return sl


@dataclass(frozen=True)
class ZedSdkSettings:
    """What we choose; zed_sdk_parameters() turns it into SDK attribute values."""

    depth_mode: str = "NEURAL"
    depth_confidence_threshold: int = 50
    texture_confidence_threshold: int = 100
    depth_minimum_distance_m: float | None = None
    depth_maximum_distance_m: float | None = None
    enable_fill_mode: bool = False


@dataclass(frozen=True)
class ZedSdkParameters:
    """Attribute -> value for sl.InitParameters and sl.RuntimeParameters.

    Enum values are ("ENUM_NAME", "MEMBER") pairs, resolved against pyzed.sl when applied.
    """

    init: dict = field(default_factory=dict)
    runtime: dict = field(default_factory=dict)


def zed_sdk_parameters(settings: ZedSdkSettings | None = None) -> ZedSdkParameters:
    """The playback parameters, as plain values (pure: testable without the SDK)."""
    s = settings if settings is not None else ZedSdkSettings()
    for label, v in (
        ("depth_confidence_threshold", s.depth_confidence_threshold),
        ("texture_confidence_threshold", s.texture_confidence_threshold),
    ):
        if not 1 <= int(v) <= 100:
            raise ValueError(f"{label} must be in 1..100 (ZED convention), got {v}")
    init = {
        "coordinate_units": ("UNIT", "METER"),
        "coordinate_system": ("COORDINATE_SYSTEM", "IMAGE"),
        "depth_mode": ("DEPTH_MODE", s.depth_mode.upper()),
        "camera_disable_self_calib": True,
        "svo_real_time_mode": False,
    }
    if s.depth_minimum_distance_m is not None:
        init["depth_minimum_distance"] = float(s.depth_minimum_distance_m)
    if s.depth_maximum_distance_m is not None:
        init["depth_maximum_distance"] = float(s.depth_maximum_distance_m)
    runtime = {
        "enable_depth": True,
        "confidence_threshold": int(s.depth_confidence_threshold),
        "texture_confidence_threshold": int(s.texture_confidence_threshold),
        "enable_fill_mode": bool(s.enable_fill_mode),
    }
    return ZedSdkParameters(init=init, runtime=runtime)


def apply_parameters(sl: ModuleType, target: object, values: dict) -> None:
    """setattr every value on an sl.*Parameters object, resolving ("ENUM", "MEMBER") pairs."""
    for attr, value in values.items():
        if isinstance(value, tuple):
            enum_name, member = value
            value = getattr(getattr(sl, enum_name), member)
        setattr(target, attr, value)


def bgra_to_bgr(image: np.ndarray) -> np.ndarray:
    """The SDK's BGRA uint8 image as a contiguous BGR copy (sl.Mat buffers are reused)."""
    if image.ndim != 3 or image.shape[2] != 4:
        raise ValueError(f"expected an (H, W, 4) BGRA image, got {image.shape}")
    return np.ascontiguousarray(image[:, :, :3])


def sdk_depth_to_m(depth: np.ndarray) -> np.ndarray:
    """MEASURE.DEPTH (already metres: coordinate_units = METER) as float32, NaN where invalid.

    The SDK marks too close as -inf, too far as +inf and unknown/occluded as NaN.
    """
    out = np.array(depth, dtype=np.float32, copy=True)
    if out.ndim == 3:
        out = out[:, :, 0]
    out[~np.isfinite(out) | (out <= 0)] = np.nan
    return out


def sdk_confidence(conf: np.ndarray) -> np.ndarray:
    """MEASURE.CONFIDENCE as float32 (1..100, LOW = confident); non-finite -> 100."""
    out = np.array(conf, dtype=np.float32, copy=True)
    if out.ndim == 3:
        out = out[:, :, 0]
    out[~np.isfinite(out)] = 100.0
    return out


class ZedSdkStream:
    """CameraStream over an .svo/.svo2 played by the ZED SDK: rectified left, DEPTH, CONFIDENCE."""

    def __init__(
        self,
        path: str | Path,
        name: str | None = None,
        settings: ZedSdkSettings | None = None,
    ) -> None:
        self.path = Path(path)
        if not self.path.is_file():
            raise InputError(self.path, "recording does not exist", "check source.path")
        self.settings = settings if settings is not None else ZedSdkSettings()
        self.params = zed_sdk_parameters(self.settings)
        sl = import_pyzed(self.path)
        cam = self._open(sl)
        try:
            info = cam.get_camera_information()
            self.serial = str(info.serial_number)
            left = info.camera_configuration.calibration_parameters.left_cam
            self.intrinsics = PinholeIntrinsics(
                width=int(left.image_size.width),
                height=int(left.image_size.height),
                fx=float(left.fx),
                fy=float(left.fy),
                cx=float(left.cx),
                cy=float(left.cy),
            )
            self.intrinsics_sigma = IntrinsicsSigma.default(self.intrinsics, "zed_sdk")
            self._n = int(cam.get_svo_number_of_frames())
        finally:
            cam.close()
        self.name = name if name is not None else self.serial

    def _open(self, sl: ModuleType):
        init = sl.InitParameters()
        init.set_from_svo_file(str(self.path))
        apply_parameters(sl, init, self.params.init)
        cam = sl.Camera()
        err = cam.open(init)
        if err != sl.ERROR_CODE.SUCCESS:
            cam.close()
            raise InputError(
                self.path,
                f"the ZED SDK cannot open this recording ({err})",
                "check the file (and, for an encrypted SVO, the SDK's svo_decryption_key)",
            )
        return cam

    def __len__(self) -> int:
        return self._n

    def _grab_all(self, with_depth: bool, wanted: set[int] | None) -> Iterator[tuple]:
        sl = import_pyzed(self.path)
        cam = self._open(sl)
        runtime = sl.RuntimeParameters()
        apply_parameters(sl, runtime, {**self.params.runtime, "enable_depth": with_depth})
        image, depth, conf = sl.Mat(), sl.Mat(), sl.Mat()
        index = -1
        try:
            while True:
                # Depth is computed at grab(): only for the frames that will be used.
                runtime.enable_depth = with_depth and (wanted is None or index + 1 in wanted)
                err = cam.grab(runtime)
                if err == sl.ERROR_CODE.END_OF_SVOFILE_REACHED:
                    return
                if err == sl.ERROR_CODE.CORRUPTED_FRAME:
                    index += 1
                    log.warning("%s: frame %d is corrupted; skipped", self.path, index)
                    continue
                if err != sl.ERROR_CODE.SUCCESS and not err < sl.ERROR_CODE.SUCCESS:
                    raise InputError(self.path, f"grab() failed ({err})", "check the recording")
                index += 1
                ts = int(cam.get_timestamp(sl.TIME_REFERENCE.IMAGE).get_nanoseconds())
                if wanted is not None and index not in wanted:
                    yield index, ts, None, None, None
                    continue
                cam.retrieve_image(image, sl.VIEW.LEFT)
                bgr = bgra_to_bgr(image.get_data())
                d = c = None
                if with_depth:
                    cam.retrieve_measure(depth, sl.MEASURE.DEPTH)
                    cam.retrieve_measure(conf, sl.MEASURE.CONFIDENCE)
                    d = sdk_depth_to_m(depth.get_data())
                    c = sdk_confidence(conf.get_data())
                yield index, ts, bgr, d, c
        finally:
            cam.close()

    def timestamps_ns(self) -> np.ndarray:
        """Image timestamps of every frame (grabbed without depth)."""
        ts = [t for _i, t, *_ in self._grab_all(False, set())]
        return np.asarray(ts, dtype=np.int64)

    def frames(self, indices: Iterable[int] | None = None) -> Iterator[Frame]:
        wanted = None if indices is None else set(int(i) for i in indices)
        for index, ts, bgr, d, c in self._grab_all(True, wanted):
            if bgr is None:
                continue
            if d is not None and log.isEnabledFor(logging.DEBUG):
                log_depth_sanity(log, self.name, index, d)
            yield Frame(index=index, timestamp_ns=ts, image=bgr, depth_m=d, confidence=c)
