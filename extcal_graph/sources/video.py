"""source=video: one ordinary video file per camera (mp4 / mkv / avi / mov, decoded by PyAV),
the camera's intrinsics and its frame times (docs/recordings-video.md).

Per video `<dir>/<name>.<ext>` (the camera is called `<name>`):
- intrinsics: `source.intrinsics` (one file for all cameras, or for the one camera), else the
  first of `<dir>/<name>.json|.yaml|.yml|.toml`, `<dir>/camera_array.toml`, `<dir>/config.toml`,
  `<dir>/cameras.yaml`, and `<dir>/camera.json` for a single video.
- frame times: `source.timestamps` (a CSV, or `pts`), else `<dir>/<name>.csv`, else
  `<dir>/timestamps.csv`, else the container's presentation times (pts, from the file's start).
Everything is checked when the camera is opened (one demux pass counts the frames, no decoding);
frames are decoded lazily, one at a time.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path

import av
import numpy as np

from extcal_graph.camera import PinholeIntrinsics
from extcal_graph.errors import ConfigError, InputError
from extcal_graph.sources.base import Frame
from extcal_graph.sources.frame_times import FrameTimes, read_frame_times
from extcal_graph.sources.intrinsics_files import (
    SUFFIXES,
    camera_number,
    match_camera,
    read_intrinsics_file,
)

log = logging.getLogger(__name__)

VIDEO_SUFFIXES = (".mp4", ".mkv", ".avi", ".mov")
FOLDER_INTRINSICS = ("camera_array.toml", "config.toml", "cameras.yaml")
FIX_INTRINSICS = (
    "give source.intrinsics=FILE (camera.json, caliscope camera_array.toml, kalibr cameras.yaml "
    "or an OpenCV yaml), or put <video name>.json / .yaml beside each video "
    "(docs/recordings-video.md)"
)


def _probe(path: Path) -> tuple[int, int, np.ndarray]:
    """(width, height, pts_ns per frame in presentation order) from one demux pass."""
    try:
        with av.open(str(path)) as container:
            if not container.streams.video:
                raise InputError(path, "holds no video stream", "give a video file per camera")
            stream = container.streams.video[0]
            width, height = stream.codec_context.width, stream.codec_context.height
            base = float(stream.time_base) if stream.time_base else 0.0
            pts = [p.pts for p in container.demux(stream) if p.size and p.pts is not None]
    except av.error.FFmpegError as exc:
        raise InputError(
            path, f"cannot be read as a video ({exc})", "give an mp4 / mkv / avi / mov file"
        ) from None
    if not pts:
        raise InputError(path, "holds no video frames", "check the recording")
    ts = np.rint((np.sort(np.asarray(pts, dtype=np.float64)) - min(pts)) * base * 1e9)
    return int(width), int(height), ts.astype(np.int64)


def _beside(video: Path, n_videos: int) -> Path | None:
    """The intrinsics file found beside a video when source.intrinsics is not given."""
    for suffix in SUFFIXES:
        cand = video.with_suffix(suffix)
        if cand.is_file():
            return cand
    for name in FOLDER_INTRINSICS:
        if (video.parent / name).is_file():
            return video.parent / name
    if n_videos == 1 and (video.parent / "camera.json").is_file():
        return video.parent / "camera.json"
    return None


def _times_file(video: Path, given: str | Path | None) -> Path | None:
    if given is not None:
        return None if str(given) == "pts" else Path(given)
    for cand in (video.with_suffix(".csv"), video.parent / "timestamps.csv"):
        if cand.is_file():
            return cand
    return None


def _camera_times(times: FrameTimes, name: str, n_videos: int, video: Path) -> np.ndarray:
    """This camera's rows of a frame-times file."""
    if times.layout == "plain":
        if n_videos > 1 and times.path != video.with_suffix(".csv"):
            raise InputError(
                times.path,
                "the plain frame,timestamp_ns layout holds one camera, but there are "
                f"{n_videos} videos",
                "put <video name>.csv beside each video, or use caliscope's timestamps.csv layout",
            )
        return times.timestamps_ns[""]
    num = camera_number(name)
    key = str(num) if num is not None else None
    if key not in times.timestamps_ns:
        raise InputError(
            times.path,
            f"has no cam_id for video {name!r} (cam_ids: {', '.join(times.timestamps_ns)})",
            "name the videos cam_<cam_id>.mp4 as caliscope does",
        )
    return times.timestamps_ns[key]


class VideoStream:
    """One camera's video file: CameraStream with lazily decoded BGR frames, no depth."""

    def __init__(
        self,
        path: str | Path,
        intrinsics: PinholeIntrinsics,
        timestamps_ns: np.ndarray | None = None,
        name: str | None = None,
        timestamps_path: Path | None = None,
    ) -> None:
        self.path = Path(path)
        if not self.path.is_file():
            raise InputError(self.path, "video file does not exist", "check source.path")
        self.name = name or self.path.stem
        self.serial: str | None = None
        self.intrinsics = intrinsics
        width, height, pts_ns = _probe(self.path)
        if (width, height) != (intrinsics.width, intrinsics.height):
            raise InputError(
                self.path,
                f"the video is {width}x{height} but its intrinsics are for "
                f"{intrinsics.width}x{intrinsics.height}",
                "give the intrinsics calibrated at the video's resolution (intrinsics scale "
                "with resolution)",
            )
        if timestamps_ns is None:
            self.timestamps_source = "pts"
            timestamps_ns = pts_ns
        else:
            self.timestamps_source = "csv"
        ts = np.asarray(timestamps_ns, dtype=np.int64).reshape(-1)
        if ts.size != pts_ns.size:
            raise InputError(
                self.path,
                f"the video has {pts_ns.size} frames but its frame times "
                f"({timestamps_path or 'given'}) list {ts.size}",
                "give one frame time per video frame (the times file belongs to another "
                "recording, or the video was cut)",
            )
        self.timestamps_ns = ts

    def __len__(self) -> int:
        return int(self.timestamps_ns.size)

    def __repr__(self) -> str:
        return f"VideoStream({str(self.path)!r}, frames={len(self)})"

    def frames(self, indices: Iterable[int] | None = None) -> Iterator[Frame]:
        """Frames in order (all, or the given 0-based frame numbers); Frame.index is the frame
        number in the video."""
        want = None if indices is None else sorted({int(i) for i in indices})
        if want is not None and not want:
            return
        last = len(self) - 1 if want is None else want[-1]
        wanted = None if want is None else set(want)
        try:
            with av.open(str(self.path)) as container:
                stream = container.streams.video[0]
                stream.thread_type = "AUTO"
                for k, fr in enumerate(container.decode(stream)):
                    if k > last:
                        break
                    if wanted is not None and k not in wanted:
                        continue
                    yield Frame(int(k), int(self.timestamps_ns[k]), fr.to_ndarray(format="bgr24"))
        except av.error.FFmpegError as exc:
            raise InputError(
                self.path, f"decoding failed ({exc})", "the file is damaged; re-copy it"
            ) from None


def resolve_videos(path: str | Path | Sequence[str | Path]) -> list[Path]:
    """The video files that source.path names (files, or folders of them), in order."""
    paths = [Path(path)] if isinstance(path, str | Path) else [Path(p) for p in path]
    out: list[Path] = []
    for p in paths:
        if not p.exists():
            raise InputError(p, "does not exist", "check source.path")
        if p.is_file():
            if p.suffix.lower() not in VIDEO_SUFFIXES:
                raise InputError(
                    p,
                    f"is not a video file ({p.suffix or 'no suffix'})",
                    f"give {' / '.join(VIDEO_SUFFIXES)} files, one per camera",
                )
            out.append(p)
            continue
        found = sorted(e for e in p.iterdir() if e.is_file() and e.suffix.lower() in VIDEO_SUFFIXES)
        if not found:
            raise InputError(
                p,
                f"no video file ({' / '.join(VIDEO_SUFFIXES)}) in this folder",
                "check source.path",
            )
        out.extend(found)
    return out


def open_videos(
    path: str | Path | Sequence[str | Path],
    intrinsics: str | Path | None = None,
    timestamps: str | Path | None = None,
) -> list[VideoStream]:
    """One VideoStream per video file (source=video); see the module docstring for where the
    intrinsics and frame times are looked up."""
    videos = resolve_videos(path)
    if timestamps is not None and str(timestamps) != "pts" and not Path(timestamps).is_file():
        raise ConfigError(
            Path(timestamps),
            "source.timestamps does not exist",
            "give a frame-times CSV, `pts` (the container's times), or null (look beside the "
            "videos)",
        )
    intr_cache: dict[Path, dict[str, PinholeIntrinsics]] = {}
    times_cache: dict[Path, FrameTimes] = {}
    streams = []
    for video in videos:
        name = video.stem
        ipath = Path(intrinsics) if intrinsics is not None else _beside(video, len(videos))
        if ipath is None:
            raise InputError(video, "no intrinsics found for this camera", FIX_INTRINSICS)
        if ipath not in intr_cache:
            intr_cache[ipath] = read_intrinsics_file(ipath)
        intr = match_camera(ipath, intr_cache[ipath], name, single=len(videos) == 1)
        tpath = _times_file(video, timestamps)
        ts = None
        if tpath is not None:
            if tpath not in times_cache:
                times_cache[tpath] = read_frame_times(tpath)
            ts = _camera_times(times_cache[tpath], name, len(videos), video)
        else:
            log.info("%s: no frame-times CSV, using the container's pts", video)
        streams.append(VideoStream(video, intr, ts, name, tpath))
    return streams
