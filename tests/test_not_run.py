"""No silent loss of a check (issue 15 item 4): depth that is unusable or unused is said in the
log, the JSON and the summary, and the gates that could not run are listed as not run."""

from __future__ import annotations

import dataclasses
import logging

import numpy as np

from extcal_graph.gates import GateConfig, evaluate_gates
from extcal_graph.graph.build import GraphConfig
from extcal_graph.graph.calibrate import CalibrationConfig, calibrate_observations
from extcal_graph.markers import box_marker_map
from extcal_graph.observations import DepthSamples
from extcal_graph.report.json_out import result_json
from extcal_graph.report.summary import summary_table
from extcal_graph.sim.observations import ObservationNoise, simulate_observations
from extcal_graph.sim.rig import default_rig

MAP = box_marker_map()


def _rig_with_nan_depth(seed: int = 4):
    rig = default_rig(MAP, 3, seed)
    obs = simulate_observations(MAP, rig, 5, ObservationNoise(), seed)
    o = obs[0]
    frames = [dataclasses.replace(f, depth=DepthSamples.empty()) for f in o.frames]
    nan = np.full((o.intrinsics.height, o.intrinsics.width), np.nan, dtype=np.float32)
    obs[0] = dataclasses.replace(o, frames=frames, verify_depth_m=nan, verify_frame_index=0,
                                 n_frames_with_depth=len(frames))  # fmt: skip
    return obs


def test_all_nan_depth_is_said_in_log_json_summary_and_gates(caplog):
    obs = _rig_with_nan_depth()
    with caplog.at_level(logging.WARNING):
        res = calibrate_observations(obs, MAP, CalibrationConfig())
    cam = res.cameras[0]
    assert cam.depth_status.startswith("not used: no valid depth at the tags")
    assert "100 % NaN" in cam.depth_status
    assert any("cam0" in r.message and "100 % NaN" in r.getMessage() for r in caplog.records)
    assert res.cameras[1].depth_status == ""  # the others used theirs
    gates = {c.name: evaluate_gates(c, GateConfig()) for c in res.cameras}
    not_run = gates["cam0"].not_run
    assert any(g.startswith("max_depth_rmse_m: not used: no valid depth") for g in not_run)
    assert any(g.startswith("max_depth_scale_dev:") for g in not_run)
    assert not gates["cam1"].not_run
    doc = result_json(res, gates, {"source": "test"})
    c0 = doc["cameras"]["cam0"]
    assert c0["depth_used"] is False and "100 % NaN" in c0["depth_status"]
    assert c0["gates"]["not_run"] == not_run
    assert doc["cameras"]["cam1"]["depth_status"] == "used"
    table = summary_table(res, gates)
    assert "cam0: not run: max_depth_rmse_m: not used: no valid depth" in table


def test_depth_switched_off_is_said_too():
    rig = default_rig(MAP, 3, 5)
    obs = simulate_observations(MAP, rig, 5, ObservationNoise(), 5)
    res = calibrate_observations(obs, MAP, CalibrationConfig(graph=GraphConfig(use_depth=False)))
    for c in res.cameras:
        assert c.depth_status == "not used: depth.use=false"
        g = evaluate_gates(c, GateConfig())
        # no depth scale without depth in the graph; the depth residual RMSE is still checked
        # (the samples against the corners-only pose)
        assert g.not_run == ["max_depth_scale_dev: not used: depth.use=false"]
        assert g.passed  # a gate that did not run is not a failure
