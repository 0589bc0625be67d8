"""Fixtures built the way public sources describe the files, NOT with extcal_graph's own writers.

Every builder here cites where its layout comes from; none imports extcal_graph.sim.*, so a wrong
assumption shared by our writer and our reader cannot hide behind a round trip.

- ROS bags: rosbags' own typestores (Stores.ROS2_HUMBLE, Stores.ROS1_NOETIC message
  definitions) and writers; topic names, encodings and stamps as stereolabs/zed-ros2-wrapper
  publishes them (zed_camera_component_video_depth.cpp: `depth/depth_registered`, 32FC1 metres,
  or with `depth.openni_depth_mode` `sensor_msgs::image_encodings::MONO16` from
  `depth.convertTo(depth_mm, CV_16UC1, 1000.0)`; colour `bgra8`) and as the ROS 1 zed-ros-wrapper
  did (`<prefix>left/image_rect_color`, `left/camera_info`).
- camera_info: sensor_msgs/CameraInfo as ROS defines it (K, D of the raw camera; R, P of the
  rectified one; ROS 1 field names K/D/R/P, ROS 2 k/d/r/p).
- Factory calibration: the real ZED 2i file of S/N 36835247 (HD sections, [LEFT_DISTO] 8-term
  rational model) and the SDK's rectified camera for it, as quoted in twetto/Rudolf-V
  crates/rudolf-v-python/tests/test_dense.py; the real ZED X file S/N 41705768 quoted in
  norlab-ulaval/fomo-sdk fomo_sdk/data/calib_to_ijrr/zedx_SN41705768.conf.
"""

from __future__ import annotations

import base64
import json
import struct
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from rosbags.typesys import Stores, get_typestore

# --- Real factory files (numbers are facts; layout as in the quoted files) -----------------

# twetto/Rudolf-V crates/rudolf-v-python/tests/test_dense.py: "The factory file of the lab Orin's
# ZED 2i (S/N 36835247), HD only, and the SDK's rectified camera for it."
ZED2I_SERIAL = "36835247"
ZED2I_CONF = """[LEFT_CAM_HD]
fx=958.245
fy=958.715
cx=651.625
cy=353.5555
k1=-0.0720847
k2=-0.00535637
p1=0.00042353
p2=2.62033e-05
k3=-0.0735599

[RIGHT_CAM_HD]
fx=956.08
fy=956.605
cx=653.05
cy=359.875
k1=-0.0701151
k2=-0.0175723
p1=0.000313971
p2=4.32652e-05
k3=-0.0535535

[LEFT_DISTO]
k1=-4.26217
k2=46.5049
k3=-23.2569
k4=-4.16774
k5=46.0752
k6=-19.7633
p1=0.00042056
p2=9.13147e-06

[RIGHT_DISTO]
k1=-5.1226
k2=47.702
k3=-22.8344
k4=-5.03039
k5=47.2158
k6=-19.2661
p1=0.00032012
p2=2.33182e-05

[STEREO]
Baseline=120.042
TY=-0.252054
TZ=0.432304
CV_HD=0.00391325
RX_HD=0.00305798
RZ_HD=0.00347634
"""
# The SDK's rectified left camera at HD720 (fx = fy, cx, cy) and baseline (m), same source.
ZED2I_SDK_RECT_HD = (951.3826904296875, 658.940185546875, 356.7108459472656)
ZED2I_SDK_BASELINE_M = 0.120043054
# OpenCV order (k1 k2 p1 p2 k3 k4 k5 k6) of the file's [LEFT_DISTO]: the SDK's own Kalibr export
# of this camera, quoted in the same test, lists exactly these as `rational_polynomial`.
ZED2I_LEFT_RATIONAL = (
    -4.26217,
    46.5049,
    0.00042056,
    9.13147e-06,
    -23.2569,
    -4.16774,
    46.0752,
    -19.7633,
)
ZED2I_LEFT_K_HD = ((958.245, 0.0, 651.625), (0.0, 958.715, 353.5555), (0.0, 0.0, 1.0))

# norlab-ulaval/fomo-sdk fomo_sdk/data/calib_to_ijrr/zedx_SN41705768.conf (ZED X, HD1200 only,
# per-resolution 5-term model, no [LEFT_DISTO]).
ZEDX_SERIAL = "41705768"
ZEDX_CONF = """[LEFT_CAM_FHD1200]
fx=734.789
fy=734.854
cx=930.358
cy=606.359
k1=-0.0107462
k2=-0.0354004
p1=-0.00023542
p2=0.000173096
k3=0.00980669

[RIGHT_CAM_FHD1200]
fx=736.993
fy=736.788
cx=966.632
cy=586.738
k1=-0.0137929
k2=-0.0310381
p1=-0.000356811
p2=-0.00015091
k3=0.00815849

[STEREO]
Baseline=119.702
TY=-0.191556
TZ=0.0527709
CV_FHD1200=0.00850346
RX_FHD1200=0.00270998
RZ_FHD1200=0.00116536
"""


def save_calib_zed_4k(left_k: np.ndarray, right_k: np.ndarray, d_left: Sequence[float],
                      d_right: Sequence[float], t_mm: Sequence[float],
                      rvec: Sequence[float]) -> str:  # fmt: skip
    """The text Stereolabs' `StereoCalib::saveCalibZED(serial, is_4k=true)` writes (stereolabs/
    zedx-one-capture stereo_calibration/main.cpp): `key = value` with spaces, lowercase
    `[LEFT_CAM_4k]`, `[LEFT_CAM_QHDPLUS]` (3200x1800, a centred crop of 4K), `[LEFT_CAM_FHD]` (4K
    halved), `[LEFT_CAM_FHD1200]` (a centred crop), one 8-term `[LEFT_DISTO]` (printDisto,
    RadTan branch: k1 k2 p1 p2 k3 k4 k5 k6 = D[0..7]), `Baseline = -T[0]`, `TY`, `TZ`, and
    `CV/RX/RZ_<res>` = Rodrigues(R) (with the writer's stray blank line before RZ_QHDPLUS)."""

    def eye(name: str, k: np.ndarray, scale: float, dx: float, dy: float) -> list[str]:
        return [
            f"[{name}]",
            f"fx = {k[0][0] * scale:g}",
            f"fy = {k[1][1] * scale:g}",
            f"cx = {k[0][2] * scale - dx:g}",
            f"cy = {k[1][2] * scale - dy:g}",
            "",
        ]

    def disto(d: Sequence[float]) -> list[str]:
        keys = ("k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6")
        return [f"{k} = {v:g}" for k, v in zip(keys, d, strict=True)] + [""]

    lines: list[str] = []
    for res, scale, dx, dy in (
        ("4k", 1.0, 0, 0),
        ("QHDPLUS", 1.0, (3840 - 3200) // 2, (2160 - 1800) // 2),
        ("FHD", 0.5, 0, 0),
        ("FHD1200", 1.0, (3840 - 1920) // 2, (2160 - 1200) // 2),
    ):
        lines += eye(f"LEFT_CAM_{res}", left_k, scale, dx, dy)
        lines += eye(f"RIGHT_CAM_{res}", right_k, scale, dx, dy)
    lines += ["[LEFT_DISTO]", *disto(d_left), "[RIGHT_DISTO]", *disto(d_right)]
    rx, cv, rz = rvec
    lines += ["[STEREO]", f"Baseline = {-t_mm[0]:g}", f"TY = {t_mm[1]:g}", f"TZ = {t_mm[2]:g}"]
    for key, v in (("CV", cv), ("RX", rx)):
        lines += [f"{key}_{r} = {v:g}" for r in ("FHD", "FHD1200", "4k", "QHDPLUS")]
    lines += [f"RZ_{r} = {rz:g}" for r in ("FHD", "FHD1200", "4k")]
    lines += ["", f"RZ_QHDPLUS = {rz:g}", ""]
    return "\n".join(lines)


# --- ROS bags through rosbags' own typestores ---------------------------------------------------


@dataclass
class WrapperFrame:
    """One grab: stamp, BGR left image, depth in metres (NaN = none)."""

    stamp_ns: int
    bgr: np.ndarray
    depth_m: np.ndarray | None


@dataclass
class CameraInfoSpec:
    """What the camera_info message says: K, D of the raw camera, R and P of the rectified one."""

    width: int
    height: int
    K: np.ndarray
    D: np.ndarray
    R: np.ndarray
    P: np.ndarray
    distortion_model: str = "plumb_bob"


def _stamp(T, ns: int):
    return T["builtin_interfaces/msg/Time"](sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def _header(T, ns: int, frame_id: str, ros1: bool, seq: int = 0):
    if ros1:  # ROS 1 std_msgs/Header: uint32 seq, time stamp, string frame_id
        return T["std_msgs/msg/Header"](seq=seq, stamp=_stamp(T, ns), frame_id=frame_id)
    return T["std_msgs/msg/Header"](stamp=_stamp(T, ns), frame_id=frame_id)


def _image(T, header, arr: np.ndarray, encoding: str):
    arr = np.ascontiguousarray(arr)
    return T["sensor_msgs/msg/Image"](
        header=header,
        height=arr.shape[0],
        width=arr.shape[1],
        encoding=encoding,
        is_bigendian=0,
        step=arr.strides[0],
        data=arr.view(np.uint8).reshape(-1),
    )


def _camera_info(T, header, info: CameraInfoSpec, ros1: bool):
    names = ("D", "K", "R", "P") if ros1 else ("d", "k", "r", "p")
    mats = (info.D, info.K, info.R, info.P)
    fields = {
        n: np.asarray(m, dtype=np.float64).reshape(-1) for n, m in zip(names, mats, strict=True)
    }
    roi = T["sensor_msgs/msg/RegionOfInterest"](
        x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
    )
    return T["sensor_msgs/msg/CameraInfo"](
        header=header,
        height=info.height,
        width=info.width,
        distortion_model=info.distortion_model,
        binning_x=0,
        binning_y=0,
        roi=roi,
        **fields,
    )


def wrapper_bag(
    path: Path,
    frames: Sequence[WrapperFrame],
    info: CameraInfoSpec,
    *,
    prefix: str | Sequence[str] = "/zed/zed_node/",
    image_suffix: str = "rgb/color/rect/image",
    info_suffix: str = "rgb/color/rect/camera_info",
    depth_suffix: str = "depth/depth_registered",
    openni_depth_mode: bool = False,
    ros1: bool = False,
    skip_topics: Sequence[str] = (),
    grey_data_labelled: str | None = None,
) -> Path:
    """A bag as zed-ros2-wrapper (ros1=False: rosbag2 MCAP) or zed-ros-wrapper (ros1=True: a ROS 1
    .bag) records it. Depth: 32FC1 metres, or with openni_depth_mode MONO16 millimetres converted
    like the wrapper's `depth.convertTo(CV_16UC1, 1000.0)` (rounded, saturated; NaN -> 0).
    Several prefixes: one camera each (the same frames). Faults: `skip_topics` are not recorded;
    `grey_data_labelled` writes the grey image (1 byte a pixel, step = width) under that
    encoding label (e.g. "rgb8": a publisher that mislabels mono8 data)."""
    ts = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    T = ts.types
    if ros1:
        from rosbags.rosbag1 import Writer

        writer = Writer(path)
    else:
        from rosbags.rosbag2 import StoragePlugin
        from rosbags.rosbag2 import Writer as Writer2

        writer = Writer2(path, version=9, storage_plugin=StoragePlugin.MCAP)
    serialize = ts.serialize_ros1 if ros1 else ts.serialize_cdr
    prefixes = [prefix] if isinstance(prefix, str) else list(prefix)
    with writer as w:

        def connection(topic: str, msgtype: str):
            if topic in skip_topics:
                return None
            return w.add_connection(topic, msgtype, typestore=ts)

        cams = [
            (
                connection(pre + image_suffix, "sensor_msgs/msg/Image"),
                connection(pre + info_suffix, "sensor_msgs/msg/CameraInfo"),
                connection(pre + depth_suffix, "sensor_msgs/msg/Image"),
            )
            for pre in prefixes
        ]
        for seq, f in enumerate(frames):
            h = _header(T, f.stamp_ns, "zed_left_camera_optical_frame", ros1, seq)
            if grey_data_labelled is None:
                img = _image(T, h, cv2.cvtColor(f.bgr, cv2.COLOR_BGR2BGRA), "bgra8")
            else:
                img = _image(T, h, cv2.cvtColor(f.bgr, cv2.COLOR_BGR2GRAY), grey_data_labelled)
            log_ns = f.stamp_ns + 3_000_000  # recorded a little after the grab
            if f.depth_m is None:
                d = None
            elif openni_depth_mode:
                z = np.nan_to_num(f.depth_m.astype(np.float64) * 1000.0, nan=0.0)
                mm = np.clip(np.rint(z), 0, 65535).astype(np.uint16)
                d = _image(T, h, mm, "mono16")
            else:
                d = _image(T, h, f.depth_m.astype(np.float32), "32FC1")
            for c_img, c_info, c_depth in cams:
                for conn, msg in ((c_img, img), (c_info, _camera_info(T, h, info, ros1))):
                    if conn is not None:
                        w.write(conn, log_ns, serialize(msg, msg.__msgtype__))
                if d is not None and c_depth is not None:
                    w.write(c_depth, log_ns + 1_000_000, serialize(d, d.__msgtype__))
    return path


def zed2i_rectified_camera_info(width: int = 1280, height: int = 720) -> CameraInfoSpec:
    """camera_info of the real ZED 2i's left eye as ROS defines it: K and the 8-term rational D of
    the raw camera, R and P from OpenCV's stereoRectify (CALIB_ZERO_DISPARITY, alpha 0) of the
    factory file's HD sections; P reproduces the SDK's rectified camera to < 0.01 px."""
    kl = np.array(ZED2I_LEFT_K_HD)
    kr = np.array([[956.08, 0, 653.05], [0, 956.605, 359.875], [0, 0, 1.0]])
    dr = np.array([-5.1226, 47.702, 0.00032012, 2.33182e-05, -22.8344, -5.03039, 47.2158, -19.2661])
    R, _ = cv2.Rodrigues(np.array([0.00305798, 0.00391325, 0.00347634]))
    t = np.array([-120.042, -0.252054, 0.432304]) * 1e-3
    R1, _R2, P1, _P2, *_ = cv2.stereoRectify(
        kl, np.array(ZED2I_LEFT_RATIONAL), kr, dr, (width, height), R, t.reshape(3, 1),
        flags=cv2.CALIB_ZERO_DISPARITY, alpha=0,
    )  # fmt: skip
    return CameraInfoSpec(
        width=width,
        height=height,
        K=kl,
        D=np.array(ZED2I_LEFT_RATIONAL),
        R=R1,
        P=P1,
        distortion_model="rational_polynomial",
    )


# --- .svo2 laid out by RadarML/open-svo2's tables (docs/format.md, commit ac98ffa) --------------


def svo2_header_struct(width: int, height: int, serial: int, fps: int) -> bytes:
    """The 128-byte `header` of svo_header, field by field from open-svo2's "Header Format" table
    (its sample values: 0, 8, 0, 1000, 2001 after fps; identity transform; 1.0 f32 at 0x60; 5 at
    0x64; 1 at 0x78)."""
    head = struct.pack("<9I", width, height, serial, fps, 0, 8, 0, 1000, 2001)
    transform = struct.pack("<12f", 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0)
    tail = struct.pack("<3If7I", 0, 0, 0, 1.0, 5, 0, 0, 0, 0, 1, 0)
    raw = head + transform + tail
    assert len(raw) == 128
    return raw


def svo2_frame_message(
    payload: bytes, timestamp: int, width: int, height: int, frame_idx: int, keyframe: bool
) -> bytes:
    """One `side_by_side` message per open-svo2's "Frame Footer Format" table: u32 total_size
    (excluding itself), u32 payload_size, the Annex-B access unit, a 56-byte footer: width,
    height, 0x5c002c00, 1, 2, -1, u64 timestamp, frame_size, frame_type (3 key, 0 other),
    last_keyframe_index, frame_idx, keyframe id."""
    footer = struct.pack(
        "<IIIiiiQIiiIi4x",
        width,
        height,
        0x5C002C00,
        1,
        2,
        -1,
        timestamp,
        len(payload),
        3 if keyframe else 0,
        0,
        frame_idx,
        0x2A,
    )
    assert len(footer) == 56
    return struct.pack("<II", 4 + len(payload) + len(footer), len(payload)) + payload + footer


def write_open_svo2_layout(
    path: Path,
    serial: int,
    packets: Sequence[bytes],
    stamps_ns: Sequence[int],
    image_size: tuple[int, int],  # written as open-svo2's sample: the side-by-side size
    fps: int = 30,
    footer_stamp_unit: str = "ns",
    header_struct: bytes | None = None,
) -> Path:
    """An MCAP file with the topics open-svo2 lists: svo_header (JSON with the base64 struct,
    Calib_acc / Calib_gyro 72 bytes, IMU_frequency, ZED_SDK_version), Camera_SN<sn>/side_by_side
    (one access unit per message; MCAP log_time = the frame's ns time), svo_footer (JSON: per
    stream the base64 u64 array of timestamps in milliseconds). footer_stamp_unit: the unit of
    the per-frame footer's timestamp ("ns" as documented; "ms" as its sample value reads).
    header_struct: other bytes for the base64 `header` (e.g. an older file's longer struct)."""
    from mcap.writer import CompressionType, Writer

    w_img, h_img = image_size
    topic = f"Camera_SN{serial}/side_by_side"
    zeros = base64.b64encode(bytes(72)).decode()
    header = {
        "Calib_acc": zeros,
        "Calib_gyro": zeros,
        "IMU_frequency": 200.0,
        "ZED_SDK_version": "5.0.0",
        "header": base64.b64encode(
            header_struct or svo2_header_struct(w_img, h_img, serial, fps)
        ).decode(),
        "version": "2.0.3",
    }
    ms = np.asarray([s // 1_000_000 for s in stamps_ns], dtype="<u8")
    footer = {topic: base64.b64encode(ms.tobytes()).decode()}
    with open(path, "wb") as fh:
        w = Writer(fh, compression=CompressionType.NONE)
        w.start(profile="", library="public_fixtures (open-svo2 layout)")
        ch_h = w.register_channel("svo_header", "json", 0)
        ch_v = w.register_channel(topic, "", 0)
        ch_f = w.register_channel("svo_footer", "json", 0)
        w.add_message(ch_h, stamps_ns[0], json.dumps(header).encode(), stamps_ns[0])
        for k, (pkt, ns) in enumerate(zip(packets, stamps_ns, strict=True)):
            stamp = ns if footer_stamp_unit == "ns" else ns // 1_000_000
            key = b"\x00\x00\x00\x01\x65" in pkt or b"\x00\x00\x01\x65" in pkt
            msg = svo2_frame_message(pkt, stamp, w_img, h_img, k, key)
            w.add_message(ch_v, ns, msg, ns, sequence=k)
        w.add_message(ch_f, stamps_ns[-1], json.dumps(footer).encode(), stamps_ns[-1])
        w.finish()
    return path


def encode_h264(images: Sequence[np.ndarray], x264_params: str = "", gop: int = 15) -> list[bytes]:
    """Annex-B H.264 access units, one per image, from libx264 through PyAV (not our writer)."""
    from fractions import Fraction

    import av

    h, w = images[0].shape[:2]
    ctx = av.CodecContext.create("libx264", "w")
    ctx.width, ctx.height, ctx.pix_fmt = w, h, "yuv420p"
    ctx.time_base, ctx.framerate = Fraction(1, 30), Fraction(30, 1)
    ctx.gop_size, ctx.max_b_frames = gop, 0
    params = "log-level=error" + (":" + x264_params if x264_params else "")
    ctx.options = {"crf": "10", "preset": "veryfast", "tune": "zerolatency", "x264-params": params}
    out: list[bytes] = []
    for i, img in enumerate(images):
        vf = av.VideoFrame.from_ndarray(np.ascontiguousarray(img), format="bgr24")
        vf.pts = i
        out += [bytes(p) for p in ctx.encode(vf)]
    out += [bytes(p) for p in ctx.encode(None)]
    return out


# A ZED's real [LEFT_CAM_2K] / [RIGHT_CAM_2K] (`head -22 SN*.conf` of a ZED quoted in a public
# repository's notes; the same search finds airo-mono's ZED 2i with fx 1067.91 at 2K). Its
# [STEREO] section was not quoted: ZED2I_CONF's is used with it (a fixture for the frame layout,
# not one camera's calibration).
ZED_2K_EYES = """[LEFT_CAM_2K]
fx=1064.82
fy=1065.07
cx=1099.05
cy=628.813
k1=-0.0634518
k2=0.0401532
p1=-0.000375119
p2=0.00074809
k3=-0.0161231

[RIGHT_CAM_2K]
fx=1065.27
fy=1065.34
cx=1133.31
cy=654.957
k1=-0.0587747
k2=0.0322036
p1=5.85653e-05
p2=-0.000297978
k3=-0.0123602
"""
ZED_2K_CONF = (
    ZED_2K_EYES
    + "\n[STEREO]\nBaseline=120.042\nTY=-0.252054\nTZ=0.432304\n"
    + "CV_2K=0.00391325\nRX_2K=0.00305798\nRZ_2K=0.00347634\n"
)


# --- AprilTag detection bags through rosbags' typestore with the detectors' own .msg files -----

# berndpfrommer/apriltag_detector_msgs, commit 1fc3039 (msg/Apriltag.msg,
# msg/ApriltagArrayStamped.msg; license header left out): what TagSLAM's ROS 2 detector
# (ros-misc-utilities/apriltag_detector, src/apriltag_detector_ros2.cpp at 9cea553) publishes on
# `~/tags`: corners[j] = the AprilTag library's p[j], center = c, family "tf36h11", border 1,
# bits = family->nbits.
APRILTAG_DETECTOR_MSGS = {
    "apriltag_detector_msgs/msg/Apriltag": """# Apriltag
# This message contains an Apriltag Detection
int32 id                       # Id of the apriltag in its tag family, eg. 0
string family                  # Tag family, eg. tf36h11
int32 hamming                  # Hamming distance
int32 border                   # Black border width
int32 bits                     # Bits, tf36h11 has 6 bits
float32 decision_margin        # higher means better decode (for small tags)
geometry_msgs/Point center     # Center of this apriltag
geometry_msgs/Point[4] corners # Corners of this apriltag
""",
    "apriltag_detector_msgs/msg/ApriltagArrayStamped": """# ApriltagArrayStamped
std_msgs/Header header
Apriltag[] apriltags
""",
}
# christianrauch/apriltag_msgs, commit 84bd66c (msg/*.msg): what christianrauch/apriltag_ros
# (src/AprilTagNode.cpp at beffb4c) publishes on `detections` from `image_rect`: corners =
# memcpy of det->p, centre = det->c, family = det->family->name ("36h11").
APRILTAG_MSGS_CHRISTIANRAUCH = {
    "apriltag_msgs/msg/Point": "float64 x\nfloat64 y\n",
    "apriltag_msgs/msg/AprilTagDetection": """string family
int32 id
int32 hamming
float32 goodness
float32 decision_margin
Point centre                    # centre in (x,y) pixel coordinates
Point[4] corners                # corners of tag ((x1,y1),(x2,y2),...)
float64[9] homography           # 3x3 row-major homography matrix
""",
    "apriltag_msgs/msg/AprilTagDetectionArray": """std_msgs/Header header
AprilTagDetection[] detections
""",
}


def detector_typestore(definitions: dict[str, str]):
    """Stores.ROS2_HUMBLE plus the given .msg texts, registered by rosbags itself."""
    from rosbags.typesys import get_types_from_msg

    ts = get_typestore(Stores.ROS2_HUMBLE)
    types: dict = {}
    for name, text in definitions.items():
        types.update(get_types_from_msg(text, name))
    ts.register(types)
    return ts


@dataclass
class DetectorCamera:
    """One camera of a detection bag: its tag topic, camera_info topic and what it says, and per
    frame (stamp ns, [(tag id, (4, 2) corners in the AprilTag library's order p[0..3])])."""

    tag_topic: str
    info_topic: str
    info: CameraInfoSpec
    frames: list[tuple[int, list[tuple[int, np.ndarray]]]]


def detection_bag(
    path: Path, cameras: Sequence[DetectorCamera], detector: str, mcap: bool = True
) -> Path:
    """A rosbag2 MCAP bag (message definitions stored in it, as `ros2 bag record` does) of the
    detector's messages and each camera's camera_info. detector: "apriltag_detector" (TagSLAM's
    ROS 2 detector, apriltag_detector_msgs/ApriltagArrayStamped) or "apriltag_ros"
    (christianrauch, apriltag_msgs/AprilTagDetectionArray). mcap=False: an sqlite3 bag with its
    message_definitions table emptied, as bags recorded before rosbag2 stored definitions
    (Humble and older) have none: the reader must bring its own."""
    from rosbags.rosbag2 import StoragePlugin
    from rosbags.rosbag2 import Writer as Writer2

    defs = (
        APRILTAG_DETECTOR_MSGS if detector == "apriltag_detector" else APRILTAG_MSGS_CHRISTIANRAUCH
    )
    ts = detector_typestore(defs)
    T = ts.types
    msgtype = (
        "apriltag_detector_msgs/msg/ApriltagArrayStamped"
        if detector == "apriltag_detector"
        else "apriltag_msgs/msg/AprilTagDetectionArray"
    )

    def tag(i: int, c: np.ndarray):
        if detector == "apriltag_detector":
            Pt = T["geometry_msgs/msg/Point"]
            return T["apriltag_detector_msgs/msg/Apriltag"](
                id=i, family="tf36h11", hamming=0, border=1, bits=36, decision_margin=80.0,
                center=Pt(x=float(c[:, 0].mean()), y=float(c[:, 1].mean()), z=0.0),
                corners=[Pt(x=float(u), y=float(v), z=0.0) for u, v in c],
            )  # fmt: skip
        Pt = T["apriltag_msgs/msg/Point"]
        return T["apriltag_msgs/msg/AprilTagDetection"](
            family="36h11", id=i, hamming=0, goodness=0.0, decision_margin=80.0,
            centre=Pt(x=float(c[:, 0].mean()), y=float(c[:, 1].mean())),
            corners=[Pt(x=float(u), y=float(v)) for u, v in c], homography=np.zeros(9),
        )  # fmt: skip

    storage = StoragePlugin.MCAP if mcap else StoragePlugin.SQLITE3
    with Writer2(path, version=9 if mcap else 8, storage_plugin=storage) as w:
        for cam in cameras:
            c_tags = w.add_connection(cam.tag_topic, msgtype, typestore=ts)
            c_info = w.add_connection(cam.info_topic, "sensor_msgs/msg/CameraInfo", typestore=ts)
            for stamp, tags in cam.frames:
                h = _header(T, stamp, "camera_optical_frame", False)
                info = _camera_info(T, h, cam.info, False)
                w.write(c_info, stamp + 1_000_000, ts.serialize_cdr(info, info.__msgtype__))
                field = "apriltags" if detector == "apriltag_detector" else "detections"
                msg = T[msgtype](header=h, **{field: [tag(i, c) for i, c in tags]})
                w.write(c_tags, stamp + 9_000_000, ts.serialize_cdr(msg, msg.__msgtype__))
    if not mcap:
        import sqlite3

        for db in path.glob("*.db3"):
            with sqlite3.connect(db) as con:
                con.execute("DELETE FROM message_definitions")
    return path
