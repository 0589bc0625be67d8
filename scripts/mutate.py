"""Mutation run: one deliberate bug at a time, applied to a temporary copy of the repository
(never to the working tree), and the tests that should catch it run with a time limit.

    python3 -m uv run python scripts/mutate.py                    # every mutation
    python3 -m uv run python scripts/mutate.py --only T01 T04     # some of them
    python3 -m uv run python scripts/mutate.py --list             # what each one does
    python3 -m uv run python scripts/mutate.py --timeout 300 --json /tmp/mutate.json

Each mutation replaces an exact piece of source (it must occur `count` times, else the
mutation is "stale": the code moved, update the list) and runs its test targets in order with
`pytest -x` (cheapest first, so a kill is found early). killed: a test failed (or pytest could
not import the mutated package); survived: every target passed; timeout: the run exceeded
--timeout (counted as not killed). Score = killed / (killed + survived + timeout); stale ones are
left out and listed. T01-T21 are the deliberate bugs of issue 22's table; M01-M.. more over
graph/noise.py, gates.py, graph/edges.py, graph/factors.py, graph/marginals.py and the readers.
Results and the command that produced them: docs/reliability.md, "Mutation run"."""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


@dataclass(frozen=True)
class Mutation:
    id: str
    file: str  # relative to the repository root
    old: str
    new: str
    tests: tuple[str, ...]  # pytest targets, cheapest first
    note: str
    count: int = 1  # occurrences of `old` that are all replaced


GATES = ("tests/test_gates.py",)
NOISE = ("tests/test_noise.py",)
STATIC_HONEST = ("tests/test_graph_static.py::test_accuracy_and_sigma_honesty_over_seeds",)
CRLB = (
    "tests/test_baselines.py::test_crlb_matches_the_graph_marginal_when_the_graph_knows_the_noise",
)
MOVING_HONEST = ("tests/test_moving.py::test_moving_sigma_honesty_over_seeds",)
MOVING_FAST = ("tests/test_moving.py::test_board_rig_within_1mm_and_0_05deg",)
PRIORS = "tests/test_priors.py"
STATIC = ("tests/test_graph_static.py",)
EDGES = ("tests/test_edges.py",)
EDGE_GEOMETRY = ("tests/test_edge_geometry.py",)

MUTATIONS = [
    # --- issue 22's table ---------------------------------------------------------------
    Mutation(
        "T01",
        "extcal_graph/graph/noise.py",
        "    return scale * np.sqrt(n * sb2 + sigma_e**2), single",
        "    return 2.0 * scale * np.sqrt(n * sb2 + sigma_e**2), 2.0 * single",
        STATIC_HONEST + NOISE,
        "every static graph sigma x2",
    ),
    Mutation(
        "T02",
        "extcal_graph/graph/noise.py",
        "    return scale * np.sqrt(n * sb2 + sigma_e**2), single",
        "    return 1.3 * scale * np.sqrt(n * sb2 + sigma_e**2), 1.3 * single",
        NOISE + CRLB + STATIC_HONEST,
        "every static graph sigma x1.3",
    ),
    Mutation(
        "T03",
        "extcal_graph/graph/moving.py",
        "                sig = _edge_level(e, edge_sigma) * e.scale\n"
        "                graph.add(make_edge_factor(K, e, sig, huber_k, X(v.cam), O(v.set_index)",
        "                sig = 1.5 * _edge_level(e, edge_sigma) * e.scale\n"
        "                graph.add(make_edge_factor(K, e, sig, huber_k, X(v.cam), O(v.set_index)",
        MOVING_HONEST,
        "moving-target pixel sigma x1.5",
    ),
    Mutation(
        "T04",
        "extcal_graph/gates.py",
        "    if _over(t3, cfg.required_trans_mm):",
        "    if not np.isfinite(t3) or t3 >= cfg.required_trans_mm:",
        GATES,
        "gate 3-sigma trans > required written >=",
    ),
    Mutation(
        "T05",
        "extcal_graph/gates.py",
        "if cam.depth_rmse_m is not None and _over(cam.depth_rmse_m, cfg.max_depth_rmse_m):",
        "if False:",
        GATES,
        "depth-RMSE gate disabled",
    ),
    Mutation(
        "T06",
        "extcal_graph/graph/noise.py",
        "    dev = dev[multi] * np.sqrt(n[multi] / (n[multi] - 1.0))[:, None]",
        "    dev = dev[multi]",
        NOISE,
        "noise: the n/(n-1) correction dropped",
    ),
    Mutation(
        "T07",
        "extcal_graph/graph/noise.py",
        "    ms -= sigma_e**2 * float(np.mean(1.0 / sizes))",
        "    ms -= 0.0",
        NOISE,
        "noise: the sigma_e^2/N subtraction dropped",
    ),
    Mutation(
        "T08",
        "extcal_graph/graph/calibrate.py",
        "shrunk_sigma(\n                ms_c, dof_c, ms_pool,",
        "shrunk_sigma(\n                ms_pool, dof_c, ms_pool,",
        NOISE,
        "per-camera shrinkage ignoring the camera's own level (corners and edges)",
        count=2,
    ),
    Mutation(
        "T09",
        "extcal_graph/graph/build.py",
        "sigma = cfg.depth_scale_sigma if cfg.estimate_depth_scale else 1e-9",
        "sigma = 1e6 if cfg.estimate_depth_scale else 1e-9",
        (f"{PRIORS}::test_static_depth_poor_cameras_keep_their_scale_at_the_prior",),
        "static depth-scale prior removed",
    ),
    Mutation(
        "T10",
        "extcal_graph/graph/moving.py",
        "S(v.cam), 1.0, gtsam.noiseModel.Isotropic.Sigma(1, cfg.depth_scale_sigma)",
        "S(v.cam), 1.0, gtsam.noiseModel.Isotropic.Sigma(1, 1e6)",
        (f"{PRIORS}::test_moving_depth_poor_cameras_keep_their_scale_at_the_prior",),
        "moving depth-scale prior removed",
    ),
    Mutation(
        "T11",
        "extcal_graph/geometry.py",
        "(np.maximum(length_px, 1.0) / EDGE_REFERENCE_PX) ** -exponent",
        "(np.maximum(length_px, 1.0) / EDGE_REFERENCE_PX) ** exponent",
        (f"{PRIORS}::test_edge_row_scale_follows_the_rendered_detector_on_two_tag_sizes",),
        "edge length exponent sign flipped ((L/100)^+0.5)",
    ),
    Mutation(
        "T12",
        "extcal_graph/sources/rosbag2.py",
        "use_p = P[0, 0] > 0 and P[1, 1] > 0",
        "use_p = False",
        ("tests/test_source_rosbag2_camera_info.py",),
        "rosbag2 reader reads K instead of P",
    ),
    Mutation(
        "T13",
        "extcal_graph/graph/calibrate.py",
        "return float(np.sqrt(np.mean(r[inl] ** 2))), float(1.0 - inl.mean())",
        "return float(np.sqrt(np.mean(r**2))), float(1.0 - inl.mean())",
        (f"{PRIORS}::test_reported_depth_rmse_recomputed_from_scratch",),
        "inlier_rmse keeps outliers",
    ),
    Mutation(
        "T14",
        "extcal_graph/graph/factors.py",
        "    H_pose[:, 3:] = n_c * (-scale / b)[:, None]",
        "    H_pose[:, 3:] = n_c * (scale / b)[:, None]",
        ("tests/test_graph_static.py::test_depth_factor_jacobian_matches_numerical",),
        "depth factor Jacobian sign (translation block)",
    ),
    Mutation(
        "T15",
        "extcal_graph/graph/factors.py",
        "    H_pose[:, :3] = _cross_rows(n_c, samples.rays) * (-scale * a / (b * b))[:, None]",
        "    H_pose[:, :3] = _cross_rows(n_c, samples.rays) * (scale * a / (b * b))[:, None]",
        ("tests/test_graph_static.py::test_depth_factor_jacobian_matches_numerical",),
        "depth factor Jacobian sign (rotation block)",
    ),
    Mutation(
        "T16",
        "extcal_graph/graph/edges.py",
        "    return np.column_stack([-t[:, 1], t[:, 0]]) / np.maximum(length, 1e-9)[:, None], length",  # noqa: E501
        "    return np.column_stack([t[:, 1], t[:, 0]]) / np.maximum(length, 1e-9)[:, None], length",  # noqa: E501
        EDGE_GEOMETRY + EDGES,
        "edge normal convention broken (n = [t_y, t_x])",
    ),
    Mutation(
        "T17",
        "extcal_graph/graph/calibrate.py",
        "        res = res / np.sqrt(1.0 - group_leverages(edges, corners, poses, intrinsics))",
        "        res = res / 1.0",
        EDGES + STATIC_HONEST,
        "leverage standardisation dropped",
    ),
    Mutation(
        "T18",
        "extcal_graph/gates.py",
        "    if cam.n_tags < cfg.min_tags:",
        "    if cam.n_tags <= cfg.min_tags:",
        GATES,
        "min_tags off by one",
    ),
    Mutation(
        "T19",
        "extcal_graph/gates.py",
        "_over(abs(cam.depth_scale - 1.0), cfg.max_depth_scale_dev)",
        "False",
        GATES,
        "depth-scale gate disabled",
    ),
    Mutation(
        "T20",
        "extcal_graph/gates.py",
        "    if cam.n_corners_distinct < cfg.min_corners:",
        "    if cam.n_corners_distinct <= cfg.min_corners:",
        GATES,
        "min_corners off by one",
    ),
    Mutation(
        "T21",
        "extcal_graph/markers.py",
        "    r = np.cross(u, n)\n    h = tag_size_m / 2.0",
        "    r = -np.cross(u, n)\n    h = tag_size_m / 2.0",
        ("tests/test_markers.py",),
        "marker corner order mirrored (TR<->TL)",
    ),
    # --- more: noise ---------------------------------------------------------------------
    Mutation(
        "M01",
        "extcal_graph/graph/noise.py",
        "    return (sums / np.maximum(counts, 1.0)[:, None])",
        "    return (sums / np.maximum(counts + 1.0, 1.0)[:, None])",
        NOISE,
        "group_means divides by n + 1",
    ),
    Mutation(
        "M02",
        "extcal_graph/graph/noise.py",
        "    return float(1.4826 * np.median(np.abs(dev)))",
        "    return float(np.median(np.abs(dev)))",
        NOISE,
        "temporal_sigma without the 1.4826 MAD factor",
    ),
    Mutation(
        "M03",
        "extcal_graph/graph/noise.py",
        "    dof = max(means.size - n_params, 1)",
        "    dof = max(means.size, 1)",
        NOISE,
        "systematic_mean_square ignores the absorbed parameters",
    ),
    Mutation(
        "M04",
        "extcal_graph/graph/noise.py",
        "        ms = robust**2 * means.size / dof",
        "        ms = robust**2",
        NOISE,
        "core-only mean square without the dof correction",
    ),
    Mutation(
        "M05",
        "extcal_graph/graph/noise.py",
        "    return float(max(np.sqrt(ms), floor))\n\n\ndef shrunk_sigma",
        "    return float(np.sqrt(ms))\n\n\ndef shrunk_sigma",
        NOISE,
        "systematic_sigma ignores its floor",
    ),
    Mutation(
        "M06",
        "extcal_graph/graph/noise.py",
        "    ms = (dof_own * ms_own + dof_prior * ms_pool) / max(dof_own + dof_prior, 1e-9)",
        "    ms = (dof_own * ms_own + dof_prior * ms_own) / max(dof_own + dof_prior, 1e-9)",
        NOISE,
        "shrunk_sigma ignores the pool",
    ),
    Mutation(
        "M07",
        "extcal_graph/graph/noise.py",
        "    return scale * np.sqrt(n * sb2 + sigma_e**2), single",
        "    return scale * np.sqrt(sb2 + sigma_e**2), single",
        NOISE + STATIC_HONEST,
        "graph sigma without the N sigma_b^2 term (frames as independent)",
    ),
    Mutation(
        "M08",
        "extcal_graph/graph/noise.py",
        "    if not correlated:\n        return single, single",
        "    if False:\n        return single, single",
        NOISE,
        "correlated_repeats=false ignored",
    ),
    Mutation(
        "M09",
        "extcal_graph/graph/noise.py",
        "np.clip(means, -4.5 * robust, 4.5 * robust)",
        "np.clip(means, -1.0 * robust, 1.0 * robust)",
        NOISE,
        "systematic mean square clipped at 1 robust sigma",
    ),
    Mutation(
        "M10",
        "extcal_graph/graph/noise.py",
        "    single = scale * np.sqrt(sb2 + sigma_e**2)",
        "    single = scale * np.sqrt(sb2)",
        NOISE,
        "single-measurement sigma without sigma_e",
    ),
    # --- more: gates ---------------------------------------------------------------------
    Mutation(
        "M11",
        "extcal_graph/gates.py",
        "    return not np.isfinite(value) or value > limit",
        "    return value > limit",
        GATES,
        "NaN passes every gate",
    ),
    Mutation(
        "M12",
        "extcal_graph/gates.py",
        "        reasons.append(cam.failure)",
        "        pass",
        GATES,
        "a camera's failure reason dropped",
    ),
    Mutation(
        "M13",
        "extcal_graph/gates.py",
        "    t3, r3 = 3 * float(np.max(st)), 3 * float(np.max(sr))",
        "    t3, r3 = 3 * float(np.max(st)), 3 * float(np.min(sr))",
        GATES,
        "rotation gate reads the smallest axis",
    ),
    Mutation(
        "M14",
        "extcal_graph/gates.py",
        "    if _over(r3, cfg.required_rot_deg):",
        "    if _over(r3, cfg.required_trans_mm):",
        GATES,
        "rotation gate compared with the translation threshold",
    ),
    Mutation(
        "M15",
        "extcal_graph/gates.py",
        "            if _over(ratio, cfg.max_residual_ratio):",
        "            if False:",
        GATES,
        "residual-ratio gate disabled",
    ),
    # --- more: marginals, factors, edges ---------------------------------------------------
    Mutation(
        "M16",
        "extcal_graph/graph/marginals.py",
        "    c_tt = R @ cov_body[3:, 3:] @ R.T",
        "    c_tt = cov_body[3:, 3:]",
        STATIC_HONEST,
        "translation sigma in body axes reported as world axes",
    ),
    Mutation(
        "M17",
        "extcal_graph/graph/marginals.py",
        "    c_rr = R @ cov_body[:3, :3] @ R.T",
        "    c_rr = R.T @ cov_body[:3, :3] @ R",
        STATIC_HONEST,
        "rotation covariance rotated the wrong way",
    ),
    Mutation(
        "M18",
        "extcal_graph/graph/factors.py",
        "    res = scale * z_pred - samples.depth_m",
        "    res = z_pred - samples.depth_m",
        (
            "tests/test_graph_static.py::test_depth_factor_jacobian_matches_numerical",
            "tests/test_graph_static.py::test_depth_scale_bias_is_estimated",
        ),
        "depth factor ignores the depth scale",
    ),
    Mutation(
        "M19",
        "extcal_graph/graph/edges.py",
        "def edge_scale(length_px: np.ndarray | float, exponent: float = 0.5) -> np.ndarray:",
        "def edge_scale(length_px: np.ndarray | float, exponent: float = 0.0) -> np.ndarray:",
        (f"{PRIORS}::test_edge_row_scale_follows_the_rendered_detector_on_two_tag_sizes",),
        "edge rows without their length scale (default exponent 0)",
    ),
    Mutation(
        "M20",
        "extcal_graph/graph/calibrate.py",
        "    inl = np.abs(r - np.median(r)) <= n_sigma * max(sigma, 1e-12)",
        "    inl = np.abs(r) <= n_sigma * max(sigma, 1e-12)",
        (
            f"{PRIORS}::test_inlier_rmse_centres_its_window_on_the_median",
            f"{PRIORS}::test_reported_depth_rmse_recomputed_from_scratch",
        ),
        "inlier_rmse window not centred on the median",
    ),
    Mutation(
        "M21",
        "extcal_graph/graph/calibrate.py",
        "res_c, corners.group, sig_e_c, 6 * len(poses) + extra_params, cfg.corner_sigma_floor_px,",
        "res_c, corners.group, sig_e_c, extra_params, cfg.corner_sigma_floor_px,",
        ("tests/test_edges.py", "tests/test_graph_static.py"),
        "pooled corner sigma_b ignores the 6 pose parameters per camera (corner model)",
    ),
    Mutation(
        "M22",
        "extcal_graph/graph/moving.py",
        "    share = residuals.size * (1.0 - dof)  # the parameters these residuals absorbed",
        "    share = 0.0",
        (f"{PRIORS}::test_moving_pixel_level_recovers_the_simulated_corner_noise",)
        + MOVING_FAST
        + MOVING_HONEST,
        "moving sigma level without its dof share",
    ),
    # --- more: readers -----------------------------------------------------------------------
    Mutation(
        "M23",
        "extcal_graph/sources/rosbag2.py",
        "            cx, cy = (P[0, 2], P[1, 2]) if use_p else (K[0, 2], K[1, 2])",
        "            cx, cy = (K[0, 2], K[1, 2])",
        ("tests/test_source_rosbag2_camera_info.py",),
        "rosbag2 principal point from K",
    ),
    Mutation(
        "M24",
        "extcal_graph/sources/rosbag2.py",
        "        out = mm.astype(np.float32) * np.float32(MM_TO_M)",
        "        out = mm.astype(np.float32)",
        ("tests/test_source_rosbag2.py",),
        "rosbag2 16UC1 depth not converted to metres",
    ),
    Mutation(
        "M25",
        "extcal_graph/sources/folder.py",
        "    depth_m = depth_mm.astype(np.float32) / np.float32(1000.0)",
        "    depth_m = depth_mm.astype(np.float32) / np.float32(1024.0)",
        ("tests/test_source_folder.py",),
        "folder depth PNG scale",
    ),
    Mutation(
        "M26",
        "extcal_graph/sources/zed_conf.py",
        "            cx=(self.cx + 0.5) * factor - 0.5,",
        "            cx=self.cx * factor,",
        ("tests/test_source_svo2.py",),
        "SN.conf resolution scaling ignores the pixel centre",
    ),
    Mutation(
        "M27",
        "extcal_graph/sources/zed_conf.py",
        "    t_m = np.array([-baseline_mm, ty_mm, tz_mm]) * MM_TO_M",
        "    t_m = np.array([baseline_mm, ty_mm, tz_mm]) * MM_TO_M",
        ("tests/test_source_svo2.py",),
        "SN.conf stereo baseline sign",
    ),
]


def _copy_repo(dst: Path) -> None:
    ignore = shutil.ignore_patterns(".git", ".venv", "__pycache__", ".pytest_cache", ".ruff_cache",
                                    "*.pyc", "outputs", "multirun")  # fmt: skip
    shutil.copytree(ROOT, dst, ignore=ignore, dirs_exist_ok=True)


def _run_tests(copy: Path, targets: tuple[str, ...], timeout_s: float) -> tuple[str, float, str]:
    env = dict(os.environ, PYTHONPATH=str(copy), PYTHONDONTWRITEBYTECODE="1")
    cmd = [sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider", *targets]
    t0 = time.monotonic()
    proc = subprocess.Popen(cmd, cwd=copy, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, start_new_session=True)  # fmt: skip  # noqa: E501
    try:
        out, _ = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)  # the pytest run this script started, and its children
        proc.communicate()
        return "timeout", time.monotonic() - t0, ""
    dt = time.monotonic() - t0
    last = out.strip().splitlines()[-1] if out.strip() else ""
    if proc.returncode == 0:
        return "survived", dt, last
    if proc.returncode in (1, 2):  # tests failed / collection (import) error
        failed = [ln for ln in out.splitlines() if ln.startswith(("FAILED", "ERROR"))]
        return "killed", dt, (failed[0] if failed else last)
    return f"error (pytest exit {proc.returncode})", dt, last


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", nargs="*", help="mutation ids to run")
    ap.add_argument("--list", action="store_true", help="list the mutations and exit")
    ap.add_argument("--timeout", type=float, default=300.0, help="seconds per mutation")
    ap.add_argument("--json", type=Path, help="write the results here")
    args = ap.parse_args(argv)
    chosen = [m for m in MUTATIONS if not args.only or m.id in args.only]
    if args.list:
        for m in chosen:
            print(f"{m.id}  {m.file}: {m.note}\n      tests: {' '.join(m.tests)}")
        return 0
    results = []
    with tempfile.TemporaryDirectory(prefix="extcal-mutate-") as tmp:
        copy = Path(tmp) / "repo"
        _copy_repo(copy)
        probe = subprocess.run([sys.executable, "-c", "import extcal_graph; print(extcal_graph.__file__)"],  # noqa: E501
                               cwd=tmp, env=dict(os.environ, PYTHONPATH=str(copy)),
                               capture_output=True, text=True, check=True)  # fmt: skip
        if not probe.stdout.strip().startswith(str(copy)):
            print(f"the copy is not the package imported ({probe.stdout.strip()})", file=sys.stderr)
            return 2
        for m in chosen:
            path = copy / m.file
            original = path.read_text()
            found = original.count(m.old)
            if found != m.count:
                results.append({"id": m.id, "note": m.note, "status": "stale",
                                "detail": f"pattern found {found}x, expected {m.count}x"})  # fmt: skip  # noqa: E501
                print(f"{m.id} stale ({found}x) {m.note}", flush=True)
                continue
            path.write_text(original.replace(m.old, m.new))
            try:
                status, dt, detail = _run_tests(copy, m.tests, args.timeout)
            finally:
                path.write_text(original)
            results.append({"id": m.id, "note": m.note, "status": status,
                            "seconds": round(dt, 1), "detail": detail, "tests": list(m.tests)})  # fmt: skip  # noqa: E501
            print(f"{m.id} {status:9s} {dt:6.1f}s  {m.note}  | {detail}", flush=True)
    counted = [r for r in results if r["status"] != "stale"]
    killed = sum(r["status"] == "killed" for r in counted)
    score = killed / len(counted) if counted else float("nan")
    print(f"\nkilled {killed} / {len(counted)} = {100 * score:.1f} %"
          f" (stale: {len(results) - len(counted)})")  # fmt: skip
    print("\n| id | mutation | result | s |\n|---|---|---|---|")
    for r in results:
        print(f"| {r['id']} | {r['note']} | {r['status']} | {r.get('seconds', '')} |")
    if args.json:
        args.json.write_text(json.dumps({"score": score, "results": results}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
