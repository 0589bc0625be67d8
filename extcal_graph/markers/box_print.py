"""Marker map and printable true-scale faces of a tagged box (logic of `extcal-graph-map box`).

Each PDF page is one face, page size = face size, so a page trimmed to its edge fits the face.
The tag is drawn as exact vector squares (one filled path, no raster): its black square is exactly
the tag size. The page's top edge is the face's "up" direction of `BOX_FACE_FRAMES`, so the tag
corners TL, TR, BR, BL on paper are those of the marker map when glued upright.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np
from matplotlib.backends.backend_pdf import PdfPages
from matplotlib.figure import Figure
from matplotlib.patches import PathPatch, Rectangle
from matplotlib.path import Path as MplPath

from extcal_graph.atomic import atomic_path
from extcal_graph.errors import ConfigError
from extcal_graph.markers.dictionary import aruco_dictionary, cells_across
from extcal_graph.markers.map import BOX_FACE_FRAMES, DEFAULT_BOX_IDS, MarkerMap, box_marker_map
from extcal_graph.markers.parquet import save_marker_map

logger = logging.getLogger(__name__)

DEFAULT_DICTIONARY = "DICT_APRILTAG_36h11"
MM_PER_INCH = 25.4
SCALE_BAR_MM = 100.0


def parse_face_ids(text: str) -> dict[str, int]:
    """Parse 'bottom=21,back=22,...' into {face: id}; the faces listed are the tagged ones."""
    ids: dict[str, int] = {}
    fix = (
        f"write --ids as face=id pairs separated by commas, faces from {', '.join(BOX_FACE_FRAMES)}"
        ", e.g. --ids bottom=21,back=22,top=23,front=24,left=25,right=26"
    )
    for item in (t.strip() for t in text.split(",")):
        if not item:
            continue
        face, sep, value = (s.strip() for s in item.partition("="))
        if not sep or not value.lstrip("-").isdigit():
            raise ConfigError(None, f"--ids: cannot read '{item}' as face=id", fix)
        if face not in BOX_FACE_FRAMES:
            raise ConfigError(None, f"--ids: unknown face '{face}'", fix)
        if face in ids:
            raise ConfigError(None, f"--ids: face '{face}' is given twice", fix)
        ids[face] = int(value)
    if not ids:
        raise ConfigError(None, "--ids lists no face", fix)
    return ids


def check_box_arguments(
    box_size_mm: float, tag_size_mm: float, dictionary_name: str, ids: dict[str, int]
) -> None:
    """Raise ConfigError for sizes, ids or a dictionary that cannot make a valid box."""
    if (
        not (np.isfinite(box_size_mm) and np.isfinite(tag_size_mm))
        or min(box_size_mm, tag_size_mm) <= 0
    ):
        raise ConfigError(
            None,
            f"box size {box_size_mm} mm and tag size {tag_size_mm} mm must be positive",
            "give both sizes in millimetres, e.g. --box-size-mm 600 --tag-size-mm 450",
        )
    if tag_size_mm >= box_size_mm:
        raise ConfigError(
            None,
            f"the tag ({tag_size_mm:g} mm) does not fit on a {box_size_mm:g} mm face",
            "the tag size (its black square) must be smaller than the box side",
        )
    if box_size_mm > 5000:
        raise ConfigError(
            None,
            f"box size {box_size_mm:g} mm (over 5 m): sizes are in millimetres",
            "give --box-size-mm and --tag-size-mm in millimetres, e.g. 600 and 450",
        )
    dictionary = aruco_dictionary(dictionary_name)
    n_codes = dictionary.bytesList.shape[0]
    out_of_range = {f: i for f, i in ids.items() if not 0 <= i < n_codes}
    if out_of_range:
        raise ConfigError(
            None,
            f"ids {out_of_range} are outside {dictionary_name} (ids 0..{n_codes - 1})",
            "choose ids the dictionary has",
        )
    seen: dict[int, str] = {}
    for face, marker_id in ids.items():
        if marker_id in seen:
            raise ConfigError(
                None,
                f"id {marker_id} is on both the '{seen[marker_id]}' and '{face}' faces",
                "every face needs its own tag id",
            )
        seen[marker_id] = face


def tag_cells(dictionary_name: str, marker_id: int) -> np.ndarray:
    """(k, k) bool, True = black, one entry per tag cell including the 1-cell black border."""
    dictionary = aruco_dictionary(dictionary_name)
    k = dictionary.markerSize + 2
    image = cv2.aruco.generateImageMarker(dictionary, int(marker_id), k, borderBits=1)
    return image < 128


def _neighbour_face(up: Sequence[float]) -> str:
    return next(n for n, (normal, _) in BOX_FACE_FRAMES.items() if np.allclose(normal, up))


def _tag_path(cells: np.ndarray, x0_mm: float, y0_mm: float, tag_size_mm: float) -> MplPath:
    """One compound path of the black cells (row runs), page millimetres, y up."""
    k = cells.shape[0]
    cell = tag_size_mm / k
    vertices, codes = [], []
    for r in range(k):
        row = np.concatenate([[False], cells[r], [False]])
        edges = np.flatnonzero(np.diff(row.astype(np.int8)))
        y_top = y0_mm + tag_size_mm - r * cell
        y_bottom = y0_mm + tag_size_mm - (r + 1) * cell
        for c0, c1 in zip(edges[::2], edges[1::2], strict=True):
            xa, xb = x0_mm + c0 * cell, x0_mm + c1 * cell
            # Counter-clockwise, like every other run: the nonzero fill is their union, no seams.
            vertices += [(xa, y_bottom), (xb, y_bottom), (xb, y_top), (xa, y_top), (xa, y_bottom)]
            codes += [MplPath.MOVETO] + [MplPath.LINETO] * 3 + [MplPath.CLOSEPOLY]
    return MplPath(np.array(vertices), codes)


def face_figure(
    face: str,
    marker_id: int,
    box_size_mm: float = 600.0,
    tag_size_mm: float = 450.0,
    dictionary_name: str = DEFAULT_DICTIONARY,
) -> Figure:
    """A true-scale figure of one box face (figure size = face size, axes in millimetres)."""
    side = float(box_size_mm)
    fig = Figure(figsize=(side / MM_PER_INCH, side / MM_PER_INCH))
    ax = fig.add_axes((0.0, 0.0, 1.0, 1.0))
    ax.set_xlim(0.0, side)
    ax.set_ylim(0.0, side)
    ax.set_axis_off()
    margin = (side - tag_size_mm) / 2.0
    cells = tag_cells(dictionary_name, marker_id)
    ax.add_patch(
        PathPatch(
            _tag_path(cells, margin, margin, tag_size_mm),
            facecolor="black",
            edgecolor="none",
            linewidth=0.0,
        )
    )
    if margin < 4.0:
        logger.warning("face '%s': %.1f mm margin, no room for labels", face, margin)
        return fig
    up_face = _neighbour_face(BOX_FACE_FRAMES[face][1])
    bar_mm = SCALE_BAR_MM if side >= 1.3 * SCALE_BAR_MM else 10.0
    font_pt = float(np.clip(margin / 4.0 * 72.0 / MM_PER_INCH, 2.0, 7.0))
    ax.add_patch(
        Rectangle((margin, margin * 0.55), bar_mm, min(1.0, margin * 0.05), color="black", lw=0)
    )
    ax.text(
        margin + bar_mm + 2.0,
        margin * 0.55,
        f"{bar_mm:g} mm: check this bar after printing at 100 % (actual size)",
        fontsize=font_pt,
        va="bottom",
    )
    ax.text(
        side / 2.0,
        margin * 0.3,
        f"face '{face}'  id {marker_id}  {dictionary_name}  tag {tag_size_mm:g} mm (black square)"
        f"  box {box_size_mm:g} mm  page = face, trim at the page edge",
        fontsize=font_pt,
        ha="center",
        va="center",
    )
    ax.text(
        side / 2.0,
        side - margin * 0.5,
        f"this edge up: towards the '{up_face}' face",
        fontsize=font_pt,
        ha="center",
        va="center",
    )
    return fig


def write_box_pdf(
    path: str | Path,
    box_size_mm: float = 600.0,
    tag_size_mm: float = 450.0,
    dictionary_name: str = DEFAULT_DICTIONARY,
    ids: dict[str, int] | None = None,
) -> None:
    """One true-scale page per tagged face, written atomically."""
    ids = dict(DEFAULT_BOX_IDS if ids is None else ids)
    path = Path(path)
    with atomic_path(path) as tmp:
        metadata = {"Title": f"{box_size_mm:g} mm tag box faces", "Creator": "extcal-graph"}
        with PdfPages(tmp, metadata=metadata) as pdf:
            for face, marker_id in ids.items():
                pdf.savefig(face_figure(face, marker_id, box_size_mm, tag_size_mm, dictionary_name))


def make_box_files(
    out: str | Path,
    pdf: str | Path | None = None,
    box_size_mm: float = 600.0,
    tag_size_mm: float = 450.0,
    dictionary_name: str = DEFAULT_DICTIONARY,
    ids: dict[str, int] | None = None,
) -> MarkerMap:
    """Write the box's marker map to `out` (and its faces to `pdf` if given); returns the map."""
    ids = dict(DEFAULT_BOX_IDS if ids is None else ids)
    check_box_arguments(box_size_mm, tag_size_mm, dictionary_name, ids)
    marker_map = box_marker_map(box_size_mm / 1000.0, tag_size_mm / 1000.0, ids)
    marker_map.dictionary = dictionary_name
    cell_mm = tag_size_mm / cells_across(dictionary_name)
    if (box_size_mm - tag_size_mm) / 2.0 < cell_mm:
        logger.warning(
            "the white margin around each tag (%.1f mm) is narrower than one tag cell (%.1f mm): "
            "detection needs a light surround of at least one cell",
            (box_size_mm - tag_size_mm) / 2.0,
            cell_mm,
        )
    save_marker_map(marker_map, out)
    marker_map.source = Path(out)
    if pdf is not None:
        write_box_pdf(pdf, box_size_mm, tag_size_mm, dictionary_name, ids)
    return marker_map
