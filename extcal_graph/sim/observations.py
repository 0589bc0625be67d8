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
from extcal_graph.sim.realism import (
    IDEAL,
    Realism,
    perturbed_marker_map,
    stated_intrinsics_sigma,
    true_camera,
)
from extcal_graph.sim.rig import RigSpec

_P_REALISM = 0x5EA1  # the realism draws' own stream: `ideal` sessions draw as before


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
    # Errors shared by many corners (0 = none; REAL_NOISE has the measured levels):
    camera_edge_bias_px: float = 0.0  # per camera: every edge moved outward by one N(0, s) draw
    view_shift_px: float = 0.0  # per view (camera and frame): all corners shifted, per axis


# The corner levels of `sim.realism=real` (docs/simulator.md, "Realism: the fit"): the per-edge
# systematic level reproduces the rendered realistic chain's corner RMS on the default rig
# (0.19-0.21 px, that of the real webcams); the per-camera edge bias is that chain's measured
# shrink (-0.064 +- 0.033 px: RMS 0.072); the per-view shift TagSLAM's shared per-view level
# (0.02-0.14 px per axis).
REAL_NOISE = ObservationNoise(
    corner_systematic_px=0.10,
    corner_temporal_px=0.03,
    camera_edge_bias_px=0.07,
    view_shift_px=0.05,
)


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


def outward_edge_shift(uv_px: np.ndarray, offset_px: float) -> np.ndarray:
    """(4, 2) corner moves that push every edge of a tag outward by offset_px (a tag seen too
    large; < 0: too small), the corners staying the intersections of the moved edges."""
    n, _ = tag_edges(uv_px)
    centre = uv_px.mean(axis=0)
    mids = 0.5 * (uv_px + np.roll(uv_px, -1, axis=0))
    n = n * np.sign(np.sum(n * (mids - centre), axis=1))[:, None]  # outward normals
    out = np.empty((4, 2))
    for c in range(4):
        A = np.stack([n[(c - 1) % 4], n[c]])
        out[c] = np.linalg.solve(A, [offset_px, offset_px])
    return out


def simulate_observations(
    marker_map: MarkerMap,
    rig: RigSpec,
    n_frames: int,
    noise: ObservationNoise,
    seed: int,
    realism: Realism = IDEAL,
) -> list[CameraObservations]:
    """Observations of `rig` looking at `marker_map`'s object, without rendering.

    realism (sim/realism.py): the cameras' true intrinsics and the tags' true placement, drawn
    as for the rendered session (REAL: 0.2 % focal, 1 px principal point, 0.5 mm / 0.1 deg per
    tag); the observations carry the stated intrinsics and the sigma the preset drew them
    with (`stated_intrinsics_sigma`), and depth is scaled by stated / true
    focal length (stereo Z = f B / d). Pair it with REAL_NOISE for the real detector's levels.
    """
    rng = np.random.default_rng(seed)
    extra = np.random.default_rng(np.random.SeedSequence([int(seed), _P_REALISM]))
    cbi = perturbed_marker_map(marker_map, realism, seed).corners_by_id()
    planes = tag_planes(cbi)
    out = []
    g = np.linspace(0.1, 0.9, noise.depth_grid_n)
    unit = np.array([(a, b) for b in g for a in g])
    for ci, cam in enumerate(rig.cameras):
        intr = cam.intrinsics  # stated: what the observations carry
        true_cam = true_camera(cam, realism, seed, ci)  # projects; its depth scale
        K, Kinv = true_cam.intrinsics.K, np.linalg.inv(true_cam.intrinsics.K)
        T = cam.world_from_cam
        cfw = invert_pose(T)
        vis = [t for t in visible_tags(marker_map, T, intr, noise.min_facing_cos) if t in cbi]
        true_uv = {t: project_points(K, cfw, cbi[t]) for t in vis}
        bias = {t: corner_errors(rng, true_uv[t], noise.corner_systematic_px, noise) for t in vis}
        if noise.camera_edge_bias_px > 0:
            shrink = noise.camera_edge_bias_px * extra.standard_normal()
            for t in vis:
                bias[t] = bias[t] + outward_edge_shift(true_uv[t], shrink)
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
            if noise.view_shift_px > 0:
                corners = corners + noise.view_shift_px * extra.standard_normal(2)
            temporal = rng.normal(0, 1, len(d_z)) * sig * np.sqrt(1 - noise.depth_static_fraction)
            z = true_cam.depth_scale * d_z + static + temporal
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
            CameraObservations(
                cam.name,
                intr,
                frames,
                serial=cam.serial,
                n_frames_read=n_frames,
                intrinsics_sigma=stated_intrinsics_sigma(intr, realism),
            )
        )
    return out
