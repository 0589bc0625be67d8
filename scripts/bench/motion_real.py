"""Camera time offsets and target motion on the real recordings (issue 14 item 4): each whole
recording calibrated with target.motion.model=none and =interpolate; per camera the
reprojection RMSE, the relative pose against the recording's own reference (caliscope's
camera_array.toml; TagSLAM's reference.bag.bz2), relative to an anchor camera, and the
estimated clock offsets (ms, with sigma).

    python3 -m uv run python scripts/bench/motion_real.py --cache /tmp/real_cache
        [--recordings caliscope,tagslam] [--set KEY=VALUE ...]

The detections are read (and cached) exactly as scripts/bench/real.py does (same cache files).
"""

from __future__ import annotations

import argparse
import pickle
import sys
import time
import tomllib
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import real  # noqa: E402  (scripts/bench/real.py: the recordings' loaders)

from extcal_graph.geometry import invert_pose  # noqa: E402
from extcal_graph.observations.tagslam import (  # noqa: E402
    read_tagslam_reference,
    relative_pose_differences,
)
from extcal_graph.pipeline import calibrate_with_ground  # noqa: E402

MODELS = ("none", "interpolate")


def reference_poses(name: str, path: Path) -> tuple[dict[str, np.ndarray], str]:
    """(world_from_cam of the recording's own calibration, anchor camera)."""
    if name == "caliscope":
        arr = tomllib.loads((path / "camera_array.toml").read_text())["cameras"]
        out = {}
        for key, c in arr.items():
            cam_from_world = np.eye(4)
            cam_from_world[:3, :3], cam_from_world[:3, 3] = c["rotation"], c["translation"]
            out[f"cam_{key}"] = invert_pose(cam_from_world)
        return out, "cam_0"
    return read_tagslam_reference(path / "reference.bag.bz2").rig_from_cam, "cam5"


def load(name: str, path: Path, cache: Path | None):
    loader, _ = real.RECORDINGS[name]
    cached = cache / f"{name}.pickle" if cache else None
    if cached is not None and cached.is_file():
        return pickle.loads(cached.read_bytes())
    obs, marker_map, cfg, inputs = loader(path)
    if cached is not None:
        cached.parent.mkdir(parents=True, exist_ok=True)
        cached.write_bytes(pickle.dumps((obs, marker_map, cfg, inputs)))
    return obs, marker_map, cfg, inputs


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--recordings", default="caliscope,tagslam")
    ap.add_argument("--caliscope", type=Path, default=real.CALISCOPE)
    ap.add_argument("--tagslam", type=Path, default=real.TAGSLAM)
    ap.add_argument("--cache", type=Path, help="detections cache (scripts/bench/real.py's)")
    ap.add_argument("--models", default=",".join(MODELS))
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    a = ap.parse_args(argv)
    for name in a.recordings.split(","):
        path = getattr(a, name)
        if not path.is_dir():
            print(f"error: {name}: {path} not found", file=sys.stderr)
            return 4
        obs, marker_map, _, inputs = load(name, path, a.cache)
        ref, anchor = reference_poses(name, path)
        for model in a.models.split(","):
            cfg = real.engine_config(*inputs["overrides"], *a.set, f"target.motion.model={model}")
            t0 = time.perf_counter()
            result, _, _, more = calibrate_with_ground(obs, marker_map, cfg)
            dt = time.perf_counter() - t0
            est = {c.name: c.world_from_cam for c in result.cameras if c.world_from_cam is not None}
            diff = relative_pose_differences(est, ref, anchor=anchor)
            offsets = more["moving_target"].get("time_offsets", {})
            print(f"== {name}, target.motion.model={model} ({dt:.0f} s), vs its reference, "
                  f"relative to {anchor}")  # fmt: skip
            print("| camera | RMSE px | vs reference mm | deg | clock offset ms | sigma ms |")
            print("|---|---|---|---|---|---|")
            for c in result.cameras:
                mm, deg = diff.get(c.name, (float("nan"), float("nan")))
                o = offsets.get(c.name)
                off = f"{o['offset_ms']:.2f} | {o['sigma_ms']}" if o else "- | -"
                rmse = c.reprojection_rmse_px
                print(f"| {c.name} | {rmse:.3f} | {mm:.1f} | {deg:.3f} | {off} |"
                      if rmse is not None else f"| {c.name} | - | - | - | {off} |")  # fmt: skip
            print(f"dropped views: {len(more['moving_target']['views_dropped'])}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
