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
