"""The one graph builder (graph/build.py): rows on the static object (the world, 2-key fast path)
and the same rows on a target at a pose (the moving target's and the static tags' 3-key path)
describe the same measurements, so both graphs have the same error at corresponding values."""

from __future__ import annotations

import gtsam
import numpy as np

from extcal_graph.camera import PinholeIntrinsics
from extcal_graph.geometry import invert_pose, make_pose, project_points, transform_points
from extcal_graph.graph import keys
from extcal_graph.graph.build import WORLD, EdgeBlock, GraphRows, build_graph
from extcal_graph.graph.edges import view_edges
from extcal_graph.graph.factors import projection_noise
from extcal_graph.markers import box_marker_map, tag_viewing_cos


def _rot(rvec) -> np.ndarray:
    return gtsam.Rot3.Expmap(np.asarray(rvec, dtype=float)).matrix()


def _look_at(eye: np.ndarray) -> np.ndarray:
    """world_from_cam of a camera at `eye` looking at the origin (z forward, y down)."""
    z = -eye / np.linalg.norm(eye)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    return make_pose(np.column_stack([x, np.cross(z, x), z]), eye)


def _rows(on_target: bool):
    """One camera seeing three faces of the box (pixels with 0.5 px noise): the corners of one
    tag as reprojection rows, the other tags as one edge block; in the world or in a target's
    frame."""
    box = box_marker_map()
    K = PinholeIntrinsics(600.0, 600.0, 320.0, 240.0, 640, 480)
    world_from_cam = _look_at(np.array([1.3, 1.0, 0.9]))
    # the target's pose (target_from_world); on_target=False: the object is the world
    target_from_world = make_pose(_rot([0.3, -0.2, 0.5]), [0.2, -0.1, 0.4]) if on_target else None
    corners = box.corners_by_id()
    rng = np.random.default_rng(3)
    eye = world_from_cam[:3, 3]
    pts_world = {t: c for t, c in corners.items() if tag_viewing_cos(c, eye) > 0.2}
    px = {t: project_points(K.K, invert_pose(world_from_cam), c) + rng.normal(0, 0.5, (4, 2))
          for t, c in pts_world.items()}  # fmt: skip
    frame = (lambda p: p) if target_from_world is None else (
        lambda p: transform_points(target_from_world, p))  # fmt: skip
    pts = {t: frame(c) for t, c in pts_world.items()}
    o_key = WORLD if target_from_world is None else keys.moving_target(0)
    rows = GraphRows([K], {0: world_from_cam})
    if target_from_world is not None:
        rows.target_from_world[o_key] = target_from_world
    first, rest = sorted(pts)[0], sorted(pts)[1:]
    noise = projection_noise(0.5, 2.0)
    for c in range(4):
        rows.points[keys.map_point(c)] = pts[first][c]
        rows.reprojections.add(0, o_key, keys.map_point(c), px[first][c], noise)
    target_from_cam = world_from_cam if target_from_world is None else (
        target_from_world @ world_from_cam)  # fmt: skip
    e = view_edges(np.array(rest), np.stack([px[t] for t in rest]), np.ones((len(rest), 4), bool),
                   pts, target_from_cam, K.K)  # fmt: skip
    rows.edges.append(EdgeBlock(0, o_key, e, np.full(len(e), 0.4), 2.0, "huber"))
    return rows, len(rest)


def test_world_rows_and_target_rows_have_the_same_error():
    (world_rows, n_tags), (target_rows, _) = _rows(False), _rows(True)
    g_world, v_world = build_graph(world_rows)
    g_target, v_target = build_graph(target_rows)
    assert n_tags >= 1
    # 1 edge factor, 4 point priors, 4 reprojections each; the target graph's reprojections are
    # 3-key (target, camera, point), the world's 2-key (the fast path)
    assert g_world.size() == g_target.size() == 9
    x, o, p = keys.world_from_cam(0), keys.moving_target(0), keys.map_point(0)
    assert g_world.at(0).keys() == [x] and g_target.at(0).keys() == [o, x]
    assert g_world.at(5).keys() == [x, p] and g_target.at(5).keys() == [o, x, p]
    err_world, err_target = g_world.error(v_world), g_target.error(v_target)
    assert err_world > 1.0  # the 0.5 px noise is in (whitened error ~ n / 2)
    assert abs(err_world - err_target) < 1e-9 * err_world
    # the camera moved by 1 mm along its x axis changes both errors the same way
    moved_err = []
    for rows, graph, values in ((world_rows, g_world, v_world), (target_rows, g_target, v_target)):
        moved = gtsam.Values(values)
        T = rows.world_from_cam[0] @ make_pose(np.eye(3), [0.001, 0.0, 0.0])
        moved.update(keys.world_from_cam(0), gtsam.Pose3(T))
        moved_err.append(graph.error(moved))
    assert moved_err[0] > err_world
    assert abs(moved_err[0] - moved_err[1]) < 1e-9 * moved_err[0]
