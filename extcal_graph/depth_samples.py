"""Reading depth maps at pixels: samples on detected tags (for depth factors) and the
5x5-median check of solved corners against measured depth (`depth_verify`)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from extcal_graph.observations import DepthSamples


@dataclass(frozen=True)
class DepthSamplingConfig:
    grid_n: int = 8  # grid_n x grid_n samples inside each tag
    inset: float = 0.08  # stay this fraction of the tag side away from its edges
    include_corners: bool = True
    confidence_threshold: float = 50.0  # ZED convention: samples ABOVE this are dropped
    min_depth_m: float = 0.1
    max_depth_m: float = 40.0


def _unit_square_grid(grid_n: int, inset: float, include_corners: bool) -> np.ndarray:
    g = np.linspace(inset, 1.0 - inset, grid_n) if grid_n > 0 else np.zeros(0)
    pts = np.array([(x, y) for y in g for x in g]).reshape(-1, 2)
    if include_corners:
        pts = np.vstack([np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]), pts])
    return pts


def _homographies_unit_to_quad(corners_px: np.ndarray) -> np.ndarray:
    """(M, 3, 3) homographies mapping the unit square (TL=(0,0), TR=(1,0), BR, BL) to each quad."""
    src = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    out = np.empty((corners_px.shape[0], 3, 3))
    for m, quad in enumerate(corners_px):
        A = []
        for (x, y), (u, v) in zip(src, quad, strict=True):
            A.append([x, y, 1, 0, 0, 0, -u * x, -u * y, -u])
            A.append([0, 0, 0, x, y, 1, -v * x, -v * y, -v])
        _, _, vt = np.linalg.svd(np.asarray(A))
        out[m] = vt[-1].reshape(3, 3) / vt[-1, -1]
    return out


def valid_depth_mask(depth_m: np.ndarray, cfg: DepthSamplingConfig) -> np.ndarray:
    with np.errstate(invalid="ignore"):
        return np.isfinite(depth_m) & (depth_m >= cfg.min_depth_m) & (depth_m <= cfg.max_depth_m)


def sample_tag_depth(
    ids: np.ndarray,
    corners_px: np.ndarray,
    depth_m: np.ndarray,
    confidence: np.ndarray | None,
    cfg: DepthSamplingConfig,
) -> DepthSamples:
    """Depth at the corners and a grid inside each detected tag (nearest pixel, valid only).

    The returned uv is the centre of the pixel that was read, so the depth factor models exactly
    the ray the measurement belongs to.
    """
    if len(ids) == 0:
        return DepthSamples.empty()
    unit = _unit_square_grid(cfg.grid_n, cfg.inset, cfg.include_corners)
    H = _homographies_unit_to_quad(np.asarray(corners_px, dtype=float))
    homog = np.concatenate([unit, np.ones((len(unit), 1))], axis=1)
    uvw = np.einsum("mij,pj->mpi", H, homog)
    uv = uvw[..., :2] / uvw[..., 2:3]  # (M, P, 2)
    tag_ids = np.repeat(np.asarray(ids, dtype=int), len(unit))
    det_index = np.repeat(np.arange(len(ids)), len(unit))
    uv = uv.reshape(-1, 2)
    col = np.rint(uv[:, 0]).astype(int)
    row = np.rint(uv[:, 1]).astype(int)
    h, w = depth_m.shape
    inside = (col >= 0) & (col < w) & (row >= 0) & (row < h)
    tag_ids, det_index, col, row = tag_ids[inside], det_index[inside], col[inside], row[inside]
    z = depth_m[row, col].astype(float)
    conf = (
        np.ones_like(z, dtype=np.float32)
        if confidence is None
        else confidence[row, col].astype(np.float32)
    )
    keep = valid_depth_mask(z, cfg)
    if confidence is not None:
        keep &= conf <= cfg.confidence_threshold
    # one sample per pixel and tag (small tags put several grid points on one pixel)
    key = (det_index.astype(np.int64) << 40) + (row.astype(np.int64) << 20) + col
    _, first = np.unique(key, return_index=True)
    uniq = np.zeros_like(keep)
    uniq[first] = True
    keep &= uniq
    uv_px = np.stack([col[keep], row[keep]], axis=1).astype(float)
    return DepthSamples(tag_ids[keep], uv_px, z[keep], conf[keep], det_index[keep])


def median_depth_5x5(
    depth_m: np.ndarray, uv_px: np.ndarray, cfg: DepthSamplingConfig
) -> np.ndarray:
    """Median of the valid depth in the 5x5 window around each pixel (NaN where none is valid)."""
    h, w = depth_m.shape
    out = np.full(len(uv_px), np.nan)
    for k, (u, v) in enumerate(np.asarray(uv_px, dtype=float)):
        if not (np.isfinite(u) and np.isfinite(v)):
            continue
        c, r = int(round(u)), int(round(v))
        if c < 0 or r < 0 or c >= w or r >= h:
            continue
        win = depth_m[max(r - 2, 0) : r + 3, max(c - 2, 0) : c + 3].astype(float)
        win = win[valid_depth_mask(win, cfg)]
        if win.size:
            out[k] = float(np.median(win))
    return out
