"""Per-camera frame times from a CSV (docs/recordings-video.md, "Frame times").

Two layouts, told apart by the header (any other header is refused, naming its columns):

- caliscope's `timestamps.csv`: `sync_index, cam_id, frame_index, frame_time` (older caliscope
  writes `port` for `cam_id`); one file for every camera; `frame_time` in seconds. A camera's rows
  sorted by `frame_index` are its video's frames in order. `sync_index` (caliscope's own grouping)
  is read but not used: extcal-graph matches frames across cameras by time (extcal_graph/sync.py).
- plain: `frame, timestamp_ns`: one camera; `frame` the 0-based frame number in the video,
  `timestamp_ns` integer nanoseconds.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from extcal_graph.errors import InputError

CALISCOPE_COLUMNS = ("sync_index", "cam_id", "frame_index", "frame_time")
PLAIN_COLUMNS = ("frame", "timestamp_ns")
FIX_LAYOUT = (
    "write the header `frame,timestamp_ns` (one camera: 0-based frame number, integer ns) or "
    "caliscope's `sync_index,cam_id,frame_index,frame_time` (all cameras, seconds)"
)


@dataclass(frozen=True)
class FrameTimes:
    """One file's frame times: {camera key: timestamps_ns in frame order}; `layout` says which
    header it had (camera key: str(cam_id) for caliscope, "" for the plain layout)."""

    path: Path
    layout: str  # "caliscope" | "plain"
    timestamps_ns: dict[str, np.ndarray]


def _rows(path: Path) -> tuple[list[str], list[tuple[int, list[str]]]]:
    if not path.is_file():
        raise InputError(path, "frame-times file does not exist", "check source.timestamps")
    try:
        with open(path, newline="", encoding="utf-8-sig") as f:
            rows = [(n, r) for n, r in enumerate(csv.reader(f), 1) if any(c.strip() for c in r)]
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise InputError(path, f"cannot be read as CSV ({exc})", FIX_LAYOUT) from None
    if len(rows) < 2:
        raise InputError(path, "holds no frame times (header only or empty)", FIX_LAYOUT)
    header = [c.strip().lower() for c in rows[0][1]]
    return header, rows[1:]


def _column(path: Path, rows, col: int, name: str, kind: type) -> np.ndarray:
    out = []
    for line, row in rows:
        try:
            out.append(kind(row[col].strip()))
        except (IndexError, ValueError):
            value = row[col] if col < len(row) else "(missing)"
            what = "an integer" if kind is int else "a number"
            raise InputError(
                path,
                f"line {line}: {name} {value!r} is not {what}",
                FIX_LAYOUT,
            ) from None
    return np.array(out)


def _check_increasing(path: Path, cam: str, ts: np.ndarray) -> None:
    bad = np.flatnonzero(np.diff(ts) <= 0)
    if bad.size:
        k = int(bad[0]) + 1
        who = f"camera {cam}: " if cam else ""
        raise InputError(
            path,
            f"{who}frame times do not increase at frame {k} ({ts[k]} ns after {ts[k - 1]} ns)",
            "give each frame its own exposure or arrival time, in frame order",
        )


def read_frame_times(path: str | Path) -> FrameTimes:
    """Parse a frame-times CSV in either layout; InputError naming the file and line."""
    path = Path(path)
    header, rows = _rows(path)
    cols = {c: i for i, c in enumerate(header)}
    if "port" in cols and "cam_id" not in cols:
        cols["cam_id"] = cols.pop("port")
    if set(cols) == set(CALISCOPE_COLUMNS):
        cam = _column(path, rows, cols["cam_id"], "cam_id", int)
        frame = _column(path, rows, cols["frame_index"], "frame_index", int)
        sec = _column(path, rows, cols["frame_time"], "frame_time", float)
        if not np.all(np.isfinite(sec)):
            raise InputError(path, "a frame_time is not finite", "write seconds as numbers")
        out = {}
        for c in sorted(set(cam.tolist())):
            sel = cam == c
            order = np.argsort(frame[sel], kind="stable")
            f = frame[sel][order]
            if np.any(np.diff(f) == 0):
                dup = int(f[np.flatnonzero(np.diff(f) == 0)[0]])
                raise InputError(
                    path,
                    f"camera {c}: frame_index {dup} appears twice",
                    "list each frame of each camera once",
                )
            ts = np.rint(sec[sel][order] * 1e9).astype(np.int64)
            _check_increasing(path, str(c), ts)
            out[str(c)] = ts
        return FrameTimes(path, "caliscope", out)
    if set(cols) == set(PLAIN_COLUMNS):
        frame = _column(path, rows, cols["frame"], "frame", int)
        ts = _column(path, rows, cols["timestamp_ns"], "timestamp_ns", int).astype(np.int64)
        if not np.array_equal(frame, np.arange(frame.size)):
            k = int(np.flatnonzero(frame != np.arange(frame.size))[0])
            raise InputError(
                path,
                f"frame numbers must run 0, 1, 2, ... (row {k + 1} has frame {frame[k]})",
                "list every frame of the video once, in order, numbered from 0",
            )
        _check_increasing(path, "", ts)
        return FrameTimes(path, "plain", {"": ts})
    raise InputError(
        path,
        f"unknown columns {', '.join(header)!s}: neither the plain layout "
        f"({', '.join(PLAIN_COLUMNS)}) nor caliscope's ({', '.join(CALISCOPE_COLUMNS)})",
        FIX_LAYOUT,
    )
