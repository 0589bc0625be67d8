"""gates.evaluate_gates: every gate at, just under and just over its threshold, non-finite
inputs, and each reason string exactly as docs/gates.md and the report show it."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from extcal_graph.gates import GateConfig, GateResult, evaluate_gates
from extcal_graph.graph.marginals import CameraMarginal
from extcal_graph.graph.result import CameraResult, DepthVerify

CFG = GateConfig()
EPS = 1e-9  # far below every threshold, far above float rounding at these magnitudes


def _marginal(rot_deg: float = 0.02, trans_mm: float = 0.5) -> CameraMarginal:
    # the gate reads the largest axis: the other two axes are kept clearly smaller
    return CameraMarginal(
        covariance=np.eye(6) * 1e-8,
        sigma_rot_deg=np.array([rot_deg / 2, rot_deg, rot_deg / 3]),
        sigma_trans_mm=np.array([trans_mm / 3, trans_mm / 2, trans_mm]),
    )


def _camera(**kw) -> CameraResult:
    """A camera that passes every default gate; `kw` replaces fields."""
    base = CameraResult(
        name="cam0",
        serial=None,
        world_from_cam=np.eye(4),
        marginal=_marginal(),
        depth_scale=1.0,
        n_frames=10,
        n_tags=3,
        n_corners=120,
        n_corners_distinct=12,
        n_tags_rejected=0,
        n_corners_rejected=0,
        reprojection_rmse_px=0.3,
        depth_rmse_m=0.01,
        depth_outlier_fraction=0.0,
        n_depth_samples=500,
        depth_verify_before=DepthVerify(None, 0),
        depth_verify_after=DepthVerify(None, 0),
    )
    return dataclasses.replace(base, **kw)


def test_healthy_camera_passes_with_no_reason():
    g = evaluate_gates(_camera(), CFG)
    assert g == GateResult(passed=True, failed=[])
    assert g.to_json() == {"passed": True, "failed": [], "not_run": []}


def test_defaults_match_docs_and_conf():
    # docs/gates.md's table and conf/gates/default.yaml state these defaults
    assert dataclasses.asdict(CFG) == {
        "max_sigma_rot_deg": 0.1,
        "max_sigma_trans_mm": 3.0,
        "max_reprojection_rmse_px": 1.0,
        "min_tags": 2,
        "min_corners": 8,
        "max_depth_rmse_m": 0.05,
        "max_depth_scale_dev": 0.015,
    }


# (field value at the threshold, just under, just over) -> passes / fails with one exact reason.
# "fails when ... exceeds it": the threshold itself passes for the max_* gates.
MAX_GATES = [
    (
        "rot",
        lambda v: {"marginal": _marginal(rot_deg=v)},
        CFG.max_sigma_rot_deg,
        lambda v: f"sigma_rot_deg {v:.4f} > max_sigma_rot_deg 0.1",
    ),
    (
        "trans",
        lambda v: {"marginal": _marginal(trans_mm=v)},
        CFG.max_sigma_trans_mm,
        lambda v: f"sigma_trans_mm {v:.2f} > max_sigma_trans_mm 3.0",
    ),
    (
        "reprojection",
        lambda v: {"reprojection_rmse_px": v},
        CFG.max_reprojection_rmse_px,
        lambda v: f"reprojection_rmse_px {v:.3f} > max_reprojection_rmse_px 1.0",
    ),
    (
        "depth_rmse",
        lambda v: {"depth_rmse_m": v},
        CFG.max_depth_rmse_m,
        lambda v: f"depth_rmse_m {v:.4f} > max_depth_rmse_m 0.05",
    ),
]


@pytest.mark.parametrize(("name", "fields", "limit", "reason"), MAX_GATES, ids=lambda x: x)
def test_max_gate_at_under_and_over_threshold(name, fields, limit, reason):
    assert evaluate_gates(_camera(**fields(limit)), CFG).passed, name
    assert evaluate_gates(_camera(**fields(limit - EPS)), CFG).passed, name
    over = limit * (1 + 1e-6)
    g = evaluate_gates(_camera(**fields(over)), CFG)
    assert g == GateResult(passed=False, failed=[reason(over)])
    # the formatted value: the reason shows the number the user compares with the threshold
    assert (
        g.failed[0].split()[1]
        == {
            "rot": "0.1000",
            "trans": "3.00",
            "reprojection": "1.000",
            "depth_rmse": "0.0500",
        }[name]
    )


@pytest.mark.parametrize(("name", "fields", "limit", "reason"), MAX_GATES, ids=lambda x: x)
def test_max_gate_far_over_threshold(name, fields, limit, reason):
    g = evaluate_gates(_camera(**fields(3 * limit)), CFG)
    assert g.failed == [reason(3 * limit)]


@pytest.mark.parametrize(("name", "fields", "limit", "reason"), MAX_GATES, ids=lambda x: x)
@pytest.mark.parametrize("bad", [math.nan, math.inf])
def test_non_finite_value_fails_its_gate(name, fields, limit, reason, bad):
    g = evaluate_gates(_camera(**fields(bad)), CFG)
    assert g == GateResult(passed=False, failed=[reason(bad)])


def test_sigma_gate_reads_the_largest_axis():
    m = CameraMarginal(np.eye(6), np.array([0.01, 0.01, 0.2]), np.array([3.5, 0.1, 0.1]))
    g = evaluate_gates(_camera(marginal=m), CFG)
    assert g.failed == [
        "sigma_rot_deg 0.2000 > max_sigma_rot_deg 0.1",
        "sigma_trans_mm 3.50 > max_sigma_trans_mm 3.0",
    ]


def test_sigma_gate_nan_on_one_axis_fails():
    m = CameraMarginal(np.eye(6), np.array([0.01, np.nan, 0.01]), np.array([0.1, 0.1, 0.1]))
    assert evaluate_gates(_camera(marginal=m), CFG).failed == [
        "sigma_rot_deg nan > max_sigma_rot_deg 0.1"
    ]


def _tags_reason(n: int) -> str:
    return (
        f"saw {n} tag(s) of the marker map (min_tags 2): a single planar tag gives an ambiguous,"
        " weak pose; record where the camera sees more faces"
    )


def test_min_tags_at_under_and_over():
    assert evaluate_gates(_camera(n_tags=2), CFG).passed
    assert evaluate_gates(_camera(n_tags=3), CFG).passed
    assert evaluate_gates(_camera(n_tags=1), CFG).failed == [_tags_reason(1)]
    assert evaluate_gates(_camera(n_tags=0), CFG).failed == [_tags_reason(0)]


def test_min_corners_at_under_and_over():
    assert evaluate_gates(_camera(n_corners_distinct=8), CFG).passed
    assert evaluate_gates(_camera(n_corners_distinct=9), CFG).passed
    assert evaluate_gates(_camera(n_corners_distinct=7), CFG).failed == [
        "saw 7 distinct corners (min_corners 8)"
    ]


def test_depth_scale_at_under_and_over():
    dev = CFG.max_depth_scale_dev
    for s in (1 + dev, 1 - dev + EPS, 1 + dev - EPS, 1 - 0.5 * dev, 1.0):
        assert evaluate_gates(_camera(depth_scale=s), CFG).passed, s
    for s, pct in ((1.02, "2.0"), (0.98, "2.0"), (1 + dev + 1e-6, "1.5")):
        assert evaluate_gates(_camera(depth_scale=s), CFG).failed == [
            f"depth_scale {s:.4f}: depth and image disagree on the distance by {pct} %"
            " (max_depth_scale_dev 0.015): check the intrinsics (focal length, resolution)"
            " and the depth units"
        ], s


@pytest.mark.parametrize("bad", [math.nan, math.inf])
def test_depth_scale_non_finite_fails(bad):
    g = evaluate_gates(_camera(depth_scale=bad), CFG)
    assert not g.passed
    assert len(g.failed) == 1 and g.failed[0].startswith(f"depth_scale {bad:.4f}: ")


def test_absent_depth_and_reprojection_skip_their_gates():
    # a camera without depth has depth_rmse_m / depth_scale None: those gates do not apply
    g = evaluate_gates(_camera(depth_rmse_m=None, depth_scale=None, reprojection_rmse_px=None), CFG)
    assert g.passed


def test_unsolved_camera_without_failure_says_no_covariance():
    g = evaluate_gates(_camera(marginal=None, world_from_cam=None), CFG)
    assert g.failed == ["no covariance: the camera was not solved"]


def test_failure_is_first_and_replaces_the_no_covariance_reason():
    msg = "the graph cannot determine this camera (GTSAM: Indeterminate linear system)"
    g = evaluate_gates(_camera(marginal=None, failure=msg), CFG)
    assert g.failed == [msg]
    # a failure with a marginal still fails (and is listed before threshold reasons)
    g = evaluate_gates(_camera(failure=msg, n_corners_distinct=4), CFG)
    assert g.failed == [msg, "saw 4 distinct corners (min_corners 8)"]


def test_every_failed_gate_is_listed_in_order():
    cam = _camera(
        n_tags=1,
        n_corners_distinct=4,
        marginal=_marginal(rot_deg=0.5, trans_mm=9.0),
        reprojection_rmse_px=2.5,
        depth_rmse_m=0.2,
        depth_scale=0.9,
    )
    g = evaluate_gates(cam, CFG)
    assert g.failed == [
        _tags_reason(1),
        "saw 4 distinct corners (min_corners 8)",
        "sigma_rot_deg 0.5000 > max_sigma_rot_deg 0.1",
        "sigma_trans_mm 9.00 > max_sigma_trans_mm 3.0",
        "reprojection_rmse_px 2.500 > max_reprojection_rmse_px 1.0",
        "depth_rmse_m 0.2000 > max_depth_rmse_m 0.05",
        "depth_scale 0.9000: depth and image disagree on the distance by 10.0 %"
        " (max_depth_scale_dev 0.015): check the intrinsics (focal length, resolution) and the"
        " depth units",
    ]
    assert not g.passed


def test_configured_thresholds_are_the_ones_applied():
    cfg = GateConfig(
        max_sigma_rot_deg=0.01,
        max_sigma_trans_mm=0.4,
        max_reprojection_rmse_px=0.2,
        min_tags=4,
        min_corners=13,
        max_depth_rmse_m=0.005,
        max_depth_scale_dev=0.0001,
    )
    g = evaluate_gates(_camera(depth_scale=1.001), cfg)
    assert g.failed == [
        "saw 3 tag(s) of the marker map (min_tags 4): a single planar tag gives an ambiguous,"
        " weak pose; record where the camera sees more faces",
        "saw 12 distinct corners (min_corners 13)",
        "sigma_rot_deg 0.0200 > max_sigma_rot_deg 0.01",
        "sigma_trans_mm 0.50 > max_sigma_trans_mm 0.4",
        "reprojection_rmse_px 0.300 > max_reprojection_rmse_px 0.2",
        "depth_rmse_m 0.0100 > max_depth_rmse_m 0.005",
        "depth_scale 1.0010: depth and image disagree on the distance by 0.1 %"
        " (max_depth_scale_dev 0.0001): check the intrinsics (focal length, resolution) and the"
        " depth units",
    ]
