"""Multi-camera frame sync on timestamps alone.

Stereolabs' multi-SVO sample starts every camera at the latest first timestamp; we do the same,
then match frames by nearest timestamp within a tolerance (default: half a frame period).
Slots follow a reference camera (the one with the most frames in the common window); where the
reference itself dropped frames, slots are interpolated across its gap so other cameras' frames
there are still matched. Matching is one-to-one: a frame joins at most one slot.
"""

from __future__ import annotations

import inspect
import logging
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from extcal_graph.errors import InputError
from extcal_graph.sources.base import CameraStream, Frame

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class CameraSyncReport:
    """Per camera: frames recorded, used in a match, missing in the recording (`dropped`: gaps
    in its timestamps, frames the camera never wrote; the engine throws none away), present
    but unmatched."""

    name: str
    n_frames: int
    matched: int
    dropped: int
    unmatched: int
    period_ns: float
    first_ns: int
    last_ns: int


@dataclass
class SyncResult:
    """matches[k, j] is the frame index of camera camera_names[j] in synced set k (-1: absent)."""

    camera_names: list[str]
    matches: np.ndarray
    slot_times_ns: np.ndarray
    reports: dict[str, CameraSyncReport]
    common_start_ns: int
    common_end_ns: int
    tolerance_ns: int
    period_ns: float
    reference: str

    def __len__(self) -> int:
        return int(self.matches.shape[0])

    def indices_of(self, name: str) -> np.ndarray:
        """The frame indices of camera `name` used by any synced set (ascending)."""
        col = self.matches[:, self.camera_names.index(name)]
        return col[col >= 0]

    def summary_lines(self) -> list[str]:
        out = [
            f"sync: {len(self)} synced sets, common start {self.common_start_ns} ns, "
            f"tolerance {self.tolerance_ns / 1e6:.1f} ms, reference {self.reference}"
        ]
        for r in self.reports.values():
            out.append(
                f"  {r.name}: {r.n_frames} frames, {r.matched} matched, {r.dropped} frames "
                f"missing in the recording (timestamp gaps), {r.unmatched} unmatched"
            )
        return out


def _period_ns(ts: np.ndarray) -> float:
    d = np.diff(ts)
    d = d[d > 0]
    if d.size == 0:
        return float("nan")
    # Drops only lengthen intervals: take the median of those near the typical one.
    m = float(np.median(d))
    return float(np.median(d[d < 1.5 * m]))


def _dropped(ts: np.ndarray, period: float) -> int:
    if ts.size < 2 or not np.isfinite(period):
        return 0
    gaps = np.diff(ts) / period
    return int(np.sum(np.maximum(np.rint(gaps) - 1, 0)))


def _slots(ref_ts: np.ndarray, period: float) -> tuple[np.ndarray, np.ndarray]:
    """Reference timestamps plus interpolated slots inside its gaps; and each slot's ref index."""
    times: list[np.ndarray] = []
    idx: list[np.ndarray] = []
    for k in range(ref_ts.size):
        times.append(ref_ts[k : k + 1].astype(np.float64))
        idx.append(np.array([k]))
        if k + 1 < ref_ts.size:
            gap = ref_ts[k + 1] - ref_ts[k]
            n = int(np.rint(gap / period))
            if n >= 2:
                fill = ref_ts[k] + gap * np.arange(1, n) / n
                times.append(fill)
                idx.append(np.full(n - 1, -1))
    return np.concatenate(times), np.concatenate(idx)


def sync_streams(
    timestamps_per_camera: Mapping[str, np.ndarray],
    tolerance_ns: int | None = None,
    min_cameras: int | None = None,
) -> SyncResult:
    """Match frames across cameras by timestamp.

    timestamps_per_camera: camera name -> frame timestamps (ns), indexed like the stream's frames.
    min_cameras: keep sets with at least this many cameras (default: all of them).
    """
    names = list(timestamps_per_camera)
    if not names:
        raise InputError(None, "no camera to sync", "give at least one recording")
    ts = {n: np.asarray(timestamps_per_camera[n], dtype=np.int64).reshape(-1) for n in names}
    for n, t in ts.items():
        if t.size == 0:
            raise InputError(None, f"camera {n} has no frames", "check its recording")
        if np.any(np.diff(t) <= 0):
            bad = int(np.argmax(np.diff(t) <= 0)) + 1
            why = "; all are 0 (an uncompressed SVO has no image timestamps)" if not t.any() else ""
            raise InputError(
                None,
                f"camera {n}: frame timestamps do not increase (frame {bad}){why}",
                "re-export the recording with image timestamps (H.264/H.265 SVO)",
            )
    periods = {n: _period_ns(t) for n, t in ts.items()}
    finite = [p for p in periods.values() if np.isfinite(p)]
    period = float(np.median(finite)) if finite else 33_333_333.0
    tol = int(period / 2) if tolerance_ns is None else int(tolerance_ns)
    start = int(max(t[0] for t in ts.values()))
    end = int(min(t[-1] for t in ts.values()))
    need = len(names) if min_cameras is None else max(1, min(int(min_cameras), len(names)))

    def window(t: np.ndarray) -> np.ndarray:
        return np.nonzero((t >= start - tol) & (t <= end + tol))[0]

    if end + tol < start - tol:
        log.warning("sync: the recordings do not overlap in time (start %d > end %d)", start, end)
        matches = np.zeros((0, len(names)), dtype=np.int64)
        slot_times = np.zeros(0)
        reference = names[0]
    else:
        reference = max(names, key=lambda n: (window(ts[n]).size, -names.index(n)))
        ref_idx = window(ts[reference])
        slot_times, slot_ref = _slots(ts[reference][ref_idx], period)
        slot_ref = np.where(slot_ref >= 0, ref_idx[np.maximum(slot_ref, 0)], -1)
        cols = []
        for n in names:
            cols.append(slot_ref if n == reference else _assign(ts[n], slot_times, tol))
        matches = np.stack(cols, axis=1)
        keep = np.sum(matches >= 0, axis=1) >= need
        matches, slot_times = matches[keep], slot_times[keep]

    reports = {}
    for j, n in enumerate(names):
        used = int(np.sum(matches[:, j] >= 0))
        reports[n] = CameraSyncReport(
            name=n,
            n_frames=int(ts[n].size),
            matched=used,
            dropped=_dropped(ts[n], periods[n] if np.isfinite(periods[n]) else period),
            unmatched=int(ts[n].size) - used,
            period_ns=periods[n],
            first_ns=int(ts[n][0]),
            last_ns=int(ts[n][-1]),
        )
    result = SyncResult(
        camera_names=names,
        matches=matches,
        slot_times_ns=np.rint(slot_times).astype(np.int64),
        reports=reports,
        common_start_ns=start,
        common_end_ns=end,
        tolerance_ns=tol,
        period_ns=period,
        reference=reference,
    )
    for line in result.summary_lines():
        log.info(line)
    return result


def _assign(t: np.ndarray, slots: np.ndarray, tol: int) -> np.ndarray:
    """Nearest frame of `t` to each slot within tol; one-to-one (a frame keeps its nearest slot)."""
    out = np.full(slots.size, -1, dtype=np.int64)
    if t.size == 0 or slots.size == 0:
        return out
    pos = np.searchsorted(t, slots)
    lo = np.clip(pos - 1, 0, t.size - 1)
    hi = np.clip(pos, 0, t.size - 1)
    pick = np.where(np.abs(t[lo] - slots) <= np.abs(t[hi] - slots), lo, hi)
    err = np.abs(t[pick] - slots)
    ok = err <= tol
    # One-to-one: when two slots pick the same frame, only the nearer slot keeps it.
    order = np.lexsort((err, pick))
    first = np.ones(order.size, dtype=bool)
    first[1:] = pick[order][1:] != pick[order][:-1]
    winner = np.zeros(slots.size, dtype=bool)
    winner[order[first]] = True
    sel = ok & winner
    out[sel] = pick[sel]
    return out


def stream_timestamps(stream: CameraStream) -> np.ndarray:
    """A stream's frame timestamps, cheaply when it offers timestamps_ns: a method (svo2, ROS 2
    bag, ZED SDK) or an array read with the recording (folder); otherwise by reading frames."""
    stamps = getattr(stream, "timestamps_ns", None)
    if callable(stamps):
        stamps = stamps()
    if stamps is not None:
        return np.asarray(stamps, dtype=np.int64)
    return np.array([f.timestamp_ns for f in stream.frames()], dtype=np.int64)


def sync_camera_streams(
    streams: Sequence[CameraStream], tolerance_ns: int | None = None, min_cameras: int | None = None
) -> SyncResult:
    """sync_streams over CameraStreams (names must be unique)."""
    names = [s.name for s in streams]
    if len(set(names)) != len(names):
        raise InputError(None, f"camera names are not unique: {names}", "rename the recordings")
    return sync_streams({s.name: stream_timestamps(s) for s in streams}, tolerance_ns, min_cameras)


def iter_synced_frames(
    streams: Sequence[CameraStream], result: SyncResult
) -> Iterator[dict[str, Frame]]:
    """Yield {camera name: Frame} per synced set, reading every stream once, in lockstep.

    Streams whose frames() accepts `indices` (svo2, ROS 2 bag, ZED SDK) or `positions` (folder)
    only read the frames that are used.
    """
    by_name = {s.name: s for s in streams}
    iters: dict[str, Iterator[tuple[int, Frame]]] = {}
    for n in result.camera_names:
        s = by_name[n]
        params = inspect.signature(s.frames).parameters
        used = result.indices_of(n).tolist()
        if "indices" in params:
            # Such streams number frames by their position: Frame.index is that position.
            iters[n] = ((f.index, f) for f in s.frames(indices=used))
        elif "positions" in params:
            # Folder streams read exactly the rows asked for, in order (Frame.index is the
            # recording's own frame number).
            iters[n] = _numbered(used, s.frames(positions=used))
        else:
            iters[n] = enumerate(s.frames())
    current: dict[str, tuple[int, Frame] | None] = {n: None for n in result.camera_names}
    try:
        for row in result.matches:
            out = {}
            for j, n in enumerate(result.camera_names):
                want = int(row[j])
                if want < 0:
                    continue
                item = current[n]
                while item is None or item[0] < want:
                    item = next(iters[n], None)
                    if item is None:
                        raise InputError(
                            getattr(by_name[n], "path", None),
                            f"camera {n} ended before its frame {want}",
                            "the recording is truncated; re-copy it",
                        )
                current[n] = item
                if item[0] != want:
                    raise InputError(
                        getattr(by_name[n], "path", None),
                        f"camera {n}: frame {want} missing from the stream (got {item[0]})",
                        "the recording is damaged; re-copy it",
                    )
                out[n] = item[1]
            yield out
    finally:
        for it in iters.values():
            close = getattr(it, "close", None)
            if close is not None:
                close()


def _numbered(positions: list[int], frames: Iterator[Frame]) -> Iterator[tuple[int, Frame]]:
    """(position, frame) pairs; closing this closes `frames` (a folder reader's threads)."""
    try:
        yield from zip(positions, frames, strict=False)
    finally:
        close = getattr(frames, "close", None)
        if close is not None:
            close()
