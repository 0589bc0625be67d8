"""Fast simulation of a hand-held target (board or wand) waved through a rig's shared view:
per frame a target pose, per camera the true corner projections plus independent pixel noise.
No rendering (the rendered simulator covers the detector); ground truth returned separately."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from extcal_graph.camera import PinholeIntrinsics, zed2i_1080p
from extcal_graph.geometry import (
    invert_pose,
    make_pose,
    pinhole_pixels,
    rodrigues,
    transform_points,
)
from extcal_graph.markers import MarkerFace, MarkerMap, tag_corners_on_face
from extcal_graph.observations import CameraObservations, DepthSamples, FrameObservation
from extcal_graph.sim.rig import RigSpec, SimCamera, camera_looking_at


def grid_board_map(
    rows: int = 3, cols: int = 4, tag_size_m: float = 0.08, gap_m: float = 0.02, first_id: int = 0
) -> MarkerMap:
    """A planar grid board: tags in rows x cols, board frame x right, y down, z out of the
    printed side (so the board is "seen from outside" from +z), origin at the board centre."""
    pitch = tag_size_m + gap_m
    ids, corners = [], []
    for r in range(rows):
        for c in range(cols):
            centre = np.array([(c - (cols - 1) / 2) * pitch, (r - (rows - 1) / 2) * pitch, 0.0])
            corners.append(tag_corners_on_face(centre, (0, 0, 1), (0, -1, 0), tag_size_m))
            ids.append(first_id + r * cols + c)
    return MarkerMap([MarkerFace("board", np.array(ids), np.stack(corners))])


@dataclass
class MovingTruth:
    world_from_cam: dict[str, np.ndarray]  # world = the reference camera's frame
    world_from_target: list[np.ndarray]  # per frame
    reference_camera: str


def ring_rig(
    n_cameras: int, seed: int, radius_m: float = 2.5, intrinsics: PinholeIntrinsics | None = None
) -> RigSpec:
    """Cameras on a ring (world +Z up) looking at the centre, heights 1.2-1.8 m."""
    rng = np.random.default_rng(seed)
    cams = []
    for i in range(n_cameras):
        az = 2 * np.pi * i / n_cameras + rng.uniform(-0.2, 0.2)
        r = radius_m * rng.uniform(0.85, 1.15)
        eye = np.array([r * np.cos(az), r * np.sin(az), rng.uniform(1.2, 1.8)])
        target = np.array([0.0, 0.0, 1.2]) + rng.normal(0, 0.1, 3)
        cams.append(
            camera_looking_at(
                f"cam{i}", eye, target, intrinsics or zed2i_1080p(), roll_deg=rng.normal(0, 2)
            )
        )
    return RigSpec(cams)


def simulate_moving_target(
    target: MarkerMap,
    rig: RigSpec,
    n_frames: int,
    seed: int,
    corner_sigma_px: float = 0.1,
    min_facing_cos: float = 0.25,
    volume_m: float = 0.8,
    frame_period_ns: int = 33_333_333,
    depth_k_per_m: float | None = None,
) -> tuple[list[CameraObservations], MovingTruth]:
    """The target waved through the volume around (0, 0, 1.2): random position, its printed side
    turned towards a random azimuth (so different camera subsets see each frame). With
    depth_k_per_m, each view also carries depth samples on a 6 x 6 grid inside every seen tag
    (Z noise sigma = k z^2, fresh per frame, times the camera's depth_scale)."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x3A7]))
    ref = rig.cameras[0]
    ref_from_world = invert_pose(ref.world_from_cam)
    cbi = target.corners_by_id()
    ids_all = np.array(sorted(cbi))
    pts_target = np.stack([cbi[i] for i in ids_all])  # (T, 4, 3)
    poses = []
    frames = {c.name: [] for c in rig.cameras}
    for k in range(n_frames):
        pos = np.array([0.0, 0.0, 1.2]) + rng.uniform(-volume_m / 2, volume_m / 2, 3)
        az = rng.uniform(0, 2 * np.pi)
        z_out = np.array([np.cos(az), np.sin(az), rng.uniform(-0.3, 0.3)])
        z_out /= np.linalg.norm(z_out)
        up = np.array([0.0, 0.0, 1.0])
        x = np.cross(up, z_out)
        x /= np.linalg.norm(x)
        y = np.cross(z_out, x)
        R = np.column_stack([x, y, z_out]) @ rodrigues(np.array([0, 0, rng.normal(0, 0.3)]))
        world_from_target = make_pose(R, pos)
        poses.append(world_from_target)
        pts_world = transform_points(world_from_target, pts_target.reshape(-1, 3)).reshape(-1, 4, 3)
        n_world = R[:, 2]
        for cam in rig.cameras:
            frames[cam.name].append(
                _view(
                    cam,
                    pts_world,
                    n_world,
                    ids_all,
                    k,
                    rng,
                    corner_sigma_px,
                    min_facing_cos,
                    frame_period_ns,
                    depth_k_per_m,
                )
            )
    obs = [
        CameraObservations(
            c.name, c.intrinsics, frames[c.name], serial=c.serial, n_frames_read=n_frames
        )
        for c in rig.cameras
    ]
    truth = MovingTruth(
        {c.name: ref_from_world @ c.world_from_cam for c in rig.cameras},
        [ref_from_world @ p for p in poses],
        ref.name,
    )
    return obs, truth


def _view(
    cam: SimCamera, pts_world, n_world, ids_all, k, rng, sigma, min_cos, period, depth_k=None
):
    K = cam.intrinsics.K
    cam_from_world = invert_pose(cam.world_from_cam)
    eye = cam.world_from_cam[:3, 3]
    keep_ids, keep_c = [], []
    for tid, c in zip(ids_all, pts_world, strict=True):
        v = eye - c.mean(axis=0)
        if n_world @ v < min_cos * np.linalg.norm(v):
            continue
        pc = transform_points(cam_from_world, c)
        if np.any(pc[:, 2] <= 0.1):
            continue
        uv = pinhole_pixels(K, pc)
        if np.any(uv < 0) or np.any(uv > [cam.intrinsics.width - 1, cam.intrinsics.height - 1]):
            continue
        keep_ids.append(int(tid))
        keep_c.append(uv + rng.normal(0, sigma, uv.shape))
    ids = np.array(keep_ids, dtype=int)
    corners = np.stack(keep_c) if keep_c else np.zeros((0, 4, 2))
    ts = cam.time_offset_ns + k * period
    depth = DepthSamples.empty()
    if depth_k is not None and keep_ids:
        g = np.linspace(0.15, 0.85, 6)
        unit = np.array([(a, b) for b in g for a in g])
        Kinv = np.linalg.inv(K)
        tl, ul, zl, dl = [], [], [], []
        by_id = {int(t): c for t, c in zip(ids_all, pts_world, strict=True)}
        for j, tid in enumerate(keep_ids):
            c = by_id[tid]
            pts = c[0] + unit[:, :1] * (c[1] - c[0]) + unit[:, 1:] * (c[3] - c[0])
            pc = transform_points(cam_from_world, pts)
            uv = np.rint(pinhole_pixels(K, pc))
            rays = np.column_stack([uv, np.ones(len(uv))]) @ Kinv.T
            n_c = cam_from_world[:3, :3] @ n_world
            p0 = transform_points(cam_from_world, c[:1])[0]
            z = (n_c @ p0) / (rays @ n_c)
            tl.append(np.full(len(z), tid))
            ul.append(uv)
            zl.append(cam.depth_scale * z + rng.normal(0, 1, len(z)) * depth_k * z**2)
            dl.append(np.full(len(z), j))
        z = np.concatenate(zl)
        depth = DepthSamples(
            np.concatenate(tl),
            np.concatenate(ul),
            z,
            np.full(len(z), 10.0, np.float32),
            np.concatenate(dl),
        )
    return FrameObservation(k, ts, ids, corners, depth)
