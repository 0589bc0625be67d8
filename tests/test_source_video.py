"""source=video: videos the test writes with PyAV from the simulator (lossless FFV1 in .mkv,
H.264 in .mp4, MPEG-4 in .avi), every intrinsics format and both frame-times layouts, bad inputs
through the real command, and the real caliscope webcam recording (../shared/data)."""

from __future__ import annotations

import json
import shutil
import tomllib
from pathlib import Path

import av
import cv2
import numpy as np
import pytest
import yaml
from real_data import shared_data
from test_bad_inputs import assert_user_error

from extcal_graph.camera import PinholeIntrinsics, zed2i_1080p
from extcal_graph.detect import DetectConfig
from extcal_graph.errors import ExitCode, InputError
from extcal_graph.markers import board_marker_map, box_marker_map, opencv_board
from extcal_graph.pipeline import PipelineConfig, calibrate
from extcal_graph.sim import SimConfig, default_rig, simulate_session
from extcal_graph.sources.discover import open_source
from extcal_graph.sources.frame_times import read_frame_times
from extcal_graph.sources.intrinsics_files import read_intrinsics_file
from extcal_graph.sync import sync_camera_streams

MAP = box_marker_map()
INTR = zed2i_1080p().scaled(0.5)
FPS = 10
# (suffix, codec, pixel format, options): one lossless and two lossy containers
CODECS = [(".mkv", "ffv1", "gray", {}), (".mp4", "libx264", "yuv444p", {"crf": "4"}),
          (".avi", "mpeg4", "yuv420p", {"qscale": "2"})]  # fmt: skip


def write_video(path: Path, images: list[np.ndarray], codec: str, pix_fmt: str, opts: dict) -> None:
    """Grey or BGR uint8 images -> one video file, FPS frames per second."""
    with av.open(str(path), "w") as out:
        stream = out.add_stream(codec, rate=FPS, options=opts)
        stream.width, stream.height = images[0].shape[1], images[0].shape[0]
        stream.pix_fmt = pix_fmt
        for img in images:
            fmt = "gray" if img.ndim == 2 else "bgr24"
            out.mux(stream.encode(av.VideoFrame.from_ndarray(img, format=fmt)))
        out.mux(stream.encode(None))


def camera_json(intr: PinholeIntrinsics) -> str:
    return json.dumps(intr.to_json())


@pytest.fixture(scope="module")
def sim_videos(tmp_path_factory):
    """3 cameras x 4 frames at 960x540 as .mkv / .mp4 / .avi; cam0 and cam1 with <name>.csv frame
    times (plain layout), cam2 on the container's pts; camera.json beside each as <name>.json."""
    root = tmp_path_factory.mktemp("videos")
    rig = default_rig(MAP, 3, seed=5, intrinsics=INTR)
    session = simulate_session(MAP, rig, SimConfig(n_frames=4, seed=5, with_depth=False))
    for (suffix, codec, pix_fmt, opts), s in zip(CODECS, session.streams, strict=True):
        frames = list(s.frames())
        write_video(root / f"{s.name}{suffix}", [f.image for f in frames], codec, pix_fmt, opts)
        (root / f"{s.name}.json").write_text(camera_json(s.intrinsics))
        if suffix != ".avi":
            rows = "".join(f"{k},{f.timestamp_ns}\n" for k, f in enumerate(frames))
            (root / f"{s.name}.csv").write_text("frame,timestamp_ns\n" + rows)
    return root, session


def test_videos_open_with_their_intrinsics_and_frame_times(sim_videos):
    root, session = sim_videos
    streams = open_source("video", root)
    assert [s.name for s in streams] == ["cam0", "cam1", "cam2"]
    for s, sim in zip(streams, session.streams, strict=True):
        assert s.intrinsics.to_json() == sim.intrinsics.to_json() and len(s) == 4
        truth = [f.timestamp_ns for f in sim.frames()]
        if s.path.suffix == ".avi":  # no CSV: the container's pts, from the file's start
            assert s.timestamps_source == "pts"
            np.testing.assert_array_equal(s.timestamps_ns, np.arange(4) * 1_000_000_000 // FPS)
        else:
            assert s.timestamps_source == "csv"
            np.testing.assert_array_equal(s.timestamps_ns, truth)
        frames = list(s.frames())
        assert [f.index for f in frames] == [0, 1, 2, 3]
        assert [f.timestamp_ns for f in frames] == s.timestamps_ns.tolist()
        for f, g in zip(frames, sim.frames(), strict=True):
            assert f.image.shape == (*g.image.shape, 3) and f.depth_m is None
            err = np.abs(cv2.cvtColor(f.image, cv2.COLOR_BGR2GRAY).astype(int) - g.image)
            if s.path.suffix == ".mkv":
                assert err.max() <= 1  # FFV1 is lossless (grey -> BGR -> grey rounds)
            else:
                assert np.mean(err) < 2.5  # lossy codecs at high quality
    # frames(indices) decodes in order and returns only the frames asked for
    assert [f.index for f in streams[0].frames(indices=[3, 1])] == [1, 3]


def test_sim_videos_calibrate_to_the_truth(sim_videos):
    """The static box seen in the three videos, no depth: poses within 5 mm / 0.1 deg of the
    simulator's truth (measured 0.07-0.95 mm, 0.002-0.020 deg)."""
    root, session = sim_videos
    run = calibrate(open_source("video", root), MAP, PipelineConfig())
    for cam in run.calibration.cameras:
        truth = session.truth.world_from_cam[cam.name]
        d = np.linalg.inv(truth) @ cam.world_from_cam
        mm = 1e3 * np.linalg.norm(cam.world_from_cam[:3, 3] - truth[:3, 3])
        deg = np.degrees(np.arccos(np.clip((np.trace(d[:3, :3]) - 1) / 2, -1, 1)))
        print(f"{cam.name}: {mm:.2f} mm {deg:.3f} deg")
        assert mm < 5.0 and deg < 0.1, (cam.name, mm, deg)


# ----------------------------------------------------------------------------- intrinsics files

CAL = PinholeIntrinsics(1280, 720, 903.55, 907.88, 618.31, 394.21,
                        np.array([-0.332, 0.0464, -0.0043, 0.0041, 0.0666]))  # fmt: skip


def _caliscope_toml(path: Path, intr: PinholeIntrinsics, rotation_count: int = 0) -> None:
    K = intr.K.tolist()  # noqa: N806
    path.write_text(
        f"[cameras.0]\ncam_id = 0\nrotation_count = {rotation_count}\nerror = 0.5\n"
        f"size = [{intr.width}, {intr.height}]\nmatrix = {K}\n"
        f"distortions = {intr.distortion.tolist()}\n"
    )


def test_every_intrinsics_format_reads_the_same_camera(tmp_path):
    files = {}
    files["camera.json"] = tmp_path / "cam_0.json"
    files["camera.json"].write_text(camera_json(CAL))
    files["caliscope"] = tmp_path / "camera_array.toml"
    _caliscope_toml(files["caliscope"], CAL)
    files["kalibr"] = tmp_path / "cameras.yaml"
    files["kalibr"].write_text(yaml.safe_dump({"cam0": {
        "camera_model": "pinhole", "intrinsics": [CAL.fx, CAL.fy, CAL.cx, CAL.cy],
        "distortion_model": "radtan", "distortion_coeffs": CAL.distortion.tolist(),
        "resolution": [CAL.width, CAL.height]}}))  # fmt: skip
    files["opencv"] = tmp_path / "opencv.yaml"
    fs = cv2.FileStorage(str(files["opencv"]), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", CAL.width)
    fs.write("image_height", CAL.height)
    fs.write("camera_matrix", CAL.K)
    fs.write("distortion_coefficients", CAL.distortion.reshape(1, 5))
    fs.release()
    files["ros"] = tmp_path / "ros.yaml"
    files["ros"].write_text(yaml.safe_dump({
        "image_width": CAL.width, "image_height": CAL.height, "camera_name": "cam_0",
        "camera_matrix": {"rows": 3, "cols": 3, "data": CAL.K.reshape(-1).tolist()},
        "distortion_model": "plumb_bob",
        "distortion_coefficients": {"rows": 1, "cols": 5,
                                    "data": CAL.distortion.tolist()}}))  # fmt: skip
    assert "!!opencv-matrix" in files["opencv"].read_text()
    files["opencv 4"] = tmp_path / "opencv4.yml"  # what OpenCV 4 writes: %YAML:1.0, dt: d
    k, d = (", ".join(repr(float(v)) for v in a.reshape(-1)) for a in (CAL.K, CAL.distortion))
    files["opencv 4"].write_text(
        f"%YAML:1.0\n---\nimage_width: 1280\nimage_height: 720\ncamera_matrix: !!opencv-matrix\n"
        f"   rows: 3\n   cols: 3\n   dt: d\n   data: [ {k} ]\ndistortion_coefficients: "
        f"!!opencv-matrix\n   rows: 5\n   cols: 1\n   dt: d\n   data: [ {d} ]\n"
    )
    for kind, path in files.items():
        (got,) = read_intrinsics_file(path).values()
        assert (got.width, got.height) == (CAL.width, CAL.height), kind
        want = [CAL.fx, CAL.fy, CAL.cx, CAL.cy]
        np.testing.assert_allclose([got.fx, got.fy, got.cx, got.cy], want, rtol=1e-12, err_msg=kind)
        np.testing.assert_allclose(got.distortion, CAL.distortion, rtol=1e-12, err_msg=kind)


@pytest.mark.parametrize(
    "text, phrase",
    [
        ("cam_id,frame_index,time\n0,0,1.0\n", "unknown columns cam_id, frame_index, time"),
        ("frame,timestamp_s\n0,1.0\n", "unknown columns frame, timestamp_s"),
        ("frame,timestamp_ns\n0,100\n1,50\n", "do not increase at frame 1"),
        ("frame,timestamp_ns\n0,100\n2,200\n", "must run 0, 1, 2"),
        ("frame,timestamp_ns\n0,1.5e9\n", "line 2: timestamp_ns '1.5e9' is not an integer"),
        ("sync_index,cam_id,frame_index,frame_time\n0,0,5,1.0\n0,0,5,1.1\n", "appears twice"),
    ],
)
def test_bad_frame_times_name_the_file_and_the_problem(tmp_path, text, phrase):
    path = tmp_path / "t.csv"
    path.write_text(text)
    with pytest.raises(InputError) as exc:
        read_frame_times(path)
    assert exc.value.path == path and phrase in exc.value.problem and exc.value.fix


def test_caliscope_layout_orders_each_camera_by_frame_index(tmp_path):
    path = tmp_path / "timestamps.csv"
    path.write_text("sync_index,port,frame_index,frame_time\n1,1,8,2.5\n0,0,7,2.0\n0,1,7,2.001\n"
                    "1,0,8,2.5015\n")  # fmt: skip
    times = read_frame_times(path)
    assert times.layout == "caliscope"
    got = {k: v.tolist() for k, v in times.timestamps_ns.items()}
    assert got == {"0": [2_000_000_000, 2_501_500_000], "1": [2_001_000_000, 2_500_000_000]}


# ----------------------------------------------------------------------------- bad inputs (CLI)


@pytest.fixture
def one_video(sim_videos, tmp_path) -> Path:
    root, _ = sim_videos
    dst = tmp_path / "rec"
    dst.mkdir()
    for name in ("cam0.mkv", "cam0.json", "cam0.csv"):
        shutil.copy(root / name, dst / name)
    return dst


def test_one_video_calibrates_through_the_command(one_video, tmp_path, capsys, run_cli):
    args = ("source=video", f"source.path={one_video}", "output.html=false", "output.cloud=false")
    code, out, err, result = run_cli(tmp_path, *args, capsys=capsys)
    assert code in (0, 3), err
    doc = json.loads(result.read_text())
    assert list(doc["cameras"]) == ["cam0"] and doc["inputs"]["source"] == "video"


@pytest.mark.parametrize(
    "change, culprit, phrases",
    [
        ("missing_video", "rec/nope.mkv", ("does not exist",)),
        ("wrong_size", "rec/cam0.mkv", ("video is 960x540", "intrinsics are for 1920x1080")),
        ("csv_columns", "rec/cam0.csv", ("unknown columns frame, time_ms",)),
        ("csv_rows", "rec/cam0.mkv", ("has 4 frames", "list 3")),
        ("no_intrinsics", "rec/cam0.mkv", ("no intrinsics found",)),
        ("not_a_video", "rec/cam0.mkv", ("cannot be read as a video",)),
    ],
)
def test_bad_video_inputs_are_clear_errors(
    one_video, tmp_path, capsys, run_cli, change, culprit, phrases
):
    path = one_video
    if change == "missing_video":
        path = one_video / "nope.mkv"
    elif change == "wrong_size":
        (one_video / "cam0.json").write_text(camera_json(zed2i_1080p()))
    elif change == "csv_columns":
        (one_video / "cam0.csv").write_text("frame,time_ms\n0,0\n1,100\n2,200\n3,300\n")
    elif change == "csv_rows":
        (one_video / "cam0.csv").write_text("frame,timestamp_ns\n0,0\n1,100\n2,200\n")
    elif change == "no_intrinsics":
        (one_video / "cam0.json").unlink()
    elif change == "not_a_video":
        (one_video / "cam0.mkv").write_bytes(b"not a video at all" * 100)
    code, _, err, result = run_cli(tmp_path, "source=video", f"source.path={path}", capsys=capsys)
    assert_user_error(code, err, result, ExitCode.INPUT, tmp_path / culprit, *phrases)


# ----------------------------------------------------------------------------- real: caliscope


@pytest.fixture(scope="module")
def caliscope() -> Path:
    return shared_data("caliscope_charuco_calibration")


def test_caliscope_videos_times_and_intrinsics(caliscope):
    streams = open_source("video", caliscope)
    assert [s.name for s in streams] == ["cam_0", "cam_1", "cam_2", "cam_3"]
    fx = {s.name: s.intrinsics.fx for s in streams}
    assert fx == pytest.approx(
        {"cam_0": 903.550, "cam_1": 760.331, "cam_2": 650.802, "cam_3": 639.883}, abs=1e-3
    )  # fmt: skip  camera_array.toml
    assert all(len(s) == 111 and s.timestamps_source == "csv" for s in streams)
    assert streams[0].timestamps_ns[0] == 123_337_921_000  # cam 0, frame_index 26: 123.337921 s
    # our time-based sync rebuilds caliscope's own sync sets (sync_index) exactly
    sync = sync_camera_streams(streams)
    rows = np.loadtxt(caliscope / "timestamps.csv", delimiter=",", skiprows=1)
    first = rows[:, 2].min()
    theirs = {tuple(int(r[2] - first) for r in sorted(rows[rows[:, 0] == k], key=lambda r: r[1]))
              for k in np.unique(rows[:, 0])}  # fmt: skip
    assert len(sync) == 111 and {tuple(m) for m in sync.matches.tolist()} == theirs


def test_caliscope_calibration_agrees_with_caliscope(caliscope, tmp_path):
    """Moving inverted ChArUco board (4 x 5 squares of 54 mm, 40.5 mm DICT_4X4_1000 markers).
    caliscope's own result is a peer's, not the truth: single-frame PnP agrees with it to 5-30 mm
    and 0.5-1.5 deg (its README). Measured here with the default (auto: interpolate) 6.0-13.1 mm,
    0.43-1.06 deg, RMSE 0.42-0.69 px; we assert 30 mm, 1.5 deg, 2.5 px, so a wrong intrinsics or
    frame mapping fails."""
    board = board_marker_map(opencv_board("charuco", 4, 5, 0.0405, 0.054, "DICT_4X4_1000"),
                             "DICT_4X4_1000")  # fmt: skip
    cfg = PipelineConfig(moving_target=True, detect=DetectConfig(dictionary="DICT_4X4_1000"))
    run = calibrate(open_source("video", caliscope), board, cfg)
    # target.motion.model=auto: the board moves smoothly between the 6 fps sets (measured
    # ratio 0.08 against the 0.2 limit; the simulator's independent poses give 0.79-1.09)
    choice = run.moving.motion_model
    assert choice.requested == "auto" and choice.model == "interpolate", choice
    assert choice.smooth_ratio < 0.15 and choice.triples >= 30, choice
    assert len(run.moving.time_offsets) == 4
    arr = tomllib.loads((caliscope / "camera_array.toml").read_text())["cameras"]

    def cam_from_world(c: dict) -> np.ndarray:
        T = np.eye(4)  # noqa: N806
        T[:3, :3], T[:3, 3] = c["rotation"], c["translation"]
        return T

    for cam in run.calibration.cameras:
        theirs = cam_from_world(arr["0"]) @ np.linalg.inv(cam_from_world(arr[cam.name[-1]]))
        d = np.linalg.inv(theirs) @ cam.world_from_cam  # world = cam_0
        mm = 1e3 * np.linalg.norm(theirs[:3, 3] - cam.world_from_cam[:3, 3])
        deg = np.degrees(np.arccos(np.clip((np.trace(d[:3, :3]) - 1) / 2, -1, 1)))
        print(f"{cam.name}: {mm:.1f} mm {deg:.3f} deg, {cam.reprojection_rmse_px:.2f} px")
        assert mm < 30.0 and deg < 1.5 and cam.reprojection_rmse_px < 2.5, cam.name
