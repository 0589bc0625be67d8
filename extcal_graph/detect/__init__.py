"""Tag detection (`tags`), edge-line corner refinement (`edges`) and ChArUco chessboard corners
(`charuco`); the settings in `config`. The public names are re-exported here."""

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
    "detect_charuco_corners",
    "detect_tags",
    "dictionary_names",
    "gamma_lut",
    "quad_area",
    "refine_corners_edges",
    "to_grey",
]
