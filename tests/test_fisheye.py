"""Fisheye (equidistant, Kannala-Brandt) lenses end to end (issue 16 item 9): the lens model,
its undistortion against OpenCV's fisheye module, the noise growth towards the edge, the
readers (camera.json, kalibr / TagSLAM cameras.yaml, ROS CameraInfo) on files laid out the way
their sources describe, and the simulator rendering through the model.

Sources of the fixtures' layout:
- kalibr: the kalibr wiki, "Supported models" (camera model `pinhole`, intrinsics [fu fv pu pv];
  distortion model `equidistant`, distortion_coeffs [k1 k2 k3 k4]); the numbers below are cam0 of
  a real `kalibr_calibrate_cameras --models pinhole-equi pinhole-equi` camchain (640x480) quoted
  in a public write-up, typed here as kalibr writes the file.
- ROS: sensor_msgs/distortion_models.h (ros/common_msgs): EQUIDISTANT = "equidistant"; the
  CameraInfo message built with rosbags' own ROS 1 typestore, D = [k1 k2 k3 k4].
- OpenCV: cv2.fisheye.projectPoints is the reference projection everywhere.
"""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from extcal_graph.camera import LENS_EQUIDISTANT, PinholeIntrinsics, fisheye_1080p
from extcal_graph.errors import ConfigError, InputError
from extcal_graph.sources.kalibr_yaml import read_cameras_yaml
from extcal_graph.undistort import (
    MAX_PINHOLE_ANGLE_DEG,
    directional_scale,
    distort_pixels,
    ideal_pinhole,
    undistort_corners_px,
    undistort_jacobians,
)

# cam0 of the real kalibr pinhole-equi camchain (see the module docstring)
KALIBR_EQUI_YAML = """\
cam0:
  cam_overlaps: [1]
  camera_model: pinhole
  distortion_coeffs: [0.2783471016021346, 0.6964790605940689, -1.7636165117280103,
    1.9185066948675424]
  distortion_model: equidistant
  intrinsics: [464.46660755800724, 465.36764628863784, 345.1018538803555, 229.48918054311704]
  resolution: [640, 480]
  rostopic: /left
"""
KALIBR_CAM0 = PinholeIntrinsics(
    640, 480, 464.46660755800724, 465.36764628863784, 345.1018538803555, 229.48918054311704,
    np.array([0.2783471016021346, 0.6964790605940689, -1.7636165117280103, 1.9185066948675424]),
    lens=LENS_EQUIDISTANT,
)  # fmt: skip


def _fisheye_project(intr: PinholeIntrinsics, rays: np.ndarray) -> np.ndarray:
    uv, _ = cv2.fisheye.projectPoints(
        np.asarray(rays, float).reshape(-1, 1, 3), np.zeros(3), np.zeros(3), intr.K,
        np.asarray(intr.distortion, float).reshape(4, 1),
    )  # fmt: skip
    return uv.reshape(-1, 2)


def _rays(max_deg: float, n: int = 400) -> np.ndarray:
    """Unit rays from the axis out to max_deg, spiralling around it."""
    th = np.radians(np.linspace(0.0, max_deg, n))
    ph = np.linspace(0.0, 40.0, n)
    return np.stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)], axis=1)


# ----------------------------------------------------------------------------- undistortion


@pytest.mark.parametrize("intr", [fisheye_1080p(), KALIBR_CAM0], ids=["sim1080p", "kalibr"])
def test_undistort_round_trips_through_cv2_fisheye_over_the_whole_field(intr):
    """Every pixel of a grid over the whole image (edges and corners included) undistorts, and
    cv2.fisheye.projectPoints of the ray sends it back within 0.01 px; pixels whose ray is beyond
    MAX_PINHOLE_ANGLE_DEG come back NaN, the others are kept."""
    u, v = np.meshgrid(
        np.linspace(-0.5, intr.width - 0.5, 97), np.linspace(-0.5, intr.height - 0.5, 61)
    )
    raw = np.stack([u, v], axis=-1).reshape(-1, 2)
    ideal = undistort_corners_px(raw, intr)
    xy = (ideal - [intr.cx, intr.cy]) / [intr.fx, intr.fy]
    ok = np.isfinite(ideal).all(axis=1)
    back = _fisheye_project(intr, np.column_stack([xy[ok], np.ones(ok.sum())]))
    miss = np.linalg.norm(back - raw[ok], axis=1)
    assert miss.max() < 0.01, miss.max()
    # which pixels are lost: exactly those beyond the angle limit (by the lens' own theta_d)
    k1, k2, k3, k4 = intr.distortion
    lim = np.radians(MAX_PINHOLE_ANGLE_DEG)
    theta_d_lim = lim * (1 + k1 * lim**2 + k2 * lim**4 + k3 * lim**6 + k4 * lim**8)
    r_d = np.hypot((raw[:, 0] - intr.cx) / intr.fx, (raw[:, 1] - intr.cy) / intr.fy)
    inside = r_d < theta_d_lim * 0.999
    assert ok[inside].all()
    assert not ok[r_d > theta_d_lim * 1.001].any()
    assert ok.mean() > 0.5


def test_undistort_sends_cv2_fisheye_projections_to_the_pinhole_image():
    """Rays out to 84 deg projected by cv2.fisheye.projectPoints undistort onto the ideal
    pinhole's projection K (x/z, y/z) of the same rays (to 1e-6 of the pinhole radius), and
    distort_pixels is its inverse."""
    intr = fisheye_1080p()
    rays = _rays(84.0)
    raw = _fisheye_project(intr, rays)
    ideal = undistort_corners_px(raw, intr)
    want = rays[:, :2] / rays[:, 2:] * [intr.fx, intr.fy] + [intr.cx, intr.cy]
    radius = np.linalg.norm(want - [intr.cx, intr.cy], axis=1)
    err = np.linalg.norm(ideal - want, axis=1)
    assert np.all(err <= 1e-6 * np.maximum(radius, 1.0)), err.max()
    np.testing.assert_allclose(distort_pixels(want, intr), raw, atol=1e-6)
    # the ideal camera is a plain pinhole; a zero-k equidistant lens is still a lens
    assert ideal_pinhole(intr).is_rectified and not intr.is_rectified
    zero_k = PinholeIntrinsics(100, 100, 50.0, 50.0, 49.5, 49.5, np.zeros(4), LENS_EQUIDISTANT)
    assert not zero_k.is_rectified


def test_undistortion_jacobian_is_the_f_theta_stretch():
    """For an ideal f-theta lens (k = 0) the ideal image stretches a raw error radially by
    sec^2(theta) and tangentially by tan(theta) / theta (analytic); undistort_jacobians and
    directional_scale give exactly that, and agree with finite differences of the undistortion
    on the real kalibr lens."""
    intr = PinholeIntrinsics(1920, 1080, 700.0, 700.0, 959.5, 539.5, np.zeros(4), LENS_EQUIDISTANT)
    th = np.radians([0.0, 20.0, 45.0, 60.0, 75.0])
    phi = np.radians(30.0)
    rays = np.stack([np.sin(th) * np.cos(phi), np.sin(th) * np.sin(phi), np.cos(th)], axis=1)
    ideal = undistort_corners_px(_fisheye_project(intr, rays), intr)
    J = undistort_jacobians(ideal, intr)
    radial = np.array([np.cos(phi), np.sin(phi)])
    tangential = np.array([-np.sin(phi), np.cos(phi)])
    want_rad = 1.0 / np.cos(th) ** 2
    want_tan = np.where(th > 0, np.tan(th) / np.where(th > 0, th, 1.0), 1.0)
    np.testing.assert_allclose(directional_scale(J, np.tile(radial, (5, 1))), want_rad, rtol=1e-6)
    np.testing.assert_allclose(
        directional_scale(J, np.tile(tangential, (5, 1))), want_tan, rtol=1e-6
    )
    assert want_rad[-1] > 14 and want_tan[-1] > 2.8  # 75 deg: the edge corners' errors grow

    raw = _fisheye_project(KALIBR_CAM0, _rays(70.0, 50))
    ideal = undistort_corners_px(raw, KALIBR_CAM0)
    J = undistort_jacobians(ideal, KALIBR_CAM0)
    h = 0.01
    cols = [
        (undistort_corners_px(raw + d, KALIBR_CAM0) - undistort_corners_px(raw - d, KALIBR_CAM0))
        / (2 * h)
        for d in (np.array([h, 0.0]), np.array([0.0, h]))
    ]
    J_fd = np.stack(cols, axis=-1)
    np.testing.assert_allclose(J, J_fd, rtol=1e-4, atol=1e-6)
    # rectified intrinsics: identity
    rect = ideal_pinhole(KALIBR_CAM0)
    np.testing.assert_array_equal(
        undistort_jacobians(ideal[:3], rect), np.tile(np.eye(2), (3, 1, 1))
    )


# ----------------------------------------------------------------------------- readers


def test_kalibr_camchain_with_equidistant_reads_as_the_fisheye_model(tmp_path):
    p = tmp_path / "camchain.yaml"
    p.write_text(KALIBR_EQUI_YAML)
    intr = read_cameras_yaml(p)["cam0"]
    assert intr.lens == LENS_EQUIDISTANT
    assert (intr.width, intr.height) == (640, 480)
    assert (intr.fx, intr.fy, intr.cx, intr.cy) == (
        KALIBR_CAM0.fx, KALIBR_CAM0.fy, KALIBR_CAM0.cx, KALIBR_CAM0.cy,
    )  # fmt: skip
    np.testing.assert_array_equal(intr.distortion, KALIBR_CAM0.distortion)
    # kalibr's short name, and the wrong number of coefficients
    p.write_text(
        KALIBR_EQUI_YAML.replace("distortion_model: equidistant", "distortion_model: equi")
    )
    assert read_cameras_yaml(p)["cam0"].lens == LENS_EQUIDISTANT
    p.write_text(KALIBR_EQUI_YAML.replace(",\n    1.9185066948675424]", "]"))
    with pytest.raises(InputError, match="distortion_coeffs") as err:
        read_cameras_yaml(p)
    assert err.value.path == p
    # kalibr's other camera models are refused by name, with the fix; omni with equidistant too
    p.write_text(KALIBR_EQUI_YAML.replace("camera_model: pinhole", "camera_model: ds"))
    with pytest.raises(InputError, match="camera_model 'ds'") as err:
        read_cameras_yaml(p)
    assert "equidistant" in err.value.fix
    p.write_text(
        KALIBR_EQUI_YAML.replace("camera_model: pinhole", "camera_model: omni").replace(
            "intrinsics: [", "intrinsics: [0.8, "
        )
    )
    with pytest.raises(InputError, match="omni takes distortion_model radtan"):
        read_cameras_yaml(p)
    p.write_text(KALIBR_EQUI_YAML.replace("distortion_model: equidistant", "distortion_model: fov"))
    with pytest.raises(InputError, match="'fov' is not supported"):
        read_cameras_yaml(p)


def _camera_json(tmp_path, **over) -> dict:
    from extcal_graph.sources.folder import read_camera_json

    data = {"model": "equidistant", "width": 1920, "height": 1080, "fx": 700.0, "fy": 700.0,
            "cx": 959.5, "cy": 539.5, "distortion": [-0.0073, 0.0446, -0.0419, 0.0078]}  # fmt: skip
    data.update(over)
    data = {k: v for k, v in data.items() if v is not None}
    p = tmp_path / "camera.json"
    p.write_text(json.dumps(data))
    return read_camera_json(p)[0]


def test_camera_json_model_equidistant(tmp_path):
    intr = _camera_json(tmp_path)
    assert intr.lens == LENS_EQUIDISTANT
    np.testing.assert_array_equal(intr.distortion, fisheye_1080p().distortion)
    assert intr.to_json() == fisheye_1080p().to_json()
    for over, message in (
        ({"distortion": [0.1, 0.0, 0.0, 0.0, 0.0]}, "expected 4 for model 'equidistant'"),
        ({"distortion": None}, 'needs "distortion"'),
        ({"model": "fisheye"}, "'fisheye' is not supported"),
        ({"model": "pinhole"}, "expected 5 for model 'pinhole'"),
    ):
        with pytest.raises(InputError, match=message) as err:
            _camera_json(tmp_path, **over)
        assert err.value.fix


def test_folder_writer_round_trips_an_equidistant_camera(tmp_path):
    from extcal_graph.sources.base import Frame, InMemoryStream
    from extcal_graph.sources.folder import FolderCameraStream, write_camera

    intr = fisheye_1080p().scaled(1 / 60)  # 32 x 18: a small image
    frame = Frame(0, 1_700_000_000_000_000_000, np.zeros((18, 32), np.uint8), None, None)
    folder = write_camera(tmp_path, InMemoryStream("fish", intr, [frame]))
    assert json.loads((folder / "camera.json").read_text())["model"] == "equidistant"
    back = FolderCameraStream(folder).intrinsics
    assert back.lens == LENS_EQUIDISTANT
    np.testing.assert_allclose(back.K, intr.K)
    np.testing.assert_array_equal(back.distortion, intr.distortion)


def _ros1_camera_info_bag(path, model: str, D: np.ndarray, intr: PinholeIntrinsics, tags):
    """A ROS 1 bag as a TagSLAM recording holds it: sensor_msgs/CameraInfo and
    apriltag_msgs/ApriltagArrayStamped (MIT detector) on /cam0/..., built with rosbags' own
    ROS 1 (noetic) typestore; `tags`: [(id, (4, 2) AprilTag-order corners)]."""
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    from extcal_graph.observations.detections import APRILTAG_MSG_DEFINITIONS

    store = get_typestore(Stores.ROS1_NOETIC)
    types: dict = {}
    for name, text in APRILTAG_MSG_DEFINITIONS.items():
        types.update(get_types_from_msg(text, name))
    store.register(types)
    T = store.types
    ns = 1_531_495_164_960_007_364
    stamp = T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)
    hdr = T["std_msgs/msg/Header"](seq=0, stamp=stamp, frame_id="cam0")
    roi = T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0,
                                                 do_rectify=False)  # fmt: skip
    info = T["sensor_msgs/msg/CameraInfo"](
        header=hdr, height=intr.height, width=intr.width, distortion_model=model,
        D=np.asarray(D, float), K=intr.K.reshape(-1), R=np.eye(3).reshape(-1),
        P=np.hstack([intr.K, np.zeros((3, 1))]).reshape(-1), binning_x=0, binning_y=0, roi=roi,
    )  # fmt: skip
    Pt = T["geometry_msgs/msg/Point"]
    arr = T["apriltag_msgs/msg/ApriltagArrayStamped"](
        header=hdr,
        apriltags=[
            T["apriltag_msgs/msg/Apriltag"](
                id=i,
                family="mit",
                hamming=0,
                border=1,
                bits=6,
                center=Pt(x=float(c[:, 0].mean()), y=float(c[:, 1].mean()), z=0.0),
                corners=[Pt(x=float(u), y=float(v), z=0.0) for u, v in c],
            )  # fmt: skip
            for i, c in tags
        ],
    )
    with Writer(path) as w:
        ci = w.add_connection("/cam0/camera_info", "sensor_msgs/msg/CameraInfo", typestore=store)
        ct = w.add_connection(
            "/cam0/tags", "apriltag_msgs/msg/ApriltagArrayStamped", typestore=store
        )
        w.write(ci, ns, store.serialize_ros1(info, info.__msgtype__))
        w.write(ct, ns + 5_000_000, store.serialize_ros1(arr, arr.__msgtype__))
    return path


def test_ros_camera_info_equidistant_undistorts_the_corners(tmp_path):
    """CameraInfo distortion_model "equidistant" (sensor_msgs/distortion_models.h) with 4 D
    terms: the corners of the bag are undistorted by the fisheye model into the ideal pinhole
    (checked against the pinhole projection of the rays cv2.fisheye.projectPoints made them
    from), and each corner carries its lens Jacobian."""
    from extcal_graph.observations.detections import detections_to_observations, read_apriltag_bag

    intr = fisheye_1080p()
    rays = np.array([[0.0, 0.0, 1.0], [0.9, 0.2, 1.0], [2.0, -0.6, 1.0], [-1.8, 1.1, 1.0]])
    pts = np.concatenate([r + np.array([[0, 0, 0], [0.05, 0, 0], [0.05, 0.05, 0], [0, 0.05, 0]])
                          for r in rays])  # fmt: skip
    raw = _fisheye_project(intr, pts).reshape(-1, 4, 2)
    tags = [(k, raw[k][[1, 0, 3, 2]]) for k in range(len(rays))]  # AprilTag p[j] order
    bag = _ros1_camera_info_bag(tmp_path / "fish.bag", "equidistant", intr.distortion, intr, tags)
    cams = read_apriltag_bag(bag)
    assert cams[0].intrinsics.lens == LENS_EQUIDISTANT
    np.testing.assert_array_equal(cams[0].intrinsics.distortion, intr.distortion)
    obs = detections_to_observations(cams)[0]
    assert obs.intrinsics.is_rectified
    f = obs.frames[0]
    want = pts[:, :2] / pts[:, 2:] * [intr.fx, intr.fy] + [intr.cx, intr.cy]
    np.testing.assert_allclose(f.corners_px.reshape(-1, 2), want, atol=1e-6)
    assert f.undistort_jacobian.shape == (4, 4, 2, 2)
    stretch = np.linalg.norm(f.undistort_jacobian, ord=2, axis=(2, 3)).max(axis=1)
    assert stretch[0] == pytest.approx(1.0, abs=0.01) and stretch[2] > 3.0  # 64 deg off-axis
    # a fisheye CameraInfo with 5 D terms is refused by name
    bad = _ros1_camera_info_bag(tmp_path / "bad.bag", "equidistant", np.zeros(5), intr, tags)
    with pytest.raises(InputError, match="'equidistant' with 5 coefficients"):
        read_apriltag_bag(bad, corners_image="raw")


# ----------------------------------------------------------------------------- noise


def test_edge_rows_carry_the_lens_stretch():
    """lens_edge_scale: without a Jacobian exactly edge_scale(L); an edge fitted in the raw image
    is shorter there (L_raw = L |J^-1 t|) and its normal error is stretched by |J^T n|."""
    from extcal_graph.geometry import edge_scale
    from extcal_graph.graph.edges import lens_edge_scale

    a, b = np.array([0, 0]), np.array([1, 1])
    normal = np.array([[1.0, 0.0], [0.0, 1.0]])  # a vertical edge, a horizontal edge
    length = np.array([120.0, 120.0])
    np.testing.assert_array_equal(lens_edge_scale(None, a, b, normal, length), edge_scale(length))
    J = np.tile(np.diag([3.0, 1.0]), (2, 1, 1))  # the ideal image stretched 3x along x
    got = lens_edge_scale(J, a, b, normal, length, 0.5)
    # vertical edge (normal x): raw length 120, normal error x3; horizontal edge (normal y):
    # raw length 40, normal error x1
    np.testing.assert_allclose(got, [3.0 * edge_scale(120.0), edge_scale(40.0)], rtol=1e-12)


def test_lens_projection_noise_whitens_in_raw_pixels():
    """lens_projection_noise: a corner row of the ideal image whitens an error J e (e a raw-image
    error) as the raw error e over sigma, whatever the stretch; without a Jacobian it is the
    isotropic projection_noise. (The moving target's per-corner rows and its static landmark
    tags use it, graph/moving.py.)"""
    from extcal_graph.graph.factors import lens_projection_noise, projection_noise

    J = np.array([[2.4, 0.3], [0.3, 1.3]])  # ~ the f-theta stretch 50 deg off-axis
    sigma = 0.25
    noise = lens_projection_noise(sigma, J, 1e9)  # Huber threshold far away: Gaussian
    for e_raw in ([0.5, 0.0], [0.0, 0.5], [0.3, -0.4]):
        w = noise.whiten(J @ np.array(e_raw))
        assert np.linalg.norm(w) == pytest.approx(np.linalg.norm(e_raw) / sigma, rel=1e-9)
    iso = lens_projection_noise(sigma, None, 1e9)
    ref = projection_noise(sigma, 1e9)
    np.testing.assert_allclose(iso.whiten(np.array([0.3, -0.4])), ref.whiten(np.array([0.3, -0.4])))


# ----------------------------------------------------------------------------- simulator


def test_renderer_casts_rays_through_the_fisheye_model():
    """The rendered depth at a pixel centre of a fisheye camera is the Z of the plane point that
    cv2.fisheye.projectPoints sends to that pixel centre (independent of the renderer's own
    Newton inversion), out to tags seen ~60 deg off the axis."""
    from scipy.optimize import least_squares

    from extcal_graph.geometry import make_pose, rodrigues
    from extcal_graph.markers import box_marker_map
    from extcal_graph.sim import RigSpec, SimConfig, simulate_session
    from extcal_graph.sim.rig import camera_looking_at

    intr = fisheye_1080p().scaled(0.5)
    mm = box_marker_map()
    cam = camera_looking_at("fish", [1.6, -1.2, 1.0], [0.0, 0.0, 0.0], intr)
    cam.world_from_cam = cam.world_from_cam @ make_pose(
        rodrigues(np.radians([0, 50, 0])), [0, 0, 0]
    )
    quiet = dict(depth_noise_static_k=0.0, depth_noise_temporal_k=0.0,
                 depth_outlier_fraction=0.0, depth_hole_fraction=0.0)  # fmt: skip
    session = simulate_session(mm, RigSpec([cam], floor_offset_m=-0.3), SimConfig(1, **quiet))
    depth = session.stream("fish").frame_list[0].depth_m
    cw = np.linalg.inv(cam.world_from_cam)
    rvec = cv2.Rodrigues(cw[:3, :3])[0]
    D = intr.distortion.reshape(4, 1)

    def project(X):
        return cv2.fisheye.projectPoints(X.reshape(1, 1, 3), rvec, cw[:3, 3], intr.K, D)[0].ravel()

    checked, off_axis = 0, []
    assert session.truth.corners_px["fish"]
    for marker_id in session.truth.corners_px["fish"]:
        c = mm.corners_by_id()[marker_id]
        origin, ex, ey = c[0], c[1] - c[0], c[3] - c[0]
        for a0, b0 in [(0.5, 0.5), (0.2, 0.3), (0.8, 0.7)]:
            u, v = np.round(project(origin + a0 * ex + b0 * ey)).astype(int)

            def resid(ab, u=u, v=v, origin=origin, ex=ex, ey=ey):
                return project(origin + ab[0] * ex + ab[1] * ey) - [u, v]

            ab = least_squares(resid, [a0, b0], xtol=1e-14, ftol=1e-14).x
            pc = cw[:3, :3] @ (origin + ab[0] * ex + ab[1] * ey) + cw[:3, 3]
            assert depth[v, u] == pytest.approx(float(pc[2]), rel=1e-5)
            off_axis.append(np.degrees(np.arccos(pc[2] / np.linalg.norm(pc))))
            checked += 1
    assert checked >= 6 and max(off_axis) > 45.0, (checked, max(off_axis))


def test_edge_fit_limits_its_shift_in_raw_pixels_on_a_fisheye():
    """The edge fit accepts a refined corner within `edge_max_shift_px` of the detector's start
    in the raw image. A fisheye's ideal image is stretched (~2.4x radially at 50 deg), so a start
    2.5 raw px off (within the limit) is 5-6 px off there: measured in the ideal image, the
    refinement was refused and the start kept (seed 4 of the fisheye rig: a SUBPIX corner 3.8 px
    off, unrefined). Rendered fisheye tags 45-60 deg off-axis, one start corner moved 2.5 px
    outwards: every corner refined, within 0.1 px of the truth."""
    from extcal_graph.detect.edges import refine_corners_edges
    from extcal_graph.detect.tags import cells_across, to_grey
    from extcal_graph.geometry import make_pose, rodrigues
    from extcal_graph.markers import box_marker_map
    from extcal_graph.pipeline import PipelineConfig
    from extcal_graph.sim import SimConfig, simulate_session
    from extcal_graph.sim.rig import default_rig

    intr = fisheye_1080p()
    mm = box_marker_map()
    rig = default_rig(mm, 1, 4)
    rig.cameras[0].intrinsics = intr
    rig.cameras[0].world_from_cam = rig.cameras[0].world_from_cam @ make_pose(
        rodrigues(np.radians([0.0, 50.0, 0.0])), np.zeros(3)
    )
    sess = simulate_session(mm, rig, SimConfig(1, seed=4, with_depth=False, supersample=9))
    name = rig.cameras[0].name
    grey = to_grey(sess.stream(name).frame_list[0].image)
    cfg = PipelineConfig().detect
    n_cells = cells_across(cfg.dictionary)
    centre = np.array([intr.cx, intr.cy])
    checked = 0
    for truth in sess.truth.corners_px[name].values():
        off_deg = np.degrees(np.linalg.norm(truth - centre, axis=1) / intr.fx)  # f-theta
        k = int(np.argmax(off_deg))
        if not 45.0 < off_deg[k] < 60.0:
            continue
        start = truth.copy()
        radial = (truth[k] - centre) / np.linalg.norm(truth[k] - centre)
        start[k] += 2.5 * radial
        res = refine_corners_edges(grey, start, n_cells, cfg, intrinsics=intr)
        assert res is not None and res.corner_refined.all(), res
        assert np.linalg.norm(res.corners_px - truth, axis=1).max() < 0.1
        checked += 1
    assert checked >= 2, checked


def test_sim_lens_key():
    from extcal_graph.cli import sim_lenses

    assert sim_lenses("pinhole", 3) == ["pinhole"] * 3
    assert sim_lenses(["pinhole", "equidistant"], 2) == ["pinhole", "equidistant"]
    with pytest.raises(ConfigError, match="'mei' is not a lens model") as err:
        sim_lenses("mei", 2)
    assert "equidistant" in err.value.fix
    with pytest.raises(ConfigError, match="lists 1 lenses for 2 cameras"):
        sim_lenses(["equidistant"], 2)


# ----------------------------------------------------------------------------- TagSLAM format

# An equidistant lens for the aviary cameras: the same K, these k1..k4 (the real set's lenses
# are plumb_bob; its corners are re-expressed through this model below).
AVIARY_EQUI_K = [0.05, -0.02, 0.01, -0.002]


def _aviary_as_fisheye(tmp_path):
    """The real TagSLAM test_4 detections re-expressed for an equidistant lens: each corner
    undistorted with the set's plumb_bob model into its ray, then projected by
    cv2.fisheye.projectPoints with the same K and AVIARY_EQUI_K; written as the set itself is, a
    ROS 1 bag of apriltag_msgs/ApriltagArrayStamped on the cameras' `tagtopic`s (rosbags' noetic
    typestore, AprilTag corner order, header stamps kept) and a kalibr/TagSLAM cameras.yaml
    with `distortion_model: equidistant`. Returns (bag, yaml, the plumb_bob detections)."""
    from real_data import TAGSLAM_TEST4
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    from extcal_graph.observations.detections import APRILTAG_MSG_DEFINITIONS, read_apriltag_bag
    from extcal_graph.sources.kalibr_yaml import read_cameras_yaml_entries

    plumb = read_apriltag_bag(
        TAGSLAM_TEST4 / "tag_detections.bag.bz2", TAGSLAM_TEST4 / "cameras.yaml"
    )
    entries = read_cameras_yaml_entries(TAGSLAM_TEST4 / "cameras.yaml")
    store = get_typestore(Stores.ROS1_NOETIC)
    types: dict = {}
    for name, text in APRILTAG_MSG_DEFINITIONS.items():
        types.update(get_types_from_msg(text, name))
    store.register(types)
    T = store.types
    Pt = T["geometry_msgs/msg/Point"]
    lines = []
    bag = tmp_path / "fisheye_tags.bag"
    with Writer(bag) as w:
        for cam in plumb:
            i = cam.intrinsics
            fish = PinholeIntrinsics(i.width, i.height, i.fx, i.fy, i.cx, i.cy,
                                     np.array(AVIARY_EQUI_K), LENS_EQUIDISTANT)  # fmt: skip
            topic = entries[cam.name].tag_topic
            lines += [
                f"{cam.name}:", "  camera_model: pinhole", "  distortion_model: equidistant",
                f"  distortion_coeffs: {AVIARY_EQUI_K}",
                f"  intrinsics: [{i.fx}, {i.fy}, {i.cx}, {i.cy}]",
                f"  resolution: [{i.width}, {i.height}]", f"  tagtopic: {topic}",
            ]  # fmt: skip
            conn = w.add_connection(
                topic, "apriltag_msgs/msg/ApriltagArrayStamped", typestore=store
            )
            for rec in cam.frames:
                ideal = undistort_corners_px(rec.corners_px, i).reshape(-1, 2)
                xy = (ideal - [i.cx, i.cy]) / [i.fx, i.fy]
                raw = _fisheye_project(fish, np.column_stack([xy, np.ones(len(xy))]))
                raw = raw.reshape(-1, 4, 2)[:, [1, 0, 3, 2]]  # our TL TR BR BL -> AprilTag p[j]
                ns = int(rec.timestamp_ns)
                stamp = T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)
                msg = T["apriltag_msgs/msg/ApriltagArrayStamped"](
                    header=T["std_msgs/msg/Header"](seq=0, stamp=stamp, frame_id=cam.name),
                    apriltags=[
                        T["apriltag_msgs/msg/Apriltag"](
                            id=int(tid),
                            family="mit",
                            hamming=0,
                            border=1,
                            bits=6,
                            center=Pt(x=float(c[:, 0].mean()), y=float(c[:, 1].mean()), z=0.0),
                            corners=[Pt(x=float(u), y=float(v), z=0.0) for u, v in c],
                        )  # fmt: skip
                        for tid, c in zip(rec.ids, raw, strict=True)
                    ],
                )
                w.write(conn, ns, store.serialize_ros1(msg, msg.__msgtype__))
    yml = tmp_path / "cameras.yaml"
    yml.write_text("\n".join(lines) + "\n")
    return bag, yml, plumb


@pytest.mark.slow
def test_tagslam_format_with_equidistant_runs_end_to_end(tmp_path, run_cli, capsys):
    """The TagSLAM-format inputs with `distortion_model: equidistant` read back into exactly the
    ideal-pinhole corners of the original plumb_bob set (1e-6 px), and the command calibrates
    them (target.moving with the wall tags, as docs/detections-input.md) to the tolerance the
    plumb_bob set meets against TagSLAM's reference (20 mm / 0.3 deg relative to cam0)."""
    from real_data import TAGSLAM_TEST4

    from extcal_graph.observations.detections import detections_to_observations, read_apriltag_bag
    from extcal_graph.observations.tagslam import read_tagslam_reference, relative_pose_differences

    bag, yml, plumb = _aviary_as_fisheye(tmp_path)
    fish = read_apriltag_bag(bag, yml)
    assert [c.name for c in fish] == [c.name for c in plumb]
    assert all(c.intrinsics.lens == LENS_EQUIDISTANT for c in fish)
    n = 0
    for a, b in zip(
        detections_to_observations(plumb), detections_to_observations(fish), strict=True
    ):
        for fa, fb in zip(a.frames, b.frames, strict=True):
            np.testing.assert_array_equal(fa.ids, fb.ids)
            np.testing.assert_allclose(fb.corners_px, fa.corners_px, atol=1e-6)
            n += fa.corners_px.size // 2
    assert n > 1000
    run = run_cli(
        tmp_path, "source=detections", f"source.path={bag}", f"source.intrinsics={yml}",
        f"markers.path={TAGSLAM_TEST4 / 'tagslam.yaml'}", "target.moving=true",
        "target.static_tag_size_m=0.12", capsys=capsys,
    )  # fmt: skip
    assert run.code in (0, 3), run.err[-2000:]  # 3: a gate failed (docs/exit-codes.md)
    out = json.loads(run.json.read_text())
    est = {k: np.array(v["world_from_cam"]) for k, v in out["cameras"].items()}
    ref = read_tagslam_reference(TAGSLAM_TEST4 / "reference.bag.bz2")
    diff = relative_pose_differences(est, ref.rig_from_cam, anchor="cam0")
    assert len(diff) == 8  # cam0 itself included (0 mm)
    for name, (mm, deg) in diff.items():
        assert mm < 20.0 and deg < 0.3, (name, mm, deg)


# ----------------------------------------------------------------------------- calibration

# Camera yaws away from the box (deg): the box lands 0, 25, 40 and 50 deg off the optical axis.
FISHEYE_YAWS_DEG = (0.0, 25.0, -40.0, 50.0)
FISHEYE_SEEDS = (1, 2, 3, 4)


FISHEYE_EXACT_SEEDS = (1, 2, 3, 4, 5, 6, 7, 8)


def _fisheye_rig_rows(
    seeds, modes=("lens", "flat"), supersample: int | None = None
) -> dict[str, list]:
    """Per seed and camera, (error mm, error deg, z_trans (3,), z_rot (3,)) with the lens
    model's noise growth ("lens") and without it ("flat": every undistort_jacobian dropped, all
    corners weighted as at the centre), the images rendered with supersample^2 anti-aliasing
    sub-samples per edge pixel (None: the simulator's default for the lens, 7 x 7)."""
    from extcal_graph.bench.harness import calibrate_and_compare, render_and_observe
    from extcal_graph.geometry import make_pose, rodrigues
    from extcal_graph.markers import box_marker_map
    from extcal_graph.pipeline import PipelineConfig
    from extcal_graph.sim.rig import default_rig

    rows: dict[str, list] = {m: [] for m in modes}
    for seed in seeds:
        mm = box_marker_map()
        rig = default_rig(mm, len(FISHEYE_YAWS_DEG), seed)
        for cam, yaw in zip(rig.cameras, FISHEYE_YAWS_DEG, strict=True):
            cam.intrinsics = fisheye_1080p()
            turn = make_pose(rodrigues(np.radians([0.0, yaw, 0.0])), np.zeros(3))
            cam.world_from_cam = cam.world_from_cam @ turn
        cfg = PipelineConfig()
        sess, obs = render_and_observe(
            mm, rig, 3, seed, cfg, (), realism="ideal", supersample=supersample
        )
        for mode in modes:
            if mode == "flat":
                for c in obs:
                    for f in c.frames:
                        f.undistort_jacobian = None
            _, _, cams = calibrate_and_compare(obs, mm, sess.truth.world_from_cam, cfg)
            for cmp in cams:
                c, e = cmp.camera, cmp.errors
                assert e is not None, (seed, c.name, c.failure)
                rows[mode].append((
                    e.trans_err_mm, e.rot_err_deg,
                    np.asarray(e.trans_err_axes_mm) / c.marginal.sigma_trans_mm,
                    np.asarray(e.rot_err_axes_deg) / c.marginal.sigma_rot_deg,
                ))  # fmt: skip
    return rows


@pytest.fixture(scope="module")
def fisheye_rows():
    """The rig at the pinhole's 3 x 3 anti-aliasing (the fisheye's default before it was chosen
    from the lens), seeds 1-4, both modes."""
    return _fisheye_rig_rows(FISHEYE_SEEDS, supersample=3)


@pytest.mark.slow
def test_simulated_fisheye_rig_within_1mm_and_0_02deg(fisheye_rows):
    """The rendered box seen by 4 equidistant fisheyes (camera.fisheye_1080p) up to 50 deg off
    their axes, 4 seeds: every camera within 1 mm / 0.02 deg (measured: max 0.75 mm /
    0.016 deg)."""
    rows = fisheye_rows["lens"]
    assert len(rows) == 16
    assert max(r[0] for r in rows) < 1.0
    assert max(r[1] for r in rows) < 0.02


@pytest.mark.slow
def test_fisheye_sigmas_honest_and_the_lens_noise_model_is_what_makes_them_so(fisheye_rows):
    """|error| / sigma over the 16 cameras at 3 x 3 anti-aliasing: per world axis
    RMS(z) below 1.75 with the lens model (measured 0.78-1.51; one camera, 40 deg off-axis, is
    off by 4.7 / 5.2 sigma on one axis each: the render's own systematic corner error, see
    test_fisheye_sigmas_honest_at_the_simulators_default_render), and pooled over the axes lower
    than with every corner weighted as at the centre (measured 1.11 / 1.09 against 1.21 / 1.20)."""
    zt = np.array([r[2] for r in fisheye_rows["lens"]])
    zr = np.array([r[3] for r in fisheye_rows["lens"]])
    for z in (zt, zr):
        assert np.all(np.sqrt(np.mean(z**2, axis=0)) < 1.75), np.sqrt(np.mean(z**2, axis=0))
    flat_t = np.array([r[2] for r in fisheye_rows["flat"]])
    flat_r = np.array([r[3] for r in fisheye_rows["flat"]])
    assert np.sqrt(np.mean(zt**2)) < np.sqrt(np.mean(flat_t**2))
    assert np.sqrt(np.mean(zr**2)) < np.sqrt(np.mean(flat_r**2))


@pytest.mark.slow
def test_fisheye_sigmas_honest_at_the_simulators_default_render():
    """The rig rendered at the simulator's default for an equidistant lens (7 x 7 anti-aliasing
    sub-samples per edge pixel, render.SUPERSAMPLE_BY_LENS), 8 seeds (32 cameras): every camera
    within 1 mm / 0.02 deg (measured 0.46 mm / 0.0087 deg), per world axis RMS(error / sigma)
    within 0.75-1.3 (measured 0.84-1.06, pooled 1.01 / 0.92) and no |error / sigma| beyond 3.5
    (measured 3.0). At 3 x 3 the renderer's box filter leaves a systematic error of 0.05-0.1 px
    on these (small, 9-15 px cell) tags' corners, the same in every frame of a static camera
    (measured p90 0.072-0.098 px against 0.023-0.046 px at 7 x 7): the sigmas cannot cover an
    image error that repeats (scripts/eval_fisheye_honesty.py, docs/simulator.md)."""
    rows = _fisheye_rig_rows(FISHEYE_EXACT_SEEDS, ("lens",))["lens"]
    assert len(rows) == 32
    assert max(r[0] for r in rows) < 1.0
    assert max(r[1] for r in rows) < 0.02
    for z in (np.array([r[2] for r in rows]), np.array([r[3] for r in rows])):
        rms = np.sqrt(np.mean(z**2, axis=0))
        assert np.all((rms > 0.75) & (rms < 1.3)), rms
        assert np.abs(z).max() < 3.5, np.abs(z).max()


def _moving_board_z(seeds: int, corner_model: str) -> dict[str, tuple[float, float]]:
    """A moving board (grid_board_map, 120 frames) seen by 5 fisheye_1080p cameras on a 1.5 m
    ring, turned 0 / 35 / -40 / 45 / -50 deg off it (corners 44 deg off-axis at the median, 62
    at p90): the simulator's exact ideal-pinhole corners plus a detector error drawn in the raw
    image (0.15 px per axis), stretched into the ideal image by each corner's Jacobian J. Per
    mode, the graph with the corners' J ("lens") or without ("flat"): (RMS translation error mm
    of the non-reference cameras, pooled RMS error / sigma)."""
    import dataclasses

    from extcal_graph.camera import LENS_PINHOLE
    from extcal_graph.geometry import make_pose, rodrigues
    from extcal_graph.graph.moving import MovingConfig, calibrate_moving
    from extcal_graph.graph.noise import NoiseConfig
    from extcal_graph.sim.moving import grid_board_map, ring_rig, simulate_moving_target

    fish = fisheye_1080p()
    pinhole = dataclasses.replace(fish, distortion=np.zeros(5), lens=LENS_PINHOLE)
    # the ideal image of the fisheye reaches far beyond its raw frame: simulate on a wider one
    shift = np.array([fish.width, fish.height], float)
    wide = dataclasses.replace(pinhole, width=3 * fish.width, height=3 * fish.height,
                               cx=fish.cx + shift[0], cy=fish.cy + shift[1])  # fmt: skip
    board = grid_board_map()
    out: dict[str, list] = {"lens": [], "flat": []}
    for seed in range(seeds):
        rig = ring_rig(5, seed, radius_m=1.5, intrinsics=wide)
        for cam, yaw in zip(rig.cameras, (0.0, 35.0, -40.0, 45.0, -50.0), strict=True):
            turn = make_pose(rodrigues(np.radians([0.0, yaw, 0.0])), np.zeros(3))
            cam.world_from_cam = cam.world_from_cam @ turn
        obs, truth = simulate_moving_target(board, rig, 120, seed, 0.0)
        rng = np.random.default_rng(100 + seed)
        for o in obs:
            o.intrinsics = pinhole
            for f in o.frames:
                f.corners_px = f.corners_px - shift
                J = undistort_jacobians(f.corners_px, fish)
                e_raw = rng.normal(0.0, 0.15, f.corners_px.shape)
                f.corners_px = f.corners_px + np.einsum("...ij,...j->...i", J, e_raw)
                f.undistort_jacobian = J
        for mode in ("lens", "flat"):
            if mode == "flat":
                for o in obs:
                    for f in o.frames:
                        f.undistort_jacobian = None
            cfg = MovingConfig(noise=NoiseConfig(corner_model=corner_model))
            res, _ = calibrate_moving(obs, board, cfg)
            for c in res.cameras[1:]:
                e = (c.world_from_cam[:3, 3] - truth.world_from_cam[c.name][:3, 3]) * 1e3
                out[mode].append((e, e / c.marginal.sigma_trans_mm))
    return {
        m: (
            float(np.sqrt(np.mean([np.sum(x[0] ** 2) for x in r]))),
            float(np.sqrt(np.mean(np.square([x[1] for x in r])))),
        )
        for m, r in out.items()
    }


@pytest.mark.slow
def test_moving_board_per_corner_rows_carry_the_lens_stretch():
    """noise.corner_model=corners on fisheye views (_moving_board_z, 10 seeds, 40 cameras):
    with the corners' lens Jacobians the sigmas are honest (pooled RMS error / sigma measured
    1.05) and the error lower (0.218 mm RMS) than with every corner weighted as at the centre
    (0.85: sigmas too large, the level inflated by the stretched corners; 0.234 mm)."""
    got = _moving_board_z(10, "corners")
    print(got)
    (err_lens, z_lens), (err_flat, z_flat) = got["lens"], got["flat"]
    assert 0.85 < z_lens < 1.2, z_lens
    assert z_flat < z_lens - 0.1, (z_flat, z_lens)
    assert err_lens < err_flat


def test_ros_camera_calibration_yaml_with_equidistant(tmp_path):
    """A ROS camera_calibration_parsers yaml (image_width / camera_matrix {rows, cols, data} /
    distortion_model / distortion_coefficients, as camera_calibration writes it) for a fisheye:
    `distortion_model: equidistant` with 4 coefficients reads as the fisheye model; 5 are
    refused with the file named."""
    from extcal_graph.sources.intrinsics_files import read_intrinsics_file

    i = KALIBR_CAM0
    text = f"""image_width: 640
image_height: 480
camera_name: left
camera_matrix:
  rows: 3
  cols: 3
  data: [{i.fx}, 0, {i.cx}, 0, {i.fy}, {i.cy}, 0, 0, 1]
distortion_model: equidistant
distortion_coefficients:
  rows: 1
  cols: 4
  data: {list(map(float, i.distortion))}
rectification_matrix:
  rows: 3
  cols: 3
  data: [1, 0, 0, 0, 1, 0, 0, 0, 1]
projection_matrix:
  rows: 3
  cols: 4
  data: [{i.fx}, 0, {i.cx}, 0, 0, {i.fy}, {i.cy}, 0, 0, 0, 1, 0]
"""
    p = tmp_path / "left.yaml"
    p.write_text(text)
    got = read_intrinsics_file(p)["left"]
    assert got.lens == LENS_EQUIDISTANT
    np.testing.assert_array_equal(got.distortion, i.distortion)
    np.testing.assert_allclose(got.K, i.K)
    p.write_text(text.replace("cols: 4\n  data: [", "cols: 5\n  data: [0.0, "))
    with pytest.raises(InputError, match="4 finite equidistant") as err:
        read_intrinsics_file(p)
    assert err.value.path == p


# cam0 of the kalibr wiki's "YAML formats" chain.yaml example (camera_model omni, radtan)
KALIBR_OMNI_YAML = """\
cam0:
  camera_model: omni
  distortion_coeffs: [-0.3524047797899213, 0.16207450943423096, 0.00036919741711283124,
    0.000988523976270618]
  distortion_model: radtan
  intrinsics: [0.671111239995445, 770.7765589675081, 770.5559465743702, 362.1635863019238,
    247.88842203540298]
  resolution: [752, 480]
  rostopic: /cam0/image_raw
"""


def test_kalibr_omni_reads_as_the_mei_model_and_undistorts_through_cv2_omnidir(tmp_path):
    """kalibr `camera_model: omni` (intrinsics [xi fu fv pu pv], radtan [k1 k2 r1 r2]) is the
    unified (Mei) model, lens "omni", distortion [k1 k2 p1 p2 xi]; its undistortion
    (cv2.omnidir.undistortPoints) round-trips through cv2.omnidir.projectPoints within 0.01 px
    over the whole image, and rays out to 80 deg land on their pinhole projection (same K)."""
    from extcal_graph.camera import LENS_OMNI

    p = tmp_path / "chain.yaml"
    p.write_text(KALIBR_OMNI_YAML)
    intr = read_cameras_yaml(p)["cam0"]
    assert intr.lens == LENS_OMNI and (intr.width, intr.height) == (752, 480)
    assert (intr.fx, intr.cy) == (770.7765589675081, 247.88842203540298)
    np.testing.assert_array_equal(
        intr.distortion,
        [-0.3524047797899213, 0.16207450943423096, 0.00036919741711283124, 0.000988523976270618,
         0.671111239995445],
    )  # fmt: skip
    xi, D = float(intr.distortion[4]), intr.distortion[:4].reshape(1, 4)

    def omni_project(rays):
        uv, _ = cv2.omnidir.projectPoints(
            np.asarray(rays, float).reshape(1, -1, 3), np.zeros(3), np.zeros(3), intr.K, xi, D
        )
        return uv.reshape(-1, 2)

    u, v = np.meshgrid(np.linspace(-0.5, 751.5, 77), np.linspace(-0.5, 479.5, 49))
    raw = np.stack([u, v], axis=-1).reshape(-1, 2)
    ideal = undistort_corners_px(raw, intr)
    ok = np.isfinite(ideal).all(axis=1)
    assert ok.all()  # measured: every grid pixel, round trip 2e-12 px
    xy = (ideal[ok] - [intr.cx, intr.cy]) / [intr.fx, intr.fy]
    back = omni_project(np.column_stack([xy, np.ones(len(xy))]))
    assert np.linalg.norm(back - raw[ok], axis=1).max() < 0.01
    rays = _rays(80.0, 200)
    got = undistort_corners_px(omni_project(rays), intr)
    want = rays[:, :2] / rays[:, 2:] * [intr.fx, intr.fy] + [intr.cx, intr.cy]
    fine = np.isfinite(got).all(axis=1)
    assert fine.all()
    np.testing.assert_allclose(got[fine], want[fine], rtol=1e-6, atol=1e-6)
    # the stretch is modelled as for any lens; the simulator does not draw this model
    assert np.all(np.isfinite(undistort_jacobians(got[fine][:5], intr)))
    from extcal_graph.cli import sim_lenses

    with pytest.raises(ConfigError, match="'omni' is not a lens model"):
        sim_lenses("omni", 1)
