"""Keep the best K frames per camera once an initial pose is known.

Score = corners that agree with the map x sharpness x valid-depth share (collect.frame_quality)
divided by (1 + reprojection RMSE at the initial pose / 0.5 px): a frame with motion blur, a
partial occlusion or a misdetection sinks, whatever its position in the recording ("best frame",
not "latest frame").
"""

from __future__ import annotations

import numpy as np

from extcal_graph.collect import frame_quality
from extcal_graph.geometry import invert_pose, project_points
from extcal_graph.graph.initialise import CameraInit
from extcal_graph.observations import CameraObservations


def frame_scores(
    cam: CameraObservations, init: CameraInit, corners_by_id: dict[int, np.ndarray]
) -> np.ndarray:
    scores = np.zeros(len(cam.frames))
    if not init.ok:
        return scores
    cam_from_world = invert_pose(init.world_from_cam)
    for i, (f, m, keep) in enumerate(
        zip(cam.frames, init.tag_inliers, init.corner_keep, strict=True)
    ):
        sq = []
        for j in np.flatnonzero(m):
            uv = project_points(cam.intrinsics.K, cam_from_world, corners_by_id[int(f.ids[j])])
            d = np.linalg.norm(uv - f.corners_px[j], axis=1)[keep[j]]
            sq.append(d**2)
        n = int(keep.sum())
        if n == 0:
            continue
        rmse = float(np.sqrt(np.mean(np.concatenate(sq))))
        scores[i] = frame_quality(n, f.blur_px, f.valid_depth_ratio) / (1.0 + rmse / 0.5)
    return scores


def keep_best_frames(
    cam: CameraObservations, init: CameraInit, corners_by_id: dict[int, np.ndarray], k: int
) -> tuple[CameraObservations, CameraInit]:
    """The camera's observations and init decisions restricted to its best k frames."""
    if k is None or len(cam.frames) <= k:
        return cam, init
    scores = frame_scores(cam, init, corners_by_id)
    best = np.sort(np.argsort(-scores, kind="stable")[:k])
    cam2 = CameraObservations(**{**cam.__dict__, "frames": [cam.frames[i] for i in best]})
    init2 = CameraInit(
        **{
            **init.__dict__,
            "tag_inliers": [init.tag_inliers[i] for i in best],
            "corner_keep": [init.corner_keep[i] for i in best],
        }
    )
    return cam2, init2
