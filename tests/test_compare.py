"""extcal-graph-compare against hand-computed numbers, the covariance composition against Monte
Carlo sampling of the poses, and the command's output and errors."""

from __future__ import annotations

import json
import math
from pathlib import Path

import gtsam
import numpy as np
import pytest

from extcal_graph.compare import CHI2_THRESHOLD, compare_files, relative_pose
from extcal_graph.geometry import make_pose, rodrigues
from extcal_graph.tools.compare_cli import main

MM, MRAD = 1e-3, 1e-3


def translation(x: float, y: float = 0.0, z: float = 0.0) -> np.ndarray:
    return make_pose(np.eye(3), np.array([x, y, z]))


def write_result(path: Path, cams: dict[str, tuple[np.ndarray, np.ndarray | None]]) -> Path:
    """A minimal result JSON (docs/output-json.md): world = camera r."""
    doc = {
        "schema": "extcal-graph/result",
        "schema_version": 1,
        "world": {"frame": "reference_camera", "reference_camera": "r"},
        "cameras": {
            n: {"world_from_cam": T.tolist(), "covariance": None if S is None else S.tolist()}
            for n, (T, S) in cams.items()
        },
    }
    path.write_text(json.dumps(doc))
    return path


def diag(rot: float, trans: float) -> np.ndarray:
    return np.diag([rot**2] * 3 + [trans**2] * 3)


def test_the_99_percent_quantile_of_chi2_6():
    assert CHI2_THRESHOLD == pytest.approx(16.8119, abs=1e-4)  # statistical tables


def test_pure_translation_difference_by_hand(tmp_path):
    """cam k 1 m from the reference, B 3 mm further along x; each result 1 mrad / 1 mm per axis:
    S_delta = 2 x 1e-6 per axis, so d^2 = 0.003^2 / 2e-6 = 4.5, under A alone 9;
    sigma of the translation difference sqrt(3 x 2e-6) = 2.449 mm."""
    zero = np.zeros((6, 6))
    a = write_result(tmp_path / "a.json", {"r": (np.eye(4), zero),
                                           "k": (translation(1.0), diag(MRAD, MM))})  # fmt: skip
    b = write_result(tmp_path / "b.json", {"r": (np.eye(4), zero),
                                           "k": (translation(1.003), diag(MRAD, MM))})  # fmt: skip
    (cmp,) = compare_files([a, b])
    (c,) = cmp.cameras
    assert cmp.reference == "r" and c.name == "k"
    assert c.trans_diff_mm == pytest.approx(3.0) and c.rot_diff_deg == pytest.approx(0, abs=1e-9)
    np.testing.assert_allclose(c.delta, [0, 0, 0, 0.003, 0, 0], atol=1e-12)
    assert c.mahalanobis == pytest.approx(math.sqrt(4.5))
    assert c.mahalanobis_a == pytest.approx(3.0) and c.mahalanobis_b == pytest.approx(3.0)
    assert c.sigma_trans_mm == pytest.approx(math.sqrt(6.0))
    assert c.sigma_rot_deg == pytest.approx(math.degrees(math.sqrt(6e-6)))
    assert c.trans_ratio == pytest.approx(3 / math.sqrt(6)) and c.consistent


def test_reference_rotation_uncertainty_acts_over_the_lever_arm(tmp_path):
    """The reference camera r 1 m along x of camera k, r uncertain by 1 mrad about z only, k by
    1 mrad and 1 mm per axis: relative to r, k gets 1 mrad more about z and 1 mm more along y,
    correlated -1: S_rk[rz, ty] block = [[2, -1], [-1, 2]] x 1e-6, whose inverse is
    [[2, 1], [1, 2]] / 3 x 1e6. B moves k by 2 mm along y: S_delta = 2 S_rk,
    d^2 = 1e6 / 3 x 0.002^2 = 4 / 3 (1.0 if the correlation were ignored)."""
    S_r = np.zeros((6, 6))  # noqa: N806
    S_r[2, 2] = MRAD**2
    S_k = diag(MRAD, MM)  # noqa: N806
    T, S = relative_pose(translation(1.0), S_r, np.eye(4), S_k)  # noqa: N806
    np.testing.assert_allclose(T, translation(-1.0), atol=1e-15)
    want = np.zeros((6, 6))
    want[2, 2], want[4, 4], want[2, 4], want[4, 2] = 2e-6, 2e-6, -1e-6, -1e-6
    want[0, 0] = want[1, 1] = want[3, 3] = want[5, 5] = 1e-6
    np.testing.assert_allclose(S, want, atol=1e-18)
    a = write_result(tmp_path / "a.json", {"r": (translation(1.0), S_r), "k": (np.eye(4), S_k)})
    b = write_result(tmp_path / "b.json",
                     {"r": (translation(1.0), S_r), "k": (translation(0, 0.002), S_k)})  # fmt: skip
    (c,) = compare_files([a, b])[0].cameras
    assert c.trans_diff_mm == pytest.approx(2.0)
    assert c.mahalanobis**2 == pytest.approx(4 / 3, rel=1e-5)  # B's lever arm is 2 mm longer


def test_composition_matches_monte_carlo_sampling():
    """Sample both poses from their covariances (right perturbation, GTSAM's convention) and
    compare the sample covariance of the relative pose with S_rk; rotated poses, full
    covariances."""
    rng = np.random.default_rng(3)
    T_r = make_pose(rodrigues(np.array([0.3, -0.5, 0.9])), np.array([0.8, -0.2, 1.5]))  # noqa: N806
    T_k = make_pose(rodrigues(np.array([-1.1, 0.2, 0.4])), np.array([-0.6, 0.4, 2.1]))  # noqa: N806
    L_r, L_k = (rng.normal(size=(6, 6)) * np.array([3, 3, 3, 2, 2, 2]) * 1e-3 for _ in range(2))  # noqa: N806
    S_r, S_k = L_r @ L_r.T, L_k @ L_k.T  # noqa: N806
    T_rk, S_rk = relative_pose(T_r, S_r, T_k, S_k)  # noqa: N806
    n = 20000
    xr, xk = (
        rng.multivariate_normal(np.zeros(6), S_r, n),
        rng.multivariate_normal(np.zeros(6), S_k, n),
    )
    pr, pk, prk_inv = gtsam.Pose3(T_r), gtsam.Pose3(T_k), gtsam.Pose3(T_rk).inverse()
    samples = np.array([
        gtsam.Pose3.Logmap(prk_inv.compose(pr.retract(a).between(pk.retract(b))))
        for a, b in zip(xr, xk, strict=True)
    ])  # fmt: skip
    emp = np.cov(samples.T)
    scale = np.sqrt(np.outer(np.diag(S_rk), np.diag(S_rk)))
    assert np.max(np.abs(emp - S_rk) / scale) < 0.05  # 20,000 samples: ~1 % noise


# ----------------------------------------------------------------------------- the command


@pytest.fixture
def pair(tmp_path):
    zero = np.zeros((6, 6))
    a = write_result(tmp_path / "a.json", {"r": (np.eye(4), zero),
                                           "k": (translation(1.0), diag(MRAD, MM)),
                                           "m": (translation(0, 1.0), diag(MRAD, MM)),
                                           "lost": (translation(2.0), None)})  # fmt: skip
    s = diag(MRAD, MM)
    b = write_result(tmp_path / "b.json", {"r": (np.eye(4), zero), "k": (translation(1.003), s),
                                           "m": (translation(0, 1.010), s)})  # fmt: skip
    return a, b


def test_command_table_json_and_exit_code(pair, tmp_path, capsys):
    a, b = pair
    out = tmp_path / "cmp.json"
    assert main([str(a), str(b), "--out", str(out)]) == 3  # m differs: d^2 = 0.01^2 / 2e-6 = 50
    text = capsys.readouterr().out
    assert "relative to r" in text and "1 of 2 cameras" in text
    k_row = next(line for line in text.splitlines() if line.startswith("k "))
    assert k_row.split()[1:3] == ["3.00", "0.000"] and k_row.split()[-1] == "consistent"
    m_row = next(line for line in text.splitlines() if line.startswith("m "))
    assert m_row.split()[5] == f"{math.sqrt(50):.2f}" and m_row.split()[-1] == "DIFFERS"
    assert "not compared (no pose or covariance in one result): lost" in text
    assert main([str(a), str(b), "--json"]) == 3
    doc = json.loads(capsys.readouterr().out)
    assert doc == json.loads(out.read_text())
    (cmp,) = doc["comparisons"]
    assert doc["schema"] == "extcal-graph/compare" and not doc["all_consistent"]
    assert cmp["cameras"]["k"]["verdict"] == "consistent"
    assert cmp["cameras"]["m"]["verdict"] == "differs"
    assert cmp["share_consistent"] == 0.5
    assert cmp["median_trans_diff_over_sigma"] == pytest.approx((3 + 10) / 2 / math.sqrt(6))
    assert main([str(a), str(a)]) == 0
    capsys.readouterr()


@pytest.mark.parametrize(
    "content, code, phrase",
    [
        (None, 4, "does not exist"),
        ("{not json", 4, "not valid JSON"),
        ('{"schema": "other"}', 4, "is not an extcal-graph result"),
        ('{"schema": "extcal-graph/result", "cameras": {"x": {"world_from_cam": [[1, 2]]}}}',
         4, "`world_from_cam` is not a 4x4 matrix"),
        ('{"schema": "extcal-graph/result", "cameras": {"x": {"world_from_cam": '
         '[[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]], "covariance": null}}}',
         4, "shares no camera with a pose and covariance"),
    ],
)  # fmt: skip
def test_command_bad_inputs(pair, tmp_path, capsys, content, code, phrase):
    a, _ = pair
    bad = tmp_path / "bad.json"
    if content is not None:
        bad.write_text(content)
    assert main([str(a), str(bad)]) == code
    err = capsys.readouterr().err
    assert err.startswith(f"error: {bad}: ") and phrase in err and "\n  fix: " in err, err


def test_command_usage_errors(pair, capsys):
    a, b = pair
    assert main([str(a)]) == 2
    assert "needs at least two result files" in capsys.readouterr().err
    assert main([str(a), str(b), "--reference", "lost"]) == 2
    assert "'lost' is not determined by both results" in capsys.readouterr().err


def _with_shifts(path: Path, shifts: dict[str, dict[str, list[float]]]) -> Path:
    """The result JSON at path with per-camera error_budget.shifts (parameter -> 6-vector)."""
    doc = json.loads(path.read_text())
    for name, s in shifts.items():
        cov = doc["cameras"][name]["covariance"]
        doc["cameras"][name]["error_budget"] = {"covariance_without_consider": cov, "shifts": s}
    path.write_text(json.dumps(doc))
    return path


def test_shared_map_error_cancels_when_both_move_alike_and_counts_when_not(tmp_path):
    """Two results of one rig hold the same map fixed: a tag's one-sigma shift of 2 mm along x
    in both results cancels in the difference (d as without it); in B only (a tag only B's
    views rest on) it adds (2 mm)^2 along x: d^2 = 0.003^2 / (2e-6 + 4e-6) = 1.5; opposite
    shifts in A and B add (4 mm)^2: d^2 = 0.003^2 / 18e-6 = 0.5. The reference camera's own
    shift is carried over to k (here: r moved 2 mm along x moves k relative to r by -2 mm)."""
    zero = np.zeros((6, 6))
    u = [0, 0, 0, 0.002, 0, 0]
    neg = [0, 0, 0, -0.002, 0, 0]

    def pair(sa: dict, sb: dict, name: str):
        cams = {"r": (np.eye(4), zero), "k": (translation(1.0), diag(MRAD, MM))}
        a = write_result(tmp_path / f"{name}a.json", cams)
        cams = {"r": (np.eye(4), zero), "k": (translation(1.003), diag(MRAD, MM))}
        b = write_result(tmp_path / f"{name}b.json", cams)
        (cmp,) = compare_files([_with_shifts(a, sa), _with_shifts(b, sb)])
        return cmp.cameras[0]

    alike = pair({"k": {"tag1.tx": u}}, {"k": {"tag1.tx": u}}, "alike")
    assert alike.mahalanobis == pytest.approx(math.sqrt(4.5))
    np.testing.assert_allclose(alike.cov_shared, 0, atol=1e-18)
    only_b = pair({"k": {}}, {"k": {"tag1.tx": u}}, "onlyb")
    assert only_b.mahalanobis == pytest.approx(math.sqrt(1.5))
    opposite = pair({"k": {"tag1.tx": u}}, {"k": {"tag1.tx": neg}}, "opp")
    assert opposite.mahalanobis == pytest.approx(math.sqrt(0.5))
    # r moved by the tag in B: k relative to r moves by -2 mm, k's own +2 mm cancels it
    via_ref = pair({"k": {}}, {"r": {"tag1.tx": u}, "k": {"tag1.tx": u}}, "ref")
    assert via_ref.mahalanobis == pytest.approx(math.sqrt(4.5))
    ref_only = pair({"k": {}}, {"r": {"tag1.tx": u}, "k": {}}, "refonly")
    assert ref_only.mahalanobis == pytest.approx(math.sqrt(1.5))
