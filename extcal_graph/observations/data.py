"""What the graph consumes: per camera and frame, detected tag corners and depth samples.

Produced by `extcal_graph.collect` from CameraStreams (detect + depth sampling), or directly from
detections given as input. Plain numpy data; no reference back to images.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from extcal_graph.camera import IntrinsicsSigma, PinholeIntrinsics


@dataclass
class DepthSamples:
    """Depth measured at pixels that lie on a known tag plane.

    tag_ids (P,): the tag whose plane the pixel lies on; uv_px (P, 2): ideal pinhole pixel;
    depth_m (P,): measured Z along the optical axis; confidence (P,): ZED convention,
    LOW = confident.
    """

    tag_ids: np.ndarray
    uv_px: np.ndarray
    depth_m: np.ndarray
    confidence: np.ndarray
    det_index: np.ndarray | None = None  # (P,) which detection of the frame the sample is on

    def __post_init__(self) -> None:
        if self.det_index is None:
            self.det_index = np.full(len(self.tag_ids), -1, dtype=int)

    @staticmethod
    def empty() -> DepthSamples:
        return DepthSamples(
            np.zeros(0, int), np.zeros((0, 2)), np.zeros(0), np.zeros(0, dtype=np.float32)
        )

    def __len__(self) -> int:
        return int(self.tag_ids.shape[0])

    def select(self, mask: np.ndarray) -> DepthSamples:
        return DepthSamples(
            self.tag_ids[mask],
            self.uv_px[mask],
            self.depth_m[mask],
            self.confidence[mask],
            self.det_index[mask],
        )


@dataclass
class FrameObservation:
    """One frame of one camera: tags (ids (M,), corners_px (M, 4, 2), TL TR BR BL) and depth.

    chessboard_ids (P,) / chessboard_px (P, 2): ChArUco chessboard corners seen in the frame
    (map-wide point ids, `MarkerMap.chessboard_points_by_id`); empty without ChArUco boards.
    """

    frame_index: int
    timestamp_ns: int
    ids: np.ndarray
    corners_px: np.ndarray
    depth: DepthSamples = field(default_factory=DepthSamples.empty)
    corner_refined: np.ndarray | None = None  # (M, 4) False: the detector's fallback corner
    # (M, 4) the detector's per-axis sigma of each corner (detect.corner_sigma_px: refined or
    # fallback, cell size, viewing angle, blur), px; None when the detections came as input
    corner_sigma_px: np.ndarray | None = None
    blur_px: float = float("nan")  # median edge blur sigma of the frame's tags (sharpness)
    valid_depth_ratio: float = float("nan")  # share of valid depth around the tags
    chessboard_ids: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    chessboard_px: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    # (M, 4, 2, 2) d(ideal pinhole px) / d(raw image px) at each corner (undistort.py: how much
    # the undistortion stretches a detector error there); None: identity (rectified images)
    undistort_jacobian: np.ndarray | None = None

    @property
    def n_tags(self) -> int:
        return int(self.ids.shape[0])


@dataclass
class CameraObservations:
    """Everything one camera contributes. Corners are in the ideal (undistorted) pinhole image."""

    name: str
    intrinsics: PinholeIntrinsics
    frames: list[FrameObservation]
    serial: str | None = None
    n_frames_read: int = 0
    source: str = ""
    # One representative frame (the one with the most tags), kept for checks and reports after
    # the solve (depth_verify, overlays, fused cloud, floor fit): bounded memory, one per camera.
    verify_frame_index: int = -1
    verify_image: np.ndarray | None = None
    verify_depth_m: np.ndarray | None = None
    verify_confidence: np.ndarray | None = None
    raw_intrinsics: PinholeIntrinsics | None = None  # the lens model of the (distorted) images
    intrinsics_sigma: IntrinsicsSigma | None = None  # as the source states it (None: exact)
    n_frames_with_depth: int | None = None  # frames with tags that had a depth map (None: unknown)
    # the detector's tone model of this camera (detect.edge_gamma / detect.edge_offset_px, as
    # configured or estimated from its tags; None: not estimated, or detections not ours)
    edge_gamma: float | None = None
    edge_offset_px: float | None = None

    @property
    def n_detections(self) -> int:
        return sum(f.n_tags for f in self.frames)
