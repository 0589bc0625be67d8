"""SDK-free .svo2: simulator stereo pairs -> H.264/H.265 MCAP laid out like a .svo2, plus a
SN<serial>.conf -> reader (rectify, SGBM depth) -> calibration against the simulator's truth.

EXTCAL_SVO2_SEEDS=1,2,3 runs the calibration round trip on more rigs (-s prints the figures)."""

from __future__ import annotations

import base64
import json
import os
import struct
import time

import cv2
import numpy as np
import pytest
from mcap.reader import make_reader
from public_fixtures import (
    ZED2I_CONF,
    ZED2I_LEFT_K_HD,
    ZED2I_LEFT_RATIONAL,
    ZED2I_SDK_BASELINE_M,
    ZED2I_SDK_RECT_HD,
    ZED2I_SERIAL,
    ZED_2K_CONF,
    ZEDX_CONF,
    ZEDX_SERIAL,
    encode_h264,
    save_calib_zed_4k,
    svo2_header_struct,
    write_open_svo2_layout,
)

from extcal_graph.camera import PinholeIntrinsics
from extcal_graph.detect import detect_tags
from extcal_graph.errors import InputError
from extcal_graph.geometry import pose_error, project_points
from extcal_graph.markers import box_marker_map
from extcal_graph.pipeline import calibrate
from extcal_graph.sim.render import render_view
from extcal_graph.sim.rig import default_rig
from extcal_graph.sim.session import SimConfig, make_scene, render_stereo_frames
from extcal_graph.sim.svo2_writer import (
    ideal_stereo_calib,
    unrectify_pair,
    write_svo2,
    write_zed_conf,
)
from extcal_graph.sources.base import InMemoryStream
from extcal_graph.sources.discover import open_source
from extcal_graph.sources.stereo_depth import StereoDepth, StereoDepthConfig
from extcal_graph.sources.svo2 import (
    FRAME_FOOTER,
    SVO_HEADER,
    Svo2Stream,
    decode_side_by_side,
    detect_codec,
    iter_frame_records,
    pack_frame_message,
    probe_svo2,
    unpack_frame_message,
)
from extcal_graph.sources.zed_conf import (
    CameraCalib,
    StereoCalib,
    read_zed_conf,
    rectify_transforms,
    stereo_rectification,
)
from extcal_graph.sync import iter_synced_frames, sync_camera_streams

MAP = box_marker_map()
HD720 = PinholeIntrinsics(width=1280, height=720, fx=711.0, fy=711.0, cx=639.5, cy=359.5)
BASELINE_M = 0.12


def _bgr(img: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(img, cv2.COLOR_GRAY2BGR) if img.ndim == 2 else img


SEEDS = [int(v) for v in os.environ.get("EXTCAL_SVO2_SEEDS", "3").split(",")]


def _record(folder, seed: int, n_frames: int = 2):
    """Three simulated ZED cameras at HD720 recorded as .svo2 files + SN<serial>.conf files."""
    rig = default_rig(MAP, n_cameras=3, seed=seed, intrinsics=HD720)
    config = SimConfig(n_frames=n_frames, seed=seed)
    by_cam: dict[str, list] = {}
    for pair in render_stereo_frames(MAP, rig, config, baseline_m=BASELINE_M):
        by_cam.setdefault(pair.camera_name, []).append(pair)
    for cam in rig.cameras:
        frames = ((p.timestamp_ns, _bgr(p.left), _bgr(p.right)) for p in by_cam[cam.name])
        write_svo2(folder / f"HD720_SN{cam.serial}.svo2", cam.serial, frames)
        calib = ideal_stereo_calib(
            HD720.fx, HD720.fy, HD720.cx, HD720.cy, 1280, 720, BASELINE_M, cam.serial
        )
        write_zed_conf(folder, calib)
    return rig, config, by_cam


def _read_all(folder):
    """open_source + every frame once (SGBM is the slow part; the tests share the result)."""
    streams = open_source("svo2", folder)
    frames = {s.name: list(s.frames()) for s in streams}
    return streams, frames


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    folder = tmp_path_factory.mktemp("svo2")
    rig, config, by_cam = _record(folder, seed=3)
    streams, frames = _read_all(folder)
    return folder, rig, config, by_cam, streams, frames


def test_round_trip_streams_match_the_simulator(recorded):
    folder, rig, config, by_cam, streams, frames = recorded
    assert sorted(s.name for s in streams) == sorted(c.serial for c in rig.cameras)
    scene = make_scene(MAP, rig, config)
    for s in streams:
        cam = next(c for c in rig.cameras if c.serial == s.name)
        pairs = by_cam[cam.name]
        assert len(s) == len(pairs) == len(frames[s.name])
        np.testing.assert_allclose(s.intrinsics.K, HD720.K, atol=1e-9)
        assert s.rectification.baseline_m == pytest.approx(BASELINE_M, abs=1e-12)
        np.testing.assert_array_equal(s.timestamps_ns(), [p.timestamp_ns for p in pairs])
        assert [f.timestamp_ns for f in frames[s.name]] == [p.timestamp_ns for p in pairs]
        f = frames[s.name][1]
        assert f.index == 1
        # H.264 at crf 12: the decoded left image stays within a few grey levels.
        assert np.mean(np.abs(f.image[:, :, 1].astype(float) - pairs[1].left)) < 2.0
        view = render_view(scene, cam.intrinsics, cam.world_from_cam, 1, False)
        tag = view.label >= 1
        ok = tag & np.isfinite(f.depth_m) & (f.confidence <= 50)
        assert ok.sum() > 0.3 * tag.sum()
        rel = np.abs(f.depth_m[ok] - view.depth_z_m[ok]) / view.depth_z_m[ok]
        assert np.median(rel) < 0.01, np.median(rel)
        assert np.all((f.confidence >= 1) & (f.confidence <= 100))
        # Tag corners detected in the decoded, rectified image land on the true projections.
        det = detect_tags(f.image)
        corners = MAP.corners_by_id()
        errs = [
            np.abs(project_points(HD720.K, cam.cam_from_world, corners[int(i)]) - c).max()
            for i, c in zip(det.ids, det.corners_px, strict=True)
        ]
        assert len(errs) >= 2 and np.median(errs) < 0.3, errs
        print(
            f"{s.name}: tag-pixel depth |error| median {np.median(rel) * 100:.2f} % "
            f"({ok.sum()} px with confidence <= 50 of {tag.sum()}), corner error per tag "
            f"{np.round(errs, 3)} px"
        )
    # frames(indices=...) yields just those, numbered by position.
    only = list(streams[0].frames(indices=[1]))
    assert [f.index for f in only] == [1]


def _check_calibration(rig, streams, frames):
    cached = [
        InMemoryStream(name=s.name, intrinsics=s.intrinsics, frame_list=frames[s.name])
        for s in streams
    ]
    run = calibrate(cached, MAP)
    corners = MAP.corners_by_id()
    checks = []
    for c in run.calibration.cameras:
        cam = next(k for k in rig.cameras if k.serial == c.name)
        rot_deg, trans_m = pose_error(c.world_from_cam, cam.world_from_cam)
        d_mm = np.abs(c.world_from_cam[:3, 3] - cam.world_from_cam[:3, 3]) * 1e3
        det = detect_tags(frames[c.name][0].image)
        corner_err = {
            int(i): round(float(np.abs(project_points(HD720.K, cam.cam_from_world,
                                                      corners[int(i)]) - q).max()), 3)
            for i, q in zip(det.ids, det.corners_px, strict=True)
        }  # fmt: skip
        print(
            f"{c.name}: rot {rot_deg:.3f} deg, trans {trans_m * 1e3:.1f} mm, sigma_trans "
            f"{np.round(c.marginal.sigma_trans_mm, 1)} mm, depth_scale {c.depth_scale:.4f}, "
            f"gates {'pass' if run.gates[c.name].passed else run.gates[c.name].failed}, "
            f"frame-0 corner error by tag {corner_err} px"
        )
        checks.append((c, rot_deg, trans_m, d_mm))
    for c, rot_deg, trans_m, d_mm in checks:
        assert rot_deg < 0.1, (c.name, rot_deg)
        assert trans_m < 0.005, (c.name, trans_m)
        assert run.gates[c.name].passed, run.gates[c.name].failed
        # The reported uncertainty covers the true error.
        assert np.all(d_mm < 3.0 * c.marginal.sigma_trans_mm), (d_mm, c.marginal.sigma_trans_mm)
        assert abs(c.depth_scale - 1.0) < 0.005


def test_round_trip_calibrates_the_rig(recorded, tmp_path):
    _folder, rig, _config, _by_cam, streams, frames = recorded
    _check_calibration(rig, streams, frames)


EXTRA_SEEDS = [s for s in SEEDS if s != 3]
if EXTRA_SEEDS:  # opt-in measurement on more rigs (EXTCAL_SVO2_SEEDS)

    @pytest.mark.parametrize("seed", EXTRA_SEEDS)
    def test_round_trip_calibrates_more_rigs(seed, tmp_path):
        rig, _config, _ = _record(tmp_path, seed)
        _check_calibration(rig, *_read_all(tmp_path))


def _textured_plane_pair(intr: PinholeIntrinsics, baseline_m: float, z_m: float, seed=0, blur=2.0):
    """A fronto-parallel textured plane at z_m seen by an ideal rectified pair."""
    rng = np.random.default_rng(seed)
    h, w = intr.height, intr.width
    tex = cv2.GaussianBlur(rng.uniform(0, 255, (h, 2 * w)).astype(np.float32), (0, 0), blur)
    xs, ys = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    d = np.float32(intr.fx * baseline_m / z_m)
    left = cv2.remap(tex, xs + w / 2, ys, cv2.INTER_LINEAR)
    right = cv2.remap(tex, xs + w / 2 + d, ys, cv2.INTER_LINEAR)
    return (np.clip(left, 0, 255).astype(np.uint8), np.clip(right, 0, 255).astype(np.uint8))


def test_distorted_rotated_pair_is_rectified_back(tmp_path):
    """A conf with lens distortion and a rotated right eye: the reader undoes both."""
    eye_l = CameraCalib(350.0, 350.5, 338.0, 190.0, np.array([-0.17, 0.025, 0.0004, -0.0003, 0.0]))
    eye_r = CameraCalib(349.0, 349.2, 333.0, 186.0, np.array([-0.165, 0.023, -0.0002, 0.0005, 0.0]))
    R, _ = cv2.Rodrigues(np.array([0.003, -0.004, 0.002]))
    calib = StereoCalib(
        "7001", 672, 376, "VGA", eye_l, eye_r, R, np.array([-0.12, 0.0002, -0.0003])
    )
    rect = stereo_rectification(calib)
    z = 1.5
    left_r, right_r = _textured_plane_pair(rect.intrinsics, rect.baseline_m, z)
    left_raw, right_raw = unrectify_pair(calib, left_r, right_r)
    assert np.mean(np.abs(left_raw.astype(float) - left_r)) > 10  # really distorted
    t0 = 1_700_000_000_000_000_000
    frames = [(t0 + k * 33_333_333, _bgr(left_raw), _bgr(right_raw)) for k in range(3)]
    path = write_svo2(tmp_path / "rec.svo2", 7001, iter(frames), codec="h265")
    write_zed_conf(tmp_path, calib)
    s = Svo2Stream(path)
    assert s.serial == "7001" and s.name == "7001"
    np.testing.assert_allclose(s.intrinsics.K, rect.intrinsics.K)
    f = next(s.frames())
    inner = (slice(40, -40), slice(120, -40))  # away from SGBM's left band and the borders
    got = f.image[:, :, 0].astype(np.float64)[inner]
    (dx, dy), _ = cv2.phaseCorrelate(got, left_r.astype(np.float64)[inner])
    assert abs(dx) < 0.05 and abs(dy) < 0.05  # rectified back onto the ideal pair
    assert np.corrcoef(got.ravel(), left_r[inner].ravel().astype(float))[0, 1] > 0.97
    depth = f.depth_m[inner]
    ok = np.isfinite(depth)
    assert ok.mean() > 0.8
    assert np.median(np.abs(depth[ok] - z)) / z < 0.01


def test_conf_layout_and_conventions(tmp_path):
    """Factory layout: per-resolution sections, Baseline/TY/TZ in mm, (RX, CV, RZ) Rodrigues."""
    text = "\n".join(
        [
            "[LEFT_CAM_2K]", "fx=1400.1", "fy=1400.2", "cx=1110.3", "cy=620.4",
            "k1=-0.17", "k2=0.025", "p1=0.0001", "p2=-0.0002", "k3=0.001", "",
            "[RIGHT_CAM_2K]", "fx=1401", "fy=1401", "cx=1100", "cy=615",
            "k1=-0.16", "k2=0.02", "p1=0", "p2=0", "k3=0", "",
            "[LEFT_CAM_HD]", "fx=700.05", "fy=700.1", "cx=639.7", "cy=360.2",
            "k1=-0.17", "k2=0.025", "p1=0.0001", "p2=-0.0002", "k3=0.001", "",
            "[RIGHT_CAM_HD]", "fx=700.5", "fy=700.5", "cx=634.6", "cy=357.6",
            "k1=-0.16", "k2=0.02", "p1=0", "p2=0", "k3=0", "",
            "[STEREO]", "Baseline=119.87", "TY=0.12", "TZ=-0.35",
            "CV_2K=0.0021", "CV_HD=0.0022", "RX_2K=0.0031", "RX_HD=0.0032",
            "RZ_2K=-0.0011", "RZ_HD=-0.0012", "",
            "[MISC]", "Sensor_ID=1",
        ]
    )  # fmt: skip
    (tmp_path / "SN4242.conf").write_text(text)
    c = read_zed_conf(tmp_path, 1280, 720, serial="4242")
    assert c.resolution == "HD" and c.serial == "4242"
    assert (c.left.fx, c.left.cy, c.right.cx) == (700.05, 360.2, 634.6)
    np.testing.assert_allclose(c.left.distortion, [-0.17, 0.025, 0.0001, -0.0002, 0.001])
    np.testing.assert_allclose(c.right_from_left_t_m, [-0.11987, 0.00012, -0.00035])
    R, _ = cv2.Rodrigues(np.array([0.0032, 0.0022, -0.0012]))
    np.testing.assert_allclose(c.right_from_left_R, R)
    # Not a ZED mode: the HD section is scaled (same aspect ratio, pixel-centre convention).
    half = read_zed_conf(tmp_path / "SN4242.conf", 640, 360)
    assert half.left.fx == pytest.approx(350.025)
    assert half.left.cx == pytest.approx((639.7 + 0.5) / 2 - 0.5)
    with pytest.raises(InputError, match="SN999.conf"):
        read_zed_conf(tmp_path, 1280, 720, serial="999")
    with pytest.raises(InputError, match="no calibration section"):
        read_zed_conf(tmp_path, 1920, 1200, serial="4242")
    # Newer files: fx fy cx cy per resolution, one 8-term [LEFT_DISTO] / [RIGHT_DISTO].
    newer = text.replace("k1=-0.17\nk2=0.025\np1=0.0001\np2=-0.0002\nk3=0.001\n", "")
    newer = newer.replace("k1=-0.16\nk2=0.02\np1=0\np2=0\nk3=0\n", "")
    newer += (
        "\n[LEFT_DISTO]\nk1=-0.1\nk2=0.02\np1=0.001\np2=0.002\nk3=0.003\nk4=0.01\nk5=0\nk6=0.02\n"
    )
    newer += "[RIGHT_DISTO]\nk1=-0.1\nk2=0.02\np1=0\np2=0\nk3=0\nk4=0\nk5=0\nk6=0\n"
    (tmp_path / "SN4243.conf").write_text(newer)
    n = read_zed_conf(tmp_path, 1280, 720, serial="4243")
    np.testing.assert_allclose(n.left.distortion, [-0.1, 0.02, 0.001, 0.002, 0.003, 0.01, 0, 0.02])
    assert n.right.distortion.size == 5


def test_message_layout_matches_the_documented_svo2(recorded):
    """Bytes as open-svo2 documents them: u32 total (= len - 4), u32 payload size, Annex-B
    bitstream, 56-byte footer with the u64 ns timestamp at offset 24; JSON header with a
    base64 128-byte struct carrying the serial at offset 8."""
    folder, rig, _config, by_cam, _streams, _frames = recorded
    cam = rig.cameras[0]
    with open(folder / f"HD720_SN{cam.serial}.svo2", "rb") as fh:
        reader = make_reader(fh)
        topics = {ch.topic for ch in reader.get_summary().channels.values()}
        assert {"svo_header", "svo_footer", f"Camera_SN{cam.serial}/side_by_side"} <= topics
        header = json.loads(next(reader.iter_messages(topics=["svo_header"]))[2].data)
        raw = base64.b64decode(header["header"])
        assert len(raw) == 128 == SVO_HEADER.size
        w, h, serial, fps = struct.unpack_from("<4I", raw)
        assert (w, h, serial, fps) == (1280, 720, int(cam.serial), 30)
        msgs = [
            m for _s, _c, m in reader.iter_messages(topics=[f"Camera_SN{cam.serial}/side_by_side"])
        ]
    assert FRAME_FOOTER.size == 56
    for k, m in enumerate(msgs):
        total, size = struct.unpack_from("<II", m.data)
        assert total == len(m.data) - 4 and len(m.data) == 8 + size + 56
        (ts,) = struct.unpack_from("<Q", m.data, 8 + size + 24)
        assert ts == m.log_time == by_cam[cam.name][k].timestamp_ns
        assert m.data[8:12] == b"\x00\x00\x00\x01"
    assert detect_codec(msgs[0].data[8:]) == "h264"


def test_unreadable_recordings_name_the_sdk_path(tmp_path):
    legacy = tmp_path / "old.svo"
    legacy.write_bytes(b"SVO\x00" + bytes(100))
    with pytest.raises(InputError, match="legacy .svo") as e:
        Svo2Stream(legacy)
    assert "zed_sdk" in e.value.fix
    encrypted = tmp_path / "secret.svo2"
    encrypted.write_bytes(np.random.default_rng(0).bytes(4096))
    with pytest.raises(InputError, match="encrypted") as e:
        Svo2Stream(encrypted)
    assert "zed_sdk" in e.value.fix
    # A LOSSLESS frame: not an Annex-B H.264/H.265 access unit.
    msg = pack_frame_message(b"\x89PNG" + bytes(60), 5, 64, 16, 0, True, 0)
    with pytest.raises(InputError, match="LOSSLESS") as e:
        unpack_frame_message(msg, 5)
    assert "zed_sdk" in e.value.fix
    with pytest.raises(InputError, match="legacy .svo recordings"):
        open_source("svo2", _only_svo(tmp_path))


def _only_svo(tmp_path):
    d = tmp_path / "legacy"
    d.mkdir()
    (d / "a.svo").write_bytes(b"x")
    return d


def test_a_non_numeric_optional_conf_value_is_an_input_error(tmp_path):
    """TY (optional in the factory layout) written with a decimal comma: the file, the key and
    the fix, not a ValueError traceback."""
    text = "\n".join(
        [
            "[LEFT_CAM_HD]", "fx=700", "fy=700", "cx=640", "cy=360", "",
            "[RIGHT_CAM_HD]", "fx=700", "fy=700", "cx=640", "cy=360", "",
            "[STEREO]", "Baseline=119.9", "TY=0,12", "",
        ]
    )  # fmt: skip
    (tmp_path / "SN7.conf").write_text(text)
    with pytest.raises(InputError, match=r"SN7.conf.*TY = '0,12' is not a number"):
        read_zed_conf(tmp_path / "SN7.conf", 1280, 720)


def test_missing_conf_is_named(tmp_path, recorded):
    folder, rig = recorded[:2]
    cam = rig.cameras[0]
    lonely = tmp_path / "rec.svo2"
    lonely.write_bytes((folder / f"HD720_SN{cam.serial}.svo2").read_bytes())
    with pytest.raises(InputError, match=f"SN{cam.serial}.conf"):
        Svo2Stream(lonely)


def test_sgbm_confidence_follows_the_zed_convention():
    """Textured, consistent pixels get LOW values; textureless ones HIGH (like the SDK)."""
    intr = PinholeIntrinsics(width=320, height=180, fx=300.0, fy=300.0, cx=159.5, cy=89.5)
    left, right = _textured_plane_pair(intr, 0.12, 1.2, seed=3, blur=1.0)
    left[:, 200:260] = 128
    right[:, 170:230] = 128
    depth, conf = StereoDepth(intr.fx, 0.12).compute(left, right)
    assert np.median(conf[20:-20, 80:180]) < 20
    assert np.median(conf[20:-20, 210:250]) > 90
    good = np.isfinite(depth[20:-20, 80:180])
    assert np.median(np.abs(depth[20:-20, 80:180][good] - 1.2)) < 0.012


def test_default_sgbm_mode_has_no_bias_on_slanted_faces():
    """SGBM_3WAY's few aggregation paths bias depth on strongly slanted faces (the box top seen
    at a grazing angle); the default HH4 (8 paths) does not. Rig seed 1, camera cam1."""
    rig = default_rig(MAP, n_cameras=3, seed=1, intrinsics=HD720)
    config = SimConfig(n_frames=1, seed=1)
    cam = rig.camera("cam1")
    pair = next(p for p in render_stereo_frames(MAP, rig, config) if p.camera_name == "cam1")
    view = render_view(make_scene(MAP, rig, config), HD720, cam.world_from_cam, 1, False)
    top = view.label == view.label_names.index("top")
    bias, seconds = {}, {}
    for mode in ("HH4", "SGBM_3WAY"):
        matcher = StereoDepth(HD720.fx, BASELINE_M, StereoDepthConfig(mode=mode))
        t0 = time.perf_counter()
        depth, conf = matcher.compute(pair.left, pair.right)
        seconds[mode] = round(time.perf_counter() - t0, 2)
        ok = top & np.isfinite(depth) & (conf <= 50)
        bias[mode] = round(float(np.median(depth[ok] - view.depth_z_m[ok])) * 1e3, 1)
    print(f"top-face median depth error (mm): {bias}; seconds per 1280x720 pair: {seconds}")
    assert abs(bias["HH4"]) < 4.0
    assert bias["SGBM_3WAY"] > 6.0  # the effect this default avoids


def test_sync_reads_svo2_streams_by_index(recorded):
    """sync + iter_synced_frames over .svo2 streams: timestamps from footers, frames by index."""
    folder, rig = recorded[:2]
    streams = [Svo2Stream(p, depth=False) for p in sorted(folder.glob("*.svo2"))]
    result = sync_camera_streams(streams, min_cameras=1)
    assert len(result) >= 1  # two frames per camera, clocks up to 50 ms apart
    stamps = {s.name: s.timestamps_ns() for s in streams}
    n_sets = 0
    for row, frames in zip(result.matches, iter_synced_frames(streams, result), strict=True):
        for j, name in enumerate(result.camera_names):
            if row[j] >= 0:
                assert frames[name].index == row[j]
                assert frames[name].timestamp_ns == stamps[name][row[j]]
                assert frames[name].depth_m is None
        n_sets += 1
    assert n_sets == len(result)
    assert sum(r.matched for r in result.reports.values()) == int(np.sum(result.matches >= 0))


# --- .svo2 files laid out by open-svo2's tables (tests/public_fixtures.py), not by our writer.


def _moving_sbs(n: int, w: int = 320, h: int = 96) -> list[np.ndarray]:
    rng = np.random.default_rng(11)
    base = cv2.GaussianBlur(rng.uniform(0, 255, (h, 3 * w)).astype(np.float32), (0, 0), 2.0)
    return [
        np.repeat(base[:, 4 * k : 4 * k + w, None], 3, axis=2).astype(np.uint8) for k in range(n)
    ]


def test_intra_refresh_h264_without_idr_decodes_every_frame(tmp_path, caplog):
    """An intra-refresh H.264 stream that starts without an IDR frame (x264 intra-refresh, the
    leading IDR period cut away; SPS/PPS + recovery-point SEI every 8 frames): FFmpeg's default
    decoder withholds the frames before the first recovery point; +output_corrupt gives them all
    (issue 16 item 2)."""
    images = _moving_sbs(24)
    packets = encode_h264(images, "intra-refresh=1:keyint=8:repeat-headers=1")[8:]
    assert not any(b"\x00\x00\x01\x65" in p for p in packets)  # no IDR slice (NAL type 5)
    t0 = 1_734_000_000_000_000_000
    stamps = [t0 + k * 33_366_700 for k in range(len(packets))]
    path = write_open_svo2_layout(tmp_path / "ir.svo2", 31, packets, stamps, (320, 96))
    with caplog.at_level("WARNING"):
        got = list(decode_side_by_side(probe_svo2(path)))
    assert [i for i, _t, _img in got] == list(range(16))
    assert [t for _i, t, _img in got] == stamps
    assert "intra refresh" in caplog.text
    # From the recovery point on, the pictures are the encoder's input (crf 10).
    for i, _t, img in got[8:]:
        assert np.mean(np.abs(img.astype(float) - images[8 + i])) < 3.0


def test_hd2k_stacked_top_bottom_is_split_by_the_conf(tmp_path):
    """HD2K stored left over right (2208x2484, as one SDK-free tool reports: 2 x 2208 is wider than
    H.264's 4096): the layout follows from the frame size and the conf's [LEFT_CAM_2K] (issue 16
    item 3). The rectified left image is the top half, rectified with the file's 2K numbers."""
    rng = np.random.default_rng(5)
    top, bottom = (
        cv2.GaussianBlur(rng.uniform(0, 255, (1242, 2208)).astype(np.float32), (0, 0), 3.0)
        for _ in range(2)
    )
    stacked = np.repeat(np.vstack([top, bottom])[:, :, None], 3, axis=2).astype(np.uint8)
    assert stacked.shape[:2] == (2484, 2208)
    packets = encode_h264([stacked, stacked])
    t0 = 1_734_000_000_000_000_000
    path = write_open_svo2_layout(tmp_path / "hd2k.svo2", 77, packets, [t0, t0 + 66_733_400],
                                  (2208, 2484))  # fmt: skip
    (tmp_path / "SN77.conf").write_text(ZED_2K_CONF)
    s = Svo2Stream(path, depth=False)
    assert s.layout == "top_bottom"
    assert (s.calib.resolution, s.calib.width, s.calib.height) == ("2K", 2208, 1242)
    assert s.calib.left.fx == 1064.82
    (f, _) = s.frames()
    assert f.image.shape[:2] == (1242, 2208)
    # Reference: OpenCV on the file's own numbers (stereoRectify, CALIB_ZERO_DISPARITY, alpha 0).
    kl = np.array([[1064.82, 0, 1099.05], [0, 1065.07, 628.813], [0, 0, 1]])
    kr = np.array([[1065.27, 0, 1133.31], [0, 1065.34, 654.957], [0, 0, 1]])
    dl = np.array([-0.0634518, 0.0401532, -0.000375119, 0.00074809, -0.0161231])
    dr = np.array([-0.0587747, 0.0322036, 5.85653e-05, -0.000297978, -0.0123602])
    R, _ = cv2.Rodrigues(np.array([0.00305798, 0.00391325, 0.00347634]))
    t = np.array([[-120.042], [-0.252054], [0.432304]]) * 1e-3
    R1, _R2, P1, *_ = cv2.stereoRectify(
        kl, dl, kr, dr, (2208, 1242), R, t, flags=cv2.CALIB_ZERO_DISPARITY, alpha=0
    )
    maps = cv2.initUndistortRectifyMap(kl, dl, R1, P1, (2208, 1242), cv2.CV_32FC1)
    want = cv2.remap(top, *maps, cv2.INTER_LINEAR)
    got = f.image[:, :, 0].astype(np.float32)
    inner = (slice(100, -100), slice(100, -100))
    assert np.corrcoef(got[inner].ravel(), want[inner].ravel())[0, 1] > 0.98
    other = cv2.remap(bottom, *maps, cv2.INTER_LINEAR)
    assert abs(np.corrcoef(got[inner].ravel(), other[inner].ravel())[0, 1]) < 0.1


def test_real_zed2i_conf_uses_the_sdks_8_term_lens_model(tmp_path):
    """The real ZED 2i factory file (S/N 36835247, quoted with the SDK's rectified camera in
    twetto/Rudolf-V) has both the per-resolution 5-term k's and [LEFT_DISTO]'s 8-term rational
    model. The reader uses the 8 terms, as the SDK does: OpenCV's stereoRectify on them gives the
    SDK's rectified fx/cx/cy (< 0.01 px) and baseline; the rectification maps match OpenCV's
    rational model with the file's 8 terms to < 0.01 px (issue 16 item 5)."""
    (tmp_path / f"SN{ZED2I_SERIAL}.conf").write_text(ZED2I_CONF)
    c = read_zed_conf(tmp_path, 1280, 720, serial=ZED2I_SERIAL)
    np.testing.assert_array_equal(c.left.distortion, ZED2I_LEFT_RATIONAL)
    assert c.right.distortion.size == 8 and c.right.distortion[0] == -5.1226
    rect = stereo_rectification(c)
    fx_sdk, cx_sdk, cy_sdk = ZED2I_SDK_RECT_HD
    assert abs(rect.intrinsics.fx - fx_sdk) < 0.01 and abs(rect.intrinsics.fy - fx_sdk) < 0.01
    assert abs(rect.intrinsics.cx - cx_sdk) < 0.01 and abs(rect.intrinsics.cy - cy_sdk) < 0.01
    assert abs(rect.baseline_m - ZED2I_SDK_BASELINE_M) < 1e-6
    # Where each rectified pixel samples the raw image: OpenCV's rational model on the file's
    # numbers (the ray P1^-1 [u v 1] rotated back by R1, projected with K and the 8 terms).
    K = np.array(ZED2I_LEFT_K_HD)
    R1, _R2, P1, _P2 = rectify_transforms(c)
    u, v = np.meshgrid(np.r_[0:1280:32, 1279], np.r_[0:720:24, 719])  # whole pixels, corners
    uv1 = np.stack([u.ravel(), v.ravel(), np.ones(u.size)])
    rays = (R1.T @ np.linalg.inv(P1[:, :3]) @ uv1).T
    raw, _ = cv2.projectPoints(rays, np.zeros(3), np.zeros(3), K, np.array(ZED2I_LEFT_RATIONAL))
    raw = raw.reshape(-1, 2)
    ui, vi = u.ravel(), v.ravel()
    mapped = np.stack([rect.map_left[0][vi, ui], rect.map_left[1][vi, ui]], axis=1)
    err = np.linalg.norm(mapped - raw, axis=1)
    print(f"rectification map vs OpenCV rational model: max {err.max():.5f} px")
    assert err.max() < 0.01, err.max()
    # The 5-term per-resolution model (what the reader used before) is far off at the corners.
    k5 = np.array([-0.0720847, -0.00535637, 0.00042353, 2.62033e-05, -0.0735599])
    pts = np.stack([u.ravel(), v.ravel()], axis=1).reshape(-1, 1, 2).astype(np.float64)
    a = cv2.undistortPoints(pts, K, k5, P=K).reshape(-1, 2)
    b = cv2.undistortPoints(pts, K, np.array(ZED2I_LEFT_RATIONAL), P=K).reshape(-1, 2)
    gap = np.linalg.norm(a - b, axis=1)
    print(f"5-term vs 8-term undistortion: median {np.median(gap):.2f} px, max {gap.max():.2f} px")
    assert gap.max() > 1.0


def test_real_zedx_conf_without_disto_uses_its_5_terms(tmp_path):
    """The real ZED X file (S/N 41705768, norlab-ulaval/fomo-sdk) has only [LEFT_CAM_FHD1200] with
    5 k's and no [LEFT_DISTO]: those are read, for the HD1200 size."""
    (tmp_path / f"SN{ZEDX_SERIAL}.conf").write_text(ZEDX_CONF)
    c = read_zed_conf(tmp_path, 1920, 1200, serial=ZEDX_SERIAL)
    assert c.resolution == "FHD1200" and (c.left.fx, c.left.cy) == (734.789, 606.359)
    np.testing.assert_array_equal(
        c.left.distortion, [-0.0107462, -0.0354004, -0.00023542, 0.000173096, 0.00980669]
    )
    np.testing.assert_allclose(c.right_from_left_t_m, [-0.119702, -0.000191556, 0.0000527709])


def test_every_resolution_stereolabs_writes_is_read_from_its_own_section(tmp_path, caplog):
    """A 4K ZED X One pair's SN.conf as Stereolabs' saveCalibZED writes it (tests/public_fixtures:
    `key = value`, lowercase [LEFT_CAM_4k], [LEFT_CAM_QHDPLUS] a centred crop, [LEFT_CAM_FHD] = 4K
    halved, [LEFT_CAM_FHD1200] a crop): fx, cx, cy come from each mode's own section; a size the
    file has no section for is scaled, with a warning (issue 16 item 6). K: fx 2600.5 at 4K (the
    issue's figure), cx, cy invented."""
    kl = np.array([[2600.5, 0, 1921.3], [0, 2600.7, 1079.6], [0, 0, 1]])
    kr = np.array([[2598.1, 0, 1915.2], [0, 2598.4, 1083.9], [0, 0, 1]])
    d8 = [-0.05, 0.021, 0.0002, -0.0001, 0.003, 0.41, 0.02, 0.006]
    text = save_calib_zed_4k(kl, kr, d8, d8, [-120.1, 0.2, -0.3], [0.001, 0.002, -0.0005])
    assert "[LEFT_CAM_4k]" in text and "fx = 2600.5" in text
    (tmp_path / "SN4000.conf").write_text(text)
    want = {  # mode: (width, height, fx, cx, cy) as saveCalibZED derives them from K
        "4K": (3840, 2160, 2600.5, 1921.3, 1079.6),
        "QHDPLUS": (3200, 1800, 2600.5, 1921.3 - 320, 1079.6 - 180),
        "FHD": (1920, 1080, 1300.25, 1921.3 / 2, 1079.6 / 2),
        "FHD1200": (1920, 1200, 2600.5, 1921.3 - 960, 1079.6 - 480),
    }
    R, _ = cv2.Rodrigues(np.array([0.001, 0.002, -0.0005]))
    with caplog.at_level("WARNING"):
        for res, (w, h, fx, cx, cy) in want.items():
            c = read_zed_conf(tmp_path, w, h, serial="4000")
            assert c.resolution == res
            assert c.left.fx == pytest.approx(fx, abs=1e-9), res
            assert (c.left.cx, c.left.cy) == (pytest.approx(cx), pytest.approx(cy)), res
            np.testing.assert_allclose(c.left.distortion, d8)
            np.testing.assert_allclose(c.right_from_left_t_m, [-0.1201, 0.0002, -0.0003])
            np.testing.assert_allclose(c.right_from_left_R, R, atol=1e-12)
    assert "SCALING" not in caplog.text
    with caplog.at_level("WARNING"):
        c = read_zed_conf(tmp_path, 2560, 1440, serial="4000")  # no such section: scaled
    assert "SCALING" in caplog.text and c.left.fx == pytest.approx(1300.25 * 2560 / 1920)


def test_footer_stamps_in_ms_give_the_exact_ns_log_time(tmp_path):
    """Footers holding the frame time in ms (open-svo2's sample value 1738434526000 reads like ms):
    the frame time is the MCAP log_time in ns, not ms x 1e6 (issue 16 item 8)."""
    images = _moving_sbs(3)
    packets = encode_h264(images)
    t0 = 1_738_434_526_000_123_457  # sub-ms part: lost if the ms footer were scaled
    stamps = [t0 + k * 33_366_689 for k in range(3)]
    path = write_open_svo2_layout(
        tmp_path / "ms.svo2", 12, packets, stamps, (320, 96), footer_stamp_unit="ms"
    )
    info = probe_svo2(path)
    assert info.fps == 30.0 and info.serial == "12"
    msgs = [r.timestamp_ns for r in iter_frame_records(info)]
    assert msgs == stamps
    assert [t for _i, t, _img in decode_side_by_side(info)] == stamps


def test_longer_svo_header_struct_gives_fps_when_its_serial_matches(tmp_path, caplog):
    """Older files carry a 392-byte `header` struct (issue 16 item 8). No public layout of it was
    found: the fixture assumes the first words keep open-svo2's order (width, height, serial, fps)
    and the reader trusts them only when the serial word is the stream's own."""
    packets = encode_h264(_moving_sbs(1))
    t0 = 1_734_000_000_000_000_000
    long_struct = svo2_header_struct(320, 96, 55, 15) + bytes(392 - 128)
    path = write_open_svo2_layout(
        tmp_path / "old.svo2", 55, packets, [t0], (320, 96), header_struct=long_struct
    )
    assert probe_svo2(path).fps == 15.0
    wrong = svo2_header_struct(320, 96, 56, 15) + bytes(392 - 128)
    path = write_open_svo2_layout(
        tmp_path / "odd.svo2", 55, packets, [t0], (320, 96), header_struct=wrong
    )
    with caplog.at_level("WARNING"):
        assert probe_svo2(path).fps is None
    assert "392-byte struct" in caplog.text


def test_conf_missing_one_eye_of_the_mode_names_that_section(tmp_path):
    """Issue 17 item 13: the real ZED 2i file with [LEFT_CAM_HD] deleted and an FHD pair added
    (same aspect): main scaled [LEFT_CAM_FHD] and then named [RIGHT_CAM_FHD]; now the missing
    section itself is named."""
    fhd = ZED2I_CONF.split("[LEFT_DISTO]")[0].replace("_HD]", "_FHD]")
    text = ZED2I_CONF.replace("[LEFT_CAM_HD]", "[UNUSED]", 1) + "\n" + fhd.split("[RIGHT_CAM")[0]
    (tmp_path / f"SN{ZED2I_SERIAL}.conf").write_text(text)
    with pytest.raises(InputError) as e:
        read_zed_conf(tmp_path, 1280, 720, serial=ZED2I_SERIAL)
    assert e.value.problem == (
        "no [LEFT_CAM_HD] section for 1280x720 images (the file has [RIGHT_CAM_HD] only)"
    )
    assert "unmodified factory" in e.value.fix


def test_a_damaged_frame_is_named_in_a_warning(tmp_path, caplog):
    """Issue 17 item 13: 2 kB of random bytes in one frame's H.264 data decoded half green
    without a word. FFmpeg marks that picture corrupt; the reader names the frame."""
    rng = np.random.default_rng(3)
    images = [rng.integers(0, 256, (96, 320, 3), dtype=np.uint8) for _ in range(8)]  # big packets
    packets = encode_h264(images, gop=30)
    assert len(packets[5]) > 8192
    bad = bytearray(packets[5])
    mid = len(bad) // 4
    bad[mid : mid + 2048] = rng.integers(0, 256, len(bad[mid : mid + 2048]), np.uint8).tobytes()
    packets[5] = bytes(bad)
    stamps = [1_734_000_000_000_000_000 + k * 33_366_700 for k in range(len(packets))]
    path = write_open_svo2_layout(tmp_path / "dmg.svo2", 32, packets, stamps, (320, 96))
    with caplog.at_level("WARNING"):
        got = list(decode_side_by_side(probe_svo2(path)))
    assert [i for i, _t, _img in got] == list(range(8))
    damaged = [r.getMessage() for r in caplog.records if "decoded with errors" in r.getMessage()]
    assert len(damaged) == 1 and "frame 5 decoded with errors" in damaged[0], caplog.text
    assert "intra refresh" not in caplog.text
