"""ROS 2 bags laid out like zed-ros2-wrapper recordings, written from the simulator with rosbags'
writer and read back without ROS: exact pixels, depth, confidence; calibration of the rig."""

from __future__ import annotations

import numpy as np
import pytest
from public_fixtures import (
    ZED2I_SDK_RECT_HD,
    CameraInfoSpec,
    WrapperFrame,
    wrapper_bag,
    zed2i_rectified_camera_info,
)
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from extcal_graph.camera import PinholeIntrinsics
from extcal_graph.errors import InputError
from extcal_graph.geometry import pose_error
from extcal_graph.graph.calibrate import CalibrationConfig
from extcal_graph.graph.consider import ConsiderConfig
from extcal_graph.markers import box_marker_map
from extcal_graph.pipeline import PipelineConfig, calibrate
from extcal_graph.sim.rig import default_rig
from extcal_graph.sim.rosbag2_writer import BagCamera, write_zed_bag
from extcal_graph.sim.session import SimConfig, simulate_session
from extcal_graph.sources.base import Frame
from extcal_graph.sources.discover import open_source
from extcal_graph.sources.rosbag2 import ZedRosTopics, discover_cameras, open_rosbag2

MAP = box_marker_map()
EXACT_INTRINSICS = PipelineConfig(
    calibration=CalibrationConfig(consider=ConsiderConfig(intrinsics="fixed"))
)
HD720 = PinholeIntrinsics(width=1280, height=720, fx=711.0, fy=711.0, cx=639.5, cy=359.5)


@pytest.fixture(scope="module")
def session():
    rig = default_rig(MAP, n_cameras=3, seed=1, intrinsics=HD720)
    return simulate_session(MAP, rig, SimConfig(n_frames=4, seed=1, color=True))


def _assert_same_frames(stream, reference, depth_atol=0.0):
    ref = list(reference.frames())
    got = list(stream.frames())
    assert len(stream) == len(got) == len(ref)
    np.testing.assert_array_equal(stream.timestamps_ns(), [f.timestamp_ns for f in ref])
    for g, r in zip(got, ref, strict=True):
        assert g.timestamp_ns == r.timestamp_ns
        np.testing.assert_array_equal(g.image, r.image)
        finite = np.isfinite(r.depth_m)
        assert np.array_equal(np.isfinite(g.depth_m) & finite, finite)
        np.testing.assert_allclose(g.depth_m[finite], r.depth_m[finite], rtol=0, atol=depth_atol)
        np.testing.assert_array_equal(g.confidence, r.confidence)


def test_multi_camera_mcap_bag_round_trip_calibrates(session, tmp_path):
    """One bag, three wrapper namespaces (/cam0/zed_node/ ...), wrapper >= 5.1 topic names."""
    cams = [BagCamera(f"/{s.name}/zed_node/", s.intrinsics, s.frames()) for s in session.streams]
    bag = write_zed_bag(tmp_path / "rig", cams, storage="mcap")
    streams = open_source("rosbag2", bag)
    assert [s.name for s in streams] == ["cam0", "cam1", "cam2"]
    for s in streams:
        assert s.topics.image == f"/{s.name}/zed_node/rgb/color/rect/image"
        assert s.topics.depth == f"/{s.name}/zed_node/depth/depth_registered"
        assert s.topics.confidence == f"/{s.name}/zed_node/confidence/confidence_map"
        assert s.topics.camera_info == f"/{s.name}/zed_node/rgb/color/rect/camera_info"
        np.testing.assert_array_equal(s.intrinsics.K, HD720.K)
        _assert_same_frames(s, session.stream(s.name))
    # the simulator's CameraInfo is exact: consider nothing, so the gates judge the data
    from_bag = calibrate(streams, MAP, EXACT_INTRINSICS)
    direct = calibrate(session.streams, MAP)
    for c, d in zip(from_bag.calibration.cameras, direct.calibration.cameras, strict=True):
        np.testing.assert_allclose(c.world_from_cam, d.world_from_cam, atol=1e-9)
        rot_deg, trans_m = pose_error(c.world_from_cam, session.truth.world_from_cam[c.name])
        assert rot_deg < 0.25 and trans_m < 0.010, (c.name, rot_deg, trans_m)
        err_mm = np.abs(c.world_from_cam[:3, 3] - session.truth.world_from_cam[c.name][:3, 3]) * 1e3
        assert np.all(err_mm < 3.0 * c.marginal.sigma_trans_mm)
        assert from_bag.gates[c.name].passed, from_bag.gates[c.name].failed
        print(f"{c.name}: rot {rot_deg:.3f} deg, trans {trans_m * 1e3:.2f} mm (bag == direct)")


def test_db3_compressed_mm_depth_old_topic_names(session, tmp_path):
    """sqlite3 storage, CompressedImage (PNG), 16UC1 millimetre depth, pre-5.1 topic names;
    a folder holding one bag per camera: cameras named by bag stem."""
    folder = tmp_path / "bags"
    folder.mkdir()
    for s in session.streams[:2]:
        write_zed_bag(
            folder / f"{s.name}_bag",
            [BagCamera("/zed/zed_node/", s.intrinsics, s.frames())],
            storage="sqlite3",
            image_transport="compressed",
            depth_encoding="16UC1",
            topic_style="4",
            sensor="left",
        )
    streams = open_source("rosbag2", folder)
    assert [s.name for s in streams] == ["cam0_bag", "cam1_bag"]
    for s, ref in zip(streams, session.streams[:2], strict=True):
        assert s.topics.image == "/zed/zed_node/left/image_rect_color/compressed"
        assert s.topics.camera_info == "/zed/zed_node/left/camera_info"
        _assert_same_frames(s, ref, depth_atol=0.00051)  # mm quantisation + float32
    # The .db3 file itself opens too.
    db3 = next((folder / "cam0_bag").glob("*.db3"))
    assert open_rosbag2(db3)[0].name == db3.stem


def test_pairs_by_stamp_and_tolerates_missing_depth(tmp_path):
    """A depth message missing for one frame: that frame has no depth, the others are paired."""
    intr = PinholeIntrinsics(width=32, height=24, fx=30.0, fy=30.0, cx=15.5, cy=11.5)
    t0 = 1_700_000_000_000_000_000
    frames = []
    for k in range(5):
        img = np.full((24, 32, 3), 10 * k, dtype=np.uint8)
        depth = np.full((24, 32), 1.0 + k, dtype=np.float32)
        frames.append(Frame(k, t0 + k * 33_333_333, img, None if k == 2 else depth, None))
    bag = write_zed_bag(tmp_path / "b", [BagCamera("/zed/zed_node/", intr, frames)])
    (s,) = open_rosbag2(bag, name="front")
    assert s.name == "front"
    got = list(s.frames())
    assert [f.index for f in got] == [0, 1, 2, 3, 4]
    for k, f in enumerate(got):
        assert f.image[0, 0, 0] == 10 * k
        if k == 2:
            assert f.depth_m is None
        else:
            assert f.depth_m[0, 0] == pytest.approx(1.0 + k)
    assert [f.index for f in s.frames(indices=[1, 3])] == [1, 3]


def test_explicit_topics_and_clear_errors(tmp_path):
    intr = PinholeIntrinsics(width=16, height=8, fx=20.0, fy=20.0, cx=7.5, cy=3.5)
    t0 = 1_700_000_000_000_000_000
    frames = [Frame(0, t0, np.zeros((8, 16), np.uint8), np.ones((8, 16), np.float32), None)]
    bag = write_zed_bag(tmp_path / "b", [BagCamera("/robot/cam/", intr, frames)], sensor="left")
    (s,) = open_source("rosbag2", bag, topics={"image": "/robot/cam/left/color/rect/image"})
    assert s.topics.depth == "/robot/cam/depth/depth_registered"
    assert next(s.frames()).image.shape == (8, 16)
    with pytest.raises(InputError, match="not in the bag"):
        open_rosbag2(bag, ZedRosTopics(image="/robot/cam/left/color/rect/image", depth="/nope"))
    other = tmp_path / "other"
    with Writer(other, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        ts = get_typestore(Stores.ROS2_HUMBLE)
        conn = w.add_connection("/camera/image_raw", "sensor_msgs/msg/Image", typestore=ts)
        msg = ts.types["sensor_msgs/msg/Image"](
            header=ts.types["std_msgs/msg/Header"](
                stamp=ts.types["builtin_interfaces/msg/Time"](sec=1, nanosec=0), frame_id="c"
            ),
            height=1, width=1, encoding="mono8", is_bigendian=0, step=1,
            data=np.zeros(1, np.uint8),
        )  # fmt: skip
        w.write(conn, 1, ts.serialize_cdr(msg, msg.__msgtype__))
    with pytest.raises(InputError, match="no rectified left image.*/camera/image_raw"):
        open_rosbag2(other)
    with pytest.raises(InputError, match="not a readable ROS bag"):
        bad = tmp_path / "x.mcap"
        bad.write_bytes(b"not a bag")
        open_rosbag2(bad)


def test_topic_discovery_follows_wrapper_defaults():
    img, cimg, info = "sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage", "x/CameraInfo"
    topics = {
        "/zed/zed_node/rgb/color/rect/image": img,
        "/zed/zed_node/rgb/color/rect/image/compressed": cimg,
        "/zed/zed_node/left/color/rect/image": img,
        "/zed/zed_node/left/color/rect/camera_info": info,
        "/zed/zed_node/depth/depth_registered": img,
        "/zed2/zed_node/rgb/image_rect_color/compressed": cimg,
        "/zed2/zed_node/rgb/camera_info": info,
    }
    found = discover_cameras(topics)
    assert found["/zed/zed_node/"].image == "/zed/zed_node/left/color/rect/image"
    assert found["/zed/zed_node/"].camera_info == "/zed/zed_node/left/color/rect/camera_info"
    assert found["/zed/zed_node/"].depth == "/zed/zed_node/depth/depth_registered"
    assert found["/zed/zed_node/"].confidence is None
    assert found["/zed2/zed_node/"].image == "/zed2/zed_node/rgb/image_rect_color/compressed"
    assert found["/zed2/zed_node/"].camera_info == "/zed2/zed_node/rgb/camera_info"
    assert found["/zed2/zed_node/"].depth is None


# --- Bags built the way zed-ros2-wrapper / ROS define them (tests/public_fixtures.py), not with
# our writer: the reader cannot share a wrong assumption with the file's maker.


def _wrapper_frames(n: int = 3, w: int = 1280, h: int = 720):
    rng = np.random.default_rng(7)
    t0 = 1_734_000_000_123_456_789
    out = []
    for k in range(n):
        bgr = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
        depth = rng.uniform(0.4, 9.0, (h, w)).astype(np.float32)
        depth[:10] = np.nan  # no depth: the wrapper's mono16 writes 0 there
        out.append(WrapperFrame(t0 + k * 33_366_700, bgr, depth))
    return out


def test_openni_mono16_depth_bag_with_raw_camera_info(tmp_path, caplog):
    """depth.openni_depth_mode: MONO16 millimetres (the wrapper's encoding string 'mono16'), and a
    camera_info as ROS defines it (K and the 8-term rational D of the raw ZED 2i, P rectified):
    depth back within 0.5 mm, 0 -> NaN, intrinsics from P, not K (issue 16 item 1, issue 22
    item 4)."""
    frames = _wrapper_frames()
    info = zed2i_rectified_camera_info()
    assert abs(info.P[0, 0] - info.K[0, 0]) > 5 and np.any(info.D != 0)  # K != P, D != 0
    bag = wrapper_bag(tmp_path / "openni", frames, info, openni_depth_mode=True)
    with caplog.at_level("WARNING"):
        (s,) = open_rosbag2(bag)
    assert "nonzero D" in caplog.text
    assert s.topics.depth == "/zed/zed_node/depth/depth_registered"
    P = info.P
    assert (s.intrinsics.fx, s.intrinsics.fy, s.intrinsics.cx, s.intrinsics.cy) == (
        P[0, 0],
        P[1, 1],
        P[0, 2],
        P[1, 2],
    )
    # The SDK's own rectified camera for this ZED 2i (twetto/Rudolf-V): P is that camera.
    fx_sdk, cx_sdk, cy_sdk = ZED2I_SDK_RECT_HD
    assert abs(s.intrinsics.fx - fx_sdk) < 0.01 and abs(s.intrinsics.cx - cx_sdk) < 0.001
    assert abs(s.intrinsics.cy - cy_sdk) < 0.001
    got = list(s.frames())
    assert [f.timestamp_ns for f in got] == [f.stamp_ns for f in frames]
    for g, f in zip(got, frames, strict=True):
        np.testing.assert_array_equal(g.image, f.bgr)
        assert np.isnan(g.depth_m[:10]).all()
        np.testing.assert_allclose(g.depth_m[10:], f.depth_m[10:], rtol=0, atol=0.0005 + 1e-6)


def test_openni_depth_on_the_older_raw_registered_topic(tmp_path):
    """Some wrapper releases publish the openni depth on depth/depth_raw_registered."""
    frames = _wrapper_frames(1, 64, 48)
    K = np.array([[60.0, 0, 31.5], [0, 60.0, 23.5], [0, 0, 1]])
    P = np.hstack([K, np.zeros((3, 1))])
    info = CameraInfoSpec(64, 48, K, np.zeros(5), np.eye(3), P)
    bag = wrapper_bag(
        tmp_path / "old",
        frames,
        info,
        depth_suffix="depth/depth_raw_registered",
        image_suffix="left/image_rect_color",
        info_suffix="left/camera_info",
        openni_depth_mode=True,
    )
    (s,) = open_rosbag2(bag)
    assert s.topics.depth == "/zed/zed_node/depth/depth_raw_registered"
    (f,) = s.frames()
    np.testing.assert_allclose(f.depth_m[10:], frames[0].depth_m[10:], atol=0.0005 + 1e-6)


def test_ros1_zed_wrapper_bag(tmp_path):
    """A ROS 1 .bag as zed-ros-wrapper records it (rosbags' ROS1_NOETIC typestore: CameraInfo
    K/D/R/P,
    Header with seq, ROS 1 serialization): stamps exact (not read as CDR), intrinsics from P
    (issue 16 item 4)."""
    frames = _wrapper_frames(3, 320, 180)
    info = zed2i_rectified_camera_info(320, 180)
    bag = wrapper_bag(
        tmp_path / "zed.bag",
        frames,
        info,
        image_suffix="left/image_rect_color",
        info_suffix="left/camera_info",
        ros1=True,
    )
    (s,) = open_source("rosbag2", bag)
    assert s.name == "zed"
    assert [t.name for t in open_source("rosbag2", tmp_path)] == ["zed"]  # a folder of .bag
    assert s.topics.image == "/zed/zed_node/left/image_rect_color"
    assert s.topics.camera_info == "/zed/zed_node/left/camera_info"
    assert s.intrinsics.fx == info.P[0, 0] and s.intrinsics.cx == info.P[0, 2]
    np.testing.assert_array_equal(s.timestamps_ns(), [f.stamp_ns for f in frames])
    got = list(s.frames())
    assert [g.timestamp_ns for g in got] == [f.stamp_ns for f in frames]
    for g, f in zip(got, frames, strict=True):
        np.testing.assert_array_equal(g.image, f.bgr)
        np.testing.assert_array_equal(g.depth_m, f.depth_m)
    bad = tmp_path / "broken.bag"
    bad.write_bytes(b"#ROSBAG V2.0\n" + bytes(64))
    with pytest.raises(InputError, match="not a readable ROS bag"):
        open_rosbag2(bad)


def test_camera_without_its_image_topic_is_named_not_renamed(tmp_path):
    """Issue 17 item 2: two wrapper namespaces, cam1's image topic not recorded (its
    camera_info and depth are): on main cam1 vanished and cam0 was renamed after the bag, no
    warning. Now an InputError names cam1, what it has and what is missing."""
    frames = _wrapper_frames(2, 64, 48)
    K = np.array([[60.0, 0, 31.5], [0, 60.0, 23.5], [0, 0, 1]])
    info = CameraInfoSpec(64, 48, K, np.zeros(5), np.eye(3), np.hstack([K, np.zeros((3, 1))]))
    prefixes = ["/cam0/zed_node/", "/cam1/zed_node/"]
    bag = wrapper_bag(tmp_path / "rig_bag", frames, info, prefix=prefixes,
                      skip_topics=["/cam1/zed_node/rgb/color/rect/image"])  # fmt: skip
    with pytest.raises(InputError) as e:
        open_rosbag2(bag)
    problem = e.value.problem
    assert problem.startswith(
        "camera cam1 (/cam1/zed_node/) has /cam1/zed_node/depth/depth_registered, "
        "/cam1/zed_node/rgb/color/rect/camera_info but no image topic"
    ), problem
    assert "complete cameras: /cam0/zed_node/" in problem
    assert "source.topics.image=/cam0/zed_node/rgb/color/rect/image" in e.value.fix
    # the escape the message names works: one camera by its image topic
    (s,) = open_source("rosbag2", bag, topics={"image": "/cam0/zed_node/rgb/color/rect/image"})
    assert s.topics.depth == "/cam0/zed_node/depth/depth_registered"
    # with both images the two cameras keep their names
    full = wrapper_bag(tmp_path / "full", frames, info, prefix=prefixes)
    assert [s.name for s in open_rosbag2(full)] == ["cam0", "cam1"]


@pytest.mark.parametrize("label", ["rgb8", "bgra8", "mono16"])
def test_image_encoding_label_that_does_not_match_the_data(tmp_path, label):
    """Issue 17 item 10: an image labelled rgb8 whose data is mono8 (1 byte a pixel, step =
    width): on main a ValueError "cannot reshape"; now an InputError naming topic and message."""
    frames = _wrapper_frames(2, 64, 48)
    K = np.array([[60.0, 0, 31.5], [0, 60.0, 23.5], [0, 0, 1]])
    info = CameraInfoSpec(64, 48, K, np.zeros(5), np.eye(3), np.hstack([K, np.zeros((3, 1))]))
    bag = wrapper_bag(tmp_path / "bag", frames, info, grey_data_labelled=label)
    (s,) = open_rosbag2(bag)
    if label == "mono16":  # not an image encoding we read: refused by name, with the topic
        with pytest.raises(InputError, match=r"rect/image, message 0 .*encoding 'mono16' is not"):
            next(s.frames())
        return
    with pytest.raises(InputError) as e:
        next(s.frames())
    channels = {"rgb8": 3, "bgra8": 4}[label]
    assert e.value.problem == (
        f"/zed/zed_node/rgb/color/rect/image, message 0 (stamp {frames[0].stamp_ns} ns): "
        f"encoding '{label}' needs {64 * channels} bytes a row (64 px x {channels} bytes), but "
        "step is 64 and the data holds 3072 bytes for 64x48 (1 bytes a pixel)"
    )
    assert "mono8 for 1 byte a pixel" in e.value.fix
