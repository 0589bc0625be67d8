"""camera_info read from a bag written message by message with rosbags (not our bag writer, which
writes P == K and D == 0): a rectified image's intrinsics are P's, not K's (K and D describe the
raw sensor; REP 104 / sensor_msgs/CameraInfo), and a K-only message falls back to K."""

from __future__ import annotations

import numpy as np
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from extcal_graph.sources.rosbag2 import ZedRosTopics, open_rosbag2

IMAGE = "/cam/zed_node/left/image_rect_color"
INFO = "/cam/zed_node/left/camera_info"
DEPTH = "/cam/zed_node/depth/depth_registered"
# a ZED 2i HD720 left camera as the wrapper publishes it: K, D of the raw sensor; P of the
# rectified image (different focal length and principal point)
K_RAW = [528.9, 0.0, 641.3, 0.0, 529.4, 361.8, 0.0, 0.0, 1.0]
D_RAW = [-0.0406, 0.0093, -0.0049, 0.0002, 0.0001]
P_RECT = [522.1, 0.0, 646.7, 0.0, 0.0, 522.1, 357.2, 0.0, 0.0, 0.0, 1.0, 0.0]


def _write_bag(path, k, d, p):
    ts = get_typestore(Stores.ROS2_HUMBLE)
    T = ts.types
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        c_img = w.add_connection(IMAGE, "sensor_msgs/msg/Image", typestore=ts)
        c_info = w.add_connection(INFO, "sensor_msgs/msg/CameraInfo", typestore=ts)
        c_depth = w.add_connection(DEPTH, "sensor_msgs/msg/Image", typestore=ts)
        for i in range(2):
            stamp = T["builtin_interfaces/msg/Time"](sec=100 + i, nanosec=0)
            header = T["std_msgs/msg/Header"](stamp=stamp, frame_id="cam_left_optical")
            img = T["sensor_msgs/msg/Image"](
                header=header, height=720, width=1280, encoding="mono8", is_bigendian=0,
                step=1280, data=np.zeros(720 * 1280, np.uint8),
            )  # fmt: skip
            dep = T["sensor_msgs/msg/Image"](
                header=header, height=720, width=1280, encoding="32FC1", is_bigendian=0,
                step=1280 * 4, data=np.full((720, 1280), 2.0, np.float32).view(np.uint8).ravel(),
            )  # fmt: skip
            info = T["sensor_msgs/msg/CameraInfo"](
                header=header, height=720, width=1280, distortion_model="plumb_bob",
                d=np.array(d, float), k=np.array(k, float), r=np.eye(3).ravel(),
                p=np.array(p, float), binning_x=0, binning_y=0,
                roi=T["sensor_msgs/msg/RegionOfInterest"](
                    x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
                ),
            )  # fmt: skip
            t = (100 + i) * 1_000_000_000
            w.write(c_img, t, ts.serialize_cdr(img, img.__msgtype__))
            w.write(c_info, t, ts.serialize_cdr(info, info.__msgtype__))
            w.write(c_depth, t + 1000, ts.serialize_cdr(dep, dep.__msgtype__))
    return path


TOPICS = ZedRosTopics(image=IMAGE, depth=DEPTH, camera_info=INFO)


def test_rectified_image_uses_p_not_k(tmp_path):
    bag = _write_bag(tmp_path / "bag", K_RAW, D_RAW, P_RECT)
    (stream,) = open_rosbag2(bag, TOPICS)
    intr = stream.intrinsics
    assert (intr.width, intr.height) == (1280, 720)
    assert (intr.fx, intr.fy, intr.cx, intr.cy) == (522.1, 522.1, 646.7, 357.2)


def test_camera_info_without_p_falls_back_to_k(tmp_path):
    bag = _write_bag(tmp_path / "bag", K_RAW, [0.0] * 5, [0.0] * 12)
    (stream,) = open_rosbag2(bag, TOPICS)
    intr = stream.intrinsics
    assert (intr.fx, intr.fy, intr.cx, intr.cy) == (528.9, 529.4, 641.3, 361.8)
