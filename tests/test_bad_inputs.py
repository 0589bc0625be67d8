"""Every bad input, through the real `extcal-graph` command: exit code, a message naming the file,
the problem and the fix, and no traceback; or, where the run can go on, a warning plus a failed
gate. The readers' own unit tests cover more variants of each file error (tests/test_markers.py,
tests/test_source_folder.py); docs/reliability.md lists every case and where it is tested."""

from __future__ import annotations

import copy
import json
import re
import shutil
import sys
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import yaml
from omegaconf import OmegaConf

from extcal_graph import cli
from extcal_graph.camera import zed2i_1080p
from extcal_graph.errors import ExitCode
from extcal_graph.markers import box_marker_map, save_marker_map
from extcal_graph.sim import SimConfig, default_rig, simulate_session
from extcal_graph.sources.folder import write_session

MAP = box_marker_map()


def assert_user_error(
    code: int, err: str, out_json: Path, expected: ExitCode, path: Path | None, *phrases: str
) -> None:
    """Exit code, 'error: <file>: <problem>' + 'fix:', the phrases, no traceback, no result."""
    assert code == expected, err
    assert "Traceback" not in err, err
    assert err.startswith("error: "), err
    if path is not None:
        assert f"error: {path}" in err, err
    assert "\n  fix: " in err, err
    for phrase in phrases:
        assert phrase in err, err
    assert not out_json.parent.exists() or not any(out_json.parent.iterdir())  # no tmp either


# ----------------------------------------------------------------------------- a session


@pytest.fixture(scope="module")
def base_session(tmp_path_factory, box_map) -> Path:
    """2 cameras x 3 frames at 960x540 with depth and confidence, in the open folder format."""
    root = tmp_path_factory.mktemp("base") / "session"
    rig = default_rig(box_map, 2, seed=3, intrinsics=zed2i_1080p().scaled(0.5))
    session = simulate_session(box_map, rig, SimConfig(n_frames=3, seed=3))
    write_session(root, session.streams)
    return root


@pytest.fixture
def session(base_session: Path, tmp_path: Path) -> Path:
    dst = tmp_path / "session"
    shutil.copytree(base_session, dst)
    return dst


def folder_args(session: Path) -> tuple[str, ...]:
    # half resolution, 3 frames: sigmas of ~3-4 mm, so the sigma gates are widened to pass
    return ("source=folder", f"source.path={session}", "gates.max_sigma_trans_mm=10",
            "gates.max_sigma_rot_deg=0.3")  # fmt: skip


def test_the_unmodified_session_calibrates(session, tmp_path, capsys, run_cli):
    code, out, err, result = run_cli(tmp_path, *folder_args(session), capsys=capsys)
    assert code == 0, err
    doc = json.loads(result.read_text())
    assert doc["all_passed"] and set(doc["cameras"]) == {"cam0", "cam1"}


# ----------------------------------------------------------------------------- marker map


def _good_map(tmp_path: Path, box_map) -> Path:
    path = tmp_path / "map.parquet"
    save_marker_map(box_map, path)
    return path


def test_truncated_parquet(tmp_path, capsys, run_cli, box_map):
    good = _good_map(tmp_path, box_map)
    bad = tmp_path / "cut.parquet"
    bad.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    code, _, err, out = run_cli(tmp_path, f"markers.path={bad}", capsys=capsys)
    assert_user_error(code, err, out, ExitCode.INPUT, bad, "truncated parquet", "export it again")


def test_corrupt_parquet_footer(tmp_path, capsys, run_cli, box_map):
    data = bytearray(_good_map(tmp_path, box_map).read_bytes())
    footer_len = int.from_bytes(data[-8:-4], "little")
    data[-8 - footer_len : -8] = b"\xff" * footer_len
    bad = tmp_path / "corrupt.parquet"
    bad.write_bytes(bytes(data))
    code, _, err, out = run_cli(tmp_path, f"markers.path={bad}", capsys=capsys)
    assert_user_error(code, err, out, ExitCode.INPUT, bad, "corrupt parquet")


def test_parquet_wrong_column_type(tmp_path, capsys, run_cli, box_map):
    table = pq.read_table(_good_map(tmp_path, box_map))
    table = table.set_column(
        table.schema.get_field_index("name"), "name", pa.array(range(table.num_rows))
    )
    bad = tmp_path / "types.parquet"
    pq.write_table(table, bad)
    code, _, err, out = run_cli(tmp_path, f"markers.path={bad}", capsys=capsys)
    assert_user_error(code, err, out, ExitCode.INPUT, bad, "column `name` has type int64")


def test_marker_map_in_millimetres(tmp_path, capsys, run_cli, box_map):
    table = pq.read_table(_good_map(tmp_path, box_map))
    i = table.schema.get_field_index("corners")
    mm = [(np.array(c) * 1000.0).tolist() for c in table.column("corners").to_pylist()]
    table = table.set_column(i, "corners", pa.array(mm, table.schema.field(i).type))
    bad = tmp_path / "mm.parquet"
    pq.write_table(table, bad)
    code, _, err, out = run_cli(tmp_path, f"markers.path={bad}", capsys=capsys)
    assert_user_error(code, err, out, ExitCode.INPUT, bad, "millimetres", "divide by 1000")


def test_marker_map_face_name_not_utf8(tmp_path, capsys, run_cli, box_map):
    """Issue 17 item 9: a face name with invalid UTF-8 was a UnicodeDecodeError traceback."""
    table = pq.read_table(_good_map(tmp_path, box_map))
    names = [n.encode() for n in table.column("name").to_pylist()]
    names[1] = b"\xfeback"
    offsets = np.cumsum([0] + [len(n) for n in names]).astype(np.int32)
    bufs = [None, pa.py_buffer(offsets.tobytes()), pa.py_buffer(b"".join(names))]
    table = table.set_column(0, "name", pa.Array.from_buffers(pa.string(), len(names), bufs))
    bad = tmp_path / "utf8.parquet"
    pq.write_table(table.replace_schema_metadata({}), bad)
    code, _, err, out = run_cli(tmp_path, f"markers.path={bad}", capsys=capsys)
    assert_user_error(code, err, out, ExitCode.INPUT, bad, "row 1: the `name` value", "UTF-8")


def test_marker_map_bit_flip_is_refused(tmp_path, capsys, run_cli, box_map):
    """Issue 17 item 9: a flipped bit in the ids' page (main loaded id 3 as another id)."""
    good = _good_map(tmp_path, box_map)
    chunk = pq.ParquetFile(good).metadata.row_group(0).column(1)  # ids
    data = bytearray(good.read_bytes())
    data[
        (chunk.dictionary_page_offset or chunk.data_page_offset) + chunk.total_compressed_size - 1
    ] ^= 1
    bad = tmp_path / "flipped.parquet"
    bad.write_bytes(bytes(data))
    code, _, err, out = run_cli(tmp_path, f"markers.path={bad}", capsys=capsys)
    assert_user_error(code, err, out, ExitCode.INPUT, bad, "CRC checksum", "damaged")


def test_marker_map_id_outside_the_dictionary(tmp_path, capsys, run_cli, box_map):
    """Issue 17 item 9: id 134217752 was accepted for 36h11 (587 ids); checked against
    detect.dictionary before any frame is read."""
    table = pq.read_table(_good_map(tmp_path, box_map)).replace_schema_metadata({})
    ids = table.column("ids").to_pylist()
    ids[0] = [134217752]
    table = table.set_column(1, "ids", pa.array(ids, pa.list_(pa.int64())))
    bad = tmp_path / "ids.parquet"
    pq.write_table(table, bad)
    code, _, err, out = run_cli(tmp_path, f"markers.path={bad}", capsys=capsys)
    assert_user_error(code, err, out, ExitCode.INPUT, bad, "tag id 134217752",
                      "does not exist in DICT_APRILTAG_36h11 (detect.dictionary=")  # fmt: skip


# ----------------------------------------------------------------------------- missing files


def test_missing_session_folder(tmp_path, capsys, run_cli):
    missing = tmp_path / "no_such_session"
    code, _, err, out = run_cli(tmp_path, *folder_args(missing), capsys=capsys)
    assert_user_error(code, err, out, ExitCode.INPUT, missing, "does not exist")


def test_missing_camera_json(session, tmp_path, capsys, run_cli):
    (session / "cam1" / "camera.json").unlink()
    code, _, err, out = run_cli(tmp_path, *folder_args(session), capsys=capsys)
    assert_user_error(
        code, err, out, ExitCode.INPUT, session / "cam1" / "camera.json", "missing file"
    )


def test_missing_image_listed_in_frames_csv(session, tmp_path, capsys, run_cli):
    (session / "cam0" / "image" / "000002.png").unlink()
    code, _, err, out = run_cli(tmp_path, *folder_args(session), capsys=capsys)
    assert_user_error(
        code, err, out, ExitCode.INPUT, session / "cam0" / "image", "000002.png", "are missing"
    )


# ----------------------------------------------------------------------------- truncated files


def test_truncated_png_fails_mid_run_naming_the_file(session, tmp_path, capsys, run_cli):
    png = session / "cam1" / "image" / "000001.png"
    png.write_bytes(png.read_bytes()[:2000])
    code, _, err, out = run_cli(tmp_path, *folder_args(session), capsys=capsys)
    assert_user_error(code, err, out, ExitCode.INPUT, png, "truncated or corrupt PNG", "re-export")


def test_truncated_depth_npy(session, tmp_path, capsys, run_cli):
    npy = session / "cam0" / "depth" / "000000.npy"
    npy.write_bytes(npy.read_bytes()[:5000])
    code, _, err, out = run_cli(tmp_path, *folder_args(session), capsys=capsys)
    assert_user_error(code, err, out, ExitCode.INPUT, npy, "truncated")


# ----------------------------------------------------------------------------- camera.json


def _edit_camera_json(session: Path, camera: str, **changes) -> Path:
    path = session / camera / "camera.json"
    doc = json.loads(path.read_text())
    doc.update(changes)
    path.write_text(json.dumps(doc))  # json writes NaN as the NaN literal Python reads back
    return path


def test_image_size_disagrees_with_camera_json(session, tmp_path, capsys, run_cli):
    full = zed2i_1080p()  # camera.json of 1080p, images recorded at 960x540
    _edit_camera_json(session, "cam0", **{k: v for k, v in full.to_json().items()})
    code, _, err, out = run_cli(tmp_path, *folder_args(session), capsys=capsys)
    png = session / "cam0" / "image" / "000000.png"
    assert_user_error(
        code, err, out, ExitCode.INPUT, png, "image is 960x540 but camera.json says 1920x1080"
    )


@pytest.mark.parametrize(
    ("changes", "phrase"),
    [({"fx": float("nan")}, "fx = nan is not a finite number"),
     ({"fy": -533.0}, "fy = -533.0 is not positive"),
     ({"fx": 0.55}, "looks like normalised intrinsics")],
)  # fmt: skip
def test_bad_intrinsics(session, tmp_path, capsys, changes, phrase, run_cli):
    path = _edit_camera_json(session, "cam1", **changes)
    code, _, err, out = run_cli(tmp_path, *folder_args(session), capsys=capsys)
    assert_user_error(code, err, out, ExitCode.INPUT, path, phrase)


# ----------------------------------------------------------------------------- frames.csv


def _rows(session: Path, camera: str) -> list[str]:
    return (session / camera / "frames.csv").read_text().splitlines()


def _write_rows(session: Path, camera: str, rows: list[str]) -> Path:
    path = session / camera / "frames.csv"
    path.write_text("\n".join(rows) + "\n")
    return path


def test_frames_csv_duplicate_index(session, tmp_path, capsys, run_cli):
    rows = _rows(session, "cam0")
    path = _write_rows(session, "cam0", [*rows, rows[-1]])
    code, _, err, out = run_cli(tmp_path, *folder_args(session), capsys=capsys)
    assert_user_error(code, err, out, ExitCode.INPUT, path, "duplicate index: index 2")


def test_frames_csv_timestamps_going_backwards(session, tmp_path, capsys, run_cli):
    rows = _rows(session, "cam1")
    i2, t2 = rows[3].split(",")
    t1 = rows[2].split(",")[1]
    path = _write_rows(session, "cam1", [*rows[:3], f"{i2},{int(t1) - 1000}"])
    assert int(t2) > int(t1)
    code, _, err, out = run_cli(tmp_path, *folder_args(session), capsys=capsys)
    assert_user_error(code, err, out, ExitCode.INPUT, path, "timestamps not increasing", "line 4")


def test_frames_csv_gap_is_a_warning_and_the_run_goes_on(session, tmp_path, capsys, run_cli):
    rows = _rows(session, "cam0")
    _write_rows(session, "cam0", [rows[0], rows[1], rows[3]])  # frame 1 dropped
    code, out, err, result = run_cli(tmp_path, *folder_args(session), capsys=capsys)
    assert code == ExitCode.OK, err
    assert "index has 1 gap(s), 1 frame(s) missing: 0 -> 2" in out
    doc = json.loads(result.read_text())
    assert doc["inputs"]["frames"] == {"cam0": 2, "cam1": 3}


# ----------------------------------------------------------------------------- depth, confidence


def test_depth_in_millimetres(session, tmp_path, capsys, run_cli):
    npy = session / "cam1" / "depth" / "000002.npy"
    np.save(npy, np.load(npy) * np.float32(1000.0))
    code, _, err, out = run_cli(tmp_path, *folder_args(session), capsys=capsys)
    assert_user_error(
        code, err, out, ExitCode.INPUT, npy, "looks like millimetres", "sl.UNIT.METER"
    )


@pytest.mark.parametrize(
    ("transform", "phrase"),
    [(lambda c: (c - 1.0) / 99.0, "looks like a 0..1 map"),
     (lambda c: c * 2.55, "looks like an 8-bit 0..255 image")],
)  # fmt: skip
def test_confidence_with_the_wrong_range(session, tmp_path, capsys, transform, phrase, run_cli):
    npy = session / "cam0" / "confidence" / "000001.npy"
    conf = np.load(npy)
    conf[0, 0] = 100.0  # the full ZED range, so the rescaled map spans the other convention's
    np.save(npy, transform(conf).astype(np.float32))
    code, _, err, out = run_cli(tmp_path, *folder_args(session), capsys=capsys)
    assert_user_error(code, err, out, ExitCode.INPUT, npy, "expected the ZED convention", phrase)


# ----------------------------------------------------------------------------- no detections


def _blank_images(session: Path, camera: str) -> None:
    import cv2

    for png in sorted((session / camera / "image").glob("*.png")):
        img = cv2.imread(str(png), cv2.IMREAD_UNCHANGED)
        cv2.imwrite(str(png), np.full_like(img, 128))


def test_recording_with_zero_detections(session, tmp_path, capsys, run_cli):
    _blank_images(session, "cam0")
    _blank_images(session, "cam1")
    code, _, err, out = run_cli(tmp_path, *folder_args(session), capsys=capsys)
    assert_user_error(
        code, err, out, ExitCode.NO_DATA, None,
        "no tag of DICT_APRILTAG_36h11 was detected", "cam0 (", "dictionary",
    )  # fmt: skip


def test_one_camera_without_detections_fails_its_gate_the_other_passes(
    session, tmp_path, capsys, run_cli
):
    _blank_images(session, "cam1")
    code, out, err, result = run_cli(tmp_path, *folder_args(session), capsys=capsys)
    assert code == ExitCode.GATE_FAILED, err
    assert "Traceback" not in err
    cams = json.loads(result.read_text())["cameras"]
    assert cams["cam0"]["gates"]["passed"]
    assert not cams["cam1"]["gates"]["passed"]
    assert any(
        "no tag of the marker map was detected" in r for r in cams["cam1"]["gates"]["failed"]
    )
    assert "FAIL" in out


def test_tags_from_another_dictionary(tmp_path, capsys, run_cli, box_map):
    root = tmp_path / "session4x4"
    rig = default_rig(box_map, 1, seed=5, intrinsics=zed2i_1080p().scaled(0.5))
    cfg = SimConfig(n_frames=2, seed=5, dictionary="DICT_4X4_50", with_depth=False)
    write_session(root, simulate_session(box_map, rig, cfg).streams)
    code, _, err, out = run_cli(tmp_path, *folder_args(root), capsys=capsys)
    assert_user_error(
        code, err, out, ExitCode.NO_DATA, None,
        "no tag of DICT_APRILTAG_36h11 was detected", "set detect.dictionary=DICT_4X4_1000",
    )  # fmt: skip
    # the same recording with the right dictionary calibrates
    code, _, err, out = run_cli(
        tmp_path, *folder_args(root), "detect.dictionary=DICT_4X4_50", capsys=capsys
    )
    assert code in (ExitCode.OK, ExitCode.GATE_FAILED), err
    assert out.exists()


def test_unknown_dictionary_is_a_usage_error(session, tmp_path, capsys, run_cli):
    # the configuration is checked before any frame is read: nothing is written
    code, _, err, out = run_cli(
        tmp_path, *folder_args(session), "detect.dictionary=DICT_APRILTAG_36h12", capsys=capsys
    )
    assert_user_error(code, err, out, ExitCode.USAGE, None, "is not an OpenCV dictionary")


# ----------------------------------------------------------------------------- output paths
# issue 17 items 1 and 7: refused before any frame is read (exit 2), nothing written or changed


def _assert_refused(code, err, *phrases):
    assert code == ExitCode.USAGE, err
    assert "Traceback" not in err and err.startswith("error: ") and "\n  fix: " in err, err
    for phrase in phrases:
        assert phrase in err, err
    assert "reading + detecting" not in err  # before any heavy work


def test_output_over_the_marker_map_is_refused(session, tmp_path, capsys, run_cli, box_map):
    mp = _good_map(tmp_path, box_map)
    before = mp.read_bytes()
    args = (*folder_args(session), f"markers.path={mp}", f"output.json={mp}")
    code, _, err, _ = run_cli(tmp_path, *args, capsys=capsys)
    _assert_refused(code, err, f"would overwrite the input {mp}", "output.json=")
    assert mp.read_bytes() == before


@pytest.mark.parametrize("where", ["session", "cam0", "cam0/image"])
def test_output_inside_the_recording_is_refused(session, tmp_path, capsys, run_cli, where):
    listing = sorted(p.relative_to(session) for p in session.rglob("*"))
    out = session / where / "result.json"
    code, _, err, _ = run_cli(
        tmp_path, *folder_args(session), "output.json=" + str(out), capsys=capsys
    )
    _assert_refused(code, err, "inside the input", str(session))
    assert sorted(p.relative_to(session) for p in session.rglob("*")) == listing


def test_output_json_an_existing_folder(session, tmp_path, capsys, run_cli):
    folder = tmp_path / "results"
    folder.mkdir()
    code, _, err, _ = run_cli(
        tmp_path, *folder_args(session), "output.json=" + str(folder), capsys=capsys
    )
    _assert_refused(code, err, "is an existing folder", f"output.json={folder / 'result.json'}")
    assert not any(folder.iterdir()) and not (tmp_path / "cloud.ply").exists()


def test_output_json_under_a_regular_file(session, tmp_path, capsys, run_cli):
    blocker = tmp_path / "notes.txt"
    blocker.write_text("x")
    out = blocker / "sub" / "result.json"
    code, _, err, _ = run_cli(tmp_path, *folder_args(session), f"output.json={out}", capsys=capsys)
    _assert_refused(code, err, f"{blocker} is a file")
    assert blocker.read_text() == "x"


def test_output_json_on_a_read_only_filesystem(session, tmp_path, capsys, run_cli):
    # sysfs refuses new files even to root (EACCES; a read-only mount's EROFS takes the same path)
    ro = Path("/sys/kernel")
    code, _, err, _ = run_cli(
        tmp_path, *folder_args(session), "output.json=" + str(ro / "x" / "r.json"), capsys=capsys
    )
    _assert_refused(code, err, "cannot write in /sys/kernel (Permission denied)", "writable folder")


# ----------------------------------------------------------------------------- run checks
# issue 17 items 3, 4, 5 (extcal_graph/checks.py): silent wrong results made visible


def _bumped_session(root: Path, shift_mm: float, turn_deg: float, n_before=4, n_after=4) -> Path:
    """2 cameras; the box is bumped (shift_mm along x, turn_deg about the vertical) after frame
    n_before - 1: frames n_before.. see the moved box (the cameras see the inverse motion)."""
    import dataclasses

    from extcal_graph.geometry import invert_pose, make_pose
    from extcal_graph.sources.base import InMemoryStream

    rig = default_rig(MAP, 2, seed=3, intrinsics=zed2i_1080p().scaled(0.5))
    a = np.radians(turn_deg)
    bump = make_pose(
        np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]]),
        np.array([shift_mm / 1e3, 0.0, 0.0]),
    )  # world_from_world': the object's motion (the box's up axis is the map's z)
    moved = dataclasses.replace(rig, cameras=[
        dataclasses.replace(c, world_from_cam=invert_pose(bump) @ c.world_from_cam)
        for c in rig.cameras])  # fmt: skip
    before = simulate_session(MAP, rig, SimConfig(n_frames=n_before, seed=3))
    after = simulate_session(MAP, moved, SimConfig(n_frames=n_after, seed=4))
    streams = []
    for s0, s1 in zip(before.streams, after.streams, strict=True):
        f0 = list(s0.frames())
        f1 = [dataclasses.replace(f, index=f.index + len(f0),
                                  timestamp_ns=f.timestamp_ns + len(f0) * 33_333_333)
              for f in s1.frames()]  # fmt: skip
        streams.append(InMemoryStream(s0.name, s0.intrinsics, f0 + f1, s0.serial))
    write_session(root, streams)
    return root


@pytest.mark.parametrize(("shift_mm", "turn_deg"), [(10.0, 1.0), (4.0, 0.3)])
def test_object_bumped_mid_recording_fails_with_the_frame(
    tmp_path, capsys, run_cli, shift_mm, turn_deg
):
    root = _bumped_session(tmp_path / "bumped", shift_mm, turn_deg)
    code, out, err, result = run_cli(tmp_path, *folder_args(root), capsys=capsys)
    assert code == ExitCode.GATE_FAILED, err
    assert "Traceback" not in err
    doc = json.loads(result.read_text())
    moved = [c for c in doc["checks"] if c["kind"] == "object_moved"]
    assert {c["cameras"][0] for c in moved} == {"cam0", "cam1"}
    for c in moved:
        assert c["frame"] == 4 and c["fails_gate"]
        assert "moved at about frame 4" in c["message"] and "collect.max_frames=4" in c["message"]
        assert c["values"]["sigmas"] > 3
        cam = doc["cameras"][c["cameras"][0]]
        assert not cam["gates"]["passed"] and c["message"] in cam["gates"]["failed"]
    assert "moved at about frame 4" in out + err and not doc["all_passed"]  # logged too
    # the advice works: the frames before the bump calibrate and pass
    code, _, err, result = run_cli(
        tmp_path, *folder_args(root), "collect.max_frames=4", capsys=capsys
    )
    assert code == ExitCode.OK, err
    assert not json.loads(result.read_text())["checks"]


def test_a_still_object_passes_the_stillness_check(tmp_path, capsys, run_cli):
    root = _bumped_session(tmp_path / "still", 0.0, 0.0)
    code, _, err, result = run_cli(tmp_path, *folder_args(root), capsys=capsys)
    assert code == ExitCode.OK, err
    assert json.loads(result.read_text())["checks"] == []


def test_cameras_that_are_copies_of_one_recording_are_a_warning(session, tmp_path, capsys, run_cli):
    for name, serial in (("cam1", "40000001"), ("cam2", "40000002")):
        shutil.rmtree(session / name, ignore_errors=True)
        shutil.copytree(session / "cam0", session / name)
        _edit_camera_json(session, name, serial=serial)
    code, out, err, result = run_cli(tmp_path, *folder_args(session), capsys=capsys)
    assert "Traceback" not in err
    doc = json.loads(result.read_text())
    same = [c for c in doc["checks"] if c["kind"] == "identical_cameras"]
    assert sorted(tuple(c["cameras"]) for c in same) == [("cam0", "cam1"), ("cam0", "cam2"),
                                                         ("cam1", "cam2")]  # fmt: skip
    for c in same:
        assert c["values"]["identical_images"] and c["values"]["translation_mm"] < 0.01
        assert "is one recording listed twice" in c["message"] and not c["fails_gate"]
        assert c["message"] in out + err
        assert f"warning: {c['message']}" in out  # under the summary table
    assert "identical images" in (result.parent / "report.html").read_text()


@pytest.mark.parametrize("value", [np.nan, 0.0, -1.0, np.inf])
def test_depth_without_one_valid_value_is_a_warning(session, tmp_path, capsys, run_cli, value):
    for f in (session / "cam1" / "depth").glob("*.npy"):
        d = np.load(f)
        np.save(f, np.full_like(d, value))
    code, out, err, result = run_cli(tmp_path, *folder_args(session), capsys=capsys)
    assert code in (ExitCode.OK, ExitCode.GATE_FAILED), err
    assert "Traceback" not in err
    doc = json.loads(result.read_text())
    found = [c for c in doc["checks"] if c["kind"] == "no_valid_depth"]
    assert [c["cameras"] for c in found] == [["cam1"]]
    assert "not one depth value on the tags is usable" in found[0]["message"]
    assert found[0]["message"] in out + err
    assert doc["cameras"]["cam1"]["counts"]["depth_samples"] == 0
    assert doc["cameras"]["cam0"]["counts"]["depth_samples"] > 0


# ----------------------------------------------------------------------------- config values
# issue 17 item 6: typed and in range before any frame is read (exit 2, the key named)


@pytest.mark.parametrize(
    ("override", "phrase"),
    [
        ("gates.max_sigma_rot_deg=abc", "gates.max_sigma_rot_deg='abc' is not a number"),
        ("depth.confidence_threshold=abc", "depth.confidence_threshold='abc' is not a number"),
        ("collect.frame_stride=0", "collect.frame_stride=0 must be >= 1"),
        ("collect.max_frames=0", "collect.max_frames=0 must be >= 1"),
        ("collect.max_frames=-1", "collect.max_frames=-1 must be >= 1"),
        ("gates.max_sigma_trans_mm=-1", "gates.max_sigma_trans_mm=-1 must be > 0"),
        ("depth.grid_n=0", "depth.grid_n=0 must be >= 1"),
        ("depth.grid_n=-3", "depth.grid_n=-3 must be >= 1"),
        ("collect.frame_stride=1.5", "collect.frame_stride=1.5 is not a whole number"),
        ("depth.confidence_threshold=101", "depth.confidence_threshold=101 must be <= 100"),
        ("gates.max_depth_rmse_m=nan", "gates.max_depth_rmse_m=nan is not finite"),
        ("output.html=maybe", "output.html='maybe' is not true or false"),
    ],
)
def test_bad_config_values_are_usage_errors(session, tmp_path, capsys, run_cli, override, phrase):
    code, out, err, result = run_cli(tmp_path, *folder_args(session), override, capsys=capsys)
    assert_user_error(code, err, result, ExitCode.USAGE, None, phrase, "e.g. ")
    assert "reading + detecting" not in out + err  # before any heavy work


def test_bad_config_value_under_multirun(session, tmp_path, capsys):
    """-m: each job reports the usage error, no ZeroDivisionError traceback."""
    saved = sys.argv
    sweep = f"hydra.sweep.dir={tmp_path / 'sweep'}"
    sys.argv = ["extcal-graph", "-m", *folder_args(session), "collect.frame_stride=0,-2", sweep,
                f"output.json={tmp_path / 'o.json'}"]  # fmt: skip
    try:
        cli.main()
    except SystemExit:
        pass
    finally:
        sys.argv = saved
    err = capsys.readouterr().err
    assert "Traceback" not in err and "ZeroDivisionError" not in err
    assert "collect.frame_stride=0 must be >= 1" in err
    assert "collect.frame_stride=-2 must be >= 1" in err


def test_camera_folder_name_not_utf8(session, tmp_path, capsys, run_cli):
    """issue 17 item 8: was result.json + cloud.ply written, then a report traceback."""
    import os

    os.rename(os.fsencode(session / "cam1"), os.fsencode(session) + b"/cam\xff1")
    code, _, err, out = run_cli(tmp_path, *folder_args(session), capsys=capsys)
    assert_user_error(code, err, out, ExitCode.INPUT, None, "cam\\xff1",
                      "is not valid UTF-8", "rename the folder")  # fmt: skip


def test_second_run_into_one_folder_owns_its_figures(tmp_path, capsys, run_cli):
    """issue 17 item 12: a 2-camera run after a 3-camera run into the same output folder: no
    depth_cam2 / overlay_cam2 left from the first."""
    roots = {}
    for n in (3, 2):
        roots[n] = tmp_path / f"s{n}"
        rig = default_rig(MAP, n, seed=3, intrinsics=zed2i_1080p().scaled(0.5))
        write_session(roots[n], simulate_session(MAP, rig, SimConfig(n_frames=2, seed=3)).streams)
    out = tmp_path / "same" / "result.json"
    figures = out.parent / "figures"
    run_cli(tmp_path, *folder_args(roots[3]), "output.json=" + str(out), capsys=capsys)
    assert (figures / "overlay_cam2.png").exists()
    code, _, err, _ = run_cli(
        tmp_path, *folder_args(roots[2]), "output.json=" + str(out), capsys=capsys
    )
    assert code in (ExitCode.OK, ExitCode.GATE_FAILED), err
    names = sorted(p.name for p in figures.iterdir())
    assert not [n for n in names if "cam2" in n], names
    assert "overlay_cam1.png" in names and "depth_cam0.png" in names
    page = (out.parent / "report.html").read_text()
    assert all(f"figures/{n}" in page for n in names)  # every file left is one the page shows


@pytest.mark.parametrize(
    ("argv", "phrase", "fixed"),
    [
        (["source.path=/tmp/my", "session", "gates.min_tags=2"], "was cut at a space",
         "source.path=/tmp/my session"),
        (["source.path=/tmp/it's"], "cannot be parsed", "source.path=/tmp/it's"),
        (["-m", "source.path=/tmp/a(b"], "cannot be parsed", "source.path=/tmp/a(b"),
    ],
)  # fmt: skip
def test_unparsable_override_shows_the_quoted_form(tmp_path, capsys, argv, phrase, fixed):
    """issue 17 item 13: was Hydra's LexerNoViableAltException / 'missing EQUAL'."""
    import shlex

    from hydra.core.override_parser.overrides_parser import OverridesParser

    saved = sys.argv
    sys.argv = ["extcal-graph", "source=folder", *argv]
    try:
        with pytest.raises(SystemExit) as exc:
            cli.main()
    finally:
        sys.argv = saved
    err = capsys.readouterr().err
    assert exc.value.code == ExitCode.USAGE and err.startswith("error: ") and phrase in err, err
    assert "Traceback" not in err
    suggestion = shlex.split(err.split("fix: ")[1].split(": ", 1)[1].strip())
    parsed = OverridesParser.create().parse_overrides(suggestion)  # what the shell passes
    assert f"{parsed[0].key_or_group}={parsed[0].value()}" == fixed


# ----------------------------------------------------------------------------- interrupts
# issue 17 item 11: what the message lists is what exists; repeated signals end with 130


def test_more_signals_while_the_run_stops_are_ignored():
    import os
    import signal
    import time

    from extcal_graph.interrupt import Interrupted, signals_as_interrupt

    def send(signum):
        os.kill(os.getpid(), signum)
        for _ in range(40):
            time.sleep(0.005)

    after = []
    with signals_as_interrupt():
        try:
            send(signal.SIGINT)
        except Interrupted as exc:
            assert exc.signal_name == "SIGINT"
            send(signal.SIGINT)  # Ctrl-C again during clean-up, then a TERM: both ignored
            send(signal.SIGTERM)
            after.append("clean-up finished")
    assert after == ["clean-up finished"]


def test_sigint_during_the_report_lists_the_report(session, tmp_path, capsys, run_cli):
    """The report is written whole (signal held); the message then lists it with the JSON."""
    import os
    import signal
    import threading
    import time

    out = tmp_path / "out" / "result.json"
    stop = threading.Event()

    def watch():  # the first figure file appears inside the report's held block
        while not stop.is_set():
            if (out.parent / "figures").exists():
                os.kill(os.getpid(), signal.SIGINT)
                return
            time.sleep(0.001)

    t = threading.Thread(target=watch, daemon=True)
    t.start()
    try:
        code, _, err, _ = run_cli(
            tmp_path, *folder_args(session), "output.json=" + str(out), capsys=capsys
        )
    finally:
        stop.set()
        t.join()
    assert code == ExitCode.INTERRUPTED, err
    assert "interrupted by SIGINT" in err and "Traceback" not in err
    listed = err.split("complete outputs: ")[1].splitlines()[0].split(", ")
    assert str(out.parent / "report.html") in listed and str(out) in listed
    assert (out.parent / "report.html").exists()
    assert not [p for p in out.parent.rglob(".*") if p.is_file()]  # no temporary file


def test_no_camera_with_depth_skips_the_cloud_and_says_so(tmp_path, capsys, run_cli):
    """issue 17 item 14 (cloud): no depth anywhere: no cloud step, a line in the log."""
    root = tmp_path / "nodepth"
    rig = default_rig(MAP, 2, seed=3, intrinsics=zed2i_1080p().scaled(0.5))
    sim = SimConfig(n_frames=3, seed=3, with_depth=False)
    write_session(root, simulate_session(MAP, rig, sim).streams)
    code, out, err, result = run_cli(tmp_path, *folder_args(root), capsys=capsys)
    assert code in (ExitCode.OK, ExitCode.GATE_FAILED), err
    assert "point cloud skipped: no camera has depth" in out + err
    assert "fusing the point cloud" not in out + err
    cloud = json.loads(result.read_text())["cloud"]
    assert cloud["n_points"] == 0 and "skipped" in cloud["consistency"]["reason"]
    assert cloud["skipped"] == {"cam0": "no depth map", "cam1": "no depth map"}
    assert not (result.parent / "cloud.ply").exists()


@pytest.mark.parametrize(
    ("changes", "phrase"),
    [
        ({"width": 10**9, "height": 10**9}, "width = 1000000000 is implausibly large"),
        ({"fx": 1e308}, "fx = 1e+308 is implausibly large for a 960x540 image"),
    ],
)
def test_camera_json_implausible_sizes_name_the_right_key(
    session, tmp_path, capsys, run_cli, changes, phrase
):
    """issue 17 item 13: width = height = 1e9 blamed fx; fx = 1e308 failed later as PnP."""
    path = _edit_camera_json(session, "cam0", **changes)
    code, _, err, out = run_cli(tmp_path, *folder_args(session), capsys=capsys)
    assert_user_error(code, err, out, ExitCode.INPUT, path, phrase, "in pixels")


def test_the_maps_dictionary_is_used_unless_the_user_sets_one(tmp_path, capsys, run_cli):
    """issue 17 item 14: a map recording DICT_4X4_50 with 4x4 prints: detected without
    detect.dictionary; an explicit detect.dictionary still wins (and is warned about)."""
    import dataclasses

    mm = dataclasses.replace(MAP, dictionary="DICT_4X4_50")
    mp = tmp_path / "map4x4.parquet"
    save_marker_map(mm, mp)
    root = tmp_path / "s4x4"
    rig = default_rig(MAP, 2, seed=3, intrinsics=zed2i_1080p().scaled(0.5))
    write_session(root, simulate_session(mm, rig, SimConfig(n_frames=2, seed=3)).streams)
    code, out, err, result = run_cli(
        tmp_path, *folder_args(root), f"markers.path={mp}", capsys=capsys
    )
    assert code == ExitCode.OK, err
    assert "detecting DICT_4X4_50 tags, the marker map's dictionary" in out + err
    assert set(json.loads(result.read_text())["cameras"]) == {"cam0", "cam1"}
    code, out, err, _ = run_cli(tmp_path, *folder_args(root), f"markers.path={mp}",
                                "detect.dictionary=DICT_APRILTAG_36h11", capsys=capsys)  # fmt: skip
    assert code == ExitCode.NO_DATA and "differs from the marker map's DICT_4X4_50" in out + err


# ----------------------------------------------------------------------------- ROS 2 bags


def _small_wrapper_bag(path: Path, **faults) -> Path:
    """A zed-ros2-wrapper MCAP bag built with rosbags' typestore (tests/public_fixtures.py)."""
    from public_fixtures import CameraInfoSpec, WrapperFrame, wrapper_bag

    rng = np.random.default_rng(5)
    frames = [WrapperFrame(1_734_000_000_000_000_000 + k * 33_366_700,
                           rng.integers(0, 256, (48, 64, 3), dtype=np.uint8),
                           np.full((48, 64), 2.0, np.float32)) for k in range(2)]  # fmt: skip
    K = np.array([[60.0, 0, 31.5], [0, 60.0, 23.5], [0, 0, 1]])
    info = CameraInfoSpec(64, 48, K, np.zeros(5), np.eye(3), np.hstack([K, np.zeros((3, 1))]))
    return wrapper_bag(path, frames, info, **faults)


def test_ros2_bag_camera_without_its_image_topic(tmp_path, capsys, run_cli):
    """Issue 17 item 2: cam1's image not recorded (its camera_info and depth are): on main cam1
    vanished and cam0 was renamed after the bag, exit 0."""
    bag = _small_wrapper_bag(tmp_path / "rig_bag", prefix=["/cam0/zed_node/", "/cam1/zed_node/"],
                             skip_topics=["/cam1/zed_node/rgb/color/rect/image"])  # fmt: skip
    code, _, err, out = run_cli(tmp_path, "source=rosbag2", f"source.path={bag}", capsys=capsys)
    assert_user_error(code, err, out, ExitCode.INPUT, bag, "camera cam1 (/cam1/zed_node/)",
                      "but no image topic", "source.topics.image=/cam0/zed_node/")  # fmt: skip


def test_ros2_image_labelled_rgb8_holding_mono8_data(tmp_path, capsys, run_cli):
    """Issue 17 item 10: on main a ValueError "cannot reshape" traceback."""
    bag = _small_wrapper_bag(tmp_path / "bag", grey_data_labelled="rgb8")
    code, _, err, out = run_cli(tmp_path, "source=rosbag2", f"source.path={bag}", capsys=capsys)
    where = "/zed/zed_node/rgb/color/rect/image, message 0 (stamp 1734000000000000000 ns)"
    assert_user_error(code, err, out, ExitCode.INPUT, bag, where,
                      "encoding 'rgb8' needs 192 bytes a row", "fix the publisher's")  # fmt: skip


@pytest.mark.parametrize("fault", ["moved_object", "identical_cameras"])
def test_false_accept_sweep_flags_the_new_faults(fault):
    """scripts/false_accept.py's new faults on 3 rigs (fast simulator): every camera with the
    fault is failed (moved object) or named by a warning (identical cameras); none passes
    silently. The 200-rig figures are in docs/reliability.md."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(
        "false_accept_t", Path(__file__).resolve().parents[1] / "scripts" / "false_accept.py"
    )
    fa = importlib.util.module_from_spec(spec)
    sys.modules["false_accept_t"] = fa
    spec.loader.exec_module(fa)
    rows = fa.sweep([fault], rigs=3, first_seed=300)
    s = fa.summarise(rows)[fault]
    assert s["crashes"] == 0 and s["false_accepts"] == 0
    faulty = [r for r in rows if r["faulty"]]
    assert len(faulty) == (12 if fault == "moved_object" else 3)
    if fault == "moved_object":
        assert all(not r["passed"] and any("moved at about frame 5" in x for x in r["reasons"])
                   for r in faulty)  # fmt: skip
    else:
        assert all(r["flagged"] and r["exceeds_gates"] for r in faulty)
        assert not any(r["flagged"] for r in rows if r["camera"] not in ("cam0", "cam1"))


# ----------------------------------------------------------------------------- detections


def test_detections_parquet_with_zero_rows(tmp_path, capsys, run_cli):
    """Issue 17 item 13: got the focus/darkness advice of image sources."""
    from extcal_graph.observations.detections import write_detections_parquet

    empty = write_detections_parquet(tmp_path / "in" / "det.parquet", [])
    code, _, err, out = run_cli(tmp_path, "source=detections", f"source.path={empty}",
                                capsys=capsys)  # fmt: skip
    assert_user_error(code, err, out, ExitCode.NO_DATA, empty, "0 rows", "tag family")
    assert "focus" not in err and "dark" not in err


def test_detections_bag_corners_image_values(tmp_path, capsys, run_cli):
    """source.corners_image: a value other than auto/raw/rectified, or a forced model with a
    cameras.yaml, is a usage error (exit 2) naming the key."""
    from public_fixtures import CameraInfoSpec, DetectorCamera, detection_bag

    K = np.array([[500.0, 0, 319.5], [0, 500.0, 239.5], [0, 0, 1]])
    info = CameraInfoSpec(640, 480, K, np.zeros(5), np.eye(3), np.hstack([K, np.zeros((3, 1))]))
    tags = [(3, np.array([[300.0, 200], [340, 200], [340, 240], [300, 240]]))]
    cam = DetectorCamera("/cam0/tags", "/cam0/camera_info", info, [(10**18, tags)])
    bag = detection_bag(tmp_path / "in" / "tags", [cam], "apriltag_detector")
    base = ("source=detections", f"source.path={bag}")
    code, _, err, out = run_cli(tmp_path, *base, "source.corners_image=rect", capsys=capsys)
    assert_user_error(code, err, out, ExitCode.USAGE, None, "source.corners_image=rect is not "
                      "one of auto, raw, rectified")  # fmt: skip
    yml = tmp_path / "in" / "cameras.yaml"
    yml.write_text("cam0:\n  camera_model: pinhole\n  intrinsics: [500, 500, 319.5, 239.5]\n"
                   "  distortion_model: none\n  resolution: [640, 480]\n")  # fmt: skip
    code, _, err, out = run_cli(tmp_path, *base, f"source.intrinsics={yml}",
                                "source.corners_image=rectified", capsys=capsys)  # fmt: skip
    assert_user_error(code, err, out, ExitCode.USAGE, None, "but the intrinsics come from")


# ----------------------------------------------------------------------------- messages


_MESSAGE_KEY = re.compile(
    r"(?<![\w./-])(\+{0,2})(source|(?:source|detect|gates|depth|collect|noise|init|solver|output"
    r"|markers|target|ground|graph|validate)(?:\.[a-z_][a-z0-9_]*)+)=([^\s,;:)'\"`]*)"
)


def _keys_named_in_messages() -> dict[tuple[str, str, str], str]:
    """(prefix, key, value) -> where, for every `key=value` in a string literal (f-string parts
    included) of extcal_graph/."""
    import ast

    found: dict[tuple[str, str, str], str] = {}
    root = Path(cli.__file__).resolve().parent
    for f in sorted(root.rglob("*.py")):
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, ast.Constant) and isinstance(node.value, str):
                for m in _MESSAGE_KEY.finditer(node.value):
                    found.setdefault(m.groups(), f"{f.relative_to(root.parent)}:{node.lineno}")
    return found


def _strings_naming(text: str) -> list[str]:
    """String literals of extcal_graph/ (not docstrings) that contain `text` but are not it."""
    import ast

    out = []
    root = Path(cli.__file__).resolve().parent
    for f in sorted(root.rglob("*.py")):
        tree = ast.parse(f.read_text())
        docs = {id(n.body[0].value) for n in ast.walk(tree)
                if isinstance(n, ast.Module | ast.FunctionDef | ast.ClassDef) and n.body
                and isinstance(n.body[0], ast.Expr)}  # fmt: skip
        out += [f"{f.name}:{n.lineno}: {n.value!r}" for n in ast.walk(tree)
                if isinstance(n, ast.Constant) and isinstance(n.value, str) and text in n.value
                and n.value != text and id(n) not in docs]  # fmt: skip
    return out


def test_every_key_a_message_names_is_accepted_by_the_cli():
    """Issue 17 item 13: fixes said `source.kind=zed_sdk` while the CLI takes `source=zed_sdk`,
    and `source.topics.image=...` was refused by Hydra (topics was null). Every `key=value` our
    messages and docstrings name exists in the composed configuration of some source group
    (`+key` / `++key`: its parent does), a literal value composes (bar deliberate bad examples
    of config_checks), and `source=X` names a group. No message says `source.kind=`."""
    from hydra import compose, initialize_config_dir

    found = _keys_named_in_messages()
    assert len(found) > 40, len(found)  # the scan sees the messages
    assert not [w for (_, k, _), w in found.items() if k == "source.kind"]
    assert _strings_naming("source.kind") == []  # in messages (not docstrings, not the lookup)
    groups = sorted(p.stem for p in (Path(cli.conf_dir()) / "source").glob("*.yaml"))
    bad = []
    with initialize_config_dir(config_dir=cli.conf_dir(), version_base="1.3"):
        cfgs = {g: compose(config_name="config", overrides=[f"source={g}"]) for g in groups}
        for (plus, key, value), where in sorted(found.items()):
            if key == "source":
                if value and value not in groups:
                    bad.append(f"{where}: source={value} is not a source group ({groups})")
                continue
            probe = key.rsplit(".", 1)[0] if plus else key
            owners = [
                g for g, c in cfgs.items() if OmegaConf.select(c, probe, default=bad) is not bad
            ]
            if not owners:
                bad.append(f"{where}: {plus}{key}={value or '<value>'} (no such key)")
                continue
            literal = value and not re.search(r"[.<>%{}]|^[A-Z_]+$", value) or value == "0"
            if literal and "config_checks.py" not in where:
                cfg = copy.deepcopy(cfgs[owners[0]])  # struct, typed: as an override would be
                try:
                    OmegaConf.update(cfg, key, yaml.safe_load(value), force_add=bool(plus))
                except Exception as e:  # OmegaConf's key and validation errors alike
                    bad.append(f"{where}: {plus}{key}={value} is refused ({e})")
    assert bad == [], "\n".join(bad)


def _without_root_file_access() -> None:
    """preexec_fn: drop CAP_DAC_OVERRIDE and CAP_DAC_READ_SEARCH from the bounding set, so that
    a command started as root obeys file permissions like any user (prctl PR_CAPBSET_DROP)."""
    import ctypes

    libc = ctypes.CDLL(None, use_errno=True)
    for cap in (1, 2):  # CAP_DAC_OVERRIDE, CAP_DAC_READ_SEARCH
        if libc.prctl(24, cap, 0, 0, 0) != 0:  # PR_CAPBSET_DROP
            raise OSError(ctypes.get_errno(), "prctl(PR_CAPBSET_DROP)")


@pytest.mark.parametrize("what", ["camera folder", "image"])
def test_unreadable_camera_folder_or_image_says_permission_denied(session, tmp_path, what):
    """issue 17 item 8: a camera folder without read permission was a PermissionError traceback
    (exit 1), an image said "re-export as a complete PNG". The command runs as a subprocess;
    as root it first drops the capabilities that bypass file permissions (else chmod cannot
    deny root anything and the test could not fail)."""
    import os
    import subprocess

    target = session / "cam1"
    if what == "image":
        target = sorted((session / "cam1" / "image").glob("*.png"))[0]
    os.chmod(target, 0)
    out = tmp_path / "out" / "result.json"
    args = [*folder_args(session), f"output.json={out}", f"hydra.run.dir={tmp_path / 'hydra'}"]
    try:
        proc = subprocess.run(
            [sys.executable, "-m", "extcal_graph.cli", *args], capture_output=True, text=True,
            timeout=300, preexec_fn=_without_root_file_access if os.geteuid() == 0 else None,
        )  # fmt: skip
    finally:
        os.chmod(target, 0o755)
    assert_user_error(proc.returncode, proc.stderr, out, ExitCode.INPUT, target,
                      "permission denied", "chmod", "or run as its owner")  # fmt: skip
    assert "re-export" not in proc.stderr


def test_hand_held_board_without_target_moving_says_to_set_it():
    """issue 17 item 14: a hand-held board calibrated as a static object. On main every camera
    passed silently (the static solve kept one frame's board place and dropped the others'
    tags); the run checks (as `cli.run` calls them) now fail each camera that sees the board in
    many places with the hint to set target.moving=true (tests/test_moving.py: that mode
    calibrates such recordings)."""
    from extcal_graph.checks import run_checks
    from extcal_graph.geometry import pose_error
    from extcal_graph.pipeline import PipelineConfig, calibrate
    from extcal_graph.sim.moving import grid_board_map, ring_rig, simulate_moving_target

    board = grid_board_map()
    obs, truth = simulate_moving_target(board, ring_rig(3, 0), 20, 0)
    run = calibrate(obs, board, PipelineConfig())
    checks = run_checks(obs, board, run.calibration, run.gates)
    moving = {c.cameras[0]: c for c in checks if c.kind == "target_moving"}
    assert set(moving) == {"cam0", "cam1", "cam2"}, [c.message for c in checks]
    for name, c in moving.items():
        assert c.fails_gate and "set target.moving=true" in c.message
        assert c.values["places"] >= 4 and c.values["max_apart_mm"] > 500, c.values
        assert not run.gates[name].passed and c.message in run.gates[name].failed
    assert not [c for c in checks if c.kind == "object_moved"]  # one hint, not two
    # what the static solve made of it: each camera kept its own place of the board, so the
    # cameras' poses relative to cam0 are metres off (the truth's world is cam0's frame)
    est = {c.name: c.world_from_cam for c in run.calibration.cameras}
    for name in ("cam1", "cam2"):
        rel = np.linalg.inv(est["cam0"]) @ est[name]
        true_rel = np.linalg.inv(truth.world_from_cam["cam0"]) @ truth.world_from_cam[name]
        _, trans_m = pose_error(rel, true_rel)
        assert trans_m > 0.5, (name, trans_m)
