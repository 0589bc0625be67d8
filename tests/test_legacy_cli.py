"""The seed's command line: every flag maps to its Hydra override; a real run on a recorded
(simulated) session gives the same poses as the simulator's truth."""

from __future__ import annotations

import json

import numpy as np

from extcal_graph.geometry import pose_error
from extcal_graph.legacy_cli import build_parser, main, to_overrides


def test_every_flag_maps_to_an_override(tmp_path):
    args = build_parser().parse_args(
        [
            "--svo",
            "a.svo2",
            "b.svo2",
            "--markers",
            "m.parquet",
            "--aruco-dictionary",
            "DICT_4X4_50",
            "--auto-align",
            "--ground-face",
            "bottom",
            "--ground-marker-id",
            "21",
            "--verify-depth",
            "--refine-depth",
            "--max-samples",
            "30",
            "--debug",
            "--no-preview",
            "--output",
            "o.json",
            "--depth-confidence-threshold",
            "40",
            "--source",
            "svo2",
        ]
    )
    ov = to_overrides(args)
    for expected in [
        "source=svo2",
        "source.path=[a.svo2,b.svo2]",
        "markers.path=m.parquet",
        "detect.dictionary=DICT_4X4_50",
        "ground.auto_align=true",
        "ground.face=bottom",
        "ground.marker_id=21",
        "depth.use=true",
        "collect.max_samples=30",
        "debug=true",
        "output.preview=false",
        "output.json=o.json",
        "depth.confidence_threshold=40",
        "+source.confidence_threshold=40",
        "++output.legacy_keys=true",
    ]:
        assert expected in ov, (expected, ov)
    plain = to_overrides(build_parser().parse_args(["--svo", "x.svo2", "--markers", "m.parquet"]))
    assert not any(o.startswith("detect.dictionary=") for o in plain)  # the map's, by default
    assert "depth.use=false" in plain  # the seed refined with depth only when asked
    assert not any("legacy_keys" in o for o in plain)  # the seed's keys with its depth flags


def test_legacy_run_on_a_folder_session(tmp_path, capsys):
    from extcal_graph.markers import box_marker_map, save_marker_map
    from extcal_graph.sim import SimConfig, default_rig, simulate_session
    from extcal_graph.sources.folder import write_session

    mm = box_marker_map()
    sess = simulate_session(mm, default_rig(mm, 2, 3), SimConfig(n_frames=2, seed=3))
    write_session(tmp_path / "session", sess.streams)
    save_marker_map(mm, tmp_path / "map.parquet")
    out = tmp_path / "out.json"
    code = main(
        [
            "--svo",
            str(tmp_path / "session"),
            "--markers",
            str(tmp_path / "map.parquet"),
            "--refine-depth",
            "--output",
            str(out),
        ]
    )
    assert code == 0
    doc = json.loads(out.read_text())
    for name, cam in doc["cameras"].items():
        rot, trans = pose_error(np.array(cam["world_from_cam"]), sess.truth.world_from_cam[name])
        assert trans < 0.002 and rot < 0.05
    assert "equivalent: extcal-graph source=folder" in capsys.readouterr().err


def test_paths_with_spaces_quotes_and_brackets_stay_one_value(tmp_path):
    """issue 17 item 13: the seed's flags take any path; each override parses back to it."""
    from hydra.core.override_parser.overrides_parser import OverridesParser

    odd = ["/tmp/it's a (b)/x,y.svo2", "b c.svo2", "back\\slash\\", "[x]=y.svo2"]
    args = build_parser().parse_args(
        ["--svo", *odd, "--markers", "my map.parquet", "--output", "out dir/r.json",
         "--source", "svo2"]
    )  # fmt: skip
    parsed = {o.key_or_group: o.value() for o in OverridesParser.create().parse_overrides(
        to_overrides(args))}  # fmt: skip
    assert parsed["source.path"] == odd
    assert parsed["markers.path"] == "my map.parquet"
    assert parsed["output.json"] == "out dir/r.json"
