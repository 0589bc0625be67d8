"""Tag detections as input (source=detections), for users who already run a detector.

Two readers produce the same plain data (`CameraDetections`): ROS 1/2 bags of AprilTag
detection messages (`read_apriltag_bag`) and a documented parquet table
(`read_detections_parquet` / `write_detections_parquet`). Corners are always the raw
(distorted) pixels in OpenCV order TL, TR, BR, BL; `detections_to_observations` undistorts them
into what the graph consumes. Layouts and conventions: docs/detections-input.md.
"""

from __future__ import annotations

import bz2
import gzip
import hashlib
import json
import logging
import lzma
import os
import shutil
import tempfile
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from extcal_graph.atomic import atomic_path
from extcal_graph.camera import LENS_EQUIDISTANT, LENS_MODELS, LENS_PINHOLE, PinholeIntrinsics
from extcal_graph.errors import ConfigError, InputError, NoDataError
from extcal_graph.observations.data import CameraObservations, FrameObservation
from extcal_graph.sources.kalibr_yaml import read_cameras_yaml_entries
from extcal_graph.undistort import ideal_pinhole, undistort_corners_px, undistort_jacobians

log = logging.getLogger(__name__)

# AprilTag detectors (UMich apriltag 3; MIT/Kaess as in TagSLAM) report the corners
# counter-clockwise in the image, corner k at tag-frame point (-s/2,-s/2), (s/2,-s/2), (s/2,s/2),
# (-s/2,s/2) with +z out of the tag towards the viewer. OpenCV's ArUco detector labels the same
# physical AprilTag 36h11 with a different start corner: measured on OpenCV 5.1.0
# (DICT_APRILTAG_36h11) against pupil-apriltags 1.0.4 on one image, OpenCV's TL, TR, BR, BL are
# AprilTag corners 1, 0, 3, 2 (docs/detections-input.md). Our marker maps use OpenCV's labels.
APRILTAG_TO_OPENCV_CORNERS = (1, 0, 3, 2)

ROS1_APRILTAG_ARRAY = "apriltag_msgs/msg/ApriltagArrayStamped"  # TagSLAM / versavis layout
ROS2_APRILTAG_ARRAY = "apriltag_msgs/msg/AprilTagDetectionArray"  # christianrauch/apriltag_ros
# TagSLAM's ROS 2 detector (ros-misc-utilities/apriltag_detector before it moved to apriltag_msgs)
DETECTOR_APRILTAG_ARRAY = "apriltag_detector_msgs/msg/ApriltagArrayStamped"
APRILTAG_ARRAY_TYPES = {
    ROS1_APRILTAG_ARRAY: "apriltags",
    ROS2_APRILTAG_ARRAY: "detections",
    DETECTOR_APRILTAG_ARRAY: "apriltags",
}
CAMERA_INFO_TYPE = "sensor_msgs/msg/CameraInfo"
# sensor_msgs/distortion_models.h: EQUIDISTANT = "equidistant"; ROS 1 noetic adds FISHEYE =
# "fisheye", the same Kannala-Brandt model (theta_d = theta (1 + k1 theta^2 + ... + k4 theta^8))
CAMERA_INFO_EQUIDISTANT = ("equidistant", "fisheye")
# Which image a detector publishing this type finds corners in by default, i.e. which model of
# the camera_info applies (source.corners_image=auto): christianrauch/apriltag_ros subscribes
# `image_rect` and reads P; TagSLAM's detectors (MIT / UMich, both message types) subscribe
# `image`, fed with the raw image (K + D).
RECTIFIED_BY_DEFAULT = {
    ROS2_APRILTAG_ARRAY: True,
    ROS1_APRILTAG_ARRAY: False,
    DETECTOR_APRILTAG_ARRAY: False,
}
CORNERS_IMAGES = ("auto", "raw", "rectified")

# Message definitions used when a bag carries none (older ROS 2 bags).
APRILTAG_MSG_DEFINITIONS = {
    "apriltag_msgs/msg/Apriltag": (
        "int32 id\nstring family\nint32 hamming\nint32 border\nint32 bits\n"
        "geometry_msgs/Point center\ngeometry_msgs/Point[4] corners\n"
    ),
    ROS1_APRILTAG_ARRAY: "std_msgs/Header header\napriltag_msgs/Apriltag[] apriltags\n",
    "apriltag_msgs/msg/Point": "float64 x\nfloat64 y\n",
    "apriltag_msgs/msg/AprilTagDetection": (
        "string family\nint32 id\nint32 hamming\nfloat32 goodness\nfloat32 decision_margin\n"
        "apriltag_msgs/Point centre\napriltag_msgs/Point[4] corners\nfloat64[9] homography\n"
    ),
    ROS2_APRILTAG_ARRAY: ("std_msgs/Header header\napriltag_msgs/AprilTagDetection[] detections\n"),
    # berndpfrommer/apriltag_detector_msgs msg/Apriltag.msg, msg/ApriltagArrayStamped.msg
    # (commit 1fc3039; comments left out)
    "apriltag_detector_msgs/msg/Apriltag": (
        "int32 id\nstring family\nint32 hamming\nint32 border\nint32 bits\n"
        "float32 decision_margin\ngeometry_msgs/Point center\ngeometry_msgs/Point[4] corners\n"
    ),
    DETECTOR_APRILTAG_ARRAY: "std_msgs/Header header\nApriltag[] apriltags\n",
}

PARQUET_COLUMNS = ("camera", "frame", "timestamp_ns", "tag_id", "corners")
PARQUET_META_KEY = b"extcal_graph.detections"
PARQUET_SCHEMA = pa.schema(
    [
        ("camera", pa.string()),
        ("frame", pa.int64()),
        ("timestamp_ns", pa.int64()),
        ("tag_id", pa.int64()),
        ("corners", pa.list_(pa.list_(pa.float64(), 2), 4)),
    ]
)

IntrinsicsSource = str | Path | Mapping[str, PinholeIntrinsics] | None


@dataclass
class DetectionRecord:
    """One frame of one camera: ids (M,) and raw corners_px (M, 4, 2), TL TR BR BL, distorted."""

    frame_index: int
    timestamp_ns: int
    ids: np.ndarray
    corners_px: np.ndarray

    @property
    def n_tags(self) -> int:
        return int(self.ids.shape[0])


@dataclass
class CameraDetections:
    """All detections of one camera, with the intrinsics (distortion included) they were made in."""

    name: str
    intrinsics: PinholeIntrinsics
    frames: list[DetectionRecord]
    topic: str | None = None
    source: str = ""

    @property
    def n_detections(self) -> int:
        return sum(f.n_tags for f in self.frames)

    def frame_by_index(self) -> dict[int, DetectionRecord]:
        return {f.frame_index: f for f in self.frames}


@dataclass
class _Collected:
    stamps: list[int] = field(default_factory=list)
    ids: list[np.ndarray] = field(default_factory=list)
    corners: list[np.ndarray] = field(default_factory=list)


# ----------------------------------------------------------------------------------------------
# Compressed bags: decompressed once into a cache outside the repository.

_OPENERS = {".bz2": bz2.open, ".gz": gzip.open, ".xz": lzma.open}


def default_cache_dir() -> Path:
    """$XDG_CACHE_HOME/extcal-graph (or ~/.cache/extcal-graph)."""
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "extcal-graph"


def decompressed_path(path: str | Path, cache_dir: str | Path | None = None) -> Path:
    """`path` itself, or for a .bz2/.gz/.xz file its decompressed copy in the cache.

    The copy is keyed by the source's absolute path, size and mtime, written to a temporary file
    and renamed into place, so concurrent readers never see a partial file.
    """
    path = Path(path)
    opener = _OPENERS.get(path.suffix.lower())
    if opener is None:
        return path
    try:
        st = path.stat()
    except OSError as exc:
        raise InputError(path, f"cannot read the file ({exc.strerror})", "check the path") from exc
    key_text = f"{path.resolve()}|{st.st_size}|{st.st_mtime_ns}"
    key = hashlib.sha256(key_text.encode()).hexdigest()[:16]
    inner = Path(path.stem)  # "x.bag.bz2" -> "x.bag"
    name = f"{inner.stem}-{key}{inner.suffix}"
    candidates = [Path(cache_dir)] if cache_dir is not None else [default_cache_dir()]
    if cache_dir is None:
        candidates.append(Path(tempfile.gettempdir()) / "extcal-graph-cache")
    last_error: OSError | None = None
    for folder in candidates:
        target = folder / "bags" / name
        if target.is_file():
            return target
        try:
            target.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=f".{name}.", suffix=".part")
        except OSError as exc:
            last_error = exc
            continue
        try:
            with os.fdopen(fd, "wb") as out, opener(path, "rb") as src:
                shutil.copyfileobj(src, out, length=1 << 20)
            os.replace(tmp, target)
        except (OSError, EOFError, ValueError) as exc:
            Path(tmp).unlink(missing_ok=True)
            raise InputError(
                path,
                f"cannot decompress into {target.parent} ({exc})",
                "check that the archive is complete and the cache folder has free space",
            ) from exc
        return target
    raise InputError(
        path,
        f"no writable cache folder to decompress into ({last_error})",
        "set XDG_CACHE_HOME to a writable folder, or decompress the file yourself",
    )


# ----------------------------------------------------------------------------------------------
# ROS bags


# Node names that publish a camera's tags under their own name (`~/tags`): the camera is the
# namespace above (ros-misc-utilities/apriltag_detector's launch: namespace = the camera, node
# apriltag_detector, so /cam0/apriltag_detector/tags).
DETECTOR_NODE_NAMES = ("apriltag_detector",)


def camera_name_from_topic(topic: str) -> str:
    """Default camera name of a topic: its parent namespace (/cam_sync/cam0/tags -> cam0), the one
    above a detector node's own name (/cam0/apriltag_detector/tags -> cam0)."""
    parts = [p for p in topic.split("/") if p]
    if not parts:
        return topic
    if len(parts) >= 3 and parts[-2] in DETECTOR_NODE_NAMES:
        return parts[-3]
    return parts[-2] if len(parts) >= 2 else parts[-1]


def apriltag_typestore():
    """A ROS 2 typestore that also knows the apriltag_msgs types (for bags without definitions)."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    types: dict = {}
    for name, text in APRILTAG_MSG_DEFINITIONS.items():
        types.update(get_types_from_msg(text, name))
    store.register(types)
    return store


@contextmanager
def open_bag_reader(path: Path) -> Iterator:
    """An opened rosbags AnyReader (ROS 1 or 2), closed on exit; a bad bag is an InputError."""
    from rosbags.highlevel import AnyReader

    if not path.exists():
        raise InputError(path, "the bag does not exist", "check the path")
    try:
        reader = AnyReader([path], default_typestore=apriltag_typestore())
        reader.open()
    except Exception as exc:  # rosbags raises several unrelated classes for a bad bag
        raise InputError(
            path,
            f"cannot open as a ROS 1 (.bag) or ROS 2 bag ({type(exc).__name__}: {exc})",
            "give a ROS 1 .bag file (optionally .bz2) or a ROS 2 bag folder",
        ) from exc
    try:
        yield reader
    finally:
        reader.close()


def _stamp_ns(msg: object, bag_time_ns: int) -> int:
    header = getattr(msg, "header", None)
    stamp = getattr(header, "stamp", None)
    if stamp is None:
        return int(bag_time_ns)
    ns = int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)
    return ns if ns > 0 else int(bag_time_ns)


def _intrinsics_from_camera_info(
    topic: str, msg: object, path: Path, image: str = "raw"
) -> PinholeIntrinsics:
    """The camera of a sensor_msgs/CameraInfo: image="raw", K and D (the raw image's model);
    image="rectified", P's fx fy cx cy and no distortion (the rectified image's camera)."""

    def field(name: str, default=None):
        return getattr(msg, name, getattr(msg, name.upper(), default))

    size = {"width": int(msg.width), "height": int(msg.height)}
    if image == "rectified":
        P = np.asarray(field("p", []), dtype=float).reshape(-1)
        if P.size != 12 or P[0] <= 0 or P[5] <= 0:
            raise InputError(
                path,
                f"{topic}: CameraInfo P is not a valid projection matrix (an uncalibrated "
                "camera?), so the rectified camera of these detections is unknown",
                "publish a calibrated camera_info, or if the corners were found in the raw "
                "image set source.corners_image=raw (K + D)",
            )
        return PinholeIntrinsics(
            fx=float(P[0]), fy=float(P[5]), cx=float(P[2]), cy=float(P[6]), **size
        )
    K = np.asarray(field("k"), dtype=float).reshape(-1)
    D = np.asarray(field("d", []), dtype=float).reshape(-1)
    model = str(msg.distortion_model or "").lower()
    if K.size != 9 or K[0] <= 0 or K[4] <= 0:
        raise InputError(
            path, f"{topic}: CameraInfo K is not a valid camera matrix", "publish a calibrated K"
        )
    lens = LENS_PINHOLE
    if model in ("plumb_bob", "radtan", "") and D.size in (0, 4, 5):
        dist = D
    elif model == "rational_polynomial" and D.size >= 5 and np.all(D[5:] == 0):
        dist = D[:5]
    elif model in CAMERA_INFO_EQUIDISTANT and D.size == 4:
        dist, lens = D, LENS_EQUIDISTANT
    else:
        raise InputError(
            path,
            f"{topic}: CameraInfo distortion_model '{model}' with {D.size} coefficients "
            "is not supported for raw-image corners (supported: plumb_bob with 4 or 5 "
            "coefficients, equidistant with 4)",
            "calibrate with the plumb_bob or equidistant model, pass the intrinsics as a "
            "cameras.yaml, or if the corners were found in the rectified image set "
            "source.corners_image=rectified",
        )
    distortion = np.zeros(LENS_MODELS[lens])
    distortion[: dist.size] = dist
    return PinholeIntrinsics(
        fx=float(K[0]), fy=float(K[4]), cx=float(K[2]), cy=float(K[5]), distortion=distortion,
        lens=lens, **size,
    )  # fmt: skip


def _first_camera_infos(path: Path, topics: Mapping[str, str] | None = None) -> dict[str, object]:
    """Topic -> its first deserialized sensor_msgs/CameraInfo (only `topics` when given)."""
    out: dict[str, object] = {}
    with open_bag_reader(path) as reader:
        conns = [c for c in reader.connections if c.msgtype == CAMERA_INFO_TYPE]
        if topics is not None:
            conns = [c for c in conns if c.topic in topics]
        wanted = {c.topic for c in conns}
        for conn, _t_ns, raw in reader.messages(connections=conns):
            if conn.topic not in out:
                out[conn.topic] = reader.deserialize(raw, conn.msgtype)
            if len(out) == len(wanted):
                break
    return out


def read_camera_info_bag(
    bag_path: str | Path,
    topic_to_camera: Mapping[str, str] | None = None,
    cache_dir: str | Path | None = None,
    image: str = "raw",
) -> dict[str, PinholeIntrinsics]:
    """Intrinsics per camera (named by the topic's parent namespace, or topic_to_camera) from
    the first sensor_msgs/CameraInfo message of each topic: image="raw" K and D (corners found in
    the raw image), "rectified" P without distortion (corners found in the rectified image)."""
    path = decompressed_path(bag_path, cache_dir)
    infos = _first_camera_infos(path, topic_to_camera)
    return {
        (topic_to_camera or {}).get(t, camera_name_from_topic(t)): _intrinsics_from_camera_info(
            t, msg, Path(bag_path), image
        )
        for t, msg in infos.items()
    }


def _shared_namespace(a: str, b: str) -> list[str]:
    """The leading namespace segments two topics share (/cam0/tags, /cam0/x/info: [cam0])."""
    na, nb = [p for p in a.split("/") if p][:-1], [p for p in b.split("/") if p][:-1]
    out = []
    for x, y in zip(na, nb, strict=False):
        if x != y:
            break
        out.append(x)
    return out


def _camera_info_for(name: str, det_topic: str, infos: Mapping[str, object]) -> str | None:
    """The CameraInfo topic of a detection camera: the one named like it (its parent
    namespace), else the unique one whose namespace shared with the detection topic holds the
    camera's name (/cam0/detections and /cam0/zed_node/left/camera_info), else None."""
    named = [t for t in infos if camera_name_from_topic(t) == name]
    if len(named) == 1:
        return named[0]
    shared = {t: _shared_namespace(det_topic, t) for t in infos}
    scores = {t: len(v) for t, v in shared.items() if name in v}
    best = max(scores.values(), default=0)
    winners = [t for t, v in scores.items() if v == best]
    return winners[0] if best > 0 and len(winners) == 1 else None


def _camera_info_bag(source: IntrinsicsSource, bag_path: Path) -> Path | None:
    """The bag whose CameraInfo gives the intrinsics (None: a cameras.yaml or a mapping)."""
    if source is None:
        return bag_path
    if isinstance(source, Mapping) or Path(source).suffix.lower() in (".yaml", ".yml"):
        return None
    return Path(source)


def _resolve_intrinsics(
    source: IntrinsicsSource, bag_path: Path, cache_dir: str | Path | None
) -> tuple[dict[str, PinholeIntrinsics], dict[str, str], str]:
    """(intrinsics per camera, tag topic -> camera from a cameras.yaml, description)."""
    if source is None:
        return read_camera_info_bag(bag_path, cache_dir=cache_dir), {}, f"CameraInfo in {bag_path}"
    if isinstance(source, Mapping):
        return dict(source), {}, "intrinsics given by the caller"
    src = Path(source)
    if src.suffix.lower() in (".yaml", ".yml"):
        entries = read_cameras_yaml_entries(src)
        topics = {e.tag_topic: n for n, e in entries.items() if e.tag_topic}
        return {n: e.intrinsics for n, e in entries.items()}, topics, str(src)
    return read_camera_info_bag(src, cache_dir=cache_dir), {}, f"CameraInfo in {src}"


def _array_from_tags(
    tags: list, path: Path, topic: str, corner_map: tuple[int, int, int, int]
) -> tuple[np.ndarray, np.ndarray]:
    n = len(tags)
    ids = np.empty(n, dtype=np.int64)
    corners = np.empty((n, 4, 2), dtype=np.float64)
    for m, tag in enumerate(tags):
        ids[m] = int(tag.id)
        pts = tag.corners
        if len(pts) != 4:
            raise InputError(path, f"{topic}: a tag with {len(pts)} corners", "need 4 corners")
        for k in range(4):
            corners[m, k, 0] = pts[k].x
            corners[m, k, 1] = pts[k].y
    return ids, corners[:, list(corner_map), :]


def read_apriltag_bag(
    bag_path: str | Path,
    intrinsics_source: IntrinsicsSource = None,
    *,
    topic_to_camera: Mapping[str, str] | None = None,
    max_hamming: int | None = None,
    cache_dir: str | Path | None = None,
    corner_map: tuple[int, int, int, int] = APRILTAG_TO_OPENCV_CORNERS,
    corners_image: str = "auto",
) -> list[CameraDetections]:
    """Detections per camera from a ROS 1/2 bag of AprilTag detection arrays (apriltag_msgs,
    apriltag_detector_msgs).

    intrinsics_source: None (sensor_msgs/CameraInfo in the same bag), a cameras.yaml (kalibr /
    TagSLAM layout; its `tagtopic` entries name the topics), another bag with CameraInfo, or a
    mapping camera name -> PinholeIntrinsics. topic_to_camera overrides the topic -> camera names
    (only the topics it lists are read); by default a camera is named by the parent namespace of
    its topic (/cam_sync/cam0/tags -> cam0). `frame_index` is the rank of the header stamp among
    all distinct stamps in the bag, so equal stamps across cameras share a frame index.
    Messages with no tags are kept as empty frames. max_hamming drops tags decoded with more
    corrected bits. corner_map: message corner index of our TL, TR, BR, BL.
    corners_image (intrinsics from a CameraInfo only): which image the corners were found in,
    "raw" (K + D) or "rectified" (P, no distortion); "auto" = by the message type
    (RECTIFIED_BY_DEFAULT: AprilTagDetectionArray, christianrauch/apriltag_ros on image_rect,
    rectified; the ApriltagArrayStamped types raw).
    """
    if sorted(corner_map) != [0, 1, 2, 3]:
        raise ValueError(f"corner_map must be a permutation of 0..3, got {corner_map}")
    if corners_image not in CORNERS_IMAGES:
        raise ConfigError(
            None,
            f"source.corners_image={corners_image} is not one of {', '.join(CORNERS_IMAGES)}",
            "use auto (by the detection message type), raw (K + D) or rectified (P)",
        )
    shown = Path(bag_path)
    path = decompressed_path(bag_path, cache_dir)
    info_bag = _camera_info_bag(intrinsics_source, shown)
    if info_bag is None:
        intrinsics, yaml_topics, intr_desc = _resolve_intrinsics(intrinsics_source, shown, None)
        if corners_image != "auto":
            raise ConfigError(
                None,
                f"source.corners_image={corners_image} chooses between a CameraInfo's K + D and "
                f"its P, but the intrinsics come from {intr_desc}",
                "drop source.corners_image: a cameras.yaml describes the image the corners are "
                "in (for a rectified image: its K and distortion_model: none)",
            )
    else:
        infos = _first_camera_infos(decompressed_path(info_bag, cache_dir))
        intrinsics, yaml_topics, intr_desc = {}, {}, f"CameraInfo in {info_bag}"
    collected: dict[str, _Collected] = {}
    topic_of: dict[str, str] = {}
    type_of: dict[str, str] = {}
    with open_bag_reader(path) as reader:
        conns = [c for c in reader.connections if c.msgtype in APRILTAG_ARRAY_TYPES]
        if not conns:
            found = sorted({f"{c.topic} ({c.msgtype})" for c in reader.connections}) or ["nothing"]
            raise NoDataError(
                shown,
                "no apriltag_msgs/ApriltagArrayStamped, apriltag_msgs/AprilTagDetectionArray or "
                "apriltag_detector_msgs/ApriltagArrayStamped topic; "
                f"found: {', '.join(found)}",
                "record the detector's output topics (e.g. /camN/tags) into the bag",
            )
        if topic_to_camera is not None:
            missing = sorted(set(topic_to_camera) - {c.topic for c in conns})
            if missing:
                raise InputError(
                    shown,
                    f"topics {missing} of the topic -> camera mapping have no detection messages",
                    f"use detection topics of this bag: {sorted(c.topic for c in conns)}",
                )
            conns = [c for c in conns if c.topic in topic_to_camera]
            names = dict(topic_to_camera)
        else:
            names = {
                c.topic: yaml_topics.get(c.topic, camera_name_from_topic(c.topic)) for c in conns
            }
        by_name: dict[str, list[str]] = {}
        for topic in sorted({c.topic for c in conns}):
            by_name.setdefault(names[topic], []).append(topic)
        clashes = {n: t for n, t in by_name.items() if len(t) > 1}
        if clashes:
            raise InputError(
                shown,
                f"several topics map to the same camera name: {clashes}",
                "pass topic_to_camera (e.g. {'/left/tags': 'cam0', '/right/tags': 'cam1'})",
            )
        for conn, t_ns, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            tags = list(getattr(msg, APRILTAG_ARRAY_TYPES[conn.msgtype]))
            if max_hamming is not None:
                tags = [t for t in tags if int(t.hamming) <= max_hamming]
            ids, corners = _array_from_tags(tags, shown, conn.topic, corner_map)
            name = names[conn.topic]
            topic_of[name] = conn.topic
            type_of[name] = conn.msgtype
            col = collected.setdefault(name, _Collected())
            col.stamps.append(_stamp_ns(msg, t_ns))
            col.ids.append(ids)
            col.corners.append(corners)
    if not any(len(i) for col in collected.values() for i in col.ids):
        n_msgs = sum(len(col.ids) for col in collected.values())
        raise NoDataError(
            shown,
            f"the detection topics ({', '.join(sorted(topic_of.values()))}) hold {n_msgs} "
            "messages but not one tag"
            + (f" with hamming <= {max_hamming}" if max_hamming is not None else ""),
            "the detector found nothing: check its tag family against the printed tags, that "
            "it was fed the camera's images while the object was in view",
        )
    how: dict[str, str] = {}
    if info_bag is not None:
        for name in sorted(collected):
            info_topic = _camera_info_for(name, topic_of[name], infos)
            if info_topic is None:
                continue
            image = corners_image
            if image == "auto":
                image = "rectified" if RECTIFIED_BY_DEFAULT[type_of[name]] else "raw"
            intrinsics[name] = _intrinsics_from_camera_info(
                info_topic, infos[info_topic], info_bag, image
            )
            model = "P, no distortion" if image == "rectified" else "K + D"
            how[name] = f"{image} image: {model} of {info_topic}"
            log.info("%s: corners of %s (%s) taken as found in the %s image: %s of %s "
                     "(source.corners_image=%s to change)", name, topic_of[name],
                     type_of[name].split("/")[0], image, model, info_topic,
                     "raw" if image == "rectified" else "rectified")  # fmt: skip
    missing_intr = sorted(set(collected) - set(intrinsics))
    if missing_intr:
        known = sorted(intrinsics) if info_bag is None else sorted(infos)
        raise InputError(
            shown,
            f"no intrinsics for camera(s) {missing_intr} (intrinsics from {intr_desc}: {known})",
            "name the cameras as in the intrinsics (topic_to_camera) or add them to cameras.yaml",
        )
    all_stamps = sorted({s for col in collected.values() for s in col.stamps})
    rank = {s: i for i, s in enumerate(all_stamps)}
    cameras = []
    for name in sorted(collected):
        col = collected[name]
        cameras.append(
            CameraDetections(
                name=name,
                intrinsics=intrinsics[name],
                frames=_merge_frames(col.stamps, col.ids, col.corners, rank),
                topic=topic_of[name],
                source=f"{shown} (intrinsics: {intr_desc}"
                + (f", {how[name]})" if name in how else ")"),
            )
        )
    return cameras


def _merge_frames(stamps, ids, corners, rank) -> list[DetectionRecord]:
    """One record per stamp, in time order; several messages with one stamp are concatenated."""
    groups: dict[int, list[int]] = {}
    for k, s in enumerate(stamps):
        groups.setdefault(s, []).append(k)
    out = []
    for s in sorted(groups):
        ks = groups[s]
        out.append(
            DetectionRecord(
                frame_index=rank[s],
                timestamp_ns=int(s),
                ids=np.concatenate([ids[k] for k in ks]),
                corners_px=np.concatenate([corners[k] for k in ks]).reshape(-1, 4, 2),
            )
        )
    return out


# ----------------------------------------------------------------------------------------------
# Parquet


def write_detections_parquet(path: str | Path, cameras: list[CameraDetections]) -> Path:
    """Write detections as one row per tag (schema in docs/detections-input.md), atomically.

    A frame without tags becomes one row with null tag_id and corners. The intrinsics go into
    the file's key-value metadata, so the file is self-contained.
    """
    path = Path(path)
    cam_col, frame_col, ts_col, id_col, corner_col = [], [], [], [], []
    for cam in cameras:
        for rec in cam.frames:
            if rec.n_tags == 0:
                cam_col.append(cam.name)
                frame_col.append(rec.frame_index)
                ts_col.append(rec.timestamp_ns)
                id_col.append(None)
                corner_col.append(None)
                continue
            for i, quad in zip(rec.ids, np.asarray(rec.corners_px, float), strict=True):
                cam_col.append(cam.name)
                frame_col.append(rec.frame_index)
                ts_col.append(rec.timestamp_ns)
                id_col.append(int(i))
                corner_col.append(quad.tolist())
    meta = {
        "schema_version": 1,
        "corner_order": "TL,TR,BR,BL",
        "pixels": "raw (distorted) image, OpenCV convention: top-left pixel centre at (0, 0)",
        "cameras": {c.name: c.intrinsics.to_json() for c in cameras},
    }
    table = pa.table(
        [cam_col, frame_col, ts_col, id_col, corner_col], schema=PARQUET_SCHEMA
    ).replace_schema_metadata({PARQUET_META_KEY: json.dumps(meta).encode()})
    with atomic_path(path, suffix=".part") as tmp:
        pq.write_table(table, tmp)
    return path


def _intrinsics_from_json(path: Path, name: str, d: Mapping) -> PinholeIntrinsics:
    try:
        return PinholeIntrinsics.from_json(d)
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(
            path,
            f"metadata intrinsics of camera '{name}' are malformed ({exc})",
            "pass intrinsics_source (a cameras.yaml) to override them",
        ) from exc


def _corners_array(path: Path, column: pa.ChunkedArray) -> np.ndarray:
    """(N, 4, 2) float from a nested 4x2 list column or a flat list of 8 numbers."""
    arr = column.combine_chunks() if isinstance(column, pa.ChunkedArray) else column
    n = len(arr)
    values = arr
    while (
        pa.types.is_list(values.type)
        or pa.types.is_fixed_size_list(values.type)
        or (pa.types.is_large_list(values.type))
    ):
        values = pc.list_flatten(values)
    flat = np.asarray(values.to_numpy(zero_copy_only=False), dtype=float)
    if flat.size != n * 8:
        raise InputError(
            path,
            f"column `corners` must hold 4x2 (or 8) numbers per row, got {flat.size} for {n} rows",
            "write corners as [[u, v], [u, v], [u, v], [u, v]] in the order TL, TR, BR, BL",
        )
    return flat.reshape(n, 4, 2)


def read_detections_parquet(
    path: str | Path, intrinsics_source: IntrinsicsSource = None
) -> list[CameraDetections]:
    """Detections from the parquet layout of `write_detections_parquet`.

    Intrinsics come from intrinsics_source (a cameras.yaml or a mapping) when given, else from
    the file's metadata.
    """
    path = Path(path)
    try:
        table = pq.read_table(path)
    except (OSError, pa.ArrowInvalid) as exc:
        raise InputError(path, f"cannot read as parquet ({exc})", "check the file") from exc
    missing = [c for c in PARQUET_COLUMNS if c not in table.column_names]
    if missing:
        raise InputError(
            path,
            f"missing column(s) {missing}; has {table.column_names}",
            f"write the columns {list(PARQUET_COLUMNS)} (see docs/detections-input.md)",
        )
    if table.num_rows == 0:
        raise NoDataError(
            path,
            "the detections parquet has 0 rows: no camera, no frame, no tag",
            "write one row per detected tag (a frame without tags: one row with a null tag_id); "
            "if your detector wrote nothing, check its tag family and its input images",
        )
    if intrinsics_source is not None:
        intrinsics, _, desc = _resolve_intrinsics(intrinsics_source, path, None)
    else:
        raw_meta = (table.schema.metadata or {}).get(PARQUET_META_KEY)
        cams_meta = json.loads(raw_meta).get("cameras", {}) if raw_meta else {}
        intrinsics = {n: _intrinsics_from_json(path, n, d) for n, d in cams_meta.items()}
        desc = "the file's metadata"
    for col in ("camera", "frame", "timestamp_ns"):
        if table.column(col).null_count:
            raise InputError(path, f"column `{col}` has nulls", f"fill `{col}` on every row")
    for col in ("frame", "timestamp_ns", "tag_id"):
        try:
            ints = table.column(col).cast(pa.int64())
        except (pa.ArrowInvalid, pa.ArrowNotImplementedError) as exc:
            raise InputError(
                path, f"column `{col}` is not integer ({exc})", f"write `{col}` as int64"
            ) from exc
        table = table.set_column(table.column_names.index(col), col, ints)
    camera = np.asarray(table.column("camera").to_pylist(), dtype=object)
    frame = table.column("frame").to_numpy().astype(np.int64)
    stamp = table.column("timestamp_ns").to_numpy().astype(np.int64)
    tag_col = table.column("tag_id")
    has_tag = ~np.asarray(tag_col.is_null().to_numpy(zero_copy_only=False), dtype=bool)
    tag_id = np.asarray(tag_col.fill_null(-1).to_numpy(), dtype=np.int64)
    corner_col = table.column("corners")
    if corner_col.null_count != int((~has_tag).sum()) or np.any(
        np.asarray(corner_col.is_null().to_numpy(zero_copy_only=False), dtype=bool) == has_tag
    ):
        raise InputError(
            path,
            "`tag_id` and `corners` must be null on the same rows (a frame without tags)",
            "give corners for every row with a tag_id",
        )
    corners = np.full((len(table), 4, 2), np.nan)
    if has_tag.any():
        corners[has_tag] = _corners_array(path, corner_col.filter(pa.array(has_tag)))
    if not np.all(np.isfinite(corners[has_tag])):
        raise InputError(path, "`corners` has NaN or inf values", "drop those detections")
    names = sorted(set(camera.tolist()))
    missing_intr = [n for n in names if n not in intrinsics]
    if missing_intr:
        raise InputError(
            path,
            f"no intrinsics for camera(s) {missing_intr} (from {desc})",
            "give a cameras.yaml naming these cameras: source.intrinsics=cameras.yaml on the "
            "command line (intrinsics_source= in Python)",
        )
    out = []
    for name in names:
        sel = np.flatnonzero(camera == name)
        frames = []
        order = sel[np.lexsort((stamp[sel], frame[sel]))]
        for f in np.unique(frame[order]):
            rows = order[frame[order] == f]
            stamps = np.unique(stamp[rows])
            if stamps.size != 1:
                raise InputError(
                    path,
                    f"camera '{name}' frame {int(f)} has several timestamp_ns values",
                    "give every row of one (camera, frame) the same timestamp_ns",
                )
            rows = rows[has_tag[rows]]
            frames.append(
                DetectionRecord(
                    frame_index=int(f),
                    timestamp_ns=int(stamps[0]),
                    ids=tag_id[rows].copy(),
                    corners_px=corners[rows].copy(),
                )
            )
        out.append(
            CameraDetections(
                name=name, intrinsics=intrinsics[name], frames=frames, source=f"{path} ({desc})"
            )
        )
    return out


# ----------------------------------------------------------------------------------------------
# To the graph


def detections_to_observations(cameras: list[CameraDetections]) -> list[CameraObservations]:
    """Undistort every camera's corners into its ideal pinhole (same K, zero distortion).

    A tag with a corner where the distortion model cannot be inverted (see undistort.py) is
    dropped from its frame; frames are kept even when they end up empty.
    """
    out = []
    for cam in cameras:
        frames = []
        for rec in cam.frames:
            ideal = undistort_corners_px(rec.corners_px, cam.intrinsics).reshape(-1, 4, 2)
            keep = np.isfinite(ideal).all(axis=(1, 2))
            jac = None
            if not cam.intrinsics.is_rectified:
                jac = undistort_jacobians(ideal[keep], cam.intrinsics)
            frames.append(
                FrameObservation(
                    frame_index=rec.frame_index,
                    timestamp_ns=rec.timestamp_ns,
                    ids=np.asarray(rec.ids, dtype=np.int64)[keep].copy(),
                    corners_px=ideal[keep],
                    undistort_jacobian=jac,
                )
            )
        out.append(
            CameraObservations(
                name=cam.name,
                intrinsics=ideal_pinhole(cam.intrinsics),
                frames=frames,
                serial=None,
                n_frames_read=len(cam.frames),
                source=cam.source,
            )
        )
    return out


def read_detection_observations(
    path: str | Path, intrinsics_path: str | Path | None = None, corners_image: str = "auto"
) -> list[CameraObservations]:
    """source=detections: the observations of a detections parquet (`.parquet`) or of a ROS 1/2
    bag of AprilTag detections (anything else), intrinsics from the file or `intrinsics_path`;
    corners_image: see read_apriltag_bag (bags only)."""
    path = Path(path)
    intr = Path(intrinsics_path) if intrinsics_path else None
    if str(path).endswith(".parquet"):
        if corners_image != "auto":
            raise ConfigError(
                None,
                f"source.corners_image={corners_image} applies to ROS bags; a detections parquet "
                "carries the intrinsics of the image its corners are in",
                "drop source.corners_image",
            )
        return detections_to_observations(read_detections_parquet(path, intr))
    return detections_to_observations(read_apriltag_bag(path, intr, corners_image=corners_image))
