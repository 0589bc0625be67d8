"""Fast simulated observations without rendering: true corner projections plus a corner-error
model (systematic per corner + fresh per frame) and depth samples on the tag planes.

For speed benchmarks and many-seed statistics; the rendered simulator (render/session) is what
tests the detector. The error model mirrors what the rendered rig shows (docs/simulator.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from extcal_graph.geometry import edge_scale, invert_pose, project_points, tag_edges
from extcal_graph.markers import MarkerMap, tag_planes, tag_viewing_cos
from extcal_graph.observations import CameraObservations, DepthSamples, FrameObservation
from extcal_graph.sim.rig import RigSpec


@dataclass(frozen=True)
class ObservationNoise:
    corner_systematic_px: float = 0.12  # per corner and image axis at a 100 px edge
    corner_temporal_px: float = 0.06
    # edges: each tag edge is a fitted line with an offset and an angle error (sigma ~ L^-1/2
    # in the edge length L), the structure the rendered detector shows (docs/method.md);
    # corners: independent errors per corner and axis, whatever the tag's size in the image
    corner_error_model: str = "edges"
    depth_k_per_m: float = 0.001  # depth sigma = k z^2
    depth_static_fraction: float = 0.7  # share of the depth variance that repeats every frame
    depth_grid_n: int = 8
    confidence: float = 10.0
    min_facing_cos: float = 0.2  # a tag is seen when its normal faces the camera this much


def visible_tags(marker_map: MarkerMap, world_from_cam: np.ndarray, intr, min_cos: float) -> list:
    """Tags whose face looks at the camera and whose corners all project inside the image."""
    eye = world_from_cam[:3, 3]
    cam_from_world = invert_pose(world_from_cam)
    out = []
    for tid, c in marker_map.corners_by_id().items():
        if tag_viewing_cos(c, eye) < min_cos:
            continue
        uv = project_points(intr.K, cam_from_world, c)
        if np.all((uv >= 0) & (uv <= [intr.width - 1, intr.height - 1])):
            out.append(tid)
    return out


def corner_errors(
    rng: np.random.Generator, uv_px: np.ndarray, sigma_px: float, noise: ObservationNoise
) -> np.ndarray:
    """(4, 2) errors of one tag's corners (TL, TR, BR, BL), per `noise.corner_error_model`.

    edges: edge e from corner a to b (unit normal n_e, length L) gets an offset o_e and an
    end displacement d_e (angle x L / 2), sigmas sigma/2 and sigma*sqrt(3)/2 times
    (L / 100 px)^-1/2 (a line fitted to samples spread evenly along it); the corners then
    satisfy n_e . err_a = o_e - d_e and n_e . err_b = o_e + d_e."""
    if noise.corner_error_model == "corners":
        return rng.normal(0, sigma_px, (4, 2))
    n, length = tag_edges(uv_px)  # edge e runs from corner e to corner e + 1
    s = sigma_px * edge_scale(length)
    o = rng.normal(0, 1, 4) * s / 2
    d = rng.normal(0, 1, 4) * s * np.sqrt(3) / 2
    out = np.empty((4, 2))
    for c in range(4):
        e_in, e_out = (c - 1) % 4, c  # corner c ends edge c - 1 and starts edge c
        A = np.stack([n[e_in], n[e_out]])
        out[c] = np.linalg.solve(A, [o[e_in] + d[e_in], o[e_out] - d[e_out]])
    return out


def simulate_observations(
    marker_map: MarkerMap,
    rig: RigSpec,
    n_frames: int,
    noise: ObservationNoise,
    seed: int,
) -> list[CameraObservations]:
    rng = np.random.default_rng(seed)
    cbi = marker_map.corners_by_id()
    planes = tag_planes(cbi)
    out = []
    g = np.linspace(0.1, 0.9, noise.depth_grid_n)
    unit = np.array([(a, b) for b in g for a in g])
    for cam in rig.cameras:
        intr = cam.intrinsics
        K, Kinv = intr.K, np.linalg.inv(intr.K)
        T = cam.world_from_cam
        cfw = invert_pose(T)
        vis = visible_tags(marker_map, T, intr, noise.min_facing_cos)
        true_uv = {t: project_points(K, cfw, cbi[t]) for t in vis}
        bias = {t: corner_errors(rng, true_uv[t], noise.corner_systematic_px, noise) for t in vis}
        # depth pixels (fixed over frames), their true Z and the detection (position in vis)
        # they lie on
        d_tag, d_uv, d_z, d_det = [], [], [], []
        for j, t in enumerate(vis):
            c = cbi[t]
            pts = c[0] + unit[:, :1] * (c[1] - c[0]) + unit[:, 1:] * (c[3] - c[0])
            uv = np.rint(project_points(K, cfw, pts))
            rays = np.column_stack([uv, np.ones(len(uv))]) @ Kinv.T
            nw, d = planes[t]
            z = -(nw @ T[:3, 3] + d) / (rays @ (T[:3, :3].T @ nw))
            d_tag.append(np.full(len(uv), t))
            d_uv.append(uv)
            d_z.append(z)
            d_det.append(np.full(len(uv), j))
        d_tag = np.concatenate(d_tag) if vis else np.zeros(0, int)
        d_uv = np.concatenate(d_uv) if vis else np.zeros((0, 2))
        d_z = np.concatenate(d_z) if vis else np.zeros(0)
        det_index = np.concatenate(d_det) if vis else np.zeros(0, int)
        sig = noise.depth_k_per_m * d_z**2
        static = rng.normal(0, 1, len(d_z)) * sig * np.sqrt(noise.depth_static_fraction)
        frames = []
        for k in range(n_frames):
            ids = np.array(vis, dtype=int)
            corners = (
                np.stack(
                    [
                        true_uv[t]
                        + bias[t]
                        + corner_errors(rng, true_uv[t], noise.corner_temporal_px, noise)
                        for t in vis
                    ]
                )
                if vis
                else np.zeros((0, 4, 2))
            )
            temporal = rng.normal(0, 1, len(d_z)) * sig * np.sqrt(1 - noise.depth_static_fraction)
            z = cam.depth_scale * d_z + static + temporal
            depth = DepthSamples(
                d_tag.copy(),
                d_uv.copy(),
                z,
                np.full(len(z), noise.confidence, np.float32),
                det_index.copy(),
            )
            ts = cam.time_offset_ns + k * cam.frame_period_ns
            frames.append(FrameObservation(k, ts, ids, corners, depth))
        out.append(
            CameraObservations(cam.name, intr, frames, serial=cam.serial, n_frames_read=n_frames)
        )
    return out
