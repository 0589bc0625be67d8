"""collect: frame_stride skips frames before they are read (streams that take positions)."""

from __future__ import annotations

import numpy as np
import pytest

from extcal_graph.camera import PinholeIntrinsics
from extcal_graph.collect import CollectConfig, collect_camera
from extcal_graph.depth_samples import DepthSamplingConfig
from extcal_graph.detect import DetectConfig
from extcal_graph.errors import ConfigError
from extcal_graph.markers import box_marker_map
from extcal_graph.sim.export import write_sim_session
from extcal_graph.sim.rig import default_rig
from extcal_graph.sim.session import SimConfig, simulate_session
from extcal_graph.sources.folder import open_session

MAP = box_marker_map()
VGA = PinholeIntrinsics(width=640, height=480, fx=560.0, fy=560.0, cx=319.5, cy=239.5)


class _Positions:
    """A folder stream that records which positions it was asked to read."""

    def __init__(self, stream):
        self._s = stream
        self.name, self.serial, self.intrinsics = stream.name, stream.serial, stream.intrinsics
        self.asked: list[int] | None = None

    def frames(self, positions=None):
        self.asked = None if positions is None else list(positions)
        return self._s.frames(positions)

    def __len__(self) -> int:
        return len(self._s)


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    rig = default_rig(MAP, n_cameras=2, seed=1, intrinsics=VGA)
    sess = simulate_session(MAP, rig, SimConfig(n_frames=7, seed=1))
    out = tmp_path_factory.mktemp("stride")
    write_sim_session(out, sess)
    return out, sess


def _collect(stream, **kw):
    return collect_camera(stream, DetectConfig(), DepthSamplingConfig(), CollectConfig(**kw))


@pytest.mark.parametrize("max_frames", [None, 6])
def test_stride_reads_only_the_used_frames(folder, max_frames):
    out, sess = folder
    stream = _Positions(open_session(out)[0])
    got = _collect(stream, frame_stride=3, max_frames=max_frames)
    n = 7 if max_frames is None else 6
    assert stream.asked == list(range(0, n, 3))
    assert got.n_frames_read == n
    # The same observations as thinning an in-memory copy of the same camera.
    ref = _collect(sess.streams[0], frame_stride=3, max_frames=max_frames)
    assert (
        [f.frame_index for f in got.frames]
        == [f.frame_index for f in ref.frames]
        == list(range(0, n, 3))
    )
    for a, b in zip(got.frames, ref.frames, strict=True):
        assert np.array_equal(a.ids, b.ids) and len(a.ids) >= 3
        np.testing.assert_allclose(a.corners_px, b.corners_px, atol=1e-9)


def test_stride_one_reads_everything(folder):
    out, _ = folder
    stream = _Positions(open_session(out)[0])
    got = _collect(stream, frame_stride=1)
    assert stream.asked is None and got.n_frames_read == 7 and len(got.frames) == 7


@pytest.mark.parametrize("bad", [0, -2, 1.5, True])
def test_bad_stride_is_a_config_error(bad):
    with pytest.raises(ConfigError, match="collect.frame_stride"):
        CollectConfig(frame_stride=bad)


# ---------------------------------------------------------------------------------------------
# collect.workers: cameras in parallel processes


def _same_observations(a, b) -> None:
    assert [o.name for o in a] == [o.name for o in b]
    for x, y in zip(a, b, strict=True):
        assert x.n_frames_read == y.n_frames_read and len(x.frames) == len(y.frames) > 0
        for f, g in zip(x.frames, y.frames, strict=True):
            assert f.frame_index == g.frame_index and np.array_equal(f.ids, g.ids)
            assert np.array_equal(f.corners_px, g.corners_px)  # bit for bit
            assert np.array_equal(f.depth.depth_m, g.depth.depth_m, equal_nan=True)
        assert np.array_equal(x.verify_depth_m, y.verify_depth_m, equal_nan=True)


def test_cameras_in_two_processes_give_the_serial_observations_bit_for_bit():
    from extcal_graph.pipeline import PipelineConfig, observe

    rig = default_rig(MAP, n_cameras=3, seed=2, intrinsics=VGA)
    sess = simulate_session(MAP, rig, SimConfig(n_frames=3, seed=2, lazy=True))
    serial = observe(sess.streams, PipelineConfig())
    ticks: dict[str, int] = {}

    def progress(name: str, n: int) -> None:
        ticks[name] = ticks.get(name, 0) + n

    cfg = PipelineConfig(collect=CollectConfig(workers=2))
    parallel = observe(sess.streams, cfg, progress)
    _same_observations(serial, parallel)
    assert ticks == {o.name: 3 for o in serial}  # every frame reported to the parent


class _Broken:
    """A stream whose frames fail with a user-facing error after the first one."""

    def __init__(self, stream):
        self._s = stream
        self.name, self.serial, self.intrinsics = stream.name, stream.serial, stream.intrinsics

    def frames(self):
        for k, f in enumerate(self._s.frames()):
            if k == 1:
                raise ConfigError(None, f"{self.name}: frame 1 is unreadable", "re-record it")
            yield f

    def __len__(self) -> int:
        return len(self._s)


def test_a_worker_error_is_raised_by_the_parent_as_in_a_serial_run():
    from extcal_graph.pipeline import PipelineConfig, observe

    rig = default_rig(MAP, n_cameras=2, seed=3, intrinsics=VGA)
    sess = simulate_session(MAP, rig, SimConfig(n_frames=2, seed=3, lazy=True))
    streams = [sess.streams[0], _Broken(sess.streams[1])]
    with pytest.raises(ConfigError, match="frame 1 is unreadable"):
        observe(streams, PipelineConfig(collect=CollectConfig(workers=2)))


@pytest.mark.parametrize("bad", [0, -1, 1.5, True])
def test_collect_workers_must_be_a_positive_integer(bad):
    with pytest.raises(ConfigError, match="collect.workers"):
        CollectConfig(workers=bad)
