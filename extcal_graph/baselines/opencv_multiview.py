"""OpenCV's `calibrateMultiview` as a peer, on the same detections, intrinsics fixed.

OpenCV 5.1.0 needs every camera that sees the pattern in a frame to see all of its points:
its docstring promises partial observations (unseen points set to (-1, -1)), but the 5.1.0
code runs solvePnP on every pattern point, the invalid ones included, and the solve ends
> 1000 px RMS on a box whose cameras each see 3 of its faces (measured, docs/benchmarks.md).
So each tag is given to OpenCV as its own planar 4-point pattern: a "view" is one (frame, tag)
pair and a camera observes it when it detected that tag (once) in that frame. Every corner
detection is used; what OpenCV cannot use is the box geometry between the tags (each view has
its own pattern pose). The result is relative: cam_from_cam0 for every camera.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from extcal_graph.geometry import invert_pose, make_pose
from extcal_graph.markers import MarkerMap
from extcal_graph.observations import CameraObservations, FrameObservation


@dataclass
class MultiviewResult:
    names: list[str]
    cam_from_cam0: dict[str, np.ndarray]  # 4x4, identity for the first camera
    rms_px: float
    n_views: int
    initialization_pairs: list[tuple[int, int]]
    wall_s: float
    failure: str = ""

    def world_from_cam(self, world_from_cam0: np.ndarray) -> dict[str, np.ndarray]:
        """Absolute poses given camera 0's pose (e.g. the truth, to compare relative poses)."""
        return {n: world_from_cam0 @ invert_pose(T) for n, T in self.cam_from_cam0.items()}


def _unique_corners(frame: FrameObservation, tag_id: int) -> np.ndarray | None:
    """(4, 2) corners of the frame's detection of `tag_id`; None unless detected exactly once
    (a duplicated id cannot be assigned: not observed)."""
    hit = np.flatnonzero(frame.ids == tag_id)
    return frame.corners_px[hit[0]] if len(hit) == 1 else None


def _views_per_tag(observations, cbi, ids, n_frames):
    """One 4-point view per (frame, tag) that some camera detected (once)."""
    obj, img, mask = [], [[] for _ in observations], []
    for f in range(n_frames):
        for t in ids:
            found = [_unique_corners(cam.frames[f], t) for cam in observations]
            seen = [c is not None for c in found]
            pts = [np.zeros((4, 2)) if c is None else c for c in found]
            if any(seen):
                obj.append(cbi[t].astype(np.float32))
                mask.append(seen)
                for ci, p in enumerate(pts):
                    img[ci].append(np.asarray(p, dtype=np.float32))
    return obj, img, mask


def _views_whole_map(observations, cbi, ids, n_frames):
    """One view per frame with every map corner; unseen corners at (-1, -1), as OpenCV's
    docstring asks for partial observations."""
    pattern = np.concatenate([cbi[t] for t in ids]).astype(np.float32)
    obj, img, mask = [], [[] for _ in observations], []
    for f in range(n_frames):
        seen = []
        for ci, cam in enumerate(observations):
            pts = -np.ones((len(pattern), 2), np.float32)
            for j, t in enumerate(ids):
                c = _unique_corners(cam.frames[f], t)
                if c is not None:
                    pts[4 * j : 4 * j + 4] = c
            img[ci].append(pts)
            seen.append(int((pts[:, 0] >= 0).sum()) >= 4)
        obj.append(pattern)
        mask.append(seen)
    return obj, img, mask


def calibrate_multiview_opencv(
    observations: Sequence[CameraObservations],
    marker_map: MarkerMap,
    max_frames: int | None = None,
    pattern: str = "per_tag",
) -> MultiviewResult:
    """Relative camera poses by cv2.calibrateMultiview (pinhole, K fixed, no distortion).

    pattern: "per_tag" (each tag its own planar pattern, see the module docstring) or
    "whole_map" (the map as one pattern, unseen corners at (-1, -1): what OpenCV documents,
    broken in 5.1.0). Frames are paired by their position in each camera's list (the scene
    is static, so the pairing does not matter; for a moving target pass synchronised
    observations).
    """
    t0 = time.perf_counter()
    names = [c.name for c in observations]
    cbi = marker_map.corners_by_id()
    ids = sorted(cbi)
    n_frames = min(len(c.frames) for c in observations)
    if max_frames is not None:
        n_frames = min(n_frames, max_frames)
    if pattern == "per_tag":
        obj, img, mask = _views_per_tag(observations, cbi, ids, n_frames)
    elif pattern == "whole_map":
        obj, img, mask = _views_whole_map(observations, cbi, ids, n_frames)
    else:
        raise ValueError(f"pattern must be 'per_tag' or 'whole_map', got {pattern!r}")
    n_cams = len(observations)
    empty = MultiviewResult(names, {}, float("nan"), len(obj), [], 0.0)
    if not obj:
        empty.failure = "no camera detected any map tag"
        empty.wall_s = time.perf_counter() - t0
        return empty
    detection = np.ascontiguousarray(np.array(mask, dtype=np.uint8).T)
    Ks = [c.intrinsics.K.astype(np.float64) for c in observations]
    sizes = [(c.intrinsics.width, c.intrinsics.height) for c in observations]
    try:
        out = cv2.calibrateMultiviewExtended(
            np.stack(obj),
            img,
            sizes,
            detection,
            np.full((n_cams, 1), cv2.CALIB_MODEL_PINHOLE, np.uint8),
            Ks,
            [np.zeros((1, 5)) for _ in observations],
            None,
            None,
            flagsForIntrinsics=np.full((n_cams, 1), cv2.CALIB_FIX_INTRINSIC, np.int32),
            flags=cv2.CALIB_USE_INTRINSIC_GUESS,
        )
    except cv2.error as exc:
        empty.failure = "calibrateMultiview: " + str(exc).strip().splitlines()[-1][:200]
        empty.wall_s = time.perf_counter() - t0
        return empty
    rms, _, _, rs, ts, pairs, _, _, _ = out
    rel = {
        n: make_pose(cv2.Rodrigues(np.asarray(r, dtype=np.float64))[0], np.asarray(t).reshape(3))
        for n, r, t in zip(names, rs, ts, strict=True)
    }
    pair_list = [(int(a), int(b)) for a, b in np.asarray(pairs).reshape(-1, 2)]
    return MultiviewResult(names, rel, float(rms), len(obj), pair_list, time.perf_counter() - t0)
