"""ROS bags (read with rosbags: no ROS install): ROS 2 bags (.mcap / .db3) recorded from
zed-ros2-wrapper, and ROS 1 .bag files from zed-ros-wrapper (CameraInfo fields K/D/P, ROS 1
serialization; same topic names as the wrapper's pre-5.1 ones below).

Default topics (stereolabs/zed-ros2-wrapper, zed_camera_component_video_depth.cpp), under the
node's prefix /<camera_name>/<node_name>/ (launch defaults /zed/zed_node/):
- rectified left image: `left/color/rect/image` or `rgb/color/rect/image` (wrapper >= 5.1; rgb is
  the one advertised by default), `left/image_rect_color` or `rgb/image_rect_color` (older), as
  sensor_msgs/Image or (image_transport) `<topic>/compressed` sensor_msgs/CompressedImage;
- depth: `depth/depth_registered`, 32FC1 metres; with `depth.openni_depth_mode` the wrapper
  publishes `sensor_msgs::image_encodings::MONO16` ("mono16") millimetres (some releases on
  `depth/depth_raw_registered`); "16UC1" millimetres is read too;
- confidence: `confidence/confidence_map`, 32FC1 in the ZED convention (1..100, LOW = confident);
- camera_info: image_transport's sibling `<image topic's parent>/camera_info`.
A bag may hold several cameras (one prefix each); each becomes one CameraStream.
"""

from __future__ import annotations

import logging
import struct
from collections import OrderedDict, deque
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from rosbags.highlevel import AnyReader, AnyReaderError
from rosbags.rosbag1 import ReaderError as Ros1ReaderError
from rosbags.rosbag2 import ReaderError
from rosbags.typesys import Stores, get_typestore

from extcal_graph.camera import IntrinsicsSigma, PinholeIntrinsics
from extcal_graph.errors import InputError
from extcal_graph.sources.base import Frame

log = logging.getLogger(__name__)

MM_TO_M = 1e-3
IMAGE_SUFFIXES = (
    "left/color/rect/image",
    "rgb/color/rect/image",
    "left/image_rect_color",
    "rgb/image_rect_color",
    "left/gray/rect/image",
    "rgb/gray/rect/image",
    "left_gray/image_rect_gray",
    "rgb_gray/image_rect_gray",
)
DEPTH_SUFFIX = "depth/depth_registered"
DEPTH_SUFFIXES = (DEPTH_SUFFIX, "depth/depth_raw_registered")  # the second: openni mode, older
CONFIDENCE_SUFFIX = "confidence/confidence_map"
IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")
_PENDING_MAX = 16  # images waiting for their depth/confidence: bounds memory on broken bags


@dataclass(frozen=True)
class ZedRosTopics:
    """Topic names of one camera; None = derive from the wrapper's defaults under its prefix."""

    image: str | None = None
    depth: str | None = None
    confidence: str | None = None
    camera_info: str | None = None


def _stamp_ns(msg) -> int:
    return int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)


def _raw_stamp_ns(raw: bytes | memoryview, ros1: bool = False) -> int | None:
    """Header stamp straight from the bytes (every message here starts with a std_msgs/Header):
    ROS 2 CDR (4-byte encapsulation, then int32 sec, uint32 nanosec) or ROS 1 (little-endian
    uint32 seq, uint32 sec, uint32 nsec)."""
    if ros1:
        if len(raw) < 12:
            return None
        sec, nsec = struct.unpack_from("<II", raw, 4)
        return sec * 1_000_000_000 + nsec
    if len(raw) < 12 or raw[0] != 0 or raw[1] not in (0, 1):
        return None
    fmt = "<iI" if raw[1] == 1 else ">iI"  # CDR_LE / CDR_BE encapsulation
    sec, nsec = struct.unpack_from(fmt, raw, 4)
    return sec * 1_000_000_000 + nsec


def _message_stamp_ns(reader: AnyReader, conn, raw: bytes | memoryview) -> int:
    """Header stamp of a message: from its raw bytes, else by deserializing it."""
    stamp = _raw_stamp_ns(raw, ros1=not reader.is2)
    return stamp if stamp is not None else _stamp_ns(reader.deserialize(raw, conn.msgtype))


def _field(msg, name: str):
    """A message field by its ROS 2 name, or its ROS 1 spelling (CameraInfo's K, D, R, P)."""
    return getattr(msg, name) if hasattr(msg, name) else getattr(msg, name.upper())


def camera_info_topic(image_topic: str) -> str:
    """image_transport's getCameraInfoTopic: the image topic's sibling named camera_info."""
    return image_topic.removesuffix("/compressed").rsplit("/", 1)[0] + "/camera_info"


def _split_prefix(topic: str) -> tuple[str, str] | None:
    base = topic.removesuffix("/compressed")
    for suffix in IMAGE_SUFFIXES:
        if base.endswith("/" + suffix) or base == suffix:
            return base[: len(base) - len(suffix)], suffix
    return None


def discover_cameras(topics: dict[str, str]) -> dict[str, ZedRosTopics]:
    """Camera prefix -> topics found in a bag ({topic: msgtype}), by the wrapper's default names."""
    found: dict[str, tuple[int, bool, str]] = {}
    for topic, msgtype in topics.items():
        if msgtype not in IMAGE_TYPES:
            continue
        split = _split_prefix(topic)
        if split is None:
            continue
        prefix, suffix = split
        rank = (IMAGE_SUFFIXES.index(suffix), topic.endswith("/compressed"), topic)
        if prefix not in found or rank < found[prefix]:
            found[prefix] = rank
    out = {}
    for prefix, (_r, _c, image) in sorted(found.items()):
        depth = next((prefix + d for d in DEPTH_SUFFIXES if prefix + d in topics), None)
        conf = prefix + CONFIDENCE_SUFFIX
        info = camera_info_topic(image)
        if info not in topics and image + "/camera_info" in topics:
            info = image + "/camera_info"
        out[prefix] = ZedRosTopics(
            image=image,
            depth=depth,
            confidence=conf if conf in topics else None,
            camera_info=info if info in topics else None,
        )
    return out


def _side_prefixes(topics: dict[str, str]) -> dict[str, list[str]]:
    """Camera prefix -> the wrapper topics found under it other than the image (depth,
    confidence, the camera_info of any wrapper image name), by the wrapper's default names."""
    tails = [*DEPTH_SUFFIXES, CONFIDENCE_SUFFIX]
    tails += sorted({camera_info_topic("/" + s).lstrip("/") for s in IMAGE_SUFFIXES})
    out: dict[str, list[str]] = {}
    for topic in sorted(topics):
        for tail in tails:
            if topic.endswith("/" + tail):
                out.setdefault(topic[: len(topic) - len(tail)], []).append(topic)
                break
    return out


def incomplete_cameras(topics: dict[str, str]) -> dict[str, list[str]]:
    """Camera prefixes with wrapper topics (camera_info, depth, confidence) but no image topic
    of a name the wrapper uses: prefix -> the topics found."""
    with_image = set(discover_cameras(topics))
    return {k: v for k, v in _side_prefixes(topics).items() if k not in with_image}


def _camera_name(prefix: str, bag: Path, n_cameras: int) -> str:
    if n_cameras == 1:
        return bag.stem if bag.suffix in (".mcap", ".db3", ".bag") else bag.name
    parts = [p for p in prefix.strip("/").split("/") if p]
    return parts[0] if parts else bag.name


def _open_reader(path: Path) -> AnyReader:
    try:
        reader = AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
        reader.open()
    except (AnyReaderError, ReaderError, Ros1ReaderError, OSError, ValueError, KeyError) as exc:
        raise InputError(
            path,
            f"not a readable ROS bag ({exc})",
            "give a ROS 2 bag folder (with metadata.yaml), its .mcap / .db3 file, or a ROS 1 .bag",
        ) from None
    return reader


def open_rosbag2(
    path: str | Path,
    topics: ZedRosTopics | None = None,
    name: str | None = None,
    depth: bool = True,
) -> list[RosbagCameraStream]:
    """One CameraStream per camera of the bag (explicit `topics` select a single camera)."""
    p = Path(path)
    if not p.exists():
        raise InputError(p, "recording does not exist", "check source.path")
    reader = _open_reader(p)
    try:
        available = {c.topic: c.msgtype for c in reader.connections}
    finally:
        reader.close()
    if topics is not None and topics.image is not None:
        split = _split_prefix(topics.image)
        prefix = split[0] if split else topics.image.rsplit("/", 1)[0] + "/"
        d = discover_cameras(available).get(prefix, ZedRosTopics())
        if d.camera_info is None and camera_info_topic(topics.image) in available:
            d = ZedRosTopics(d.image, d.depth, d.confidence, camera_info_topic(topics.image))
        chosen = {
            prefix: ZedRosTopics(
                image=topics.image,
                depth=topics.depth if topics.depth is not None else d.depth,
                confidence=topics.confidence if topics.confidence is not None else d.confidence,
                camera_info=(
                    topics.camera_info if topics.camera_info is not None else d.camera_info
                ),
            )
        }
    else:
        chosen = discover_cameras(available)
        partial = incomplete_cameras(available)
        if partial and chosen:  # naming the others by the bag alone would hide the gap
            raise _incomplete_camera_error(p, partial, chosen)
        if topics is not None:  # only depth/confidence/camera_info overridden
            chosen = {
                k: ZedRosTopics(
                    image=v.image,
                    depth=topics.depth or v.depth,
                    confidence=topics.confidence or v.confidence,
                    camera_info=topics.camera_info or v.camera_info,
                )
                for k, v in chosen.items()
            }
    if not chosen:
        image_topics = sorted(t for t, m in available.items() if m in IMAGE_TYPES)
        raise InputError(
            p,
            "no rectified left image of zed-ros2-wrapper found (looked for .../"
            + ", .../".join(IMAGE_SUFFIXES[:4])
            + f"; image topics in the bag: {', '.join(image_topics) or 'none'})",
            "name the topics: source.topics.image=/my/left/image (and .depth, .camera_info)",
        )
    streams = []
    for prefix, t in chosen.items():
        for label, topic in (("image", t.image), ("depth", t.depth), ("confidence", t.confidence)):
            if topic is not None and topic not in available:
                raise InputError(
                    p, f"{label} topic {topic} is not in the bag", "fix source.topics." + label
                )
        nm = (
            name
            if (name is not None and len(chosen) == 1)
            else _camera_name(prefix, p, len(chosen))
        )
        streams.append(RosbagCameraStream(p, t, nm, depth))
    return streams


def _incomplete_camera_error(
    path: Path, partial: dict[str, list[str]], chosen: dict[str, ZedRosTopics]
) -> InputError:
    n = len(partial) + len(chosen)
    parts = [
        f"camera {_camera_name(prefix, path, n)} ({prefix}) has {', '.join(found)} but no image "
        f"topic (looked for {prefix}{IMAGE_SUFFIXES[1]} and the wrapper's other names)"
        for prefix, found in sorted(partial.items())
    ]
    example = next(iter(chosen.values())).image
    return InputError(
        path,
        "; ".join(parts) + f"; the bag's complete cameras: {', '.join(sorted(chosen))}",
        "record the camera's rectified image topic too; to calibrate one complete camera alone "
        f"name its image: source.topics.image={example}",
    )


class RosbagCameraStream:
    """CameraStream over one camera of a ROS 2 bag; frames are paired with depth by header stamp."""

    def __init__(self, path: Path, topics: ZedRosTopics, name: str, depth: bool = True) -> None:
        self.path = Path(path)
        self.topics = topics
        self.name = name
        self.serial: str | None = None
        self.use_depth = depth
        reader = _open_reader(self.path)
        try:
            conns = {c.topic: c for c in reader.connections}
            self._n = sum(c.msgcount for c in reader.connections if c.topic == topics.image)
            self.intrinsics = self._read_intrinsics(reader, conns)
            self.intrinsics_sigma = IntrinsicsSigma.default(self.intrinsics, "camera_info")
        finally:
            reader.close()
        if self.use_depth and topics.depth is None:
            log.warning("%s (%s): no depth topic; frames carry no depth", self.path, name)

    def _read_intrinsics(self, reader: AnyReader, conns: dict) -> PinholeIntrinsics:
        topic = self.topics.camera_info
        if topic is None or topic not in conns:
            raise InputError(
                self.path,
                f"no camera_info for {self.topics.image} (looked for "
                f"{camera_info_topic(self.topics.image)})",
                "record the camera_info topic too, or name it: source.topics.camera_info=...",
            )
        for conn, _t, raw in reader.messages(connections=[conns[topic]]):
            msg = reader.deserialize(raw, conn.msgtype)
            P = np.asarray(_field(msg, "p"), dtype=float).reshape(3, 4)
            K = np.asarray(_field(msg, "k"), dtype=float).reshape(3, 3)
            use_p = P[0, 0] > 0 and P[1, 1] > 0
            fx, fy = (P[0, 0], P[1, 1]) if use_p else (K[0, 0], K[1, 1])
            cx, cy = (P[0, 2], P[1, 2]) if use_p else (K[0, 2], K[1, 2])
            d = np.asarray(_field(msg, "d"), dtype=float)
            if d.size and np.any(d != 0):
                log.warning(
                    "%s: %s has nonzero D for a rectified image; using P and no distortion",
                    self.path,
                    topic,
                )
            return PinholeIntrinsics(
                width=int(msg.width),
                height=int(msg.height),
                fx=float(fx),
                fy=float(fy),
                cx=float(cx),
                cy=float(cy),
            )
        raise InputError(self.path, f"{topic} holds no message", "record camera_info too")

    def __len__(self) -> int:
        return int(self._n)

    def timestamps_ns(self) -> np.ndarray:
        """Header stamps of the image messages, in bag order, without decoding pixels."""
        reader = _open_reader(self.path)
        try:
            conns = [c for c in reader.connections if c.topic == self.topics.image]
            out = [
                _message_stamp_ns(reader, c, raw)
                for c, _t, raw in reader.messages(connections=conns)
            ]
            return np.asarray(out, dtype=np.int64)
        finally:
            reader.close()

    def frames(self, indices: Iterable[int] | None = None) -> Iterator[Frame]:
        """Frames in bag order (Frame.index = position among image messages)."""
        wanted = None if indices is None else set(int(i) for i in indices)
        last = None if wanted is None else (max(wanted) if wanted else -1)
        t = self.topics
        side = {}
        if self.use_depth and t.depth is not None:
            side["depth"] = t.depth
        if self.use_depth and t.confidence is not None:
            side["confidence"] = t.confidence
        reader = _open_reader(self.path)
        try:
            conns = [c for c in reader.connections if c.topic in (t.image, *side.values())]
            pending: deque = deque()  # [index, stamp, image conn, raw]
            got: dict[str, OrderedDict] = {k: OrderedDict() for k in side}
            newest: dict[str, int] = {k: -1 for k in side}
            position = -1
            for conn, _lt, raw in reader.messages(connections=conns):
                stamp = _message_stamp_ns(reader, conn, raw)
                if conn.topic == t.image:
                    position += 1
                    if last is not None and position > last:
                        break
                    if wanted is None or position in wanted:
                        pending.append((position, stamp, conn, bytes(raw)))
                else:
                    kind = "depth" if conn.topic == side.get("depth") else "confidence"
                    got[kind][stamp] = (conn, bytes(raw))
                    newest[kind] = max(newest[kind], stamp)
                    while len(got[kind]) > _PENDING_MAX:
                        got[kind].popitem(last=False)
                while pending:
                    _i, st, _c, _r = pending[0]
                    done = all(st in got[k] or newest[k] > st for k in side)
                    if not done and len(pending) <= _PENDING_MAX:
                        break
                    yield self._frame(reader, pending.popleft(), got)
            while pending:
                yield self._frame(reader, pending.popleft(), got)
        finally:
            reader.close()

    def _frame(self, reader: AnyReader, item, got: dict[str, OrderedDict]) -> Frame:
        index, stamp, conn, raw = item
        where = f"{conn.topic}, message {index} (stamp {stamp} ns)"
        image = decode_image(reader.deserialize(raw, conn.msgtype), self.path, where)
        extra = {}
        for kind, store in got.items():
            hit = store.pop(stamp, None)
            if hit is None:
                log.debug("%s: frame %d (%d ns) has no %s", self.name, index, stamp, kind)
                continue
            c, r = hit
            at = f"{c.topic} (stamp {stamp} ns)"
            arr = decode_float_image(reader.deserialize(r, c.msgtype), kind, self.path, at)
            extra[kind] = arr
        return Frame(
            index=index,
            timestamp_ns=stamp,
            image=image,
            depth_m=extra.get("depth"),
            confidence=extra.get("confidence"),
        )


def _array(
    msg, dtype: np.dtype, channels: int, path: Path | None = None, where: str = "an image"
) -> np.ndarray:
    """The pixels of a sensor_msgs/Image; data, step and size that disagree with the encoding
    are an InputError naming `where` (topic and message)."""
    dt = np.dtype(dtype).newbyteorder(">" if msg.is_bigendian else "<")
    height, width, step = int(msg.height), int(msg.width), int(msg.step)
    n = width * channels * dt.itemsize
    size = int(np.asarray(msg.data).size)
    if width <= 0 or height <= 0 or step < n or size < height * step:
        per_pixel = size / (width * height) if width > 0 and height > 0 else float("nan")
        raise InputError(
            path,
            f"{where}: encoding {msg.encoding!r} needs {n} bytes a row ({width} px x "
            f"{channels * dt.itemsize} bytes), but step is {step} and the data holds {size} "
            f"bytes for {width}x{height} ({per_pixel:.3g} bytes a pixel)",
            "the image's encoding label does not match its data: fix the publisher's encoding "
            "(e.g. mono8 for 1 byte a pixel, bgra8 for 4) or re-record the topic",
        )
    row = np.frombuffer(np.asarray(msg.data, dtype=np.uint8).tobytes(), dtype=np.uint8)
    row = row[: height * step].reshape(height, step)
    arr = np.ascontiguousarray(row[:, :n]).view(dt)
    arr = arr.reshape(int(msg.height), int(msg.width), channels)
    return arr.astype(dt.newbyteorder("="), copy=False)


_IMAGE_ENCODINGS = {
    "bgra8": (4, cv2.COLOR_BGRA2BGR),
    "rgba8": (4, cv2.COLOR_RGBA2BGR),
    "bgr8": (3, None),
    "rgb8": (3, cv2.COLOR_RGB2BGR),
    "mono8": (1, None),
    "8uc1": (1, None),
    "8uc3": (3, None),
    "8uc4": (4, cv2.COLOR_BGRA2BGR),
}


def decode_image(msg, path: Path | None = None, where: str = "an image") -> np.ndarray:
    """sensor_msgs Image / CompressedImage -> (H, W, 3) BGR or (H, W) grey uint8; `where`
    (topic, message) is named in errors."""
    if hasattr(msg, "format"):
        buf = np.asarray(msg.data, dtype=np.uint8)
        img = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)
        if img is None:
            raise InputError(
                path, f"{where}: a CompressedImage ({msg.format!r}) does not decode", "re-record it"
            )
        if img.ndim == 3 and img.shape[2] == 4:
            img = cv2.cvtColor(img, cv2.COLOR_BGRA2BGR)
        return img
    enc = str(msg.encoding).lower()
    if enc not in _IMAGE_ENCODINGS:
        raise InputError(
            path,
            f"{where}: image encoding {msg.encoding!r} is not supported",
            f"record the left image as one of {', '.join(sorted(_IMAGE_ENCODINGS))}",
        )
    channels, code = _IMAGE_ENCODINGS[enc]
    arr = _array(msg, np.uint8, channels, path, where)
    if channels == 1:
        return arr[:, :, 0].copy()
    return cv2.cvtColor(arr, code) if code is not None else arr.copy()


def decode_float_image(
    msg, kind: str, path: Path | None = None, where: str = "an image"
) -> np.ndarray:
    """Depth (32FC1 metres, or 16UC1 / mono16 millimetres -> float32 metres) or 32FC1 confidence.

    mono16 is what zed-ros2-wrapper publishes with depth.openni_depth_mode (REP 118: 0 = none)."""
    if hasattr(msg, "format"):
        raise InputError(
            path,
            f"{where}: {kind} is a CompressedImage ({msg.format!r}); only raw sensor_msgs/Image "
            "is read",
            f"record the raw {kind} topic (not its compressedDepth transport)",
        )
    enc = str(msg.encoding).upper()
    if enc == "32FC1":
        return _array(msg, np.float32, 1, path, where)[:, :, 0].astype(np.float32)
    if enc in ("16UC1", "MONO16") and kind == "depth":
        mm = _array(msg, np.uint16, 1, path, where)[:, :, 0]
        out = mm.astype(np.float32) * np.float32(MM_TO_M)
        out[mm == 0] = np.nan
        return out
    raise InputError(
        path,
        f"{where}: {kind} encoding {msg.encoding!r} is not supported",
        "depth must be 32FC1 (metres) or 16UC1 / mono16 (millimetres); confidence 32FC1",
    )
