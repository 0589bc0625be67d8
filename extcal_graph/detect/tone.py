"""A camera's effective tone curve (gamma), estimated from its tags.

Blur mixes light linearly; a camera that encodes light with a power law 1/gamma moves the
mid-level crossing of a blurred edge towards the dark side (white areas look too large, by a
fraction of the blur), unless the edge fit raises grey levels to gamma first
(`DetectConfig.edge_gamma`). Two estimates:

- From the border widths (`gamma_from_border`, used by edge_gamma="auto"): a tag's border is
  exactly one cell wide, and a wrong gamma moves its outer and inner edges the same way towards
  the darker side, so the border measured at the mid level is too wide or too narrow
  (`edges.border_bias_px`). The gamma where that bias vanishes is the camera's. It needs no
  assumption on the print or a black level: on the simulator (linear light on a pedestal of 12
  grey levels) it reads 1.0, on the same frames gamma-encoded with 1/2.2 it reads 2.2.
- From the black and white levels (`gamma_from_levels`, the fallback when no border can be
  measured: cells under 4 px): printed ink reflects about INK_TO_PAPER of what the paper does,
  so dark / light = INK_TO_PAPER ** (1 / gamma). A black pedestal or flare also compresses the
  levels (the simulator's pedestal reads as gamma ~1.4).
"""

from __future__ import annotations

import cv2
import numpy as np

from extcal_graph.camera import PinholeIntrinsics
from extcal_graph.detect.config import DetectConfig
from extcal_graph.detect.edges import border_bias_by_gamma, border_profiles, quad_area

# Reflectance of printed black ink relative to the paper (laser / inkjet on white paper ~0.05-0.07;
# the simulator renders 0.05 / 0.85 = 0.059, which this maps to gamma 1.0).
INK_TO_PAPER = 0.06
GAMMA_RANGE = (1.0, 4.0)
# Fewer usable edges than this give no estimate (NaN).
MIN_LEVEL_SAMPLES = 8


def tag_levels(
    grey: np.ndarray, corners_px: np.ndarray, refined: np.ndarray, n_cells: int
) -> tuple[np.ndarray, np.ndarray]:
    """Dark and light grey levels (K,) beside the edges of the tags selected by `refined`.

    grey: (H, W) uint8; corners_px: (M, 4, 2) (within ~0.5 px is enough); refined: (M,) bool.
    Per edge, 3x3-pixel means at half a cell inside (the middle of the one-cell border) and
    half a cell outside (the middle of the one-cell quiet zone) of the edge's midpoint; the
    darker is the dark level, so both print polarities work. Cells under 3 px are skipped."""
    dark, light = [], []
    h, w = grey.shape
    for c in np.asarray(corners_px)[np.asarray(refined, dtype=bool)]:
        cell = np.sqrt(quad_area(c)) / n_cells
        if not cell >= 3.0:
            continue
        centre = c.mean(axis=0)
        for e in range(4):
            mid = 0.5 * (c[e] + c[(e + 1) % 4])
            out = mid - centre
            out /= np.linalg.norm(out)
            p_in, p_out = mid - 0.5 * cell * out, mid + 0.5 * cell * out
            if not all(1.5 <= p[0] <= w - 2.5 and 1.5 <= p[1] <= h - 2.5 for p in (p_in, p_out)):
                continue
            a = float(cv2.getRectSubPix(grey, (3, 3), (float(p_in[0]), float(p_in[1]))).mean())
            b = float(cv2.getRectSubPix(grey, (3, 3), (float(p_out[0]), float(p_out[1]))).mean())
            dark.append(min(a, b))
            light.append(max(a, b))
    return np.asarray(dark, dtype=float), np.asarray(light, dtype=float)


def gamma_from_levels(
    dark: np.ndarray, light: np.ndarray, ink_to_paper: float = INK_TO_PAPER
) -> float:
    """The effective gamma: median of ln(ink_to_paper) / ln(dark / light), clipped to
    GAMMA_RANGE; NaN with fewer than MIN_LEVEL_SAMPLES usable (0 < dark < light) pairs."""
    dark, light = np.asarray(dark, dtype=float), np.asarray(light, dtype=float)
    ok = (dark > 0) & (light > dark + 1.0)
    if ok.sum() < MIN_LEVEL_SAMPLES:
        return float("nan")
    g = np.log(ink_to_paper) / np.log(dark[ok] / light[ok])
    return float(np.clip(np.median(g), *GAMMA_RANGE))


# Gammas at which border_bias_table measures each tag's border bias.
BORDER_GAMMAS = tuple(float(g) for g in np.arange(1.0, 4.01, 0.5))
# Fewer tags with a border measurement than this give no estimate (NaN).
MIN_BORDER_TAGS = 1


def border_bias_table(
    grey: np.ndarray,
    corners_px: np.ndarray,
    n_cells: int,
    config: DetectConfig,
    intrinsics: PinholeIntrinsics | None = None,
) -> np.ndarray:
    """(M, len(BORDER_GAMMAS)) each tag's mid-level bias (`edges.border_bias_by_gamma`, px)
    with the sampled grey levels raised to each gamma (profiles sampled once); NaN where a
    tag's border cannot be measured."""
    out = np.full((len(corners_px), len(BORDER_GAMMAS)), np.nan)
    for i, c in enumerate(np.asarray(corners_px, dtype=float)):
        bp = border_profiles(grey, None, c, n_cells, config, intrinsics)
        if bp is not None:  # sampled once, raised to each gamma
            out[i] = border_bias_by_gamma(bp, np.asarray(BORDER_GAMMAS), n_cells, config)
    return out


def gamma_from_border(table: np.ndarray) -> float:
    """The gamma at which the tags' border bias vanishes: the zero of the per-gamma median of a
    `border_bias_table` (linear interpolation), clipped to GAMMA_RANGE; NaN with fewer than
    MIN_BORDER_TAGS measured tags. With the right tone curve a blurred edge's mid level marks
    the edge, so every edge, the outer ones and the border's inner ones, is where it should be;
    a wrong gamma moves them all towards the darker side, which widens the border on one print
    polarity and narrows it on the other."""
    t = np.asarray(table, dtype=float).reshape(-1, len(BORDER_GAMMAS))
    t = t[np.all(np.isfinite(t), axis=1)]
    if len(t) < MIN_BORDER_TAGS:
        return float("nan")
    m = np.median(t, axis=0)
    gs = np.asarray(BORDER_GAMMAS)
    if np.all(m > 0) or np.all(m < 0):  # no zero inside the grid: the nearer end
        g = gs[-1] if abs(m[-1]) < abs(m[0]) else gs[0]
        return float(np.clip(g, *GAMMA_RANGE))
    k = int(np.flatnonzero(np.sign(m[:-1]) != np.sign(m[1:]))[0])
    g = gs[k] + (gs[k + 1] - gs[k]) * m[k] / (m[k] - m[k + 1])
    return float(np.clip(g, *GAMMA_RANGE))
