"""Resolve source.kind + source.path into CameraStreams.

`path` names recording files, or a folder holding one recording per camera. Cameras are named by
serial (SVO recordings) or by file stem (ROS 2 bags; a bag holding several cameras names each by
its wrapper namespace).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from extcal_graph.errors import ConfigError, InputError
from extcal_graph.sources.base import CameraStream

KINDS = ("svo2", "zed_sdk", "rosbag2", "folder", "video")


def _paths(path: str | Path | Sequence[str | Path]) -> list[Path]:
    if isinstance(path, (str, Path)):
        return [Path(path)]
    return [Path(p) for p in path]


def _is_bag_dir(p: Path) -> bool:
    return p.is_dir() and (p / "metadata.yaml").is_file()


def resolve_recordings(kind: str, path: str | Path | Sequence[str | Path]) -> list[Path]:
    """The recording files (or bag folders) that `path` names, sorted, for `kind`."""
    out: list[Path] = []
    for p in _paths(path):
        if not p.exists():
            raise InputError(p, "does not exist", "check source.path")
        if kind == "rosbag2":
            if p.is_file() or _is_bag_dir(p):
                out.append(p)
                continue
            found = sorted(
                e
                for e in p.iterdir()
                if not e.name.startswith(".")
                and (_is_bag_dir(e) or (e.is_file() and e.suffix in (".mcap", ".db3", ".bag")))
            )
        else:
            if p.is_file():
                out.append(p)
                continue
            suffixes = (".svo2",) if kind == "svo2" else (".svo", ".svo2")
            found = sorted(e for e in p.iterdir() if e.is_file() and e.suffix.lower() in suffixes)
            if kind == "svo2" and not found and any(p.glob("*.svo")):
                raise InputError(
                    p,
                    "holds only legacy .svo recordings, which need the ZED SDK",
                    "use source=zed_sdk (needs the ZED SDK), or re-record as .svo2",
                )
        if not found:
            what = {
                "rosbag2": "ROS bag (ROS 2 folder with metadata.yaml, .mcap / .db3; ROS 1 .bag)",
                "svo2": ".svo2 recording",
                "zed_sdk": ".svo / .svo2 recording",
            }[kind]
            raise InputError(
                p, f"no {what} in this folder", "check source.path and source= (the recording type)"
            )
        out.extend(found)
    return out


def _unique(streams: list[CameraStream]) -> list[CameraStream]:
    seen: dict[str, int] = {}
    for s in streams:
        seen[s.name] = seen.get(s.name, 0) + 1
    dup = sorted(n for n, k in seen.items() if k > 1)
    if dup:
        paths = [str(getattr(s, "path", "?")) for s in streams if s.name in dup]
        raise InputError(
            None,
            f"two recordings are the same camera ({', '.join(dup)}): {', '.join(paths)}",
            "give one recording per camera",
        )
    return streams


def open_source(
    kind: str, path: str | Path | Sequence[str | Path], **options
) -> list[CameraStream]:
    """CameraStreams for source.kind in svo2 / zed_sdk / rosbag2 / folder / video.

    options (by kind):
      svo2: conf (SN<serial>.conf or a folder of them; default: beside each recording), depth,
        stereo (StereoDepthConfig), depth_confidence_threshold, resolution.
      zed_sdk: settings (ZedSdkSettings) or depth_mode / depth_confidence_threshold /
        texture_confidence_threshold.
      rosbag2: topics (ZedRosTopics or a dict of image/depth/confidence/camera_info), depth.
      folder: passed to extcal_graph.sources.folder.open_session.
      video: intrinsics, timestamps (extcal_graph.sources.video.open_videos).
    Options set to None count as not given.
    """
    if kind not in KINDS:
        raise ConfigError(
            None, f"unknown source {kind!r}", f"use source= one of {', '.join(KINDS)}"
        )
    options = {k: v for k, v in options.items() if v is not None}  # null in a config = unset
    if kind == "folder":
        from extcal_graph.sources.folder import open_session

        paths = _paths(path)
        if len(paths) != 1:
            raise ConfigError(None, "source=folder takes one session folder", "fix path")
        return list(open_session(paths[0], **options))
    if kind == "video":
        from extcal_graph.sources.video import open_videos

        _check_options(kind, options, {"intrinsics", "timestamps"})
        return _unique(list(open_videos(path, **options)))
    recordings = resolve_recordings(kind, path)
    streams: list[CameraStream] = []
    if kind == "svo2":
        from extcal_graph.sources.svo2 import Svo2Stream

        allowed = {"conf", "depth", "stereo", "depth_confidence_threshold", "resolution"}
        _check_options(kind, options, allowed)
        for rec in recordings:
            streams.append(Svo2Stream(rec, **options))
    elif kind == "zed_sdk":
        from extcal_graph.sources.zed_sdk import ZedSdkSettings, ZedSdkStream

        allowed = {
            "settings",
            "depth_mode",
            "depth_confidence_threshold",
            "texture_confidence_threshold",
        }
        _check_options(kind, options, allowed)
        settings = options.pop("settings", None)
        if settings is None:
            settings = ZedSdkSettings(**options)
        for rec in recordings:
            streams.append(ZedSdkStream(rec, settings=settings))
    else:
        from extcal_graph.sources.rosbag2 import ZedRosTopics, open_rosbag2

        _check_options(kind, options, {"topics", "depth"})
        topics = options.get("topics")
        if isinstance(topics, dict):
            _check_options(f"{kind} source.topics:", topics, set(ZedRosTopics.__dataclass_fields__))
            given = {k: v for k, v in topics.items() if v is not None}
            topics = ZedRosTopics(**given) if given else None  # all null: the wrapper's names
        for rec in recordings:
            streams.extend(open_rosbag2(rec, topics=topics, depth=options.get("depth", True)))
    return _unique(streams)


def _check_options(kind: str, options: dict, allowed: set[str]) -> None:
    bad = sorted(set(options) - allowed)
    if bad:
        raise ConfigError(
            None,
            f"source={kind} has no option {', '.join(bad)}",
            f"its options are {', '.join(sorted(allowed))}",
        )
