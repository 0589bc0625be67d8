"""A camera's effective tone curve (gamma), estimated from the black and white levels of its tags.

Blur mixes light linearly; a camera that encodes light with a power law 1/gamma moves the
mid-level crossing of a blurred edge towards the dark side (white areas look too large, by a
fraction of the blur), unless the edge fit raises grey levels to gamma first
(`DetectConfig.edge_gamma`). Printed ink reflects about INK_TO_PAPER of what the paper does, so
beside a tag's edges the encoded levels give dark / light = INK_TO_PAPER ** (1 / gamma); the
median over many edges of a camera is its effective gamma. The model has no black pedestal: an
affine response (grey = offset + gain * light, e.g. the simulator's offset of 12 grey levels)
also compresses the levels and reads as gamma ~1.4 although the edge fit needs 1.0 there. On
real webcams (8-bit output, black near 0) the estimate matches the best gamma measured against
chessboard saddles (docs/detection.md), so `edge_gamma="auto"` is for such cameras.
"""

from __future__ import annotations

import cv2
import numpy as np

from extcal_graph.detect.edges import quad_area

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
