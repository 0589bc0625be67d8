"""Test-data writer: a .svo2 laid out like the ZED SDK's (as far as public sources document it)
and the matching factory calibration file SN<serial>.conf.

The .svo2 layout follows RadarML/open-svo2 (docs/format.md, metadata.py); see
docs/recordings-zed.md for which parts are verified and which are guesses (message encodings,
the IMU topics, which are not written here).
"""

from __future__ import annotations

import base64
import json
from collections.abc import Iterable
from fractions import Fraction
from pathlib import Path

import av
import cv2
import numpy as np
from mcap.writer import CompressionType, Writer

from extcal_graph.atomic import atomic_path, write_text_atomic
from extcal_graph.sources.svo2 import (
    FOOTER_TOPIC,
    HEADER_TOPIC,
    SVO_HEADER,
    pack_frame_message,
    video_topic,
)
from extcal_graph.sources.zed_conf import (
    MM_TO_M,
    ZED_MODES,
    CameraCalib,
    StereoCalib,
    rectify_transforms,
)

_ENCODERS = {"h264": "libx264", "h265": "libx265", "hevc": "libx265"}


def write_svo2(
    path: str | Path,
    serial: str | int,
    frames: Iterable[tuple[int, np.ndarray, np.ndarray]],
    fps: int = 30,
    codec: str = "h264",
    crf: int = 12,
    gop: int = 15,
    sdk_version: str = "5.0.0",
) -> Path:
    """Encode (timestamp_ns, left_bgr, right_bgr) raw (unrectified) pairs into a .svo2 file.

    Frames are streamed: only one pair is held at a time. Written atomically.
    """
    path = Path(path)
    enc_name = _ENCODERS[codec.lower()]
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        w = Writer(fh, compression=CompressionType.NONE)
        w.start(profile="", library="extcal-graph svo2_writer")
        header_ch = w.register_channel(HEADER_TOPIC, "json", 0)
        video_ch = w.register_channel(video_topic(serial), "", 0)
        footer_ch = w.register_channel(FOOTER_TOPIC, "json", 0)
        ctx = None
        stamps: list[int] = []
        last_key = 0
        queue: list[int] = []  # timestamps of frames sent to the encoder, not yet out
        for ts, left, right in frames:
            if left.shape != right.shape or left.ndim != 3:
                raise ValueError("left and right must be equal-size BGR images")
            h, wid = left.shape[:2]
            if ctx is None:
                ctx = av.CodecContext.create(enc_name, "w")
                ctx.width, ctx.height = 2 * wid, h
                ctx.pix_fmt = "yuv420p"
                ctx.time_base = Fraction(1, fps)
                ctx.framerate = Fraction(fps, 1)
                ctx.gop_size = gop
                ctx.max_b_frames = 0
                options = {"crf": str(crf), "preset": "veryfast", "tune": "zerolatency"}
                if enc_name == "libx265":
                    options["x265-params"] = "log-level=error"
                ctx.options = options
                header = _svo_header(serial, wid, h, fps, sdk_version)
                w.add_message(header_ch, int(ts), header, int(ts))
            sbs = np.ascontiguousarray(np.concatenate([left, right], axis=1))
            vf = av.VideoFrame.from_ndarray(sbs, format="bgr24")
            vf.pts = len(stamps) + len(queue)
            queue.append(int(ts))
            for pkt in ctx.encode(vf):
                last_key = _write_packet(w, video_ch, pkt, queue, stamps, last_key, wid, h)
        if ctx is not None:
            for pkt in ctx.encode(None):
                last_key = _write_packet(w, video_ch, pkt, queue, stamps, last_key, wid, h)
        footer = json.dumps({video_topic(serial): stamps}).encode()
        end = stamps[-1] if stamps else 0
        w.add_message(footer_ch, end, footer, end)
        w.finish()
    return path


def _write_packet(w, channel, pkt, queue, stamps, last_key, width, height) -> int:
    ts = queue.pop(0)
    frame_id = len(stamps)
    if pkt.is_keyframe:
        last_key = frame_id
    data = pack_frame_message(
        bytes(pkt), ts, 2 * width, height, frame_id, pkt.is_keyframe, last_key
    )
    w.add_message(channel, ts, data, ts, sequence=frame_id)
    stamps.append(ts)
    return last_key


def _svo_header(serial, width: int, height: int, fps: int, sdk_version: str) -> bytes:
    transform = [1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0]
    head = [width, height, int(serial), fps, 0, 8, 0, 1000, 0]
    tail = [0, 0, 0, 0, 5, 0, 0, 0, 0, 1, 0]
    raw = SVO_HEADER.pack(*head, *transform, *tail)
    # Word 24 (offset 0x60) is a float 1.0 in the documented sample; SVO_HEADER packs it as u32.
    raw = raw[:0x60] + np.float32(1.0).tobytes() + raw[0x64:]
    zeros = base64.b64encode(bytes(72)).decode()
    return json.dumps(
        {
            "header": base64.b64encode(raw).decode(),
            "Calib_acc": zeros,
            "Calib_gyro": zeros,
            "IMU_frequency": 0.0,
            "ZED_SDK_version": sdk_version,
            "version": "2.0.3",
        }
    ).encode()


def ideal_stereo_calib(
    fx: float,
    fy: float,
    cx: float,
    cy: float,
    width: int,
    height: int,
    baseline_m: float = 0.12,
    serial: str | None = None,
) -> StereoCalib:
    """A distortion-free, perfectly aligned pair (its rectification is the identity)."""
    eye = CameraCalib(fx=fx, fy=fy, cx=cx, cy=cy, distortion=np.zeros(5))
    return StereoCalib(
        serial=serial,
        width=width,
        height=height,
        resolution=ZED_MODES.get((width, height), "HD"),
        left=eye,
        right=eye,
        right_from_left_R=np.eye(3),
        right_from_left_t_m=np.array([-baseline_m, 0.0, 0.0]),
    )


def write_zed_conf(path: str | Path, calib: StereoCalib) -> Path:
    """Write `calib` as a factory-style SN<serial>.conf (per-resolution k1 k2 p1 p2 k3 layout).

    `path` may be a folder: the file is then named SN<calib.serial>.conf inside it.
    """
    path = Path(path)
    if path.is_dir():
        path = path / f"SN{calib.serial}.conf"
    res = calib.resolution
    lines = []
    for side, eye in (("LEFT", calib.left), ("RIGHT", calib.right)):
        d = list(np.asarray(eye.distortion, dtype=float)) + [0.0] * 5
        lines += [
            f"[{side}_CAM_{res}]",
            f"fx={eye.fx:.10g}",
            f"fy={eye.fy:.10g}",
            f"cx={eye.cx:.10g}",
            f"cy={eye.cy:.10g}",
            f"k1={d[0]:.10g}",
            f"k2={d[1]:.10g}",
            f"p1={d[2]:.10g}",
            f"p2={d[3]:.10g}",
            f"k3={d[4]:.10g}",
            "",
        ]
    rvec, _ = cv2.Rodrigues(np.asarray(calib.right_from_left_R, dtype=float))
    t_mm = np.asarray(calib.right_from_left_t_m, dtype=float) / MM_TO_M
    lines += [
        "[STEREO]",
        f"Baseline={-t_mm[0]:.10g}",
        f"TY={t_mm[1]:.10g}",
        f"TZ={t_mm[2]:.10g}",
        f"CV_{res}={rvec[1, 0]:.10g}",
        f"RX_{res}={rvec[0, 0]:.10g}",
        f"RZ_{res}={rvec[2, 0]:.10g}",
        "",
        "[MISC]",
        "Sensor_ID=0",
        "",
    ]
    return write_text_atomic(path, "\n".join(lines))


def unrectify_pair(
    calib: StereoCalib, left_rect: np.ndarray, right_rect: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Raw (distorted, unaligned) images whose rectification by `calib` gives the inputs back.

    The inputs must be rendered with the rectified intrinsics that stereo_rectification(calib)
    reports; each raw pixel samples the rectified image where rectification sends it.
    """
    R1, R2, P1, P2 = rectify_transforms(calib)
    out = []
    for eye, R, P, img in ((calib.left, R1, P1, left_rect), (calib.right, R2, P2, right_rect)):
        u, v = np.meshgrid(np.arange(calib.width), np.arange(calib.height))
        pts = np.stack([u, v], axis=-1).reshape(-1, 1, 2).astype(np.float64)
        crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-6)
        rect = cv2.undistortPoints(pts, eye.K, eye.distortion, R=R, P=P, criteria=crit)
        rect = rect.reshape(calib.height, calib.width, 2).astype(np.float32)
        out.append(cv2.remap(img, rect[..., 0], rect[..., 1], cv2.INTER_LINEAR))
    return out[0], out[1]
