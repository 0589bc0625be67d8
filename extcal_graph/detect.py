"""Tag detection: OpenCV's ArucoDetector plus an edge-line corner refinement.

Blur rounds a tag's corners, so corner refiners that look at the corner itself (OpenCV's SUBPIX)
carry a systematic error of a few tenths of a pixel. The straight edges of the outer black square
stay straight under blur: `refinement="edges"` locates each edge sub-pixel along its central part
(mid-level crossing of step profiles sampled across it), fits a line per edge and intersects
adjacent lines. See docs/detection.md for the method and the measured accuracy.

Pixel convention: pixel centres at integer coordinates (OpenCV). Corner order per tag: TL, TR, BR,
BL as OpenCV's ArUco detector reports them.
"""

from __future__ import annotations

import functools
import itertools
from collections.abc import Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np

from extcal_graph.camera import PinholeIntrinsics
from extcal_graph.errors import ConfigError
from extcal_graph.undistort import distort_pixels, undistort_corners_px

REFINEMENTS = ("edges", "subpix", "none", "contour", "apriltag")
_CV_REFINE = {
    "edges": cv2.aruco.CORNER_REFINE_SUBPIX,  # the initial corners and the fallback
    "subpix": cv2.aruco.CORNER_REFINE_SUBPIX,
    "none": cv2.aruco.CORNER_REFINE_NONE,
    "contour": cv2.aruco.CORNER_REFINE_CONTOUR,
    "apriltag": cv2.aruco.CORNER_REFINE_APRILTAG,
}
INVERTED_CHOICES = ("auto", "true", "false")

# Edge k of a tag runs from corner k to corner k+1 (TL->TR, TR->BR, BR->BL, BL->TL). In the tag's
# own square [0, n] x [0, n] (cells, x right, y down) its outward normal is:
_CANON_OUTWARD = np.array([[0.0, -1.0], [1.0, 0.0], [0.0, 1.0], [-1.0, 0.0]])


def dictionary_names() -> list[str]:
    """All predefined OpenCV dictionary names, e.g. DICT_APRILTAG_36h11, DICT_4X4_1000."""
    return sorted(n for n in dir(cv2.aruco) if n.startswith("DICT_"))


@dataclass(frozen=True)
class DetectConfig:
    """Detector settings (frozen, hashable; the OpenCV detector is built once per dictionary and
    method and reused for every frame).

    dictionary: any OpenCV predefined dictionary name (see `dictionary_names()`).
    refinement: "edges" (ours, initialised with and falling back to SUBPIX) or one of OpenCV's
        methods "subpix", "none", "contour", "apriltag" (raw OpenCV output; note "apriltag"
        reports corners ~0.5 px off the OpenCV pixel-centre convention).
    inverted: "false" black-on-white tags only, "true" white-on-black only, "auto" both.
    edge_*: parameters of the edge refinement (units in the names; "cells" are tag bit cells).
    """

    dictionary: str = "DICT_APRILTAG_36h11"
    refinement: str = "edges"
    inverted: str = "auto"
    # Tags whose cells are smaller than this keep the SUBPIX corners (too few pixels per edge).
    edge_min_cell_px: float = 4.0
    # Level windows start this far from the edge (past most of the blurred transition) and end
    # this far before the end of the quiet zone and of the border (the next step).
    edge_blur_margin_px: float = 2.0
    # Length of each of the two level windows (light and dark side).
    edge_level_window_px: float = 3.0
    # Profiles start this far from the corners, where blur bends the edge.
    edge_corner_margin_cells: float = 0.5
    # Width of the light quiet zone outside the black square that profiles may reach into.
    edge_quiet_zone_cells: float = 1.0
    # At most this many profiles per edge, evenly spread along its central part.
    edge_max_profiles: int = 96
    # Sample step along each profile, and the image interpolation ("cubic" or "linear").
    edge_profile_step_px: float = 0.5
    edge_interpolation: str = "cubic"
    # Minimum |light - dark| level difference of a usable profile, grey levels.
    edge_min_contrast: float = 10.0
    # Edge points further than this many robust sigmas from the line are rejected.
    edge_outlier_sigma: float = 3.0
    # A refined corner may move at most max(this, 0.25 cell) / sin(corner angle) from the
    # initial corner (sin clipped at 0.2).
    edge_max_shift_px: float = 3.0
    # At most this many sample -> fit -> intersect rounds (each samples perpendicular to and
    # centred on the previous round's edges); stops once no corner moved more than
    # edge_converged_px (each round re-centres its profiles on the edges it finds, so a round
    # that started within a few tenths of a pixel needs no successor).
    edge_iterations: int = 3
    edge_converged_px: float = 0.25
    # Intensities are raised to this power before locating the mid level (linearises a
    # gamma-encoded image; 1.0 = the image is linear in light).
    edge_gamma: float = 1.0
    # ROI search around `previous` detections: margin as a fraction of the tag size, plus pixels.
    roi_margin_frac: float = 0.35
    roi_margin_px: float = 16.0

    def __post_init__(self) -> None:
        inv = self.inverted
        if isinstance(inv, bool):
            object.__setattr__(self, "inverted", "true" if inv else "false")
        else:
            object.__setattr__(self, "inverted", str(inv).strip().lower())
        object.__setattr__(self, "refinement", str(self.refinement).strip().lower())
        object.__setattr__(self, "dictionary", str(self.dictionary).strip())
        if self.refinement not in REFINEMENTS:
            raise ConfigError(
                None,
                f"detect.refinement={self.refinement!r} is unknown",
                f"use one of {', '.join(REFINEMENTS)}",
            )
        if self.inverted not in INVERTED_CHOICES:
            raise ConfigError(
                None,
                f"detect.inverted={self.inverted!r} is unknown",
                "use auto, true or false",
            )
        if not (self.dictionary.startswith("DICT_") and hasattr(cv2.aruco, self.dictionary)):
            raise ConfigError(
                None,
                f"detect.dictionary={self.dictionary!r} is not an OpenCV dictionary",
                f"use one of {', '.join(dictionary_names())}",
            )
        if self.edge_interpolation not in ("cubic", "linear"):
            raise ConfigError(
                None,
                f"detect.edge_interpolation={self.edge_interpolation!r} is unknown",
                "use cubic or linear",
            )
        if self.edge_iterations < 1 or self.edge_max_profiles < 4:
            raise ConfigError(
                None,
                "detect.edge_iterations must be >= 1 and detect.edge_max_profiles >= 4",
                "raise them (defaults: 3 and 96)",
            )
        if not (self.edge_profile_step_px > 0 and self.edge_blur_margin_px > 0):
            raise ConfigError(
                None,
                "detect.edge_profile_step_px and detect.edge_blur_margin_px must be > 0",
                "use the defaults 0.5 and 2.0",
            )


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
    image_shape: tuple[int, int] = field(default=(0, 0))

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
            image_shape=self.image_shape,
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


@functools.lru_cache(maxsize=16)
def cells_across(dictionary: str) -> int:
    """Bit cells across the outer black square (data cells + the one-cell black border)."""
    d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dictionary))
    return int(d.markerSize) + 2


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
    grey: np.ndarray, config: DetectConfig, polarities: tuple[bool, ...]
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """OpenCV detection: ids (M,), corners (M, 4, 2) float64, inverted flags (M,)."""
    detector = _aruco_detector(config.dictionary, int(_CV_REFINE[config.refinement]))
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


def _dedupe(ids: np.ndarray, corners: np.ndarray) -> np.ndarray:
    """Indices to keep: of two same-id detections at one place, the larger quadrilateral."""
    centres = corners.mean(axis=1)
    sizes = np.sqrt([_quad_area(c) for c in corners])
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
) -> TagDetections:
    """Detect tags in one grey or BGR uint8 image; corners in that image's pixels.

    previous: detections from an earlier frame of the same (nearly static) camera; when given and
        non-empty, only regions around those tags are searched (much faster at 1080p; tags that
        appear elsewhere are missed, see `TagTracker` for periodic full searches).
    intrinsics: the camera, needed only for an image with lens distortion (the edge fit then
        works in the undistorted image); None or rectified intrinsics: straight edges.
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
        area_px=np.array([_quad_area(c) for c in corners]),
        image_shape=shape,
    )
    if config.refinement == "edges":
        lut = _gamma_lut(config.edge_gamma)
        n_cells = cells_across(config.dictionary)
        starts = _starts_from_previous(previous, ids, corners, config)
        for k in range(m):
            try:
                res = refine_corners_edges(
                    grey, corners[k], n_cells, config, lut, starts[k], intrinsics
                )
            except (ValueError, np.linalg.LinAlgError, FloatingPointError, cv2.error):
                res = None
            if res is None:
                continue
            out.corners_px[k] = res.corners_px
            out.refined[k] = res.refined
            out.corner_refined[k] = res.corner_refined
            out.edge_residual_px[k] = res.edge_residual_px
            out.edge_sigma_px[k] = res.edge_sigma_px
            out.contrast[k] = res.contrast
            if np.isfinite(res.polarity):
                out.inverted[k] = res.polarity < 0
            out.area_px[k] = _quad_area(out.corners_px[k])
    return out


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
    previous tags otherwise."""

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

    def detect(self, image: np.ndarray) -> TagDetections:
        prev = self._previous
        if prev is None or len(prev) == 0 or self._since_full >= self.full_every:
            det = detect_tags(image, self.config, intrinsics=self.intrinsics)
            self._since_full = 1
        else:
            det = detect_tags(image, self.config, previous=prev, intrinsics=self.intrinsics)
            if not set(int(i) for i in prev.ids) <= set(int(i) for i in det.ids):
                det = detect_tags(image, self.config, intrinsics=self.intrinsics)
                self._since_full = 1
            else:
                self._since_full += 1
        self._previous = det
        return det


# ----------------------------------------------------------------------- ChArUco chessboard


@dataclass
class ChessboardCorners:
    """ChArUco chessboard corners found in one image: ids (P,) map-wide point ids
    (`MarkerMap.chessboard_points_by_id`), corners_px (P, 2) in that image's pixels."""

    ids: np.ndarray
    corners_px: np.ndarray

    def __len__(self) -> int:
        return int(self.ids.shape[0])

    @staticmethod
    def empty() -> ChessboardCorners:
        return ChessboardCorners(np.zeros(0, dtype=np.int64), np.zeros((0, 2)))


@functools.lru_cache(maxsize=16)
def _charuco_detector(spec) -> cv2.aruco.CharucoDetector:
    from extcal_graph.boards import charuco_board_from_spec

    params = cv2.aruco.DetectorParameters()
    # The saddle points are refined by cv2.cornerSubPix inside detectBoard: iterate to 0.01 px
    # (OpenCV stops at 0.1 px by default).
    params.cornerRefinementMinAccuracy = 0.01
    params.cornerRefinementMaxIterations = 100
    charuco = cv2.aruco.CharucoParameters()
    charuco.tryRefineMarkers = False  # markers come from detect_tags, already refined
    return cv2.aruco.CharucoDetector(
        charuco_board_from_spec(spec), charuco, params, cv2.aruco.RefineParameters()
    )


def detect_charuco_corners(
    image: np.ndarray, boards: Sequence, tags: TagDetections
) -> ChessboardCorners:
    """Chessboard corners of the ChArUco `boards` (markers.CharucoSpec) seen in `image`, from
    the board's markers among `tags` (detect_tags on the same image): OpenCV interpolates each
    corner from its neighbouring markers (local homography) and refines it with cornerSubPix.
    A board whose markers were seen inverted (white on black) is searched in the inverted image.
    """
    if not len(boards) or not len(tags):
        return ChessboardCorners.empty()
    grey = to_grey(image)
    uniq, counts = np.unique(tags.ids, return_counts=True)
    unique_ids = set(int(i) for i in uniq[counts == 1])  # a repeated id cannot be placed
    ids_out, px_out = [], []
    for spec in boards:
        on_board = set(int(i) for i in spec.marker_ids) & unique_ids
        sel = np.array([int(i) in on_board for i in tags.ids], dtype=bool)
        if sel.sum() < 2:  # a chessboard corner needs two markers (OpenCV's minMarkers)
            continue
        src = cv2.bitwise_not(grey) if np.mean(tags.inverted[sel]) > 0.5 else grey
        corners = [c.astype(np.float32).reshape(1, 4, 2) for c in tags.corners_px[sel]]
        mids = tags.ids[sel].astype(np.int32).reshape(-1, 1)
        try:
            cc, ci, _, _ = _charuco_detector(spec).detectBoard(
                src, markerCorners=corners, markerIds=mids
            )
        except cv2.error:
            continue
        if ci is None or not len(ci):
            continue
        ids_out.append(spec.first_point_id + np.asarray(ci, dtype=np.int64).reshape(-1))
        px_out.append(np.asarray(cc, dtype=np.float64).reshape(-1, 2))
    if not ids_out:
        return ChessboardCorners.empty()
    return ChessboardCorners(np.concatenate(ids_out), np.concatenate(px_out))


# ----------------------------------------------------------------------------- edge refinement


@dataclass
class EdgeRefinement:
    """Result of `refine_corners_edges` for one tag (fields as in TagDetections)."""

    corners_px: np.ndarray
    refined: bool
    corner_refined: np.ndarray
    edge_residual_px: np.ndarray
    edge_sigma_px: float
    contrast: float
    polarity: float  # +1 dark square on light surround, -1 inverted, NaN unknown
    edge_points_px: list = field(default_factory=list)  # per edge (K, 2) inlier points


def _quad_area(c: np.ndarray) -> float:
    x, y = c[:, 0], c[:, 1]
    return float(0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def _homography_square_to(corners: np.ndarray, n: float) -> np.ndarray:
    """Homography from the tag square [0, n]^2 (TL, TR, BR, BL) to the image corners (float64)."""
    src = np.array([[0.0, 0.0], [n, 0.0], [n, n], [0.0, n]])
    a = np.zeros((8, 8))
    b = np.zeros(8)
    for i, ((x, y), (u, v)) in enumerate(zip(src, corners, strict=True)):
        a[2 * i] = [x, y, 1.0, 0.0, 0.0, 0.0, -u * x, -u * y]
        a[2 * i + 1] = [0.0, 0.0, 0.0, x, y, 1.0, -v * x, -v * y]
        b[2 * i], b[2 * i + 1] = u, v
    return np.append(np.linalg.solve(a, b), 1.0).reshape(3, 3)


def _apply_h(h: np.ndarray, pts: np.ndarray) -> np.ndarray:
    p = pts @ h[:, :2].T + h[:, 2]
    return p[..., :2] / p[..., 2:3]


def _bilinear(
    img: np.ndarray, lut: np.ndarray | None, x: np.ndarray, y: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Bilinear samples (float64 weights) at float coordinates, and a validity mask.

    img: (H, W) uint8; lut: optional 256-entry float table applied to the pixels first.
    """
    h, w = img.shape
    valid = (x >= 0.0) & (y >= 0.0) & (x <= w - 1.0) & (y <= h - 1.0)
    xc = np.clip(np.where(valid, x, 0.0), 0.0, w - 1.0)
    yc = np.clip(np.where(valid, y, 0.0), 0.0, h - 1.0)
    x0 = xc.astype(np.intp)
    y0 = yc.astype(np.intp)
    fx, fy = xc - x0, yc - y0
    x1, y1 = np.minimum(x0 + 1, w - 1), np.minimum(y0 + 1, h - 1)
    if lut is None:
        lut = _IDENTITY_LUT
    v00, v01 = lut[img[y0, x0]], lut[img[y0, x1]]
    v10, v11 = lut[img[y1, x0]], lut[img[y1, x1]]
    top = v00 + fx * (v01 - v00)
    bottom = v10 + fx * (v11 - v10)
    return top + fy * (bottom - top), valid


def _sample(
    img: np.ndarray, lut: np.ndarray | None, x: np.ndarray, y: np.ndarray, method: str
) -> tuple[np.ndarray, np.ndarray]:
    """Image samples at float coordinates and a validity mask ("linear" or "cubic")."""
    if method == "linear":
        return _bilinear(img, lut, x, y)
    h, w = img.shape
    valid = (x >= 1.0) & (y >= 1.0) & (x <= w - 2.0) & (y <= h - 2.0)
    x0 = int(np.clip(np.floor(x.min()) - 2, 0, w - 1))
    y0 = int(np.clip(np.floor(y.min()) - 2, 0, h - 1))
    x1 = int(np.clip(np.ceil(x.max()) + 3, x0 + 1, w))
    y1 = int(np.clip(np.ceil(y.max()) + 3, y0 + 1, h))
    patch = img[y0:y1, x0:x1]
    patch = (lut[patch] if lut is not None else patch).astype(np.float32)
    shape2d = (-1, x.shape[-1]) if x.ndim > 1 else (1, -1)
    mx = (x - x0).astype(np.float32).reshape(shape2d)
    my = (y - y0).astype(np.float32).reshape(shape2d)
    # Outside the patch (only where the sample is invalid anyway) the border is replicated.
    v = cv2.remap(patch, mx, my, cv2.INTER_CUBIC, borderMode=cv2.BORDER_REPLICATE)
    return v.reshape(x.shape).astype(np.float64), valid


_IDENTITY_LUT = np.arange(256, dtype=np.float64)
# Edge points may lie this far from the current edge estimate (the rest waits for the next round).
_RECENTRE_PX = 1.5


def _line_tls(x: np.ndarray, y: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, float]:
    """Weighted total-least-squares line n . p = d through points (x, y) (unit n)."""
    sw = float(w.sum())
    mx, my = float(w @ x) / sw, float(w @ y) / sw
    dx, dy = x - mx, y - my
    wdx, wdy = w * dx, w * dy
    sxx, syy, sxy = float(wdx @ dx), float(wdy @ dy), float(wdx @ dy)
    theta = 0.5 * np.arctan2(2.0 * sxy, sxx - syy)  # direction of largest spread
    nrm = np.array([-np.sin(theta), np.cos(theta)])
    return nrm, float(nrm[0] * mx + nrm[1] * my)


def _fit_line_tls(pts: np.ndarray, k_sigma: float) -> tuple[np.ndarray, float, np.ndarray] | None:
    """Robust TLS line: refit without points beyond k_sigma robust (MAD) sigmas (floor 0.05 px).

    Returns (n, d, inlier mask) or None with fewer than 4 inliers."""
    if len(pts) < 4:
        return None
    x, y = pts[:, 0].copy(), pts[:, 1].copy()
    keep = np.ones(len(pts), dtype=bool)
    nrm, dd = _line_tls(x, y, keep.astype(np.float64))
    for _ in range(5):
        r = np.abs(nrm[0] * x + nrm[1] * y - dd)
        rk = r[keep]
        sig = 1.4826 * float(np.partition(rk, len(rk) // 2)[len(rk) // 2])
        new_keep = r <= max(k_sigma * sig, 0.05)
        if new_keep.sum() < 4:
            return None
        if np.array_equal(new_keep, keep):
            break
        keep = new_keep
        nrm, dd = _line_tls(x, y, keep.astype(np.float64))
    return nrm, dd, keep


def _edge_points(
    img: np.ndarray,
    lut: np.ndarray | None,
    corners: np.ndarray,
    h: np.ndarray,
    n: int,
    cfg: DetectConfig,
    blur_px: float = float("nan"),
    intrinsics: PinholeIntrinsics | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Sub-pixel points on the four edges: (4, P, 2) points, (4, P) usable mask, (4, P) signed
    contrasts and (4, P) blur sigmas (edge k from corner k to k+1).

    h maps the tag square to the image, or with a distorted `intrinsics` to the ideal pinhole
    image (the profile centres are then distorted onto the curved edges).

    Profiles run along the image normal of the current edge estimate through points spread over
    the central part of each edge. Each profile gets a light level (quiet zone side) and a dark
    level (border side) from two windows placed symmetrically about the current edge, far enough
    from it to skip most of the blurred transition and short enough to stay inside the quiet zone
    and the one-cell border; the edge point is where the profile crosses the mid level.
    """
    a, b = corners, np.roll(corners, -1, axis=0)
    length = np.linalg.norm(b - a, axis=1)
    n_prof_max = cfg.edge_max_profiles
    nothing = (
        np.zeros((4, 0, 2)),
        np.zeros((4, 0), dtype=bool),
        np.zeros((4, 0)),
        np.zeros((4, 0)),
    )
    if np.any(length < 4.0):
        return nothing
    tangent = (b - a) / length[:, None]
    normal = np.stack([tangent[:, 1], -tangent[:, 0]], axis=1)
    canon = np.array([[0.0, 0.0], [n, 0.0], [n, n], [0.0, n]])
    ca, cb = canon, np.roll(canon, -1, axis=0)
    m = cfg.edge_blur_margin_px
    if np.isfinite(blur_px):
        m = max(m, 2.6 * blur_px)  # ~ where a Gaussian-blurred step has settled
    # Keep profiles off the corners by a fraction of a cell and by at least 1.5 blur margins.
    mc = np.maximum(cfg.edge_corner_margin_cells, 1.5 * m * n / length)
    if np.any(n - 2 * mc < 0.5):
        return nothing
    n_prof = int(np.clip(np.floor(np.min(length * (n - 2 * mc) / n)), 4, n_prof_max))
    t = (mc[:, None] + np.linspace(0.0, 1.0, n_prof)[None] * (n - 2 * mc)[:, None]) / n
    pe_c = ca[:, None] + t[..., None] * (cb - ca)[:, None]  # (4, P, 2) in the tag square
    pe = _apply_h(h, pe_c)
    p_out = _apply_h(h, pe_c + cfg.edge_quiet_zone_cells * _CANON_OUTWARD[:, None])
    p_in = _apply_h(h, pe_c - _CANON_OUTWARD[:, None])
    if intrinsics is not None and not intrinsics.is_rectified:
        pe, p_out, p_in = (distort_pixels(q, intrinsics) for q in (pe, p_out, p_in))
    flip = np.einsum("ek,ek->e", (p_out - pe).mean(axis=1), normal) < 0
    normal[flip] *= -1.0
    # Room on each side along the image normal: up to the end of the quiet zone / the border.
    room = np.minimum(
        np.einsum("epk,ek->ep", p_out - pe, normal), np.einsum("epk,ek->ep", pe - p_in, normal)
    )
    # Windows start mg from the edge and end m before the next step (the far step's blur would
    # bias one level only). mg shrinks on thin (foreshortened) cells down to 0.75 px: the
    # edge's own blur enters both windows alike and leaves the mid level unbiased.
    mg = np.clip(room - m - 1.0, 0.75, m)
    width = np.minimum(room - m - mg, cfg.edge_level_window_px)  # (4, P)
    ok = width >= 0.5
    width = np.where(ok, width, 0.5)
    step = cfg.edge_profile_step_px
    shift = _RECENTRE_PX
    # The border side of each profile must stay inside both neighbouring edges, clear of their
    # blur: near an acute corner the dark window is shortened, or the profile dropped.
    clear = 1.5 * m
    for nb in (-1, 1):
        k = (np.arange(4) + nb) % 4
        inward = -normal[k]  # (4, 2) inward normals of the neighbouring edges
        g0 = np.einsum("epk,ek->ep", pe - corners[k][:, None, :], inward)
        ok &= g0 - shift * np.abs(np.einsum("ek,ek->e", normal, inward))[:, None] >= clear
        approach = np.einsum("ek,ek->e", normal, inward)[:, None]  # > 0: nearer when inward
        max_depth = np.where(approach > 1e-9, (g0 - clear) / np.maximum(approach, 1e-9), np.inf)
        width = np.minimum(width, max_depth - mg - shift)
    ok &= width >= 0.5
    width = np.where(ok, width, 0.5)
    half = int(np.ceil(((mg + width).max() + shift) / step))
    d = np.arange(-half, half + 1) * step  # (S,)
    xs = pe[:, :, 0:1] + d * normal[:, None, 0:1]  # (4, P, S) sample coordinates
    ys = pe[:, :, 1:2] + d * normal[:, None, 1:2]
    vals, valid = _sample(img, lut, xs, ys, cfg.edge_interpolation)
    span = (mg + width + shift)[..., None]
    in_span = np.abs(d) < span
    usable = ok & np.all(valid | ~in_span, axis=2)
    # Levels from windows symmetric about the centre c, then the mid-level crossing nearest c;
    # repeated with c at that crossing so the windows end up symmetric about the edge itself.
    vals32 = vals.astype(np.float32)
    d32 = d.astype(np.float32)
    mg3 = mg[..., None].astype(np.float32)
    c = np.zeros(usable.shape)
    for _ in range(3):
        rel = d32 - c[..., None].astype(np.float32)
        arel = np.abs(rel)
        w_c = np.minimum(width, span[..., 0] - mg - np.abs(c))
        usable &= w_c >= 0.5
        reach = (mg + np.maximum(w_c, 0.5))[..., None].astype(np.float32)
        win = (arel >= mg3) & (arel <= reach)
        n_light = np.count_nonzero(win & (rel > 0), axis=2)
        n_dark = np.count_nonzero(win & (rel < 0), axis=2)
        wv = np.where(win, vals32, np.float32(0.0))
        s_all = wv.sum(axis=2, dtype=np.float64)
        s_light = np.where(rel > 0, wv, np.float32(0.0)).sum(axis=2, dtype=np.float64)
        light = s_light / np.maximum(n_light, 1)
        dark = (s_all - s_light) / np.maximum(n_dark, 1)
        contrast = light - dark
        # Signed so that every profile rises from the border side to the quiet zone side.
        sgn = np.sign(contrast).astype(np.float32)[..., None]
        f = sgn * (vals32 - (0.5 * (light + dark)).astype(np.float32)[..., None])
        search = (arel < reach) & in_span
        rising = (f[..., :-1] < 0) & (f[..., 1:] >= 0) & search[..., :-1] & search[..., 1:]
        dist = np.where(rising, arel[..., :-1], np.float32(np.inf))
        j = np.argmin(dist, axis=2)  # the crossing nearest to the centre
        jj = j[..., None]
        found = np.isfinite(np.take_along_axis(dist, jj, axis=2)[..., 0])
        f0 = np.take_along_axis(f, jj, axis=2)[..., 0].astype(np.float64)
        f1 = np.take_along_axis(f, jj + 1, axis=2)[..., 0].astype(np.float64)
        rise = np.where(found, f1 - f0, 1.0)
        dc = d[j] + step * (-f0 / rise)
        usable &= found
        moved = np.abs(dc - c)
        c = np.where(usable, dc, 0.0)
        if not np.any(usable & (moved > 0.05)):
            break
    usable &= np.abs(contrast) >= cfg.edge_min_contrast
    points = pe + c[..., None] * normal[:, None, :]
    # Blur: the steepest slope near the crossing against the contrast, as for a Gaussian step.
    slopes = np.diff(f, axis=2) / step
    k = int(np.ceil(1.0 / step))
    near = np.abs(np.arange(slopes.shape[2]) - j[..., None]) <= k
    gmax = np.max(np.where(near, slopes, -np.inf), axis=2)
    sigma = np.abs(contrast) / (np.sqrt(2.0 * np.pi) * np.maximum(gmax, 1e-9))
    return points, usable, contrast, sigma


def _gamma_lut(gamma: float) -> np.ndarray | None:
    if gamma == 1.0:
        return None
    return 255.0 * (np.arange(256, dtype=np.float64) / 255.0) ** float(gamma)


def refine_corners_edges(
    grey: np.ndarray,
    corners_px: np.ndarray,
    n_cells: int,
    config: DetectConfig,
    lut: np.ndarray | None = None,
    start_px: np.ndarray | None = None,
    intrinsics: PinholeIntrinsics | None = None,
) -> EdgeRefinement | None:
    """Refine one tag's (4, 2) corners by fitting the four edges of its outer black square.

    grey: (H, W) uint8. n_cells: bit cells across the black square (marker size + 2). lut:
    optional 256-entry intensity table (linearisation). start_px: corners to start the rounds
    from (e.g. the previous frame's result) instead of `corners_px`. intrinsics: with lens
    distortion the edge points are undistorted before the line fit and the intersections
    distorted back (edges are straight only in the ideal pinhole image). Returns None when the
    tag is too small; corners that cannot be refined keep their input value (`refined` False).
    """
    c0 = np.asarray(corners_px, dtype=np.float64).reshape(4, 2)
    distorted = intrinsics is not None and not intrinsics.is_rectified
    c0_fit = undistort_corners_px(c0, intrinsics) if distorted else c0
    if not (np.all(np.isfinite(c0)) and np.all(np.isfinite(c0_fit))):
        return None
    cell_px = np.sqrt(_quad_area(c0)) / n_cells
    if cell_px < config.edge_min_cell_px:
        return None
    max_shift = max(config.edge_max_shift_px, 0.25 * cell_px)
    current = c0.copy() if start_px is None else np.asarray(start_px, dtype=np.float64).copy()
    result = None
    blur = float("nan")  # blur sigma measured by the previous round
    for _ in range(config.edge_iterations):
        cur_fit = undistort_corners_px(current, intrinsics) if distorted else current
        if not np.all(np.isfinite(cur_fit)):
            break
        h = _homography_square_to(cur_fit, float(n_cells))
        lines: list = [None] * 4
        resid = np.full(4, np.nan)
        contrasts, sigmas, pts_used = [], [], []
        points, usable, con_e, sig_e = _edge_points(
            grey, lut, current, h, n_cells, config, blur, intrinsics
        )
        points_fit = undistort_corners_px(points, intrinsics) if distorted else points
        usable &= np.all(np.isfinite(points_fit), axis=-1)
        for e in range(4):
            pts, con, sig = points_fit[e][usable[e]], con_e[e][usable[e]], sig_e[e][usable[e]]
            fit = _fit_line_tls(pts, config.edge_outlier_sigma)
            if fit is None or fit[2].sum() < max(6, 0.3 * usable.shape[1]):
                pts_used.append(np.zeros((0, 2)))
                continue
            nrm, dd, keep = fit
            lines[e] = (nrm, dd)
            resid[e] = float(np.sqrt(np.mean(((pts[keep] @ nrm) - dd) ** 2)))
            contrasts.append(con[keep])
            sigmas.append(sig[keep])
            pts_used.append(points[e][usable[e]][keep])
        new = c0.copy()
        done = np.zeros(4, dtype=bool)
        for k in range(4):
            la, lb = lines[(k - 1) % 4], lines[k]
            if la is None or lb is None:
                continue
            a = np.array([la[0], lb[0]])
            sin_angle = abs(float(np.linalg.det(a)))
            if sin_angle < 0.05:  # near-parallel neighbours: no stable corner
                continue
            p = np.linalg.solve(a, np.array([la[1], lb[1]]))
            # At a sharp corner a small edge offset moves the corner far (1 / sin(angle)).
            if np.linalg.norm(p - c0_fit[k]) <= max_shift / max(sin_angle, 0.2):
                new[k] = distort_pixels(p, intrinsics) if distorted else p
                done[k] = bool(np.all(np.isfinite(new[k])))
                if not done[k]:
                    new[k] = c0[k]
        con_all = np.concatenate(contrasts) if contrasts else np.zeros(0)
        sig_all = np.concatenate(sigmas) if sigmas else np.zeros(0)
        result = EdgeRefinement(
            corners_px=new,
            refined=bool(done.all()),
            corner_refined=done.copy(),
            edge_residual_px=resid,
            edge_sigma_px=float(np.median(sig_all)) if len(sig_all) else float("nan"),
            contrast=float(np.median(np.abs(con_all))) if len(con_all) else float("nan"),
            polarity=float(np.sign(np.median(con_all))) if len(con_all) else float("nan"),
            edge_points_px=pts_used,
        )
        blur = result.edge_sigma_px
        moved = float(np.max(np.linalg.norm(new - current, axis=1)))
        current = new
        if not done.any() or moved < config.edge_converged_px:
            break
    return result
