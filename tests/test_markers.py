"""Marker map loader/saver, box geometry and the printable box faces, on real files in tmp_path."""

from __future__ import annotations

import io
import logging
import re
import zlib
from pathlib import Path

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from extcal_graph.errors import ConfigError, ExitCode, InputError
from extcal_graph.markers import (
    BOX_FACE_FRAMES,
    DEFAULT_BOX_IDS,
    FORMAT_METADATA_KEY,
    NO_FACE_METADATA_WARNING,
    MarkerFace,
    MarkerMap,
    box_marker_map,
    check_ids_in_dictionary,
    load_marker_map,
    marker_map_summary,
    save_marker_map,
    tag_corners_on_face,
    validate_marker_map,
)
from extcal_graph.markers.box_print import (
    face_figure,
    make_box_files,
    parse_face_ids,
    tag_cells,
    write_box_pdf,
)
from extcal_graph.tools.map_cli import main as map_main

CORNERS_T = pa.list_(pa.list_(pa.list_(pa.float64())))
PT_PER_MM = 72.0 / 25.4


def _box_rows(box: MarkerMap | None = None) -> tuple[list[str], list[list[int]], list]:
    box = box or box_marker_map()
    return (
        [f.name for f in box.faces],
        [f.ids.tolist() for f in box.faces],
        [f.corners_m.tolist() for f in box.faces],
    )


def _write(path: Path, columns: dict) -> Path:
    pq.write_table(pa.table(columns), path)
    return path


def _write_faces(path: Path, names, ids, corners) -> Path:
    return _write(
        path,
        {
            "name": pa.array(names, pa.string()),
            "ids": pa.array(ids, pa.list_(pa.int64())),
            "corners": pa.array(corners, CORNERS_T),
        },
    )


def _load_error(path: Path) -> InputError:
    with pytest.raises(InputError) as info:
        load_marker_map(path)
    err = info.value
    assert err.path == path and str(path) in err.message, err.message
    assert err.fix and "fix:" in err.message
    return err


def _assert_maps_equal(a: MarkerMap, b: MarkerMap) -> None:
    assert [f.name for f in a.faces] == [f.name for f in b.faces]
    for fa, fb in zip(a.faces, b.faces, strict=True):
        np.testing.assert_array_equal(fa.ids, fb.ids)
        np.testing.assert_array_equal(fa.corners_m, fb.corners_m)
    assert a.has_face_metadata == b.has_face_metadata


# --- files that cannot be read ----------------------------------------------------------------


def test_missing_file_and_directory(tmp_path):
    err = _load_error(tmp_path / "nope.parquet")
    assert "not found" in err.problem and "extcal-graph-map box" in err.fix
    err = _load_error(tmp_path)
    assert "directory" in err.problem


def test_empty_text_truncated_and_corrupt_files(tmp_path):
    empty = tmp_path / "empty.parquet"
    empty.write_bytes(b"")
    assert "empty (0 bytes)" in _load_error(empty).problem

    text = tmp_path / "map.parquet"
    text.write_text("name,ids,corners\ntop,23,...\n")
    assert "not a parquet file" in _load_error(text).problem

    good = _write_faces(tmp_path / "good.parquet", *_box_rows())
    data = good.read_bytes()
    truncated = tmp_path / "truncated.parquet"
    truncated.write_bytes(data[: len(data) // 2])
    err = _load_error(truncated)
    assert "truncated parquet" in err.problem and "copy or export it again" in err.fix

    # Keep both magic numbers, overwrite the footer metadata: thrift cannot decode it.
    footer_len = int.from_bytes(data[-8:-4], "little")
    corrupt = bytearray(data)
    corrupt[-8 - footer_len : -8] = b"\xff" * footer_len
    bad = tmp_path / "corrupt.parquet"
    bad.write_bytes(bytes(corrupt))
    err = _load_error(bad)
    assert "corrupt parquet" in err.problem and "damaged" in err.fix


# --- columns and types ------------------------------------------------------------------------


def test_missing_columns_lists_what_exists(tmp_path):
    names, ids, corners = _box_rows()
    path = _write(tmp_path / "m.parquet", {"name": names, "Corners": pa.array(corners, CORNERS_T)})
    err = _load_error(path)
    assert "missing columns `ids`, `corners`" in err.problem
    assert (
        "`name` (string)" in err.problem and "`Corners` (list<list<list<double>>>)" in err.problem
    )
    assert "case-sensitive" in err.problem and "`Corners` -> `corners`" in err.problem

    path = _write(tmp_path / "m2.parquet", {"name": names, "ids": pa.array(ids)})
    err = _load_error(path)
    assert "missing column `corners`" in err.problem


@pytest.mark.parametrize(
    ("column", "array", "expected"),
    [
        ("name", pa.array([1, 2, 3, 4, 5, 6]), "column `name` has type int64; expected string"),
        ("ids", pa.array([[21.0], [22.0], [23.0], [24.0], [25.0], [26.0]]), "list<double>"),
        ("ids", pa.array(["21", "22", "23", "24", "25", "26"]), "column `ids` has type string"),
        ("corners", pa.array([[["a"]]] * 6), "column `corners` has type list<list<string>>"),
    ],
)
def test_wrong_column_types(tmp_path, column, array, expected):
    names, ids, corners = _box_rows()
    columns = {
        "name": pa.array(names),
        "ids": pa.array(ids, pa.list_(pa.int32())),
        "corners": pa.array(corners, CORNERS_T),
    }
    columns[column] = array
    err = _load_error(_write(tmp_path / "m.parquet", columns))
    assert expected in err.problem


def test_ragged_shapes_name_row_tag_and_shape(tmp_path):
    names, ids, corners = _box_rows()
    corners[2][0][1] = corners[2][0][1][:2]  # top face, tag 0, corner 1 has 2 values
    err = _load_error(_write_faces(tmp_path / "a.parquet", names, ids, corners))
    assert "row 2 (face 'top'), tag 0 (id 23), corner 1: 2 values; expected 3" in err.problem

    names, ids, corners = _box_rows()
    corners[1][0] = corners[1][0][:3]
    err = _load_error(_write_faces(tmp_path / "b.parquet", names, ids, corners))
    assert "row 1 (face 'back'), tag 0 (id 22): 3 corners; expected 4" in err.problem

    names, ids, corners = _box_rows()
    ids[4] = [25, 27]
    err = _load_error(_write_faces(tmp_path / "c.parquet", names, ids, corners))
    assert "row 4 (face 'left'): 2 ids but corners for 1 tag" in err.problem


def test_null_values(tmp_path):
    names, ids, corners = _box_rows()
    ids[3] = None
    err = _load_error(_write_faces(tmp_path / "a.parquet", names, ids, corners))
    assert "row 3 (face 'front'): `ids` is null" in err.problem
    names, ids, corners = _box_rows()
    names[0] = None
    err = _load_error(_write_faces(tmp_path / "b.parquet", names, ids, corners))
    assert "row 0: the face `name` is null" in err.problem
    names, ids, corners = _box_rows()
    corners[5][0][2][1] = None  # a null coordinate is reported as non-finite
    err = _load_error(_write_faces(tmp_path / "c.parquet", names, ids, corners))
    assert "non-finite" in err.problem and "tag id 26 (face 'right', row 5) corner 2" in err.problem


# --- content ------------------------------------------------------------------------------------


def test_duplicate_ids_and_face_names(tmp_path):
    names, ids, corners = _box_rows()
    ids[3] = [22]  # front carries the back face's id
    err = _load_error(_write_faces(tmp_path / "a.parquet", names, ids, corners))
    assert "duplicate tag id: id 22 on face 'back' (row 1) and face 'front' (row 3)" in err.problem
    names, ids, corners = _box_rows()
    names[5] = "top"
    err = _load_error(_write_faces(tmp_path / "b.parquet", names, ids, corners))
    assert "face name 'top' appears twice (rows 2 and 5)" in err.problem


def test_non_finite_values(tmp_path):
    names, ids, corners = _box_rows()
    corners[0][0][3][2] = float("nan")
    corners[4][0][0][0] = float("inf")
    err = _load_error(_write_faces(tmp_path / "m.parquet", names, ids, corners))
    assert "tag id 21 (face 'bottom', row 0) corner 3" in err.problem
    assert "tag id 25 (face 'left', row 4) corner 0" in err.problem


def test_millimetre_coordinates_are_refused_not_rescaled(tmp_path):
    names, ids, corners = _box_rows()
    corners_mm = (1000.0 * np.array(corners)).tolist()
    err = _load_error(_write_faces(tmp_path / "mm.parquet", names, ids, corners_mm))
    assert "look like millimetres" in err.problem and "divide by 1000" in err.fix
    assert "largest |coordinate| is 300" in err.problem and "side of 450" in err.problem


def test_millimetre_coordinates_with_small_tags(tmp_path):
    # 4 mm tags 100 mm from the origin, written in mm: sides of "4 m" pass, coordinates do not
    corners = tag_corners_on_face(np.array([0.0, 0.0, 100.0]), [0, 0, 1.0], [0, 1.0, 0], 4.0)
    path = _write_faces(tmp_path / "small_mm.parquet", ["top"], [[3]], [[corners.tolist()]])
    err = _load_error(path)
    assert (
        "largest |coordinate| is 100 (a point 100 m" in err.problem and "side of" not in err.problem
    )
    assert "divide by 1000" in err.fix


def test_tag_not_a_planar_square(tmp_path):
    names, ids, corners = _box_rows()
    c = np.array(corners[2][0])  # top face: z = 0.3, in-plane x/y
    c[1, 0] += 0.003  # TR 3 mm further right: sides 450, 453.0, ..
    corners[2][0] = c.tolist()
    err = _load_error(_write_faces(tmp_path / "a.parquet", names, ids, corners))
    assert "tag id 23 (face 'top', row 2) is not a planar square within 1 mm" in err.problem
    worst = float(re.search(r"worst deviation ([\d.]+) mm", err.problem).group(1))
    assert 1.4 < worst < 3.0  # sides 453.0/450.0 around a mean of 450.75 -> ~2.25 mm

    names, ids, corners = _box_rows()
    c = np.array(corners[3][0])  # front face: y = -0.3
    c[0, 1] += 0.004  # TL 4 mm out of the plane
    corners[3][0] = c.tolist()
    err = _load_error(_write_faces(tmp_path / "b.parquet", names, ids, corners))
    assert "tag id 24 (face 'front', row 3)" in err.problem
    off = float(re.search(r"corners up to ([\d.]+) mm off", err.problem).group(1))
    assert off == pytest.approx(1.0, abs=0.05)  # 4 mm out of plane on one corner: 1 mm from fit

    # 0.5 mm in-plane error is within tolerance and loads
    names, ids, corners = _box_rows()
    c = np.array(corners[2][0])
    c[1, 0] += 0.0005
    corners[2][0] = c.tolist()
    load_marker_map(_write_faces(tmp_path / "ok.parquet", names, ids, corners))


def test_bowtie_corner_order_is_not_square(tmp_path):
    names, ids, corners = _box_rows()
    c = np.array(corners[0][0])
    corners[0][0] = c[[0, 1, 3, 2]].tolist()  # TL, TR, BL, BR
    err = _load_error(_write_faces(tmp_path / "m.parquet", names, ids, corners))
    assert "tag id 21" in err.problem and "not a planar square" in err.problem
    assert "order" in err.fix


def test_empty_maps(tmp_path):
    err = _load_error(_write_faces(tmp_path / "a.parquet", [], [], []))
    assert "empty (0 rows" in err.problem
    err = _load_error(_write_faces(tmp_path / "b.parquet", ["top"], [[]], [[]]))
    assert "empty: no row lists any tag" in err.problem


def test_negative_and_degenerate_tags(tmp_path):
    names, ids, corners = _box_rows()
    ids[0] = [-1]
    assert (
        "negative tag id -1"
        in _load_error(_write_faces(tmp_path / "a.parquet", names, ids, corners)).problem
    )
    names, ids, corners = _box_rows()
    corners[1][0] = [[0.0, 0.3, 0.0]] * 4
    err = _load_error(_write_faces(tmp_path / "b.parquet", names, ids, corners))
    assert "tag id 22 (face 'back', row 1) is degenerate" in err.problem


# --- warnings -------------------------------------------------------------------------------


def _two_tag_face(offset_out_of_plane_m: float, flip_second: bool = False) -> MarkerMap:
    normal, up = np.array([0.0, -1.0, 0.0]), np.array([0.0, 0.0, 1.0])
    a = tag_corners_on_face(np.array([-0.15, -0.3, 0.0]), normal, up, 0.1)
    b = tag_corners_on_face(np.array([0.15, -0.3 - offset_out_of_plane_m, 0.0]), normal, up, 0.1)
    if flip_second:
        b = b[[1, 0, 3, 2]]
    box = box_marker_map()
    front = MarkerFace("front", np.array([24, 40]), np.stack([a, b]))
    faces = [front if f.name == "front" else f for f in box.faces]
    return MarkerMap(faces=faces)


def test_face_not_coplanar_is_a_warning(tmp_path, caplog):
    path = _write_faces(tmp_path / "m.parquet", *_box_rows(_two_tag_face(0.02)))
    with caplog.at_level(logging.WARNING, logger="extcal_graph.markers"):
        loaded = load_marker_map(path)
    assert len(loaded.warnings) == 1, loaded.warnings
    text = loaded.warnings[0]
    assert "face 'front': its 2 tags are not coplanar" in text
    mm = float(re.search(r"corner ([\d.]+) mm off", text).group(1))
    tilt = float(re.search(r"tilted ([\d.]+) deg", text).group(1))
    # Best plane through tags at x = -0.2..-0.1 (y step 0) and 0.1..0.2 (y step -20 mm): the
    # regression slope is sum(x dy) / sum(x^2) = 0.012 / 0.2 = 0.06, so it tilts atan(0.06) and
    # misses the inner corners (x = -0.1, 0.1) by (10 - 6) mm * cos(tilt).
    assert tilt == pytest.approx(np.degrees(np.arctan(0.06)), abs=0.01)
    assert mm == pytest.approx(4.0 * np.cos(np.arctan(0.06)), abs=0.01)
    assert any(
        "not coplanar" in r.getMessage() and str(path) in r.getMessage() for r in caplog.records
    )
    # coplanar: no warning
    ok = _write_faces(tmp_path / "ok.parquet", *_box_rows(_two_tag_face(0.0)))
    assert load_marker_map(ok).warnings == []


def test_mirrored_and_inward_tags_are_warned(tmp_path):
    loaded = load_marker_map(
        _write_faces(tmp_path / "a.parquet", *_box_rows(_two_tag_face(0.0, True)))
    )
    assert any("tag id 40 faces the opposite way to tag id 24" in w for w in loaded.warnings)
    assert any("tag id 40 seems to face into the object" in w for w in loaded.warnings)

    names, ids, corners = _box_rows()
    corners[2][0] = np.array(corners[2][0])[[1, 0, 3, 2]].tolist()  # top face seen from inside
    loaded = load_marker_map(_write_faces(tmp_path / "b.parquet", names, ids, corners))
    assert (
        len(loaded.warnings) == 1
        and "tag id 23 seems to face into the object" in loaded.warnings[0]
    )


# --- encodings and layouts ------------------------------------------------------------------------


def test_equivalent_encodings_load_identically(tmp_path):
    box = box_marker_map()
    names, ids, corners = _box_rows(box)
    arr = np.array(corners)  # (6, 1, 4, 3)
    variants = {
        "fixed_size": pa.array(corners, pa.list_(pa.list_(pa.list_(pa.float32(), 3), 4))),
        "large_list": pa.array(corners, pa.large_list(pa.large_list(pa.large_list(pa.float64())))),
        "flat_12n": pa.array(arr.reshape(6, 12).tolist(), pa.list_(pa.float64())),
        "per_tag_12": pa.array(arr.reshape(6, 1, 12).tolist(), pa.list_(pa.list_(pa.float64()))),
        "per_corner_4n": pa.array(arr.reshape(6, 4, 3).tolist(), pa.list_(pa.list_(pa.float64()))),
    }
    for label, corner_col in variants.items():
        path = _write(
            tmp_path / f"{label}.parquet",
            {
                "name": pa.array(names).dictionary_encode(),
                "ids": pa.array(ids, pa.list_(pa.uint16())),
                "corners": corner_col,
            },
        )
        loaded = load_marker_map(path)
        assert loaded.warnings == [] and loaded.has_face_metadata, label
        for fa, fb in zip(loaded.faces, box.faces, strict=True):
            assert fa.name == fb.name
            np.testing.assert_array_equal(fa.ids, fb.ids)
            np.testing.assert_allclose(fa.corners_m, fb.corners_m, atol=1e-7, err_msg=label)

    # flat list with a wrong count says what it expected
    bad = arr.reshape(6, 12)[:, :11].tolist()
    err = _load_error(_write(tmp_path / "bad.parquet", {"name": names, "ids": ids, "corners": bad}))
    assert "a flat corners list of 11 values; with 1 ids expected 12" in err.problem


def test_map_without_face_metadata_loads_with_warning(tmp_path, caplog):
    box = box_marker_map()
    _, ids, corners = _box_rows(box)
    path = _write(
        tmp_path / "noname.parquet", {"ids": ids, "corners": pa.array(corners, CORNERS_T)}
    )
    with caplog.at_level(logging.WARNING, logger="extcal_graph.markers"):
        loaded = load_marker_map(path)
    assert not loaded.has_face_metadata
    assert loaded.warnings == [NO_FACE_METADATA_WARNING]
    assert "ground alignment is unavailable" in caplog.text and "`name`" in caplog.text
    assert [f.name for f in loaded.faces] == [f"face_{k}" for k in range(6)]
    np.testing.assert_array_equal(loaded.ids, box.ids)
    for i, c in box.corners_by_id().items():
        np.testing.assert_array_equal(loaded.corners_by_id()[i], c)


def test_one_row_per_tag_layout(tmp_path):
    box = box_marker_map()
    rows = [
        (f.name, int(i), f.corners_m[k].tolist()) for f in box.faces for k, i in enumerate(f.ids)
    ]
    corners = pa.array([r[2] for r in rows], pa.list_(pa.list_(pa.float64())))
    ids = pa.array([r[1] for r in rows], pa.int32())
    loaded = load_marker_map(_write(tmp_path / "a.parquet", {"id": ids, "corners": corners}))
    assert not loaded.has_face_metadata and loaded.warnings == [NO_FACE_METADATA_WARNING]
    assert [f.name for f in loaded.faces] == [f"tag_{r[1]}" for r in rows]

    faces = pa.array([r[0] for r in rows])
    flat = pa.array([np.ravel(r[2]).tolist() for r in rows], pa.list_(pa.float64(), 12))
    loaded = load_marker_map(
        _write(tmp_path / "b.parquet", {"face": faces, "id": ids, "corners": flat})
    )
    assert loaded.has_face_metadata and loaded.warnings == []
    _assert_maps_equal(loaded, box)

    bad = [r[2] for r in rows]
    bad[3] = bad[3][:3]
    err = _load_error(
        _write(
            tmp_path / "c.parquet",
            {"id": ids, "corners": pa.array(bad, pa.list_(pa.list_(pa.float64())))},
        )
    )
    assert "row 3 (id 24), tag 0 (id 24): 3 corners; expected 4" in err.problem


def test_scalar_ids_one_tag_per_face_row(tmp_path):
    box = box_marker_map()
    names, ids, corners = _box_rows(box)
    path = _write(
        tmp_path / "scalar.parquet",
        {
            "name": names,
            "ids": pa.array([i[0] for i in ids], pa.int64()),
            "corners": pa.array([c[0] for c in corners], pa.list_(pa.list_(pa.float64()))),
        },
    )
    loaded = load_marker_map(path)
    assert loaded.has_face_metadata and loaded.warnings == []
    _assert_maps_equal(loaded, box)


# --- saving -------------------------------------------------------------------------------------


def test_round_trip_and_atomic_overwrite(tmp_path):
    box = box_marker_map(0.4, 0.3, {"top": 7, "front": 8, "left": 9})
    two = _two_tag_face(0.0)
    for k, m in enumerate([box, two]):
        m.dictionary = "DICT_APRILTAG_36h11"
        path = tmp_path / "out" / "map.parquet"  # the folder is created
        save_marker_map(m, path)
        loaded = load_marker_map(path)
        _assert_maps_equal(loaded, m)
        assert loaded.dictionary == "DICT_APRILTAG_36h11" and loaded.source == path, k
        assert sorted(p.name for p in path.parent.iterdir()) == ["map.parquet"]  # no temp left
    schema = pq.read_schema(path)
    assert schema.field("corners").type == CORNERS_T

    nometa = MarkerMap(faces=box.faces, has_face_metadata=False)
    save_marker_map(nometa, tmp_path / "nometa.parquet")
    again = load_marker_map(tmp_path / "nometa.parquet")
    assert not again.has_face_metadata and again.warnings == [NO_FACE_METADATA_WARNING]
    np.testing.assert_array_equal(again.ids, box.ids)


def _same_map(a: MarkerMap, b: MarkerMap) -> bool:
    return (
        [f.name for f in a.faces] == [f.name for f in b.faces]
        and a.has_face_metadata == b.has_face_metadata
        and a.dictionary == b.dictionary
        and all(
            np.array_equal(f.ids, g.ids) and np.array_equal(f.corners_m, g.corners_m)
            for f, g in zip(a.faces, b.faces, strict=True)
        )
    )


def test_single_bit_flips_of_a_saved_map_never_load_changed_values(tmp_path, caplog):
    """Issue 17 item 9: of 400 single-bit flips of a saved map, main loaded 12 with changed
    values and crashed on 1 (UnicodeDecodeError). Maps are now written with parquet page CRCs
    (verified on read) and a sha256 of their content in the metadata: every flip either loads
    the identical map or is an InputError."""
    box = box_marker_map()
    box.dictionary = "DICT_APRILTAG_36h11"
    good = tmp_path / "map.parquet"
    save_marker_map(box, good)
    raw = good.read_bytes()
    reference = load_marker_map(good)
    bits = np.random.default_rng(0).choice(len(raw) * 8, 400, replace=False)
    flipped = tmp_path / "flipped.parquet"
    outcome = {"error": 0, "same": 0}
    problems = set()
    with caplog.at_level(logging.ERROR):  # the flips' geometry warnings are not the point
        for bit in bits:
            data = bytearray(raw)
            data[bit // 8] ^= 1 << (bit % 8)
            flipped.write_bytes(bytes(data))
            try:
                loaded = load_marker_map(flipped)
            except InputError as e:
                outcome["error"] += 1
                problems.add(e.problem.split(" (")[0][:40])
                continue
            assert _same_map(loaded, reference), f"bit {bit}: loaded changed values silently"
            outcome["same"] += 1
    print(outcome, sorted(problems))
    assert outcome["error"] > 150 and outcome["same"] > 50, outcome  # both kinds of byte flipped
    assert "corrupt parquet, it cannot be decoded" in problems  # page CRC among them
    assert any(p.startswith("the map's content does not match") for p in problems)


def test_page_checksum_catches_a_flip_in_the_corner_values(tmp_path):
    """A flipped bit in the last byte of each column chunk (page data, past its header): the
    parquet page CRC refuses it."""
    box = box_marker_map()
    good = tmp_path / "map.parquet"
    save_marker_map(box, good)
    meta = pq.ParquetFile(good).metadata.row_group(0)
    for k in range(meta.num_columns):
        chunk = meta.column(k)
        start = chunk.dictionary_page_offset or chunk.data_page_offset
        _assert_flip_refused(tmp_path, good, start + chunk.total_compressed_size - 1)


def _assert_flip_refused(tmp_path: Path, good: Path, at: int) -> None:
    data = bytearray(good.read_bytes())
    data[at] ^= 0x10
    bad = tmp_path / "bad.parquet"
    bad.write_bytes(bytes(data))
    with pytest.raises(InputError, match="CRC checksum verification failed") as e:
        load_marker_map(bad)
    assert e.value.path == bad and "damaged" in e.value.fix


def _table_with_names(box: MarkerMap, names: list[bytes]) -> pa.Table:
    """A face table whose `name` string column holds the given raw bytes (pyarrow writes them
    as they are, as any writer that does not validate UTF-8 would)."""
    offsets = np.cumsum([0] + [len(n) for n in names]).astype(np.int32)
    buffers = [None, pa.py_buffer(offsets.tobytes()), pa.py_buffer(b"".join(names))]
    return pa.table(
        {
            "name": pa.Array.from_buffers(pa.string(), len(names), buffers),
            "ids": pa.array([f.ids.tolist() for f in box.faces], pa.list_(pa.int32())),
            "corners": pa.array([f.corners_m.tolist() for f in box.faces], CORNERS_T),
        }
    )


def test_face_name_with_invalid_utf8_is_a_clear_error(tmp_path):
    """Issue 17 item 9: on main a UnicodeDecodeError traceback."""
    box = box_marker_map()
    names = [f.name.encode() for f in box.faces]
    names[2] = b"fr\xffnt"
    path = tmp_path / "utf.parquet"
    pq.write_table(_table_with_names(box, names), path)
    with pytest.raises(InputError) as e:
        load_marker_map(path)
    assert e.value.path == path
    assert (
        e.value.problem == "row 2: the `name` value b'fr\\xffnt' is not valid UTF-8 text (byte 2)"
    )
    assert "plain text" in e.value.fix
    faces = _table_with_names(box, [b"top", b"\xc3(", b"a", b"b", b"c", b"d"]).column("name")
    corners = [box.faces[0].corners_m[0].tolist()] * 2
    tag_rows = pa.table({"id": [3, 4], "face": faces.slice(0, 2), "corners": corners})
    path2 = tmp_path / "rows.parquet"
    pq.write_table(tag_rows, path2)
    with pytest.raises(InputError, match=r"row 1: the `face` value b'\\xc3\(' is not valid"):
        load_marker_map(path2)


def test_tag_ids_are_checked_against_the_dictionary(tmp_path):
    """Issue 17 item 9: id 134217752 was accepted for 36h11 (587 ids)."""
    box = box_marker_map()
    path = tmp_path / "map.parquet"
    table = pq.read_table(_saved(box, tmp_path / "good.parquet"))
    ids = [[134217752] if f.name == "top" else f.ids.tolist() for f in box.faces]
    table = table.set_column(1, "ids", pa.array(ids, pa.list_(pa.int64())))
    meta = {FORMAT_METADATA_KEY: b'{"dictionary": "DICT_APRILTAG_36h11"}'}
    pq.write_table(table.replace_schema_metadata(meta), path)
    with pytest.raises(InputError) as e:
        load_marker_map(path)
    assert "tag id 134217752 on face 'top' does not exist in DICT_APRILTAG_36h11" in e.value.problem
    assert "its ids are 0..586" in e.value.problem
    unknown = {FORMAT_METADATA_KEY: b'{"dictionary": "DICT_9X9"}'}
    pq.write_table(table.replace_schema_metadata(unknown), path)
    with pytest.raises(InputError, match="'DICT_9X9', which OpenCV does not know"):
        load_marker_map(path)
    pq.write_table(table.replace_schema_metadata({}), path)  # no dictionary: checked at use
    loaded = load_marker_map(path)
    with pytest.raises(InputError, match=r"in DICT_4X4_50 \(x; its ids are 0..49\)"):
        check_ids_in_dictionary(loaded.faces, "DICT_4X4_50", path, "x")
    check_ids_in_dictionary(box_marker_map().faces, "DICT_APRILTAG_36h11", path, "x")  # fine


def _saved(m: MarkerMap, path: Path) -> Path:
    save_marker_map(m, path)
    return path


def test_save_refuses_a_map_the_loader_would_reject(tmp_path):
    box = box_marker_map()
    mm = MarkerMap(faces=[MarkerFace(f.name, f.ids, 1000 * f.corners_m) for f in box.faces])
    target = tmp_path / "mm.parquet"
    with pytest.raises(ValueError, match="refusing to write .*millimetres"):
        save_marker_map(mm, target)
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(InputError, match="millimetres"):
        validate_marker_map(mm)
    assert validate_marker_map(box) == []


def test_summary_names_faces_and_sizes(tmp_path):
    path = tmp_path / "box.parquet"
    save_marker_map(box_marker_map(), path)
    text = marker_map_summary(load_marker_map(path))
    assert f"marker map {path}: 6 faces, 6 tags" in text
    assert "tag side 450.0 mm" in text and "extent 0.600 x 0.600 x 0.600 m" in text
    assert "bottom[21] back[22] top[23] front[24] left[25] right[26]" in text
    assert "ground alignment available" in text


# --- box geometry -----------------------------------------------------------------------------


def _cam_from_object_looking_at(eye, target, up):
    """cam_from_object (R, t) of an upright camera (x right, y down, z forward)."""
    z = np.asarray(target, float) - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    return R, -R @ eye


def _project(corners, R, t):
    K = np.array([[800.0, 0.0, 319.5], [0.0, 800.0, 239.5], [0.0, 0.0, 1.0]])
    uv, _ = cv2.projectPoints(corners, cv2.Rodrigues(R)[0], t, K, None)
    return uv.reshape(-1, 2)


def _signed_area(uv):
    x, y = uv[:, 0], uv[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def test_box_geometry_sizes_normals_and_corner_order():
    box = box_marker_map()
    assert [f.name for f in box.faces] == list(DEFAULT_BOX_IDS)
    rng = np.random.default_rng(3)
    for face in box.faces:
        normal, up = (np.array(v) for v in BOX_FACE_FRAMES[face.name])
        assert box.tag_size_m(int(face.ids[0])) == pytest.approx(0.45, abs=1e-12)
        np.testing.assert_allclose(face.normal, normal, atol=1e-12)  # outward
        np.testing.assert_allclose(face.centre_m, 0.3 * normal, atol=1e-12)
        c = face.corners_m[0]
        sides = np.linalg.norm(np.roll(c, -1, axis=0) - c, axis=1)
        np.testing.assert_allclose(sides, 0.45, atol=1e-12)
        np.testing.assert_allclose(c @ normal, 0.3, atol=1e-12)  # on the face plane

        # Head-on, upright camera outside the face: TL, TR, BR, BL clockwise from the top left.
        R, t = _cam_from_object_looking_at(face.centre_m + 2.0 * normal, face.centre_m, up)
        uv = _project(c, R, t)
        centre = uv.mean(axis=0)
        tl, tr, br, bl = uv - centre
        assert tl[0] < 0 and tl[1] < 0 and tr[0] > 0 and tr[1] < 0
        assert br[0] > 0 and br[1] > 0 and bl[0] < 0 and bl[1] > 0
        assert _signed_area(uv) > 0  # y down: positive = clockwise on screen
        assert np.argmin(uv.sum(axis=1)) == 0

        # From any outside viewpoint the winding stays clockwise; from inside it flips.
        for _ in range(5):
            d = rng.normal(size=3)
            d -= (d @ normal) * normal
            eye = face.centre_m + 1.5 * normal + 0.8 * d
            R, t = _cam_from_object_looking_at(eye, face.centre_m, up + 0.3 * normal)
            assert _signed_area(_project(c, R, t)) > 0
        R, t = _cam_from_object_looking_at(face.centre_m - 0.2 * normal, face.centre_m, up)
        assert _signed_area(_project(c, R, t)) < 0


def test_opencv_detector_reports_the_map_corner_order():
    """Warp the printed tag onto each projected face: ArucoDetector's corners k = map corner k."""
    dictionary = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11)
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    detector = cv2.aruco.ArucoDetector(dictionary, params)
    box = box_marker_map()
    rng = np.random.default_rng(7)
    for face in box.faces:
        normal, up = (np.array(v) for v in BOX_FACE_FRAMES[face.name])
        cell = 20
        tag = cv2.aruco.generateImageMarker(dictionary, int(face.ids[0]), 8 * cell, borderBits=1)
        page = cv2.copyMakeBorder(
            tag, 2 * cell, 2 * cell, 2 * cell, 2 * cell, cv2.BORDER_CONSTANT, value=255
        )
        lo, hi = 2 * cell - 0.5, 10 * cell - 0.5  # outer corners of the black square, px centres
        src = np.array([[lo, lo], [hi, lo], [hi, hi], [lo, hi]], np.float32)
        d = rng.normal(size=3)
        d -= (d @ normal) * normal
        roll = rng.normal(size=3) * 0.3
        R, t = _cam_from_object_looking_at(
            face.centre_m + 1.8 * normal + 0.6 * d, face.centre_m, up + roll
        )
        uv = _project(face.corners_m[0], R, t).astype(np.float32)
        H = cv2.getPerspectiveTransform(src, uv)
        image = cv2.warpPerspective(page, H, (640, 480), flags=cv2.INTER_LINEAR, borderValue=255)
        corners, ids, _ = detector.detectMarkers(image)
        assert ids is not None and ids.ravel().tolist() == [int(face.ids[0])], face.name
        err = np.linalg.norm(corners[0].reshape(4, 2) - uv, axis=1)
        assert err.max() < 1.0, (face.name, err)  # a wrong order would be off by a tag side


# --- printable faces ------------------------------------------------------------------------------


def _page_sizes_pt(pdf: Path) -> list[tuple[float, float]]:
    boxes = re.findall(rb"/MediaBox \[ ([\d.]+) ([\d.]+) ([\d.]+) ([\d.]+) \]", pdf.read_bytes())
    return [(float(b[2]) - float(b[0]), float(b[3]) - float(b[1])) for b in boxes]


def _tag_square_pt(pdf: Path) -> list[tuple[float, float, float, float]]:
    """(x0, y0, x1, y1) in points of the first filled path after the page background, per page."""
    out = []
    for raw in re.findall(rb"stream\r?\n(.*?)\r?\nendstream", pdf.read_bytes(), re.S):
        try:
            text = zlib.decompress(raw).decode("latin1")
        except zlib.error:
            continue
        if "/A1 gs" not in text:
            continue
        body = text.split("/A1 gs", 1)[1].split("\nf\n", 1)[0]
        xy = np.array(re.findall(r"([-\d.]+) ([-\d.]+) [ml]\n", body), dtype=float)
        out.append((*xy.min(axis=0), *xy.max(axis=0)))
    return out


def test_pdf_pages_are_true_scale(tmp_path):
    pdf = tmp_path / "faces.pdf"
    write_box_pdf(pdf)
    sizes = _page_sizes_pt(pdf)
    assert len(sizes) == 6
    np.testing.assert_allclose(sizes, 600.0 * PT_PER_MM, atol=1e-3)  # 1700.787 pt
    for x0, y0, x1, y1 in _tag_square_pt(pdf):
        assert (x1 - x0) / PT_PER_MM == pytest.approx(450.0, abs=1e-4)
        assert (y1 - y0) / PT_PER_MM == pytest.approx(450.0, abs=1e-4)
        assert x0 / PT_PER_MM == pytest.approx(75.0, abs=1e-4)

    small = tmp_path / "small.pdf"
    write_box_pdf(small, 300.0, 200.0, ids={"top": 3, "front": 4})
    np.testing.assert_allclose(_page_sizes_pt(small), [(300 * PT_PER_MM, 300 * PT_PER_MM)] * 2)
    ((x0, y0, x1, y1), _) = _tag_square_pt(small)
    assert (x1 - x0) / PT_PER_MM == pytest.approx(200.0, abs=1e-4)


def test_printed_page_raster_detects_the_tag_upright():
    px_per_mm = 2.0
    for face, marker_id in [("front", 24), ("top", 23)]:
        fig = face_figure(face, marker_id)
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=25.4 * px_per_mm)
        image = cv2.imdecode(np.frombuffer(buf.getvalue(), np.uint8), cv2.IMREAD_GRAYSCALE)
        assert image.shape == (1200, 1200)
        detector = cv2.aruco.ArucoDetector(
            cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11),
            cv2.aruco.DetectorParameters(),
        )
        corners, ids, _ = detector.detectMarkers(image)
        assert ids is not None and ids.ravel().tolist() == [marker_id]
        lo, hi = 75 * px_per_mm - 0.5, 525 * px_per_mm - 0.5
        expected = np.array([[lo, lo], [hi, lo], [hi, hi], [lo, hi]])  # TL, TR, BR, BL upright
        np.testing.assert_allclose(corners[0].reshape(4, 2), expected, atol=0.75)


def test_tag_cells_match_opencv_bitmap():
    cells = tag_cells("DICT_APRILTAG_36h11", 23)
    assert cells.shape == (8, 8)
    assert cells[0].all() and cells[-1].all() and cells[:, 0].all() and cells[:, -1].all()
    assert not cells[1:-1, 1:-1].all()


def test_make_box_files_and_cli(tmp_path, capsys):
    out = tmp_path / "box.parquet"
    m = make_box_files(
        out, tmp_path / "faces.pdf", 500.0, 400.0, "DICT_4X4_50", {"top": 1, "left": 2}
    )
    loaded = load_marker_map(out)
    _assert_maps_equal(loaded, m)
    assert loaded.dictionary == "DICT_4X4_50" and loaded.tag_size_m(1) == pytest.approx(0.4)
    assert len(_page_sizes_pt(tmp_path / "faces.pdf")) == 2

    code = map_main(
        [
            "box",
            "--out",
            str(tmp_path / "cli" / "b.parquet"),
            "--box-size-mm",
            "300",
            "--tag-size-mm",
            "220",
        ]
    )
    assert code == 0
    assert "6 faces, 6 tags" in capsys.readouterr().out
    assert load_marker_map(tmp_path / "cli" / "b.parquet").tag_size_m(21) == pytest.approx(0.22)
    sizes = _page_sizes_pt(tmp_path / "cli" / "b_faces.pdf")
    np.testing.assert_allclose(sizes, [(300 * PT_PER_MM,) * 2] * 6)

    code = map_main(
        ["box", "--out", str(tmp_path / "x.parquet"), "--tag-size-mm", "650", "--no-pdf"]
    )
    assert code == ExitCode.USAGE
    assert "does not fit on a 600 mm face" in capsys.readouterr().err
    assert not (tmp_path / "x.parquet").exists()


@pytest.mark.parametrize(
    ("kwargs", "problem"),
    [
        ({"dictionary_name": "DICT_NOPE"}, "unknown tag dictionary 'DICT_NOPE'"),
        ({"ids": {"top": 5, "front": 5}}, "id 5 is on both the 'top' and 'front' faces"),
        ({"dictionary_name": "DICT_4X4_50", "ids": {"top": 50}}, "outside DICT_4X4_50 (ids 0..49)"),
        ({"box_size_mm": 600000.0, "tag_size_mm": 450000.0}, "sizes are in millimetres"),
    ],
)
def test_box_argument_errors(tmp_path, kwargs, problem):
    with pytest.raises(ConfigError) as info:
        make_box_files(tmp_path / "b.parquet", **kwargs)
    assert problem in info.value.problem


def test_parse_face_ids():
    assert parse_face_ids("bottom=21, back=22") == {"bottom": 21, "back": 22}
    for text, problem in [
        ("side=3", "unknown face 'side'"),
        ("top=x", "cannot read"),
        ("top=1,top=2", "twice"),
    ]:
        with pytest.raises(ConfigError, match=problem):
            parse_face_ids(text)
