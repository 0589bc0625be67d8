"""OpenCV's predefined tag dictionaries, by name."""

from __future__ import annotations

import functools
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

from extcal_graph.errors import ConfigError, InputError


def dictionary_names() -> list[str]:
    """All predefined OpenCV dictionary names, e.g. DICT_APRILTAG_36h11, DICT_4X4_1000."""
    return sorted(n for n in dir(cv2.aruco) if n.startswith("DICT_"))


@functools.lru_cache(maxsize=16)
def cells_across(dictionary: str) -> int:
    """Bit cells across the outer black square (data cells + the one-cell black border)."""
    d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dictionary))
    return int(d.markerSize) + 2


@functools.lru_cache(maxsize=16)
def dictionary_size(name: str) -> int | None:
    """Number of ids of the predefined dictionary `name` (ids are 0..size-1); None if unknown."""
    value = getattr(cv2.aruco, name, None) if name.startswith("DICT_") else None
    if not isinstance(value, int):
        return None
    return int(cv2.aruco.getPredefinedDictionary(value).bytesList.shape[0])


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


def check_ids_in_dictionary(
    faces: Sequence, dictionary: str, path: Path | None, which: str
) -> None:
    """Every tag id of `faces` (MarkerFace-like: .name, .ids) exists in `dictionary` (ids
    0..size-1), else an InputError naming the map `path`; `which` says where the name came
    from. An unknown dictionary name is not checked here (config_checks refuses it)."""
    size = dictionary_size(dictionary)
    if size is None:
        return
    bad = [(f, int(i)) for f in faces for i in np.asarray(f.ids) if int(i) >= size]
    if bad:
        f, i = bad[0]
        more = f" (and {len(bad) - 1} more)" if len(bad) > 1 else ""
        raise InputError(
            path,
            f"tag id {i} on face '{f.name}'{more} does not exist in {dictionary} ({which}; "
            f"its ids are 0..{size - 1})",
            "fix the ids in the map, or set the dictionary the tags were printed from "
            "(detect.dictionary=DICT_...)",
        )
