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
from extcal_graph.errors import InputError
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
    # the omnidirectional (Mei) and other kalibr models are refused by name, with the fix
    p.write_text(KALIBR_EQUI_YAML.replace("camera_model: pinhole", "camera_model: omni"))
    with pytest.raises(InputError, match="omni") as err:
        read_cameras_yaml(p)
    assert "equidistant" in err.value.fix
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
