"""ZED SDK source: what can run without the SDK (no CUDA here): the clear error, the parameter
mapping, and the frame conversions on arrays shaped like the SDK's. Playback itself is untested."""

from __future__ import annotations

import importlib.util
from types import SimpleNamespace

import numpy as np
import pytest

from extcal_graph.errors import InputError
from extcal_graph.sources.discover import open_source
from extcal_graph.sources.zed_sdk import (
    ZedSdkSettings,
    apply_parameters,
    bgra_to_bgr,
    import_pyzed,
    sdk_confidence,
    sdk_depth_to_m,
    zed_sdk_parameters,
)


def _sdk_installed() -> bool:
    try:
        return importlib.util.find_spec("pyzed.sl") is not None
    except ModuleNotFoundError:
        return False


needs_no_sdk = pytest.mark.skipif(_sdk_installed(), reason="the ZED SDK is installed here")


@needs_no_sdk
def test_missing_sdk_points_to_the_sdk_free_path(tmp_path):
    rec = tmp_path / "HD720_SN1234.svo2"
    rec.write_bytes(b"\x89MCAP0\r\n")
    with pytest.raises(InputError) as e:
        import_pyzed(rec)
    assert "pyzed.sl" in e.value.problem
    assert "source=svo2" in e.value.fix and "SN<serial>.conf" in e.value.fix
    assert "pip install pyzed" in e.value.fix  # warns off the unrelated PyPI package
    with pytest.raises(InputError, match="pyzed.sl"):
        open_source("zed_sdk", tmp_path)


def test_parameters_set_units_thresholds_and_self_calibration_explicitly():
    p = zed_sdk_parameters(ZedSdkSettings(depth_confidence_threshold=30, depth_mode="neural_plus"))
    assert p.init["coordinate_units"] == ("UNIT", "METER")
    assert p.init["depth_mode"] == ("DEPTH_MODE", "NEURAL_PLUS")
    assert p.init["camera_disable_self_calib"] is True
    assert p.init["svo_real_time_mode"] is False
    assert p.runtime["confidence_threshold"] == 30
    assert p.runtime["texture_confidence_threshold"] == 100
    assert p.runtime["enable_depth"] is True
    assert "depth_minimum_distance" not in p.init
    p2 = zed_sdk_parameters(ZedSdkSettings(depth_minimum_distance_m=0.5))
    assert p2.init["depth_minimum_distance"] == 0.5  # metres, like coordinate_units
    with pytest.raises(ValueError, match="1..100"):
        zed_sdk_parameters(ZedSdkSettings(depth_confidence_threshold=0))


def test_apply_parameters_resolves_enum_members():
    sl = SimpleNamespace(
        UNIT=SimpleNamespace(METER="UNIT.METER"),
        COORDINATE_SYSTEM=SimpleNamespace(IMAGE="CS.IMAGE"),
        DEPTH_MODE=SimpleNamespace(NEURAL="DM.NEURAL"),
    )
    target = SimpleNamespace()
    apply_parameters(sl, target, zed_sdk_parameters().init)
    assert target.coordinate_units == "UNIT.METER"
    assert target.depth_mode == "DM.NEURAL"
    assert target.camera_disable_self_calib is True


def test_frame_conversions():
    bgra = np.zeros((2, 3, 4), np.uint8)
    bgra[..., 0], bgra[..., 1], bgra[..., 2], bgra[..., 3] = 10, 20, 30, 255
    bgr = bgra_to_bgr(bgra)
    assert bgr.shape == (2, 3, 3) and bgr.flags["C_CONTIGUOUS"]
    assert tuple(bgr[0, 0]) == (10, 20, 30)
    bgra[0, 0, 0] = 99
    assert bgr[0, 0, 0] == 10  # a copy: sl.Mat buffers are reused by the next grab
    depth = np.array([[1.25, np.inf, -np.inf], [np.nan, 0.0, 3.5]], np.float32)
    d = sdk_depth_to_m(depth)
    assert d.dtype == np.float32
    assert d[0, 0] == 1.25 and d[1, 2] == 3.5  # metres already: no scaling
    assert np.isnan(d[0, 1]) and np.isnan(d[0, 2]) and np.isnan(d[1, 0]) and np.isnan(d[1, 1])
    assert np.isinf(depth[0, 1])  # input untouched
    conf = sdk_confidence(np.array([[1.0, 57.5], [np.nan, 100.0]], np.float32))
    np.testing.assert_array_equal(conf, [[1.0, 57.5], [100.0, 100.0]])
    with pytest.raises(ValueError):
        bgra_to_bgr(np.zeros((2, 3, 3), np.uint8))
