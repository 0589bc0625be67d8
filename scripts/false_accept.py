#!/usr/bin/env python3
"""False accepts: how often a camera whose true error is beyond the gates is reported as passing.

For each fault type and seed, a 4-camera rig (default_rig, ZED 2i 1080p, 2-3 m from the 600 mm
box) is simulated with the fault injected, calibrated with the default pipeline and gated:

- none:       no fault (the control).
- intrinsics: cam0 is calibrated with fx, fy off by 2 % (x1.02 on even seeds, x0.98 on odd)
              while its observations came from the true intrinsics.
- moved_tag:  one tag of the real object (drawn among the tags some camera sees) is 5 mm away
              from its map position in a random 3D direction; calibrated with the nominal map.
- depth_bias: cam0's depth reads 1 % long (x1.01, even seeds) or short (x0.99, odd); the
              depth-scale prior (1 +- 1 %) is on, as by default.
- moved_object: the box is bumped 4 mm (random direction) and 0.3 deg (random axis) after the
              first half of the frames (issue 17 item 4); every camera carries the fault.
- identical_cameras: cam1's observations are a copy of cam0's (one recording under two names,
              issue 17 item 3); cam1 carries the fault.
- focal1, focal2, focal5: cam0 is calibrated with fx, fy x1.01, x1.02, x1.05 (issue 15), with
              its depth; focal1_nodepth, focal2_nodepth, focal5_nodepth: the same with cam0's
              depth unusable (no depth samples: all NaN in a recording).
- principal5: cam0 is calibrated with cx and cy each 5 px off (+5 px even seeds, -5 odd).
- tag2mm:     one tag of the real object 2 mm from its map position (as moved_tag).

--intrinsics-sigma F_REL C_PX: every camera states that intrinsics sigma (relative focal, px of
principal point; the graph considers it, the default treatment), e.g. 0.001 5 for a ZED factory
file, 0.002 1 for the `real` simulator preset; default 0 0: exact intrinsics, as before issue 15.

--before-intrinsics-check: graph.refine_intrinsics=off and the intrinsics check's gates off (the
pipeline as before issue 15's check, for before / after rows).

The run checks (extcal_graph/checks.py) run after the gates as in the command: a camera they
fail is not passed; a camera a warning names (identical_cameras) counts as flagged, not as a
silent accept.

A camera's true error "exceeds the gates" when on some world axis its translation error is
beyond gates.required_trans_mm or its rotation error beyond gates.required_rot_deg (the user's
requirement; a camera passes when 3 sigma is within it): passing beyond that is a false
accept. Issue 15's count ("false_accepts_issue15"): a passing camera whose translation error
is beyond max(5 mm, 3 x its own sigma) on some world axis. The stricter count is "passing
while some axis is beyond 3 x the camera's own reported sigma" (for honest Gaussian sigmas
~1.6 % of cameras are, by chance: 6 axes x 0.27 %; the control row gives the measured base
rate).

The fast simulator (sim/observations.py: true projections + the rendered rig's corner and depth
error model) runs the big sweep; --rendered runs the full renderer + detector instead (slower:
use fewer seeds). Every run also evaluates the checks proposed in docs/reliability.md
(PROPOSED): fail a camera whose estimated depth scale is more than 1.5 % from 1 (depth and image
disagree on the distance: wrong intrinsics), and lower max_reprojection_rmse_px to 0.5.

    python3 -m uv run python scripts/false_accept.py --rigs 200 --json /tmp/fa.json
    python3 -m uv run python scripts/false_accept.py --rigs 10 --rendered --frames 3 -v
    python3 -m uv run python scripts/false_accept.py --rigs 200 --refine-tags-mm 3
    python3 -m uv run python scripts/false_accept.py --rigs 200 --faults focal1 focal2 focal5 \
        focal1_nodepth focal2_nodepth focal5_nodepth principal5 tag2mm --json /tmp/fa15.json

In chunks (a long sweep in the background, one fault or seed range per run), then one table:

    FA="nice python3 -m uv run python scripts/false_accept.py --faults moved_tag --rigs 100"
    $FA --json /tmp/a.json; $FA --first-seed 100 --json /tmp/b.json
    python3 -m uv run python scripts/false_accept.py --merge /tmp/a.json /tmp/b.json
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import json
import sys
import time
from collections.abc import Sequence

import cv2
import numpy as np

from extcal_graph.bench.harness import calibrate_and_compare, render_and_observe
from extcal_graph.camera import IntrinsicsSigma, PinholeIntrinsics, zed2i_1080p
from extcal_graph.checks import run_checks
from extcal_graph.gates import GateConfig
from extcal_graph.geometry import invert_pose, make_pose
from extcal_graph.markers import MarkerFace, MarkerMap, box_marker_map
from extcal_graph.observations import CameraObservations
from extcal_graph.observations.data import DepthSamples
from extcal_graph.pipeline import PipelineConfig
from extcal_graph.sim.observations import ObservationNoise, simulate_observations, visible_tags
from extcal_graph.sim.rig import RigSpec, default_rig

FOCAL = {"focal1": 0.01, "focal2": 0.02, "focal5": 0.05}  # issue 15: relative focal errors
FOCAL |= {f"{k}_nodepth": v for k, v in list(FOCAL.items())}
BASE_FAULTS = ("none", "intrinsics", "moved_tag", "depth_bias", "moved_object",
               "identical_cameras")  # fmt: skip
ISSUE15_FAULTS = (*FOCAL, "principal5", "tag2mm")
FAULTS = (*BASE_FAULTS, *ISSUE15_FAULTS)
PRINCIPAL_PX = 5.0
TAG2_SHIFT_M = 0.002
ISSUE15_MIN_MM = 5.0  # issue 15: a passing camera must be within max(5 mm, 3 sigma) of the truth
BUMP_MM = 4.0
BUMP_DEG = 0.3
INTRINSICS_ERROR = 0.02
TAG_SHIFT_M = 0.005
DEPTH_BIAS = 0.01
# proposed checks: |depth_scale - 1| beyond max_depth_scale_dev fails the camera; a tighter
# reprojection gate
PROPOSED = {"max_depth_scale_dev": 0.015, "max_reprojection_rmse_px": 0.5}


def moved_tag_map(marker_map: MarkerMap, tag_id: int, shift_m: np.ndarray) -> MarkerMap:
    """The real object: `marker_map` with tag `tag_id` displaced by `shift_m` (world axes)."""
    faces = []
    for f in marker_map.faces:
        corners = f.corners_m.copy()
        for k, i in enumerate(f.ids.astype(int)):
            if i == tag_id:
                corners[k] = corners[k] + shift_m
        faces.append(MarkerFace(f.name, f.ids.copy(), corners))
    return MarkerMap(faces, marker_map.has_face_metadata, dictionary=marker_map.dictionary)


def scaled_focal(intr: PinholeIntrinsics, factor: float) -> PinholeIntrinsics:
    return dataclasses.replace(intr, fx=intr.fx * factor, fy=intr.fy * factor)


@dataclasses.dataclass
class FaultCase:
    """One simulated rig with its fault: the real object, the rig, which cameras carry it."""

    fault: str
    seed: int
    rig: RigSpec
    real_map: MarkerMap
    faulty: set[str]
    focal_factor: dict[str, float]
    detail: str
    rig_after: RigSpec | None = None  # moved_object: the rig as it sees the bumped box
    principal_px: dict[str, float] = dataclasses.field(default_factory=dict)  # cx, cy offset
    no_depth: set[str] = dataclasses.field(default_factory=set)  # cameras without usable depth


def make_case(fault: str, seed: int, nominal: MarkerMap, n_cameras: int = 4,
              intrinsics: PinholeIntrinsics | None = None) -> FaultCase:  # fmt: skip
    """The rig and the real object for `fault` (deterministic by seed)."""
    if fault not in FAULTS:
        raise ValueError(f"fault {fault!r}: expected one of {FAULTS}")
    rig = default_rig(nominal, n_cameras, seed, intrinsics=intrinsics)
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0xFA]))
    sign = 1.0 if seed % 2 == 0 else -1.0
    real, faulty, focal, detail = nominal, set(), {}, ""
    cam0 = rig.cameras[0]
    if fault == "intrinsics":
        focal = {cam0.name: 1.0 + sign * INTRINSICS_ERROR}
        faulty = {cam0.name}
        detail = f"{cam0.name} fx, fy x{focal[cam0.name]:.2f}"
    elif fault == "depth_bias":
        cam0.depth_scale = 1.0 + sign * DEPTH_BIAS
        faulty = {cam0.name}
        detail = f"{cam0.name} depth x{cam0.depth_scale:.2f}"
    elif fault in FOCAL:
        focal = {cam0.name: 1.0 + FOCAL[fault]}
        faulty = {cam0.name}
        nodepth = fault.endswith("_nodepth")
        detail = f"{cam0.name} fx, fy x{focal[cam0.name]:.2f}" + (", no depth" if nodepth else "")
        case = FaultCase(fault, seed, rig, real, faulty, focal, detail)
        case.no_depth = {cam0.name} if nodepth else set()
        return case
    elif fault == "principal5":
        case = FaultCase(fault, seed, rig, real, {cam0.name}, {},
                         f"{cam0.name} cx, cy {sign * PRINCIPAL_PX:+g} px")  # fmt: skip
        case.principal_px = {cam0.name: sign * PRINCIPAL_PX}
        return case
    elif fault in ("moved_tag", "tag2mm"):
        seen = {c.name: visible_tags(nominal, c.world_from_cam, c.intrinsics, 0.2)
                for c in rig.cameras}  # fmt: skip
        candidates = sorted({t for v in seen.values() for t in v})
        tag = int(rng.choice(candidates))
        d = rng.normal(size=3)
        shift = (TAG_SHIFT_M if fault == "moved_tag" else TAG2_SHIFT_M) * d / np.linalg.norm(d)
        real = moved_tag_map(nominal, tag, shift)
        faulty = {n for n, v in seen.items() if tag in v}
        detail = f"tag {tag} moved {np.round(shift * 1e3, 2).tolist()} mm"
    elif fault == "moved_object":
        d, axis = rng.normal(size=3), rng.normal(size=3)
        rot = cv2.Rodrigues(np.radians(BUMP_DEG) * axis / np.linalg.norm(axis))[0]
        bump = make_pose(rot, BUMP_MM * 1e-3 * d / np.linalg.norm(d))  # world_from_world'
        moved = [dataclasses.replace(c, world_from_cam=invert_pose(bump) @ c.world_from_cam)
                 for c in rig.cameras]  # fmt: skip
        after = RigSpec(moved, rig.floor_normal_world, rig.floor_offset_m)
        faulty = {c.name for c in rig.cameras}
        detail = f"box bumped {BUMP_MM:g} mm / {BUMP_DEG:g} deg mid-recording"
        return FaultCase(fault, seed, rig, real, faulty, focal, detail, after)
    elif fault == "identical_cameras":
        faulty = {rig.cameras[1].name}
        detail = f"{rig.cameras[1].name} is a copy of {cam0.name}"
    return FaultCase(fault, seed, rig, real, faulty, focal, detail)


def observations_fast(
    case: FaultCase, frames: int, sigma: tuple[float, float] = (0.0, 0.0)
) -> list[CameraObservations]:
    """The fast simulator's observations with the fault; every camera states the intrinsics
    sigma (relative focal, principal point px; (0, 0): exact)."""
    obs = _faulty_observations(case, frames)
    if any(sigma):
        for o in obs:
            i = o.intrinsics
            f, c = sigma
            o.intrinsics_sigma = IntrinsicsSigma(f * i.fx, f * i.fy, c, c, "false_accept")
    return obs


def _faulty_observations(case: FaultCase, frames: int) -> list[CameraObservations]:
    if case.rig_after is not None:  # the bump after the first half of the frames
        k = frames // 2
        obs = simulate_observations(case.real_map, case.rig, k, ObservationNoise(), case.seed)
        late = simulate_observations(case.real_map, case.rig_after, frames - k,
                                     ObservationNoise(), case.seed + 1_000_003)  # fmt: skip
        for o, o2 in zip(obs, late, strict=True):
            o.frames += [dataclasses.replace(f, frame_index=f.frame_index + k) for f in o2.frames]
        return obs
    obs = simulate_observations(case.real_map, case.rig, frames, ObservationNoise(), case.seed)
    if case.fault == "identical_cameras":
        obs[1] = dataclasses.replace(copy.deepcopy(obs[0]), name=obs[1].name, serial=obs[1].serial)
    for o in obs:
        if o.name in case.focal_factor:
            o.intrinsics = scaled_focal(o.intrinsics, case.focal_factor[o.name])
        if o.name in case.principal_px:
            d = case.principal_px[o.name]
            o.intrinsics = dataclasses.replace(o.intrinsics, cx=o.intrinsics.cx + d,
                                               cy=o.intrinsics.cy + d)  # fmt: skip
        if o.name in case.no_depth:
            for f in o.frames:
                f.depth = DepthSamples.empty()
    return obs


def observations_rendered(case: FaultCase, frames: int, cfg: PipelineConfig):
    from extcal_graph.sources.base import InMemoryStream

    def with_focal_fault(streams):
        return [
            InMemoryStream(s.name, scaled_focal(s.intrinsics, case.focal_factor[s.name]),
                           s.frame_list, s.serial) if s.name in case.focal_factor else s
            for s in streams
        ]  # fmt: skip

    _, obs = render_and_observe(case.real_map, case.rig, frames, case.seed, cfg,
                                streams_of=with_focal_fault)  # fmt: skip
    return obs


def _per_camera(value: float | dict, name: str) -> float | None:
    """A noise figure that is pooled (a number) or per camera (a dict by camera name)."""
    value = value.get(name) if isinstance(value, dict) else value
    return None if value is None else float(value)


def run_case(case: FaultCase, nominal: MarkerMap, cfg: PipelineConfig, frames: int,
             rendered: bool = False,
             sigma: tuple[float, float] = (0.0, 0.0)) -> list[dict]:  # fmt: skip
    """Calibrate one faulty rig with the nominal map: one row per camera."""
    if rendered and (case.fault in ("moved_object", "identical_cameras")
                     or case.principal_px or case.no_depth):  # fmt: skip
        raise ValueError(f"{case.fault}: fast simulator only")
    obs = (observations_rendered(case, frames, cfg) if rendered
           else observations_fast(case, frames, sigma))  # fmt: skip
    truth = {c.name: c.world_from_cam for c in case.rig.cameras}
    result, gates, cams = calibrate_and_compare(obs, nominal, truth, cfg)
    checks = run_checks(obs, nominal, result, gates,  # may fail a gate in place
                        map_refined=cfg.calibration.graph.refine_tag_poses,
                        consider=cfg.calibration.consider)  # fmt: skip
    named = {n for c in checks for n in c.cameras}
    g = cfg.gates
    rows = []
    for cmp in cams:
        cam, gate = cmp.camera, cmp.gate
        row = {"fault": case.fault, "seed": case.seed, "camera": cam.name, "detail": case.detail,
               "faulty": cam.name in case.faulty, "passed": gate.passed,
               "reasons": gate.failed, "solved": cam.marginal is not None,
               "flagged": cam.name in named}  # fmt: skip
        if cmp.errors is not None:
            et, er = cmp.errors.trans_err_axes_mm, cmp.errors.rot_err_axes_deg
            st, sr = cam.marginal.sigma_trans_mm, cam.marginal.sigma_rot_deg
            exceeds = bool(np.max(np.abs(et)) > g.required_trans_mm
                           or np.max(np.abs(er)) > g.required_rot_deg)  # fmt: skip
            beyond_own = bool(np.any(np.abs(et) > 3 * st) or np.any(np.abs(er) > 3 * sr))
            beyond_15 = bool(np.any(np.abs(et) > np.maximum(ISSUE15_MIN_MM, 3 * st)))
            scale = cam.depth_scale
            row.update(
                err_trans_mm=et.tolist(), err_rot_deg=er.tolist(),
                sigma_trans_mm=st.tolist(), sigma_rot_deg=sr.tolist(),
                max_err_trans_mm=float(np.max(np.abs(et))),
                max_err_rot_deg=float(np.max(np.abs(er))),
                exceeds_gates=exceeds, beyond_3_own_sigma=beyond_own,
                beyond_issue15=beyond_15,
                depth_scale=scale, reprojection_rmse_px=cam.reprojection_rmse_px,
                corner_sigma_px=_per_camera(result.noise["corner_sigma_systematic_px"], cam.name),
                corner_sigma_temporal_px=float(result.noise["corner_sigma_temporal_px"]),
                proposed_fails=proposed_reasons(scale, cam.reprojection_rmse_px),
            )  # fmt: skip
        rows.append(row)
    return rows


def proposed_reasons(depth_scale: float | None, reprojection_rmse_px: float | None) -> list[str]:
    """Why the proposed extra checks would fail a camera that the current gates pass."""
    out = []
    dev = None if depth_scale is None else abs(depth_scale - 1.0)
    if dev is not None and dev > PROPOSED["max_depth_scale_dev"]:
        out.append(f"depth_scale {depth_scale:.4f}: depth and image disagree by {100 * dev:.1f} %")
    rmse = reprojection_rmse_px
    if rmse is not None and rmse > PROPOSED["max_reprojection_rmse_px"]:
        out.append(f"reprojection_rmse_px {rmse:.3f} > {PROPOSED['max_reprojection_rmse_px']}")
    return out


def summarise(rows: Sequence[dict]) -> dict:
    """Per fault: cameras, passed, exceeding the gates, false accepts (now and with PROPOSED)."""
    out = {}
    for fault in dict.fromkeys(r["fault"] for r in rows):
        rs = [r for r in rows if r["fault"] == fault]
        solved = [r for r in rs if r["solved"]]
        fa = [r for r in solved if r["passed"] and r["exceeds_gates"] and not r["flagged"]]
        strict = [r for r in solved if r["passed"] and r["beyond_3_own_sigma"]]
        passed_prop = [r for r in solved if r["passed"] and not r["proposed_fails"]]
        faulty = [r for r in solved if r["faulty"]]
        out[fault] = {
            "rigs": len({r["seed"] for r in rs}),
            "crashes": sum("crash" in r for r in rs),
            "cameras": sum("crash" not in r for r in rs),
            "faulty_cameras": len(faulty),
            "passed": sum(r["passed"] for r in rs),
            "exceeding_gates": sum(r["exceeds_gates"] for r in solved),
            "false_accepts": len(fa),
            "passed_but_flagged_by_a_warning": sum(r["passed"] and r["flagged"] for r in solved),
            "false_accept_rate": len(fa) / max(1, len(rs)),
            "passed_beyond_3_own_sigma": len(strict),
            "false_accepts_issue15": sum(r["passed"] and r["beyond_issue15"] for r in solved),
            "proposed_passed": len(passed_prop),
            "proposed_false_accepts": sum(r["exceeds_gates"] for r in passed_prop),
            "proposed_passed_beyond_3_own_sigma": sum(r["beyond_3_own_sigma"] for r in passed_prop),
            "proposed_refuses_within_gates": sum(
                r["passed"] and bool(r["proposed_fails"]) and not r["exceeds_gates"] for r in solved
            ),
            "faulty_max_err_trans_mm_median": (
                float(np.median([r["max_err_trans_mm"] for r in faulty])) if faulty else None
            ),
            "faulty_max_err_trans_mm_max": (
                float(np.max([r["max_err_trans_mm"] for r in faulty])) if faulty else None
            ),
            "faulty_depth_scale_dev_median": (
                float(
                    np.median(
                        [abs(r["depth_scale"] - 1) for r in faulty if r["depth_scale"] is not None]
                    )
                )
                if faulty
                else None
            ),  # fmt: skip
        }
    return out


def pipeline_config(gates: GateConfig | None = None, tag_prior_mm: float | None = None,
                    refine_intrinsics: str | None = None):  # fmt: skip
    """The default pipeline; with tag_prior_mm, tag poses are refined (graph.refine_tag_poses)
    with that prior sigma; refine_intrinsics: graph.refine_intrinsics (None: the default)."""
    cfg = PipelineConfig(gates=gates or GateConfig())
    graph = cfg.calibration.graph
    if tag_prior_mm is not None:
        graph = dataclasses.replace(graph, refine_tag_poses=True,
                                    tag_prior_sigma_mm=float(tag_prior_mm))  # fmt: skip
    if refine_intrinsics is not None:
        graph = dataclasses.replace(graph, refine_intrinsics=refine_intrinsics)
    return dataclasses.replace(cfg, calibration=dataclasses.replace(cfg.calibration, graph=graph))


def sweep(faults: Sequence[str], rigs: int, first_seed: int = 0, frames: int = 10,
          rendered: bool = False, scale: float = 1.0, gates: GateConfig | None = None,
          verbose: bool = False, tag_prior_mm: float | None = None,
          sigma: tuple[float, float] = (0.0, 0.0),
          refine_intrinsics: str | None = None) -> list[dict]:  # fmt: skip
    nominal = box_marker_map()
    cfg = pipeline_config(gates, tag_prior_mm, refine_intrinsics)
    intr = zed2i_1080p().scaled(scale) if scale != 1.0 else None
    rows = []
    for fault in faults:
        for seed in range(first_seed, first_seed + rigs):
            case = make_case(fault, seed, nominal, intrinsics=intr)
            try:
                new = run_case(case, nominal, cfg, frames, rendered, sigma)
            except Exception as exc:  # a crash is a finding: count it, keep sweeping
                new = [{"fault": fault, "seed": seed, "camera": "*", "crash": repr(exc),
                        "faulty": False, "passed": False, "solved": False}]  # fmt: skip
                print(f"{fault} seed {seed}: CRASH {exc!r}", file=sys.stderr, flush=True)
            rows += new
            if verbose:
                worst = max((r.get("max_err_trans_mm", np.nan) for r in new), default=np.nan)
                flags = "".join("F" if r["passed"] and r.get("exceeds_gates") else
                                ("p" if r["passed"] else "x") for r in new)  # fmt: skip
                print(f"{fault:10s} seed {seed:4d} {flags} worst {worst:7.2f} mm  {case.detail}",
                      flush=True)  # fmt: skip
    return rows


def merge_chunks(paths: Sequence[str]) -> tuple[list[dict], float]:
    """The rows of several --json files and their summed wall time; a (fault, seed) in two
    chunks is refused (it would count twice)."""
    rows, wall, seen = [], 0.0, set()
    for path in paths:
        with open(path) as f:
            doc = json.load(f)
        keys = {(r["fault"], r["seed"]) for r in doc["rows"]}
        if keys & seen:
            sys.exit(f"{path}: fault/seed {sorted(keys & seen)[0]} is in an earlier chunk too")
        seen |= keys
        rows += doc["rows"]
        wall += float(doc["wall_s"])
    return rows, wall


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--rigs", type=int, default=200, help="rigs per fault type")
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--frames", type=int, default=10)
    ap.add_argument("--faults", nargs="+", default=list(FAULTS), choices=FAULTS)
    ap.add_argument("--rendered", action="store_true", help="render + detect instead of fast sim")
    ap.add_argument("--scale", type=float, default=1.0, help="image resolution factor (rendered)")
    ap.add_argument(
        "--refine-tags-mm",
        type=float,
        default=None,
        help="refine tag poses (graph.refine_tag_poses) with this prior sigma",
    )
    ap.add_argument("--intrinsics-sigma", type=float, nargs=2, default=(0.0, 0.0),
                    metavar=("F_REL", "C_PX"),
                    help="the intrinsics sigma every camera states")  # fmt: skip
    ap.add_argument("--before-intrinsics-check", action="store_true",
                    help="as before issue 15's check: graph.refine_intrinsics=off, "
                    "max_focal_sigmas and max_intrinsics_sigmas inf")  # fmt: skip
    ap.add_argument("--json", help="write the summary and every row here")
    ap.add_argument("--merge", nargs="+", metavar="JSON",
                    help="no sweep: one summary of these --json files' rows")  # fmt: skip
    ap.add_argument("-v", "--verbose", action="store_true")
    args = ap.parse_args()
    if args.merge:
        rows, wall = merge_chunks(args.merge)
        print(json.dumps({"summary": summarise(rows), "wall_s": wall, "chunks": args.merge},
                         indent=2))  # fmt: skip
        return
    t0 = time.perf_counter()
    gates = refine = None
    if args.before_intrinsics_check:
        gates = GateConfig(max_focal_sigmas=float("inf"), max_intrinsics_sigmas=float("inf"))
        refine = "off"
    rows = sweep(args.faults, args.rigs, args.first_seed, args.frames, args.rendered, args.scale,
                 gates=gates, verbose=args.verbose, tag_prior_mm=args.refine_tags_mm,
                 sigma=tuple(args.intrinsics_sigma), refine_intrinsics=refine)  # fmt: skip
    summary = {"summary": summarise(rows), "wall_s": time.perf_counter() - t0, "args": vars(args)}
    print(json.dumps(summary, indent=2))
    if args.json:
        with open(args.json, "w") as f:
            json.dump({**summary, "rows": rows}, f, indent=1)


if __name__ == "__main__":
    main()
