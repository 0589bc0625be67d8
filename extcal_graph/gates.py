"""Acceptance gates: per camera, pass or fail with reasons, built on the marginal covariances.

The covariance decides: a camera passes when 3 sigma (its largest world axis) lies within the
user's accuracy requirement (`required_trans_mm`, `required_rot_deg`). Count rules are guards
against what the covariance cannot see: a planar target's two-fold ambiguity (checked directly,
graph/ambiguity.py), too few corners, residuals far above the camera's own noise model, depth
that disagrees with the image. docs/gates.md.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from extcal_graph.errors import ConfigError
from extcal_graph.graph.ambiguity import CORNERS, PLANES, PoseAmbiguity
from extcal_graph.graph.result import CameraResult

REQUIRED_TRANS_MM = 9.0
REQUIRED_ROT_DEG = 0.3


@dataclass(frozen=True)
class GateConfig:
    required_trans_mm: float = REQUIRED_TRANS_MM  # 3 sigma (largest world axis) within this
    required_rot_deg: float = REQUIRED_ROT_DEG
    max_residual_ratio: float = 3.0  # reprojection RMSE / the camera's own expected RMSE
    residual_floor_px: float = 0.1  # the expected RMSE is never taken below this
    # the worst tag's residual RMS / the median of the camera's others (off: a tag within its
    # stated placement sigma reads 3x on a near camera; checks.py tag_off_map judges the tags)
    max_tag_ratio: float | None = None
    max_reprojection_rmse_px: float | None = None  # an absolute RMSE limit (off by default)
    min_tags: int = 1  # distinct map tags seen (the planar ambiguity is checked directly)
    min_corners: int = 4  # distinct map corners seen: 4 determine a pose
    max_depth_rmse_m: float = 0.05  # depth residual RMSE in the graph (skipped without depth)
    max_depth_scale_dev: float = 0.015  # |depth_scale - 1|: depth and image disagree on distance
    max_intrinsics_sigmas: float = 5.0  # the data's intrinsics vs the stated ones (4 dof, sigma)
    max_focal_sigmas: float = 3.0  # the data's focal scale vs the stated one (1 dof, sigma)
    flip_min_chi2: float = 25.0  # the flipped planar pose must cost this much more (sigma^2)
    flip_min_angle_deg: float = 30.0  # closer planar solutions (head-on tag): not resolvable
    flip_min_rmse_px: float = 1.0  # by the corners alone: flip RMS >= this and >= 3x the RMSE
    # aliases (older versions): required = 3 x max_sigma
    max_sigma_trans_mm: float | None = None
    max_sigma_rot_deg: float | None = None

    def __post_init__(self) -> None:
        for alias, key, default in (
            ("max_sigma_trans_mm", "required_trans_mm", REQUIRED_TRANS_MM),
            ("max_sigma_rot_deg", "required_rot_deg", REQUIRED_ROT_DEG),
        ):
            value = getattr(self, alias)
            if value is None:
                continue
            required = getattr(self, key)
            if required != default and not np.isclose(required, 3 * value):
                raise ConfigError(
                    None,
                    f"gates.{alias}={value} and gates.{key}={required} disagree",
                    f"set only gates.{key} (gates.{alias} is its old alias: {key} = 3 x {alias})",
                )
            object.__setattr__(self, key, 3.0 * float(value))
            object.__setattr__(self, alias, None)

    @property
    def sigma_limit_trans_mm(self) -> float:
        """The largest per-axis translation sigma that passes (required / 3)."""
        return self.required_trans_mm / 3.0

    @property
    def sigma_limit_rot_deg(self) -> float:
        return self.required_rot_deg / 3.0


@dataclass
class GateResult:
    """passed: no gate failed; not_run: the gates that could not be checked, with why (they
    are neither passed nor failed, docs/gates.md)."""

    passed: bool
    failed: list[str] = field(default_factory=list)
    not_run: list[str] = field(default_factory=list)
    margin: float | None = None  # required / 3 sigma, the worse of translation and rotation
    verdict: str = ""  # "passes with 3.1x margin (...)" / "fails: 3-sigma 11 mm > 5 mm ..."
    evidence: list[str] = field(default_factory=list)  # what decided, one line each

    def to_json(self) -> dict:
        return asdict(self)


def _over(value: float, limit: float) -> bool:
    """A value fails its gate above the limit, and when it is not finite (NaN never passes)."""
    return not np.isfinite(value) or value > limit


_AXES = ("x", "y", "z")


def _worst_axis(sigmas: np.ndarray) -> int:
    """The axis of the largest sigma, or of the first that is not finite."""
    bad = np.flatnonzero(~np.isfinite(sigmas))
    return int(bad[0]) if len(bad) else int(np.argmax(sigmas))


def _what_would_help(cam: CameraResult) -> str:
    hints = []
    amb = cam.ambiguity
    if cam.n_tags <= 1 or (amb is not None and amb.planar):
        hints.append("add a face (a second tag plane in view)")
    if cam.depth_scale is None and cam.n_depth_samples == 0:
        hints.append("record with depth")
    hints.append("record closer")
    return " or ".join(hints)


def _requirement(cam: CameraResult, cfg: GateConfig, reasons: list[str]) -> tuple[float, str]:
    """(margin, verdict) of the accuracy requirement; a failure is appended to reasons."""
    m = cam.marginal
    st, sr = np.asarray(m.sigma_trans_mm, float), np.asarray(m.sigma_rot_deg, float)
    t3, r3 = 3 * float(np.max(st)), 3 * float(np.max(sr))  # NaN and inf stay what they are
    mt = cfg.required_trans_mm / t3 if t3 > 0 else float("inf")
    mr = cfg.required_rot_deg / r3 if r3 > 0 else float("inf")
    margin = float(min(mt, mr)) if np.isfinite(t3) and np.isfinite(r3) else float("nan")
    shown = (
        f"3-sigma {t3:.2f} mm of {cfg.required_trans_mm:g} mm, {r3:.3f} of "
        f"{cfg.required_rot_deg:g} deg"
    )
    bad = []
    if _over(t3, cfg.required_trans_mm):
        axis = _AXES[_worst_axis(st)]
        bad.append(f"3-sigma {t3:.2f} mm > {cfg.required_trans_mm:g} mm required (world {axis})")
    if _over(r3, cfg.required_rot_deg):
        axis = _AXES[_worst_axis(sr)]
        bad.append(f"3-sigma {r3:.3f} deg > {cfg.required_rot_deg:g} deg required (world {axis})")
    if bad:
        reasons.append("fails: " + "; ".join(bad) + f"; what would help: {_what_would_help(cam)}")
        return margin, "fails: " + "; ".join(bad)
    return margin, f"passes with {margin:.1f}x margin ({shown})"


def _ambiguity(amb: PoseAmbiguity, cam: CameraResult, cfg: GateConfig) -> tuple[bool, str]:
    """(resolved, the evidence line) of a camera's planar two-fold ambiguity."""
    if amb.decided_by == PLANES or not amb.planar:
        return True, f"ambiguity: tags on {amb.n_planes} planes, no planar flip"
    split = amb.planar_split_deg if amb.planar_split_deg is not None else 0.0
    if split < cfg.flip_min_angle_deg:
        return False, (
            "ambiguity: one tag plane seen nearly head-on: its two planar poses are "
            f"{split:.1f} deg apart (< flip_min_angle_deg {cfg.flip_min_angle_deg:g}), a curved"
            " valley the covariance does not show"
        )
    if amb.flip_rot_deg is not None and amb.flip_rot_deg < 0.5:
        return True, (
            f"ambiguity: one tag plane; the flipped start ({split:.1f} deg away) converges back "
            "to the solved pose: no second minimum (ruled out by corners)"
        )
    costs = ", ".join(f"{k} {v:.1f}" for k, v in amb.delta_chi2.items())
    for kind, cost in amb.delta_chi2.items():
        if cost < cfg.flip_min_chi2:
            continue
        if kind == CORNERS and not (amb.flip_rmse_px or 0.0) >= max(
            cfg.flip_min_rmse_px, 3.0 * (cam.reprojection_rmse_px or 0.0)
        ):
            continue  # a corner-only verdict must stand above unmodelled errors
        return True, (
            f"ambiguity: one tag plane; the flipped pose ({amb.flip_rot_deg:.1f} deg away) is "
            f"ruled out by {kind} (extra cost in sigma^2: {costs}; its corners "
            f"{amb.flip_rmse_px:.2f} px RMS)"
        )
    return False, (
        f"ambiguity: one tag plane, and the flipped pose ({amb.flip_rot_deg:.1f} deg, "
        f"{amb.flip_trans_mm:.0f} mm away) fits nearly as well (its corners {amb.flip_rmse_px:.2f}"
        f" px RMS, extra cost in sigma^2: {costs or 'none'}); neither depth nor the floor rules it "
        "out"
    )


def evaluate_gates(cam: CameraResult, cfg: GateConfig) -> GateResult:
    """Every gate is checked (not just the first failure), so the user sees all reasons."""
    reasons: list[str] = []
    evidence: list[str] = []
    margin, verdict = None, ""
    if cam.failure:
        reasons.append(cam.failure)
    if cam.n_tags < cfg.min_tags:
        reasons.append(
            f"saw {cam.n_tags} tag(s) of the marker map (min_tags {cfg.min_tags}); record where"
            " the camera sees more faces"
        )
    if cam.n_corners_distinct < cfg.min_corners:
        reasons.append(
            f"saw {cam.n_corners_distinct} distinct corners (min_corners {cfg.min_corners})"
        )
    if cam.marginal is None and not cam.failure:
        reasons.append("no covariance: the camera was not solved")
    if cam.marginal is not None:
        margin, verdict = _requirement(cam, cfg, reasons)
        evidence.append(f"covariance: {verdict}")
    _intrinsics_gate(cam, cfg, reasons, evidence)
    amb = cam.ambiguity
    if amb is not None and amb.planar and amb.corners_sigma_trans_mm is not None:
        # evidence only: what the corners of the one plane give without depth
        t3 = 3 * float(np.max(amb.corners_sigma_trans_mm))
        r3 = 3 * float(np.max(amb.corners_sigma_rot_deg))
        evidence.append(f"one tag plane: its corners alone give 3-sigma {t3:.2f} mm, {r3:.3f} deg")
    if amb is not None and cam.marginal is not None:
        ok, line = _ambiguity(amb, cam, cfg)
        evidence.append(line)
        if not ok:
            reasons.append(
                line.replace("ambiguity: ", "two poses fit (planar ambiguity): ", 1)
                + "; add a second face, record with depth, or let the camera see the floor"
            )
    rmse = cam.reprojection_rmse_px
    if rmse is not None:
        expected = cam.expected_rmse_px
        if expected is not None and expected > 0:
            floor = expected < cfg.residual_floor_px
            expected = max(expected, cfg.residual_floor_px)
            ratio = rmse / expected
            line = (
                f"residuals: reprojection_rmse_px {rmse:.3f} is {ratio:.2f}x the {expected:.3f} px"
                + (
                    " the camera's noise model expects"
                    if not floor
                    else " floor (residual_floor_px; the noise model expects "
                    f"{cam.expected_rmse_px:.3f})"
                )
            )
            evidence.append(line)
            if _over(ratio, cfg.max_residual_ratio):
                reasons.append(
                    f"{line} (max_residual_ratio {cfg.max_residual_ratio:g}): the residuals are"
                    " far above the camera's own noise level: check the intrinsics, the marker"
                    " map and that the object did not move"
                )
        elif not np.isfinite(rmse):
            reasons.append(f"reprojection_rmse_px {rmse:.3f} is not finite")
        if cfg.max_reprojection_rmse_px is not None and _over(rmse, cfg.max_reprojection_rmse_px):
            reasons.append(
                f"reprojection_rmse_px {rmse:.3f} > max_reprojection_rmse_px "
                f"{cfg.max_reprojection_rmse_px}"
            )
    tags = cam.tag_rmse_px or {}
    if len(tags) >= 2:
        worst = max(tags, key=lambda t: tags[t])
        ref = float(np.median([v for t, v in tags.items() if t != worst]))
        ref = max(ref, cfg.residual_floor_px)  # the floor of the residual ratio, likewise
        ratio = tags[worst] / ref
        line = (
            f"tags: tag {worst}'s corners are {ratio:.2f}x the camera's other tags "
            f"({tags[worst]:.3f} vs {ref:.3f}, residual RMS over the known scale)"
        )
        evidence.append(line)
        if cfg.max_tag_ratio is not None and _over(ratio, cfg.max_tag_ratio):
            reasons.append(
                f"{line} (max_tag_ratio {cfg.max_tag_ratio:g}): tag {worst} does not sit where the"
                " marker map says (a tag moved on the object, or a map error): re-measure the"
                " object or refine the tags (graph.refine_tag_poses)"
            )
    if cam.depth_rmse_m is not None and _over(cam.depth_rmse_m, cfg.max_depth_rmse_m):
        reasons.append(
            f"depth_rmse_m {cam.depth_rmse_m:.4f} > max_depth_rmse_m {cfg.max_depth_rmse_m}"
        )
    if cam.depth_scale is not None and _over(abs(cam.depth_scale - 1.0), cfg.max_depth_scale_dev):
        reasons.append(
            f"depth_scale {cam.depth_scale:.4f}: depth and image disagree on the distance by "
            f"{100 * abs(cam.depth_scale - 1.0):.1f} % (max_depth_scale_dev "
            f"{cfg.max_depth_scale_dev}): check the intrinsics (focal length, resolution) and the "
            "depth units"
        )
    if reasons and verdict.startswith("passes"):
        verdict = "fails: " + reasons[0]
    elif reasons and not verdict:
        verdict = "fails: " + reasons[0]
    margin = None if margin is None or not np.isfinite(margin) else float(margin)
    return GateResult(not reasons, reasons, gates_not_run(cam), margin, verdict, evidence)


def _intrinsics_gate(cam: CameraResult, cfg: GateConfig, reasons: list, evidence: list) -> None:
    """The data's own intrinsics against the stated ones (graph/intrinsics.py): the focal scale
    alone (1 dof, the error depth cannot show) and all four terms (4 dof)."""
    info = cam.intrinsics
    if info is None or info.disagreement_sigmas is None:
        return
    m, z = info.disagreement_sigmas, info.focal_sigmas
    f = 100 * info.focal_disagreement_rel
    line = (
        f"intrinsics ({info.treatment}): the data give {info.describe_disagreement()} against "
        f"the calibration: focal {z:+.1f} sigma, all four terms {m:.1f} sigma"
    )
    evidence.append(line)
    fix = "recalibrate the intrinsics or state a larger intrinsics_sigma"
    if z is None or not np.isfinite(z) or _over(abs(z), cfg.max_focal_sigmas):
        reasons.append(
            f"{cam.name}'s focal length disagrees with its calibration by {f:+.2f} % ({z:+.1f} "
            f"sigma, max_focal_sigmas {cfg.max_focal_sigmas:g}): {fix}"
        )
    elif not np.isfinite(m) or _over(m, cfg.max_intrinsics_sigmas):
        reasons.append(
            f"{cam.name}'s intrinsics disagree with its calibration by {m:.1f} sigma "
            f"({info.describe_disagreement()}; max_intrinsics_sigmas "
            f"{cfg.max_intrinsics_sigmas:g}): {fix}"
        )


def gates_not_run(cam: CameraResult) -> list[str]:
    """The gates this camera's result cannot check, each with the reason."""
    out = []
    if cam.marginal is None:
        why = "no covariance"
        out += [f"max_sigma_rot_deg: {why}", f"max_sigma_trans_mm: {why}"]
    if cam.reprojection_rmse_px is None:
        out.append("max_reprojection_rmse_px: the camera was not solved")
    if cam.world_from_cam is not None and (
        cam.intrinsics is None or cam.intrinsics.disagreement_sigmas is None
    ):
        out.append("max_intrinsics_sigmas: no free intrinsics fit (a moving target, refined tag "
                   "poses, or the fit failed)")  # fmt: skip
    if cam.depth_rmse_m is None or cam.depth_scale is None:
        solved = cam.world_from_cam is not None
        why = cam.depth_status or (
            "no depth residuals computed (target.moving)" if solved else "the camera was not solved"
        )
        if cam.depth_rmse_m is None:
            out.append(f"max_depth_rmse_m: {why}")
        if cam.depth_scale is None:
            out.append(f"max_depth_scale_dev: {why}")
    return out
