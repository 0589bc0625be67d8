"""Marker maps: the map itself (`map`), its parquet I/O and validation (`parquet`), OpenCV
boards (`boards`), tag dictionaries (`dictionary`) and the printable box (`box_print`, imported
on its own: it needs matplotlib). The public names of the first four are re-exported here."""

from extcal_graph.markers.boards import (
    board_image,
    board_marker_map,
    charuco_board_from_spec,
    charuco_spec,
    opencv_board,
)
from extcal_graph.markers.dictionary import (
    aruco_dictionary,
    cells_across,
    check_ids_in_dictionary,
    dictionary_names,
    dictionary_size,
)
from extcal_graph.markers.map import (
    BOX_FACE_FRAMES,
    DEFAULT_BOX_IDS,
    CharucoSpec,
    MarkerFace,
    MarkerMap,
    box_marker_map,
    tag_corners_on_face,
    tag_normal,
    tag_planes,
    tag_viewing_cos,
)
from extcal_graph.markers.parquet import (
    FORMAT_METADATA_KEY,
    NO_FACE_METADATA_WARNING,
    load_marker_map,
    marker_map_summary,
    save_marker_map,
    validate_marker_map,
)

__all__ = [
    "BOX_FACE_FRAMES",
    "DEFAULT_BOX_IDS",
    "FORMAT_METADATA_KEY",
    "NO_FACE_METADATA_WARNING",
    "CharucoSpec",
    "MarkerFace",
    "MarkerMap",
    "aruco_dictionary",
    "board_image",
    "board_marker_map",
    "box_marker_map",
    "cells_across",
    "check_ids_in_dictionary",
    "charuco_board_from_spec",
    "charuco_spec",
    "dictionary_names",
    "dictionary_size",
    "load_marker_map",
    "marker_map_summary",
    "opencv_board",
    "save_marker_map",
    "tag_corners_on_face",
    "tag_normal",
    "tag_planes",
    "tag_viewing_cos",
    "validate_marker_map",
]
