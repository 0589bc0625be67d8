"""OpenCV's predefined tag dictionaries, by name."""

from __future__ import annotations

import functools

import cv2

from extcal_graph.errors import ConfigError


def dictionary_names() -> list[str]:
    """All predefined OpenCV dictionary names, e.g. DICT_APRILTAG_36h11, DICT_4X4_1000."""
    return sorted(n for n in dir(cv2.aruco) if n.startswith("DICT_"))


@functools.lru_cache(maxsize=16)
def cells_across(dictionary: str) -> int:
    """Bit cells across the outer black square (data cells + the one-cell black border)."""
    d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dictionary))
    return int(d.markerSize) + 2


def aruco_dictionary(name: str) -> cv2.aruco.Dictionary:
    """The OpenCV predefined dictionary called `name` (e.g. DICT_APRILTAG_36h11)."""
    value = getattr(cv2.aruco, name, None) if name.startswith("DICT_") else None
    if not isinstance(value, int):
        raise ConfigError(
            None,
            f"unknown tag dictionary '{name}'",
            f"use one of OpenCV's predefined dictionaries: {', '.join(dictionary_names())}",
        )
    return cv2.aruco.getPredefinedDictionary(value)
