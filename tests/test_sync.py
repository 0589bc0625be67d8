"""Multi-camera sync against simulated clocks: start offsets up to 5 s, 1 ms jitter, 5 % drops."""

from __future__ import annotations

import numpy as np
import pytest

from extcal_graph.camera import PinholeIntrinsics
from extcal_graph.errors import InputError
from extcal_graph.sources.base import Frame, InMemoryStream
from extcal_graph.sync import iter_synced_frames, sync_camera_streams, sync_streams

PERIOD_NS = 33_333_333
T0 = 1_700_000_000_000_000_000


def simulate_clocks(seed: int, n_cameras=4, duration_s=20.0, phase_spread_ns=12_000_000):
    """Per camera: observed timestamps, the world slot of each kept frame, interior drop count.

    Camera c's frame k is captured at true time start_c + k * period_c (period off by <= 30 ppm),
    stamped with +-1 ms uniform jitter; 5 % of frames are dropped at random. The sub-frame phases
    of all cameras lie within `phase_spread_ns`, so frames of one world slot are captured within
    that spread and the nearest-timestamp truth is unambiguous despite the jitter.
    """
    rng = np.random.default_rng(seed)
    base_phase = rng.uniform(0, PERIOD_NS)
    out = {}
    for c in range(n_cameras):
        whole_frames = int(rng.integers(0, int(5e9 // PERIOD_NS)))  # start up to 5 s late
        phase = base_phase + rng.uniform(0, phase_spread_ns)
        start = T0 + whole_frames * PERIOD_NS + phase
        period = PERIOD_NS * (1.0 + rng.uniform(-30e-6, 30e-6))
        n = int(duration_s * 1e9 / PERIOD_NS)
        k = np.arange(n)
        true_t = start + k * period
        keep = rng.random(n) >= 0.05
        keep[0] = True  # the first frame defines the start; keep it observable
        stamps = np.rint(true_t + rng.uniform(-1e6, 1e6, n)).astype(np.int64)[keep]
        slot = np.floor(
            (true_t - (T0 + base_phase) + 0.5 * (PERIOD_NS - phase_spread_ns)) / PERIOD_NS
        ).astype(np.int64)[keep]
        kept_idx = np.nonzero(keep)[0]
        interior_drops = int(kept_idx[-1] - kept_idx[0] + 1 - kept_idx.size)
        out[f"cam{c}"] = (stamps, slot, interior_drops)
    return out


def truth_sets(sim):
    """World slots in which every camera has a frame, as rows of per-camera frame indices."""
    names = list(sim)
    common = None
    for n in names:
        s = set(sim[n][1].tolist())
        common = s if common is None else common & s
    rows = []
    for slot in sorted(common):
        rows.append([int(np.nonzero(sim[n][1] == slot)[0][0]) for n in names])
    return np.array(rows, dtype=np.int64).reshape(-1, len(names))


@pytest.mark.parametrize("seed", range(6))
def test_every_match_is_correct(seed):
    sim = simulate_clocks(seed)
    res = sync_streams({n: v[0] for n, v in sim.items()})
    expected = truth_sets(sim)
    assert res.matches.shape == expected.shape
    np.testing.assert_array_equal(res.matches, expected)
    assert res.common_start_ns == max(v[0][0] for v in sim.values())
    assert res.tolerance_ns == pytest.approx(PERIOD_NS / 2, rel=1e-3)
    for n, (stamps, _slot, drops) in sim.items():
        r = res.reports[n]
        assert r.n_frames == stamps.size
        assert r.matched == expected.shape[0]
        assert r.unmatched == stamps.size - expected.shape[0]
        assert r.dropped == drops
    # 20 s recordings starting up to 5 s apart keep >= 15 s in common, minus ~5 % drops per camera.
    assert len(res) > 0.7 * 15 * 30


@pytest.mark.parametrize("seed", range(4))
def test_arbitrary_phases_match_only_nearest_neighbours(seed):
    """Phases anywhere in the period: every match is still within tolerance + jitter, one-to-one."""
    sim = simulate_clocks(seed + 100, phase_spread_ns=PERIOD_NS - 1)
    ts = {n: v[0] for n, v in sim.items()}
    res = sync_streams(ts)
    assert len(res) > 300
    for j, n in enumerate(res.camera_names):
        col = res.matches[:, j]
        assert np.all(col >= 0)
        assert np.unique(col).size == col.size
        assert np.all(np.diff(col) > 0)
        assert np.all(np.abs(ts[n][col] - res.slot_times_ns) <= res.tolerance_ns)


def test_partial_sets_and_tolerance():
    ts = {
        "a": T0 + np.arange(10) * PERIOD_NS,
        "b": T0 + 2_000_000 + np.delete(np.arange(10), [3, 4]) * PERIOD_NS,
        "c": T0 + 10_000_000 + np.arange(10) * PERIOD_NS,
    }
    full = sync_streams(ts)
    assert full.reference == "a"
    assert len(full) == 8
    np.testing.assert_array_equal(full.indices_of("b"), np.arange(8))
    np.testing.assert_array_equal(full.indices_of("c"), [0, 1, 2, 5, 6, 7, 8, 9])
    assert full.reports["b"].dropped == 2 and full.reports["b"].unmatched == 0
    assert full.reports["c"].matched == 8 and full.reports["c"].unmatched == 2
    # issue 17 item 14: "2 dropped" read as frames the engine threw away
    line = next(x for x in full.summary_lines() if x.startswith("  b:"))
    assert "2 frames missing in the recording" in line and "dropped" not in line, line
    assert len(sync_streams(ts, min_cameras=2)) == 10
    tight = sync_streams(ts, tolerance_ns=5_000_000)
    assert len(tight) == 0 and tight.reports["c"].matched == 0
    # The common start is c's first frame (T0 + 10 ms): a0, b0 lie more than 5 ms before it.
    pairs = sync_streams(ts, tolerance_ns=5_000_000, min_cameras=2)
    assert len(pairs) == 7 and pairs.reports["c"].matched == 0
    assert pairs.indices_of("a")[0] == 1


def test_rejects_non_increasing_timestamps():
    with pytest.raises(InputError, match="do not increase"):
        sync_streams({"a": np.zeros(5, dtype=np.int64), "b": np.arange(5)})


def test_iter_synced_frames_reads_streams_in_lockstep():
    intr = PinholeIntrinsics(width=4, height=3, fx=1.0, fy=1.0, cx=1.5, cy=1.0)
    sim = simulate_clocks(7, n_cameras=3, duration_s=3.0)
    streams = []
    for n, (stamps, _slot, _d) in sim.items():
        frames = [
            Frame(index=k, timestamp_ns=int(t), image=np.full((3, 4), k % 256, dtype=np.uint8))
            for k, t in enumerate(stamps)
        ]
        streams.append(InMemoryStream(name=n, intrinsics=intr, frame_list=frames))
    res = sync_camera_streams(streams)
    sets = list(iter_synced_frames(streams, res))
    assert len(sets) == len(res)
    for row, got in zip(res.matches, sets, strict=True):
        for j, n in enumerate(res.camera_names):
            assert got[n].index == row[j]
            assert got[n].timestamp_ns == sim[n][0][row[j]]


def test_iter_synced_frames_reads_only_the_used_folder_rows(tmp_path):
    """A folder stream is asked only for the rows the synced sets use."""
    from extcal_graph.sources.folder import FolderCameraStream, write_camera

    intr = PinholeIntrinsics(width=4, height=3, fx=1.0, fy=1.0, cx=1.5, cy=1.0)
    a = [Frame(k, T0 + k * PERIOD_NS, np.full((3, 4), k, np.uint8)) for k in range(8)]
    b = [Frame(10 + k, T0 + (k + 5) * PERIOD_NS, np.full((3, 4), 50 + k, np.uint8))
         for k in range(8)]  # fmt: skip
    folder_a = write_camera(tmp_path / "a", InMemoryStream("a", intr, a))
    asked: list[int] = []

    class Reader(FolderCameraStream):
        def read_frame(self, p):
            asked.append(p)
            return super().read_frame(p)

    streams = [Reader(folder_a, prefetch=0), InMemoryStream("b", intr, b)]
    res = sync_camera_streams(streams)
    assert len(res) == 3  # a's rows 5..7 meet b's first three frames
    sets = list(iter_synced_frames(streams, res))
    assert asked == [5, 6, 7]
    assert [int(s["a"].image[0, 0]) for s in sets] == [5, 6, 7]
    assert [int(s["b"].image[0, 0]) for s in sets] == [50, 51, 52]
