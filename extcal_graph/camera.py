"""Camera intrinsics shared by every stage: K plus one of the lens models in LENS_MODELS.

pinhole: OpenCV's standard model, distortion [k1, k2, p1, p2, k3] (ROS plumb_bob, kalibr radtan);
equidistant: OpenCV's fisheye module (Kannala-Brandt), distortion [k1, k2, k3, k4], pixel radius
f * theta_d with theta_d = theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6 + k4 theta^8), theta
the ray's angle to the optical axis (ROS / kalibr `equidistant`);
omni: the unified (Mei) omnidirectional model of OpenCV's cv2.omnidir (kalibr `omni` + `radtan`,
GTSAM's Cal3Unified), distortion [k1, k2, p1, p2, xi]: the ray onto the unit sphere, then
perspective from xi behind its centre, then radtan [k1 k2 p1 p2], then K.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

LENS_PINHOLE = "pinhole"
LENS_EQUIDISTANT = "equidistant"
LENS_OMNI = "omni"
# lens model -> number of distortion coefficients the readers give it
LENS_MODELS: dict[str, int] = {LENS_PINHOLE: 5, LENS_EQUIDISTANT: 4, LENS_OMNI: 5}
# counts cv2 accepts per model (pinhole: OpenCV's 4, 5, 8, 12 or 14 terms)
_ACCEPTED_SIZES = {LENS_PINHOLE: (4, 5, 8, 12, 14), LENS_EQUIDISTANT: (4,), LENS_OMNI: (5,)}


@dataclass(frozen=True)
class PinholeIntrinsics:
    """Intrinsics in pixels; pixel centres at integer coordinates (OpenCV convention).

    lens: a LENS_MODELS key. `distortion` is OpenCV's [k1, k2, p1, p2, k3] for "pinhole" (all
    zeros: a rectified image), cv2.fisheye's [k1, k2, k3, k4] for "equidistant" and cv2.omnidir's
    radtan terms plus the mirror parameter, [k1, k2, p1, p2, xi], for "omni" (neither is ever
    rectified: with zero k's they are still the f * theta and the unified projections).
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    distortion: np.ndarray = field(default_factory=lambda: np.zeros(5))
    lens: str = LENS_PINHOLE

    def __post_init__(self) -> None:
        sizes = _ACCEPTED_SIZES.get(self.lens)
        if sizes is None:
            raise ValueError(f"unknown lens model {self.lens!r} (known: {', '.join(LENS_MODELS)})")
        if np.asarray(self.distortion).size not in sizes:
            raise ValueError(
                f"lens {self.lens!r} takes {LENS_MODELS[self.lens]} distortion coefficients, "
                f"got {np.asarray(self.distortion).size}"
            )

    @property
    def K(self) -> np.ndarray:  # noqa: N802 - conventional name
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def is_rectified(self) -> bool:
        return self.lens == LENS_PINHOLE and not np.any(np.asarray(self.distortion) != 0.0)

    def scaled(self, factor: float) -> PinholeIntrinsics:
        """Intrinsics of the same camera at `factor` times the resolution."""
        return PinholeIntrinsics(
            width=int(round(self.width * factor)),
            height=int(round(self.height * factor)),
            fx=self.fx * factor,
            fy=self.fy * factor,
            cx=(self.cx + 0.5) * factor - 0.5,
            cy=(self.cy + 0.5) * factor - 0.5,
            distortion=np.asarray(self.distortion).copy(),
            lens=self.lens,
        )

    def to_json(self) -> dict:
        return {
            "model": self.lens,
            "width": self.width,
            "height": self.height,
            "fx": self.fx,
            "fy": self.fy,
            "cx": self.cx,
            "cy": self.cy,
            "distortion": [float(v) for v in np.asarray(self.distortion)],
        }

    @staticmethod
    def from_json(d: dict) -> PinholeIntrinsics:
        """The inverse of to_json (model optional: pinhole; distortion optional: none). Raises
        KeyError, TypeError or ValueError on a malformed dict; callers that read a file turn
        them into InputError."""
        lens = str(d.get("model", LENS_PINHOLE))
        n = LENS_MODELS.get(lens)
        if n is None:
            raise ValueError(f"unknown lens model {lens!r} (known: {', '.join(LENS_MODELS)})")
        return PinholeIntrinsics(
            width=int(d["width"]),
            height=int(d["height"]),
            fx=float(d["fx"]),
            fy=float(d["fy"]),
            cx=float(d["cx"]),
            cy=float(d["cy"]),
            distortion=np.asarray(d.get("distortion", [0.0] * n), dtype=float).reshape(n),
            lens=lens,
        )


# Stated intrinsics uncertainty per source: (sigma of fx, fy relative to f, sigma of cx, cy in px).
# Where each figure comes from: docs/method.md, "Error budget". A source that states nothing
# (camera.json without `intrinsics_sigma`, a stream in memory) leaves the intrinsics exact.
DEFAULT_INTRINSICS_SIGMA: dict[str, tuple[float, float]] = {
    "zed_factory": (0.001, 5.0),  # SN<serial>.conf (zed-sdk issue 182: a re-calibration differs)
    "zed_sdk": (0.001, 5.0),  # the SDK's (self-calibrated) factory values
    "camera_info": (0.002, 2.0),  # ROS sensor_msgs/CameraInfo: a checkerboard calibration
    "kalibr": (0.002, 2.0),  # kalibr / TagSLAM cameras.yaml
    "caliscope": (0.002, 2.0),  # caliscope camera_array.toml / config.toml
    "opencv_yaml": (0.002, 2.0),  # an OpenCV / ROS camera_calibration yaml
}


@dataclass(frozen=True)
class IntrinsicsSigma:
    """Stated 1-sigma uncertainty of a camera's fx, fy, cx, cy (px) and where it comes from."""

    fx_px: float
    fy_px: float
    cx_px: float
    cy_px: float
    origin: str  # a DEFAULT_INTRINSICS_SIGMA key, "camera.json", "sim", "config" or "none"

    @staticmethod
    def default(intr: PinholeIntrinsics, origin: str) -> IntrinsicsSigma:
        """The documented default of a source kind (zero for a kind without one)."""
        f_rel, c_px = DEFAULT_INTRINSICS_SIGMA.get(origin, (0.0, 0.0))
        return IntrinsicsSigma(f_rel * intr.fx, f_rel * intr.fy, c_px, c_px, origin)

    @property
    def is_zero(self) -> bool:
        return not any((self.fx_px, self.fy_px, self.cx_px, self.cy_px))

    def to_json(self) -> dict:
        return {"fx": self.fx_px, "fy": self.fy_px, "cx": self.cx_px, "cy": self.cy_px,
                "origin": self.origin}  # fmt: skip


def zed2i_1080p() -> PinholeIntrinsics:
    """Typical rectified left-camera intrinsics of a ZED 2i at 1920x1080 (HD1080)."""
    return PinholeIntrinsics(width=1920, height=1080, fx=1066.0, fy=1066.0, cx=959.5, cy=539.5)


def fisheye_1080p() -> PinholeIntrinsics:
    """An illustrative equidistant (Kannala-Brandt) fisheye at 1920x1080: fx = fy = 700 px
    (f theta: 157 deg across the width, 180 deg across the diagonal), mild k1..k4 (the simulator's
    `sim.lens=equidistant` camera; not a particular product's calibration)."""
    return PinholeIntrinsics(
        width=1920, height=1080, fx=700.0, fy=700.0, cx=959.5, cy=539.5,
        distortion=np.array([-0.0073, 0.0446, -0.0419, 0.0078]), lens=LENS_EQUIDISTANT,
    )  # fmt: skip
