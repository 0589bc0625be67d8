"""Tag detection (`tags`), edge-line corner refinement (`edges`), ChArUco chessboard corners
(`charuco`), the camera's tone curve (`tone`), per-corner noise levels (`noise`); the settings
in `config`. The public names are re-exported here."""

from extcal_graph.detect.charuco import ChessboardCorners, detect_charuco_corners
from extcal_graph.detect.config import (
    EDGE_FALLBACKS,
    INVERTED_CHOICES,
    REFINEMENTS,
    DetectConfig,
    cells_across,
    dictionary_names,
)
from extcal_graph.detect.edges import EdgeRefinement, gamma_lut, quad_area, refine_corners_edges
from extcal_graph.detect.noise import corner_sigma_px, detection_sigmas_px, view_cos_from_quad
from extcal_graph.detect.tags import (
    APRILTAG_OFFSET_PX,
    CORNER_APRILTAG,
    CORNER_EDGES,
    CORNER_OPENCV,
    TagDetections,
    TagTracker,
    apriltag_corners,
    detect_tags,
    to_grey,
)
from extcal_graph.detect.tone import gamma_from_levels, tag_levels

__all__ = [
    "APRILTAG_OFFSET_PX",
    "CORNER_APRILTAG",
    "CORNER_EDGES",
    "CORNER_OPENCV",
    "EDGE_FALLBACKS",
    "INVERTED_CHOICES",
    "REFINEMENTS",
    "ChessboardCorners",
    "DetectConfig",
    "EdgeRefinement",
    "TagDetections",
    "TagTracker",
    "apriltag_corners",
    "cells_across",
    "corner_sigma_px",
    "detection_sigmas_px",
    "gamma_from_levels",
    "tag_levels",
    "view_cos_from_quad",
    "detect_charuco_corners",
    "detect_tags",
    "dictionary_names",
    "gamma_lut",
    "quad_area",
    "refine_corners_edges",
    "to_grey",
]
