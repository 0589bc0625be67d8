"""Streams in, observations out: detect tags in every frame and sample depth on them.

Bounded memory: frames are consumed one at a time; only one depth map per camera is kept
(the frame with the most tags, for the depth_verify check).
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from extcal_graph.depth_samples import DepthSamplingConfig, sample_tag_depth
from extcal_graph.detect import DetectConfig, detect_tags
from extcal_graph.observations import CameraObservations, DepthSamples, FrameObservation
from extcal_graph.sources.base import CameraStream
from extcal_graph.undistort import ideal_pinhole, undistort_corners_px

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class CollectConfig:
    max_frames: int | None = None  # read at most this many frames per camera
    frame_stride: int = 1  # use every n-th frame
    max_samples: int | None = None  # stop after this many frames with detections
    use_depth: bool = True


def collect_camera(
    stream: CameraStream,
    detect_cfg: DetectConfig,
    depth_cfg: DepthSamplingConfig,
    cfg: CollectConfig,
    progress: Callable[[int], None] | None = None,
) -> CameraObservations:
    """Detect and sample one camera's recording into CameraObservations (ideal pinhole)."""
    intr = stream.intrinsics
    distorted = not intr.is_rectified
    frames: list[FrameObservation] = []
    n_read = 0
    best_n, verify_depth, verify_conf, verify_image, verify_index = -1, None, None, None, -1
    for k, frame in enumerate(stream.frames()):
        if cfg.max_frames is not None and n_read >= cfg.max_frames:
            break
        n_read += 1
        if progress is not None:
            progress(1)
        if k % cfg.frame_stride:
            continue
        det = detect_tags(frame.image, detect_cfg)
        corners = det.corners_px
        if distorted and len(det.ids):
            corners = undistort_corners_px(corners, intr)
        depth = DepthSamples.empty()
        if cfg.use_depth and frame.depth_m is not None and len(det.ids):
            depth = sample_tag_depth(det.ids, det.corners_px, frame.depth_m, frame.confidence,
                                     depth_cfg)  # fmt: skip
            if distorted and len(depth):
                depth.uv_px = undistort_corners_px(depth.uv_px[:, None, :], intr)[:, 0, :]
        frames.append(FrameObservation(frame.index, frame.timestamp_ns, det.ids, corners, depth))
        if len(det.ids) > best_n:
            best_n = len(det.ids)
            verify_index = frame.index
            verify_image = np.array(frame.image, copy=True)
            if frame.depth_m is not None and not distorted:
                verify_depth = np.array(frame.depth_m, copy=True)
                verify_conf = None if frame.confidence is None else np.array(frame.confidence)
        if cfg.max_samples is not None and sum(1 for f in frames if f.n_tags) >= cfg.max_samples:
            break
    return CameraObservations(
        name=stream.name,
        intrinsics=ideal_pinhole(intr) if distorted else intr,
        frames=frames,
        serial=stream.serial,
        n_frames_read=n_read,
        verify_frame_index=verify_index,
        verify_image=verify_image,
        verify_depth_m=verify_depth,
        verify_confidence=verify_conf,
    )
