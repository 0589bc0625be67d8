"""The seed's JSON keys (issue 23) through the real commands on a simulated session
(scripts/make_sim_session.py): `depth_verify.rmse / n_valid / unit_check` and `refine_depth`,
read by a script written the way the old tool's users wrote theirs, on both commands' output;
every number checked against an independent run or the simulator's truth."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import gtsam
import numpy as np
import pytest

from extcal_graph import cli
from extcal_graph.depth_effect import unit_checks
from extcal_graph.geometry import invert_pose, rotation_angle_deg, transform_points
from extcal_graph.legacy_cli import main as legacy_main
from extcal_graph.markers import load_marker_map
from extcal_graph.pipeline import PipelineConfig, calibrate
from extcal_graph.sim.session import SimTruth
from extcal_graph.sources.folder import open_session

ROOT = Path(__file__).resolve().parents[1]

# A user's script for the old tool: reads the seed's keys, nothing else.
OLD_SCRIPT = """
import json, sys
j = json.load(open(sys.argv[1]))
for c in sorted(j["cameras"]):
    dv = j["cameras"][c]["depth_verify"]
    rd = j["cameras"][c]["refine_depth"]
    if dv["unit_check"]["status"] != "healthy":
        sys.exit(c + ": depth units? " + dv["unit_check"]["status"])
    if rd["success"] and abs(rd["rmse_reduction"]) < 1e-4:
        note = "tiny RMSE change"
    else:
        note = ""
    print(c, dv["rmse"], dv["n_valid"], rd["success"], rd["iterations"], rd["termination"],
          rd["delta_rotation_deg"], rd["delta_translation_mm"], rd["rmse_before"],
          rd["rmse_after"], rd["rmse_reduction"], rd["effective_points"], note)
"""


def _make_session(out: Path, *args: str) -> None:
    spec = importlib.util.spec_from_file_location("mss", ROOT / "scripts" / "make_sim_session.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert mod.main([str(out), "--cameras", "3", "--frames", "4", "--scale", "0.5", *args]) == 0


def _run_graph(overrides: list[str], hydra_dir: Path) -> int:
    saved = sys.argv
    sys.argv = ["extcal-graph", *overrides, f"hydra.run.dir={hydra_dir}"]
    try:
        cli.main()
        return 0
    except SystemExit as exc:
        return int(exc.code or 0)
    finally:
        sys.argv = saved


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> dict:
    """The old tool's command line, the printed equivalent extcal-graph command, and the same
    with depth.use=false (the corners-only reference), on one session."""
    root = tmp_path_factory.mktemp("legacyjson")
    sess = root / "session"
    _make_session(sess, "--seed", "4")
    legacy_out = root / "legacy" / "calibrated.json"
    argv = ["--svo", str(sess), "--markers", str(sess / "marker_map.parquet"), "--auto-align",
            "--ground-marker-id", "21", "--verify-depth", "--refine-depth",
            "--output", str(legacy_out)]  # fmt: skip
    import contextlib
    import io

    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        assert legacy_main(argv) == 0
    line = next(ln for ln in err.getvalue().splitlines() if ln.startswith("equivalent: "))
    overrides = line.removeprefix("equivalent: extcal-graph ").split(" ")
    graph_out = root / "graph" / "result.json"
    equivalent = [o for o in overrides if not o.startswith("output.json=")]
    assert _run_graph([*equivalent, f"output.json={graph_out}"], root / "h1") == 0
    ref_out = root / "nodepth" / "result.json"
    plain = [o for o in equivalent if not o.startswith(("depth.use=", "++output.legacy_keys"))]
    ref_args = [*plain, "depth.use=false", "output.html=false", "output.cloud=false",
                f"output.json={ref_out}"]  # fmt: skip
    assert _run_graph(ref_args, root / "h2") == 0
    default_out = root / "default" / "result.json"
    assert _run_graph([*plain, "output.html=false", f"output.json={default_out}"], root / "h3") == 0
    load = lambda p: json.loads(p.read_text())  # noqa: E731
    return {
        "session": sess,
        "legacy": legacy_out,
        "graph": graph_out,
        "doc": load(legacy_out),
        "graph_doc": load(graph_out),
        "ref": load(ref_out),
        "default": load(default_out),
        "truth": SimTruth.from_json(json.loads((sess / "truth.json").read_text())),
    }


@pytest.mark.parametrize("which", ["legacy", "graph"])
def test_old_users_script_reads_both_commands_output(runs, which):
    done = subprocess.run(
        [sys.executable, "-c", OLD_SCRIPT, str(runs[which])],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    lines = done.stdout.strip().splitlines()
    assert [ln.split()[0] for ln in lines] == ["cam0", "cam1", "cam2"]
    doc = runs["doc" if which == "legacy" else "graph_doc"]
    for ln in lines:
        f = ln.split()
        cam = doc["cameras"][f[0]]
        assert float(f[1]) == pytest.approx(cam["depth_verify"]["after"]["rmse_m"])
        assert int(f[2]) == cam["depth_verify"]["after"]["n_valid"] > 0
        assert f[3] == str(cam["refine_depth"]["success"])
        assert int(f[4]) == doc["solver"]["iterations"] > 0


def test_refine_depth_is_the_pose_change_against_a_depth_free_run(runs):
    """delta_* and change_sigmas recomputed from a separate `depth.use=false` run's JSON (its
    pose and covariance): the block is what --refine-depth changed, measured in that run's sigmas.
    (A run repeats bit for bit; the separate depth.use=false run is not the in-run depth-free
    solve exactly (its sigmas differ by ~1 %, below): the tolerances below, far under the
    sigmas of 0.2-1.4 mm.)"""
    doc, ref = runs["doc"], runs["ref"]
    changes = []
    for name, cam in doc["cameras"].items():
        rd, eff = cam["refine_depth"], cam["depth_effect"]
        T = np.array(cam["world_from_cam"])
        T0 = np.array(ref["cameras"][name]["world_from_cam"])
        cov0 = np.array(ref["cameras"][name]["covariance"])
        dT = invert_pose(T0) @ T
        xi = np.asarray(gtsam.Pose3.Logmap(gtsam.Pose3(dT)))
        sigmas = float(np.sqrt(xi @ np.linalg.solve(cov0, xi)))
        assert rd["delta_translation_mm"] == pytest.approx(
            1e3 * np.linalg.norm(T[:3, 3] - T0[:3, 3]), abs=0.02
        )
        assert rd["delta_rotation_deg"] == pytest.approx(rotation_angle_deg(dT[:3, :3]), abs=1e-3)
        assert rd["change_sigmas"] == pytest.approx(sigmas, abs=0.05)
        assert rd["success"] == (rd["change_sigmas"] > 1.0)
        if abs(sigmas - 1.0) > 0.1:
            assert rd["success"] == (sigmas > 1.0)
        changes.append(sigmas)
        # the RMSEs: the seed's check at the depth-free pose and at the joint pose
        assert rd["rmse_before"] == pytest.approx(
            ref["cameras"][name]["depth_verify"]["after"]["rmse_m"], rel=1e-2
        )
        assert (
            rd["rmse_after"]
            == cam["depth_verify"]["after"]["rmse_m"]
            == cam["depth_verify"]["rmse"]
        )
        assert rd["rmse_reduction"] == pytest.approx(rd["rmse_before"] - rd["rmse_after"])
        assert rd["effective_points"] == cam["counts"]["depth_samples"] > 100
        assert rd["iterations"] == doc["solver"]["iterations"]
        assert rd["termination"] == doc["solver"]["termination"] == "converged"
        # our names carry the same numbers
        assert eff["changed_pose"] == rd["success"]
        assert eff["delta_translation_mm"] == rd["delta_translation_mm"]
        assert eff["depth_verify_without_depth"]["rmse_m"] == rd["rmse_before"]
        # the in-run depth-free solve and a separate depth.use=false run agree on the sigmas to
        # about 1 % (1.2 % measured in one CI run, Dec 2026), not exactly: 3 % here
        assert eff["sigma_trans_mm_without_depth"] == pytest.approx(
            ref["cameras"][name]["sigma_trans_mm"], rel=3e-2
        )
        # the depth moved the pose by a physically small amount (simulator noise level)
        assert 0.0 < rd["delta_translation_mm"] < 5.0
    # depth moves the poses by a fraction of a sigma here (0.06-0.77 sigma, measured Dec 2026;
    # seed 4); a change near zero would mean the depth factors were not in the joint solve
    assert max(changes) > 0.1


def test_the_printed_equivalent_writes_the_same_keys(runs):
    a, b = runs["doc"]["cameras"], runs["graph_doc"]["cameras"]
    for name in a:
        for block in ("refine_depth", "depth_verify", "depth_effect"):
            assert a[name][block].keys() == b[name][block].keys()
        ra, rb = a[name]["refine_depth"], b[name]["refine_depth"]
        # one session, one configuration: the same numbers bit for bit (a seeded floor RANSAC)
        assert ra["delta_translation_mm"] == rb["delta_translation_mm"]
        assert ra["effective_points"] == rb["effective_points"]


def test_extcal_graph_default_has_our_block_not_the_seed_names(runs):
    """Without output.legacy_keys: depth_effect and unit_check, no seed names; depth.use=false:
    no depth_effect (nothing to compare)."""
    for name, cam in runs["default"]["cameras"].items():
        assert "refine_depth" not in cam and "rmse" not in cam["depth_verify"]
        legacy = runs["doc"]["cameras"][name]["refine_depth"]
        assert cam["depth_effect"]["delta_translation_mm"] == legacy["delta_translation_mm"]
        assert cam["depth_verify"]["unit_check"]["status"] == "healthy"
    for cam in runs["ref"]["cameras"].values():
        assert "depth_effect" not in cam and "refine_depth" not in cam


def test_unit_check_median_depth_is_the_true_distance(runs):
    """unit_check: healthy, median sampled depth = the median true Z of the seen map corners."""
    truth = runs["truth"]
    mm = load_marker_map(runs["session"] / "marker_map.parquet")
    corners = mm.corners_by_id()
    for name, cam in runs["doc"]["cameras"].items():
        uc = cam["depth_verify"]["unit_check"]
        assert uc["status"] == "healthy" and uc["rmse_m"] < 0.05 and uc["n_valid"] > 0
        seen = list(truth.corners_px[name].keys())
        pts = np.concatenate([corners[t] for t in seen if t in corners])
        z_true = transform_points(invert_pose(truth.world_from_cam[name]), pts)[:, 2]
        assert uc["median_depth_m"] == pytest.approx(float(np.median(z_true)), abs=0.15)
        assert 1.0 < uc["median_depth_m"] < 5.0


def test_unit_check_flags_millimetres_and_a_bad_pose(runs):
    """The seed's troubleshooting rule on real observations: depth x 1000 -> mismatch with the
    median in millimetres; a pose 1 m off -> inconclusive (not blamed on units)."""
    streams = open_session(runs["session"])
    mm = load_marker_map(runs["session"] / "marker_map.parquet")
    run = calibrate(streams, mm, PipelineConfig())
    ok = unit_checks(run.observations, mm, run.calibration, run.world)
    assert {u.status for u in ok.values()} == {"healthy"}
    for o in run.observations:
        o.verify_depth_m = o.verify_depth_m * 1000.0
    bad = unit_checks(run.observations, mm, run.calibration, run.world)
    for name, u in bad.items():
        assert u.status == "mismatch", u
        assert u.median_depth_m == pytest.approx(1000.0 * ok[name].median_depth_m, rel=1e-6)
        assert "millimetres" in u.reason
    for o in run.observations:
        o.verify_depth_m = o.verify_depth_m / 1000.0
    for c in run.calibration.cameras:
        c.world_from_cam = c.world_from_cam.copy()
        c.world_from_cam[:3, 3] += c.world_from_cam[:3, 2] * -1.0  # 1 m back along the axis
    off = unit_checks(run.observations, mm, run.calibration, run.world)
    assert {u.status for u in off.values()} == {"inconclusive"}


def test_refine_depth_without_depth_in_the_recording(tmp_path):
    """No depth recorded: --refine-depth cannot refine: success false, 0 effective points,
    a reason; unit_check says no_depth."""
    sess = tmp_path / "session"
    _make_session(sess, "--seed", "5", "--no-depth")
    out = tmp_path / "o.json"
    argv = ["--svo", str(sess), "--markers", str(sess / "marker_map.parquet"), "--verify-depth",
            "--refine-depth", "--output", str(out)]  # fmt: skip
    assert legacy_main(argv) == 0
    for cam in json.loads(out.read_text())["cameras"].values():
        rd = cam["refine_depth"]
        assert rd["success"] is False and rd["effective_points"] == 0
        assert "no depth sample" in rd["reason"]
        assert rd["delta_translation_mm"] is None
        assert cam["depth_verify"]["unit_check"]["status"] == "no_depth"
        assert cam["depth_verify"]["rmse"] is None and cam["depth_verify"]["n_valid"] == 0


def test_report_shows_the_depth_blocks(runs):
    """report.html beside the legacy result: the unit check and the depth's effect per camera,
    cells carrying the JSON's numbers."""
    page = (runs["legacy"].parent / "report.html").read_text()
    for name, cam in runs["doc"]["cameras"].items():
        for field in ("depth_effect.change_sigmas", "depth_verify.unit_check.median_depth_m"):
            head, value = field.split(".", 1)
            v = cam[head]
            for part in value.split("."):
                v = v[part]
            cell = f'data-camera="{name}" data-field="{field}" data-value="{json.dumps(v)}"'
            assert cell in page
    assert page.count('class="depth-blocks"') == 3 and "healthy" in page
