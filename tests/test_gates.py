"""gates.evaluate_gates: every gate at, just under and just over its threshold, non-finite
inputs, the margin and the evidence lines, the planar-ambiguity guard, the old keys as aliases,
and each reason string exactly as docs/gates.md and the report show it."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from extcal_graph.camera import zed2i_1080p
from extcal_graph.errors import ConfigError
from extcal_graph.gates import GateConfig, evaluate_gates
from extcal_graph.graph.ambiguity import PoseAmbiguity
from extcal_graph.graph.intrinsics import IntrinsicsInfo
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
        expected_rmse_px=0.25,
        depth_rmse_m=0.01,
        depth_outlier_fraction=0.0,
        n_depth_samples=500,
        depth_verify_before=DepthVerify(None, 0),
        depth_verify_after=DepthVerify(None, 0),
        intrinsics=_intrinsics(),
    )
    return dataclasses.replace(base, **kw)


def _intrinsics(focal_rel: float = 0.0, z: float = 0.5, m: float = 1.0) -> IntrinsicsInfo:
    """The check's outcome: the data's focal `focal_rel` off the stated one, z and m sigma."""
    stated = zed2i_1080p()
    data = dataclasses.replace(stated, fx=stated.fx * (1 + focal_rel),
                               fy=stated.fy * (1 + focal_rel))  # fmt: skip
    return IntrinsicsInfo("fixed", stated, np.zeros(4), data=data, data_sigma_px=np.full(4, 2.0),
                          disagreement_sigmas=m, focal_sigmas=z)  # fmt: skip


HELP = "what would help: record closer"


def test_healthy_camera_passes_with_its_margin_and_evidence():
    g = evaluate_gates(_camera(), CFG)
    # 3 sigma = 1.5 mm of 9 mm (6x), 0.06 of 0.3 deg (5x): the worse one is the margin
    assert g.passed and g.failed == []
    assert g.margin == pytest.approx(5.0)
    assert g.verdict == "passes with 5.0x margin (3-sigma 1.50 mm of 9 mm, 0.060 of 0.3 deg)"
    assert g.evidence == [
        "covariance: passes with 5.0x margin (3-sigma 1.50 mm of 9 mm, 0.060 of 0.3 deg)",
        "intrinsics (fixed): the data give focal +0.00 %, cx +0.0 px, cy +0.0 px against the"
        " calibration: focal +0.5 sigma, all four terms 1.0 sigma",
        "residuals: reprojection_rmse_px 0.300 is 1.20x the 0.250 px the camera's noise model"
        " expects",
    ]
    assert g.to_json() == {"passed": True, "failed": [], "not_run": [],
                           "margin": pytest.approx(5.0), "verdict": g.verdict,
                           "evidence": g.evidence}  # fmt: skip


def test_intrinsics_the_data_contradict_fail_naming_focal_length_and_fix():
    g = evaluate_gates(_camera(intrinsics=_intrinsics(-0.019, -3.4, 3.6)), CFG)
    assert not g.passed
    assert g.failed == [
        "cam0's focal length disagrees with its calibration by -1.90 % (-3.4 sigma, "
        "max_focal_sigmas 3): recalibrate the intrinsics or state a larger intrinsics_sigma"
    ]
    # the focal scale within its limit, the four terms together beyond theirs (principal point)
    g = evaluate_gates(_camera(intrinsics=_intrinsics(0.0, 0.2, 5.5)), CFG)
    assert (
        len(g.failed) == 1
        and "intrinsics disagree with its calibration by 5.5 sigma" in (g.failed[0])
    )
    assert evaluate_gates(_camera(intrinsics=_intrinsics(0.004, 2.9, 4.9)), CFG).passed
    # no free fit (a moving target): listed as not run, not passed silently
    g = evaluate_gates(_camera(intrinsics=None), CFG)
    assert g.passed and g.not_run == [
        "max_intrinsics_sigmas: no free intrinsics fit (a moving target, refined tag poses, or "
        "the fit failed)"
    ]


def test_defaults_match_docs_and_conf():
    # docs/gates.md's table and docs/configuration.md state these defaults
    assert dataclasses.asdict(CFG) == {
        "required_trans_mm": 9.0,
        "required_rot_deg": 0.3,
        "max_residual_ratio": 3.0,
        "residual_floor_px": 0.1,
        "max_tag_ratio": None,
        "max_reprojection_rmse_px": None,
        "min_tags": 1,
        "min_corners": 4,
        "max_depth_rmse_m": 0.05,
        "max_depth_scale_dev": 0.015,
        "max_intrinsics_sigmas": 5.0,
        "max_focal_sigmas": 3.0,
        "flip_min_chi2": 25.0,
        "flip_min_angle_deg": 30.0,
        "flip_min_rmse_px": 1.0,
        "max_sigma_trans_mm": None,
        "max_sigma_rot_deg": None,
    }


def test_old_keys_are_aliases_of_the_requirement():
    cfg = GateConfig(max_sigma_trans_mm=2.0, max_sigma_rot_deg=0.05)
    assert cfg.required_trans_mm == 6.0 and cfg.required_rot_deg == pytest.approx(0.15)
    assert cfg.max_sigma_trans_mm is None and cfg.max_sigma_rot_deg is None  # resolved
    # the alias agreeing with an explicit requirement is fine; disagreeing is a usage error
    assert GateConfig(required_trans_mm=6.0, max_sigma_trans_mm=2.0).required_trans_mm == 6.0
    with pytest.raises(ConfigError, match="disagree"):
        GateConfig(required_trans_mm=5.0, max_sigma_trans_mm=3.0)


# (field value at the threshold, just under, just over) -> passes / fails with one exact reason.
# "fails when ... exceeds it": the threshold itself passes.
MAX_GATES = [
    (
        "rot",
        lambda v: {"marginal": _marginal(rot_deg=v / 3)},
        CFG.required_rot_deg,
        lambda v: f"fails: 3-sigma {v:.3f} deg > 0.3 deg required (world y); {HELP}",
    ),
    (
        "trans",
        lambda v: {"marginal": _marginal(trans_mm=v / 3)},
        CFG.required_trans_mm,
        lambda v: f"fails: 3-sigma {v:.2f} mm > 9 mm required (world z); {HELP}",
    ),
    (
        "residual_ratio",
        lambda v: {"reprojection_rmse_px": 0.25 * v},
        CFG.max_residual_ratio,
        lambda v: (
            f"residuals: reprojection_rmse_px {0.25 * v:.3f} is {v:.2f}x the 0.250 px the"
            " camera's noise model expects (max_residual_ratio 3): the residuals are far above"
            " the camera's own noise level: check the intrinsics, the marker map and that the"
            " object did not move"
        ),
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
    assert not g.passed and g.failed == [reason(over)], g.failed


@pytest.mark.parametrize(("name", "fields", "limit", "reason"), MAX_GATES, ids=lambda x: x)
def test_max_gate_far_over_threshold(name, fields, limit, reason):
    g = evaluate_gates(_camera(**fields(3 * limit)), CFG)
    assert g.failed == [reason(3 * limit)]


def test_failing_requirement_says_by_how_much_and_what_would_help():
    g = evaluate_gates(_camera(marginal=_marginal(trans_mm=11 / 3)), GateConfig(5.0))
    assert g.verdict == "fails: 3-sigma 11.00 mm > 5 mm required (world z)"
    assert g.margin == pytest.approx(5 / 11)
    assert g.failed == [f"fails: 3-sigma 11.00 mm > 5 mm required (world z); {HELP}"]
    # without depth and with one tag plane the hints name them
    amb = PoseAmbiguity(True, 1, "", {"corners": 1e4}, 80.0, 3000.0, 11.0)
    g = evaluate_gates(_camera(marginal=_marginal(trans_mm=11 / 3), depth_scale=None,
                               n_depth_samples=0, depth_rmse_m=None, ambiguity=amb),
                       GateConfig(5.0))  # fmt: skip
    assert g.failed[0].endswith(
        "what would help: add a face (a second tag plane in view) or record with depth or"
        " record closer"
    )


@pytest.mark.parametrize("bad", [math.nan, math.inf])
@pytest.mark.parametrize("axis", ["rot", "trans"])
def test_non_finite_sigma_fails(bad, axis):
    m = _marginal(**{"rot_deg" if axis == "rot" else "trans_mm": bad})
    g = evaluate_gates(_camera(marginal=m), CFG)
    assert not g.passed and g.margin is None
    unit = "deg" if axis == "rot" else "mm"
    assert (
        len(g.failed) == 1
        and f"3-sigma {bad * 3:.{3 if axis == 'rot' else 2}f} {unit}" in (g.failed[0])
    )


@pytest.mark.parametrize("bad", [math.nan, math.inf])
def test_non_finite_rmse_fails(bad):
    g = evaluate_gates(_camera(reprojection_rmse_px=bad), CFG)
    assert not g.passed and len(g.failed) == 1 and "max_residual_ratio 3" in g.failed[0]
    g = evaluate_gates(_camera(reprojection_rmse_px=bad, expected_rmse_px=None), CFG)
    assert g.failed == [f"reprojection_rmse_px {bad:.3f} is not finite"]


def test_a_wide_lens_at_2_px_with_an_honest_model_passes_and_far_above_it_fails():
    # 2 px where the camera's own model expects 1.5 px: not a failure (no absolute limit)
    assert evaluate_gates(_camera(reprojection_rmse_px=2.0, expected_rmse_px=1.5), CFG).passed
    # 2 px where the model expects 0.2 px: 10x, far above the camera's own noise level
    g = evaluate_gates(_camera(reprojection_rmse_px=2.0, expected_rmse_px=0.2), CFG)
    assert not g.passed and "10.00x the 0.200 px" in g.failed[0]
    # a model level below the floor: judged against the floor (0.25 px = 2.5 x 0.1 passes)
    g = evaluate_gates(_camera(reprojection_rmse_px=0.25, expected_rmse_px=0.01), CFG)
    assert g.passed and "2.50x the 0.100 px floor" in g.evidence[-1], g.evidence
    assert not evaluate_gates(_camera(reprojection_rmse_px=0.31, expected_rmse_px=0.01), CFG).passed
    # the absolute limit still applies when set
    g = evaluate_gates(_camera(reprojection_rmse_px=2.0, expected_rmse_px=1.5),
                       GateConfig(max_reprojection_rmse_px=1.0))  # fmt: skip
    assert g.failed == ["reprojection_rmse_px 2.000 > max_reprojection_rmse_px 1.0"]


def test_sigma_gate_reads_the_largest_axis():
    m = CameraMarginal(np.eye(6), np.array([0.01, 0.01, 0.2]), np.array([3.5, 0.1, 0.1]))
    g = evaluate_gates(_camera(marginal=m), CFG)
    assert g.failed == [
        "fails: 3-sigma 10.50 mm > 9 mm required (world x); 3-sigma 0.600 deg > 0.3 deg"
        f" required (world z); {HELP}"
    ]


def _flat(delta: dict, rot: float = 80.0, rmse: float = 11.0, split=None) -> PoseAmbiguity:
    split = rot if split is None else split
    return PoseAmbiguity(True, 1, "", delta, rot, 3000.0, rmse, None, None, split)


def test_planar_ambiguity_is_judged_by_its_evidence():
    # several planes: nothing to check
    g = evaluate_gates(_camera(ambiguity=PoseAmbiguity(False, 3, "planes")), CFG)
    assert g.passed and "ambiguity: tags on 3 planes, no planar flip" in g.evidence
    # one plane, the flip far off in the corners: resolved by them, named
    g = evaluate_gates(_camera(ambiguity=_flat({"corners": 3e4})), CFG)
    assert g.passed and any("ruled out by corners" in e for e in g.evidence), g.evidence
    # one plane, corners cannot tell (flip 0.6 px RMS): depth decides
    g = evaluate_gates(_camera(ambiguity=_flat({"corners": 60.0, "depth": 900.0}, rmse=0.6)), CFG)
    assert g.passed and any("ruled out by depth" in e for e in g.evidence), g.evidence
    # ... the floor decides
    g = evaluate_gates(_camera(ambiguity=_flat({"corners": 60.0, "floor": 30.0}, rmse=0.6)), CFG)
    assert g.passed and any("ruled out by floor" in e for e in g.evidence), g.evidence
    # nothing decides: fails, naming the ambiguity and what would resolve it
    g = evaluate_gates(_camera(ambiguity=_flat({"corners": 60.0, "depth": 3.0}, rmse=0.6)), CFG)
    assert not g.passed and len(g.failed) == 1
    assert g.failed[0].startswith(
        "two poses fit (planar ambiguity): one tag plane, and the"
        " flipped pose (80.0 deg, 3000 mm away) fits nearly as well"
    )
    assert g.failed[0].endswith("add a second face, record with depth, or let the camera see"
                                " the floor")  # fmt: skip
    # at the threshold the evidence counts; the corners need flip_min_rmse_px and 3x the RMSE
    assert evaluate_gates(_camera(ambiguity=_flat({"depth": 25.0}, rmse=0.1)), CFG).passed
    assert not evaluate_gates(_camera(ambiguity=_flat({"depth": 24.9}, rmse=0.1)), CFG).passed
    assert evaluate_gates(_camera(ambiguity=_flat({"corners": 30.0}, rmse=1.0)), CFG).passed
    assert not evaluate_gates(_camera(ambiguity=_flat({"corners": 30.0}, rmse=0.99)), CFG).passed
    noisy = _camera(ambiguity=_flat({"corners": 3e4}, rmse=2.0), reprojection_rmse_px=0.7,
                    expected_rmse_px=0.7)  # fmt: skip
    assert not evaluate_gates(noisy, CFG).passed  # 2 px < 3 x 0.7 px


def test_a_nearly_head_on_plane_is_not_resolvable():
    # IPPE's two poses are ~2x the view angle apart; below flip_min_angle_deg they merge
    assert evaluate_gates(_camera(ambiguity=_flat({"corners": 3e4}, split=30.0)), CFG).passed
    g = evaluate_gates(_camera(ambiguity=_flat({"corners": 3e4}, split=29.9)), CFG)
    assert not g.passed and "nearly head-on" in g.failed[0] and "29.9 deg apart" in g.failed[0]
    g = evaluate_gates(_camera(ambiguity=_flat({}, rot=None, rmse=None, split=0.0)), CFG)
    assert not g.passed and "0.0 deg apart" in g.failed[0]
    # far apart, and the flipped start converges back to the solved pose: resolved
    g = evaluate_gates(_camera(ambiguity=_flat({}, rot=0.1, rmse=None, split=60.0)), CFG)
    assert g.passed and any("converges back" in e for e in g.evidence), g.evidence


def _tags_reason(n: int, min_tags: int = 1) -> str:
    return (
        f"saw {n} tag(s) of the marker map (min_tags {min_tags}); record where the camera sees"
        " more faces"
    )


def test_min_tags_at_under_and_over():
    assert evaluate_gates(_camera(n_tags=1), CFG).passed
    assert evaluate_gates(_camera(n_tags=2), CFG).passed
    assert evaluate_gates(_camera(n_tags=0), CFG).failed == [_tags_reason(0)]
    cfg = GateConfig(min_tags=2)
    assert evaluate_gates(_camera(n_tags=2), cfg).passed
    assert evaluate_gates(_camera(n_tags=1), cfg).failed == [_tags_reason(1, 2)]


def test_min_corners_at_under_and_over():
    assert evaluate_gates(_camera(n_corners_distinct=4), CFG).passed
    assert evaluate_gates(_camera(n_corners_distinct=5), CFG).passed
    assert evaluate_gates(_camera(n_corners_distinct=3), CFG).failed == [
        "saw 3 distinct corners (min_corners 4)"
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


@pytest.mark.parametrize("bad", [math.nan, math.inf])
def test_depth_rmse_non_finite_fails(bad):
    g = evaluate_gates(_camera(depth_rmse_m=bad), CFG)
    assert g.failed == [f"depth_rmse_m {bad:.4f} > max_depth_rmse_m 0.05"]


def test_absent_depth_and_reprojection_skip_their_gates():
    # a camera without depth has depth_rmse_m / depth_scale None: those gates do not apply
    g = evaluate_gates(_camera(depth_rmse_m=None, depth_scale=None, reprojection_rmse_px=None), CFG)
    assert g.passed


def test_unsolved_camera_without_failure_says_no_covariance():
    g = evaluate_gates(_camera(marginal=None, world_from_cam=None), CFG)
    assert g.failed == ["no covariance: the camera was not solved"]
    assert g.margin is None and g.verdict == "fails: no covariance: the camera was not solved"


def test_failure_is_first_and_replaces_the_no_covariance_reason():
    msg = "the graph cannot determine this camera (GTSAM: Indeterminate linear system)"
    g = evaluate_gates(_camera(marginal=None, failure=msg), CFG)
    assert g.failed == [msg]
    # a failure with a marginal still fails (and is listed before threshold reasons)
    g = evaluate_gates(_camera(failure=msg, n_corners_distinct=3), CFG)
    assert g.failed == [msg, "saw 3 distinct corners (min_corners 4)"]
    assert g.verdict == f"fails: {msg}"


def test_every_failed_gate_is_listed_in_order():
    cam = _camera(
        n_tags=0,
        n_corners_distinct=3,
        marginal=_marginal(rot_deg=0.5, trans_mm=9.0),
        ambiguity=_flat({"corners": 1.0}, rmse=0.2),
        reprojection_rmse_px=2.5,
        depth_rmse_m=0.2,
        depth_scale=0.9,
    )
    g = evaluate_gates(cam, CFG)
    assert [r.split(":")[0].split(" (")[0] for r in g.failed] == [
        "saw 0 tag(s) of the marker map",
        "saw 3 distinct corners",
        "fails",
        "two poses fit",
        "residuals",
        "depth_rmse_m 0.2000 > max_depth_rmse_m 0.05",
        "depth_scale 0.9000",
    ]
    assert not g.passed


def test_configured_thresholds_are_the_ones_applied():
    cfg = GateConfig(
        required_trans_mm=1.2,
        required_rot_deg=0.03,
        max_residual_ratio=1.1,
        max_reprojection_rmse_px=0.2,
        min_tags=4,
        min_corners=13,
        max_depth_rmse_m=0.005,
        max_depth_scale_dev=0.0001,
    )
    g = evaluate_gates(_camera(depth_scale=1.001), cfg)
    assert g.failed == [
        "saw 3 tag(s) of the marker map (min_tags 4); record where the camera sees more faces",
        "saw 12 distinct corners (min_corners 13)",
        "fails: 3-sigma 1.50 mm > 1.2 mm required (world z); 3-sigma 0.060 deg > 0.03 deg"
        f" required (world y); {HELP}",
        "residuals: reprojection_rmse_px 0.300 is 1.20x the 0.250 px the camera's noise model"
        " expects (max_residual_ratio 1.1): the residuals are far above the camera's own noise"
        " level: check the intrinsics, the marker map and that the object did not move",
        "reprojection_rmse_px 0.300 > max_reprojection_rmse_px 0.2",
        "depth_rmse_m 0.0100 > max_depth_rmse_m 0.005",
        "depth_scale 1.0010: depth and image disagree on the distance by 0.1 %"
        " (max_depth_scale_dev 0.0001): check the intrinsics (focal length, resolution) and the"
        " depth units",
    ]


def test_a_tag_far_off_the_camera_s_other_tags_fails_naming_it():
    tags = {23: 0.2, 24: 0.25, 26: 0.75}  # 26: 3.33x the median 0.225 of the others
    cfg = dataclasses.replace(CFG, max_tag_ratio=3.0)  # off by default: evidence only
    assert evaluate_gates(_camera(tag_rmse_px=tags), CFG).passed
    g = evaluate_gates(_camera(tag_rmse_px=tags), cfg)
    assert not g.passed and g.failed == [
        "tags: tag 26's corners are 3.33x the camera's other tags (0.750 vs 0.225, residual RMS"
        " over the known scale) (max_tag_ratio 3): tag 26 does not sit where the marker map says"
        " (a tag moved on the object, or a map error): re-measure the object or refine the tags"
        " (graph.refine_tag_poses)"
    ]
    assert evaluate_gates(_camera(tag_rmse_px={23: 0.2, 24: 0.25, 26: 0.675}), cfg).passed
    assert not evaluate_gates(_camera(tag_rmse_px={23: 0.2, 24: 0.25, 26: 0.676}), cfg).passed
    # one tag: nothing to compare with
    assert evaluate_gates(_camera(tag_rmse_px={23: 5.0}), cfg).passed
    # the other tags below residual_floor_px: compared with the floor (0.104 / 0.1)
    g = evaluate_gates(_camera(tag_rmse_px={23: 0.007, 24: 0.007, 25: 0.104}), CFG)
    assert g.passed and "1.04x the camera's other tags (0.104 vs 0.100" in g.evidence[-1]
