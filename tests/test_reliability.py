"""Degenerate rigs are refused (each affected camera fails its gate with the reason, the others
are still calibrated) and no faulty camera is reported as passing (docs/reliability.md).

The one-tag, no-tag and two-corner cameras on the fast simulator are in tests/test_graph_static.py;
here one rendered rig holds every degenerate camera at once, end to end through detection."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

from extcal_graph.camera import zed2i_1080p
from extcal_graph.gates import GateConfig, evaluate_gates
from extcal_graph.geometry import make_pose, pose_error
from extcal_graph.markers import box_marker_map
from extcal_graph.pipeline import PipelineConfig, calibrate_from_observations, observe
from extcal_graph.sim import (
    Distractor,
    RigSpec,
    SimConfig,
    camera_looking_at,
    default_rig,
    simulate_session,
)

MAP = box_marker_map()
FLOOR_Z = -0.3
REPO = Path(__file__).resolve().parents[1]


def _load_script():
    spec = importlib.util.spec_from_file_location("false_accept", REPO / "scripts/false_accept.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules["false_accept"] = module
    spec.loader.exec_module(module)
    return module


FA = _load_script()


def _eye(azimuth_deg: float, elevation_deg: float, r: float) -> np.ndarray:
    a, e = np.radians(azimuth_deg), np.radians(elevation_deg)
    return r * np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])


def _floor_print(marker_id: int, x: float, y: float) -> Distractor:
    return Distractor(marker_id, make_pose(np.eye(3), [x, y, FLOOR_Z + 3e-4]), 0.45)


@pytest.fixture(scope="module")
def degenerate_rig():
    """Two good cameras plus one camera per degenerate case, rendered at 960x540, 3 frames."""
    intr = zed2i_1080p().scaled(0.5)
    good = default_rig(MAP, 2, seed=2, intrinsics=intr).cameras
    bad = [
        # faces the front tag head-on at the box's mid-height: one planar tag only
        camera_looking_at("one_tag", np.array([0.0, -2.5, 0.0]), np.zeros(3), intr),
        # front tag at 10 deg, the right and top tags at >= 80 deg: grazing
        camera_looking_at("grazing", _eye(-80.0, 5.0, 2.5), np.zeros(3), intr),
        # looks away from the object at the bare floor
        camera_looking_at("away", np.array([2.5, 0.0, 1.0]), np.array([5.0, 0.0, FLOOR_Z]), intr),
        # sees only a tag of another object (id 40 is not in the map): not linked to the others
        camera_looking_at(
            "foreign", np.array([0.0, 1.8, 1.0]), np.array([0.0, 3.0, FLOOR_Z]), intr
        ),  # fmt: skip
        # sees only a spare print of map tag 23 on the floor: a duplicate id in the scene
        camera_looking_at(
            "spare_only", np.array([0.0, -1.8, 1.0]), np.array([0.0, -3.0, FLOOR_Z]), intr
        ),  # fmt: skip
        # front tag at 25 deg, the right tag at 75 deg: steep but usable, must stay honest
        camera_looking_at("steep", _eye(-68.0, 5.0, 2.5), np.zeros(3), intr),
    ]
    rig = RigSpec(cameras=[*good, *bad], floor_offset_m=FLOOR_Z)
    prints = (_floor_print(40, 0.0, 3.0), _floor_print(23, 0.0, -3.0))
    session = simulate_session(MAP, rig, SimConfig(n_frames=3, seed=2, distractors=prints))
    # half resolution, 3 frames: the good cameras' sigmas are 1-2 mm, so the gates are the defaults
    cfg = PipelineConfig(gates=GateConfig())
    obs = observe(session.streams, cfg)
    result, gates = calibrate_from_observations(obs, MAP, cfg)
    return session, obs, {c.name: c for c in result.cameras}, gates


def test_good_cameras_are_calibrated_despite_the_degenerate_ones(degenerate_rig):
    session, _, cams, gates = degenerate_rig
    for name in ("cam0", "cam1"):
        assert gates[name].passed, gates[name].failed
        rot, trans = pose_error(cams[name].world_from_cam, session.truth.world_from_cam[name])
        assert trans < 0.005 and rot < 0.1, (name, trans, rot)


@pytest.mark.parametrize(
    ("camera", "reason"),
    [("one_tag", "one tag plane seen nearly head-on"),
     ("grazing", "one tag plane seen nearly head-on"),
     ("away", "no tag of the marker map was detected in any frame"),
     ("foreign", "no tag of the marker map was detected in any frame")],
)  # fmt: skip
def test_each_degenerate_camera_fails_its_gate_with_the_reason(degenerate_rig, camera, reason):
    _, obs, _, gates = degenerate_rig
    assert not gates[camera].passed
    assert any(reason in r for r in gates[camera].failed), gates[camera].failed


def test_a_spare_print_seen_alone_is_refused_only_by_min_tags(degenerate_rig):
    """A single tag cannot prove its identity: the spare print of tag 23 on the floor gives a
    self-consistent pose 3 m from the truth that no covariance, flip or residual check can
    see (docs/gates.md, "What the gates cannot see"). gates.min_tags=2 refuses it."""
    session, _, cams, gates = degenerate_rig
    cam = cams["spare_only"]
    _, trans = pose_error(cam.world_from_cam, session.truth.world_from_cam["spare_only"])
    assert trans > 2.0
    assert cam.n_tags == 1 and cam.ambiguity.planar
    g = evaluate_gates(cam, GateConfig(min_tags=2))
    assert not g.passed and any("min_tags 2" in r for r in g.failed), g.failed


def test_a_tag_seen_at_75_deg_is_used_with_an_honest_sigma(degenerate_rig):
    session, obs, cams, gates = degenerate_rig
    seen = sorted({int(i) for o in obs if o.name == "steep" for f in o.frames for i in f.ids})
    assert seen == [24, 26]
    cam = cams["steep"]
    assert gates["steep"].passed, gates["steep"].failed
    truth = session.truth.world_from_cam["steep"]
    err_mm = (cam.world_from_cam[:3, 3] - truth[:3, 3]) * 1e3
    assert np.all(np.abs(err_mm) < 3 * cam.marginal.sigma_trans_mm), (err_mm, cam.marginal)


def test_what_the_degenerate_cameras_actually_saw(degenerate_rig):
    """The scenes are what their names say (so the reasons above are for the right cause)."""
    _, obs, _, _ = degenerate_rig
    seen = {o.name: sorted({int(i) for f in o.frames for i in f.ids}) for o in obs}
    assert seen["one_tag"] == [24]
    assert seen["grazing"] == [24]  # the right and top tags at >= 80 deg: not detected at 960x540
    assert seen["away"] == []
    assert seen["foreign"] == [40]
    assert seen["spare_only"] == [23]


# ----------------------------------------------------------------------------- false accepts


@pytest.fixture(scope="module")
def sweep_rows():
    """20 fast-simulated rigs per fault type (the script's sweep, docs/reliability.md)."""
    return FA.sweep(FA.BASE_FAULTS, rigs=20, frames=10)


def _summary(rows, fault):
    return FA.summarise([r for r in rows if r["fault"] == fault])[fault]


@pytest.mark.parametrize("fault", ["none", "depth_bias"])
def test_no_fault_and_depth_bias_pass_without_false_accepts(sweep_rows, fault):
    s = _summary(sweep_rows, fault)
    assert s["crashes"] == 0 and s["cameras"] == 80 and s["passed"] == 80
    assert s["exceeding_gates"] == 0 and s["false_accepts"] == 0
    assert s["passed_beyond_3_own_sigma"] <= 4  # ~1.6 % of cameras by chance with honest sigmas


def test_moved_tag_is_refused_or_harmless_with_the_proposed_checks(sweep_rows):
    s = _summary(sweep_rows, "moved_tag")
    assert s["crashes"] == 0
    assert s["exceeding_gates"] > 0  # the fault is real: some cameras are > 9 mm off
    assert s["proposed_false_accepts"] == 0


def test_wrong_intrinsics_show_as_a_depth_scale_the_proposed_check_refuses(sweep_rows):
    rows = [r for r in sweep_rows if r["fault"] == "intrinsics"]
    faulty = [r for r in rows if r["faulty"]]
    healthy = [r for r in rows if not r["faulty"]]
    assert len(faulty) == 20
    # a 2 % focal error puts the camera 30-50 mm off: far beyond what the gates allow
    assert all(r["exceeds_gates"] and r["max_err_trans_mm"] > 20 for r in faulty)
    # depth disagrees with the image by ~2 %: the estimated depth scale shows it
    assert all(abs(r["depth_scale"] - 1) > 0.017 for r in faulty)
    assert all(abs(r["depth_scale"] - 1) < 0.005 for r in healthy)
    assert _summary(sweep_rows, "intrinsics")["proposed_false_accepts"] == 0


def test_current_gates_refuse_wrong_intrinsics(sweep_rows):
    assert _summary(sweep_rows, "intrinsics")["false_accepts"] == 0


@pytest.mark.parametrize("fault", ["focal1", "focal5_nodepth"])
def test_a_focal_error_the_depth_cannot_show_is_not_accepted(fault):
    """Issue 15: a focal error the depth cannot show (1 % with depth: the depth scale absorbs
    it below max_depth_scale_dev; 5 % without depth) passed every gate; the intrinsics check
    (graph/intrinsics.py, gates.max_focal_sigmas) fails the camera: its own data put the focal
    length 3.2-5.7 sigma (1 %, with depth) and more (5 %) from the stated one."""
    rows = FA.sweep([fault], rigs=3, frames=10)
    s = FA.summarise(rows)[fault]
    assert s["crashes"] == 0 and s["faulty_max_err_trans_mm_median"] > 10  # the fault is real
    assert s["false_accepts_issue15"] == 0


# ------------------------------------------------------------- gates that judge the camera


def test_the_issue_rig_with_grazing_faces_passes():
    """Issue 20's rig: 4 cameras 2.4-2.6 m away, 1080p, 6 frames; `grazer` sees the front tag at
    24 deg and the top and right tags at 82 deg (rendered and detected). Before, the grazing tags
    were dropped (init.max_view_angle_deg 80) and min_tags 2 failed the camera."""
    intr = zed2i_1080p()
    d = np.array([0.27, -1.0, 0.27])
    eye = 2.5 * d / np.linalg.norm(d)
    others = default_rig(MAP, 3, seed=5, intrinsics=intr, distance_range_m=(2.4, 2.6)).cameras
    rig = RigSpec([camera_looking_at("grazer", eye, np.zeros(3), intr), *others],
                  floor_offset_m=FLOOR_Z)  # fmt: skip
    session = simulate_session(MAP, rig, SimConfig(n_frames=6, seed=3))
    obs = observe(session.streams, PipelineConfig())
    seen = sorted({int(i) for o in obs if o.name == "grazer" for f in o.frames for i in f.ids})
    assert seen == [23, 24, 26]
    result, gates = calibrate_from_observations(obs, MAP, PipelineConfig())
    cams = {c.name: c for c in result.cameras}
    g = gates["grazer"]
    assert g.passed, g.failed
    assert cams["grazer"].n_tags == 3  # the grazing tags are kept
    assert g.verdict.startswith("passes with") and g.margin > 3
    assert "ambiguity: tags on 3 planes, no planar flip" in g.evidence
    rot, trans = pose_error(cams["grazer"].world_from_cam, session.truth.world_from_cam["grazer"])
    sig = cams["grazer"].marginal
    assert trans * 1e3 < 3 * np.max(sig.sigma_trans_mm) and rot < 3 * np.max(sig.sigma_rot_deg)
    assert all(gates[n].passed for n in gates), {n: gates[n].failed for n in gates}


def _one_tag_at_40_deg(depth: bool):
    """One 150 mm tag (a one-face map), one 1080p camera 3 m away seeing it at 40 deg."""
    from extcal_graph.markers import MarkerMap, tag_normal
    from extcal_graph.observations import DepthSamples
    from extcal_graph.sim.observations import ObservationNoise, simulate_observations

    full = box_marker_map(tag_size_m=0.15)
    front = full.face_named("front")
    one = MarkerMap([front], full.has_face_metadata, dictionary=full.dictionary)
    c = front.corners_m[0].mean(axis=0)
    n = tag_normal(front.corners_m[0])
    side = np.cross(n, [0.0, 0.0, 1.0])
    a = np.radians(40.0)
    eye = c + 3.0 * (np.cos(a) * n + np.sin(a) * side / np.linalg.norm(side))
    rig = RigSpec([camera_looking_at("cam", eye, c, zed2i_1080p())], floor_offset_m=FLOOR_Z)
    obs = simulate_observations(one, rig, 6, ObservationNoise(), 1)
    if not depth:
        for o in obs:
            for f in o.frames:
                f.depth = DepthSamples.empty()
    result, gates = calibrate_from_observations(obs, one, PipelineConfig())
    return result.cameras[0], gates["cam"]


def test_one_tag_at_40_deg_without_depth_fails_naming_the_ambiguity():
    cam, g = _one_tag_at_40_deg(depth=False)
    assert not g.passed
    amb = [r for r in g.failed if r.startswith("two poses fit (planar ambiguity)")]
    assert amb and "neither depth nor the floor rules it out" in amb[0], g.failed
    assert cam.ambiguity.flip_rmse_px < 1.0 and cam.ambiguity.flip_rot_deg > 60
    # with a loose requirement the ambiguity alone still fails it
    loose = evaluate_gates(cam, GateConfig(required_trans_mm=100, required_rot_deg=2))
    assert [r.split(":")[0] for r in loose.failed] == ["two poses fit (planar ambiguity)"]


def test_one_tag_at_40_deg_with_depth_has_the_flip_ruled_out_by_depth():
    cam, g = _one_tag_at_40_deg(depth=True)
    assert any("ruled out by depth" in e for e in g.evidence), g.evidence
    assert not any("planar ambiguity" in r for r in g.failed)
    # the corners alone are too weak for 9 mm at 3 m: the covariance still fails it, saying so
    assert any("3-sigma" in r and "required" in r for r in g.failed), g.failed


def _load(name: str):
    spec = importlib.util.spec_from_file_location(name, REPO / f"scripts/{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


def test_good_rigs_of_varied_geometry_pass():
    """scripts/false_reject.py on its first three rigs (default, grazing faces, one 4-tag face
    with depth): every camera is within half the requirement and passes (docs/reliability.md)."""
    fr = _load("false_reject")
    rows = fr.sweep(3)
    assert [r["kind"] for r in rows[::4]] == ["default", "grazing", "one_face"]
    assert all(r["good"] for r in rows), [r for r in rows if not r["good"]]
    assert all(r["passed"] for r in rows), [(r["kind"], r["reasons"]) for r in rows]
    s = fr.summarise(rows)["all"]
    assert s["good_cameras"] == 12 and s["false_rejects"] == 0


# ----------------------------------------------------------------------------- run checks


def _faulty_run(fault: str, seed: int):
    """(checks, comparisons by camera) of one false_accept.py rig; the gates as they stood
    before the run checks are in `before` (camera -> passed)."""
    from extcal_graph.bench.harness import calibrate_and_compare
    from extcal_graph.checks import run_checks

    case = FA.make_case(fault, seed, MAP)
    obs = FA.observations_fast(case, 10)
    truth = {c.name: c.world_from_cam for c in case.rig.cameras}
    result, gates, cams = calibrate_and_compare(obs, MAP, truth, FA.pipeline_config())
    before = {c.name: c.gate.passed for c in cams}
    checks = run_checks(obs, MAP, result, gates)
    return case, checks, {c.name: c for c in cams}, before


def _beyond_issue15(cmp) -> bool:
    et = np.abs(cmp.errors.trans_err_axes_mm)
    return bool(np.any(et > np.maximum(FA.ISSUE15_MIN_MM, 3 * cmp.camera.marginal.sigma_trans_mm)))


def test_a_tag_moved_on_the_box_is_named_and_fails_the_cameras_that_see_it():
    """moved_tag seed 4: tag 24 5 mm off; cam0's gates pass it 8 mm off (its own level and pose
    absorb the tag); left out, tag 24 sits pixels from where cam0's other tags put it."""
    case, checks, cams, before = _faulty_run("moved_tag", 4)
    assert case.detail.startswith("tag 24 moved")
    assert before["cam0"] and _beyond_issue15(cams["cam0"])  # the gates alone miss it
    off = [c for c in checks if c.kind == "tag_off_map"]
    assert [c.values["tag"] for c in off] == [24], [c.message for c in checks]
    assert set(off[0].cameras) == case.faulty and off[0].values["ratio"] > 6
    assert "tag 24 does not sit where the marker map says" in off[0].message
    assert not cams["cam0"].gate.passed
    assert any("tag 24 does not sit" in r for r in cams["cam0"].gate.failed)


def test_a_camera_that_sees_the_moved_tag_with_one_other_fails_on_its_level():
    """moved_tag seed 115: tag 26 5 mm off, seen by cam2 and cam3 with one other tag each (no
    tag can be left out); cam3's gates pass it 7.7 mm off, its residuals ~11x the rig's."""
    case, checks, cams, before = _faulty_run("moved_tag", 115)
    assert case.detail.startswith("tag 26 moved") and case.faulty == {"cam2", "cam3"}
    assert before["cam3"] and _beyond_issue15(cams["cam3"])
    assert not [c for c in checks if c.kind == "tag_off_map"]
    level = {n: c for c in checks if c.kind == "level_above_rig" for n in c.cameras}
    assert set(level) == {"cam2", "cam3"} and level["cam3"].values["ratio"] > 8
    assert "it sees 23, 26" in level["cam3"].message
    assert not cams["cam3"].gate.passed and cams["cam0"].gate.passed and cams["cam1"].gate.passed


def test_no_tag_is_called_off_the_map_on_a_correct_box():
    for seed in (4, 5, 115):
        _, checks, cams, before = _faulty_run("none", seed)
        assert not [c.message for c in checks if c.fails_gate]
        assert all(c.gate.passed for c in cams.values()) and all(before.values())


def test_an_object_moved_fails_the_camera_whose_own_step_hides_in_its_scatter():
    """moved_object seed 60: cam3 sees two tags, one grazing; its frame scatter (2.6 mm) hides
    the 9 mm step, its gates pass it 13 mm off; the other cameras see the step at frame 5."""
    _, checks, cams, before = _faulty_run("moved_object", 60)
    assert before["cam3"] and _beyond_issue15(cams["cam3"])
    moved = {n: c for c in checks if c.kind == "object_moved" for n in c.cameras}
    assert set(moved) == {"cam0", "cam1", "cam2", "cam3"}
    assert moved["cam3"].frame == 5 and "see the step" in moved["cam3"].message
    assert not any(c.gate.passed for c in cams.values())


@pytest.mark.parametrize("seed", [13, 113])
def test_a_far_camera_with_a_grazing_tag_is_not_refused_by_the_residual_guards(seed):
    """false_reject.py far rigs 13 and 113: cam0 sees the top tag at 84 deg, 1.5 mm off the
    truth; its corners, ends of nearly parallel edges, were once read as 3x the other tags'
    errors (tag ratio 3.04-3.08x, residual ratio 3.28x): the edges, the graph's own model, are
    not."""
    fr = _load("false_reject")
    rows = fr.run_rig("far", seed, PipelineConfig(), MAP)
    cam0 = next(r for r in rows if r["camera"] == "cam0")
    assert cam0["good"] and cam0["n_tags"] == 3
    assert not [r for r in cam0["reasons"] if "3-sigma" not in r], cam0["reasons"]


def test_with_the_tags_refined_the_moved_tag_is_absorbed_and_not_judged_against_the_map():
    """The fix the tag_off_map message offers: graph.refine_tag_poses (3 mm prior) on seed 4's
    moved tag puts every camera within 1.5 mm; the check, which judges tags against the nominal
    map, does not run then (run_checks map_refined, the command passes the setting)."""
    from extcal_graph.bench.harness import calibrate_and_compare
    from extcal_graph.checks import run_checks

    case = FA.make_case("moved_tag", 4, MAP)
    obs = FA.observations_fast(case, 10)
    truth = {c.name: c.world_from_cam for c in case.rig.cameras}
    result, gates, cams = calibrate_and_compare(obs, MAP, truth, FA.pipeline_config(None, 3.0))
    assert all(np.abs(c.errors.trans_err_axes_mm).max() < 2.0 for c in cams)
    checks = run_checks(obs, MAP, result, gates, map_refined=True)
    assert not [c.message for c in checks if c.fails_gate]
    assert all(c.gate.passed for c in cams)


def test_tags_placed_within_the_stated_sigma_are_not_called_off_the_map():
    """The realistic simulator's box: every tag off its map place by the stated 0.5 mm / 0.1 deg
    (sim/realism.py), the map stating that sigma. tag_off_map allows it; with the allowance
    set to 0 (consider.tag_sigma_mm=0) one of these 40 rigs reads a tag as off the map."""
    from extcal_graph.bench.harness import calibrate_and_compare
    from extcal_graph.checks import run_checks
    from extcal_graph.graph.consider import ConsiderConfig
    from extcal_graph.sim.observations import simulate_observations
    from extcal_graph.sim.realism import REAL, perturbed_marker_map, stated_marker_map

    fr = _load("false_reject")
    stated = stated_marker_map(MAP, REAL)
    flagged_without = 0
    for seed in range(0, 200, 5):  # the default kind (seed % 5 == 0)
        rig, _, frames = fr.make_rig("default", seed, MAP)
        obs = simulate_observations(perturbed_marker_map(MAP, REAL, seed), rig, frames, fr.NOISE,
                                    seed)  # fmt: skip
        truth = {c.name: c.world_from_cam for c in rig.cameras}
        result, gates, _ = calibrate_and_compare(obs, stated, truth, PipelineConfig())
        checks = run_checks(obs, stated, result, gates)
        assert not [c.message for c in checks if c.kind == "tag_off_map"], seed
        bare = run_checks(obs, stated, result, {}, consider=ConsiderConfig(tag_sigma_mm=0.0))
        flagged_without += any(c.kind == "tag_off_map" for c in bare)
    assert flagged_without >= 1
