"""Open recording format: round trips and one test per bad-input case, on real files in tmp_path."""

from __future__ import annotations

import json
import threading
from pathlib import Path

import cv2
import numpy as np
import pytest

from extcal_graph.camera import PinholeIntrinsics
from extcal_graph.errors import InputError
from extcal_graph.sources.base import Frame, InMemoryStream
from extcal_graph.sources.folder import (
    FolderCameraStream,
    open_session,
    write_camera,
    write_session,
)

W, H = 32, 24
T0 = 1_718_000_000_000_000_000
STEP = 33_333_333
INTR = PinholeIntrinsics(
    width=W,
    height=H,
    fx=30.0,
    fy=31.0,
    cx=15.5,
    cy=11.25,
    distortion=np.array([0.1, -0.02, 1e-3, -2e-3, 0.005]),
)


def make_frames(
    n: int = 4, grey: bool = False, depth: bool = True, conf: bool = True, seed: int = 0
) -> list[Frame]:
    rng = np.random.default_rng(seed)
    frames = []
    for i in range(n):
        shape = (H, W) if grey else (H, W, 3)
        image = rng.integers(0, 256, shape, dtype=np.uint8)
        depth_m = rng.uniform(0.3, 8.0, (H, W)).astype(np.float32) if depth else None
        if depth_m is not None:
            depth_m[0, :4] = [np.nan, np.inf, -np.inf, -1.0]
        confidence = rng.uniform(1.0, 100.0, (H, W)).astype(np.float32) if conf else None
        frames.append(Frame(i, T0 + i * STEP, image, depth_m, confidence))
    return frames


def write_cam(root: Path, name: str = "cam0", **kw) -> Path:
    frames = kw.pop("frames", None) or make_frames(**kw)
    return write_camera(root, InMemoryStream(name, INTR, frames, serial="1234"))


def error_of(fn, *args, **kw) -> InputError:
    with pytest.raises(InputError) as info:
        fn(*args, **kw)
    return info.value


def read_all(folder: Path, prefetch: int = 0) -> list[Frame]:
    return list(FolderCameraStream(folder, prefetch=prefetch).frames())


def assert_names(err: InputError, file_name: str, *phrases: str) -> None:
    msg = err.message
    assert err.path is not None and err.path.name == file_name, msg
    assert file_name in msg, msg
    for phrase in phrases:
        assert phrase in msg, msg
    assert "fix:" in msg


# ----------------------------------------------------------------------------- round trips


def test_round_trip_npy_exact(tmp_path: Path) -> None:
    bgr = InMemoryStream("left_cam", INTR, make_frames(4, seed=1), serial="31000111")
    grey = InMemoryStream("b_cam", INTR, make_frames(3, grey=True, conf=False, seed=2))
    write_session(tmp_path / "s", [bgr, grey])
    streams = open_session(tmp_path / "s")
    assert [s.name for s in streams] == ["b_cam", "left_cam"]
    b, a = streams
    assert a.serial == "31000111" and b.serial is None
    assert len(a) == 4 and len(b) == 3
    assert a.intrinsics.to_json() == INTR.to_json()
    assert a.has_depth and a.has_confidence and not b.has_confidence
    assert a.warnings == [] and b.warnings == []
    for stream, src in ((a, bgr), (b, grey)):
        got = list(stream.frames())
        assert len(got) == len(src.frame_list)
        for g, s in zip(got, src.frame_list, strict=True):
            assert (g.index, g.timestamp_ns) == (s.index, s.timestamp_ns)
            assert g.image.dtype == np.uint8 and g.image.shape == s.image.shape
            np.testing.assert_array_equal(g.image, s.image)
            assert g.depth_m.dtype == np.float32
            np.testing.assert_array_equal(g.depth_m, s.depth_m)  # NaN, +-inf, -1 kept as is
            if s.confidence is None:
                assert g.confidence is None
            else:
                np.testing.assert_array_equal(g.confidence, s.confidence)
    np.testing.assert_array_equal(a.timestamps_ns, [T0 + i * STEP for i in range(4)])


def test_round_trip_depth_png_millimetres(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    mm = rng.integers(0, 20_000, (H, W), dtype=np.uint16)
    mm[0, :5] = [0, 1, 300, 65_535, 0]
    depth_m = mm.astype(np.float32) / np.float32(1000.0)
    depth_m[mm == 0] = np.nan
    depth_m[0, 4] = -np.inf  # invalid pixels of any kind become 0 mm, then NaN
    frames = [Frame(0, T0, rng.integers(0, 256, (H, W), dtype=np.uint8), depth_m)]
    write_session(tmp_path, [InMemoryStream("c", INTR, frames)], depth_format="png")
    stored = cv2.imread(str(tmp_path / "c" / "depth" / "000000.png"), cv2.IMREAD_UNCHANGED)
    assert stored.dtype == np.uint16
    np.testing.assert_array_equal(stored, mm)
    (got,) = read_all(tmp_path / "c")
    expected = np.where(mm == 0, np.nan, mm / 1000.0).astype(np.float32)
    assert got.depth_m.dtype == np.float32
    np.testing.assert_array_equal(got.depth_m, expected)
    assert got.depth_m[0, 3] == np.float32(65.535)


def test_prefetch_matches_sync_and_positions(tmp_path: Path) -> None:
    folder = write_cam(tmp_path, n=6)
    sync = read_all(folder, prefetch=0)
    ahead = list(FolderCameraStream(folder, prefetch=3, workers=2).frames())
    for s, p in zip(sync, ahead, strict=True):
        assert s.index == p.index
        np.testing.assert_array_equal(s.image, p.image)
        np.testing.assert_array_equal(s.depth_m, p.depth_m)
    stream = FolderCameraStream(folder, prefetch=2)
    assert [f.index for f in stream.frames([5, 1, 3])] == [5, 1, 3]
    assert stream.read_frame(2).timestamp_ns == T0 + 2 * STEP
    with pytest.raises(IndexError):
        stream.read_frame(6)


def test_frames_are_lazy_and_threads_end(tmp_path: Path) -> None:
    folder = write_cam(tmp_path, n=6)
    (folder / "image" / "000005.png").write_bytes(b"")  # only the last frame is bad
    stream = FolderCameraStream(folder, prefetch=2)
    before = threading.active_count()
    it = stream.frames()
    assert [next(it).index for _ in range(2)] == [0, 1]
    it.close()
    assert threading.active_count() == before
    got = []
    with pytest.raises(InputError) as info:
        for f in stream.frames():
            got.append(f.index)
    assert got == [0, 1, 2, 3, 4]
    assert_names(info.value, "000005.png", "empty file")


def test_single_camera_folder_and_name(tmp_path: Path) -> None:
    folder = write_cam(tmp_path, name="zed_front", n=2)
    (s,) = open_session(folder)
    assert s.name == "zed_front" and s.serial == "1234" and len(s) == 2


def test_writer_refuses_to_mix_with_old_files(tmp_path: Path) -> None:
    write_cam(tmp_path, n=3)
    with pytest.raises(FileExistsError):
        write_cam(tmp_path, n=2)
    stream = InMemoryStream("cam0", INTR, make_frames(2, depth=False, conf=False))
    write_camera(tmp_path, stream, overwrite=True)
    s = FolderCameraStream(tmp_path / "cam0")
    assert len(s) == 2 and not s.has_depth and not s.has_confidence
    assert s.warnings == []
    assert not list(tmp_path.rglob("*.tmp")) and not list(tmp_path.rglob(".*"))


def test_writer_rejects_bad_arrays(tmp_path: Path) -> None:
    frames = make_frames(1)
    frames[0].image = frames[0].image[:-1]
    with pytest.raises(ValueError, match="image is 32x23 but camera.json says 32x24"):
        write_camera(tmp_path, InMemoryStream("c", INTR, frames))
    frames = make_frames(1)
    frames[0].depth_m = frames[0].depth_m * 1000
    with pytest.raises(ValueError, match="looks like millimetres"):
        write_camera(tmp_path, InMemoryStream("d", INTR, frames))
    good = InMemoryStream("e", INTR, make_frames(1))
    with pytest.raises(ValueError, match="depth_format"):
        write_camera(tmp_path, good, depth_format="tiff")
    with pytest.raises(ValueError, match="unique"):
        write_session(tmp_path, [good, good])
    with pytest.raises(ValueError, match="folder name"):
        write_session(tmp_path, [InMemoryStream("../x", INTR, [])])
    frames = make_frames(2)
    frames[1].timestamp_ns = frames[0].timestamp_ns
    with pytest.raises(ValueError, match="must increase"):
        write_camera(tmp_path, InMemoryStream("f", INTR, frames))


def test_interrupted_write_reads_as_incomplete(tmp_path: Path) -> None:
    class Broken:
        name, intrinsics, serial = "cam1", INTR, None

        def frames(self):
            yield from make_frames(2)
            raise RuntimeError("recorder died")

        def __len__(self) -> int:
            return 3

    write_cam(tmp_path, name="cam0", n=2)
    with pytest.raises(RuntimeError):
        write_camera(tmp_path, Broken())
    assert not (tmp_path / "cam1" / "camera.json").exists()
    err = error_of(open_session, tmp_path)
    assert_names(err, "camera.json", "cam1", "missing file", "incomplete")


# ----------------------------------------------------------------------------- session folder


def test_session_path_missing_empty_or_without_cameras(tmp_path: Path) -> None:
    assert_names(error_of(open_session, tmp_path / "nope"), "nope", "does not exist")
    (tmp_path / "empty").mkdir()
    assert_names(error_of(open_session, tmp_path / "empty"), "empty", "empty folder", "camera.json")
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "notes.txt").write_text("hi")
    err = error_of(open_session, tmp_path / "other")
    assert_names(err, "other", "no camera.json", "one sub-folder per camera")
    write_cam(tmp_path / "up" / "session")
    err = error_of(open_session, tmp_path / "up")
    assert_names(err, "up", "one level further down", str(tmp_path / "up" / "session"))


def test_duplicate_serials_rejected(tmp_path: Path) -> None:
    write_cam(tmp_path, name="a", n=1)
    write_cam(tmp_path, name="b", n=1)
    assert_names(error_of(open_session, tmp_path), "camera.json", "serial 1234", "'a'")


# ----------------------------------------------------------------------------- camera.json


def edit_camera_json(folder: Path, **changes) -> None:
    data = json.loads((folder / "camera.json").read_text())
    for k, v in changes.items():
        if v is None:
            data.pop(k)
        else:
            data[k] = v
    (folder / "camera.json").write_text(json.dumps(data))


@pytest.mark.parametrize(
    "changes, phrase",
    [
        ({"fx": float("nan")}, "fx = nan is not a finite number"),
        ({"fy": -31.0}, "fy = -31.0 is not positive"),
        ({"cx": float("inf")}, "cx = inf is not a finite number"),
        ({"fx": 0.9, "fy": 0.9}, "looks like normalised intrinsics"),
        ({"width": 32.5}, "width = 32.5 is not a positive integer"),
        ({"fy": None}, "missing key(s) fy"),
        ({"model": "fisheye"}, "model 'fisheye' is not supported"),
        ({"distortion": [0.1] * 12}, "distortion has 12 values, expected 5"),
        ({"distortion": [0.1, None, 0, 0, 0]}, "not a finite number"),
    ],
)
def test_camera_json_bad_values(tmp_path: Path, changes: dict, phrase: str) -> None:
    folder = write_cam(tmp_path, n=1)
    edit_camera_json(folder, **changes)
    assert_names(error_of(FolderCameraStream, folder), "camera.json", phrase)


def test_camera_json_syntax_missing_and_optional_keys(tmp_path: Path) -> None:
    folder = write_cam(tmp_path, n=1)
    (folder / "camera.json").write_text('{"model": "pinhole", "width": 32,')
    assert_names(error_of(FolderCameraStream, folder), "camera.json", "not valid JSON")
    (folder / "camera.json").unlink()
    assert_names(error_of(FolderCameraStream, folder), "camera.json", "missing file")
    camera = {"model": "pinhole", "width": W, "height": H, "fx": 30, "fy": 31, "cx": 40, "cy": 11}
    (folder / "camera.json").write_text(json.dumps({**camera, "serial": 99, "fX": 1}))
    s = FolderCameraStream(folder)
    assert s.serial == "99" and s.intrinsics.is_rectified
    assert any("unknown key(s) fX" in w for w in s.warnings)
    assert any("cx = 40.0 lies outside the image" in w for w in s.warnings)


# ----------------------------------------------------------------------------- frames.csv


def write_csv(folder: Path, text: str) -> None:
    (folder / "frames.csv").write_text(text)


def test_frames_csv_gap_is_a_warning(tmp_path: Path) -> None:
    folder = write_cam(tmp_path, n=4)
    (folder / "image" / "000002.png").unlink()
    write_csv(folder, f"index,timestamp_ns\n0,{T0}\n1,{T0 + STEP}\n3,{T0 + 3 * STEP}\n")
    s = FolderCameraStream(folder)
    assert [f.index for f in s.frames()] == [0, 1, 3]
    (warning,) = [w for w in s.warnings if "gap" in w]
    assert (
        "frames.csv" in warning
        and "1 frame(s) missing" in warning
        and "1 -> 3 at line 4" in warning
    )


@pytest.mark.parametrize(
    "body, phrases",
    [
        (f"0,{T0}\n1,{T0 + STEP}\n1,{T0 + 2 * STEP}\n", ["duplicate index", "lines 3 and 4"]),
        (
            f"0,{T0}\n1,{T0 + STEP}\n2,{T0 + STEP}\n3,{T0}\n",
            ["timestamps not increasing", "line 4", "line 5"],
        ),
        (f"0,{T0}\n2,{T0 + STEP}\n1,{T0 + 2 * STEP}\n", ["index goes backwards", "line 4"]),
        ("0,0\n1,33\n2,67\n", ["looks like milliseconds"]),
        ("0,0\n1,33333\n2,66667\n", ["looks like microseconds"]),
        ("0,1718000000.0\n", ["line 2", "is not an integer: looks like seconds"]),
        ("0\n", ["line 2 has 1 field(s)"]),
        ("x,1\n", ["line 2: index 'x' is not an integer"]),
        ("", ["lists no frames"]),
    ],
)
def test_frames_csv_errors(tmp_path: Path, body: str, phrases: list[str]) -> None:
    folder = write_cam(tmp_path, n=4, depth=False, conf=False)
    write_csv(folder, "index,timestamp_ns\n" + body)
    assert_names(error_of(FolderCameraStream, folder), "frames.csv", *phrases)


def test_frames_csv_header_and_missing(tmp_path: Path) -> None:
    folder = write_cam(tmp_path, n=2)
    write_csv(folder, f"frame,stamp\n0,{T0}\n")
    assert_names(error_of(FolderCameraStream, folder), "frames.csv", "header is 'frame,stamp'")
    write_csv(folder, f"0,{T0}\n")
    assert_names(error_of(FolderCameraStream, folder), "frames.csv", "header line is missing")
    write_csv(folder, "")
    assert_names(error_of(FolderCameraStream, folder), "frames.csv", "empty file")
    (folder / "frames.csv").unlink()
    assert_names(error_of(FolderCameraStream, folder), "frames.csv", "missing file")


# ----------------------------------------------------------------------------- images


def test_missing_image_files_reported_at_open(tmp_path: Path) -> None:
    folder = write_cam(tmp_path, n=4)
    (folder / "image" / "000002.png").rename(folder / "image" / "2.png")
    err = error_of(FolderCameraStream, folder)
    assert_names(err, "image", "1 of 4 images", "000002.png", "holds e.g. 2.png")
    for p in (folder / "image").iterdir():
        p.unlink()
    (folder / "image").rmdir()
    assert_names(error_of(FolderCameraStream, folder), "image", "missing folder")


def truncate(path: Path, keep: float = 0.5) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * keep)])


def test_truncated_png_image(tmp_path: Path) -> None:
    folder = write_cam(tmp_path, n=3)
    truncate(folder / "image" / "000001.png")
    assert_names(error_of(read_all, folder), "000001.png", "truncated or corrupt PNG")


def test_jpeg_named_png(tmp_path: Path) -> None:
    folder = write_cam(tmp_path, n=1)
    ok, jpg = cv2.imencode(".jpg", np.zeros((H, W, 3), np.uint8))
    (folder / "image" / "000000.png").write_bytes(jpg.tobytes())
    assert_names(error_of(read_all, folder), "000000.png", "a JPEG file, not a PNG")


def test_image_size_disagrees_with_camera_json(tmp_path: Path) -> None:
    folder = write_cam(tmp_path, n=2)
    cv2.imwrite(str(folder / "image" / "000001.png"), np.zeros((H, W + 2, 3), np.uint8))
    err = error_of(read_all, folder)
    assert_names(err, "000001.png", f"image is {W + 2}x{H} but camera.json says {W}x{H}")


def test_image_wrong_dtype_and_bgra(tmp_path: Path) -> None:
    folder = write_cam(tmp_path, n=2)
    cv2.imwrite(str(folder / "image" / "000001.png"), np.zeros((H, W), np.uint16))
    assert_names(error_of(read_all, folder), "000001.png", "image is uint16, expected 8-bit")
    bgra = np.full((H, W, 4), 7, np.uint8)
    cv2.imwrite(str(folder / "image" / "000001.png"), bgra)
    s = FolderCameraStream(folder)
    frame = s.read_frame(1)
    np.testing.assert_array_equal(frame.image, bgra[:, :, :3])
    assert any("000001.png" in w and "alpha is dropped" in w for w in s.warnings)


# ----------------------------------------------------------------------------- depth


def test_depth_npy_in_millimetres(tmp_path: Path) -> None:
    folder = write_cam(tmp_path, n=2)
    np.save(folder / "depth" / "000001.npy", np.full((H, W), 2500.0, np.float32))
    err = error_of(read_all, folder)
    assert_names(err, "000001.npy", "median over valid pixels is 2500.0", "looks like millimetres")


def test_depth_npy_integer_millimetres(tmp_path: Path) -> None:
    folder = write_cam(tmp_path, n=1)
    np.save(folder / "depth" / "000000.npy", np.full((H, W), 2500, np.uint16))
    err = error_of(read_all, folder)
    assert_names(err, "000000.npy", "uint16: looks like millimetres", "float32 metres")


def test_depth_npy_float64_is_converted_with_warning(tmp_path: Path) -> None:
    folder = write_cam(tmp_path, n=1)
    np.save(folder / "depth" / "000000.npy", np.full((H, W), 1.25, np.float64))
    s = FolderCameraStream(folder)
    (frame,) = s.frames()
    assert frame.depth_m.dtype == np.float32 and np.all(frame.depth_m == np.float32(1.25))
    assert any("000000.npy" in w and "float64, converted" in w for w in s.warnings)


def test_truncated_depth_npy(tmp_path: Path) -> None:
    folder = write_cam(tmp_path, n=2)
    truncate(folder / "depth" / "000001.npy", 0.7)
    assert_names(error_of(read_all, folder), "000001.npy", "truncated or corrupt .npy")
    truncate(folder / "depth" / "000001.npy", 0.3)  # cut inside the header
    assert_names(error_of(read_all, folder), "000001.npy", "truncated")
    (folder / "depth" / "000001.npy").write_text("not numpy")
    assert_names(error_of(read_all, folder), "000001.npy", "not a .npy file")


def test_depth_wrong_size(tmp_path: Path) -> None:
    folder = write_cam(tmp_path, n=1)
    np.save(folder / "depth" / "000000.npy", np.ones((H, W, 4), np.float32))
    err = error_of(read_all, folder)
    assert_names(err, "000000.npy", f"shape ({H}, {W}, 4) (looks like a point cloud", f"({H}, {W})")
    np.save(folder / "depth" / "000000.npy", np.ones((H // 2, W // 2), np.float32))
    assert_names(error_of(read_all, folder), "000000.npy", f"depth has shape ({H // 2}, {W // 2})")


def test_depth_png_errors(tmp_path: Path) -> None:
    folder = write_camera(tmp_path, InMemoryStream("c", INTR, make_frames(2)), depth_format="png")
    target = folder / "depth" / "000001.png"
    truncate(target)
    assert_names(error_of(read_all, folder), "000001.png", "truncated or corrupt PNG")
    cv2.imwrite(str(target), np.full((H, W), 200, np.uint8))
    assert_names(
        error_of(read_all, folder), "000001.png", "depth PNG is uint8", "uint16 millimetres"
    )
    cv2.imwrite(str(target), np.full((H, W), 3, np.uint16))
    assert_names(error_of(read_all, folder), "000001.png", "looks like metres rounded")
    cv2.imwrite(str(target), np.full((H + 1, W), 3000, np.uint16))
    assert_names(error_of(read_all, folder), "000001.png", "depth has shape")


def test_depth_mixed_formats_and_missing_files(tmp_path: Path) -> None:
    folder = write_cam(tmp_path, n=3)
    (folder / "depth" / "000001.npy").unlink()
    s = FolderCameraStream(folder)
    assert [f.depth_m is None for f in s.frames()] == [False, True, False]
    assert any("1 of 3 frames have no depth file" in w and "000001.npy" in w for w in s.warnings)
    cv2.imwrite(str(folder / "depth" / "000001.png"), np.full((H, W), 3000, np.uint16))
    err = error_of(FolderCameraStream, folder)
    assert_names(err, "depth", "mixes .npy and .png")
    for p in (folder / "depth").iterdir():
        p.rename(p.with_name("d" + p.name))
    assert_names(error_of(FolderCameraStream, folder), "depth", "none of its 3 file(s) is named")


# ----------------------------------------------------------------------------- confidence


@pytest.mark.parametrize(
    "values, phrases",
    [
        (np.linspace(0, 255, H * W), ["ranges 0..255", "looks like an 8-bit 0..255 image"]),
        (np.linspace(0, 1, H * W), ["ranges 0..1", "looks like a 0..1 map"]),
        (np.linspace(0, 100, H * W), ["ranges 0..100", "looks like a 0..100 scale"]),
        (np.linspace(1, 1000, H * W), ["ranges 1..1000", "no known convention"]),
    ],
)
def test_confidence_wrong_range(tmp_path: Path, values: np.ndarray, phrases: list[str]) -> None:
    folder = write_cam(tmp_path, n=2)
    np.save(folder / "confidence" / "000001.npy", values.reshape(H, W).astype(np.float32))
    err = error_of(read_all, folder)
    assert_names(
        err, "000001.npy", "expected the ZED convention 1..100 (LOW = confident)", *phrases
    )
    assert "confidence" in str(err.path)


def test_confidence_dtype_size_truncation(tmp_path: Path) -> None:
    folder = write_cam(tmp_path, n=1)
    target = folder / "confidence" / "000000.npy"
    np.save(target, np.ones((H, W), bool))
    assert_names(error_of(read_all, folder), "000000.npy", "confidence is bool")
    np.save(target, np.ones((H, W + 1), np.float32))
    assert_names(error_of(read_all, folder), "000000.npy", "confidence has shape")
    np.save(target, np.full((H, W), 5, np.uint8))
    s = FolderCameraStream(folder)
    assert s.read_frame(0).confidence.dtype == np.float32
    assert any("confidence is uint8, converted" in w for w in s.warnings)
    truncate(target)
    assert_names(error_of(read_all, folder), "000000.npy", "truncated")


def test_confidence_inverted_warning(tmp_path: Path) -> None:
    w, h = 160, 120
    intr = PinholeIntrinsics(width=w, height=h, fx=150.0, fy=150.0, cx=79.5, cy=59.5)
    depth = np.full((h, w), 2.0, np.float32)
    depth[:, : w // 2] = np.nan
    good = np.where(np.isnan(depth), 95.0, 5.0).astype(np.float32)  # ZED: valid depth = LOW
    image = np.zeros((h, w), np.uint8)
    for name, conf in (("zed", good), ("inverted", 101.0 - good)):
        frames = [Frame(0, T0, image, depth, conf)]
        write_camera(tmp_path, InMemoryStream(name, intr, frames))
    zed, inverted = open_session(tmp_path)[::-1]
    list(zed.frames()), list(inverted.frames())
    assert zed.warnings == []
    assert any("looks inverted" in m for m in inverted.warnings)
