"""Detector settings and the OpenCV dictionaries they name."""

from __future__ import annotations

from dataclasses import dataclass

import cv2

from extcal_graph.errors import ConfigError
from extcal_graph.markers.dictionary import cells_across, dictionary_names

__all__ = ["INVERTED_CHOICES", "REFINEMENTS", "DetectConfig", "cells_across", "dictionary_names"]

REFINEMENTS = ("edges", "subpix", "none", "contour", "apriltag")
EDGE_FALLBACKS = ("apriltag", "subpix")
INVERTED_CHOICES = ("auto", "true", "false")


@dataclass(frozen=True)
class DetectConfig:
    """Detector settings (frozen, hashable; the OpenCV detector is built once per dictionary and
    method and reused for every frame).

    dictionary: any OpenCV predefined dictionary name (see `dictionary_names()`).
    refinement: "edges" (ours, initialised with SUBPIX, see `edge_fallback`) or one of OpenCV's
        methods "subpix", "none", "contour", "apriltag" (raw OpenCV output; note "apriltag"
        reports corners ~0.5 px off the OpenCV pixel-centre convention).
    inverted: "false" black-on-white tags only, "true" white-on-black only, "auto" both.
    edge_*: parameters of the edge refinement (units in the names; "cells" are tag bit cells).
    """

    dictionary: str = "DICT_APRILTAG_36h11"
    refinement: str = "edges"
    inverted: str = "auto"
    # Tags whose cells are smaller than this are not edge-fitted (too few pixels per edge).
    edge_min_cell_px: float = 4.0
    # Corners the edge fit cannot refine: "apriltag" = OpenCV's APRILTAG refinement in a crop
    # around the tag, corrected by its half-pixel offset (APRILTAG_OFFSET_PX), or the SUBPIX
    # corner if that finds nothing; "subpix" = keep OpenCV's SUBPIX corner.
    edge_fallback: str = "apriltag"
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
    # gamma-encoded image; 1.0 = the image is linear in light), or "auto": estimated per camera
    # (TagTracker) or per image (detect_tags) from the tags' border widths (tone.py).
    edge_gamma: float | str = "auto"
    # Measure each tag's edge bias from its one-cell border (edges.border_bias_px: tone curve,
    # sharpening and ink spread shift every edge of that kind alike) and remove it.
    edge_border_correction: bool = False
    # The camera's edge offset (px, > 0: the mid-level edges lie outside the true ones), removed
    # from every refined corner: "auto" = measured from the tags' one-cell borders
    # (edges.border_bias_px, median over tags: per camera by TagTracker, fixed after
    # OFFSET_TAGS tags; per image by detect_tags), a number = that offset, 0 = none.
    edge_offset_px: float | str = "auto"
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
        g = self.edge_gamma
        if isinstance(g, str) and g.strip().lower() == "auto":
            object.__setattr__(self, "edge_gamma", "auto")
        else:
            try:
                gf = float(g)
            except (TypeError, ValueError):
                gf = float("nan")
            if not 0.2 <= gf <= 5.0:
                raise ConfigError(
                    None,
                    f"detect.edge_gamma={g!r} is not a number in 0.2..5 or auto",
                    "use auto (estimated per camera), 1.0 (linear images) or e.g. 2.2",
                )
            object.__setattr__(self, "edge_gamma", gf)
        o = self.edge_offset_px
        if isinstance(o, str) and o.strip().lower() == "auto":
            object.__setattr__(self, "edge_offset_px", "auto")
        else:
            try:
                of = float(o)
            except (TypeError, ValueError):
                of = float("nan")
            if not -2.0 <= of <= 2.0:
                raise ConfigError(
                    None,
                    f"detect.edge_offset_px={o!r} is not a number in -2..2 or auto",
                    "use auto (measured per camera from the tags' borders) or 0 (none)",
                )
            object.__setattr__(self, "edge_offset_px", of)
        if self.edge_fallback not in EDGE_FALLBACKS:
            raise ConfigError(
                None,
                f"detect.edge_fallback={self.edge_fallback!r} is unknown",
                f"use one of {', '.join(EDGE_FALLBACKS)}",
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
