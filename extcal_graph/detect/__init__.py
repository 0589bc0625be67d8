"""Tag detection (`tags`), edge-line corner refinement (`edges`) and ChArUco chessboard corners
(`charuco`); the settings in `config`. The public names are re-exported here."""

from extcal_graph.detect.charuco import ChessboardCorners, detect_charuco_corners
from extcal_graph.detect.config import (
    INVERTED_CHOICES,
    REFINEMENTS,
    DetectConfig,
    cells_across,
    dictionary_names,
)
from extcal_graph.detect.edges import EdgeRefinement, gamma_lut, quad_area, refine_corners_edges
from extcal_graph.detect.tags import TagDetections, TagTracker, detect_tags, to_grey

__all__ = [
    "INVERTED_CHOICES",
    "REFINEMENTS",
    "ChessboardCorners",
    "DetectConfig",
    "EdgeRefinement",
    "TagDetections",
    "TagTracker",
    "cells_across",
    "detect_charuco_corners",
    "detect_tags",
    "dictionary_names",
    "gamma_lut",
    "quad_area",
    "refine_corners_edges",
    "to_grey",
]
