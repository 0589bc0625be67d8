"""Depth from a rectified stereo pair (OpenCV StereoSGBM) with a ZED-convention confidence.

Z = fx * B / d (metres, along the optical axis). The confidence follows the ZED SDK's convention:
1..100, LOW = confident (a scaled probability of error). Here it is
1 + 99 * min(1, |d_left(x) - d_right(x - d_left)| / lr_max_px), the left-right consistency error
of the two SGBM passes; pixels without a valid disparity get 100. As with the SDK's
confidence_threshold, depth is removed (NaN) wherever confidence > confidence_threshold.

StereoFrame matches on demand: the whole pair when `depth_m` is read, or only a region around
given image points (`depth_near`: the tags), which is what collect samples on most frames.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import cv2
import numpy as np

from extcal_graph.sources.base import Frame

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class StereoDepthConfig:
    """SGBM settings. num_disparities=None sizes the search for depths >= min_depth_m."""

    min_depth_m: float = 0.7
    num_disparities: int | None = None
    block_size: int = 5
    uniqueness_ratio: int = 10
    speckle_window_size: int = 100
    speckle_range: int = 2
    pre_filter_cap: int = 31
    mode: str = "HH4"  # SGBM, HH, SGBM_3WAY, HH4
    disp12_max_diff: int = 1  # SGBM's internal left-right check (px); -1 disables it
    lr_check: bool = False  # a second, right-view pass: graded LR confidence (2x the time)
    lr_max_px: float = 2.0
    texture_ref_grey: float = 4.0
    confidence_threshold: float = 95.0
    region_margin_px: int = 48  # depth_near: matched this far around the points (SGBM context)
    band_rows: int = 180  # whole pairs are matched in bands this tall (0: in one call)
    scale: float = 1.0  # match at this fraction of the resolution (0.5: half), depth at full size


_MODES = {
    "SGBM": cv2.STEREO_SGBM_MODE_SGBM,
    "HH": cv2.STEREO_SGBM_MODE_HH,
    "SGBM_3WAY": cv2.STEREO_SGBM_MODE_SGBM_3WAY,
    "HH4": cv2.STEREO_SGBM_MODE_HH4,
}


class StereoDepth:
    """Reusable SGBM matcher for one camera (fixed focal length and baseline)."""

    def __init__(self, fx: float, baseline_m: float, config: StereoDepthConfig | None = None):
        if baseline_m <= 0 or fx <= 0:
            raise ValueError(f"need fx > 0 and baseline > 0, got fx={fx}, baseline={baseline_m}")
        self.fx = float(fx)
        self.baseline_m = float(baseline_m)
        self.config = cfg = config if config is not None else StereoDepthConfig()
        if cfg.mode not in _MODES:
            raise ValueError(f"unknown SGBM mode {cfg.mode!r}; choose from {sorted(_MODES)}")
        if not 0.1 <= cfg.scale <= 1.0:
            raise ValueError(f"stereo scale must be in [0.1, 1], got {cfg.scale}")
        ndisp = cfg.num_disparities
        if ndisp is None:
            fx_matched = self.fx * cfg.scale
            ndisp = int(math.ceil(fx_matched * self.baseline_m / cfg.min_depth_m / 16.0)) * 16
        self.num_disparities = max(16, int(math.ceil(ndisp / 16.0)) * 16)
        bs = cfg.block_size
        self._left = cv2.StereoSGBM_create(
            minDisparity=0,
            numDisparities=self.num_disparities,
            blockSize=bs,
            P1=8 * bs * bs,
            P2=32 * bs * bs,
            disp12MaxDiff=cfg.disp12_max_diff,
            preFilterCap=cfg.pre_filter_cap,
            uniquenessRatio=cfg.uniqueness_ratio,
            speckleWindowSize=cfg.speckle_window_size,
            speckleRange=cfg.speckle_range,
            mode=_MODES[cfg.mode],
        )
        self._right = cv2.ximgproc.createRightMatcher(self._left) if cfg.lr_check else None

    def compute(self, left: np.ndarray, right: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """depth_m (float32, NaN invalid) and confidence (float32, 1..100) of a rectified pair.

        Taller pairs are matched in bands of band_rows rows, each with region_margin_px rows of
        context above and below (SGBM's cost volume, ~0.7 kB per pixel at 192 disparities in
        HH4, then stays bounded)."""
        h = left.shape[0]
        band, m = int(self.config.band_rows), int(self.config.region_margin_px)
        if band <= 0 or h <= band + 2 * m:
            return self._compute_whole(left, right)
        depth = np.empty(left.shape[:2], np.float32)
        conf = np.empty(left.shape[:2], np.float32)
        n_bands = -(-h // band)
        step = -(-h // n_bands)  # equal bands
        for y in range(0, h, step):
            y0, y1 = max(0, y - m), min(h, y + step + m)
            d, c = self._compute_whole(left[y0:y1], right[y0:y1])
            k = min(h, y + step) - y
            depth[y : y + k] = d[y - y0 : y - y0 + k]
            conf[y : y + k] = c[y - y0 : y - y0 + k]
        return depth, conf

    def _compute_whole(self, left: np.ndarray, right: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        gl = _grey(left)
        gr = _grey(right)
        s = self.config.scale
        if s != 1.0:
            size = (max(1, round(gl.shape[1] * s)), max(1, round(gl.shape[0] * s)))
            ml = cv2.resize(gl, size, interpolation=cv2.INTER_AREA)
            mr = cv2.resize(gr, size, interpolation=cv2.INTER_AREA)
        else:
            ml, mr = gl, gr
        disp_l = self._left.compute(ml, mr).astype(np.float32) / 16.0
        if self._right is not None:
            # The right matcher reports negated disparities of the right view.
            disp_r = -self._right.compute(mr, ml).astype(np.float32) / 16.0
            h, w = disp_l.shape
            xs = np.arange(w, dtype=np.float32)[None, :] - disp_l
            xr = np.clip(np.rint(xs), 0, w - 1).astype(np.int64)
            rows = np.arange(h)[:, None]
            err = np.abs(disp_l - disp_r[rows, xr])
            lr_ok = (xs >= 0) & (disp_r[rows, xr] > 0)
            conf = 1.0 + 99.0 * np.clip(err / (self.config.lr_max_px * s), 0.0, 1.0)
        else:
            lr_ok, conf = None, None
        if s != 1.0:  # back to full size; disparities in full-resolution pixels
            full = (gl.shape[1], gl.shape[0])
            disp_l = cv2.resize(disp_l, full, interpolation=cv2.INTER_NEAREST) / s
            if conf is not None:
                conf = cv2.resize(conf, full, interpolation=cv2.INTER_NEAREST)
                lr_ok = cv2.resize(lr_ok.astype(np.uint8), full, interpolation=cv2.INTER_NEAREST)
        valid = disp_l > 0.0
        if lr_ok is not None:
            valid &= lr_ok.astype(bool)
        if conf is None:
            conf = np.ones_like(disp_l)
        if self.config.texture_ref_grey > 0:
            gx = cv2.Sobel(gl, cv2.CV_32F, 1, 0, ksize=3) * (1.0 / 8.0)
            bs = self.config.block_size
            g = np.sqrt(cv2.boxFilter(gx * gx, -1, (bs, bs)))
            tex = np.clip(1.0 - g / self.config.texture_ref_grey, 0.0, 1.0)
            conf = np.maximum(conf, 1.0 + 99.0 * tex)
        conf = np.where(valid, conf, 100.0).astype(np.float32)
        with np.errstate(divide="ignore", invalid="ignore"):
            depth = np.where(valid, self.fx * self.baseline_m / disp_l, np.nan).astype(np.float32)
        depth[conf > self.config.confidence_threshold] = np.nan
        return depth, conf

    def compute_near(
        self, left: np.ndarray, right: np.ndarray, points_px: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """compute() restricted to the bounding box of points_px (any (..., 2) array of pixel
        positions, e.g. tag corners) plus region_margin_px: full-size arrays, NaN depth and
        confidence 100 outside the box. The right image is cut num_disparities wider on the
        left, so every disparity of the box is searched as in the full pair."""
        h, w = left.shape[:2]
        pts = np.asarray(points_px, dtype=np.float64).reshape(-1, 2)
        pts = pts[np.isfinite(pts).all(axis=1)]
        if not len(pts):
            return compute_blank(h, w)
        m = int(self.config.region_margin_px)
        x0 = max(0, int(np.floor(pts[:, 0].min())) - m)
        x1 = min(w, int(np.ceil(pts[:, 0].max())) + m + 1)
        y0 = max(0, int(np.floor(pts[:, 1].min())) - m)
        y1 = min(h, int(np.ceil(pts[:, 1].max())) + m + 1)
        if x1 <= x0 or y1 <= y0:
            return compute_blank(h, w)
        cx0 = max(0, x0 - int(math.ceil(self.num_disparities / self.config.scale)))
        if (x1 - cx0) * (y1 - y0) * 2 > w * h:  # most of the image: match it whole
            return self.compute(left, right)
        d, c = self.compute(left[y0:y1, cx0:x1], right[y0:y1, cx0:x1])
        depth, conf = compute_blank(h, w)
        depth[y0:y1, x0:x1] = d[:, x0 - cx0 :]
        conf[y0:y1, x0:x1] = c[:, x0 - cx0 :]
        return depth, conf


def compute_blank(h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
    """No depth anywhere: NaN depth_m, confidence 100 (the ZED convention's 'not confident')."""
    return np.full((h, w), np.nan, np.float32), np.full((h, w), 100.0, np.float32)


class StereoFrame(Frame):
    """A Frame of a rectified pair whose depth is matched when asked for: `depth_m` and
    `confidence` match the whole pair (once, then kept); `depth_near(points_px)` matches only
    around those points unless the whole pair is already matched."""

    def __init__(
        self, index: int, timestamp_ns: int, left: np.ndarray, right: np.ndarray, matcher
    ) -> None:
        self.index = index
        self.timestamp_ns = timestamp_ns
        self.image = left
        self.right = right  # the rectified right image
        self._matcher = matcher
        self._full: tuple[np.ndarray, np.ndarray] | None = None

    def _whole(self) -> tuple[np.ndarray, np.ndarray]:
        if self._full is None:
            self._full = self._matcher.compute(self.image, self.right)
        return self._full

    @property
    def depth_m(self) -> np.ndarray:
        return self._whole()[0]

    @property
    def confidence(self) -> np.ndarray:
        return self._whole()[1]

    def depth_near(self, points_px: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(depth_m, confidence) valid around points_px (see StereoDepth.compute_near)."""
        if self._full is not None:
            return self._full
        return self._matcher.compute_near(self.image, self.right, points_px)


def _grey(img: np.ndarray) -> np.ndarray:
    if img.ndim == 2:
        return img
    if img.shape[2] == 4:
        return cv2.cvtColor(img, cv2.COLOR_BGRA2GRAY)
    return cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
