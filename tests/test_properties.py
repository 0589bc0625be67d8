"""Property-based tests (hypothesis) of the geometry helpers: pose composition and inversion,
covariance frame changes (checked against GTSAM's own retraction), corner ordering and the
pixel conventions."""

from __future__ import annotations

import os

import cv2
import gtsam
import numpy as np
from hypothesis import assume, example, given, settings
from hypothesis import strategies as st

from extcal_graph.camera import PinholeIntrinsics
from extcal_graph.geometry import (
    invert_pose,
    look_at,
    make_pose,
    pose_error,
    project_points,
    rodrigues,
    rotation_angle_deg,
    transform_points,
)
from extcal_graph.graph.build import pose3
from extcal_graph.graph.marginals import world_axis_sigmas
from extcal_graph.markers import MarkerFace, box_marker_map, tag_corners_on_face
from extcal_graph.undistort import distort_pixels, undistort_corners_px

# derandomized: the same examples on every run (CI must not flake); a wider random search is
# `EXTCAL_HYPOTHESIS_EXAMPLES=2000 pytest tests/test_properties.py` (random seeds then)
_N = int(os.environ.get("EXTCAL_HYPOTHESIS_EXAMPLES", "0"))
PROPS = settings(max_examples=_N or 60, derandomize=not _N, deadline=None)

finite = st.floats(-1.0, 1.0, allow_nan=False, allow_infinity=False)
vec3 = st.tuples(finite, finite, finite).map(np.array)


@st.composite
def rotvecs(draw, max_angle: float = np.pi - 1e-3) -> np.ndarray:
    axis = draw(vec3)
    assume(np.linalg.norm(axis) > 1e-3)
    angle = draw(st.floats(0.0, max_angle))
    return axis / np.linalg.norm(axis) * angle


@st.composite
def poses(draw) -> np.ndarray:
    t = draw(vec3) * 5.0
    return make_pose(rodrigues(draw(rotvecs())), t)


@st.composite
def unit_vectors(draw) -> np.ndarray:
    v = draw(vec3)
    assume(np.linalg.norm(v) > 0.1)
    return v / np.linalg.norm(v)


@st.composite
def spd6(draw) -> np.ndarray:
    """A random 6x6 covariance with realistic scales (rad^2 and m^2)."""
    a = np.array(draw(st.lists(finite, min_size=36, max_size=36))).reshape(6, 6)
    scales = np.array([1e-3] * 3 + [2e-3] * 3)
    return (a @ a.T + 0.1 * np.eye(6)) * np.outer(scales, scales)


# ----------------------------------------------------------------------------- poses


@PROPS
@given(poses(), poses(), st.lists(vec3, min_size=1, max_size=5))
def test_composition_inversion_and_point_transforms(a_from_b, b_from_c, points):
    pts = np.stack(points) * 3.0
    a_from_c = a_from_b @ b_from_c
    np.testing.assert_allclose(invert_pose(a_from_b) @ a_from_b, np.eye(4), atol=1e-12)
    np.testing.assert_allclose(invert_pose(invert_pose(a_from_b)), a_from_b, atol=1e-12)
    np.testing.assert_allclose(
        invert_pose(a_from_c), invert_pose(b_from_c) @ invert_pose(a_from_b), atol=1e-10
    )
    np.testing.assert_allclose(
        transform_points(a_from_c, pts),
        transform_points(a_from_b, transform_points(b_from_c, pts)),
        atol=1e-10,
    )
    np.testing.assert_allclose(
        transform_points(invert_pose(a_from_b), transform_points(a_from_b, pts)), pts, atol=1e-10
    )
    # the same algebra in GTSAM (the graph's poses)
    np.testing.assert_allclose(
        pose3(a_from_b).compose(pose3(b_from_c)).matrix(), a_from_c, atol=1e-10
    )
    np.testing.assert_allclose(
        pose3(a_from_b).inverse().matrix(), invert_pose(a_from_b), atol=1e-12
    )


@PROPS
@given(rotvecs())
def test_rodrigues_is_a_rotation_of_the_given_angle(rv):
    R = rodrigues(rv)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) > 0.999999
    np.testing.assert_allclose(R @ rv, rv, atol=1e-12)  # the axis is fixed
    assert abs(rotation_angle_deg(R) - np.degrees(np.linalg.norm(rv))) < 1e-6
    np.testing.assert_allclose(R, gtsam.Rot3.Expmap(rv).matrix(), atol=1e-12)
    np.testing.assert_allclose(R, cv2.Rodrigues(rv)[0], atol=1e-9)


@PROPS
@given(poses(), poses())
def test_pose_error_is_zero_for_equal_poses_and_symmetric(a, b):
    rot, trans = pose_error(a, a)
    assert rot < 1e-5 and trans < 1e-12
    r1, t1 = pose_error(a, b)
    r2, t2 = pose_error(b, a)
    assert abs(r1 - r2) < 1e-6 and abs(t1 - t2) < 1e-12
    # invariant to re-expressing both poses in another world
    w = b @ invert_pose(a)
    r3, _ = pose_error(w @ a, w @ b)
    assert abs(r1 - r3) < 1e-6


@PROPS
@given(vec3, vec3, unit_vectors())
def test_look_at_points_the_optical_axis_at_the_target(eye, target, up):
    eye, target = eye * 3.0, target * 3.0
    d = target - eye
    assume(np.linalg.norm(d) > 0.1)
    assume(np.linalg.norm(np.cross(d / np.linalg.norm(d), up)) > 0.05)
    T = look_at(eye, target, up)
    R = T[:3, :3]
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) > 0.999999
    np.testing.assert_allclose(R[:, 2], d / np.linalg.norm(d), atol=1e-12)
    assert abs(R[:, 0] @ up) < 1e-12  # no roll: image x is horizontal
    np.testing.assert_allclose(transform_points(invert_pose(T), target[None])[0, :2], 0, atol=1e-9)


# ----------------------------------------------------------------------------- covariances


def _world_jacobian(T: np.ndarray, eps: float = 1e-7) -> np.ndarray:
    """d(world rotation vector, world translation) / d(GTSAM tangent [w, v]) at T, numerically,
    through GTSAM's own retraction (the convention the marginal covariances are in)."""
    p = pose3(T)
    J = np.zeros((6, 6))
    for j in range(6):
        xi = np.zeros(6)
        xi[j] = eps
        plus, minus = p.retract(xi), p.retract(-xi)
        dR = plus.rotation().matrix() @ minus.rotation().matrix().T
        J[:3, j] = gtsam.Rot3.Logmap(gtsam.Rot3(dR)) / (2 * eps)
        J[3:, j] = (plus.translation() - minus.translation()) / (2 * eps)
    return J


@PROPS
@given(poses(), spd6())
def test_world_axis_sigmas_match_gtsam_retraction(world_from_cam, cov_body):
    sigma_rot_deg, sigma_trans_mm = world_axis_sigmas(world_from_cam, cov_body)
    J = _world_jacobian(world_from_cam)
    cov_world = J @ cov_body @ J.T
    np.testing.assert_allclose(
        sigma_rot_deg, np.degrees(np.sqrt(np.diag(cov_world)[:3])), rtol=1e-5
    )
    np.testing.assert_allclose(sigma_trans_mm, 1e3 * np.sqrt(np.diag(cov_world)[3:]), rtol=1e-5)


@PROPS
@given(poses(), poses(), spd6())
def test_changing_the_world_frame_rotates_the_world_sigmas(world_from_cam, new_from_world, cov):
    """realign_result keeps the body covariance; the world-axis sigmas follow the new axes:
    total variance is preserved and equals the new axes' projection of the old world
    covariance."""
    R = world_from_cam[:3, :3]
    W = new_from_world[:3, :3]
    s_rot, s_trans = world_axis_sigmas(world_from_cam, cov)
    n_rot, n_trans = world_axis_sigmas(new_from_world @ world_from_cam, cov)
    np.testing.assert_allclose(np.sum(n_trans**2), np.sum(s_trans**2), rtol=1e-9)
    np.testing.assert_allclose(np.sum(n_rot**2), np.sum(s_rot**2), rtol=1e-9)
    c_tt_world = R @ cov[3:, 3:] @ R.T
    np.testing.assert_allclose(n_trans, 1e3 * np.sqrt(np.diag(W @ c_tt_world @ W.T)), rtol=1e-9)


@PROPS
@given(poses(), st.floats(1e-8, 1e-4))
def test_isotropic_covariance_gives_equal_sigmas_in_any_frame(world_from_cam, var):
    s_rot, s_trans = world_axis_sigmas(world_from_cam, np.eye(6) * var)
    np.testing.assert_allclose(s_rot, np.degrees(np.sqrt(var)), rtol=1e-9)
    np.testing.assert_allclose(s_trans, 1e3 * np.sqrt(var), rtol=1e-9)


# ----------------------------------------------------------------------------- corner ordering


def _signed_area(uv: np.ndarray) -> float:
    """Shoelace area in image coordinates (y down): positive for TL, TR, BR, BL order."""
    x, y = uv[:, 0], uv[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


@PROPS
@given(unit_vectors(), unit_vectors(), st.floats(0.01, 1.0), vec3)
def test_tag_corners_form_the_documented_square(normal, up_guess, size, centre):
    up = up_guess - (up_guess @ normal) * normal
    assume(np.linalg.norm(up) > 0.1)
    up /= np.linalg.norm(up)
    c = tag_corners_on_face(centre, normal, up, size)
    sides = np.linalg.norm(np.roll(c, -1, axis=0) - c, axis=1)
    np.testing.assert_allclose(sides, size, rtol=1e-9)
    np.testing.assert_allclose(c.mean(axis=0), centre, atol=1e-12)
    np.testing.assert_allclose((c - centre) @ normal, 0.0, atol=1e-12)  # planar, on the face
    np.testing.assert_allclose(c[0] - c[3], size * up, atol=1e-12)  # BL -> TL is "up"
    np.testing.assert_allclose(MarkerFace("f", np.array([1]), c[None]).normal, normal, atol=1e-12)


@PROPS
@given(unit_vectors(), unit_vectors(), st.floats(0.5, 5.0), st.floats(-0.5, 0.5), finite)
def test_a_tag_seen_from_outside_projects_clockwise_and_mirrored_from_behind(
    normal, up_guess, distance, lateral, roll
):
    up = up_guess - (up_guess @ normal) * normal
    assume(np.linalg.norm(up) > 0.1)
    up /= np.linalg.norm(up)
    c = tag_corners_on_face(np.zeros(3), normal, up, 0.45)
    side = np.cross(up, normal)
    for sign in (1.0, -1.0):  # in front of the printed side, then behind it
        eye = sign * distance * normal + lateral * distance * side
        world_from_cam = look_at(eye, np.zeros(3), up) @ make_pose(
            rodrigues(np.array([0.0, 0.0, 3.0 * roll])), np.zeros(3)
        )
        uv = project_points(np.diag([1000.0, 1000.0, 1.0]), invert_pose(world_from_cam), c)
        area = _signed_area(uv)
        assert (area > 0) == (sign > 0), (sign, area)


@PROPS
@given(st.floats(0.05, 3.0), st.floats(0.05, 0.95))
def test_box_map_faces_point_outward_with_documented_ids_and_order(box, fraction):
    mm = box_marker_map(box, box * fraction)
    assert sorted(mm.ids.tolist()) == [21, 22, 23, 24, 25, 26]
    for f in mm.faces:
        n = f.normal
        assert n @ f.centre_m > 0.49 * box  # outward, on the face plane (half a side out)
        c = f.corners_m[0]
        np.testing.assert_allclose(np.linalg.norm(c[1] - c[0]), box * fraction, rtol=1e-9)
        assert _signed_area(project_points(np.eye(3), invert_pose(
            look_at(3 * box * n + 1e-3 * np.cross(n, [0.3, 0.5, 0.8]), f.centre_m,
                    np.array([0.3, 0.5, 0.8]))), c)) > 0  # fmt: skip


# ----------------------------------------------------------------------------- pixel conventions


@PROPS
@given(poses(), st.lists(vec3, min_size=1, max_size=6), st.floats(0.25, 4.0))
def test_projection_matches_opencv_and_scaling_keeps_pixel_centres(world_from_cam, pts, factor):
    intr = PinholeIntrinsics(width=1920, height=1080, fx=1066.0, fy=1070.0, cx=959.5, cy=539.5)
    cam_from_world = invert_pose(world_from_cam)
    pts_w = transform_points(world_from_cam, np.stack(pts) + np.array([0.0, 0.0, 3.0]))
    uv = project_points(intr.K, cam_from_world, pts_w)
    rvec = gtsam.Rot3.Logmap(gtsam.Rot3(cam_from_world[:3, :3]))  # cv2.Rodrigues: ~1e-7 near 0
    ref, _ = cv2.projectPoints(pts_w, rvec, cam_from_world[:3, 3], intr.K, np.zeros(5))
    np.testing.assert_allclose(uv, ref.reshape(-1, 2), atol=1e-6)
    # a pixel centre at integer coordinates: the same point at `factor` x the resolution
    uv_s = project_points(intr.scaled(factor).K, cam_from_world, pts_w)
    np.testing.assert_allclose(uv_s, (uv + 0.5) * factor - 0.5, atol=1e-6)


@PROPS
@given(
    st.floats(-0.25, 0.1), st.floats(-0.05, 0.05), st.floats(-2e-3, 2e-3), st.floats(-2e-3, 2e-3),
    st.lists(st.tuples(st.floats(200.0, 1720.0), st.floats(100.0, 980.0)), min_size=1,
             max_size=8),
)  # fmt: skip
def test_undistortion_round_trips(k1, k2, p1, p2, pixels):
    intr = PinholeIntrinsics(1920, 1080, 1066.0, 1066.0, 959.5, 539.5,
                             distortion=np.array([k1, k2, p1, p2, 0.0]))  # fmt: skip
    ideal = np.array(pixels, dtype=float)
    distorted = distort_pixels(ideal, intr)
    back = undistort_corners_px(distorted, intr)
    ok = np.all(np.isfinite(back), axis=1)
    assert ok.all()
    np.testing.assert_allclose(back, ideal, atol=1e-3)


# ----------------------------------------------------------------------------- single-tag pose


@PROPS
@given(st.sampled_from([21, 22, 23, 24, 25, 26]), st.floats(1.0, 4.0), vec3, finite)
@example(23, 2.0, np.array([0.0, 0.4, 0.0]), 0.0)  # IPPE on the top tag (z = 0.3, normal +z)
@example(26, 3.451129600088578, np.array([0.0, 0.9453125, 0.0]), 1.0)  # SQPnP, plane x = 0.3
@example(21, 1.0, np.zeros(3), 1.0)  # exactly fronto-parallel: IPPE gives NaN
def test_one_tag_alone_gives_the_true_initial_pose_on_every_face(tag_id, distance, jitter, roll):
    """Regression: OpenCV 5.1's IPPE and SQPnP miss the pose of a tag on an axis-aligned plane
    off the origin (the box's top tag for IPPE), IPPE gives NaN fronto-parallel."""
    from extcal_graph.graph.initialise import InitConfig, initialise_camera
    from extcal_graph.observations import CameraObservations, FrameObservation

    mm = box_marker_map()
    c = mm.corners_by_id()[tag_id]
    n = mm.face_of_id(tag_id).normal
    up = c[0] - c[3]
    eye = c.mean(axis=0) + distance * n + 0.3 * distance * (jitter - (jitter @ n) * n)
    world_from_cam = look_at(eye, c.mean(axis=0), up) @ make_pose(
        rodrigues(np.array([0.0, 0.0, roll])), np.zeros(3)
    )
    intr = PinholeIntrinsics(1920, 1080, 1066.0, 1066.0, 959.5, 539.5)
    uv = project_points(intr.K, invert_pose(world_from_cam), c)
    frames = [FrameObservation(k, k, np.array([tag_id]), uv[None].copy()) for k in range(3)]
    init = initialise_camera(CameraObservations("cam", intr, frames), mm.corners_by_id(),
                             InitConfig())  # fmt: skip
    assert init.ok and not init.reason, init.reason
    rot, trans = pose_error(init.world_from_cam, world_from_cam)
    assert trans < 1e-6 and rot < 1e-6
