#!/usr/bin/env python3
"""False rejects: how often a good camera (true error well inside the requirement) fails its gates.

The other side of scripts/false_accept.py. Fast simulator (sim/observations.py, tags visible up
to 88 deg so grazing faces are seen), default pipeline and gates (3 sigma within
gates.required_trans_mm / gates.required_rot_deg), varied good rigs, one kind per seed
(seed % 5):

- default:   default_rig, 4 cameras 2-3 m from the 600 mm box, 10 frames.
- grazing:   cam0 sees one face at 15-30 deg and two faces at 78-86 deg (issue 20's rig).
- one_face:  cam0 sees only a 4-tag board face (one plane) at 20-45 deg, 1.5-2.5 m, with depth.
- far:       every camera 3.5-4.5 m away.
- few:       2 frames, collect as the seed's fast debug run would.

The run checks (extcal_graph/checks.py: the object moved, a tag off the map, ...) run after
the gates as in the command; a camera they fail is not passed.

A camera counts as *good* when its true error is within half the requirement on every world
axis; a false reject is a good camera that fails. The table also lists the cameras within the
requirement, which gate failed them, and the sigmas' honesty (RMS of true error / own sigma per
world axis; all cameras, and those whose own 3 sigma is beyond the requirement).

    python3 -m uv run python scripts/false_reject.py --rigs 200 --json /tmp/fr.json
    python3 -m uv run python scripts/false_reject.py --rigs 200 --kinds far   # 40 far rigs
"""

from __future__ import annotations

import argparse
import collections
import json
import time

import numpy as np

from extcal_graph.bench.harness import calibrate_and_compare
from extcal_graph.camera import zed2i_1080p
from extcal_graph.checks import run_checks
from extcal_graph.markers import MarkerFace, MarkerMap, box_marker_map, tag_viewing_cos
from extcal_graph.pipeline import PipelineConfig
from extcal_graph.sim.observations import ObservationNoise, simulate_observations
from extcal_graph.sim.rig import RigSpec, camera_looking_at, default_rig

KINDS = ("default", "grazing", "one_face", "far", "few")
NOISE = ObservationNoise(min_facing_cos=float(np.cos(np.radians(88.0))))
FLOOR_Z = -0.3


def board_face_map(tag_size_m: float = 0.2, gap_m: float = 0.05) -> MarkerMap:
    """One plane (the box's front face, y = -0.3, normal -y) holding a 2 x 2 grid of tags."""
    box = box_marker_map()
    front = box.face_named("front")
    ref = front.corners_m[0]  # TL TR BR BL of the single box tag: its in-plane axes
    right = (ref[1] - ref[0]) / np.linalg.norm(ref[1] - ref[0])
    down = (ref[3] - ref[0]) / np.linalg.norm(ref[3] - ref[0])
    centre = ref.mean(axis=0)
    corners = []
    step = tag_size_m + gap_m
    for r in (-0.5, 0.5):
        for c in (-0.5, 0.5):
            mid = centre + c * step * right + r * step * down
            h = tag_size_m / 2
            corners.append([mid + (-h) * right + (-h) * down, mid + h * right + (-h) * down,
                            mid + h * right + h * down, mid + (-h) * right + h * down])  # fmt: skip
    face = MarkerFace("front", np.array([30, 31, 32, 33]), np.array(corners))
    return MarkerMap([face], True, dictionary=box.dictionary)


def _eye_at(centre, normal, side, angle_deg, dist_m, up=0.0):
    a = np.radians(angle_deg)
    d = np.cos(a) * normal + np.sin(a) * side + up * np.array([0.0, 0.0, 1.0])
    return centre + dist_m * d / np.linalg.norm(d)


def make_rig(kind: str, seed: int, box: MarkerMap) -> tuple[RigSpec, MarkerMap, int]:
    """(rig, marker map, frames) of one good rig (deterministic by seed)."""
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0xF12]))
    intr = zed2i_1080p()
    if kind == "far":
        return default_rig(box, 4, seed, distance_range_m=(3.5, 4.5)), box, 10
    if kind == "few":
        return default_rig(box, 4, seed), box, 2
    rig = default_rig(box, 4, seed)
    if kind == "default":
        return rig, box, 10
    if kind == "grazing":
        # front (normal -y) at 15-30 deg, top and right at 78-86 deg: search the eye direction
        for _ in range(200):
            a = rng.uniform(0.1, 0.35)
            eye = 2.5 * np.array([a, -1.0, a * rng.uniform(0.8, 1.2)])
            eye = rng.uniform(2.0, 3.0) * eye / np.linalg.norm(eye)
            ang = {t: np.degrees(np.arccos(tag_viewing_cos(c, eye)))
                   for t, c in box.corners_by_id().items()}  # fmt: skip
            if 15 <= ang[24] <= 30 and all(78 <= ang[t] <= 86 for t in (23, 26)):
                break
        cam0 = camera_looking_at("cam0", eye, np.zeros(3), intr)
        return (
            RigSpec([cam0, *rig.cameras[1:]], rig.floor_normal_world, rig.floor_offset_m),
            box,
            10,
        )
    if kind == "one_face":
        board = board_face_map()
        face = board.faces[0]
        centre = face.corners_m.reshape(-1, 3).mean(axis=0)
        normal, side = np.array([0.0, -1.0, 0.0]), np.array([1.0, 0.0, 0.0])
        cams = []
        for i in range(4):
            ang = rng.uniform(20.0, 45.0) * (1 if i % 2 else -1)
            eye = _eye_at(centre, normal, side, ang, rng.uniform(1.5, 2.5), rng.uniform(0, 0.4))
            cams.append(camera_looking_at(f"cam{i}", eye, centre, intr))
        return RigSpec(cams, floor_offset_m=FLOOR_Z), board, 10
    raise ValueError(f"kind {kind!r}: expected one of {KINDS}")


def run_rig(kind: str, seed: int, cfg: PipelineConfig, box: MarkerMap) -> list[dict]:
    rig, marker_map, frames = make_rig(kind, seed, box)
    obs = simulate_observations(marker_map, rig, frames, NOISE, seed)
    truth = {c.name: c.world_from_cam for c in rig.cameras}
    result, gates, cams = calibrate_and_compare(obs, marker_map, truth, cfg)
    # as the command: a check may fail a gate
    run_checks(obs, marker_map, result, gates, consider=cfg.calibration.consider)
    g = cfg.gates
    rows = []
    for cmp in cams:
        cam, gate = cmp.camera, cmp.gate
        row = {"kind": kind, "seed": seed, "camera": cam.name, "passed": gate.passed,
               "reasons": gate.failed, "margin": gate.margin, "n_tags": cam.n_tags}  # fmt: skip
        if cmp.errors is None:
            row.update(solved=False, good=False, within=False)
        else:
            et = float(np.max(np.abs(cmp.errors.trans_err_axes_mm)))
            er = float(np.max(np.abs(cmp.errors.rot_err_axes_deg)))
            st = np.asarray(cam.marginal.sigma_trans_mm, float)
            sr = np.asarray(cam.marginal.sigma_rot_deg, float)
            row.update(
                # the sigma's honesty: true error / own sigma per world axis
                z_trans=(np.asarray(cmp.errors.trans_err_axes_mm) / st).tolist(),
                z_rot=(np.asarray(cmp.errors.rot_err_axes_deg) / sr).tolist(),
                three_sigma_trans_mm=3 * float(np.max(st)),
                three_sigma_rot_deg=3 * float(np.max(sr)),
            )
            row.update(
                solved=True, max_err_trans_mm=et, max_err_rot_deg=er,
                good=et <= g.required_trans_mm / 2 and er <= g.required_rot_deg / 2,
                within=et <= g.required_trans_mm and er <= g.required_rot_deg,
            )  # fmt: skip
        rows.append(row)
    return rows


def _gate_of(reason: str) -> str:
    for key, name in (("two poses fit", "ambiguity"), ("corners alone", "one plane, corners"),
                      ("3-sigma", "requirement"), ("residuals", "residual ratio"),
                      ("the camera's other tags", "tag ratio"),
                      ("depth_scale", "depth scale"), ("depth_rmse", "depth RMSE"),
                      ("with it left out", "tag off map"), ("moved at about", "object moved"),
                      ("moves between frames", "target moving")):  # fmt: skip
        if key in reason:
            return name
    return reason[:40]


def summarise(rows: list[dict]) -> dict:
    g = PipelineConfig().gates
    out = {}
    for kind in [*dict.fromkeys(r["kind"] for r in rows), "all"]:
        rs = [r for r in rows if kind in ("all", r["kind"])]
        good = [r for r in rs if r["good"]]
        within = [r for r in rs if r["within"]]
        rejected = [r for r in good if not r["passed"]]
        out[kind] = {
            "rigs": len({r["seed"] for r in rs}),
            "cameras": len(rs),
            "good_cameras": len(good),
            "false_rejects": len(rejected),
            "false_reject_rate": len(rejected) / max(1, len(good)),
            "within_requirement": len(within),
            "within_but_failed": sum(not r["passed"] for r in within),
            "passed": sum(r["passed"] for r in rs),
            "passed_beyond_requirement": sum(
                r["passed"] and not r["within"] for r in rs if r["solved"]
            ),
            "rejected_by": dict(collections.Counter(_gate_of(r["reasons"][0]) for r in rejected)),
            **honesty(rs, g),
        }
    return out


def _rms_z(rows: list[dict]) -> dict:
    if not rows:
        return {"cameras": 0}
    zt = np.array([r["z_trans"] for r in rows])
    zr = np.array([r["z_rot"] for r in rows])
    return {"cameras": len(rows), "rms_z_trans_xyz": np.sqrt((zt**2).mean(0)).round(3).tolist(),
            "rms_z_rot_xyz": np.sqrt((zr**2).mean(0)).round(3).tolist(),
            "share_axes_beyond_3": float(np.mean(np.abs(np.c_[zt, zr]) > 3))}  # fmt: skip


def honesty(rows: list[dict], g) -> dict:
    """Is the sigma honest (RMS of true error / own sigma ~1)? All solved cameras, and those
    whose own 3 sigma is beyond the requirement (the ones the 3-sigma rule refuses)."""
    solved = [r for r in rows if r["solved"]]
    over = [r for r in solved if r["three_sigma_trans_mm"] > g.required_trans_mm
            or r["three_sigma_rot_deg"] > g.required_rot_deg]  # fmt: skip
    return {"honesty_all": _rms_z(solved), "honesty_3_sigma_over_requirement": _rms_z(over)}


def sweep(rigs: int, first_seed: int = 0, verbose: bool = False,
          kinds: tuple[str, ...] = KINDS) -> list[dict]:  # fmt: skip
    box = box_marker_map()
    cfg = PipelineConfig()
    rows = []
    for seed in range(first_seed, first_seed + rigs):
        kind = KINDS[seed % len(KINDS)]
        if kind not in kinds:
            continue
        new = run_rig(kind, seed, cfg, box)
        rows += new
        if verbose:
            flags = "".join(("p" if r["passed"] else ("R" if r["good"] else "x")) for r in new)
            print(f"{kind:9s} seed {seed:4d} {flags}", flush=True)
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--rigs", type=int, default=200)
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--kinds", nargs="+", default=list(KINDS), choices=KINDS,
                    help="only the seeds of these kinds (seed %% 5)")  # fmt: skip
    ap.add_argument("--json", help="write the summary and every row here")
    ap.add_argument("-v", "--verbose", action="store_true")
    args = ap.parse_args()
    t0 = time.perf_counter()
    rows = sweep(args.rigs, args.first_seed, args.verbose, tuple(args.kinds))
    summary = {"summary": summarise(rows), "wall_s": time.perf_counter() - t0, "args": vars(args)}
    print(json.dumps(summary, indent=2))
    if args.json:
        with open(args.json, "w") as f:
            json.dump({**summary, "rows": rows}, f, indent=1)


if __name__ == "__main__":
    main()
