"""Simulated rigs: cameras (intrinsics, pose, depth bias, clock) around a calibration object.

World frame = the marker map's object frame (for `box_marker_map()`: +Z up, box centre at the
origin, bottom face at z = -0.3 m). The object stands on the floor: by default the floor is the
plane through the map's lowest corners, normal +Z.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from extcal_graph.camera import PinholeIntrinsics, zed2i_1080p
from extcal_graph.geometry import invert_pose, look_at, make_pose, rodrigues
from extcal_graph.markers import MarkerMap


@dataclass
class SimCamera:
    """One simulated camera (the rectified left camera of a stereo pair).

    world_from_cam: 4x4, camera frame x right, y down, z forward (OpenCV).
    depth_scale: measured Z = depth_scale * true Z (a per-camera stereo baseline/scale bias).
    time_offset_ns: this camera's clock offset; frame i is stamped
        time_offset_ns + i * frame_period_ns (+ jitter, see SimConfig).
    """

    name: str
    intrinsics: PinholeIntrinsics
    world_from_cam: np.ndarray
    serial: str | None = None
    depth_scale: float = 1.0
    time_offset_ns: int = 0
    frame_period_ns: int = 33_333_333

    def __post_init__(self) -> None:
        self.world_from_cam = np.asarray(self.world_from_cam, dtype=float).reshape(4, 4)

    @property
    def cam_from_world(self) -> np.ndarray:
        return invert_pose(self.world_from_cam)

    @property
    def centre_world(self) -> np.ndarray:
        return self.world_from_cam[:3, 3].copy()


@dataclass
class RigSpec:
    """All cameras plus the floor plane {x : floor_normal_world . x = floor_offset_m}."""

    cameras: list[SimCamera]
    floor_normal_world: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 1.0]))
    floor_offset_m: float = -0.3

    def __post_init__(self) -> None:
        n = np.asarray(self.floor_normal_world, dtype=float).reshape(3)
        self.floor_normal_world = n / np.linalg.norm(n)
        names = [c.name for c in self.cameras]
        if len(set(names)) != len(names):
            raise ValueError(f"camera names must be unique, got {names}")

    def camera(self, name: str) -> SimCamera:
        for c in self.cameras:
            if c.name == name:
                return c
        raise KeyError(name)


def _all_corners_m(marker_map: MarkerMap) -> np.ndarray:
    """(4 N, 3) every tag corner of the map, face by face."""
    return np.concatenate([f.corners_m.reshape(-1, 3) for f in marker_map.faces])


def object_centre(marker_map: MarkerMap) -> np.ndarray:
    """Centre of the axis-aligned bounding box of the map's tag corners (object frame)."""
    pts = _all_corners_m(marker_map)
    return 0.5 * (pts.min(axis=0) + pts.max(axis=0))


def floor_offset_for(marker_map: MarkerMap, floor_normal_world=(0.0, 0.0, 1.0)) -> float:
    """Offset of the floor plane touching the map's lowest corner (the object stands on it)."""
    n = np.asarray(floor_normal_world, dtype=float)
    n = n / np.linalg.norm(n)
    # A box map's tags sit on its faces, so the lowest corner lies on the bottom face plane.
    return float(np.min(_all_corners_m(marker_map) @ n))


def upright_look_at(eye_world: np.ndarray, target_world: np.ndarray, up_world) -> np.ndarray:
    """world_from_cam looking from eye at target with the image's "up" (-y) along up_world.

    Wraps geometry.look_at and rolls its result by 180 deg when it comes out upside down.
    """
    up = np.asarray(up_world, dtype=float)
    T = look_at(np.asarray(eye_world, dtype=float), np.asarray(target_world, dtype=float), up)
    if float(np.dot(T[:3, 1], up)) > 0.0:  # camera y (image down) points up: upside down
        T = T @ np.diag([-1.0, -1.0, 1.0, 1.0])
    return T


def camera_looking_at(
    name: str,
    eye_world: np.ndarray,
    target_world: np.ndarray,
    intrinsics: PinholeIntrinsics | None = None,
    roll_deg: float = 0.0,
    up_world=(0.0, 0.0, 1.0),
    **kwargs,
) -> SimCamera:
    """A SimCamera at `eye_world` looking at `target_world`, rolled by `roll_deg` about its z.

    Extra keyword arguments (serial, depth_scale, time_offset_ns, frame_period_ns) go to SimCamera.
    """
    world_from_cam = upright_look_at(eye_world, target_world, up_world)
    if roll_deg:
        world_from_cam = world_from_cam @ make_pose(
            rodrigues(np.array([0.0, 0.0, np.radians(roll_deg)])), np.zeros(3)
        )
    return SimCamera(
        name=name,
        intrinsics=intrinsics if intrinsics is not None else zed2i_1080p(),
        world_from_cam=world_from_cam,
        **kwargs,
    )


def default_rig(
    marker_map: MarkerMap,
    n_cameras: int = 4,
    seed: int = 0,
    intrinsics: PinholeIntrinsics | None = None,
    distance_range_m: tuple[float, float] = (2.0, 3.0),
    height_range_m: tuple[float, float] = (1.0, 1.8),
    angle_jitter_deg: float = 2.0,
    depth_scale_sigma: float = 0.0,
    max_time_offset_ns: int = 50_000_000,
) -> RigSpec:
    """N cameras (ZED 2i at 1080p by default) spread around the object, all looking at it.

    Cameras stand 2.0-3.0 m from the object's centre and 1.0-1.8 m above the floor, at azimuths
    spread evenly around it (random start, +-15 deg jitter, kept >= 25 deg off the box's face
    normals so each camera sees the top and two side faces), looking at the centre with small
    roll/pitch/yaw jitter. Clock offsets are uniform in [0, max_time_offset_ns); depth scales are
    1 + N(0, depth_scale_sigma). Deterministic by seed.
    """
    if n_cameras < 1:
        raise ValueError("n_cameras must be >= 1")
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x716]))
    intr = intrinsics if intrinsics is not None else zed2i_1080p()
    floor_n = np.array([0.0, 0.0, 1.0])
    floor_off = floor_offset_for(marker_map, floor_n)
    centre = object_centre(marker_map)

    start = rng.uniform(0.0, 360.0)
    cameras = []
    for i in range(n_cameras):
        az = start + 360.0 * i / n_cameras + rng.uniform(-15.0, 15.0)
        # Keep >= 25 deg away from the face normals (0, 90, 180, 270) so two sides are visible.
        diagonal = 45.0 + 90.0 * np.round((az - 45.0) / 90.0)
        az = np.radians(diagonal + np.clip(az - diagonal, -20.0, 20.0))
        dist = rng.uniform(*distance_range_m)
        height = rng.uniform(*height_range_m)
        dz = floor_off + height - centre[2]
        horiz = np.sqrt(max(dist**2 - dz**2, 0.25))
        eye = centre + np.array([horiz * np.cos(az), horiz * np.sin(az), dz])
        world_from_cam = upright_look_at(eye, centre, floor_n)
        jitter = np.radians(rng.uniform(-angle_jitter_deg, angle_jitter_deg, size=3))
        world_from_cam = world_from_cam @ make_pose(rodrigues(jitter), np.zeros(3))
        scale_draw = rng.normal(0.0, 1.0)
        offset_draw = rng.uniform(0.0, 1.0)
        cameras.append(
            SimCamera(
                name=f"cam{i}",
                intrinsics=intr,
                world_from_cam=world_from_cam,
                serial=str(31_000_000 + 1000 * (int(seed) % 1000) + i),
                depth_scale=float(1.0 + depth_scale_sigma * scale_draw),
                time_offset_ns=int(offset_draw * max_time_offset_ns),
            )
        )
    return RigSpec(cameras=cameras, floor_normal_world=floor_n, floor_offset_m=floor_off)
