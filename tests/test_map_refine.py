"""Moving target with graph.refine_tag_poses (graph/map_refine.py): the per-tag factor's
analytic Jacobians against numerical ones, and a simulated cube whose tags are glued off their
map positions: the corrections recovered and the cameras honest with them, not without."""

from __future__ import annotations

import dataclasses

import gtsam
import numpy as np
import pytest
from numerical import numerical_jacobians

from extcal_graph.errors import ConfigError
from extcal_graph.geometry import pose_error
from extcal_graph.graph import keys, map_refine, motion
from extcal_graph.graph.build import GraphConfig
from extcal_graph.graph.consider import ConsiderConfig
from extcal_graph.graph.edges import view_edges
from extcal_graph.graph.motion import MotionConfig, ViewMotion
from extcal_graph.graph.moving import MovingConfig, calibrate_moving
from extcal_graph.graph.noise import NoiseConfig
from extcal_graph.markers.map import MarkerFace, MarkerMap, box_marker_map
from extcal_graph.report.moving_json import moving_json
from extcal_graph.sim.moving import ring_rig, simulate_moving_target

K = np.array([[900.0, 0, 640], [0, 900.0, 360], [0, 0, 1]])
CUBE = box_marker_map(box_size_m=0.2, tag_size_m=0.12)


@pytest.mark.parametrize("with_motion", [False, True])
def test_tag_factor_jacobians_match_numerical(with_motion):
    rng = np.random.default_rng(5)
    o_k = gtsam.Pose3(gtsam.Rot3.Rodrigues(*rng.normal(0, 0.3, 3)), rng.normal(0, 0.1, 3))
    o_n = o_k.compose(gtsam.Pose3(gtsam.Rot3.Rodrigues(0.02, -0.03, 0.01), [0.01, 0.0, -0.01]))
    cam_in_target = gtsam.Pose3(gtsam.Rot3.Rodrigues(2.5, 0.5, 0.3), np.array([0.3, 0.2, 1.2]))
    x = o_k.inverse().compose(cam_in_target)
    d = gtsam.Pose3(gtsam.Rot3.Rodrigues(0.01, 0.02, -0.01), np.array([0.002, -0.001, 0.003]))
    corners = CUBE.corners_by_id()
    T = cam_in_target.matrix()
    cam_from_target = np.linalg.inv(T)
    tid = next(t for t, c in corners.items() if (c @ cam_from_target[:3, :3].T)[:, 2].min() > 0)
    pc = corners[tid] @ cam_from_target[:3, :3].T + cam_from_target[:3, 3]
    uv = pc[:, :2] / pc[:, 2:] * 900.0 + [640, 360] + rng.normal(0, 0.3, (4, 2))
    rows = view_edges(np.array([tid]), uv[None], np.ones((1, 4), bool), corners, T, K)
    values = gtsam.Values()
    values.insert(keys.moving_target(3), o_k)
    values.insert(keys.world_from_cam(1), x)
    values.insert(keys.tag_pose(tid), d)
    if with_motion:
        vm = ViewMotion(epoch=3, neighbour=4, cam=1, time_ms=10.0, epoch_ms=0.0, neighbour_ms=33.3)
        values.insert(keys.moving_target(4), o_n)
        values.insert(keys.time_offset_ms(1), 4.0)
        base_keys = vm.factor_keys(keys.world_from_cam(1))

        def base(v):
            return motion.camera_in_target(v, keys.world_from_cam(1), vm)

        kinds = [(keys.moving_target(3), 6), (keys.world_from_cam(1), 6),
                 (keys.moving_target(4), 6), (keys.time_offset_ms(1), 1)]  # fmt: skip
    else:
        base_keys = [keys.moving_target(3), keys.world_from_cam(1)]
        base = map_refine.target_camera_pose(*base_keys)
        kinds = [(keys.moving_target(3), 6), (keys.world_from_cam(1), 6)]
    kinds.append((keys.tag_pose(tid), 6))
    factor = map_refine.tag_edge_factor(K, rows, np.full(len(rows), 0.3), 100.0, tid,
                                        base_keys, base)  # fmt: skip
    A = factor.linearize(values).jacobian()[0]
    analytic = np.split(A, np.cumsum([dim for _, dim in kinds])[:-1], axis=1)
    for a, n in zip(analytic, numerical_jacobians(factor, values, kinds), strict=True):
        assert np.allclose(a, n, rtol=1e-4, atol=1e-4 * np.abs(n).max()), a - n
    assert np.abs(analytic[-1]).max() > 1.0  # the tag's correction does move the prediction


def _misplaced(marker_map: MarkerMap, shifts_mm: dict[int, np.ndarray]) -> MarkerMap:
    """The map with some tags moved (the truth of a hand-built target)."""
    faces = []
    for f in marker_map.faces:
        c = f.corners_m.copy()
        for i, tid in enumerate(f.ids):
            if int(tid) in shifts_mm:
                c[i] = c[i] + shifts_mm[int(tid)] / 1e3
        faces.append(MarkerFace(f.name, f.ids, c))
    return dataclasses.replace(marker_map, faces=faces)


def test_misplaced_tags_recovered_and_cameras_honest_with_refinement():
    """A 200 mm cube with 120 mm tags, two of them glued 3 mm off (the truth), calibrated with
    the nominal map. Measured (seed 2, 4 cameras, 60 frames): without refinement the cameras are
    5.8-14.2 mm off at up to 5.6 sigma; with graph.refine_tag_poses (prior 3 mm, 0.5 deg) the two
    corrections come out at 2.53 and 2.58 mm and the untouched tags' at 0.66-0.77 mm (the prior
    on every tag is the gauge: part of the mean shift lands on all of them), the cameras within
    0.92 mm and 1.5 sigma."""
    ids = [int(t) for f in CUBE.faces for t in f.ids]
    shifts = {ids[0]: np.array([3.0, 0.0, 0.0]), ids[2]: np.array([0.0, 0.0, 3.0])}
    truth_map = _misplaced(CUBE, shifts)
    obs, truth = simulate_moving_target(truth_map, ring_rig(4, 2), 60, 2, corner_sigma_px=0.15)
    out = {}
    for refine in (False, True):
        graph = GraphConfig(refine_tag_poses=refine, tag_prior_sigma_mm=3.0,
                            tag_prior_sigma_deg=0.5)  # fmt: skip
        # the map held fixed (consider.map=fixed) against refined: what refinement buys
        cfg = MovingConfig(motion=MotionConfig(model="none"), graph=graph,
                           consider=ConsiderConfig(map="fixed"))  # fmt: skip
        res, rep = calibrate_moving(obs, CUBE, cfg)
        mm, z = [], []
        for c in res.cameras[1:]:
            T = truth.world_from_cam[c.name]
            mm.append(1e3 * pose_error(c.world_from_cam, T)[1])
            z.append(1e3 * np.abs(c.world_from_cam[:3, 3] - T[:3, 3]) / c.marginal.sigma_trans_mm)
        out[refine] = (np.array(mm), np.concatenate(z), rep)
        print("refine", refine, "mm", np.round(mm, 2), "max |z|", np.max(z).round(2))
    mm0, z0, rep0 = out[False]
    mm1, z1, rep1 = out[True]
    assert rep0.tag_corrections is None and "tag_corrections" not in moving_json(rep0)
    corr = rep1.tag_corrections
    print(corr)
    for tid in ids:
        t = corr[str(tid)]["trans_mm"]
        if tid in shifts:
            assert abs(t - 3.0) < 0.8, (tid, corr)
        else:
            assert t < 1.5, (tid, corr)
    assert z1.max() < 4.0 and mm1.max() < 0.5 * mm0.max(), (mm1, z1, mm0)
    assert z0.max() > 5.0, z0  # without the corrections the sigmas do not cover the error


def test_refine_needs_the_edge_model():
    with pytest.raises(ConfigError, match="noise.corner_model=edges"):
        map_refine.MapRefinement.create([0], 1.0, 0.2, "corners")
    obs, _ = simulate_moving_target(CUBE, ring_rig(3, 0), 10, 0)
    cfg = MovingConfig(graph=GraphConfig(refine_tag_poses=True),
                       noise=NoiseConfig(corner_model="corners"))  # fmt: skip
    with pytest.raises(ConfigError, match="graph.refine_tag_poses with target.moving"):
        calibrate_moving(obs, CUBE, cfg)
