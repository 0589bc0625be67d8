"""Depth from a rectified stereo pair (OpenCV StereoSGBM) with a ZED-convention confidence.

Z = fx * B / d (metres, along the optical axis). The confidence follows the ZED SDK's convention:
1..100, LOW = confident (a scaled probability of error). Here it is
1 + 99 * min(1, |d_left(x) - d_right(x - d_left)| / lr_max_px), the left-right consistency error
of the two SGBM passes; pixels without a valid disparity get 100. As with the SDK's
confidence_threshold, depth is removed (NaN) wherever confidence > confidence_threshold.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import cv2
import numpy as np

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
        ndisp = cfg.num_disparities
        if ndisp is None:
            ndisp = int(math.ceil(self.fx * self.baseline_m / cfg.min_depth_m / 16.0)) * 16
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
        """depth_m (float32, NaN invalid) and confidence (float32, 1..100) of a rectified pair."""
        gl = _grey(left)
        gr = _grey(right)
        disp_l = self._left.compute(gl, gr).astype(np.float32) / 16.0
        valid = disp_l > 0.0
        if self._right is not None:
            # The right matcher reports negated disparities of the right view.
            disp_r = -self._right.compute(gr, gl).astype(np.float32) / 16.0
            h, w = disp_l.shape
            xs = np.arange(w, dtype=np.float32)[None, :] - disp_l
            xr = np.clip(np.rint(xs), 0, w - 1).astype(np.int64)
            rows = np.arange(h)[:, None]
            err = np.abs(disp_l - disp_r[rows, xr])
            valid &= (xs >= 0) & (disp_r[rows, xr] > 0)
            conf = 1.0 + 99.0 * np.clip(err / self.config.lr_max_px, 0.0, 1.0)
        else:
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


def _grey(img: np.ndarray) -> np.ndarray:
    if img.ndim == 2:
        return img
    if img.shape[2] == 4:
        return cv2.cvtColor(img, cv2.COLOR_BGRA2GRAY)
    return cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
