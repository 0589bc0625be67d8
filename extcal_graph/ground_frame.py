"""The ground frame's pure maths: the up axis (`world.up`), the world standing on a floor plane
(height 0 on it, `up` along its normal, a yaw rule) and a camera's attitude in it. No graph, no
configuration: shared by the static and the moving-target ground (ground.py) and the
report."""

from __future__ import annotations

import numpy as np

from extcal_graph.errors import ConfigError
from extcal_graph.geometry import make_pose

AXES = {"X": 0, "Y": 1, "Z": 2}


def parse_up(up: str) -> tuple[int, float]:
    """'+Y' -> (axis index 1, sign +1). Accepts X/Y/Z with an optional sign, any case."""
    s = str(up).strip().upper()
    sign = -1.0 if s.startswith("-") else 1.0
    axis = s.lstrip("+-")
    if axis not in AXES or len(s) - len(axis) > 1:
        raise ConfigError(
            None,
            f"world.up={up!r} is not an axis",
            "use world.up=+Y (the default, y up) or world.up=+Z (ROS style); -X..+Z are accepted",
        )
    return AXES[axis], sign


def up_vector(up: str) -> np.ndarray:
    axis, sign = parse_up(up)
    v = np.zeros(3)
    v[axis] = sign
    return v


def floor_world_from_frame(
    normal: np.ndarray,
    offset_m: float,
    origin: np.ndarray,
    heading: np.ndarray,
    up: str,
    fallback_heading: np.ndarray | None = None,
) -> np.ndarray:
    """world_from_frame of a ground frame from a floor {x : normal . x + offset_m = 0} given in
    some frame (normal pointing up): origin = `origin` projected on the floor, height 0 on the
    floor, `up` along the normal, world +X (+Y when up is +-X) = `heading` projected on the
    floor (`fallback_heading` instead when heading is within 45 deg of vertical)."""
    n = np.asarray(normal, dtype=float)
    n = n / np.linalg.norm(n)
    ref = np.asarray(heading, dtype=float)
    steep = abs(ref @ n) > np.cos(np.radians(45.0)) * np.linalg.norm(ref)
    if steep and fallback_heading is not None:
        ref = np.asarray(fallback_heading, dtype=float)
    o = np.asarray(origin, dtype=float)
    return ground_from_frame(up, n, ref, o - (n @ o + float(offset_m)) * n)


def ground_from_frame(up: str, n: np.ndarray, heading: np.ndarray, foot: np.ndarray) -> np.ndarray:
    """ground_from_frame: the frame's unit floor normal n onto `up`, `heading` projected on the
    floor onto world +X (+Y when up is +-X), the frame's point `foot` (on the floor) to the
    origin."""
    axis, _ = parse_up(up)
    a_w = np.zeros(3)
    a_w[1 if axis == 0 else 0] = 1.0
    u_w = up_vector(up)
    h = heading - (heading @ n) * n
    h /= np.linalg.norm(h)
    R = np.column_stack([a_w, u_w, np.cross(a_w, u_w)]) @ np.vstack([h, n, np.cross(h, n)])
    return make_pose(R, -R @ foot)


def camera_attitude(world_from_cam: np.ndarray, up: str) -> dict[str, float]:
    """Height above the floor and attitude of a camera in the aligned world (degrees).

    pitch: elevation of the optical axis (negative = looking down); roll: about the optical
    axis, positive when the image's right side is higher; tilt: angle between the image's up
    (-y) and the world up."""
    u = up_vector(up)
    R = world_from_cam[:3, :3]
    x, y, z = R[:, 0], R[:, 1], R[:, 2]
    return {
        "height_m": float(u @ world_from_cam[:3, 3]),
        "pitch_deg": float(np.degrees(np.arcsin(np.clip(u @ z, -1.0, 1.0)))),
        "roll_deg": float(np.degrees(np.arctan2(u @ x, -(u @ y)))),
        "tilt_deg": float(np.degrees(np.arccos(np.clip(-(u @ y), -1.0, 1.0)))),
    }
