"""Locate tag corners in an UNBLURRED, noiseless render from its anti-aliased straight edges.

A validation tool for the renderer's geometry, independent of its projection code: with a box
filter, the coverage summed across a straight edge in one pixel row (or column) is exactly the
edge's position at that row's centre line. Fitting a line to those positions along each of the
two edges that meet at a corner and intersecting them gives the rendered corner. Only the rough
corner positions are taken from outside, to choose where to look.
"""

from __future__ import annotations

import numpy as np

WINDOW_HALF_PX = 3  # half-width of the row/column window across an edge


def _dist_to_line(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    d = (b - a) / np.linalg.norm(b - a)
    r = p - a
    return abs(float(r[0] * d[1] - r[1] * d[0]))


def edge_line(
    linear: np.ndarray, p0: np.ndarray, p1: np.ndarray, s0: float, s1: float
) -> tuple[np.ndarray, np.ndarray]:
    """(point, unit direction) of the straight edge running from near p0 towards p1, fitted
    over distances s0..s1 px from p0. Raises ValueError if a window does not cross an edge."""
    w = WINDOW_HALF_PX
    d = (p1 - p0) / np.linalg.norm(p1 - p0)
    ax = 1 if abs(d[1]) >= abs(d[0]) else 0  # 1: near-vertical edge, walk the rows
    rows = np.unique(np.round(p0[ax] + np.arange(s0, s1, 0.5) * d[ax]).astype(int))
    pts = []
    for r in rows:
        across = p0[1 - ax] + (r - p0[ax]) * d[1 - ax] / d[ax]
        j0 = int(np.round(across)) - w
        prof = linear[r, j0 : j0 + 2 * w + 1] if ax == 1 else linear[j0 : j0 + 2 * w + 1, r]
        first, last = float(prof[0]), float(prof[-1])
        if abs(first - last) < 0.3 or prof.size != 2 * w + 1:
            raise ValueError(f"window at {r} does not straddle one edge: {prof}")
        pos = j0 - 0.5 + float(np.sum((prof - last) / (first - last)))
        pts.append((pos, r) if ax == 1 else (r, pos))
    arr = np.asarray(pts, dtype=float)
    centre = arr.mean(axis=0)
    return centre, np.linalg.svd(arr - centre)[2][0]


def intersect(l1: tuple[np.ndarray, np.ndarray], l2: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    (p, d), (q, e) = l1, l2
    t = np.linalg.solve(np.column_stack([d, -e]), q - p)
    return p + t[0] * d


def fit_windows(uv: np.ndarray, cells_across: int = 8) -> list[tuple[int, float, float]]:
    """Corners k of a tag (rough (4, 2) corners) whose two edges can be fitted: (k, s0, s1).

    Needs the black border (1 / cells_across of the tag across each edge) wide enough for the
    window and a stretch [s0, s1] of each edge clear of the other edge and of the data cells.
    """
    w = WINDOW_HALF_PX
    out = []
    for k in range(4):
        P, A, B = uv[k], uv[(k + 1) % 4], uv[(k - 1) % 4]
        border = (
            min(
                min(_dist_to_line(uv[(k + j) % 4], P, A) for j in (2, 3)),
                min(_dist_to_line(uv[(k + j) % 4], P, B) for j in (1, 2)),
            )
            / cells_across
        )
        da, db = (A - P) / np.linalg.norm(A - P), (B - P) / np.linalg.norm(B - P)
        sin = abs(float(da[0] * db[1] - da[1] * db[0]))
        s0 = 1.5 * (w + 2) / sin + 2.0
        s1 = 0.4 * min(float(np.linalg.norm(A - P)), float(np.linalg.norm(B - P)))
        if border >= 1.5 * (w + 2) and s1 - s0 >= 10.0:
            out.append((k, s0, s1))
    return out


def rendered_corner_offsets(linear: np.ndarray, corners_px: dict[int, np.ndarray]) -> np.ndarray:
    """(K, 2) rendered-minus-given offsets of every fittable corner of the given tags."""
    out = []
    for uv in corners_px.values():
        uv = np.asarray(uv, dtype=float)
        for k, s0, s1 in fit_windows(uv):
            P, A, B = uv[k], uv[(k + 1) % 4], uv[(k - 1) % 4]
            found = intersect(edge_line(linear, P, A, s0, s1), edge_line(linear, P, B, s0, s1))
            out.append(found - P)
    return np.asarray(out, dtype=float).reshape(-1, 2)
