"""Streams in, observations out: detect tags in every frame and sample depth on them.

Bounded memory: frames are consumed one at a time; at most `collect.keep_frames` frame
observations are kept per camera (the best by a provisional quality score, via a heap), plus
one representative frame (the one with the most tags) for checks and reports.
"""

from __future__ import annotations

import heapq
import inspect
import logging
import math
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass

import numpy as np

from extcal_graph.depth_samples import DepthSamplingConfig, sample_tag_depth, valid_depth_mask
from extcal_graph.detect import (
    DetectConfig,
    TagTracker,
    cells_across,
    detect_charuco_corners,
    detection_sigmas_px,
    to_grey,
)
from extcal_graph.errors import ConfigError
from extcal_graph.observations import CameraObservations, DepthSamples, FrameObservation
from extcal_graph.sources.base import CameraStream, Frame
from extcal_graph.undistort import ideal_pinhole, undistort_corners_px, undistort_jacobians

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class CollectConfig:
    max_frames: int | None = None  # read at most this many frames per camera
    frame_stride: int = 1  # use every n-th frame
    max_samples: int | None = None  # stop after this many frames with detections
    keep_frames: int = 300  # keep at most this many frames per camera (best quality first)
    best_k: int | None = None  # after initialisation keep the best K frames (None: all kept)
    track: bool = True  # static scene: search only near the previous frame's tags
    full_search_every: int = 30
    use_depth: bool = True
    workers: int = 1  # cameras collected in parallel processes (forked; 1: in process)

    def __post_init__(self) -> None:
        if isinstance(self.frame_stride, bool) or not isinstance(self.frame_stride, int):
            raise ConfigError(None, f"collect.frame_stride={self.frame_stride!r}", _STRIDE_FIX)
        if self.frame_stride < 1:
            raise ConfigError(None, f"collect.frame_stride={self.frame_stride} is < 1", _STRIDE_FIX)
        if isinstance(self.workers, bool) or not isinstance(self.workers, int) or self.workers < 1:
            raise ConfigError(
                None,
                f"collect.workers={self.workers!r} is not an integer >= 1",
                "set collect.workers=1 (in process) or 2 (two cameras at a time)",
            )


_STRIDE_FIX = "set collect.frame_stride to an integer >= 1 (1 uses every frame)"


def frame_quality(n_corners: int, blur_px: float, valid_depth_ratio: float) -> float:
    """Provisional quality of a frame before any pose is known: corners seen, sharpness
    (edge blur sigma in px, lower is sharper) and the share of valid depth on the tags."""
    sharp = 1.0 / (1.0 + (blur_px if math.isfinite(blur_px) else 1.0))
    depth = valid_depth_ratio if math.isfinite(valid_depth_ratio) else 0.0
    return n_corners * (0.5 + 0.5 * sharp) * (0.75 + 0.25 * depth)


def _valid_ratio(corners_px: np.ndarray, depth_m: np.ndarray | None, cfg) -> float:
    if depth_m is None or not len(corners_px):
        return float("nan")
    c = np.rint(corners_px.mean(axis=1)).astype(int)
    h, w = depth_m.shape
    ok = (c[:, 0] >= 2) & (c[:, 0] < w - 2) & (c[:, 1] >= 2) & (c[:, 1] < h - 2)
    vals = [valid_depth_mask(depth_m[v - 2 : v + 3, u - 2 : u + 3], cfg).mean() for u, v in c[ok]]
    return float(np.mean(vals)) if vals else 0.0


def _frame_depth(frame: Frame, corners_px: np.ndarray) -> tuple:
    """(depth_m, confidence) where the tags are: a stereo frame (StereoFrame) matches only
    around them (no tags: no matching); other frames carry their whole depth map."""
    near = getattr(frame, "depth_near", None)
    if near is None:
        return frame.depth_m, frame.confidence
    if not len(corners_px):
        return None, None
    return near(corners_px)


def _length(stream: CameraStream, max_frames: int | None) -> int | None:
    """Frames the stream holds (capped by max_frames), None when it cannot tell."""
    try:
        n = int(len(stream))
    except (TypeError, NotImplementedError, OSError):
        return None
    return n if max_frames is None else min(n, int(max_frames))


def selected_frames(
    stream: CameraStream, max_frames: int | None, frame_stride: int
) -> Iterator[tuple[int, Frame]]:
    """(position, Frame) of every `frame_stride`-th of the first `max_frames` frames.

    Streams whose frames() takes the positions to read (`indices`: svo2, ROS 2 bag, ZED SDK;
    `positions`: folder) skip the other frames before rectifying, stereo matching or reading
    depth; other streams (in memory, simulator) are iterated and thinned here.
    """
    params = inspect.signature(stream.frames).parameters
    n = _length(stream, max_frames)
    if frame_stride > 1 and n is not None and ("indices" in params or "positions" in params):
        wanted = list(range(0, n, frame_stride))
        if "indices" in params:
            # These streams number frames by position (Frame.index) and may drop a frame
            # that does not decode: the index, not the order, says which position it is.
            for frame in stream.frames(indices=wanted):
                yield frame.index, frame
        else:
            yield from zip(wanted, stream.frames(positions=wanted), strict=False)
        return
    for k, frame in enumerate(stream.frames()):
        if max_frames is not None and k >= max_frames:
            return
        if k % frame_stride == 0:
            yield k, frame


def collect_camera(
    stream: CameraStream,
    detect_cfg: DetectConfig,
    depth_cfg: DepthSamplingConfig,
    cfg: CollectConfig,
    progress: Callable[[int], None] | None = None,
    charuco: Sequence = (),
) -> CameraObservations:
    """Detect and sample one camera's recording into CameraObservations (ideal pinhole).
    charuco: the marker map's ChArUco boards (`MarkerMap.charuco`), whose chessboard corners
    are detected too."""
    intr = stream.intrinsics
    distorted = not intr.is_rectified
    tracker = TagTracker(
        detect_cfg,
        full_every=cfg.full_search_every if cfg.track else 1,
        intrinsics=intr if distorted else None,
    )
    n_cells = cells_across(detect_cfg.dictionary)
    kept: list[tuple[float, int, FrameObservation]] = []  # min-heap on quality
    n_read = n_with_tags = n_with_depth = 0
    best_n = -1
    verify: dict = {"index": -1, "image": None, "depth": None, "conf": None}
    for k, frame in selected_frames(stream, cfg.max_frames, cfg.frame_stride):
        step = max(k + 1 - n_read, 1)  # frames passed over by the stride count as read
        n_read += step
        if progress is not None:
            progress(step)
        grey = to_grey(frame.image)  # once for the tags and the chessboard corners
        det = tracker.detect(grey)
        corners = det.corners_px
        jacobian = None
        if distorted and len(det.ids):
            corners = undistort_corners_px(corners, intr)
            jacobian = undistort_jacobians(corners, intr)
        chess = detect_charuco_corners(grey, charuco, det)
        if distorted and len(chess):
            chess.corners_px = undistort_corners_px(chess.corners_px, intr)
        new_best = len(det.ids) > best_n  # the verify frame: its whole depth map is kept
        if new_best and not distorted and hasattr(frame, "depth_near"):
            _ = frame.depth_m  # matched whole once; depth_near then reuses it
        depth_m, conf = _frame_depth(frame, det.corners_px) if cfg.use_depth else (None, None)
        depth = DepthSamples.empty()
        n_with_depth += depth_m is not None and len(det.ids) > 0
        if depth_m is not None and len(det.ids):
            depth = sample_tag_depth(det.ids, det.corners_px, depth_m, conf, depth_cfg)
            if distorted and len(depth):
                depth.uv_px = undistort_corners_px(depth.uv_px, intr)
        blur = (
            float(np.nanmedian(det.edge_sigma_px))
            if len(det.ids) and np.isfinite(det.edge_sigma_px).any()
            else float("nan")
        )
        ratio = _valid_ratio(det.corners_px, depth_m, depth_cfg) if cfg.use_depth else 0.0
        obs = FrameObservation(
            frame.index,
            frame.timestamp_ns,
            det.ids,
            corners,
            depth,
            corner_refined=det.corner_refined,
            corner_sigma_px=detection_sigmas_px(det, n_cells),
            blur_px=blur,
            valid_depth_ratio=ratio,
            chessboard_ids=chess.ids,
            chessboard_px=chess.corners_px,
            undistort_jacobian=jacobian,
        )
        q = frame_quality(4 * len(det.ids), blur, ratio)
        if len(det.ids):
            n_with_tags += 1
        item = (q, k, obs)
        if len(kept) < cfg.keep_frames:
            heapq.heappush(kept, item)
        elif q > kept[0][0]:
            heapq.heapreplace(kept, item)
        if new_best:
            best_n = len(det.ids)
            verify = {
                "index": frame.index,
                "image": np.array(frame.image, copy=True),
                "depth": None,
                "conf": None,
            }
            if frame.depth_m is not None and not distorted:
                verify["depth"] = np.array(frame.depth_m, copy=True)
                verify["conf"] = None if frame.confidence is None else np.array(frame.confidence)
        if cfg.max_samples is not None and n_with_tags >= cfg.max_samples:
            break
    else:
        n_total = _length(stream, cfg.max_frames) if cfg.frame_stride > 1 else None
        if n_total is not None and n_read < n_total:  # the stride's tail, passed over
            if progress is not None:
                progress(n_total - n_read)
            n_read = n_total
    frames = [obs for _, _, obs in sorted(kept, key=lambda t: t[1])]  # back in time order
    if n_read > len(frames):
        log.debug("%s: kept %d of %d frames", stream.name, len(frames), n_read)
    return CameraObservations(
        name=stream.name,
        intrinsics=ideal_pinhole(intr) if distorted else intr,
        frames=frames,
        serial=stream.serial,
        n_frames_read=n_read,
        verify_frame_index=verify["index"],
        verify_image=verify["image"],
        verify_depth_m=verify["depth"],
        verify_confidence=verify["conf"],
        raw_intrinsics=intr if distorted else None,
        intrinsics_sigma=getattr(stream, "intrinsics_sigma", None),
        n_frames_with_depth=n_with_depth if cfg.use_depth else None,
        edge_gamma=_finite_or_none(tracker.gamma),
        edge_offset_px=_finite_or_none(tracker.edge_offset_px),
    )


def _finite_or_none(x: float) -> float | None:
    return float(x) if x is not None and np.isfinite(x) else None
