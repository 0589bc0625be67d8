#!/usr/bin/env python3
"""CPU time per stage of the .svo2 path (docs/benchmarks.md, speed section): one simulated
camera at 1920x1080 written as .svo2 (H.264, crf 12), then decode (PyAV), rectify (BGR and
grey), detect (TagTracker) and stereo (tag region at full and half resolution; one whole pair
in bands and in one call, with the peak memory each adds), each over the same frames. CPU
seconds (process_time) are given because other jobs share the machine.

    uv run python scripts/bench/svo2_stages.py --frames 10
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import av
import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from speed import write_input  # noqa: E402

from extcal_graph.detect import DetectConfig, TagTracker, to_grey  # noqa: E402
from extcal_graph.sources.stereo_depth import StereoDepth, StereoDepthConfig  # noqa: E402
from extcal_graph.sources.svo2 import Svo2Stream, detect_codec, iter_frame_records  # noqa: E402


def _peak_mb() -> float:
    """This process's peak resident memory so far (VmHWM)."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return float(line.split()[1]) / 1024.0
    return float("nan")


def _cpu_ms(fn, n: int) -> float:
    c0 = time.process_time()
    fn()
    return 1e3 * (time.process_time() - c0) / n


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--frames", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    n = args.frames
    with tempfile.TemporaryDirectory(prefix="svo2_stages_") as tmp:
        path = next(write_input("svo2", 1, n, Path(tmp), args.seed).glob("*.svo2"))
        s = Svo2Stream(path)
        records = list(iter_frame_records(s.info))

        def decode(fmt: str) -> list:
            ctx = av.CodecContext.create(detect_codec(records[0].payload), "r")
            out = []
            for rec in records:
                out += [f.to_ndarray(format=fmt) for f in ctx.decode(av.Packet(rec.payload))]
            out += [f.to_ndarray(format=fmt) for f in ctx.decode(None)]
            return out

        sbs: list = []
        print(f"decode to BGR: {_cpu_ms(lambda: sbs.extend(decode('bgr24')), n):.1f} ms CPU/frame")
        print(f"decode to grey: {_cpu_ms(lambda: decode('gray'), n):.1f} ms CPU/frame")
        w = sbs[0].shape[1] // 2
        pairs: list = []
        ms = _cpu_ms(
            lambda: pairs.extend(s.rectification.rectify(x[:, :w], x[:, w:]) for x in sbs), n
        )
        print(f"rectify BGR pair: {ms:.1f} ms CPU/frame")
        grey = [cv2.cvtColor(x, cv2.COLOR_BGR2GRAY) for x in sbs]
        ms = _cpu_ms(lambda: [s.rectification.rectify(g[:, :w], g[:, w:]) for g in grey], n)
        print(f"rectify grey pair: {ms:.1f} ms CPU/frame")
        tracker = TagTracker(DetectConfig())
        dets: list = []
        ms = _cpu_ms(lambda: dets.extend(tracker.detect(to_grey(left)) for left, _ in pairs), n)
        print(f"detect (TagTracker): {ms:.1f} ms CPU/frame")
        for name, cfg in (
            ("HH4 tag region", StereoDepthConfig()),
            ("HH4 half resolution tag region", StereoDepthConfig(scale=0.5)),
        ):
            m = StereoDepth(s.intrinsics.fx, s.rectification.baseline_m, cfg)
            ms = _cpu_ms(
                lambda m=m: [
                    m.compute_near(left, right, d.corners_px)
                    for (left, right), d in zip(pairs, dets, strict=True)
                ],
                n,
            )
            print(f"stereo {name}: {ms:.1f} ms CPU/frame")
        m = StereoDepth(s.intrinsics.fx, s.rectification.baseline_m)
        base = _peak_mb()
        ms = _cpu_ms(lambda: m.compute(*pairs[0]), 1)
        banded = _peak_mb() - base
        print(f"stereo HH4 whole pair (bands): {ms:.0f} ms CPU, peak +{banded:.0f} MB")
        one = StereoDepth(
            s.intrinsics.fx, s.rectification.baseline_m, StereoDepthConfig(band_rows=0)
        )
        ms = _cpu_ms(lambda: one.compute(*pairs[0]), 1)  # after the banded one: VmHWM only grows
        print(
            f"stereo HH4 whole pair (one call): {ms:.0f} ms CPU, peak +{_peak_mb() - base:.0f} MB"
        )
        share = np.mean([len(d.ids) for d in dets])
        print(f"({n} frames, {share:.1f} tags per frame)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
