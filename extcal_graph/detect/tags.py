"""Tag detection: OpenCV's ArucoDetector (both polarities, ROI tracking) plus the edge refinement.

Pixel convention: pixel centres at integer coordinates (OpenCV). Corner order per tag: TL, TR, BR,
BL as OpenCV's ArUco detector reports them.
"""

from __future__ import annotations

import functools
import itertools
from dataclasses import dataclass, field

import cv2
import numpy as np

from extcal_graph.camera import PinholeIntrinsics
from extcal_graph.detect.config import DetectConfig, cells_across
from extcal_graph.detect.edges import (
    border_bias_px,
    gamma_lut,
    quad_area,
    refine_corners_edges,
    shift_edges_inward,
)
from extcal_graph.detect.tone import (
    border_bias_table,
    gamma_from_border,
    gamma_from_levels,
    tag_levels,
)

# TagDetections.corner_method codes.
CORNER_OPENCV, CORNER_EDGES, CORNER_APRILTAG = 0, 1, 2

_CV_REFINE = {
    "edges": cv2.aruco.CORNER_REFINE_SUBPIX,  # the initial corners and the fallback
    "subpix": cv2.aruco.CORNER_REFINE_SUBPIX,
    "none": cv2.aruco.CORNER_REFINE_NONE,
    "contour": cv2.aruco.CORNER_REFINE_CONTOUR,
    "apriltag": cv2.aruco.CORNER_REFINE_APRILTAG,
}


@dataclass
class TagDetections:
    """Tags found in one image (M tags).

    ids: (M,) int. corners_px: (M, 4, 2) float64, TL, TR, BR, BL, pixel centres at integers.
    refined: (M,) True where the edge refinement replaced all four corners (False: the OpenCV
        corners are kept, for all or some corners: tiny tag, grazing view, tag at the image
        border, failed fit, or another refinement method).
    corner_refined: (M, 4) the same per corner (a corner needs both of its edges fitted).
    edge_residual_px: (M, 4) RMS distance of the edge points from their fitted line, edge k from
        corner k to k+1; NaN where the edge was not fitted.
    edge_sigma_px: (M,) blur estimate: sigma of a Gaussian edge matching the steepest slope
        (includes the pixel footprint, ~0.3 px for a perfectly sharp image); NaN if unknown.
    contrast: (M,) |quiet zone - black border| grey levels; NaN if unknown.
    inverted: (M,) True for a white-on-black tag (measured by the edge fit, or known from the
        detection pass).
    area_px: (M,) area of the corner quadrilateral in square pixels.
    corner_method: (M, 4) uint8 where each corner came from: CORNER_OPENCV (OpenCV's corner of
        the configured method; SUBPIX under "edges"), CORNER_EDGES (the edge fit) or
        CORNER_APRILTAG (the corrected APRILTAG fallback, `DetectConfig.edge_fallback`).
    edge_gamma: the exponent the edge fit raised grey levels to (`DetectConfig.edge_gamma`, or
        the estimate when that is "auto"; 1.0 for OpenCV's methods).
    edge_bias_px: (M,) how far outside the true edges the mid-level edges lay, measured from the
        tag's one-cell border (`edges.border_bias_px`) and removed from the refined corners when
        `DetectConfig.edge_border_correction` is on, or measured for the camera's edge offset
        (`edge_offset_px` auto: before that offset was removed); NaN where not measured.
    edge_offset_px: the edge offset removed from every refined corner (px, > 0: the edges were
        moved inwards; `DetectConfig.edge_offset_px`).
    """

    ids: np.ndarray
    corners_px: np.ndarray
    refined: np.ndarray
    corner_refined: np.ndarray
    edge_residual_px: np.ndarray
    edge_sigma_px: np.ndarray
    contrast: np.ndarray
    inverted: np.ndarray
    area_px: np.ndarray
    corner_method: np.ndarray
    image_shape: tuple[int, int] = field(default=(0, 0))
    edge_gamma: float = 1.0
    edge_bias_px: np.ndarray | None = None
    edge_offset_px: float = 0.0

    def __post_init__(self) -> None:
        if self.edge_bias_px is None:
            self.edge_bias_px = np.full(len(self.ids), np.nan)

    def __len__(self) -> int:
        return int(self.ids.shape[0])

    @classmethod
    def empty(cls, image_shape: tuple[int, int] = (0, 0)) -> TagDetections:
        return cls(
            ids=np.zeros(0, dtype=np.int64),
            corners_px=np.zeros((0, 4, 2)),
            refined=np.zeros(0, dtype=bool),
            corner_refined=np.zeros((0, 4), dtype=bool),
            edge_residual_px=np.zeros((0, 4)),
            edge_sigma_px=np.zeros(0),
            contrast=np.zeros(0),
            inverted=np.zeros(0, dtype=bool),
            area_px=np.zeros(0),
            corner_method=np.zeros((0, 4), dtype=np.uint8),
            image_shape=image_shape,
        )

    def select(self, index: np.ndarray) -> TagDetections:
        """A subset by boolean mask or integer index array."""
        return TagDetections(
            ids=self.ids[index],
            corners_px=self.corners_px[index],
            refined=self.refined[index],
            corner_refined=self.corner_refined[index],
            edge_residual_px=self.edge_residual_px[index],
            edge_sigma_px=self.edge_sigma_px[index],
            contrast=self.contrast[index],
            inverted=self.inverted[index],
            area_px=self.area_px[index],
            corner_method=self.corner_method[index],
            image_shape=self.image_shape,
            edge_gamma=self.edge_gamma,
            edge_bias_px=self.edge_bias_px[index],
            edge_offset_px=self.edge_offset_px,
        )

    def by_id(self) -> dict[int, np.ndarray]:
        """id -> (4, 2) corners (the first detection if an id appears twice)."""
        out: dict[int, np.ndarray] = {}
        for i, c in zip(self.ids, self.corners_px, strict=True):
            out.setdefault(int(i), c)
        return out


@functools.lru_cache(maxsize=16)
def _aruco_detector(dictionary: str, cv_refine: int) -> cv2.aruco.ArucoDetector:
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv_refine
    # OpenCV 5.1 with detectInvertedMarker also accepts the inner contour of a normal tag's
    # border as an "inverted" tag (corners ~1 cell inside, unrefined): we run a separate pass on
    # the inverted image instead.
    params.detectInvertedMarker = False
    d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dictionary))
    return cv2.aruco.ArucoDetector(d, params)


def _polarities(config: DetectConfig) -> tuple[bool, ...]:
    """Detection passes to run: False = black-on-white, True = white-on-black (inverted)."""
    return {"false": (False,), "true": (True,), "auto": (False, True)}[config.inverted]


def to_grey(image: np.ndarray) -> np.ndarray:
    """(H, W) uint8 from grey, BGR or BGRA uint8."""
    img = np.asarray(image)
    if img.dtype != np.uint8:
        raise ValueError(f"detect_tags needs a uint8 image, got {img.dtype}")
    if img.ndim == 2:
        return img
    if img.ndim == 3 and img.shape[2] == 1:
        return img[:, :, 0]
    if img.ndim == 3 and img.shape[2] == 3:
        return cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    if img.ndim == 3 and img.shape[2] == 4:
        return cv2.cvtColor(img, cv2.COLOR_BGRA2GRAY)
    raise ValueError(f"detect_tags needs an (H, W) or (H, W, 3|4) image, got shape {img.shape}")


def _raw_detect(
    grey: np.ndarray,
    config: DetectConfig,
    polarities: tuple[bool, ...],
    refinement: str | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """OpenCV detection: ids (M,), corners (M, 4, 2) float64, inverted flags (M,).
    refinement: OpenCV's method (default: the one `config.refinement` starts from)."""
    method = config.refinement if refinement is None else refinement
    detector = _aruco_detector(config.dictionary, int(_CV_REFINE[method]))
    ids_l, corners_l, inv_l = [], [], []
    for inverted in polarities:
        src = cv2.bitwise_not(grey) if inverted else np.ascontiguousarray(grey)
        corners, ids, _ = detector.detectMarkers(src)
        if ids is None or len(ids) == 0:
            continue
        ids_l.append(np.asarray(ids, dtype=np.int64).reshape(-1))
        corners_l.append(np.stack([np.asarray(k, dtype=np.float64).reshape(4, 2) for k in corners]))
        inv_l.append(np.full(len(corners), inverted))
    if not ids_l:
        return np.zeros(0, dtype=np.int64), np.zeros((0, 4, 2)), np.zeros(0, dtype=bool)
    ids, corners, inv = np.concatenate(ids_l), np.concatenate(corners_l), np.concatenate(inv_l)
    if len(polarities) > 1 and len(ids) > 1:
        keep = _dedupe(ids, corners)
        ids, corners, inv = ids[keep], corners[keep], inv[keep]
    return ids, corners, inv


# OpenCV's APRILTAG refinement reports corners this far off OpenCV's pixel-centre convention (the
# AprilTag library puts pixel centres at +0.5): measured +0.48/+0.46 px on the simulator and
# +0.43 px on real webcams (scripts/measure_real_corners.py); added to its corners.
APRILTAG_OFFSET_PX = -0.5


def apriltag_corners(
    grey: np.ndarray, corners_px: np.ndarray, tag_id: int, inverted: bool, config: DetectConfig
) -> np.ndarray | None:
    """One tag's (4, 2) corners by OpenCV's APRILTAG refinement, searched in a crop around its
    detected `corners_px` (the full-image APRILTAG pass is ~6x slower than SUBPIX), corrected
    by APRILTAG_OFFSET_PX; None if the crop does not give that tag back."""
    h, w = grey.shape
    lo, hi = corners_px.min(axis=0), corners_px.max(axis=0)
    m = config.roi_margin_frac * float(np.max(hi - lo)) + config.roi_margin_px
    x0, y0 = int(max(0, np.floor(lo[0] - m))), int(max(0, np.floor(lo[1] - m)))
    x1, y1 = int(min(w, np.ceil(hi[0] + m) + 1)), int(min(h, np.ceil(hi[1] + m) + 1))
    crop = grey[y0:y1, x0:x1]
    centre = corners_px.mean(axis=0) - [x0, y0]
    size = float(np.max(hi - lo))
    best = _apriltag_in(crop, tag_id, inverted, config, centre, size)
    if best is not None:
        return best + np.array([x0, y0], dtype=np.float64) + APRILTAG_OFFSET_PX
    # Small tags AprilTag's quad fit does not take: once more on the crop upsampled 2x (its
    # pixel-centre offset then applies in the upsampled pixels: x = x_up / 2 - 0.5 exactly).
    up = cv2.resize(crop, None, fx=2.0, fy=2.0, interpolation=cv2.INTER_LINEAR)
    best = _apriltag_in(up, tag_id, inverted, config, 2.0 * centre + 0.5, 2.0 * size)
    if best is None:
        return None
    return best / 2.0 - 0.5 + np.array([x0, y0], dtype=np.float64)


def _apriltag_in(
    crop: np.ndarray,
    tag_id: int,
    inverted: bool,
    config: DetectConfig,
    centre: np.ndarray,
    size: float,
) -> np.ndarray | None:
    """OpenCV's APRILTAG corners (uncorrected, crop pixels) of `tag_id` near `centre`, or None."""
    ids, found, _ = _raw_detect(crop, config, (bool(inverted),), "apriltag")
    best, best_d = None, np.inf
    for i, c in zip(ids, found, strict=True):
        d = float(np.linalg.norm(c.mean(axis=0) - centre))
        if int(i) == int(tag_id) and d < best_d:
            best, best_d = c, d
    if best is None or best_d > 0.25 * size:
        return None
    return best


def _dedupe(ids: np.ndarray, corners: np.ndarray) -> np.ndarray:
    """Indices to keep: of two same-id detections at one place, the larger quadrilateral."""
    centres = corners.mean(axis=1)
    sizes = np.sqrt([quad_area(c) for c in corners])
    keep = np.ones(len(ids), dtype=bool)
    for i in range(len(ids)):
        for j in range(i + 1, len(ids)):
            if keep[i] and keep[j] and ids[i] == ids[j]:
                if np.linalg.norm(centres[i] - centres[j]) < 0.3 * max(sizes[i], sizes[j]):
                    keep[j if sizes[i] >= sizes[j] else i] = False
    return np.nonzero(keep)[0]


def _rois_around(
    previous: TagDetections, shape: tuple[int, int], config: DetectConfig
) -> list[tuple[tuple[int, int, int, int], tuple[bool, ...]]]:
    """Merged, clipped (x0, y0, x1, y1) boxes (exclusive ends) around the previous tags, each
    with the polarity passes it needs (the previous tags' polarities; both if `auto` and mixed)."""
    h, w = shape
    allowed = _polarities(config)
    boxes: list[list[int]] = []
    pols: list[set[bool]] = []
    for c, inv in zip(previous.corners_px, previous.inverted, strict=True):
        lo, hi = c.min(axis=0), c.max(axis=0)
        m = config.roi_margin_frac * float(np.max(hi - lo)) + config.roi_margin_px
        x0, y0 = int(max(0, np.floor(lo[0] - m))), int(max(0, np.floor(lo[1] - m)))
        x1, y1 = int(min(w, np.ceil(hi[0] + m) + 1)), int(min(h, np.ceil(hi[1] + m) + 1))
        if x1 - x0 >= 8 and y1 - y0 >= 8:
            boxes.append([x0, y0, x1, y1])
            pols.append({bool(inv)} & set(allowed) or set(allowed))
    while (pair := _first_overlap(boxes)) is not None:
        i, j = pair
        a, b = boxes[i], boxes[j]
        boxes[i] = [min(a[0], b[0]), min(a[1], b[1]), max(a[2], b[2]), max(a[3], b[3])]
        pols[i] |= pols[j]
        del boxes[j], pols[j]
    return [((b[0], b[1], b[2], b[3]), tuple(sorted(p))) for b, p in zip(boxes, pols, strict=True)]


def _first_overlap(boxes: list[list[int]]) -> tuple[int, int] | None:
    """The first pair (i < j) of (x0, y0, x1, y1) boxes with exclusive ends that share a pixel."""
    for i, j in itertools.combinations(range(len(boxes)), 2):
        a, b = boxes[i], boxes[j]
        if a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3]:
            return i, j
    return None


def detect_tags(
    image: np.ndarray,
    config: DetectConfig | None = None,
    previous: TagDetections | None = None,
    intrinsics: PinholeIntrinsics | None = None,
    edge_gamma: float | None = None,
    edge_offset_px: float | None = None,
) -> TagDetections:
    """Detect tags in one grey or BGR uint8 image; corners in that image's pixels.

    previous: detections from an earlier frame of the same (nearly static) camera; when given and
        non-empty, only regions around those tags are searched (much faster at 1080p; tags that
        appear elsewhere are missed, see `TagTracker` for periodic full searches).
    intrinsics: the camera, needed only for an image with lens distortion (the edge fit then
        works in the undistorted image); None or rectified intrinsics: straight edges.
    edge_gamma: overrides `config.edge_gamma` (TagTracker passes its per-camera estimate); with
        "auto" (and no override) the gamma is estimated from this image's tags (`tone`).
    edge_offset_px: overrides `config.edge_offset_px` likewise (TagTracker's per-camera value);
        with "auto" (and no override) measured from this image's largest refined tags.
    """
    config = DetectConfig() if config is None else config
    grey = to_grey(image)
    shape = (int(grey.shape[0]), int(grey.shape[1]))
    if previous is not None and len(previous) > 0:
        parts = []
        for (x0, y0, x1, y1), pols in _rois_around(previous, shape, config):
            ids, corners, inv = _raw_detect(grey[y0:y1, x0:x1], config, pols)
            if len(ids):
                parts.append((ids, corners + np.array([x0, y0], dtype=np.float64), inv))
        if not parts:
            return TagDetections.empty(shape)
        ids = np.concatenate([p[0] for p in parts])
        corners = np.concatenate([p[1] for p in parts])
        inv = np.concatenate([p[2] for p in parts])
    else:
        ids, corners, inv = _raw_detect(grey, config, _polarities(config))
    m = len(ids)
    if m == 0:
        return TagDetections.empty(shape)
    out = TagDetections(
        ids=ids,
        corners_px=corners,
        refined=np.zeros(m, dtype=bool),
        corner_refined=np.zeros((m, 4), dtype=bool),
        edge_residual_px=np.full((m, 4), np.nan),
        edge_sigma_px=np.full(m, np.nan),
        contrast=np.full(m, np.nan),
        inverted=inv,
        area_px=np.array([quad_area(c) for c in corners]),
        corner_method=np.full((m, 4), CORNER_OPENCV, dtype=np.uint8),
        image_shape=shape,
    )
    if config.refinement == "edges":
        n_cells = cells_across(config.dictionary)
        gamma = config.edge_gamma if edge_gamma is None else edge_gamma
        if gamma == "auto":
            g = estimate_gamma(grey, corners, n_cells, config, intrinsics)
            gamma = g if np.isfinite(g) else 1.0
        out.edge_gamma = float(gamma)
        _refine_edges(grey, out, previous, config, intrinsics, float(gamma), n_cells)
        if not config.edge_border_correction:  # that one removed each tag's own bias
            offset = config.edge_offset_px if edge_offset_px is None else edge_offset_px
            if offset == "auto":
                offset = measure_edge_offset(grey, out, config, intrinsics)
            _remove_edge_offset(out, float(offset), intrinsics)
    return out


# detect_tags with edge_offset_px="auto" measures the border bias of this many of the largest
# refined tags per image.
OFFSET_TAGS_PER_IMAGE = 6


def measure_edge_offset(
    grey: np.ndarray,
    out: TagDetections,
    config: DetectConfig,
    intrinsics: PinholeIntrinsics | None = None,
    max_tags: int = OFFSET_TAGS_PER_IMAGE,
) -> float:
    """The median edge bias (`edges.border_bias_px`, px: how far outside the true edges the
    refined ones lie) of the `max_tags` largest fully refined tags of `out` (written to
    out.edge_bias_px, measured on out's corners less out.edge_offset_px); 0 if none."""
    n_cells = cells_across(config.dictionary)
    lut = gamma_lut(out.edge_gamma)
    idx = np.flatnonzero(out.refined)
    idx = idx[np.argsort(-out.area_px[idx])][:max_tags]
    for k in idx:
        b = border_bias_px(
            grey, lut, out.corners_px[k], n_cells, config, intrinsics, out.edge_sigma_px[k]
        )
        cell = np.sqrt(out.area_px[k]) / n_cells
        b += out.edge_offset_px  # the bias before an offset already removed
        out.edge_bias_px[k] = b if abs(b) <= MAX_OFFSET_CELLS * cell else np.nan
    b = out.edge_bias_px[idx]
    b = b[np.isfinite(b)]
    return float(np.median(b)) if len(b) else 0.0


# A tag's border bias beyond this fraction of a cell is not believed (a misread border).
MAX_OFFSET_CELLS = 0.15


def _remove_edge_offset(
    out: TagDetections, offset_px: float, intrinsics: PinholeIntrinsics | None
) -> None:
    """Move the edges of every tag's refined corners inwards by offset_px (in place)."""
    out.edge_offset_px = offset_px
    if offset_px == 0.0:
        return
    for k in np.flatnonzero(out.corner_refined.any(axis=1)):
        out.corners_px[k] = shift_edges_inward(
            out.corners_px[k], offset_px, out.corner_refined[k], intrinsics
        )
        out.area_px[k] = quad_area(out.corners_px[k])


# detect_tags with edge_gamma="auto" estimates the gamma from this many of the largest tags.
GAMMA_TAGS_PER_IMAGE = 3


def estimate_gamma(
    grey: np.ndarray,
    corners_px: np.ndarray,
    n_cells: int,
    config: DetectConfig,
    intrinsics: PinholeIntrinsics | None = None,
) -> float:
    """One image's effective gamma from its tags (OpenCV's corners are close enough): where the
    GAMMA_TAGS_PER_IMAGE largest tags' border widths say the mid level marks the edges
    (`tone.gamma_from_border`), else from all tags' black and white levels
    (`tone.gamma_from_levels`); NaN if neither can tell."""
    largest = np.argsort([-quad_area(c) for c in corners_px])[:GAMMA_TAGS_PER_IMAGE]
    table = border_bias_table(grey, corners_px[largest], n_cells, config, intrinsics)
    g = gamma_from_border(table)
    if np.isfinite(g):
        return g
    every = np.ones(len(corners_px), dtype=bool)
    return gamma_from_levels(*tag_levels(grey, corners_px, every, n_cells))


def _refine_edges(
    grey: np.ndarray,
    out: TagDetections,
    previous: TagDetections | None,
    config: DetectConfig,
    intrinsics: PinholeIntrinsics | None,
    gamma: float,
    n_cells: int,
) -> None:
    """The edge fit on every tag of `out` (in place, from its OpenCV corners), then the
    configured fallback for the corners it could not refine."""
    lut = gamma_lut(gamma)
    ids, corners = out.ids, out.corners_px
    starts = _starts_from_previous(previous, ids, corners, config)
    for k in range(len(ids)):
        try:
            res = refine_corners_edges(
                grey, corners[k], n_cells, config, lut, starts[k], intrinsics
            )
        except (ValueError, np.linalg.LinAlgError, FloatingPointError, cv2.error):
            res = None
        if res is not None:
            out.corners_px[k] = res.corners_px
            out.refined[k] = res.refined
            out.corner_refined[k] = res.corner_refined
            out.corner_method[k][res.corner_refined] = CORNER_EDGES
            out.edge_residual_px[k] = res.edge_residual_px
            out.edge_sigma_px[k] = res.edge_sigma_px
            out.contrast[k] = res.contrast
            out.edge_bias_px[k] = res.edge_bias_px
            if np.isfinite(res.polarity):
                out.inverted[k] = res.polarity < 0
        if config.edge_fallback == "apriltag" and not out.corner_refined[k].all():
            c = apriltag_corners(grey, corners[k], int(ids[k]), bool(out.inverted[k]), config)
            if c is not None:
                todo = ~out.corner_refined[k]
                out.corners_px[k][todo] = c[todo]
                out.corner_method[k][todo] = CORNER_APRILTAG
        out.area_px[k] = quad_area(out.corners_px[k])


def _starts_from_previous(
    previous: TagDetections | None, ids: np.ndarray, corners: np.ndarray, config: DetectConfig
) -> list[np.ndarray | None]:
    """Per detection: the previous frame's refined corners of the same tag if it has not moved
    (a static camera then converges in one refinement round), else None."""
    starts: list[np.ndarray | None] = [None] * len(ids)
    if previous is None or len(previous) == 0:
        return starts
    for k, (i, c) in enumerate(zip(ids, corners, strict=True)):
        for j in np.nonzero((previous.ids == i) & previous.refined)[0]:
            p = previous.corners_px[j]
            if float(np.max(np.linalg.norm(p - c, axis=1))) <= config.edge_max_shift_px:
                starts[k] = p
                break
    return starts


class TagTracker:
    """Per-camera detection for (nearly) static scenes: a full-image search on the first frame,
    every `full_every` frames and whenever a tracked tag is lost; ROI searches around the
    previous tags otherwise.

    With `edge_gamma="auto"` the tracker estimates the camera's gamma from the border widths of
    the tags it has seen (`tone.gamma_from_border`; from their black and white levels while no
    border can be measured), until GAMMA_TAGS tags, then keeps it fixed (`gamma`; NaN before the
    first estimate, when each frame uses its own). With `edge_offset_px="auto"` it likewise
    measures the camera's edge offset from the first OFFSET_TAGS refined tags' borders and keeps
    it (`edge_offset_px`; NaN before, when each frame measures its own)."""

    GAMMA_SAMPLES = 400  # edges, for the estimate from black and white levels
    GAMMA_TAGS = 20  # tags with a measured border, for the estimate from border widths
    OFFSET_TAGS = 12  # refined tags with a measured border bias, for the edge offset

    def __init__(
        self,
        config: DetectConfig | None = None,
        full_every: int = 30,
        intrinsics: PinholeIntrinsics | None = None,
    ) -> None:
        self.config = DetectConfig() if config is None else config
        self.intrinsics = intrinsics
        self.full_every = max(1, int(full_every))
        self._previous: TagDetections | None = None
        self._since_full = 0
        self._levels: list[tuple[np.ndarray, np.ndarray]] = []
        self._border: list[np.ndarray] = []
        self._gamma_fixed = False
        self.gamma = float("nan") if self.config.edge_gamma == "auto" else self.config.edge_gamma
        self._offsets: list[np.ndarray] = []
        auto_offset = self.config.edge_offset_px == "auto"
        self.edge_offset_px = float("nan") if auto_offset else self.config.edge_offset_px

    def detect(self, image: np.ndarray) -> TagDetections:
        prev = self._previous
        g = None if not np.isfinite(self.gamma) else self.gamma
        # until the camera's offset is fixed: none (measured below once the gamma is fixed)
        o = self.edge_offset_px if np.isfinite(self.edge_offset_px) else 0.0
        kw = {"intrinsics": self.intrinsics, "edge_gamma": g, "edge_offset_px": o}
        if prev is None or len(prev) == 0 or self._since_full >= self.full_every:
            det = detect_tags(image, self.config, **kw)
            self._since_full = 1
        else:
            det = detect_tags(image, self.config, previous=prev, **kw)
            if not set(int(i) for i in prev.ids) <= set(int(i) for i in det.ids):
                det = detect_tags(image, self.config, **kw)
                self._since_full = 1
            else:
                self._since_full += 1
        if self.config.refinement == "edges" and not self.settled:
            gamma_fixed = self._gamma_fixed or self.config.edge_gamma != "auto"
            grey = to_grey(image)
            if self.config.edge_gamma == "auto":
                self._update_gamma(grey, det)
            if gamma_fixed and self.config.edge_offset_px == "auto":
                self._update_offset(grey, det)
        self._previous = det
        return det

    @property
    def settled(self) -> bool:
        """The camera's gamma and edge offset are fixed (configured, or estimated and kept)."""
        gamma_ok = self.config.edge_gamma != "auto" or self._gamma_fixed
        return gamma_ok and np.isfinite(self.edge_offset_px)

    def _update_offset(self, grey: np.ndarray, det: TagDetections) -> None:
        """Measure the border biases of a frame's refined tags (at the camera's fixed gamma);
        once there are OFFSET_TAGS, their median is the camera's edge offset from then on, the
        frames before keep none. One value for every later frame: a per-frame estimate would
        add an error shared by a tag's four edges that changes from frame to frame, which the
        graph's edge-line model does not expect."""
        if np.isfinite(self.edge_offset_px) or self.config.edge_border_correction:
            return
        measure_edge_offset(grey, det, self.config, self.intrinsics, self.OFFSET_TAGS)
        self._offsets.append(det.edge_bias_px[np.isfinite(det.edge_bias_px)])
        b = np.concatenate(self._offsets)
        if len(b) >= self.OFFSET_TAGS:
            self.edge_offset_px = float(np.median(b))

    def _update_gamma(self, grey: np.ndarray, det: TagDetections) -> None:
        if self._gamma_fixed or not len(det):
            return
        n_cells = cells_across(self.config.dictionary)
        # tags of any method: corners within ~0.5 px are enough for both estimates
        table = border_bias_table(grey, det.corners_px, n_cells, self.config, self.intrinsics)
        self._border.append(table[np.all(np.isfinite(table), axis=1)])
        rows = np.concatenate(self._border)
        g = gamma_from_border(rows)
        if np.isfinite(g):
            self.gamma = g
            self._gamma_fixed = len(rows) >= self.GAMMA_TAGS
            return
        if sum(len(d) for d, _ in self._levels) >= self.GAMMA_SAMPLES:
            return
        every = np.ones(len(det), dtype=bool)
        self._levels.append(tag_levels(grey, det.corners_px, every, n_cells))
        dark = np.concatenate([d for d, _ in self._levels])
        light = np.concatenate([w for _, w in self._levels])
        g = gamma_from_levels(dark, light)
        if np.isfinite(g):
            self.gamma = g
