"""Test-data writer: a ROS 2 bag laid out like one recorded from zed-ros2-wrapper, via rosbags.

Topic names, encodings and the camera_info naming follow the wrapper's sources (see
extcal_graph/sources/rosbag2.py and docs/recordings-zed.md).
"""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from extcal_graph.camera import PinholeIntrinsics
from extcal_graph.sources.base import Frame
from extcal_graph.sources.rosbag2 import CONFIDENCE_SUFFIX, DEPTH_SUFFIX, camera_info_topic

M_TO_MM = 1e3


@dataclass
class BagCamera:
    """One camera to write: its node prefix (e.g. /zed/zed_node/), rectified intrinsics, frames."""

    prefix: str
    intrinsics: PinholeIntrinsics
    frames: Iterable[Frame]


def image_topic(prefix: str, style: str = "5.1", sensor: str = "rgb") -> str:
    """The wrapper's rectified colour image topic: >= 5.1 `<s>/color/rect/image`, older
    `<s>/image_rect_color`."""
    if style == "5.1":
        return f"{prefix}{sensor}/color/rect/image"
    return f"{prefix}{sensor}/image_rect_color"


def write_zed_bag(
    path: str | Path,
    cameras: list[BagCamera],
    storage: str = "mcap",
    image_transport: str = "raw",
    depth_encoding: str = "32FC1",
    topic_style: str = "5.1",
    sensor: str = "rgb",
    with_confidence: bool = True,
) -> Path:
    """Write a rosbag2 folder (storage 'mcap' or 'sqlite3'); returns its path. Atomic.

    image_transport 'raw' writes sensor_msgs/Image bgra8 (mono8 for grey frames), 'compressed'
    writes `<image>/compressed` CompressedImage PNG. Depth: 32FC1 metres or 16UC1 millimetres.
    Frames are consumed one at a time.
    """
    path = Path(path)
    ts = get_typestore(Stores.ROS2_HUMBLE)
    T = ts.types
    plugin = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}[storage]
    tmp_root = Path(tempfile.mkdtemp(dir=path.parent, prefix=f".{path.name}."))
    tmp = tmp_root / path.name
    try:
        with Writer(tmp, version=9, storage_plugin=plugin) as w:
            for cam in cameras:
                img_t = image_topic(cam.prefix, topic_style, sensor)
                if image_transport == "compressed":
                    c_img = w.add_connection(
                        img_t + "/compressed", "sensor_msgs/msg/CompressedImage", typestore=ts
                    )
                else:
                    c_img = w.add_connection(img_t, "sensor_msgs/msg/Image", typestore=ts)
                c_info = w.add_connection(
                    camera_info_topic(img_t), "sensor_msgs/msg/CameraInfo", typestore=ts
                )
                c_depth = w.add_connection(
                    cam.prefix + DEPTH_SUFFIX, "sensor_msgs/msg/Image", typestore=ts
                )
                c_conf = None
                if with_confidence:
                    c_conf = w.add_connection(
                        cam.prefix + CONFIDENCE_SUFFIX, "sensor_msgs/msg/Image", typestore=ts
                    )
                frame_id = cam.prefix.strip("/").split("/")[0] + "_left_camera_optical_frame"
                for f in cam.frames:
                    header = T["std_msgs/msg/Header"](
                        stamp=T["builtin_interfaces/msg/Time"](
                            sec=f.timestamp_ns // 1_000_000_000,
                            nanosec=f.timestamp_ns % 1_000_000_000,
                        ),
                        frame_id=frame_id,
                    )
                    t_log = int(f.timestamp_ns) + 2_000_000
                    if image_transport == "compressed":
                        ok, buf = cv2.imencode(".png", f.image)
                        assert ok
                        enc = "bgra8; png compressed bgr8" if f.image.ndim == 3 else "mono8; png"
                        msg = T["sensor_msgs/msg/CompressedImage"](
                            header=header, format=enc, data=buf.reshape(-1)
                        )
                    else:
                        msg = _image_msg(T, header, *_to_wire(f.image))
                    w.write(c_img, t_log, ts.serialize_cdr(msg, msg.__msgtype__))
                    info = _camera_info(T, header, cam.intrinsics)
                    w.write(c_info, t_log, ts.serialize_cdr(info, info.__msgtype__))
                    if f.depth_m is not None:
                        if depth_encoding == "16UC1":
                            z = np.where(np.isfinite(f.depth_m), f.depth_m, 0.0) * M_TO_MM
                            mm = np.clip(np.rint(z), 0, 65535).astype(np.uint16)
                            dmsg = _image_msg(T, header, mm, "16UC1")
                        else:
                            dmsg = _image_msg(T, header, f.depth_m.astype(np.float32), "32FC1")
                        w.write(
                            c_depth, t_log + 1_000_000, ts.serialize_cdr(dmsg, dmsg.__msgtype__)
                        )
                    if c_conf is not None and f.confidence is not None:
                        cmsg = _image_msg(T, header, f.confidence.astype(np.float32), "32FC1")
                        w.write(c_conf, t_log + 1_500_000, ts.serialize_cdr(cmsg, cmsg.__msgtype__))
        if path.exists():
            shutil.rmtree(path)
        os.replace(tmp, path)
    finally:
        shutil.rmtree(tmp_root, ignore_errors=True)
    return path


def _to_wire(image: np.ndarray) -> tuple[np.ndarray, str]:
    if image.ndim == 2:
        return image, "mono8"
    return cv2.cvtColor(image, cv2.COLOR_BGR2BGRA), "bgra8"


def _image_msg(T, header, arr: np.ndarray, encoding: str):
    arr = np.ascontiguousarray(arr)
    h, w = arr.shape[:2]
    return T["sensor_msgs/msg/Image"](
        header=header,
        height=h,
        width=w,
        encoding=encoding,
        is_bigendian=0,
        step=arr.strides[0],
        data=arr.view(np.uint8).reshape(-1),
    )


def _camera_info(T, header, intr: PinholeIntrinsics):
    K = intr.K
    P = np.zeros((3, 4))
    P[:, :3] = K
    return T["sensor_msgs/msg/CameraInfo"](
        header=header,
        height=intr.height,
        width=intr.width,
        distortion_model="plumb_bob",
        d=np.zeros(5),
        k=K.reshape(-1),
        r=np.eye(3).reshape(-1),
        p=P.reshape(-1),
        binning_x=0,
        binning_y=0,
        roi=T["sensor_msgs/msg/RegionOfInterest"](
            x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
        ),
    )
