"""Write a simulated session in the open folder format, with its truth and marker map beside it."""

from __future__ import annotations

import json
from pathlib import Path

from extcal_graph.atomic import write_text_atomic
from extcal_graph.markers import save_marker_map
from extcal_graph.sim.session import SimSession

TRUTH_FILE = "truth.json"
MARKER_MAP_FILE = "marker_map.parquet"


def write_sim_session(
    out_dir: str | Path,
    session: SimSession,
    depth_format: str = "npy",
    overwrite: bool = False,
    png_compression: int | None = None,
) -> Path:
    """Write `session` to out_dir: one camera folder per stream (sources.folder.write_session),
    plus truth.json (SimTruth.to_json) and marker_map.parquet. Returns out_dir."""
    from extcal_graph.sources.folder import write_session

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_session(out, session.streams, depth_format, overwrite, png_compression)
    save_marker_map(session.marker_map, out / MARKER_MAP_FILE)
    truth = session.truth.to_json()
    truth["marker_map_file"] = MARKER_MAP_FILE
    truth["config"] = {
        "n_frames": session.config.n_frames,
        "seed": session.config.seed,
        "blur_sigma_px": session.config.blur_sigma_px,
        "noise_grey": session.config.noise_grey,
        "supersample": session.config.supersample,
        "with_depth": session.config.with_depth,
        "color": session.config.color,
        "realism": session.config.realism.name,
    }
    write_text_atomic(out / TRUTH_FILE, json.dumps(truth, indent=1) + "\n", mode=0o644)
    return out
