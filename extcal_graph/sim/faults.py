"""Faults injected into observations after detection (detectors rarely produce these on a
clean simulation, real scenes do): outlier corners, misread tags."""

from __future__ import annotations

import numpy as np

from extcal_graph.observations import CameraObservations


def inject_outlier_corners(
    observations: list[CameraObservations],
    fraction: float,
    seed: int,
    offset_range_px: tuple[float, float] = (3.0, 15.0),
) -> int:
    """Move `fraction` of all detected corners (independently per frame) by a random 3-15 px.

    Returns the number of corners moved. In place.
    """
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x0C7]))
    moved = 0
    for cam in observations:
        for f in cam.frames:
            if not len(f.ids):
                continue
            hit = rng.random(f.corners_px.shape[:2]) < fraction
            n = int(hit.sum())
            if not n:
                continue
            r = rng.uniform(*offset_range_px, n)
            a = rng.uniform(0.0, 2.0 * np.pi, n)
            f.corners_px = f.corners_px.copy()
            f.corners_px[hit] += np.column_stack([np.cos(a), np.sin(a)]) * r[:, None]
            moved += n
    return moved
