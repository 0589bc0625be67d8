"""The edge-line corner model (graph/edges.py): conventions, Jacobians, and what it buys."""

from dataclasses import replace

import gtsam
import numpy as np
import pytest

from extcal_graph.baselines.crlb import tangent_error
from extcal_graph.geometry import invert_pose, project_points
from extcal_graph.graph.calibrate import CalibrationConfig, calibrate_observations
from extcal_graph.graph.edges import (
    ANGLE,
    END,
    OFFSET,
    camera_edges,
    cauchy_sqrt,
    collect_edges,
    corner_scale2,
    edge_rows,
    tag_unit_rms,
)
from extcal_graph.graph.initialise import InitConfig, initialise_camera
from extcal_graph.graph.measurements import collect_corners
from extcal_graph.markers import box_marker_map
from extcal_graph.sim.observations import ObservationNoise, corner_errors, simulate_observations
from extcal_graph.sim.rig import default_rig

MAP = box_marker_map()


def _square_px(size: float = 160.0) -> np.ndarray:
    c = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]) * size + [500.0, 400.0]
    return c


def test_simulated_edge_errors_are_the_line_parameters_the_graph_reads():
    """sim.corner_errors draws offsets (sigma/2) and angle end displacements (sigma*sqrt(3)/2)
    per edge; EdgeMeasurements.residuals must read back exactly those laws, uncorrelated."""
    rng = np.random.default_rng(0)
    uv = _square_px(100.0)
    noise = ObservationNoise()
    errs = np.stack([corner_errors(rng, uv, 0.2, noise) for _ in range(20000)])
    off = np.zeros((len(errs), 4))
    ang = np.zeros((len(errs), 4))
    for e in range(4):
        a, b = e, (e + 1) % 4
        t = uv[b] - uv[a]
        n = np.array([-t[1], t[0]]) / np.linalg.norm(t)
        pa, pb = errs[:, a] @ n, errs[:, b] @ n
        off[:, e], ang[:, e] = (pa + pb) / 2, (pb - pa) / 2
    assert np.allclose(off.std(axis=0), 0.1, rtol=0.03)
    assert np.allclose(ang.std(axis=0), 0.2 * np.sqrt(3) / 2, rtol=0.03)
    corr = np.corrcoef(np.column_stack([off, ang]).T)
    assert np.abs(corr - np.eye(8)).max() < 0.03
    # adjacent corners along the shared edge's normal: (1 - 3) / (1 + 3) = -0.5
    n_top = np.array([0.0, 1.0])
    assert np.corrcoef(errs[:, 0] @ n_top, errs[:, 1] @ n_top)[0, 1] == pytest.approx(
        -0.5, abs=0.03
    )


def _one_camera():
    rig = default_rig(MAP, 1, 3)
    cam = rig.cameras[0]
    obs = simulate_observations(MAP, rig, 2, ObservationNoise(), 3)
    cbi = MAP.corners_by_id()
    init = initialise_camera(obs[0], cbi, InitConfig())
    corners = collect_corners(obs, [init], cbi)
    cam_from_world = invert_pose(init.world_from_cam)
    predicted = {
        (0, t): project_points(cam.intrinsics.K, cam_from_world, c) for t, c in cbi.items()
    }
    return cam, corners, predicted


def test_edge_rows_read_offsets_and_angles_from_corner_residuals():
    cam, corners, predicted = _one_camera()
    edges = collect_edges(corners, predicted)
    assert edges.covered.sum() >= 8 and len(edges) == 2 * int(edges.covered.sum())
    res = np.zeros((len(corners), 2))
    # move the two corners of one top edge by 0.3 px along its normal: offset 0.3, angle 0
    row = np.flatnonzero((edges.edge == 0) & (edges.kind == OFFSET))[0]
    a, b = edges.corner_a[row], edges.corner_b[row]
    res[a] = res[b] = 0.3 * edges.normal_px[row]
    r = edges.residuals(res)
    same = (edges.corner_a == a) & (edges.corner_b == b)
    assert r[same & (edges.kind == OFFSET)] == pytest.approx([0.3])
    assert r[same & (edges.kind == ANGLE)] == pytest.approx([0.0], abs=1e-12)
    # opposite moves: a pure angle
    res[a], res[b] = -0.2 * edges.normal_px[row], 0.2 * edges.normal_px[row]
    r = edges.residuals(res)
    assert r[same & (edges.kind == OFFSET)] == pytest.approx([0.0], abs=1e-12)
    assert r[same & (edges.kind == ANGLE)] == pytest.approx([0.2])


def test_edge_jacobian_matches_numerical_differentiation():
    cam, corners, predicted = _one_camera()
    edges = collect_edges(corners, predicted)
    rows, local = camera_edges(edges, corners, 0)
    la, lb = local.a, local.b
    args = (cam.intrinsics.K, local)
    T = cam.world_from_cam
    res0, J = edge_rows(T, *args)
    num = np.zeros_like(J)
    pose = gtsam.Pose3(T)
    for j in range(6):
        xi = np.zeros(6)
        xi[j] = 1e-6
        rp, _ = edge_rows(pose.retract(xi).matrix(), *args, want_jacobian=False)
        rm, _ = edge_rows(pose.retract(-xi).matrix(), *args, want_jacobian=False)
        num[:, j] = (rp - rm) / 2e-6
    assert np.abs(J - num).max() < 1e-4 * max(1.0, np.abs(num).max())
    # the residual matches a direct projection of the map corners
    uv = project_points(cam.intrinsics.K, invert_pose(T), local.points_m)
    r = local.uv_px - uv
    direct = np.where(
        edges.kind[rows] == OFFSET,
        0.5 * (np.sum(edges.normal_px[rows] * (r[la] + r[lb]), axis=1)),
        0.5 * (np.sum(edges.normal_px[rows] * (r[lb] - r[la]), axis=1)),
    )
    assert np.allclose(res0, direct, atol=1e-9)


def test_cauchy_sqrt_squares_to_the_cauchy_loss_and_has_its_derivative():
    e = np.linspace(-8, 8, 161)
    k = 2.0
    out, d = cauchy_sqrt(e, k)
    assert np.allclose(out**2, k**2 * np.log1p((e / k) ** 2))
    h = 1e-6
    num = (cauchy_sqrt(e + h, k)[0] - cauchy_sqrt(e - h, k)[0]) / (2 * h)
    ok = np.abs(e) > 1e-3
    assert np.allclose(d[ok], num[ok], rtol=1e-5)
    assert cauchy_sqrt(np.array([0.0]), k)[1][0] == 1.0


def _fast_rigs(n: int):
    return [(default_rig(MAP, 4, s), s) for s in range(n)]


def test_edge_model_is_more_accurate_and_honest_on_line_structured_corner_errors():
    """Fast-simulated rigs whose corner errors come from fitted edge lines (the structure of
    the rendered detector): the edge model beats the per-corner model on the truth and its
    NEES stays near chi-square(6)'s mean."""
    base = CalibrationConfig()
    corners_cfg = replace(base, noise=replace(base.noise, corner_model="corners"))
    err = {"edges": [], "corners": []}
    nees = []
    for rig, seed in _fast_rigs(10):
        obs = simulate_observations(MAP, rig, 10, ObservationNoise(), seed)
        for name, cfg in (("edges", base), ("corners", corners_cfg)):
            res = calibrate_observations(obs, MAP, cfg)
            for c in res.cameras:
                truth = rig.camera(c.name).world_from_cam
                err[name].append(np.linalg.norm(c.world_from_cam[:3, 3] - truth[:3, 3]) * 1e3)
                if name == "edges":
                    e = tangent_error(c.world_from_cam, truth)
                    nees.append(float(e @ np.linalg.solve(c.marginal.covariance, e)))
    rms = {k: float(np.sqrt(np.mean(np.square(v)))) for k, v in err.items()}
    assert rms["edges"] < 0.95 * rms["corners"], rms
    assert 3.0 < np.mean(nees) < 9.0, np.mean(nees)


def test_an_unrefined_corner_stays_per_corner_and_its_edges_keep_end_rows():
    cam, corners, predicted = _one_camera()
    first_tag = (corners.cam == 0) & (corners.frame == 0) & (corners.tag_id == corners.tag_id[0])
    k = np.flatnonzero(first_tag)[0]
    refined = corners.refined.copy()
    refined[k] = False
    edges = collect_edges(replace(corners, refined=refined), predicted)
    assert not edges.covered[k] and edges.covered[first_tag].sum() == 3
    rows = (edges.cam == 0) & (edges.frame == 0) & (edges.tag_id == corners.tag_id[0])
    # the two edges through the unrefined corner keep one END row each from their other corner
    assert sorted(edges.kind[rows].tolist()) == [OFFSET, OFFSET, ANGLE, ANGLE, END, END]
    assert k not in edges.corner_a[rows] and k not in edges.corner_b[rows]


def test_our_detector_on_rendered_frames_has_the_edge_line_structure():
    """The same check on the rendered simulator with our edge-fit detector (one seed)."""
    from extcal_graph.graph.edges import temporal_edge_correlation
    from extcal_graph.pipeline import PipelineConfig, observe
    from extcal_graph.sim import SimConfig, simulate_session

    sess = simulate_session(MAP, default_rig(MAP, 4, 0), SimConfig(n_frames=10, seed=0))
    r = temporal_edge_correlation(observe(sess.streams, PipelineConfig()))
    assert r.n_groups >= 10
    assert np.all(r.along_normal < -0.3), r.along_normal
    assert abs(r.control) < 0.15


def test_moving_edge_factor_jacobians_match_numerical_differentiation():
    """The per-view factor on (target_from_world, world_from_cam): GTSAM's linearisation
    against central differences of its error under each key's retraction."""
    from extcal_graph.graph.edges import make_edge_factor, view_edges
    from extcal_graph.sim.moving import grid_board_map, ring_rig, simulate_moving_target

    board = grid_board_map()
    obs, truth = simulate_moving_target(board, ring_rig(2, 0), 12, 0, 0.2)
    cam = obs[0]
    f = next(f for f in cam.frames if len(f.ids) >= 4)
    T_wc = truth.world_from_cam[cam.name]
    T_tw = invert_pose(truth.world_from_target[f.frame_index])
    keep = np.ones((len(f.ids), 4), bool)
    keep[0, 1] = False  # one missing corner: END rows too
    view = view_edges(f.ids, f.corners_px, keep, board.corners_by_id(), T_tw @ T_wc,
                      cam.intrinsics.K)  # fmt: skip
    assert (view.kind == END).sum() == 2
    O, X = gtsam.symbol("o", 0), gtsam.symbol("x", 0)
    factor = make_edge_factor(cam.intrinsics.K, view, 0.05 * view.scale, 1e6, X, O, "huber")
    values = gtsam.Values()
    values.insert(O, gtsam.Pose3(T_tw))
    values.insert(X, gtsam.Pose3(T_wc))
    A, b = factor.linearize(values).jacobian()
    for block, key in enumerate((O, X)):
        num = np.zeros((len(view), 6))
        for j in range(6):
            xi = np.zeros(6)
            xi[j] = 1e-7
            e = []
            for sign in (1, -1):
                v = gtsam.Values(values)
                v.update(key, values.atPose3(key).retract(sign * xi))
                e.append(factor.whitenedError(v))
            num[:, j] = (np.asarray(e[0]) - np.asarray(e[1])) / 2e-7
        assert np.allclose(A[:, 6 * block : 6 * block + 6], num, rtol=1e-4, atol=1e-3)


def test_corner_scale_and_tag_level_are_those_the_edge_errors_give():
    """corner_scale2: a corner's squared 2-D error scale where its two edges meet (large for a
    foreshortened tag's corners); tag_unit_rms: a tag's level in corner units. Both against
    the simulator's edge errors (sigma 0.2 px), corner by corner."""
    cam, corners, predicted = _one_camera()
    edges = collect_edges(corners, predicted)
    scale2 = corner_scale2(edges, len(corners))
    rng = np.random.default_rng(1)
    sigma, n = 0.2, 4000
    frame0 = np.flatnonzero(corners.frame == corners.frame.min())
    tags = sorted({int(t) for t in corners.tag_id[frame0]})
    assert len(tags) >= 2
    spread = []
    for t in tags:
        rows = [k for k in frame0 if corners.tag_id[k] == t]
        uv = predicted[(0, t)]
        errs = np.stack([corner_errors(rng, uv, sigma, ObservationNoise()) for _ in range(n)])
        for k in rows:
            measured = np.mean(np.sum(errs[:, corners.corner[k]] ** 2, axis=1)) / sigma**2
            assert scale2[k] == pytest.approx(measured, rel=0.08), (t, corners.corner[k])
            spread.append(scale2[k])
        # the tag's level from its edges: sigma x sqrt(2) whatever its foreshortening
        level = []
        every = np.flatnonzero(corners.tag_id == t)  # the tag in every frame: one draw each
        for _ in range(200):
            res = np.zeros((len(corners), 2))
            for f in np.unique(corners.frame[every]):
                k = every[corners.frame[every] == f]
                res[k] = corner_errors(rng, uv, sigma, ObservationNoise())[corners.corner[k]]
            level.append(tag_unit_rms(edges, res, 0)[t] ** 2)
        assert np.sqrt(np.mean(level)) == pytest.approx(sigma * np.sqrt(2), rel=0.15)
    assert max(spread) > 1.2 * min(spread)  # the tags differ: the test is not of one number
