"""Per-corner noise levels of the detector, as measured on real images.

`corner_sigma_px` gives the per-axis standard deviation of a detected corner from where it came
from (`TagDetections.corner_method`), the tag's cell size, viewing angle and blur. The numbers
are the radial RMS errors (reference error removed) measured against chessboard saddles on the
caliscope webcams by scripts/measure_real_corners.py (docs/detection.md, "Noise levels"),
divided by sqrt(2) for one axis. They are systematic per tag and view more than random per
frame (docs/detection.md): use them as the size of a corner's error, not as independent noise.
"""

from __future__ import annotations

import numpy as np

from extcal_graph.detect.tags import CORNER_APRILTAG, CORNER_EDGES, CORNER_OPENCV, TagDetections

# Bins of the tables (lower edges) and, per corner method, the measured radial RMS (px) per bin.
CELL_BINS_PX = (0.0, 4.0, 5.0, 6.0, 8.0)
VIEW_BINS_DEG = (0.0, 30.0, 45.0, 60.0)
BLUR_BINS_PX = (0.0, 0.4, 0.5, 0.6)

# Radial RMS-ref (px) by cell bin, per method. Measured on the caliscope webcams, 117 views,
# 4,104 corners (docs/detection.md): CORNER_EDGES with edge_gamma=auto on the corners it refines
# (none has cells < 4 px: that bin repeats 4-5 px, widened); CORNER_APRILTAG the corrected
# APRILTAG fallback (cells < 5 px: the fallback corners; larger: APRILTAG on the tags the edge
# fit refines); CORNER_OPENCV = SUBPIX.
_BY_CELL = {
    CORNER_EDGES: (0.25, 0.20, 0.18, 0.175, 0.26),
    CORNER_APRILTAG: (0.276, 0.239, 0.28, 0.32, 0.41),
    CORNER_OPENCV: (0.706, 0.60, 0.43, 0.52, 0.57),
}
# Factor on the cell-size figure by viewing-angle bin (bin RMS / pooled RMS of that method).
# The edge fit refines almost nothing beyond 60 deg: its last factor is an assumption (1.6).
_VIEW_FACTOR = {
    CORNER_EDGES: (1.25, 0.93, 1.02, 1.6),
    CORNER_APRILTAG: (1.26, 0.99, 0.94, 1.13),
    CORNER_OPENCV: (0.97, 0.86, 0.98, 1.27),
}
# Factor by blur bin for the edge fit (the others do not measure blur); >= 0.6 px: 44 corners.
_BLUR_FACTOR = (1.10, 0.875, 1.21, 2.0)


def _bin(x: np.ndarray, edges: tuple[float, ...]) -> np.ndarray:
    return np.clip(np.searchsorted(np.asarray(edges), x, side="right") - 1, 0, len(edges) - 1)


def corner_sigma_px(
    method: np.ndarray | int,
    cell_px: np.ndarray | float,
    view_cos: np.ndarray | float,
    blur_px: np.ndarray | float = np.nan,
) -> np.ndarray:
    """Per-axis corner sigma (px), broadcast over the arguments.

    method: CORNER_EDGES / CORNER_APRILTAG / CORNER_OPENCV (TagDetections.corner_method);
    cell_px: the tag's bit-cell size (sqrt(area) / cells across); view_cos: cos of the angle
    between the tag's normal and the line of sight (1 = face-on); blur_px: the edge fit's blur
    sigma (NaN: unknown, taken as typical)."""
    method, cell, cosv, blur = np.broadcast_arrays(
        np.asarray(method, dtype=int),
        np.asarray(cell_px, dtype=float),
        np.asarray(view_cos, dtype=float),
        np.asarray(blur_px, dtype=float),
    )
    view_deg = np.degrees(np.arccos(np.clip(np.abs(cosv), 0.0, 1.0)))
    cb, vb = _bin(cell, CELL_BINS_PX), _bin(view_deg, VIEW_BINS_DEG)
    bb = _bin(np.where(np.isfinite(blur), blur, 0.45), BLUR_BINS_PX)
    out = np.empty(method.shape)
    for m in (CORNER_EDGES, CORNER_APRILTAG, CORNER_OPENCV):
        sel = method == m
        r = np.asarray(_BY_CELL[m])[cb] * np.asarray(_VIEW_FACTOR[m])[vb]
        if m == CORNER_EDGES:
            r = r * np.asarray(_BLUR_FACTOR)[bb]
        out[sel] = r[sel]
    unknown = ~np.isin(method, (CORNER_EDGES, CORNER_APRILTAG, CORNER_OPENCV))
    if unknown.any():
        raise ValueError(f"unknown corner method(s) {sorted(set(method[unknown].tolist()))}")
    return out / np.sqrt(2.0)


def view_cos_from_quad(corners_px: np.ndarray) -> np.ndarray:
    """(M,) rough cos of the viewing angle of (M, 4, 2) tag quadrilaterals: area over the
    square of the longest side (1 face-on; a square tilted by a about one axis gives cos a)."""
    c = np.asarray(corners_px, dtype=float).reshape(-1, 4, 2)
    x, y = c[..., 0], c[..., 1]
    area = 0.5 * np.abs(
        np.sum(x * np.roll(y, -1, axis=1), axis=1) - np.sum(y * np.roll(x, -1, axis=1), axis=1)
    )
    side = np.max(np.linalg.norm(np.roll(c, -1, axis=1) - c, axis=2), axis=1)
    return np.clip(area / np.maximum(side**2, 1e-12), 0.0, 1.0)


def detection_sigmas_px(det: TagDetections, n_cells: int) -> np.ndarray:
    """(M, 4) per-axis corner sigmas of one image's detections (`corner_sigma_px` with the
    cell size from the tag's area and the viewing angle from its shape)."""
    if not len(det):
        return np.zeros((0, 4))
    cell = np.sqrt(det.area_px) / n_cells
    cosv = view_cos_from_quad(det.corners_px)
    return corner_sigma_px(
        det.corner_method,
        cell[:, None],
        cosv[:, None],
        det.edge_sigma_px[:, None],
    )
