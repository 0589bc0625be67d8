"""Detections as input: undistortion, cameras.yaml, apriltag bags (ROS 1 and 2), parquet, cache.

Every bag and file is generated here from a known tag pose, so corners and their order are
checked against an exact projection.
"""

from __future__ import annotations

import bz2
import os
from pathlib import Path

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from extcal_graph.camera import PinholeIntrinsics
from extcal_graph.errors import InputError, NoDataError
from extcal_graph.geometry import make_pose, project_points, rodrigues
from extcal_graph.observations.detections import (
    APRILTAG_MSG_DEFINITIONS,
    CameraDetections,
    DetectionRecord,
    camera_name_from_topic,
    decompressed_path,
    detections_to_observations,
    read_apriltag_bag,
    read_camera_info_bag,
    read_detections_parquet,
    write_detections_parquet,
)
from extcal_graph.observations.tagslam import tagslam_tag_corners_m
from extcal_graph.sources.kalibr_yaml import read_cameras_yaml, read_cameras_yaml_entries
from extcal_graph.undistort import distort_pixels, ideal_pinhole, undistort_corners_px

# cam0 of the TagSLAM aviary data set: strong barrel distortion (k1 = -0.2) at 1920x1200.
AVIARY_CAM0 = PinholeIntrinsics(
    width=1920,
    height=1200,
    fx=2165.856,
    fy=2163.656,
    cx=949.972,
    cy=613.130,
    distortion=np.array([-0.198866, 0.155338, 0.001388, -0.000423, 0.0]),
)
TAG_SIZE_M = 0.12


def _project_distorted(intr: PinholeIntrinsics, cam_from_obj: np.ndarray, pts: np.ndarray):
    rvec, _ = cv2.Rodrigues(cam_from_obj[:3, :3])
    uv, _ = cv2.projectPoints(pts, rvec, cam_from_obj[:3, 3], intr.K, intr.distortion)
    return uv.reshape(-1, 2)


def _tag_pose(u_frac: float, v_frac: float, depth_m: float, tilt: float) -> np.ndarray:
    """cam_from_tag of an upright tag facing the camera (tag +z towards it), tilted a little."""
    facing = np.diag([1.0, -1.0, -1.0])  # tag x = image right, tag y = image up
    R = rodrigues([tilt, -0.5 * tilt, 0.3 * tilt]) @ facing
    x = (u_frac - 0.5) * 1920 / AVIARY_CAM0.fx * depth_m
    y = (v_frac - 0.5) * 1200 / AVIARY_CAM0.fy * depth_m
    return make_pose(R, [x, y, depth_m])


def _detector_corners(intr: PinholeIntrinsics, cam_from_tag: np.ndarray) -> np.ndarray:
    """Distorted corners in the AprilTag detector's order: tag-frame (-s/2,-s/2), (s/2,-s/2), ..."""
    h = TAG_SIZE_M / 2
    pts = np.array([[-h, -h, 0], [h, -h, 0], [h, h, 0], [-h, h, 0]], dtype=float)
    return _project_distorted(intr, cam_from_tag, pts)


# ---------------------------------------------------------------------------------------------
# undistortion


def test_undistort_round_trip_against_projectpoints_with_distortion():
    rng = np.random.default_rng(3)
    pts_cam = np.column_stack(
        [rng.uniform(-0.45, 0.45, 400), rng.uniform(-0.3, 0.3, 400), np.ones(400)]
    ) * rng.uniform(1.0, 5.0, (400, 1))
    distorted = _project_distorted(AVIARY_CAM0, np.eye(4), pts_cam)
    inside = (distorted[:, 0] > 0) & (distorted[:, 0] < 1919) & (distorted[:, 1] > 0)
    inside &= distorted[:, 1] < 1199
    assert inside.sum() > 300
    sel = np.flatnonzero(inside)[:300]
    quads = distorted[sel].reshape(-1, 4, 2)  # (75, 4, 2): corners as the graph gets them
    ideal = project_points(AVIARY_CAM0.K, np.eye(4), pts_cam[sel]).reshape(-1, 4, 2)
    got = undistort_corners_px(quads, AVIARY_CAM0)
    assert got.shape == quads.shape
    assert np.abs(got - ideal).max() < 1e-3
    # distortion moves points near the image corners by tens of pixels: the test can tell
    assert np.abs(quads - ideal).max() > 20.0
    np.testing.assert_allclose(distort_pixels(got, AVIARY_CAM0), quads, atol=1e-6)


def test_undistort_iterates_to_convergence_and_flags_uninvertible_points():
    # aviary distortion on a wider lens (fx = 1066): OpenCV's default 5 iterations are not enough
    wide = PinholeIntrinsics(1920, 1080, 1066.0, 1066.0, 959.5, 539.5, AVIARY_CAM0.distortion)
    corner = np.array([[[0.0, 0.0]], [[1919.0, 1079.0]]])
    back = distort_pixels(undistort_corners_px(corner, wide), wide)
    assert np.abs(back - corner).max() < 1e-6
    default = cv2.undistortPoints(corner, wide.K, wide.distortion, P=wide.K)
    assert np.abs(distort_pixels(default.reshape(2, 1, 2), wide) - corner).max() > 0.1
    # past the radius where this polynomial folds back there is no inverse: NaN, not a guess
    folding = PinholeIntrinsics(
        1920, 1080, 1066.0, 1066.0, 959.5, 539.5, [-0.35, 0.15, 0, 0, -0.03]
    )
    out = undistort_corners_px(np.array([[0.0, 0.0], [959.5, 539.5]]), folding)
    assert np.isnan(out[0]).all() and np.allclose(out[1], [959.5, 539.5])


def test_undistort_rectified_and_empty_are_copies():
    rect = ideal_pinhole(AVIARY_CAM0)
    assert rect.is_rectified and rect.fx == AVIARY_CAM0.fx
    pts = np.array([[[10.0, 20.0], [30.0, 40.0], [50.0, 60.0], [70.0, 80.0]]])
    out = undistort_corners_px(pts, rect)
    np.testing.assert_array_equal(out, pts)
    assert out is not pts
    assert undistort_corners_px(np.zeros((0, 4, 2)), AVIARY_CAM0).shape == (0, 4, 2)
    with pytest.raises(ValueError, match="last axis"):
        undistort_corners_px(np.zeros((4, 3)), AVIARY_CAM0)


# ---------------------------------------------------------------------------------------------
# cameras.yaml

CAMERAS_YAML = """\
cam0:
  camera_model: pinhole
  distortion_coeffs: [-0.198866, 0.155338, 0.001388, -0.000423, 0.000000]
  distortion_model: plumb_bob
  intrinsics: [2165.856,  2163.656, 949.972, 613.130]
  resolution: [1920, 1200]
  rostopic: /cam_sync/cam0/image_raw
  tagtopic: /cam_sync/cam0/tags
left:
  camera_model: pinhole
  distortion_coeffs: [-0.28, 0.07, 0.0002, 0.00002]
  distortion_model: radtan
  intrinsics: [461.6, 460.3, 366.3, 249.6]
  resolution: [752, 480]
  rostopic: /cam1/image_raw
  T_cn_cnm1: [[1, 0, 0, 0.1], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]
"""


def test_read_cameras_yaml_tagslam_and_kalibr_layouts(tmp_path):
    p = tmp_path / "cameras.yaml"
    p.write_text(CAMERAS_YAML)
    intr = read_cameras_yaml(p)
    assert list(intr) == ["cam0", "left"]
    c0 = intr["cam0"]
    assert (c0.width, c0.height) == (1920, 1200)
    assert (c0.fx, c0.fy, c0.cx, c0.cy) == (2165.856, 2163.656, 949.972, 613.130)
    np.testing.assert_array_equal(c0.distortion, AVIARY_CAM0.distortion)
    # kalibr radtan has 4 coefficients: k3 = 0
    np.testing.assert_array_equal(intr["left"].distortion, [-0.28, 0.07, 0.0002, 0.00002, 0.0])
    entries = read_cameras_yaml_entries(p)
    assert entries["cam0"].tag_topic == "/cam_sync/cam0/tags"
    assert entries["left"].tag_topic is None
    assert entries["left"].image_topic == "/cam1/image_raw"


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (("distortion_model: radtan", "distortion_model: fov"), "fov"),
        (
            (
                "camera_model: pinhole\n  distortion_coeffs: [-0.28",
                "camera_model: omni\n  distortion_coeffs: [-0.28",
            ),
            "omni",
        ),
        (("intrinsics: [461.6, 460.3, 366.3, 249.6]", "intrinsics: [461.6, 460.3]"), "intrinsics"),
        (("  resolution: [752, 480]\n", ""), "resolution"),
        (("distortion_model: radtan", "distortion_model: none"), "non-zero"),
    ],
)
def test_read_cameras_yaml_rejects_unsupported_or_broken(tmp_path, change, message):
    p = tmp_path / "cameras.yaml"
    text = CAMERAS_YAML.replace(*change)
    assert text != CAMERAS_YAML
    p.write_text(text)
    with pytest.raises(InputError, match=message) as err:
        read_cameras_yaml(p)
    assert err.value.path == p and err.value.fix


def test_read_cameras_yaml_missing_and_invalid_file(tmp_path):
    with pytest.raises(InputError, match="cannot read"):
        read_cameras_yaml(tmp_path / "nope.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("cam0: [1, 2\n")
    with pytest.raises(InputError, match="YAML"):
        read_cameras_yaml(bad)


# ---------------------------------------------------------------------------------------------
# bags

# stamp (ns) -> {camera: [(tag id, cam_from_tag)]}; cam1 has an empty message at the 2nd stamp
# and no message at the 3rd.
STAMPS = [1_531_495_164_960_007_364, 1_531_495_165_460_007_364, 1_531_495_165_960_007_364]
SCENE = {
    STAMPS[0]: {
        "cam0": [(3, _tag_pose(0.3, 0.4, 2.0, 0.2)), (17, _tag_pose(0.05, 0.06, 2.5, -0.3))],
        "cam1": [(3, _tag_pose(0.6, 0.5, 3.0, 0.1))],
    },
    STAMPS[1]: {"cam0": [(3, _tag_pose(0.9, 0.9, 2.2, 0.4))], "cam1": []},
    STAMPS[2]: {"cam0": []},
}
CAM1 = PinholeIntrinsics(800, 600, 700.0, 701.0, 399.5, 299.5, np.array([0.1, -0.05, 0, 0, 0]))
INTR = {"cam0": AVIARY_CAM0, "cam1": CAM1}


def _ros1_store():
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC)
    types: dict = {}
    for name, text in APRILTAG_MSG_DEFINITIONS.items():
        types.update(get_types_from_msg(text, name))
    store.register(types)
    return store


def _time(store, ns: int):
    return store.types["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)


def _camera_info(store, ns: int, intr: PinholeIntrinsics, ros2: bool):
    T = store.types
    hdr = _header(store, ns, ros2)
    K = np.asarray(intr.K, float).reshape(-1)
    D = np.asarray(intr.distortion, float)
    R = np.eye(3).reshape(-1)
    P = np.hstack([intr.K, np.zeros((3, 1))]).reshape(-1)
    roi = T["sensor_msgs/msg/RegionOfInterest"](
        x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
    )
    fields = dict(
        header=hdr,
        height=intr.height,
        width=intr.width,
        distortion_model="plumb_bob",
        binning_x=0,
        binning_y=0,
        roi=roi,
    )
    names = ("d", "k", "r", "p") if ros2 else ("D", "K", "R", "P")
    fields.update(dict(zip(names, (D, K, R, P), strict=True)))
    return T["sensor_msgs/msg/CameraInfo"](**fields)


def _header(store, ns: int, ros2: bool):
    H = store.types["std_msgs/msg/Header"]
    if ros2:
        return H(stamp=_time(store, ns), frame_id="cam")
    return H(seq=0, stamp=_time(store, ns), frame_id="cam")


def _tag_array(store, ns: int, tags, intr, ros2: bool):
    T = store.types
    if ros2:
        Pt = T["apriltag_msgs/msg/Point"]
        dets = [
            T["apriltag_msgs/msg/AprilTagDetection"](
                family="36h11",
                id=i,
                hamming=0,
                goodness=0.0,
                decision_margin=50.0,
                centre=Pt(x=float(c[:, 0].mean()), y=float(c[:, 1].mean())),
                corners=[Pt(x=float(u), y=float(v)) for u, v in c],
                homography=np.zeros(9),
            )
            for i, c in ((i, _detector_corners(intr, pose)) for i, pose in tags)
        ]
        return T["apriltag_msgs/msg/AprilTagDetectionArray"](
            header=_header(store, ns, True), detections=dets
        )
    Pt = T["geometry_msgs/msg/Point"]
    tags_msg = [
        T["apriltag_msgs/msg/Apriltag"](
            id=i,
            family="mit",
            hamming=int(i == 17),
            border=1,
            bits=6,
            center=Pt(x=float(c[:, 0].mean()), y=float(c[:, 1].mean()), z=0.0),
            corners=[Pt(x=float(u), y=float(v), z=0.0) for u, v in c],
        )
        for i, c in ((i, _detector_corners(intr, pose)) for i, pose in tags)
    ]
    return T["apriltag_msgs/msg/ApriltagArrayStamped"](
        header=_header(store, ns, False), apriltags=tags_msg
    )


def _write_ros1_bag(path: Path, with_info: bool = True, topic_fmt: str = "/rig/{}/tags") -> Path:
    from rosbags.rosbag1 import Writer

    store = _ros1_store()
    with Writer(path) as w:
        conns = {
            c: w.add_connection(
                topic_fmt.format(c), "apriltag_msgs/msg/ApriltagArrayStamped", typestore=store
            )
            for c in INTR
        }
        if with_info:
            info = {
                c: w.add_connection(
                    f"/rig/{c}/camera_info", "sensor_msgs/msg/CameraInfo", typestore=store
                )
                for c in INTR
            }
            for c, intr in INTR.items():
                msg = _camera_info(store, STAMPS[0], intr, ros2=False)
                w.write(info[c], STAMPS[0], store.serialize_ros1(msg, msg.__msgtype__))
        for ns, per_cam in SCENE.items():
            for c, tags in per_cam.items():
                msg = _tag_array(store, ns, tags, INTR[c], ros2=False)
                # bag time a little later than the header stamp, as a recorder would
                w.write(conns[c], ns + 5_000_000, store.serialize_ros1(msg, msg.__msgtype__))
    return path


def _write_ros2_bag(path: Path) -> Path:
    from rosbags.rosbag2 import Writer

    from extcal_graph.observations.detections import apriltag_typestore

    store = apriltag_typestore()
    with Writer(path, version=8) as w:
        conns = {
            c: w.add_connection(
                f"/{c}/detections", "apriltag_msgs/msg/AprilTagDetectionArray", typestore=store
            )
            for c in INTR
        }
        info = {
            c: w.add_connection(f"/{c}/camera_info", "sensor_msgs/msg/CameraInfo", typestore=store)
            for c in INTR
        }
        for c, intr in INTR.items():
            msg = _camera_info(store, STAMPS[0], intr, ros2=True)
            w.write(info[c], STAMPS[0], store.serialize_cdr(msg, msg.__msgtype__))
        for ns, per_cam in SCENE.items():
            for c, tags in per_cam.items():
                msg = _tag_array(store, ns, tags, INTR[c], ros2=True)
                w.write(conns[c], ns, store.serialize_cdr(msg, msg.__msgtype__))
    return path


def _expected_opencv_corners(intr, pose) -> np.ndarray:
    """Our order TL, TR, BR, BL: the projection of tagslam_tag_corners_m (independent path)."""
    return _project_distorted(intr, pose, tagslam_tag_corners_m(TAG_SIZE_M))


def _check_against_scene(cams: list[CameraDetections]) -> None:
    assert [c.name for c in cams] == ["cam0", "cam1"]
    by = {c.name: c for c in cams}
    assert [f.frame_index for f in by["cam0"].frames] == [0, 1, 2]
    assert [f.frame_index for f in by["cam1"].frames] == [0, 1]
    for cam in cams:
        for rec in cam.frames:
            assert rec.timestamp_ns == STAMPS[rec.frame_index]  # header stamp, not bag time
            tags = SCENE[rec.timestamp_ns][cam.name]
            assert rec.ids.tolist() == [i for i, _ in tags]
            assert rec.corners_px.shape == (len(tags), 4, 2)
            for k, (_, pose) in enumerate(tags):
                want = _expected_opencv_corners(cam.intrinsics, pose)
                np.testing.assert_allclose(rec.corners_px[k], want, atol=1e-9)
    # the message's corners, relabelled: our TL, TR, BR, BL are AprilTag corners 1, 0, 3, 2
    rec = by["cam0"].frames[0]
    raw = _detector_corners(AVIARY_CAM0, SCENE[STAMPS[0]]["cam0"][0][1])
    np.testing.assert_allclose(rec.corners_px[0], raw[[1, 0, 3, 2]], atol=1e-9)
    # a tag upright for the AprilTag detector is upside down for OpenCV's labels (measured on
    # OpenCV 5.1): TL lands bottom-right in the image, BR top-left; still clockwise on screen
    tl, tr, br, bl = rec.corners_px[0]
    assert tl[0] > tr[0] and tl[1] > bl[1] and br[0] < bl[0] and br[1] < tr[1]
    e1, e2 = tr - tl, bl - tl
    assert e1[0] * e2[1] - e1[1] * e2[0] > 0  # TL->TR x TL->BL > 0: clockwise with y down


def test_read_ros1_bag_with_camera_info(tmp_path):
    bag = _write_ros1_bag(tmp_path / "det.bag")
    cams = read_apriltag_bag(bag)  # intrinsics from CameraInfo in the same bag
    _check_against_scene(cams)
    for c in cams:
        np.testing.assert_allclose(c.intrinsics.K, INTR[c.name].K)
        np.testing.assert_allclose(c.intrinsics.distortion, INTR[c.name].distortion)
        assert c.topic == f"/rig/{c.name}/tags"
    info = read_camera_info_bag(bag)
    assert sorted(info) == ["cam0", "cam1"]
    # hamming filter drops tag 17 (hamming 1 in this bag)
    strict = read_apriltag_bag(bag, max_hamming=0)
    assert strict[0].frames[0].ids.tolist() == [3]
    # another labelling convention can be asked for explicitly
    reversed_ = read_apriltag_bag(bag, corner_map=(3, 2, 1, 0))
    raw = _detector_corners(AVIARY_CAM0, SCENE[STAMPS[0]]["cam0"][0][1])
    np.testing.assert_allclose(reversed_[0].frames[0].corners_px[0], raw[::-1], atol=1e-9)
    with pytest.raises(ValueError, match="permutation"):
        read_apriltag_bag(bag, corner_map=(0, 0, 1, 2))


def test_read_ros2_bag_apriltag_detection_array(tmp_path):
    """This bag's corners are distorted raw-image pixels, so `corners_image="raw"` (K + D); the
    default for AprilTagDetectionArray is the rectified image (P, christianrauch/apriltag_ros
    subscribes image_rect)."""
    bag = _write_ros2_bag(tmp_path / "det_ros2")
    cams = read_apriltag_bag(bag, corners_image="raw")
    _check_against_scene(cams)
    np.testing.assert_allclose(cams[1].intrinsics.distortion, CAM1.distortion)
    default = read_apriltag_bag(bag)
    assert all(c.intrinsics.is_rectified for c in default)
    np.testing.assert_array_equal(default[1].intrinsics.K, CAM1.K)  # P = [K | 0] here


def test_read_bag_with_cameras_yaml_and_topic_mapping(tmp_path):
    bag = _write_ros1_bag(tmp_path / "det.bag", with_info=False, topic_fmt="/{}_tags")
    # default naming from "/cam0_tags" (no namespace) is the whole leaf: cam0_tags
    assert camera_name_from_topic("/cam0_tags") == "cam0_tags"
    assert camera_name_from_topic("/cam_sync/cam0/tags") == "cam0"
    with pytest.raises(InputError, match="no intrinsics for camera"):
        read_apriltag_bag(bag, dict(INTR))
    mapping = {"/cam0_tags": "cam0", "/cam1_tags": "cam1"}
    cams = read_apriltag_bag(bag, dict(INTR), topic_to_camera=mapping)
    _check_against_scene(cams)
    # only the listed topics are read
    only0 = read_apriltag_bag(bag, dict(INTR), topic_to_camera={"/cam0_tags": "cam0"})
    assert [c.name for c in only0] == ["cam0"]
    with pytest.raises(InputError, match="same camera name"):
        read_apriltag_bag(bag, dict(INTR), topic_to_camera={"/cam0_tags": "a", "/cam1_tags": "a"})
    with pytest.raises(InputError, match="no detection messages"):
        read_apriltag_bag(bag, dict(INTR), topic_to_camera={"/nope": "cam0"})
    # cameras.yaml `tagtopic` names the topics
    yml = tmp_path / "cameras.yaml"
    yml.write_text(
        "".join(
            f"{name}:\n  camera_model: pinhole\n  distortion_model: plumb_bob\n"
            f"  distortion_coeffs: {list(map(float, i.distortion))}\n"
            f"  intrinsics: [{i.fx}, {i.fy}, {i.cx}, {i.cy}]\n"
            f"  resolution: [{i.width}, {i.height}]\n  tagtopic: /{src}_tags\n"
            for name, src, i in (("cam0", "cam0", AVIARY_CAM0), ("cam1", "cam1", CAM1))
        )
    )
    _check_against_scene(read_apriltag_bag(bag, yml))


def test_read_bag_without_detections_or_bad_file(tmp_path):
    from rosbags.rosbag1 import Writer

    store = _ros1_store()
    bag = tmp_path / "info_only.bag"
    with Writer(bag) as w:
        conn = w.add_connection("/cam0/camera_info", "sensor_msgs/msg/CameraInfo", typestore=store)
        msg = _camera_info(store, STAMPS[0], AVIARY_CAM0, ros2=False)
        w.write(conn, STAMPS[0], store.serialize_ros1(msg, msg.__msgtype__))
    with pytest.raises(NoDataError, match="camera_info"):
        read_apriltag_bag(bag)
    junk = tmp_path / "junk.bag"
    junk.write_bytes(b"not a bag at all")
    with pytest.raises(InputError, match="cannot open"):
        read_apriltag_bag(junk, dict(INTR))
    with pytest.raises(InputError, match="does not exist"):
        read_apriltag_bag(tmp_path / "missing.bag", dict(INTR))


# ---------------------------------------------------------------------------------------------
# compressed bags and the cache


def test_decompressed_path_caches_by_size_and_mtime(tmp_path):
    bag = _write_ros1_bag(tmp_path / "det.bag")
    packed = tmp_path / "det.bag.bz2"
    packed.write_bytes(bz2.compress(bag.read_bytes()))
    cache = tmp_path / "cache"
    first = decompressed_path(packed, cache)
    assert first.parent == cache / "bags" and first.suffix == ".bag"
    assert first.read_bytes() == bag.read_bytes()
    assert not list(first.parent.glob("*.part"))
    stamp = first.stat().st_mtime_ns
    assert decompressed_path(packed, cache) == first
    assert first.stat().st_mtime_ns == stamp  # not rewritten
    _check_against_scene(read_apriltag_bag(packed, cache_dir=cache))
    os.utime(packed, ns=(stamp + 10**9, stamp + 10**9))
    assert decompressed_path(packed, cache) != first
    assert decompressed_path(bag, cache) == bag  # uncompressed: used in place
    broken = tmp_path / "broken.bag.bz2"
    broken.write_bytes(bz2.compress(bag.read_bytes())[:200])
    with pytest.raises(InputError, match="decompress"):
        decompressed_path(broken, cache)
    assert not list((cache / "bags").glob("*.part"))


# ---------------------------------------------------------------------------------------------
# parquet


def _sample_cameras() -> list[CameraDetections]:
    rng = np.random.default_rng(0)
    cams = []
    for name, intr in INTR.items():
        frames = []
        for f in range(4):
            m = 0 if f == 2 else int(rng.integers(1, 4))
            frames.append(
                DetectionRecord(
                    frame_index=f,
                    timestamp_ns=1_700_000_000_000_000_000 + f * 33_333_333,
                    ids=rng.integers(0, 50, m),
                    corners_px=rng.uniform(0, 500, (m, 4, 2)),
                )
            )
        cams.append(CameraDetections(name=name, intrinsics=intr, frames=frames))
    return cams


def test_parquet_round_trip_keeps_everything(tmp_path):
    cams = _sample_cameras()
    path = write_detections_parquet(tmp_path / "out" / "detections.parquet", cams)
    assert not list(path.parent.glob("*.part"))
    table = pq.read_table(path)
    assert table.column_names == ["camera", "frame", "timestamp_ns", "tag_id", "corners"]
    back = read_detections_parquet(path)
    assert [c.name for c in back] == [c.name for c in cams]
    for a, b in zip(cams, back, strict=True):
        assert a.intrinsics.to_json() == b.intrinsics.to_json()
        assert len(a.frames) == len(b.frames)  # the empty frame survives
        for fa, fb in zip(a.frames, b.frames, strict=True):
            assert (fa.frame_index, fa.timestamp_ns) == (fb.frame_index, fb.timestamp_ns)
            np.testing.assert_array_equal(fa.ids, fb.ids)
            np.testing.assert_array_equal(fa.corners_px, fb.corners_px)


def test_parquet_written_by_a_user_with_flat_corners_and_cameras_yaml(tmp_path):
    p = tmp_path / "mine.parquet"
    corners = [[float(v) for v in range(8)], [float(v) + 100 for v in range(8)]]
    pq.write_table(
        pa.table(
            {
                "camera": ["cam0", "cam0"],
                "frame": [5, 5],
                "timestamp_ns": [123, 123],
                "tag_id": [1, 2],
                "corners": corners,
            }
        ),
        p,
    )
    with pytest.raises(InputError, match="no intrinsics"):
        read_detections_parquet(p)
    yml = tmp_path / "cameras.yaml"
    yml.write_text(CAMERAS_YAML)
    cams = read_detections_parquet(p, yml)
    rec = cams[0].frames[0]
    assert rec.frame_index == 5 and rec.ids.tolist() == [1, 2]
    np.testing.assert_array_equal(rec.corners_px[1], np.arange(8).reshape(4, 2) + 100.0)


@pytest.mark.parametrize(
    ("table", "message"),
    [
        ({"camera": ["a"], "frame": [0], "timestamp_ns": [1], "tag_id": [1]}, "missing column"),
        (
            {
                "camera": ["a"],
                "frame": [0],
                "timestamp_ns": [1],
                "tag_id": [1],
                "corners": [[1.0, 2.0, 3.0]],
            },
            "4x2",
        ),
        (
            {
                "camera": ["a", "a"],
                "frame": [0, 0],
                "timestamp_ns": [1, 2],
                "tag_id": [1, 2],
                "corners": [[0.0] * 8, [0.0] * 8],
            },
            "several timestamp_ns",
        ),
        (
            {
                "camera": ["a"],
                "frame": [0],
                "timestamp_ns": [1],
                "tag_id": [None],
                "corners": [[0.0] * 8],
            },
            "null on the same rows",
        ),
    ],
)
def test_parquet_rejects_malformed_tables(tmp_path, table, message):
    p = tmp_path / "bad.parquet"
    pq.write_table(pa.table(table), p)
    intr = {"a": AVIARY_CAM0}
    with pytest.raises(InputError, match=message):
        read_detections_parquet(p, intr)


def test_detections_to_observations_undistorts_into_ideal_pinhole(tmp_path):
    bag = _write_ros1_bag(tmp_path / "det.bag")
    obs = detections_to_observations(read_apriltag_bag(bag))
    for ob in obs:
        assert ob.intrinsics.is_rectified
        assert ob.intrinsics.fx == INTR[ob.name].fx
        assert ob.n_frames_read == len(ob.frames)
        for fo in ob.frames:
            for k, (_, pose) in enumerate(SCENE[fo.timestamp_ns][ob.name]):
                want = project_points(INTR[ob.name].K, pose, tagslam_tag_corners_m(TAG_SIZE_M))
                np.testing.assert_allclose(fo.corners_px[k], want, atol=1e-3)


def test_detections_to_observations_drops_tags_outside_the_invertible_lens_model():
    folding = PinholeIntrinsics(
        1920, 1080, 1066.0, 1066.0, 959.5, 539.5, [-0.35, 0.15, 0, 0, -0.03]
    )
    good = np.array([[900.0, 500.0], [1000.0, 500.0], [1000.0, 600.0], [900.0, 600.0]])
    bad = np.array([[0.0, 0.0], [50.0, 0.0], [50.0, 50.0], [0.0, 50.0]])
    rec = DetectionRecord(0, 10, np.array([7, 8]), np.stack([good, bad]))
    (ob,) = detections_to_observations([CameraDetections("c", folding, [rec])])
    assert ob.frames[0].ids.tolist() == [7]
    assert np.isfinite(ob.frames[0].corners_px).all()


# ---------------------------------------------------------------------------------------------
# Bags built with the detectors' own message definitions (tests/public_fixtures.py)


def _detector_scene(intr: PinholeIntrinsics, project) -> list[tuple[int, list]]:
    """Three frames of two tags; corners in the AprilTag library's order, through `project`."""
    h = TAG_SIZE_M / 2
    pts = np.array([[-h, -h, 0], [h, -h, 0], [h, h, 0], [-h, h, 0]], dtype=float)
    poses = [(_tag_pose(0.3, 0.4, 2.0, 0.2), _tag_pose(0.7, 0.6, 2.6, -0.3)),
             (_tag_pose(0.2, 0.3, 1.8, 0.1), _tag_pose(0.8, 0.7, 2.4, 0.2)),
             (_tag_pose(0.45, 0.5, 2.2, -0.1), _tag_pose(0.15, 0.85, 3.0, 0.3))]  # fmt: skip
    t0 = 1_734_000_000_000_000_000
    return [
        (t0 + k * 100_000_000, [(3, project(intr, a, pts)), (17, project(intr, b, pts))])
        for k, (a, b) in enumerate(poses)
    ]


def _spec(intr: PinholeIntrinsics, P: np.ndarray | None = None, model: str = "plumb_bob"):
    from public_fixtures import CameraInfoSpec

    P = np.hstack([intr.K, np.zeros((3, 1))]) if P is None else P
    return CameraInfoSpec(intr.width, intr.height, intr.K, intr.distortion, np.eye(3), P, model)


@pytest.mark.parametrize("mcap", [True, False], ids=["mcap", "sqlite3-no-definitions"])
def test_tagslam_ros2_detector_bag_apriltag_detector_msgs(tmp_path, mcap):
    """Issue 16 item 4: apriltag_detector_msgs/msg/ApriltagArrayStamped (TagSLAM's ROS 2
    detector; main: NoDataError). Corners p[0..3] of the raw image, camera_info K + D: read,
    relabelled TL TR BR BL, undistorted onto the exact ideal projection."""
    from public_fixtures import DetectorCamera, detection_bag

    scene = _detector_scene(AVIARY_CAM0, _project_distorted)
    # cam0 as the detector's launch file lays it out (namespace = camera, node apriltag_detector,
    # `~/tags`, image remapped to image_raw); cam1 remapped as TagSLAM's examples do
    topics = {"cam0": ("/cam0/apriltag_detector/tags", "/cam0/camera_info"),
              "cam1": ("/cam_sync/cam1/tags", "/cam_sync/cam1/camera_info")}  # fmt: skip
    cams = [DetectorCamera(t, i, _spec(AVIARY_CAM0), scene) for t, i in topics.values()]
    bag = detection_bag(tmp_path / "tags", cams, "apriltag_detector", mcap=mcap)
    got = read_apriltag_bag(bag)
    assert [c.name for c in got] == ["cam0", "cam1"]
    for cam in got:
        assert cam.topic == topics[cam.name][0]
        np.testing.assert_array_equal(cam.intrinsics.K, AVIARY_CAM0.K)  # raw image: K + D
        np.testing.assert_array_equal(cam.intrinsics.distortion, AVIARY_CAM0.distortion)
        assert f"raw image: K + D of {topics[cam.name][1]}" in cam.source
        assert [f.timestamp_ns for f in cam.frames] == [s for s, _ in scene]
        for rec, (_, tags) in zip(cam.frames, scene, strict=True):
            assert rec.ids.tolist() == [3, 17]
            for k, (_, p) in enumerate(tags):
                np.testing.assert_array_equal(rec.corners_px[k], p[[1, 0, 3, 2]])
    obs = detections_to_observations(got)
    ideal = ideal_pinhole(AVIARY_CAM0)
    cam_from_tag = _tag_pose(0.3, 0.4, 2.0, 0.2)
    want = project_points(ideal.K, cam_from_tag, tagslam_tag_corners_m(TAG_SIZE_M))
    np.testing.assert_allclose(obs[0].frames[0].corners_px[0], want, atol=1e-6)


def _project_pinhole(intr: PinholeIntrinsics, cam_from_tag: np.ndarray, pts: np.ndarray):
    return project_points(intr.K, cam_from_tag, pts)


# A ZED 2i HD720 left camera as the wrapper publishes it (tests/test_source_rosbag2_camera_info):
# K, D of the raw sensor (plumb_bob); P of the rectified image.
RAW_HD = PinholeIntrinsics(1280, 720, 528.9, 529.4, 641.3, 361.8,
                           np.array([-0.0406, 0.0093, -0.0049, 0.0002, 0.0001]))  # fmt: skip
P_HD = np.array([[522.1, 0, 646.7, 0], [0, 522.1, 357.2, 0], [0, 0, 1, 0]])
RECT_HD = PinholeIntrinsics(1280, 720, 522.1, 522.1, 646.7, 357.2)


def test_apriltag_ros_detections_on_image_rect_use_p_not_k_and_d(tmp_path):
    """Issue 16 item 7: christianrauch/apriltag_ros finds corners in `image_rect` (and reads P);
    with the raw camera's K + D main undistorted them a second time (measured below). Now P,
    no distortion, by the message type; `corners_image="raw"` overrides. The camera_info is
    paired with the detections by namespace (/cam0/detections, /cam0/zed_node/left/...)."""
    from public_fixtures import DetectorCamera, detection_bag

    scene = _detector_scene(RECT_HD, _project_pinhole)
    cam = DetectorCamera("/cam0/detections", "/cam0/zed_node/left/camera_info",
                         _spec(RAW_HD, P_HD), scene)  # fmt: skip
    bag = detection_bag(tmp_path / "rect", [cam], "apriltag_ros")
    (got,) = read_apriltag_bag(bag)
    assert got.name == "cam0"
    intr = got.intrinsics
    assert (intr.fx, intr.fy, intr.cx, intr.cy) == (522.1, 522.1, 646.7, 357.2)
    assert intr.is_rectified and (intr.width, intr.height) == (1280, 720)
    assert "rectified image: P, no distortion of /cam0/zed_node/left/camera_info" in got.source
    (obs,) = detections_to_observations([got])
    for rec, (_, tags) in zip(obs.frames, scene, strict=True):
        for k, (_, p) in enumerate(tags):
            np.testing.assert_array_equal(rec.corners_px[k], p[[1, 0, 3, 2]])  # untouched
    # what main did: K + D of the raw camera applied to rectified corners
    (raw,) = read_apriltag_bag(bag, corners_image="raw")
    np.testing.assert_array_equal(raw.intrinsics.K, RAW_HD.K)
    np.testing.assert_array_equal(raw.intrinsics.distortion, RAW_HD.distortion)
    (twice,) = detections_to_observations([raw])

    def rays(o):  # normalised image coordinates of every corner
        c = np.concatenate([f.corners_px for f in o.frames]).reshape(-1, 2)
        K = o.intrinsics.K
        return (c - [K[0, 2], K[1, 2]]) / [K[0, 0], K[1, 1]]

    err_px = np.linalg.norm(rays(twice) - rays(obs), axis=1) * RECT_HD.fx
    print(f"K + D on rectified corners: ray errors {err_px.min():.1f}-{err_px.max():.1f} px")
    assert err_px.min() > 1.0 and err_px.max() > 5.0


def test_rectified_detections_with_the_real_zed2i_camera_info(tmp_path):
    """The real ZED 2i's camera_info (8-term rational D, which K + D reading refuses): P is the
    SDK's rectified camera, so christianrauch detections on image_rect read fine."""
    from public_fixtures import (
        ZED2I_SDK_RECT_HD,
        DetectorCamera,
        detection_bag,
        zed2i_rectified_camera_info,
    )

    info = zed2i_rectified_camera_info()
    rect = PinholeIntrinsics(1280, 720, info.P[0, 0], info.P[1, 1], info.P[0, 2], info.P[1, 2])
    cam = DetectorCamera("/zed/detections", "/zed/zed_node/left/camera_info", info,
                         _detector_scene(rect, _project_pinhole))  # fmt: skip
    bag = detection_bag(tmp_path / "zed", [cam], "apriltag_ros")
    (got,) = read_apriltag_bag(bag)
    fx, cx, cy = ZED2I_SDK_RECT_HD
    assert abs(got.intrinsics.fx - fx) < 0.01 and abs(got.intrinsics.cx - cx) < 0.001
    assert abs(got.intrinsics.cy - cy) < 0.001 and got.intrinsics.is_rectified
    with pytest.raises(InputError, match="rational_polynomial' with 8 coefficients") as e:
        read_apriltag_bag(bag, corners_image="raw")
    assert "source.corners_image=rectified" in e.value.fix


def test_corners_image_override_errors(tmp_path):
    from public_fixtures import DetectorCamera, detection_bag

    from extcal_graph.errors import ConfigError

    uncalibrated = _spec(RAW_HD, np.zeros((3, 4)))
    cam = DetectorCamera("/cam0/detections", "/cam0/camera_info", uncalibrated,
                         _detector_scene(RECT_HD, _project_pinhole))  # fmt: skip
    bag = detection_bag(tmp_path / "b", [cam], "apriltag_ros")
    with pytest.raises(InputError, match="CameraInfo P is not a valid projection") as e:
        read_apriltag_bag(bag)
    assert "source.corners_image=raw" in e.value.fix
    assert read_apriltag_bag(bag, corners_image="raw")[0].intrinsics.fx == RAW_HD.fx
    with pytest.raises(ConfigError, match="not one of auto, raw, rectified"):
        read_apriltag_bag(bag, corners_image="rect")
    with pytest.raises(ConfigError, match="intrinsics come from intrinsics given by the caller"):
        read_apriltag_bag(bag, {"cam0": RECT_HD}, corners_image="rectified")


def test_detections_without_any_tag_say_so_not_focus_advice(tmp_path):
    """Issue 17 item 13: a detections parquet with 0 rows got the focus/darkness advice of
    image sources; a bag whose detector found nothing likewise."""
    from public_fixtures import DetectorCamera, detection_bag

    empty = tmp_path / "empty.parquet"
    write_detections_parquet(empty, [])
    with pytest.raises(NoDataError) as e:
        read_detections_parquet(empty)
    assert e.value.path == empty and "0 rows" in e.value.problem
    assert "focus" not in e.value.fix and "tag family" in e.value.fix
    frames = [(1_734_000_000_000_000_000 + k, []) for k in range(3)]
    cam = DetectorCamera("/cam0/tags", "/cam0/camera_info", _spec(AVIARY_CAM0), frames)
    bag = detection_bag(tmp_path / "none", [cam], "apriltag_detector")
    with pytest.raises(NoDataError, match=r"\(/cam0/tags\) hold 3 messages but not one tag"):
        read_apriltag_bag(bag)


def test_parquet_without_intrinsics_names_the_cli_key(tmp_path):
    """Issue 17 item 13: the fix named the Python argument only (intrinsics_source=)."""
    path = tmp_path / "det.parquet"
    rec = DetectionRecord(0, 1, np.array([3]), np.zeros((1, 4, 2)) + 10)
    write_detections_parquet(path, [CameraDetections("cam0", AVIARY_CAM0, [rec])])
    table = pq.read_table(path).replace_schema_metadata({})
    pq.write_table(table, path)
    with pytest.raises(InputError) as e:
        read_detections_parquet(path)
    assert "source.intrinsics=cameras.yaml" in e.value.fix


def test_camera_info_is_never_borrowed_from_another_camera(tmp_path):
    """/rig/cam0/tags with only /rig/cam1/camera_info in the bag: they share /rig, but that is
    not cam0's namespace, so cam0 has no intrinsics (an error), not cam1's."""
    from public_fixtures import DetectorCamera, detection_bag

    scene = _detector_scene(AVIARY_CAM0, _project_distorted)
    cams = [DetectorCamera("/rig/cam0/tags", "/rig/cam1/camera_info", _spec(AVIARY_CAM0), scene)]
    bag = detection_bag(tmp_path / "b", cams, "apriltag_detector")
    with pytest.raises(InputError, match=r"no intrinsics for camera\(s\) \['cam0'\]"):
        read_apriltag_bag(bag)
