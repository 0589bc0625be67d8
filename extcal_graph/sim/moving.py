"""Fast simulation of a hand-held target (board or wand) waved through a rig's shared view:
per frame a target pose, per camera the true corner projections plus independent pixel noise.
No rendering (the rendered simulator covers the detector); ground truth returned separately."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from extcal_graph.camera import PinholeIntrinsics, zed2i_1080p
from extcal_graph.geometry import (
    invert_pose,
    make_pose,
    pinhole_pixels,
    rodrigues,
    transform_points,
)
from extcal_graph.markers import MarkerFace, MarkerMap, tag_corners_on_face, tag_normal
from extcal_graph.observations import CameraObservations, DepthSamples, FrameObservation
from extcal_graph.sim.realism import IDEAL, Realism, stated_intrinsics_sigma, true_camera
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
    floor_up: np.ndarray | None = None  # with a floor: {x : floor_up . x = floor_offset_m} in
    floor_offset_m: float | None = None  # the world (the reference camera), floor_up upwards
    exposure_offset_ns: dict[str, int] = field(default_factory=dict)  # per camera: exposure =
    #   frame k's nominal time k * period + this (its recorded timestamp does not show it)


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
    floor: tuple[np.ndarray, float] | None = None,
    chessboard_sigma_px: float | None = None,
    realism: Realism = IDEAL,
    motion_hz: float | None = None,
    exposure_offset_ns: Mapping[str, int] | None = None,
) -> tuple[list[CameraObservations], MovingTruth]:
    """The target waved through the volume around (0, 0, 1.2): random position, its printed side
    turned towards a random azimuth (so different camera subsets see each frame). With
    depth_k_per_m, each view also carries depth samples on a 6 x 6 grid inside every seen tag
    (Z noise sigma = k z^2, fresh per frame, times the camera's depth_scale). With floor =
    (up, offset_m), the plane {x : up . x = offset_m} of the rig's world (up: unit, upwards):
    every camera also gets a full depth map (verify_depth_m) of its frame with the most tags,
    the floor and the target's tag area in it, same noise model (k = depth_k_per_m or 0.001).
    A map with ChArUco boards also yields their chessboard corners (FrameObservation
    chessboard_ids/_px, noise chessboard_sigma_px, default corner_sigma_px) in views that see
    tags, facing the camera and inside the image. A planar map whose printed side is not +z
    (OpenCV boards: -z) is turned so that its printed side takes the place of +z. realism
    (sim/realism.py): the cameras project through their true intrinsics (REAL: drawn as for
    the rendered session) while the observations carry the stated ones and the sigma they were
    drawn with.

    motion_hz: the target moves smoothly instead (`smooth_target_pose`: its position, tilt and
    roll oscillate at about this frequency, its printed side turns twice round the rig over the
    recording); frame k of a camera is exposed at k * frame_period_ns +
    exposure_offset_ns[camera] and sees the target at that time, while its timestamp stays
    time_offset_ns + k * frame_period_ns (an unrecorded exposure offset). truth.world_from_target
    holds the poses at the nominal times k * frame_period_ns."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x3A7]))
    ref = rig.cameras[0]
    ref_from_world = invert_pose(ref.world_from_cam)
    cbi = target.corners_by_id()
    ids_all = np.array(sorted(cbi))
    pts_target = np.stack([cbi[i] for i in ids_all])  # (T, 4, 3)
    chess = target.chessboard_points_by_id()
    chess_ids = np.array(sorted(chess), dtype=np.int64)
    chess_target = np.stack([chess[i] for i in chess_ids]) if chess else np.zeros((0, 3))
    chess_sigma = corner_sigma_px if chessboard_sigma_px is None else chessboard_sigma_px
    align = _printed_side_to_z(pts_target)
    offsets = {c.name: int((exposure_offset_ns or {}).get(c.name, 0)) for c in rig.cameras}
    if motion_hz is None and any(offsets.values()):
        raise ValueError("exposure_offset_ns needs a smooth motion (motion_hz)")
    smooth = None
    if motion_hz is not None:
        duration_s = n_frames * frame_period_ns / 1e9
        smooth = _smooth_trajectory(seed, float(motion_hz), duration_s, volume_m, align)
    poses = []
    frames = {c.name: [] for c in rig.cameras}
    true_cams = [true_camera(c, realism, seed, i) for i, c in enumerate(rig.cameras)]
    for k in range(n_frames):
        if smooth is not None:
            t_s = k * frame_period_ns / 1e9
            poses.append(smooth(t_s))
            for cam in true_cams:
                pose = smooth(t_s + offsets[cam.name] / 1e9)
                pts_world = transform_points(pose, pts_target.reshape(-1, 3)).reshape(-1, 4, 3)
                n_world = pose[:3, :3] @ (align.T[:, 2] if align is not None else np.eye(3)[:, 2])
                frames[cam.name].append(
                    _view(cam, pts_world, n_world, ids_all, k, rng, corner_sigma_px,
                          min_facing_cos, frame_period_ns, depth_k_per_m)
                )  # fmt: skip
                if len(chess_ids) and len(frames[cam.name][-1].ids):
                    _add_chessboard(
                        frames[cam.name][-1], cam, transform_points(pose, chess_target),
                        chess_ids, n_world, rng, chess_sigma, min_facing_cos,
                    )  # fmt: skip
            continue
        pos = np.array([0.0, 0.0, 1.2]) + rng.uniform(-volume_m / 2, volume_m / 2, 3)
        az = rng.uniform(0, 2 * np.pi)
        z_out = np.array([np.cos(az), np.sin(az), rng.uniform(-0.3, 0.3)])
        z_out /= np.linalg.norm(z_out)
        up = np.array([0.0, 0.0, 1.0])
        x = np.cross(up, z_out)
        x /= np.linalg.norm(x)
        y = np.cross(z_out, x)
        R = np.column_stack([x, y, z_out]) @ rodrigues(np.array([0, 0, rng.normal(0, 0.3)]))
        n_world = R[:, 2]  # the printed side faces z_out
        if align is not None:
            R = R @ align
        world_from_target = make_pose(R, pos)
        poses.append(world_from_target)
        pts_world = transform_points(world_from_target, pts_target.reshape(-1, 3)).reshape(-1, 4, 3)
        chess_world = transform_points(world_from_target, chess_target)
        for cam in true_cams:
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
            if len(chess_ids) and len(frames[cam.name][-1].ids):
                _add_chessboard(
                    frames[cam.name][-1], cam, chess_world, chess_ids, n_world, rng, chess_sigma,
                    min_facing_cos,
                )  # fmt: skip
    obs = [
        CameraObservations(
            c.name,
            c.intrinsics,
            frames[c.name],
            serial=c.serial,
            n_frames_read=n_frames,
            intrinsics_sigma=stated_intrinsics_sigma(c.intrinsics, realism),
        )
        for c in rig.cameras
    ]
    truth = MovingTruth(
        {c.name: ref_from_world @ c.world_from_cam for c in rig.cameras},
        [ref_from_world @ p for p in poses],
        ref.name,
        exposure_offset_ns=offsets,
    )
    if floor is not None:
        up_w, offset = np.asarray(floor[0], dtype=float), float(floor[1])
        k_m = depth_k_per_m if depth_k_per_m is not None else 0.001
        for cam, o in zip(true_cams, obs, strict=True):
            best = max(range(n_frames), key=lambda i: (len(o.frames[i].ids), -i))
            o.verify_frame_index = o.frames[best].frame_index
            o.verify_depth_m = _floor_depth_map(
                cam, up_w, offset, poses[best], pts_target, k_m, rng
            )
            o.verify_confidence = np.full(o.verify_depth_m.shape, 10.0, np.float32)
        truth.floor_up = ref_from_world[:3, :3] @ up_w
        truth.floor_offset_m = float(offset - up_w @ ref.world_from_cam[:3, 3])
    return obs, truth


def _smooth_trajectory(seed: int, hz: float, duration_s: float, volume_m: float, align):
    """world_from_target(t) of a smoothly waved target: position, tilt and roll as sums of
    two sinusoids near `hz` (random phases, seeded), the printed side's azimuth turning twice
    round the rig over duration_s."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x5E0]))
    f = hz * rng.uniform(0.7, 1.3, (5, 2))
    ph = rng.uniform(0, 2 * np.pi, (5, 2))
    az0 = rng.uniform(0, 2 * np.pi)
    w_az = 2 * 2 * np.pi / max(duration_s, 1e-9)

    def wave(i: int, t: float) -> float:
        return 0.5 * float(np.sum(np.sin(2 * np.pi * f[i] * t + ph[i])))

    def pose(t: float) -> np.ndarray:
        pos = np.array([0.0, 0.0, 1.2]) + volume_m / 2 * np.array([wave(i, t) for i in range(3)])
        az = az0 + w_az * t
        z_out = np.array([np.cos(az), np.sin(az), 0.3 * wave(3, t)])
        z_out /= np.linalg.norm(z_out)
        x = np.cross([0.0, 0.0, 1.0], z_out)
        x /= np.linalg.norm(x)
        y = np.cross(z_out, x)
        R = np.column_stack([x, y, z_out]) @ rodrigues(np.array([0, 0, 0.3 * wave(4, t)]))
        if align is not None:
            R = R @ align
        return make_pose(R, pos)

    return pose


def _floor_depth_map(cam: SimCamera, up_w, offset, world_from_target, pts_target, k, rng):
    """(H, W) float32 Z depth of the floor and the target's tag area (its corners' bounding
    rectangle in its best-fit plane), times depth_scale, plus N(0, k z^2); NaN where neither."""
    K = cam.intrinsics
    ru = ((np.arange(K.width) - K.cx) / K.fx)[None, :]  # ray (ru, rv, 1): its parameter is Z
    rv = ((np.arange(K.height) - K.cy) / K.fy)[:, None]

    def dot_ray(n):  # rays . n, spelled out (tall 3-wide matrix products are slow here)
        return ru * n[0] + rv * n[1] + n[2]

    R, eye = cam.world_from_cam[:3, :3], cam.world_from_cam[:3, 3]
    target_from_cam = invert_pose(world_from_target) @ cam.world_from_cam
    Rt, tt = target_from_cam[:3, :3], target_from_cam[:3, 3]
    pts = pts_target.reshape(-1, 3)
    c = pts.mean(axis=0)
    axes = np.linalg.svd(pts - c)[2]  # rows: in-plane, in-plane, normal (a planar target)
    ext = (pts - c) @ axes[:2].T
    with np.errstate(divide="ignore", invalid="ignore"):
        z = (offset - up_w @ eye) / dot_ray(R.T @ up_w)
        z[~(z > 0)] = np.inf
        zb = (axes[2] @ (c - tt)) / dot_ray(Rt.T @ axes[2])
        on = zb > 0
        for a, lo, hi in zip(axes[:2], ext.min(axis=0), ext.max(axis=0), strict=True):
            ca = Rt.T @ a  # in-plane coordinate of the ray's hit: zb (rays . ca) + a . (tt - c)
            s = zb * dot_ray(ca) + a @ (tt - c)
            on &= (s >= lo) & (s <= hi)
    z = np.where(on & (zb < z), zb, z)
    z = np.where(np.isfinite(z) & (z < 20.0), z, np.nan)
    noise = rng.standard_normal(z.shape, dtype=np.float32)
    return (cam.depth_scale * z + noise * (k * z * z)).astype(np.float32)


def _printed_side_to_z(pts_target: np.ndarray) -> np.ndarray | None:
    """Rotation taking +z to a planar map's common tag normal (printed side), or None when that
    normal is +z already or the tags do not share one."""
    normals = np.array([tag_normal(c) for c in pts_target])
    n = normals[0]
    if not np.allclose(normals, n, atol=1e-9) or n[2] > 1 - 1e-9:
        return None
    if n[2] < -1 + 1e-9:
        return np.diag([1.0, -1.0, -1.0])
    axis = np.cross([0.0, 0.0, 1.0], n)
    return rodrigues(axis / np.linalg.norm(axis) * np.arccos(np.clip(n[2], -1.0, 1.0)))


def _add_chessboard(obs, cam, pts_world, ids, n_world, rng, sigma, min_cos) -> None:
    """Chessboard corners of a view: facing the camera, in front of it and inside the image."""
    eye = cam.world_from_cam[:3, 3]
    v = eye - pts_world
    facing = v @ n_world >= min_cos * np.linalg.norm(v, axis=1)
    pc = transform_points(invert_pose(cam.world_from_cam), pts_world)
    front = pc[:, 2] > 0.1
    uv = pinhole_pixels(cam.intrinsics.K, np.where(front[:, None], pc, 1.0))
    size = np.array([cam.intrinsics.width - 1, cam.intrinsics.height - 1])
    ok = facing & front & np.all((uv >= 0) & (uv <= size), axis=1)
    obs.chessboard_ids = ids[ok]
    obs.chessboard_px = uv[ok] + rng.normal(0, sigma, (int(ok.sum()), 2))


def _view(
    cam: SimCamera, pts_world, n_world, ids_all, k, rng, sigma, min_cos, period, depth_k=None
):
    K = cam.intrinsics.K
    cam_from_world = invert_pose(cam.world_from_cam)
    eye = cam.world_from_cam[:3, 3]
    keep_ids, keep_c, keep_world = [], [], []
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
        keep_world.append(c)
    ids = np.array(keep_ids, dtype=int)
    corners = np.stack(keep_c) if keep_c else np.zeros((0, 4, 2))
    ts = cam.time_offset_ns + k * period
    depth = DepthSamples.empty()
    if depth_k is not None and keep_ids:
        g = np.linspace(0.15, 0.85, 6)
        unit = np.array([(a, b) for b in g for a in g])
        Kinv = np.linalg.inv(K)
        n_c = cam_from_world[:3, :3] @ n_world
        tl, ul, zl, dl = [], [], [], []
        for j, (tid, c) in enumerate(zip(keep_ids, keep_world, strict=True)):
            pts = c[0] + unit[:, :1] * (c[1] - c[0]) + unit[:, 1:] * (c[3] - c[0])
            pc = transform_points(cam_from_world, pts)
            uv = np.rint(pinhole_pixels(K, pc))
            rays = np.column_stack([uv, np.ones(len(uv))]) @ Kinv.T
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
