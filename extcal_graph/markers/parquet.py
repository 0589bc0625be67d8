"""Loading, validating and saving marker maps (parquet).

Parquet layout (one row per face): `name` (string), `ids` (list<int>, N), `corners`
(N x 4 x 3 float, metres). `load_marker_map` / `save_marker_map` read and write it; every problem
in a user's file becomes an `InputError` naming the file, the problem and the fix.
docs/marker-map.md lists the accepted encodings and every validation rule.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from extcal_graph.atomic import atomic_path
from extcal_graph.errors import InputError
from extcal_graph.geometry import transform_points
from extcal_graph.markers.dictionary import check_ids_in_dictionary, dictionary_size
from extcal_graph.markers.map import CharucoSpec, MarkerFace, MarkerMap, tag_normal

logger = logging.getLogger(__name__)

SQUARE_TOLERANCE_M = 1e-3  # a tag's corners must form a planar square within this
COPLANAR_TOLERANCE_M = 1e-3  # tags of one face further than this off a common plane: warning
COPLANAR_TILT_DEG = 2.0  # a tag tilted more than this to its face's plane: warning
MM_TAG_SIDE_M = 5.0  # a tag side above this (in "metres") means the map is in millimetres
MM_COORD_M = 50.0  # so does any |coordinate| above this
MIN_TAG_SIDE_M = 1e-3  # below this a tag is degenerate
INWARD_TOLERANCE_M = 0.01  # a tag centre this far on the inner side of its own plane: warning

FORMAT_METADATA_KEY = b"extcal_graph.marker_map"
CONTENT_HASH_KEY = "content_sha256"  # in our metadata entry: written by save_marker_map
DAMAGED_FIX = "the file is damaged: export or copy the marker map again from its source"
DOC = "docs/marker-map.md"
LAYOUT_FIX = (
    "a marker map has one row per face: `name` (string), `ids` (list<int>, N) and `corners` "
    f"(list<list<list<double>>>, N x 4 x 3, metres, object frame); see {DOC}"
)
NO_FACE_METADATA_WARNING = (
    "the map has no face metadata (no `name` column): tags load and detection works, but "
    "ground alignment is unavailable. To enable it, write one row per face with `name` "
    f"(e.g. 'bottom') and `ids` (the tag ids on that face), see {DOC}"
)


@dataclass
class _Face:
    """A face as read from the file, before validation."""

    name: str
    ids: np.ndarray  # (N,) int64
    corners_m: np.ndarray  # (N, 4, 3) float64
    row: int | None  # first table row it came from


def load_marker_map(path: str | Path) -> MarkerMap:
    """Read and validate a marker map parquet; any problem is an InputError (file, problem, fix).

    Non-fatal findings (no face metadata, faces that are not planar, tags that seem to face
    inward) are logged and kept in `MarkerMap.warnings`.
    """
    path = Path(path)
    table = _read_parquet(path)
    info = _format_info(table.schema.metadata, path)
    faces, has_face_metadata, warnings = _faces_from_table(table, path)
    dictionary = _check_dictionary(info, faces, path)
    warnings += _check_geometry(faces, path, has_face_metadata)
    charuco = _charuco_from_info(info, path)
    _check_charuco(charuco, faces, path)
    _check_content_hash(info, faces, has_face_metadata, path)  # last: the specific errors first
    for w in warnings:
        logger.warning("%s: %s", path, w)
    return MarkerMap(
        faces=[MarkerFace(name=f.name, ids=f.ids, corners_m=f.corners_m) for f in faces],
        has_face_metadata=has_face_metadata,
        source=path,
        warnings=warnings,
        dictionary=dictionary,
        charuco=charuco,
        tag_sigma_mm=_sigma_from_info(info, "tag_sigma_mm", path),
        tag_sigma_deg=_sigma_from_info(info, "tag_sigma_deg", path),
    )


def _sigma_from_info(info: dict, key: str, path: Path) -> float | None:
    """A stated tag placement sigma of the metadata entry (None when absent)."""
    v = info.get(key)
    if v is None:
        return None
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or v < 0:
        raise InputError(
            path,
            f"metadata `{key}` is {v!r}, not a sigma",
            f"set {key} to a number >= 0 in the `{FORMAT_METADATA_KEY}` entry, or leave it out "
            "for the default of the map's kind (docs/marker-map.md)",
        )
    return float(v)


def save_marker_map(marker_map: MarkerMap, path: str | Path) -> None:
    """Write `marker_map` in the canonical layout (atomically: temp file + os.replace).

    A map without face metadata is written without the `name` column, so it loads back with
    `has_face_metadata=False`. Raises ValueError for a map the loader would reject.
    """
    path = Path(path)
    faces = []
    for k, f in enumerate(marker_map.faces):
        ids = np.asarray(f.ids)
        corners = np.asarray(f.corners_m, dtype=float)
        if ids.ndim != 1 or corners.shape != (len(ids), 4, 3):
            raise ValueError(
                f"refusing to write {path}: face {k} ('{f.name}') has ids of shape {ids.shape} "
                f"and corners of shape {corners.shape}; expected (N,) and (N, 4, 3)"
            )
        if not np.issubdtype(ids.dtype, np.integer):
            raise ValueError(f"refusing to write {path}: face '{f.name}' has non-integer ids")
        faces.append(_Face(str(f.name), ids.astype(np.int64), corners, k))
    try:
        _check_faces(faces, path, marker_map.has_face_metadata)
        _check_geometry(faces, path, marker_map.has_face_metadata)
        _check_charuco(marker_map.charuco, faces, path)
    except InputError as e:
        raise ValueError(f"refusing to write {path}: {e.problem}") from None

    columns: dict[str, pa.Array] = {}
    if marker_map.has_face_metadata:
        columns["name"] = pa.array([f.name for f in faces], pa.string())
    columns["ids"] = pa.array([f.ids.tolist() for f in faces], pa.list_(pa.int32()))
    columns["corners"] = pa.array(
        [f.corners_m.tolist() for f in faces], pa.list_(pa.list_(pa.list_(pa.float64())))
    )
    info = {
        "format": "extcal-graph marker map",
        "version": 1,
        "units": "m",
        "frame": "object",
        "corner_order": "TL,TR,BR,BL, face seen from outside",
    }
    if marker_map.dictionary:
        info["dictionary"] = marker_map.dictionary
    if marker_map.charuco:
        info["charuco_boards"] = [b.to_json() for b in marker_map.charuco]
    for key in ("tag_sigma_mm", "tag_sigma_deg"):
        if getattr(marker_map, key) is not None:
            info[key] = float(getattr(marker_map, key))
    info[CONTENT_HASH_KEY] = _content_hash(info, faces, marker_map.has_face_metadata)
    table = pa.table(columns, metadata={FORMAT_METADATA_KEY: json.dumps(info).encode()})
    with atomic_path(path) as tmp:
        pq.write_table(table, tmp, write_page_checksum=True)  # verified on read


def validate_marker_map(marker_map: MarkerMap) -> list[str]:
    """Run the loader's checks on an in-memory map; returns its warnings, raises InputError."""
    faces = [
        _Face(f.name, np.asarray(f.ids).astype(np.int64), np.asarray(f.corners_m, float), k)
        for k, f in enumerate(marker_map.faces)
    ]
    _check_faces(faces, marker_map.source, marker_map.has_face_metadata)
    warnings = _check_geometry(faces, marker_map.source, marker_map.has_face_metadata)
    _check_charuco(marker_map.charuco, faces, marker_map.source)
    return warnings


def marker_map_summary(marker_map: MarkerMap) -> str:
    """One line for logs: faces, tags, tag sizes, object extent, whether ground alignment works."""
    where = str(marker_map.source) if marker_map.source is not None else "(in memory)"
    if not any(len(f.ids) for f in marker_map.faces):
        return f"marker map {where}: empty"
    tags = np.concatenate([np.asarray(f.corners_m, dtype=float) for f in marker_map.faces])
    corners = tags.reshape(-1, 3)
    sides_mm = list(1000.0 * np.linalg.norm(np.roll(tags, -1, axis=1) - tags, axis=2).mean(axis=1))
    extent = np.ptp(corners, axis=0)
    side_text = (
        f"{min(sides_mm):.1f} mm"
        if max(sides_mm) - min(sides_mm) < 0.05
        else f"{min(sides_mm):.1f}-{max(sides_mm):.1f} mm"
    )
    face_text = " ".join(
        f"{f.name}[{','.join(str(int(i)) for i in np.asarray(f.ids))}]"
        for f in marker_map.faces[:12]
    )
    if len(marker_map.faces) > 12:
        face_text += f" ... (+{len(marker_map.faces) - 12} faces)"
    ground = "available" if marker_map.has_face_metadata else "unavailable (no face metadata)"
    dictionary = f", {marker_map.dictionary}" if marker_map.dictionary else ""
    return (
        f"marker map {where}: {len(marker_map.faces)} faces, {len(sides_mm)} tags{dictionary}, "
        f"tag side {side_text}, extent {extent[0]:.3f} x {extent[1]:.3f} x {extent[2]:.3f} m; "
        f"faces: {face_text}; ground alignment {ground}"
    )


# --- reading ---------------------------------------------------------------------------------


def _read_parquet(path: Path) -> pa.Table:
    if not path.exists():
        raise InputError(
            path,
            "marker map file not found",
            "check the path; a box map can be written with "
            "`extcal-graph-map box --out box.parquet`",
        )
    if path.is_dir():
        raise InputError(path, "is a directory, not a marker map file", "pass the .parquet file")
    try:
        size = path.stat().st_size
        with path.open("rb") as fh:
            head = fh.read(4)
            fh.seek(max(size - 4, 0))
            tail = fh.read(4)
    except OSError as e:
        raise InputError(
            path, f"cannot read the marker map ({e.strerror or e})", "check its permissions"
        ) from None
    if size == 0:
        raise InputError(
            path,
            "the marker map file is empty (0 bytes)",
            "an interrupted write or copy leaves an empty file: write or copy the map again",
        )
    if head != b"PAR1":
        raise InputError(
            path,
            f"not a parquet file (it starts with {head!r}; a parquet file starts with b'PAR1')",
            f"pass the marker map .parquet file; the format is described in {DOC}",
        )
    if size < 12 or tail != b"PAR1":
        raise InputError(
            path,
            f"truncated parquet: the file ({size} bytes) ends without the parquet footer",
            "the file was cut short (interrupted copy, download or write): copy or export it again",
        )
    try:  # pages written with a CRC (save_marker_map does) are verified
        return pq.ParquetFile(path, page_checksum_verification=True).read()
    except (pa.ArrowException, OSError, ValueError, EOFError) as e:
        detail = str(e).replace(f"'{path}': ", "").strip()
        raise InputError(
            path, f"corrupt parquet, it cannot be decoded ({detail})", DAMAGED_FIX
        ) from None


def _is_listlike(t: pa.DataType) -> bool:
    return (
        pa.types.is_list(t)
        or pa.types.is_large_list(t)
        or pa.types.is_fixed_size_list(t)
        or pa.types.is_list_view(t)
        or pa.types.is_large_list_view(t)
    )


def _list_depth(t: pa.DataType) -> tuple[int, pa.DataType]:
    depth = 0
    while _is_listlike(t):
        t = t.value_type
        depth += 1
    return depth, t


def _is_stringlike(t: pa.DataType) -> bool:
    if pa.types.is_dictionary(t):
        t = t.value_type
    return pa.types.is_string(t) or pa.types.is_large_string(t) or pa.types.is_string_view(t)


def _short_type(t: pa.DataType) -> str:
    if pa.types.is_fixed_size_list(t):
        return f"fixed_size_list<{_short_type(t.value_type)}, {t.list_size}>"
    if _is_listlike(t):
        return f"list<{_short_type(t.value_type)}>"
    return str(t)


def _columns_found(table: pa.Table) -> str:
    return ", ".join(f"`{f.name}` ({_short_type(f.type)})" for f in table.schema) or "none"


def _missing_columns_error(path: Path, table: pa.Table, missing: list[str]) -> InputError:
    hints = []
    for want in missing:
        hints += [f"`{n}` -> `{want}`" for n in table.column_names if n.lower() == want.lower()]
    problem = (
        f"missing column{'s' if len(missing) > 1 else ''} {', '.join(f'`{m}`' for m in missing)}; "
        f"the file has {_columns_found(table)}"
    )
    if hints:
        problem += f" (column names are case-sensitive: rename {', '.join(hints)})"
    return InputError(path, problem, LAYOUT_FIX)


def _type_error(path: Path, column: str, t: pa.DataType, expected: str, fix: str) -> InputError:
    return InputError(
        path, f"column `{column}` has type {_short_type(t)}; expected {expected}", fix
    )


def _format_info(metadata: dict[bytes, bytes] | None, path: Path | None = None) -> dict:
    """Our entry of the parquet metadata ({} when the file has none). With `path`, an entry that
    is there but damaged (not JSON, or its key one byte off ours) is an InputError."""
    metadata = metadata or {}
    raw = metadata.get(FORMAT_METADATA_KEY)
    if raw is None:
        near = [k for k in metadata if _one_byte_off(k, FORMAT_METADATA_KEY)]
        if near and path is not None:
            raise InputError(
                path, f"damaged metadata: the key {near[0]!r} is one byte off ours", DAMAGED_FIX
            )
        return {}
    try:
        info = json.loads(raw)
    except (ValueError, TypeError):
        info = None
    if not isinstance(info, dict):
        if path is None:
            return {}
        raise InputError(
            path, f"damaged metadata: {FORMAT_METADATA_KEY.decode()} is not a JSON object",
            DAMAGED_FIX,
        )  # fmt: skip
    return info


def _one_byte_off(a: bytes, b: bytes) -> bool:
    return len(a) == len(b) and sum(x != y for x, y in zip(a, b, strict=True)) == 1


def _content_hash(info: dict, faces: list[_Face], has_meta: bool) -> str:
    """sha256 of everything a load returns: the metadata entry (without this hash), the face
    names (when written), ids and corners as int64 / float64 bytes."""
    h = hashlib.sha256()
    rest = {k: v for k, v in info.items() if k != CONTENT_HASH_KEY}
    h.update(json.dumps(rest, sort_keys=True).encode())
    h.update(b"names" if has_meta else b"no names")
    for f in (f for f in faces if len(f.ids)):  # the loader drops faces without tags
        h.update(f.name.encode() if has_meta else b"")
        h.update(np.asarray(f.ids, "<i8").tobytes())
        h.update(np.asarray(f.corners_m, "<f8").tobytes())
    return h.hexdigest()


def _check_content_hash(info: dict, faces: list[_Face], has_meta: bool, path: Path) -> None:
    """A map saved by save_marker_map must read back to the content it hashed."""
    want = info.get(CONTENT_HASH_KEY)
    if want is None:
        return
    if _content_hash(info, faces, has_meta) != want:
        raise InputError(
            path,
            "the map's content does not match the checksum written with it (a damaged file: "
            "names, ids, corners or metadata changed after it was written)",
            DAMAGED_FIX + "; a map changed on purpose: save it again with save_marker_map, or "
            f"drop `{CONTENT_HASH_KEY}` from its `{FORMAT_METADATA_KEY.decode()}` metadata",
        )


def _check_dictionary(info: dict, faces: list[_Face], path: Path) -> str | None:
    """The recorded dictionary (None if none): a known OpenCV name, every id inside it."""
    name = info.get("dictionary")
    if not name:
        return None
    if dictionary_size(str(name)) is None:
        raise InputError(
            path,
            f"the metadata names the tag dictionary {name!r}, which OpenCV does not know",
            "write a predefined OpenCV dictionary name (e.g. DICT_APRILTAG_36h11)",
        )
    check_ids_in_dictionary(faces, str(name), path, "the dictionary the map records")
    return str(name)


CHARUCO_FIX = (
    "the `charuco_boards` entry of the parquet metadata `extcal_graph.marker_map` lists each "
    "board's face, cols, rows, square_m, marker_m, dictionary, marker_ids (and optionally "
    "legacy_pattern, object_from_board); rewrite the map with `extcal-graph-map board`, see "
    f"{DOC}"
)


def _charuco_from_info(info: dict, path: Path) -> list[CharucoSpec]:
    """The ChArUco boards recorded in the metadata entry `info` ([] when there are none)."""
    boards = info.get("charuco_boards")
    if boards is None:
        return []
    if not isinstance(boards, list):
        raise InputError(path, "metadata `charuco_boards` is not a list", CHARUCO_FIX)
    out = []
    for k, b in enumerate(boards):
        try:
            T = np.asarray(b.get("object_from_board", np.eye(4).tolist()), dtype=float)
            spec = CharucoSpec(
                face=str(b["face"]),
                cols=int(b["cols"]),
                rows=int(b["rows"]),
                square_m=float(b["square_m"]),
                marker_m=float(b["marker_m"]),
                dictionary=str(b["dictionary"]),
                marker_ids=tuple(int(i) for i in b["marker_ids"]),
                legacy_pattern=bool(b.get("legacy_pattern", False)),
                object_from_board=tuple(T.reshape(16).tolist()),
            )
        except (KeyError, TypeError, ValueError, AttributeError) as e:
            raise InputError(
                path, f"metadata `charuco_boards` entry {k} is malformed ({e!r})", CHARUCO_FIX
            ) from None
        out.append(spec)
    return out


def _check_charuco(boards: list[CharucoSpec], faces: list[_Face], path: Path | None) -> None:
    """Each board names a face of the map whose markers sit where OpenCV's board of those
    parameters puts them (within SQUARE_TOLERANCE_M), so its chessboard corners are right."""
    if not boards:
        return
    from extcal_graph.markers.boards import (
        charuco_board_from_spec,  # cv2 only when there are boards
    )

    by_name = {f.name: f for f in faces}
    for k, b in enumerate(boards):
        what = f"ChArUco board {k} (face '{b.face}')"
        face = by_name.get(b.face)
        if face is None:
            raise InputError(
                path, f"{what}: the map has no face '{b.face}'", "name the board's face"
            )
        T = np.asarray(b.object_from_board, dtype=float).reshape(4, 4)
        rigid = np.allclose(T[:3, :3].T @ T[:3, :3], np.eye(3), atol=1e-6) and np.allclose(
            T[3], [0, 0, 0, 1]
        )
        if not (rigid and np.all(np.isfinite(T))):
            raise InputError(path, f"{what}: object_from_board is not a rigid 4x4", CHARUCO_FIX)
        try:
            board = charuco_board_from_spec(b)
        except ValueError as e:
            raise InputError(path, f"{what}: {e}", CHARUCO_FIX) from None
        face_corners = {int(i): c for i, c in zip(face.ids, face.corners_m, strict=True)}
        missing = [i for i in b.marker_ids if i not in face_corners]
        if missing:
            raise InputError(
                path,
                f"{what}: marker id{'s' * (len(missing) > 1)} {', '.join(map(str, missing[:8]))} "
                f"of the board {'are' if len(missing) > 1 else 'is'} not on that face",
                CHARUCO_FIX,
            )
        obj = transform_points(T, np.asarray(board.getObjPoints()).reshape(-1, 4, 3))
        dev = [
            (float(np.abs(face_corners[i] - o).max()), i)
            for i, o in zip(b.marker_ids, obj, strict=True)
        ]
        worst, worst_id = max(dev)
        if worst > SQUARE_TOLERANCE_M:
            raise InputError(
                path,
                f"{what}: marker id {worst_id} is {1000 * worst:.2f} mm from where a "
                f"{b.cols} x {b.rows} board of {1000 * b.square_m:g} mm squares and "
                f"{1000 * b.marker_m:g} mm markers (legacy_pattern={b.legacy_pattern}) puts it",
                "the board parameters must describe the face's markers: " + CHARUCO_FIX,
            )


def _faces_from_table(table: pa.Table, path: Path) -> tuple[list[_Face], bool, list[str]]:
    """Faces (unchecked geometry), whether the file had face metadata, and warnings."""
    names = table.column_names
    if "corners" not in names or ("ids" not in names and "id" not in names):
        missing = [] if "ids" in names or "id" in names else ["ids"]
        missing += [] if "corners" in names else ["corners"]
        raise _missing_columns_error(path, table, missing)
    if table.num_rows == 0:
        raise InputError(
            path,
            "the marker map is empty (0 rows, no tags)",
            "write at least one face with its tags; "
            "`extcal-graph-map box` writes the map of a tagged box",
        )
    warnings: list[str] = []
    if "ids" in names and pa.types.is_integer(table.schema.field("ids").type):
        faces, has_meta = _faces_from_tag_rows(table, path, "ids")  # scalar ids: 1 tag a row
    elif "ids" in names:
        faces, has_meta = _faces_from_face_rows(table, path)
    else:
        faces, has_meta = _faces_from_tag_rows(table, path, "id")
    if not has_meta:
        warnings.append(NO_FACE_METADATA_WARNING)
    empty = [f for f in faces if len(f.ids) == 0]
    if empty:
        warnings.append(
            "ignored face(s) without tags: " + ", ".join(f"'{f.name}' (row {f.row})" for f in empty)
        )
        faces = [f for f in faces if len(f.ids) > 0]
    if not faces:
        raise InputError(
            path,
            "the marker map is empty: no row lists any tag",
            "list the tag ids of each face in `ids` and their corners in `corners`",
        )
    _check_faces(faces, path, has_meta)
    return faces, has_meta, warnings


def _text_values(path: Path, table: pa.Table, column: str) -> list[str | None]:
    """A string column's values; bytes that are not valid UTF-8 are an InputError naming the
    row (pyarrow does not check them on read)."""
    col = table.column(column)
    if pa.types.is_dictionary(col.type):
        col = col.cast(col.type.value_type)
    try:
        raw = col.cast(pa.large_binary()).to_pylist()
    except (pa.ArrowInvalid, pa.ArrowNotImplementedError):
        raw = [None if v is None else str(v).encode() for v in col.to_pylist()]
    out: list[str | None] = []
    for row, value in enumerate(raw):
        if value is None:
            out.append(None)
            continue
        try:
            out.append(value.decode("utf-8"))
        except UnicodeDecodeError as e:
            raise InputError(
                path,
                f"row {row}: the `{column}` value {value!r} is not valid UTF-8 text "
                f"(byte {e.start})",
                f"rewrite the {column} as plain text (e.g. 'top'); if the file was not edited, "
                "it is damaged: export or copy it again",
            ) from None
    return out


def _check_corners_type(path: Path, table: pa.Table, depths: tuple[int, ...], expected: str):
    t = table.schema.field("corners").type
    depth, leaf = _list_depth(t)
    if depth not in depths or not (pa.types.is_floating(leaf) or pa.types.is_integer(leaf)):
        raise _type_error(
            path,
            "corners",
            t,
            expected,
            "write the corners as numbers in metres: list<list<list<double>>> (N x 4 x 3) "
            f"per face; the accepted variants are listed in {DOC}",
        )
    return depth


def _faces_from_face_rows(table: pa.Table, path: Path) -> tuple[list[_Face], bool]:
    has_meta = "name" in table.column_names
    if has_meta and not _is_stringlike(table.schema.field("name").type):
        raise _type_error(
            path,
            "name",
            table.schema.field("name").type,
            "string (the face name, e.g. 'top')",
            "write face names as strings",
        )
    ids_type = table.schema.field("ids").type
    depth, leaf = _list_depth(ids_type)
    if depth != 1 or not pa.types.is_integer(leaf):
        raise _type_error(
            path,
            "ids",
            ids_type,
            "list<int> (the tag ids on each face)",
            "write `ids` as a list of integers per face (list<int32> or list<int64>)",
        )
    corners_depth = _check_corners_type(
        path, table, (1, 2, 3), "list<list<list<double>>> (N x 4 x 3 per face)"
    )
    face_names = _text_values(path, table, "name") if has_meta else None
    ids_rows = table.column("ids").to_pylist()
    corner_rows = table.column("corners").to_pylist()
    faces = []
    for row, (ids, corners) in enumerate(zip(ids_rows, corner_rows, strict=True)):
        if has_meta:
            name = face_names[row]
            if name is None or not str(name).strip():
                raise InputError(
                    path,
                    f"row {row}: the face `name` is {'null' if name is None else 'empty'}",
                    "give every face a name (e.g. 'top', 'front')",
                )
            label = f"row {row} (face '{name}')"
        else:
            name = f"face_{row}"
            label = f"row {row}"
        if ids is None or any(i is None for i in ids):
            raise InputError(
                path,
                f"{label}: `ids` {'is null' if ids is None else 'contains a null id'}",
                "list the integer tag id of every tag on the face",
            )
        corners_m = _face_corners(path, label, ids, corners, corners_depth)
        faces.append(_Face(str(name), np.asarray(ids, dtype=np.int64), corners_m, row))
    return faces, has_meta


def _face_corners(path: Path, label: str, ids: list, corners, depth: int) -> np.ndarray:
    n = len(ids)
    expected = f"{n} x 4 x 3 (N x corners TL,TR,BR,BL x xyz) for its {n} id{'s' * (n != 1)}"
    if corners is None:
        raise InputError(path, f"{label}: `corners` is null", f"give {expected}")
    ragged_fix = (
        "every tag needs exactly 4 corners (TL, TR, BR, BL) of 3 coordinates (x, y, z) in metres, "
        "and one tag per id"
    )
    if depth == 3:
        if len(corners) != n:
            raise InputError(
                path,
                f"{label}: {n} id{'s' * (n != 1)} but corners for {len(corners)} "
                f"tag{'s' * (len(corners) != 1)}",
                ragged_fix,
            )
        for k, tag in enumerate(corners):
            what = f"{label}, tag {k} (id {ids[k]})"
            if tag is None:
                raise InputError(path, f"{what}: corners are null", ragged_fix)
            if len(tag) != 4:
                raise InputError(
                    path, f"{what}: {len(tag)} corners; expected 4 (TL, TR, BR, BL)", ragged_fix
                )
            for j, corner in enumerate(tag):
                if corner is None or len(corner) != 3:
                    got = "null" if corner is None else f"{len(corner)} values"
                    raise InputError(
                        path, f"{what}, corner {j}: {got}; expected 3 (x, y, z)", ragged_fix
                    )
        return np.array(corners, dtype=float).reshape(n, 4, 3)
    if depth == 2:
        if any(c is None for c in corners):
            raise InputError(path, f"{label}: `corners` holds a null entry", ragged_fix)
        lengths = sorted({len(c) for c in corners})
        if lengths == [12] and len(corners) == n:
            return np.array(corners, dtype=float).reshape(n, 4, 3)
        if lengths == [3] and len(corners) == 4 * n:
            return np.array(corners, dtype=float).reshape(n, 4, 3)
        raise InputError(
            path,
            f"{label}: corners hold {len(corners)} lists of length {lengths}; with {n} ids "
            f"expected {n} x 12 (one flat list per tag) or {4 * n} x 3 (one list per corner)",
            ragged_fix,
        )
    if len(corners) != 12 * n:
        raise InputError(
            path,
            f"{label}: a flat corners list of {len(corners)} values; with {n} ids expected "
            f"{12 * n} (12 per tag: 4 corners x xyz)",
            ragged_fix,
        )
    return np.array(corners, dtype=float).reshape(n, 4, 3)


def _faces_from_tag_rows(table: pa.Table, path: Path, id_col: str) -> tuple[list[_Face], bool]:
    """One row per tag: `id` (int), `corners` (4 x 3 or 12), optional `face` (or `name`).
    Rows of one face name are grouped into that face."""
    id_type = table.schema.field(id_col).type
    if not pa.types.is_integer(id_type):
        raise _type_error(
            path, id_col, id_type, "int (one tag per row)", "write the tag id as an integer"
        )
    depth = _check_corners_type(path, table, (1, 2, 3), "list<list<double>> (4 x 3 per tag)")
    face_col = next((c for c in ("face", "name") if c in table.column_names), None)
    if face_col is not None and not _is_stringlike(table.schema.field(face_col).type):
        raise _type_error(
            path,
            face_col,
            table.schema.field(face_col).type,
            "string (the face each tag is on)",
            "write face names as strings",
        )
    face_of_row = _text_values(path, table, face_col) if face_col else None
    groups: dict[str, list[tuple[int, int, np.ndarray]]] = {}
    for row, (marker_id, corners) in enumerate(
        zip(table.column(id_col).to_pylist(), table.column("corners").to_pylist(), strict=True)
    ):
        label = f"row {row}"
        if marker_id is None:
            raise InputError(path, f"{label}: `{id_col}` is null", "give every tag its integer id")
        if face_col:
            face = face_of_row[row]
            if face is None or not str(face).strip():
                raise InputError(
                    path,
                    f"{label} (id {marker_id}): `{face_col}` is null or empty",
                    "give every tag the name of its face, or drop the column",
                )
        else:
            face = f"tag_{marker_id}"
        tag_label = f"{label} (id {marker_id})"
        if depth == 2:  # 4 x 3: one tag
            wrapped = None if corners is None else [corners]
            corners_m = _face_corners(path, tag_label, [marker_id], wrapped, 3)
        else:  # flat 12, or 1 x 4 x 3
            corners_m = _face_corners(path, tag_label, [marker_id], corners, depth)
        groups.setdefault(str(face), []).append((row, int(marker_id), corners_m[0]))
    faces = [
        _Face(
            name,
            np.array([t[1] for t in tags], dtype=np.int64),
            np.stack([t[2] for t in tags]),
            tags[0][0],
        )
        for name, tags in groups.items()
    ]
    return faces, face_col is not None


# --- checks ----------------------------------------------------------------------------------


def _where(face: _Face, marker_id: int | None = None) -> str:
    tag = f"tag id {marker_id} " if marker_id is not None else ""
    row = f", row {face.row}" if face.row is not None else ""
    return f"{tag}(face '{face.name}'{row})"


def _check_faces(faces: list[_Face], path: Path | None, has_meta: bool) -> None:
    """Face names unique, ids non-negative and unique across the map."""
    if has_meta:
        seen: dict[str, int] = {}
        for f in faces:
            if f.name in seen:
                raise InputError(
                    path,
                    f"face name '{f.name}' appears twice (rows {seen[f.name]} and {f.row})",
                    "give each face one row with all its tags, under a unique name",
                )
            seen[f.name] = f.row if f.row is not None else -1
    negative = [(f, int(i)) for f in faces for i in f.ids if i < 0]
    if negative:
        f, i = negative[0]
        raise InputError(
            path, f"negative tag id {i} {_where(f)}", "ArUco/AprilTag ids are integers >= 0"
        )
    owners: dict[int, list[_Face]] = {}
    for f in faces:
        for i in f.ids:
            owners.setdefault(int(i), []).append(f)
    dups = {i: fs for i, fs in owners.items() if len(fs) > 1}
    if dups:
        parts = [
            f"id {i} on "
            + " and ".join(
                f"face '{f.name}'" + (f" (row {f.row})" if f.row is not None else "") for f in fs
            )
            for i, fs in sorted(dups.items())
        ]
        raise InputError(
            path,
            f"duplicate tag id{'s' * (len(dups) > 1)}: " + "; ".join(parts),
            "every physical tag needs its own id: remove the duplicate rows or renumber the tags "
            "(a tag seen twice cannot be told apart in the images)",
        )


def _tag_shape_errors(c: np.ndarray) -> tuple[float, np.ndarray, np.ndarray, float]:
    """(worst deviation m, 4 side lengths, 2 diagonals, max distance from the best-fit plane)."""
    sides = np.linalg.norm(np.roll(c, -1, axis=0) - c, axis=1)
    diagonals = np.array([np.linalg.norm(c[2] - c[0]), np.linalg.norm(c[3] - c[1])])
    s = sides.mean()
    centred = c - c.mean(axis=0)
    plane_normal = np.linalg.svd(centred)[2][-1]
    off_plane = float(np.abs(centred @ plane_normal).max())
    worst = max(
        float(np.abs(sides - s).max()), float(np.abs(diagonals - s * np.sqrt(2.0)).max()), off_plane
    )
    return worst, sides, diagonals, off_plane


def _check_geometry(faces: list[_Face], path: Path | None, has_meta: bool) -> list[str]:
    """Raise InputError for non-finite, millimetre-looking or non-square tags; return warnings."""
    tags = [(f, int(i), f.corners_m[k]) for f in faces for k, i in enumerate(f.ids)]
    bad = [(f, i, c) for f, i, c in tags if not np.all(np.isfinite(c))]
    if bad:
        parts = [
            f"{_where(f, i)} corner{'s' * (len(js) > 1)} {', '.join(map(str, js))}"
            for f, i, c in bad[:5]
            for js in [sorted({int(j) for j in np.nonzero(~np.isfinite(c))[0]})]
        ]
        more = f" and {len(bad) - 5} more tags" if len(bad) > 5 else ""
        raise InputError(
            path,
            "non-finite corner coordinates (NaN, inf or null) in " + "; ".join(parts) + more,
            "every corner needs 3 finite coordinates in metres; re-export the map",
        )

    max_coord = max(float(np.abs(c).max()) for _, _, c in tags)
    sides = [
        (f, i, float(np.linalg.norm(np.roll(c, -1, axis=0) - c, axis=1).max())) for f, i, c in tags
    ]
    f_big, i_big, side_big = max(sides, key=lambda t: t[2])
    if side_big > MM_TAG_SIDE_M or max_coord > MM_COORD_M:
        raise InputError(
            path,
            f"coordinates look like millimetres, not metres: the largest |coordinate| is "
            f"{max_coord:g} (a point {max_coord:g} m from the object origin?)"
            + (
                f" and {_where(f_big, i_big)} has a side of {side_big:g} (a {side_big:g} m tag?)"
                if side_big > MM_TAG_SIDE_M
                else ""
            ),
            "corners are in metres: divide by 1000 when you write the map "
            "(nothing is rescaled silently)",
        )
    f_small, i_small, side_small = min(sides, key=lambda t: t[2])
    if side_small < MIN_TAG_SIDE_M:
        raise InputError(
            path,
            f"{_where(f_small, i_small)} is degenerate: its longest side is "
            f"{1000 * side_small:.3f} mm",
            "give the 4 distinct corners of the tag's black square, in metres",
        )

    shape = [(f, i, *_tag_shape_errors(c)) for f, i, c in tags]
    not_square = sorted((t for t in shape if t[2] > SQUARE_TOLERANCE_M), key=lambda t: -t[2])
    if not_square:
        f, i, worst, s, d, off = not_square[0]
        others = ", ".join(str(t[1]) for t in not_square[1:8])
        also = f"; also not square: tag id{'s' * (len(not_square) > 2)} {others}" if others else ""
        if len(not_square) > 8:
            also += f" and {len(not_square) - 8} more"
        raise InputError(
            path,
            f"{_where(f, i)} is not a planar square within {1000 * SQUARE_TOLERANCE_M:g} mm: "
            f"worst deviation {1000 * worst:.2f} mm (sides "
            f"{', '.join(f'{1000 * v:.2f}' for v in s)} mm; diagonals "
            f"{', '.join(f'{1000 * v:.2f}' for v in d)} mm, a square of the mean side has "
            f"{1000 * s.mean() * np.sqrt(2.0):.2f}; corners up to {1000 * off:.2f} mm off "
            f"their plane){also}",
            "each tag's 4 corners must be the corners of its black square in the order TL, TR, "
            "BR, BL (seen from outside), in metres: check the order and re-measure the corners",
        )

    warnings = []
    for f in faces:
        if len(f.ids) < 2:
            continue
        pts = f.corners_m.reshape(-1, 3)
        centred = pts - pts.mean(axis=0)
        plane_normal = np.linalg.svd(centred)[2][-1]
        dist = np.abs(centred @ plane_normal)
        normals = np.array([tag_normal(c) for c in f.corners_m])
        tilt_deg = np.degrees(np.arccos(np.clip(np.abs(normals @ plane_normal), 0.0, 1.0)))
        if dist.max() > COPLANAR_TOLERANCE_M or tilt_deg.max() > COPLANAR_TILT_DEG:
            far_tag = int(f.ids[int(np.argmax(dist)) // 4])
            tilted_tag = int(f.ids[int(np.argmax(tilt_deg))])
            warnings.append(
                f"face '{f.name}': its {len(f.ids)} tags are not coplanar (tag id {far_tag} "
                f"has a corner {1000 * dist.max():.2f} mm off the best-fit face plane, tag id "
                f"{tilted_tag} is tilted {tilt_deg.max():.2f} deg to it; limits "
                f"{1000 * COPLANAR_TOLERANCE_M:g} mm, {COPLANAR_TILT_DEG:g} deg); a face is "
                "expected to be planar: check the map, or split the face into one row per plane"
            )
        flipped = [
            int(i) for i, n in zip(f.ids[1:], normals[1:], strict=True) if n @ normals[0] < 0
        ]
        if flipped:
            one = len(flipped) == 1
            warnings.append(
                f"face '{f.name}': tag id{'' if one else 's'} {', '.join(map(str, flipped))} "
                f"face{'s' if one else ''} the opposite way to tag id {int(f.ids[0])}: "
                f"{'its' if one else 'their'} corners are probably mirrored (TL, TR, BR, BL "
                "must be read with the face seen from outside)"
            )

    centres = np.array([c.mean(axis=0) for _, _, c in tags])
    normals = np.array([tag_normal(c) for _, _, c in tags])
    spread = np.linalg.svd(normals - normals.mean(axis=0))[1]
    if len(tags) > 1 and spread[0] > 1e-3:  # tags facing different directions: a solid object
        centroid = centres.mean(axis=0)
        inward = [
            tags[k][1]
            for k in range(len(tags))
            if normals[k] @ (centres[k] - centroid) < -INWARD_TOLERANCE_M
        ]
        if inward:
            warnings.append(
                f"tag id{'' if len(inward) == 1 else 's'} {', '.join(map(str, inward))} "
                f"seem{'s' if len(inward) == 1 else ''} to face into the object (the TL, TR, BR, "
                "BL winding gives a normal pointing towards the object's centre): the corners "
                "look ordered as seen from inside; list them as seen from outside (e.g. swap "
                "TL<->TR and BL<->BR)"
            )
    return warnings
