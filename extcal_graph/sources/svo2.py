"""SDK-free reader of ZED .svo2 recordings: MCAP container + H.264/H.265 side-by-side video.

Layout (RadarML/open-svo2 docs/format.md and metadata.py, reverse-engineered from real files):
- MCAP topics `svo_header` (one JSON message; its "header" is a base64 128-byte struct: width,
  height, serial_number, fps as u32 at offsets 0, 4, 8, 12), `svo_footer` (JSON),
  `Camera_SN<serial>/side_by_side` (one video frame per message), `Camera_SN<serial>/sensors`.
- A side_by_side message: u32 total_size (= message length - 4), u32 payload_size, the H.264/H.265
  Annex-B access unit (left | right, side by side, unrectified), then a 56-byte footer whose u64
  at offset 24 is the frame timestamp (ns since the Unix epoch).
- No depth and no reliable calibration are stored: calibration comes from the camera's factory
  file SN<serial>.conf, depth is recomputed here with StereoSGBM.
"""

from __future__ import annotations

import base64
import json
import logging
import re
import struct
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path

import av
import numpy as np
from mcap.exceptions import McapError
from mcap.reader import make_reader

from extcal_graph.camera import IntrinsicsSigma, PinholeIntrinsics
from extcal_graph.errors import InputError
from extcal_graph.sources.base import Frame
from extcal_graph.sources.stereo_depth import StereoDepth, StereoDepthConfig, StereoFrame
from extcal_graph.sources.zed_conf import (
    Rectification,
    StereoCalib,
    calibrated_sizes,
    read_zed_conf,
    stereo_rectification,
)

log = logging.getLogger(__name__)

MCAP_MAGIC = b"\x89MCAP0\r\n"
SDK_SETTINGS_DIR = Path("/usr/local/zed/settings")
HEADER_TOPIC = "svo_header"
FOOTER_TOPIC = "svo_footer"
VIDEO_TOPIC_RE = re.compile(r"Camera_SN(\d+)/side_by_side")
FRAME_PREFIX = struct.Struct("<II")  # total_size (message length - 4), payload_size
# width, height, magic, 1, 2, -1, timestamp_ns, payload_size, frame_type, last_keyframe,
# frame_id, keyframe_id, padding (open-svo2 metadata.FrameFooter, a 56-byte ctypes struct)
FRAME_FOOTER = struct.Struct("<IIIiiiQIiiIi4x")
FOOTER_MAGIC = 0x5C002C00
SVO_HEADER = struct.Struct("<9I12f11I")  # 128 bytes: width, height, serial, fps, ...
SDK_FIX = (
    "open it with the ZED SDK instead (source=zed_sdk, needs the SDK's pyzed.sl and CUDA), "
    "or re-export it from ZED Explorer / ZED_SVO_Editor as an H.264/H.265 .svo2"
)


def video_topic(serial: str | int) -> str:
    return f"Camera_SN{serial}/side_by_side"


def pack_frame_message(
    payload: bytes,
    timestamp_ns: int,
    width: int,
    height: int,
    frame_id: int,
    keyframe: bool,
    last_keyframe: int,
) -> bytes:
    """One side_by_side message laid out as open-svo2 documents it."""
    footer = FRAME_FOOTER.pack(
        width,
        height,
        FOOTER_MAGIC,
        1,
        2,
        -1,
        int(timestamp_ns),
        len(payload),
        3 if keyframe else 0,
        int(last_keyframe),
        int(frame_id),
        int(last_keyframe),
    )
    total = FRAME_PREFIX.size + len(payload) + len(footer) - 4
    return FRAME_PREFIX.pack(total, len(payload)) + payload + footer


@dataclass(frozen=True)
class FrameRecord:
    """What a side_by_side message carries besides the pixels."""

    payload: bytes
    timestamp_ns: int
    frame_id: int | None
    keyframe: bool | None


def unpack_frame_message(data: bytes, log_time_ns: int, path: Path | None = None) -> FrameRecord:
    """Split a side_by_side message into the bitstream and its footer's timestamp.

    Raises InputError when the payload is not an H.264/H.265 bitstream (LOSSLESS or encrypted).
    """
    if len(data) < FRAME_PREFIX.size + 4:
        raise InputError(path, "a side_by_side message is too short to hold a frame", SDK_FIX)
    total, size = FRAME_PREFIX.unpack_from(data)
    payload = data[FRAME_PREFIX.size : FRAME_PREFIX.size + size]
    if total != len(data) - 4 or FRAME_PREFIX.size + size > len(data) or not _is_annexb(payload):
        raise InputError(
            path,
            "the video frames are not an H.264/H.265 stream (a LOSSLESS-compressed or encrypted "
            "recording?), which only the ZED SDK can decode",
            SDK_FIX,
        )
    tail = data[FRAME_PREFIX.size + size :]
    if len(tail) >= FRAME_FOOTER.size:
        f = FRAME_FOOTER.unpack_from(tail)
        ts = _timestamp_ns(f[6], log_time_ns)
        return FrameRecord(payload, ts, frame_id=f[10], keyframe=f[8] == 3)
    return FrameRecord(payload, int(log_time_ns), frame_id=None, keyframe=None)


def _timestamp_ns(footer_ts: int, log_time_ns: int) -> int:
    """The frame time in ns since the Unix epoch.

    The footer's u64 is documented as ns (open-svo2's table), but its own sample value
    (1738434526000) and some files hold milliseconds; the MCAP log_time is the frame time in ns
    (open-svo2: identical to the sensor stamps; Woz4tetra/auto-battlebot's SDK-free reader uses it
    as the frame time). A footer in ms (or 0) therefore gives the exact log_time, not ms * 1e6.
    """
    if log_time_ns > 0:
        if abs(footer_ts - log_time_ns) <= 1_000_000_000:
            return int(footer_ts)
        if footer_ts == 0 or abs(footer_ts * 1_000_000 - log_time_ns) < 1_000_000_000:
            return int(log_time_ns)
        return int(footer_ts)
    if 10**11 < footer_ts < 10**14:  # no log_time: a plausible epoch in ms
        return int(footer_ts) * 1_000_000
    return int(footer_ts)


def _is_annexb(payload: bytes) -> bool:
    head = bytes(payload[:4])
    return head == b"\x00\x00\x00\x01" or head[:3] == b"\x00\x00\x01"


def detect_codec(payload: bytes) -> str:
    """'h264' or 'hevc' from the first NAL unit header of an Annex-B access unit."""
    start = payload.find(b"\x00\x00\x01")
    if 0 <= start <= len(payload) - 5:
        b0, b1 = payload[start + 3], payload[start + 4]
        # HEVC's 2-byte NAL header: type in bits 1-6, layer 0 and temporal id 1 give b1 == 0x01.
        if b0 & 0x81 == 0 and b1 == 0x01 and (b0 >> 1) in (0, 1, 19, 20, 21, 32, 33, 34, 35, 39):
            return "hevc"
    return "h264"


@dataclass
class Svo2Info:
    """Metadata of one camera's stream inside a .svo2 file."""

    path: Path
    serial: str
    topic: str
    n_frames: int
    fps: float | None
    header: dict = field(default_factory=dict)


def probe_svo2(path: str | Path, serial: str | None = None) -> Svo2Info:
    """Check that `path` is an SDK-free-readable .svo2 and return its video stream's metadata."""
    p = Path(path)
    if not p.is_file():
        raise InputError(p, "recording does not exist", "check source.path")
    with p.open("rb") as fh:
        magic = fh.read(len(MCAP_MAGIC))
        if magic != MCAP_MAGIC:
            if p.suffix.lower() == ".svo":
                problem = "a legacy .svo recording (not MCAP): only the ZED SDK can read it"
            else:
                problem = (
                    "not an MCAP file, so not a plain .svo2 (an encrypted SVO, a legacy .svo, or "
                    "not a ZED recording)"
                )
            raise InputError(p, problem, SDK_FIX)
        fh.seek(0)
        try:
            reader = make_reader(fh)
            summary = reader.get_summary()
        except McapError as exc:
            raise InputError(
                p, f"the MCAP container is damaged ({exc})", "re-copy the file"
            ) from None
        if summary is None:
            raise InputError(
                p,
                "the MCAP file has no summary section (the recording was not closed cleanly)",
                "repair it with `mcap recover` (MCAP CLI) or re-export it with the ZED SDK",
            )
        topics = {ch.topic: cid for cid, ch in summary.channels.items()}
        videos = {m.group(1): t for t in topics if (m := VIDEO_TOPIC_RE.fullmatch(t))}
        if not videos:
            raise InputError(
                p,
                f"no Camera_SN<serial>/side_by_side stream (topics: {', '.join(sorted(topics))})",
                "pass a .svo2 written by the ZED SDK >= 4.1",
            )
        if serial is None:
            if len(videos) > 1:
                raise InputError(
                    p,
                    f"holds several cameras ({', '.join(sorted(videos))})",
                    "choose one with source.serial",
                )
            serial = next(iter(videos))
        elif str(serial) not in videos:
            raise InputError(
                p, f"no camera SN{serial} (has {', '.join(sorted(videos))})", "fix source.serial"
            )
        topic = videos[str(serial)]
        stats = summary.statistics
        if stats is not None:
            n = stats.channel_message_counts.get(topics[topic], 0)
        else:
            n = sum(1 for _ in reader.iter_messages(topics=[topic]))
        header: dict = {}
        fps = None
        if HEADER_TOPIC in topics:
            for _s, _c, msg in reader.iter_messages(topics=[HEADER_TOPIC]):
                try:
                    header = json.loads(msg.data)
                except (ValueError, UnicodeDecodeError):
                    log.warning("%s: svo_header is not JSON; ignored", p)
                break
            raw = header.get("header")
            if isinstance(raw, str):
                fps = _header_fps(raw, str(serial), p)
    return Svo2Info(
        path=p, serial=str(serial), topic=topic, n_frames=int(n), fps=fps, header=header
    )


def _header_fps(raw_b64: str, serial: str, path: Path) -> float | None:
    """fps from svo_header's base64 struct: the documented 128 bytes (open-svo2), or another
    length (older files carry 392 bytes) whose words 0-3 still read width, height, the stream's
    own serial and a plausible fps (the serial check is what makes that reading trustworthy)."""
    try:
        data = base64.b64decode(raw_b64, validate=True)
    except ValueError:
        log.warning("%s: svo_header 'header' is not base64; fps unknown", path)
        return None
    if len(data) < 16:
        log.warning("%s: svo_header 'header' is %d bytes; fps unknown", path, len(data))
        return None
    width, height, hdr_serial, fps = struct.unpack_from("<4I", data)
    if len(data) == SVO_HEADER.size:
        if str(hdr_serial) != serial:
            log.warning("%s: header serial %s != stream SN%s", path, hdr_serial, serial)
        return float(fps) or None
    if str(hdr_serial) == serial and 0 < fps <= 120 and 0 < width <= 8192 and 0 < height <= 8192:
        log.info("%s: %d-byte svo_header struct (not 128); read its first words", path, len(data))
        return float(fps)
    log.warning(
        "%s: svo_header 'header' is a %d-byte struct whose first words are not width, height, "
        "serial, fps; fps unknown",
        path,
        len(data),
    )
    return None


def iter_frame_records(info: Svo2Info) -> Iterator[FrameRecord]:
    """The side_by_side messages in recording order, one at a time."""
    with info.path.open("rb") as fh:
        reader = make_reader(fh)
        for _schema, _channel, msg in reader.iter_messages(topics=[info.topic]):
            yield unpack_frame_message(msg.data, msg.log_time, info.path)


# Intra-refresh H.264 (no IDR frame; a recovery-point SEI instead) is decoded by FFmpeg only with
# this flag: by default it withholds every picture before the first recovery point (0 or a few
# frames of a short recording come out). Pictures it marks corrupt are yielded: before the first
# clean picture (an intra-refresh stream's start) they are counted in one warning; after it (a
# damaged packet: FFmpeg conceals the broken macroblocks, e.g. green) each gets its own warning.
DECODER_OPTIONS = {"flags": "+output_corrupt"}


def decode_side_by_side(info: Svo2Info) -> Iterator[tuple[int, int, np.ndarray]]:
    """(index, timestamp_ns, side-by-side BGR image) for every frame, decoded with PyAV."""
    ctx = None
    pending: dict[int, int] = {}  # pts -> timestamp, bounded by the decoder's reorder depth
    corrupt = [0, 0]  # [corrupt before the first clean picture, clean pictures seen]
    index = 0
    for rec in iter_frame_records(info):
        if ctx is None:
            ctx = av.CodecContext.create(detect_codec(rec.payload), "r")
            ctx.options = dict(DECODER_OPTIONS)
        packet = av.Packet(rec.payload)
        packet.pts = index
        pending[index] = rec.timestamp_ns
        index += 1
        try:
            decoded = ctx.decode(packet)
        except av.error.InvalidDataError as exc:
            raise InputError(
                info.path, f"frame {index - 1} does not decode ({exc})", SDK_FIX
            ) from None
        for fr in decoded:
            yield from _emit(fr, pending, info, corrupt)
    if ctx is not None:
        for fr in ctx.decode(None):
            yield from _emit(fr, pending, info, corrupt)
    for pts in sorted(pending):
        log.warning("%s: frame %d was never decoded (dropped)", info.path, pts)
    if corrupt[0]:
        log.warning(
            "%s: %d frame(s) decoded before the stream's first full intra refresh (it has no "
            "IDR frame) are incomplete pictures; tags in their unrefreshed parts are missed",
            info.path,
            corrupt[0],
        )


def _emit(fr: av.VideoFrame, pending: dict[int, int], info: Svo2Info, corrupt: list[int]):
    pts = fr.pts if fr.pts is not None else min(pending)
    if not fr.is_corrupt:
        corrupt[1] += 1
    elif corrupt[1] == 0:
        corrupt[0] += 1
    else:
        log.warning(
            "%s: frame %s decoded with errors (FFmpeg marks the picture corrupt: a damaged packet "
            "in the recording; the broken blocks are filled in, often green): tags in that part "
            "are missed or misplaced; drop the frame (collect.frame_stride / a shorter range) or "
            "re-copy the file",
            info.path,
            pts,
        )
    ts = pending.pop(pts, None)
    if ts is None:
        log.warning("%s: decoder returned an unknown frame (pts %s)", info.path, fr.pts)
        return
    yield pts, ts, fr.to_ndarray(format="bgr24")


class Svo2Stream:
    """CameraStream over one camera of a .svo2 file: rectified left image + SGBM depth (matched
    when a frame's depth is read: see StereoFrame)."""

    def __init__(
        self,
        path: str | Path,
        conf: str | Path | None = None,
        serial: str | None = None,
        name: str | None = None,
        depth: bool = True,
        stereo: StereoDepthConfig | None = None,
        depth_confidence_threshold: float | None = None,
        resolution: str | None = None,
    ) -> None:
        self.info = probe_svo2(path, serial)
        self.serial = self.info.serial
        self.name = name if name is not None else self.info.serial
        self.path = self.info.path
        frames = decode_side_by_side(self.info)
        first = next(frames, None)
        frames.close()
        if first is None:
            raise InputError(self.path, "the recording holds no video frame", "record again")
        h2, w2 = first[2].shape[:2]
        conf_path = Path(conf) if conf is not None else _default_conf(self.path, self.serial)
        self.layout = stereo_layout(w2, h2, calibrated_sizes(conf_path, self.serial), resolution)
        if self.layout == "side_by_side" and w2 % 2:
            raise InputError(self.path, f"side-by-side width {w2} is odd", SDK_FIX)
        w, h = (w2 // 2, h2) if self.layout == "side_by_side" else (w2, h2 // 2)
        self.calib: StereoCalib = read_zed_conf(conf_path, w, h, self.serial, resolution)
        self.rectification: Rectification = stereo_rectification(self.calib)
        self.intrinsics: PinholeIntrinsics = self.rectification.intrinsics
        self.intrinsics_sigma = IntrinsicsSigma.default(self.intrinsics, "zed_factory")
        self.compute_depth = depth
        cfg = stereo if stereo is not None else StereoDepthConfig()
        if depth_confidence_threshold is not None:
            cfg = replace(cfg, confidence_threshold=float(depth_confidence_threshold))
        self.stereo_config = cfg
        self._matcher: StereoDepth | None = None

    def __len__(self) -> int:
        return self.info.n_frames

    def timestamps_ns(self) -> np.ndarray:
        """Frame timestamps from the message footers, without decoding any video."""
        return np.array([r.timestamp_ns for r in iter_frame_records(self.info)], dtype=np.int64)

    def frames(self, indices: Iterable[int] | None = None) -> Iterator[Frame]:
        """Frames in order; with `indices`, only those are rectified and get depth."""
        wanted = None if indices is None else set(int(i) for i in indices)
        last = None if wanted is None else (max(wanted) if wanted else -1)
        decoded = decode_side_by_side(self.info)
        try:
            for index, ts, sbs in decoded:
                if last is not None and index > last:
                    return
                if wanted is not None and index not in wanted:
                    continue
                yield self._frame(index, ts, sbs)
        finally:
            decoded.close()

    def _frame(self, index: int, ts: int, sbs: np.ndarray) -> Frame:
        if self.layout == "top_bottom":
            h = sbs.shape[0] // 2
            left, right = self.rectification.rectify(sbs[:h], sbs[h:])
        else:
            w = sbs.shape[1] // 2
            left, right = self.rectification.rectify(sbs[:, :w], sbs[:, w:])
        if not self.compute_depth:
            return Frame(index=index, timestamp_ns=ts, image=left)
        if self._matcher is None:
            self._matcher = StereoDepth(
                self.intrinsics.fx, self.rectification.baseline_m, self.stereo_config
            )
        frame = StereoFrame(index, ts, left, right, self._matcher)  # matched when asked for
        if log.isEnabledFor(logging.DEBUG):
            log_depth_sanity(log, self.name, index, frame.depth_m)
        return frame


def stereo_layout(
    width: int, height: int, calibrated: set[tuple[int, int]], resolution: str | None = None
) -> str:
    """'side_by_side' (left | right) or 'top_bottom' (left over right) for a decoded frame size.

    Side by side unless only the stacked reading gives a ZED mode the conf file calibrates (one
    SDK-free tool reports HD2K stored as 2208x2484: 2 x 2208 exceeds H.264's 4096-pixel width).
    """
    if resolution is None and (width // 2, height) not in calibrated:
        if height % 2 == 0 and (width, height // 2) in calibrated:
            log.info("%dx%d frames: left eye over right eye (top/bottom)", width, height)
            return "top_bottom"
    return "side_by_side"


def _default_conf(recording: Path, serial: str) -> Path:
    """SN<serial>.conf beside the recording, else where the ZED SDK keeps it on Linux."""
    for folder in (recording.parent, SDK_SETTINGS_DIR):
        if (folder / f"SN{serial}.conf").is_file():
            return folder
    return recording.parent


def log_depth_sanity(logger: logging.Logger, name: str, index: int, depth_m: np.ndarray) -> None:
    """Debug log of min/median/max of a sample of the valid depth (catches mm-vs-m mistakes)."""
    sample = depth_m[::8, ::8]
    ok = sample[np.isfinite(sample) & (sample > 0)]
    if ok.size == 0:
        logger.debug("%s frame %d: no valid depth", name, index)
        return
    logger.debug(
        "%s frame %d: depth min/median/max %.3f/%.3f/%.3f m over %d sampled px (%.0f%% valid)",
        name,
        index,
        float(ok.min()),
        float(np.median(ok)),
        float(ok.max()),
        ok.size,
        100.0 * ok.size / sample.size,
    )
