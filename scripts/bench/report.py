#!/usr/bin/env python3
"""Tables and plots of one benchmark run -> docs/benchmarks.md and docs/img/bench_*.png.

Reads what scripts/bench/run_all.sh wrote into OUT (seeds/seed_XXXX.json + .npz from
seed_job.py, speed.json from speed.py, run_info.json), pools the detector's measured error
statistics into the measurement model, computes every camera's Cramer-Rao bound under it
(extcal_graph.baselines.crlb), and writes the document. The analysis lives in
extcal_graph.bench.analysis (tested), the plots in extcal_graph.bench.figures, the page's text in
scripts/bench/benchmarks_template.md (str.format fields); this script makes the tables.

    uv run python scripts/bench/report.py --out outputs/bench --doc docs/benchmarks.md
    uv run python scripts/bench/report.py machine outputs/bench/machine.json
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import re  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
from collections import defaultdict  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from extcal_graph.bench import figures  # noqa: E402
from extcal_graph.bench.analysis import (  # noqa: E402
    CHI2_6,
    OUTLIER_GATE,
    bounds,
    load_seeds,
    percentile,
    pooled_noise,
)

ROOT = Path(__file__).resolve().parents[2]
TEMPLATE = Path(__file__).resolve().parent / "benchmarks_template.md"  # the page, str.format

VARIANT_LABELS = {
    "old_pnp_only": "old method, PnP stage only (no depth refinement)",
    "old": "**old method** (latest frame, PnP, L-BFGS-B on plain squared depth residuals)",
    "robust": "+ robust loss (Huber, 2 sigma)",
    "robust_conf": "+ robust + confidence weighting",
    "robust_conf_best": "+ robust + confidence + best frame",
    "graph": "**joint graph** (extcal-graph defaults)",
    "graph_no_depth": "joint graph without depth factors",
    "old_opencv_subpix": "old method on OpenCV SUBPIX corners (not our edge fit)",
}
MAIN_VARIANTS = ["old", "robust", "robust_conf", "robust_conf_best", "graph"]
FAULT_LABELS = {
    "corner_outliers": "outlier corners (fraction of all corners, moved 3-15 px)",
    "depth_outliers": "depth outliers (fraction of depth samples, Z exp(+-U(0.1, 0.7)), unflagged)",
    "depth_scale_bias": "depth scale bias (measured Z = (1 + b) Z, all cameras)",
    "duplicate_id_prints": "duplicate-id prints on the floor (rendered spare prints of map tags)",
}


# ----------------------------------------------------------------------------- helpers


def _atomic_write(path: Path, data: bytes | str) -> None:
    from extcal_graph.atomic import write_bytes_atomic

    write_bytes_atomic(path, data.encode() if isinstance(data, str) else data, mode=0o644)


def _f(x, nd: int = 3) -> str:
    if x is None or (isinstance(x, float) and not np.isfinite(x)):
        return "-"
    x = float(x)
    if x == 0:
        return "0"
    if abs(x) >= 100:
        return f"{x:.0f}"
    return f"{x:.{nd}g}"


def _table(header: list[str], rows: list[list]) -> str:
    out = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    out += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(out)


def machine_info() -> dict:
    import cv2
    import gtsam  # noqa: F401
    import scipy

    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    mem_gb = None
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemTotal:"):
                mem_gb = round(int(line.split()[1]) / 1024**2, 1)
    except OSError:
        pass

    def git(*a: str) -> str:
        try:
            return subprocess.run(
                ["git", *a], cwd=ROOT, capture_output=True, text=True, check=True
            ).stdout.strip()
        except (OSError, subprocess.CalledProcessError):
            return "?"

    from importlib.metadata import version

    return {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "memory_gb": mem_gb,
        "os": f"{platform.system()} {platform.release()}",
        "python": platform.python_version(),
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "opencv": cv2.__version__,
        "gtsam": version("gtsam"),
        "git_commit": git("rev-parse", "--short", "HEAD"),
        "git_dirty": bool(git("status", "--porcelain", "--untracked-files=no")),
        "git_modified": [
            ln.split(maxsplit=1)[-1]
            for ln in git("status", "--porcelain", "--untracked-files=no").splitlines()
        ],
        "loadavg": os.getloadavg(),
    }


# ----------------------------------------------------------------------------- sections


def accuracy_section(docs, crlb, img_dir: Path) -> tuple[str, dict]:
    rows = [r for d in docs for r in d["rows"]]
    by_v = defaultdict(list)
    for r in rows:
        by_v[r["variant"]].append(r)
    order = [v for v in VARIANT_LABELS if v in by_v]
    table = []
    summary = {}
    for v in order:
        rs = by_v[v]
        ok = [r for r in rs if r.get("solved")]
        t = [r["trans_err_mm"] for r in ok]
        rot = [r["rot_err_deg"] for r in ok]
        st = defaultdict(int)
        for r in rs:
            st[r["status"]] += 1
        mse = np.mean(np.square(t)) if t else float("nan")
        bound = np.mean([crlb[(r["seed"], r["camera"])]["trans_mse_mm2"] for r in ok]) if ok else 1
        dvb = [1e3 * r["depth_verify_before_m"] for r in rs if r.get("depth_verify_before_m")]
        dva = [1e3 * r["depth_verify_after_m"] for r in rs if r.get("depth_verify_after_m")]
        it = [r["iterations"] for r in rs]
        summary[v] = {
            "median_trans_mm": percentile(t, 50),
            "rms_trans_mm": float(np.sqrt(mse)),
            "efficiency": float(mse / bound),
            "n": len(rs),
            "solved": len(ok),
        }
        table.append(
            [
                VARIANT_LABELS[v],
                f"{len(ok)}/{len(rs)}",
                ", ".join(f"{k} {n}" for k, n in sorted(st.items())),
                _f(percentile(t, 50)),
                _f(percentile(t, 95)),
                _f(max(t) if t else None),
                _f(percentile(rot, 50), 2),
                _f(percentile(rot, 95), 2),
                f"{_f(percentile(dvb, 50))} / {_f(percentile(dva, 50))}",
                _f(percentile(it, 50)),
                _f(mse / bound),
            ]
        )
    head = [
        "variant",
        "solved",
        "status",
        "trans. median mm",
        "p95 mm",
        "max mm",
        "rot. median deg",
        "p95 deg",
        "depth check before / after, median mm",
        "iterations (median)",
        "MSE / CRLB",
    ]
    s = [_table(head, table), ""]

    cams = sorted({r["camera"] for r in rows})
    per_cam = []
    for v in order:
        line = [VARIANT_LABELS[v].replace("**", "")]
        for c in cams:
            t = [r["trans_err_mm"] for r in by_v[v] if r["camera"] == c and r.get("solved")]
            rr = [r["rot_err_deg"] for r in by_v[v] if r["camera"] == c and r.get("solved")]
            line.append(f"{_f(percentile(t, 50))} mm, {_f(percentile(rr, 50), 2)} deg")
        per_cam.append(line)
    line = ["sqrt(CRLB), median"]
    for c in cams:
        b = [np.sqrt(v["trans_mse_mm2"]) for (_, cc), v in crlb.items() if cc == c]
        line.append(f"{_f(percentile(b, 50))} mm")
    per_cam.append(line)
    s += [
        "Per camera of the rig (median over the seeds; `camN` is the N-th camera of "
        "`default_rig`, each seed places it differently):",
        "",
        _table(["variant"] + cams, per_cam),
        "",
    ]

    figures.accuracy(by_v, order, crlb, rows, cams, img_dir / "bench_accuracy.png")
    return "\n".join(s), summary


def crlb_section(docs, crlb, noise_info, models) -> tuple[str, dict]:
    graph = [r for d in docs for r in d["rows"] if r["variant"] == "graph" and r.get("solved")]
    cams = sorted({r["camera"] for r in graph})
    lines = []
    res = {}
    for c in cams + ["all"]:
        rs = [r for r in graph if c == "all" or r["camera"] == c]
        e2 = np.array([r["trans_err_mm"] ** 2 for r in rs])

        def b(key: str, rs=rs) -> np.ndarray:
            return np.array([crlb[(r["seed"], r["camera"])][key] for r in rs])

        bt = b("trans_mse_mm2")
        er2 = np.array([r["rot_err_deg"] ** 2 for r in rs])
        ratio = np.sqrt(e2 / bt)
        eff = float(e2.mean() / bt.mean())
        rng = np.random.default_rng(0)
        ref = []  # what an efficient, unbiased estimator (error ~ N(0, CRLB)) would show
        for r in rs:
            ctt = crlb[(r["seed"], r["camera"])]["bound"].covariance[3:, 3:]
            e = rng.multivariate_normal(np.zeros(3), ctt, 400)
            ref.append(np.linalg.norm(e, axis=1) / np.sqrt(np.trace(ctt)))
        tail = ratio > 3.0
        has_out = np.array([crlb[(r["seed"], r["camera"])]["n_outlier_corners"] > 0 for r in rs])
        res[c] = {
            "tail_with_outlier_corners": float(has_out[tail].mean()) if tail.any() else 0.0,
            "rest_with_outlier_corners": float(has_out[~tail].mean()) if (~tail).any() else 0.0,
            "tail_share": float(tail.mean()),
            "tail_mse_share": float(e2[tail].sum() / e2.sum()),
            "median_ratio_efficient": float(np.median(np.concatenate(ref))),
            "efficiency": eff,
            "rms_ratio": float(np.sqrt(eff)),
            "median_ratio": float(np.median(ratio)),
            "efficiency_gauss": float(e2.mean() / b("trans_mse_gauss_mm2").mean()),
            "efficiency_iid_t": float(e2.mean() / b("trans_mse_iid_t_mm2").mean()),
            "efficiency_core": float(e2.mean() / b("trans_mse_core_mm2").mean()),
        }
        lines.append(
            [
                c,
                len(rs),
                _f(np.sqrt(e2.mean())),
                _f(np.sqrt(bt.mean())),
                _f(eff),
                _f(np.sqrt(eff)),
                f"{_f(np.median(ratio))} ({_f(res[c]['median_ratio_efficient'], 2)})",
                _f(er2.mean() / b("rot_mse_deg2").mean()),
                _f(res[c]["efficiency_iid_t"]),
                _f(res[c]["efficiency_gauss"]),
                _f(res[c]["efficiency_core"]),
            ]
        )
    mean = {
        k: np.mean([v[k] for v in crlb.values()])
        for k in (
            "trans_mse_mm2",
            "trans_mse_scale_known_mm2",
            "trans_mse_corners_only_mm2",
            "trans_mse_gauss_mm2",
            "trans_mse_core_mm2",
            "trans_mse_iid_t_mm2",
        )
    }
    ni = noise_info
    thr = ni["corner_outlier_threshold_px"]
    core, gauss = models["core"], models["gauss"]
    s = [
        "Measured noise of the simulator as the graph sees it: our detector's corners and the "
        "depth samples against the truth, all seeds and cameras pooled "
        f"({ni['corner_measurements']} corner measurements in {ni['corner_groups']} repeat "
        f"groups of {'/'.join(str(n) for n in ni['corner_group_counts'])} frames, "
        f"{ni['depth_measurements']} depth samples in {ni['depth_groups']} pixels).",
        "",
        _table(
            ["corners", "x", "y"],
            [
                [
                    "systematic sigma_b, every corner (px)",
                    _f(ni["corner_sigma_b_all_px"][0]),
                    _f(ni["corner_sigma_b_all_px"][1]),
                ],
                [
                    "temporal sigma_e, every corner (px)",
                    _f(ni["corner_sigma_e_all_px"][0]),
                    _f(ni["corner_sigma_e_all_px"][1]),
                ],
                [
                    f"systematic sigma_b, core (within {OUTLIER_GATE:g} robust sigmas)",
                    _f(ni["corner_sigma_b_px"][0]),
                    _f(ni["corner_sigma_b_px"][1]),
                ],
                [
                    "temporal sigma_e, core",
                    _f(ni["corner_sigma_e_px"][0]),
                    _f(ni["corner_sigma_e_px"][1]),
                ],
                ["mean error, core (px)", _f(ni["corner_bias_px"][0]), _f(ni["corner_bias_px"][1])],
                [
                    "correlation of adjacent corners' systematic errors, core",
                    _f(ni["corner_adjacent_corr"][0], 2),
                    _f(ni["corner_adjacent_corr"][1], 2),
                ],
            ],
        ),
        "",
        "The corner errors are heavy-tailed: the groups' systematic error has median "
        f"{_f(ni['corner_err_p50_p99_max_px'][0])} px, 99th percentile "
        f"{_f(ni['corner_err_p50_p99_max_px'][1])} px, maximum "
        f"{_f(ni['corner_err_p50_p99_max_px'][2])} px; {ni['corner_outlier_groups']} of "
        f"{ni['corner_groups']} groups lie beyond {OUTLIER_GATE:g} robust sigmas "
        f"({_f(thr[0])} / {_f(thr[1])} px in x / y); by viewing angle see the table below. "
        "A maximum-likelihood Student-t fit to the group means (both axes) gives "
        f"nu = {_f(ni['t_nu'])}, scale {_f(ni['t_scale_px'])} px, i.e. a location information "
        f"(nu + 1) / ((nu + 3) s^2) = {_f(ni['t_information_px2'])} /px^2 per axis and group "
        f"(a Gaussian of sigma {_f(ni['t_equivalent_sigma_px'])} px would carry as much).",
        "",
        _table(
            [
                "viewing angle (deg)",
                "corner groups",
                "share beyond the core",
                "core RMS systematic error per axis (px)",
                "mean 1 / cos(angle)",
                "core RMS / mean 1/cos (px)",
                "core RMS along the foreshortening (px)",
                "core RMS across it (px)",
            ],
            [
                [b[0], b[1], _f(b[2], 2), _f(b[3]), _f(b[4]), _f(b[3] / b[4]), _f(b[5]), _f(b[6])]
                for b in ni["corner_outliers_by_view_angle"]
            ],
        ),
        "",
        "The corner errors are not independent: adjacent corners' errors are anti-correlated (the "
        "table above), along their shared edge's normal at "
        + " / ".join(_f(v, 2) for v in ni["corner_adjacent_corr_along_edge_normal"])
        + " (top / right / bottom / left edge, core groups), because our detector fits a "
        "line to each edge and an angle error of a line moves its two end corners in opposite "
        "directions (docs/method.md, 'Corners as edge lines'). Expressed as each edge's offset "
        "and angle (graph/edges.py; in units of (L / 100 px)^-1/2, L the edge length), the same "
        "errors:",
        "",
        _table(
            [
                "edge line parameter",
                "groups",
                "sigma_b core (px)",
                "sigma_e (px)",
                f"groups beyond {OUTLIER_GATE:g} robust sigmas",
                "Student-t nu",
                "t scale (px)",
                "t information (/px^2)",
            ],
            [
                [
                    lab,
                    e["groups"],
                    _f(e["sigma_b"]),
                    _f(e["sigma_e"]),
                    e["outlier_groups"],
                    _f(e["t_nu"]),
                    _f(e["t_scale"]),
                    _f(e["t_information"]),
                ]
                for lab, e in ((k, ni["edge"][k]) for k in ("offset", "angle"))
            ],
        ),  # fmt: skip
        "",
        f"The 8 line parameters of a tag are independent to within |correlation| <= "
        f"{_f(ni['edge'].get('max_abs_corr', float('nan')), 2)} ({ni['edge'].get('tags', 0)} "
        "tags in a camera, core groups): the law the graph's edge model assumes.",
        "",
        "Four bounds are computed, all with the repeat-group structure:",
        "",
        "- **edge t (the bound used for the target)**: every corner, as edge line parameters "
        "with their measured Student-t laws (an edge with one corner detected: that corner's "
        "displacement along the edge normal, variance offset + angle). The CRLB under the error "
        "law the simulator really has (a t-loss ML estimator reaches it asymptotically; the "
        "graph's Cauchy loss is close to, but not, that estimator).",
        "- **iid t**: every corner independent, the measured Student-t law of the corner "
        "groups: the bound the corners would give if their errors were independent (it is "
        "not a bound for the real, correlated errors: an estimator that models the "
        "correlation can beat it).",
        f"- **Gaussian**: every corner, a Gaussian of the measured variance (sigma_b = "
        f"{_f(gauss.corner_systematic_px)}, sigma_e = {_f(gauss.corner_temporal_px)} px): the "
        "least informative law of that variance, so a robust estimator can beat it.",
        f"- **core**: the core Gaussian (sigma_b = {_f(core.corner_systematic_px)}, sigma_e = "
        f"{_f(core.corner_temporal_px)} px) on the core corners only, the outlier groups "
        "removed by looking at the truth: the bound of an estimator told which corners are bad.",
        "",
        f"Depth: static k = {_f(ni['depth_k_static'])} /m, temporal k = "
        f"{_f(ni['depth_k_temporal'])} /m (sigma = k Z^2; the simulator is configured with "
        f"0.0008 and 0.0006), mean error {_f(ni['depth_bias_k'])} Z^2, Gaussian; the depth "
        "scale is a nuisance parameter with the graph's prior 1 +- 1 %.",
        "",
        _table(
            [
                "camera",
                "n",
                "RMS trans. error mm",
                "sqrt(mean CRLB t) mm (edge t)",
                "MSE / CRLB t",
                "RMS / sqrt(CRLB t)",
                "median err / sqrt(CRLB t) (an efficient estimator's)",
                "rotation MSE / CRLB t",
                "MSE / CRLB iid t",
                "MSE / CRLB Gaussian",
                "MSE / CRLB core",
            ],
            lines,
        ),
        "",
        f"Mean translation bounds (mm^2): edge t {_f(mean['trans_mse_mm2'])}, iid t "
        f"{_f(mean['trans_mse_iid_t_mm2'])}, Gaussian "
        f"{_f(mean['trans_mse_gauss_mm2'])}, core {_f(mean['trans_mse_core_mm2'])}; the t bound "
        f"with the depth scale known exactly {_f(mean['trans_mse_scale_known_mm2'])}, from the "
        f"corners alone {_f(mean['trans_mse_corners_only_mm2'])}: at this corner precision the "
        "depth samples add almost nothing to the pose (section 1 gives the two noise levels). "
        "The median column compares each camera's error with its own bound; for an unbiased "
        "estimator whose error follows the bound exactly it would be the value in brackets "
        "(Monte Carlo from the same bounds), below 1 because the median of a norm is below "
        "its RMS.",
    ]
    return "\n".join(s), res


def nees_section(docs, crlb, img_dir: Path) -> tuple[str, dict]:
    from extcal_graph.baselines.crlb import nees

    graph = [r for d in docs for r in d["rows"] if r["variant"] == "graph" and "nees" in r]
    n = np.array([r["nees"] for r in graph])
    n_crlb = []
    for r in graph:
        b = crlb[(r["seed"], r["camera"])]["bound"]
        e = np.asarray(r["tangent_err"])
        n_crlb.append(float(e @ np.linalg.solve(b.covariance, e)))
    n_crlb = np.array(n_crlb)
    del nees
    et = np.array([r["trans_err_axes_mm"] for r in graph])
    st = np.array([r["sigma_trans_mm"] for r in graph])
    er = np.array([r["rot_err_axes_deg"] for r in graph])
    sr = np.array([r["sigma_rot_deg"] for r in graph])
    cov_t = np.mean(np.abs(et) < 3 * st, axis=0)
    cov_r = np.mean(np.abs(er) < 3 * sr, axis=0)
    rms_nt = np.sqrt(np.mean((et / st) ** 2, axis=0))
    rms_nr = np.sqrt(np.mean((er / sr) ** 2, axis=0))
    sig_ratio = [
        np.sqrt(np.sum(np.square(r["sigma_trans_mm"])))
        / np.sqrt(crlb[(r["seed"], r["camera"])]["trans_mse_mm2"])
        for r in graph
    ]
    noise = [d["stats"][next(iter(d["stats"]))]["graph_noise"] for d in docs]

    def flat(key: str) -> list[float]:  # a float, or one per camera
        vals = [x[key] for x in noise]
        return [float(w) for v in vals for w in (v.values() if isinstance(v, dict) else [v])]

    gsb = flat("corner_sigma_systematic_px")
    gse = flat("corner_sigma_temporal_px")
    edges = all("edge_offset_sigma_systematic_px" in x for x in noise)
    if edges:
        eo, ea = flat("edge_offset_sigma_systematic_px"), flat("edge_angle_sigma_systematic_px")
        own = (
            "The graph's own noise estimates (`noise` block of the result, px at a 100 px edge; "
            "docs/method.md): edge offset sigma_b median "
            f"{_f(np.median(eo))} (range {_f(min(eo))}-{_f(max(eo))}), edge angle sigma_b median "
            f"{_f(np.median(ea))} (range {_f(min(ea))}-{_f(max(ea))}); measured against the truth: "
            "section 3."
        )
    else:
        own = (
            "The graph's own corner noise estimates (`noise` block of the result; sigma_b in "
            "units of its per-corner scale cos(viewing angle)^-0.5, sigma_e in px): sigma_b median "
            f"{_f(np.median(gsb))} (range {_f(min(gsb))}-{_f(max(gsb))}), sigma_e median "
            f"{_f(np.median(gse))} px (range {_f(min(gse))}-{_f(max(gse))}); measured against the "
            "truth: section 3."
        )

    def q(a):
        return [
            _f(np.mean(a)),
            _f(np.median(a)),
            _f(np.percentile(a, 95)),
            _f(np.mean(a > CHI2_6["p95"]), 2),
            _f(np.mean(a > CHI2_6["p997"]), 2),
        ]

    s = [
        _table(
            ["covariance", "mean", "median", "p95", "share > 12.59", "share > 20.06"],
            [
                ["chi-square(6) (reference)", "6", "5.35", "12.59", "0.05", "0.003"],
                ["graph marginal (reported)", *q(n)],
                ["CRLB at the truth", *q(n_crlb)],
            ],
        ),
        "",
        _table(
            ["per world axis", "x", "y", "z"],
            [
                ["translation: share within 3 sigma", *[_f(v, 3) for v in cov_t]],
                ["translation: RMS(error / sigma)", *[_f(v) for v in rms_nt]],
                ["rotation: share within 3 sigma", *[_f(v, 3) for v in cov_r]],
                ["rotation: RMS(error / sigma)", *[_f(v) for v in rms_nr]],
            ],
        ),
        "",
        f"Reported translation sigma / sqrt(CRLB): median {_f(np.median(sig_ratio))} "
        f"(p5 {_f(np.percentile(sig_ratio, 5))}, p95 {_f(np.percentile(sig_ratio, 95))}). " + own,
    ]
    figures.nees(n, n_crlb, img_dir / "bench_nees.png")
    return "\n".join(s), {
        "sigma_over_crlb_median": float(np.median(sig_ratio)),
        "nees_mean": float(n.mean()),
        "nees_median": float(np.median(n)),
        "nees_share_p95": float(np.mean(n > CHI2_6["p95"])),
        "nees_share_p997": float(np.mean(n > CHI2_6["p997"])),
        "coverage_min": float(min(cov_t.min(), cov_r.min())),
        "nees_crlb_mean": float(n_crlb.mean()),
        "coverage_t": cov_t.tolist(),
        "coverage_r": cov_r.tolist(),
    }


def opencv_section(docs) -> tuple[str, dict]:
    rel = [r for d in docs for r in d["relative"]]
    ok = [r for r in rel if "opencv_trans_err_mm" in r and "ours_trans_err_mm" in r]
    fails = [r for r in rel if r.get("opencv_failure")]
    ot = [r["opencv_trans_err_mm"] for r in ok]
    ut = [r["ours_trans_err_mm"] for r in ok]
    orr = [r["opencv_rot_err_deg"] for r in ok]
    ur = [r["ours_rot_err_deg"] for r in ok]
    ratio = [a / b for a, b in zip(ot, ut, strict=True) if b > 0]
    wm = [r for r in rel if "whole_map_trans_err_mm" in r]
    wm_t = [r["whole_map_trans_err_mm"] for r in wm]
    wm_rms = [d["relative"][0].get("whole_map_rms_px") for d in docs if d["relative"]]
    wm_rms = [v for v in wm_rms if v is not None and np.isfinite(v)]
    rms = [d["relative"][0]["opencv_rms_px"] for d in docs if d["relative"]]
    wall = [d["relative"][0]["opencv_wall_s"] for d in docs if d["relative"]]
    s = [
        _table(
            [
                "relative pose cam_i from cam0",
                "pairs",
                "trans. median mm",
                "p95 mm",
                "rot. median deg",
                "p95 deg",
            ],
            [
                [
                    "OpenCV calibrateMultiview",
                    len(ot),
                    _f(percentile(ot, 50)),
                    _f(percentile(ot, 95)),
                    _f(percentile(orr, 50), 2),
                    _f(percentile(orr, 95), 2),
                ],
                [
                    "joint graph (ours)",
                    len(ut),
                    _f(percentile(ut, 50)),
                    _f(percentile(ut, 95)),
                    _f(percentile(ur, 50), 2),
                    _f(percentile(ur, 95), 2),
                ],
            ],
        ),
        "",
        f"Error ratio OpenCV / ours (translation, per camera pair): median {_f(np.median(ratio))}"
        f", p5 {_f(np.percentile(ratio, 5))}, p95 {_f(np.percentile(ratio, 95))}; ratio of the "
        f"medians {_f(percentile(ot, 50) / percentile(ut, 50))}. OpenCV failures: {len(fails)} of "
        f"{len(rel)} pairs. OpenCV's final reprojection RMS: median {_f(np.median(rms))} px; "
        f"wall time per rig median {_f(np.median(wall))} s.",
        "",
        "The documented input (the whole box as one pattern, unseen corners at (-1, -1)) on the "
        f"same detections: final reprojection RMS median {_f(percentile(wm_rms, 50))} px (min "
        f"{_f(min(wm_rms) if wm_rms else None)}), relative translation error median "
        f"{_f(percentile(wm_t, 50))} mm over {len(wm_t)} pairs: it does not work in OpenCV 5.1.0.",
    ]
    return "\n".join(s), {"ratio_median": float(np.median(ratio))}


def robustness_section(docs, img_dir: Path) -> str:
    faults = [r for d in docs for r in d["faults"]]
    clean = [
        r
        for d in docs
        if d["faults"]
        for r in d["rows"]
        if r["variant"] in ("old", "robust_conf_best", "graph")
    ]
    seeds = sorted({r["seed"] for r in faults})
    methods = ["old", "robust_conf_best", "graph"]
    out = [
        f"{len(seeds)} seeds (x 4 cameras) per level; level 0 is the clean run of the same "
        "seeds. Cells: median / p95 translation error in mm, and the share of cameras solved "
        "(old method: status ok; graph: every gate passed).",
        "",
    ]
    plots = {}
    for fault in FAULT_LABELS:
        levels = sorted({r["level"] for r in faults if r["fault"] == fault})
        levels = [0] + levels
        rows = []
        curves = {m: [] for m in methods}
        reasons: dict[str, int] = defaultdict(int)
        for lv in levels:
            line = [_f(lv * 100, 3) + " %" if fault != "duplicate_id_prints" else str(lv)]
            for m in methods:
                src = (
                    clean
                    if lv == 0
                    else [r for r in faults if r["fault"] == fault and r["level"] == lv]
                )
                rs = [r for r in src if r["variant"] == m]
                t = [r["trans_err_mm"] for r in rs if r.get("solved")]
                good = sum(r["status"] == "ok" for r in rs)
                if m == "graph":
                    for r in rs:
                        if r["status"] != "ok" and r.get("message"):
                            first = r["message"].split(";")[0]
                            reasons[re.sub(r"\d+(\.\d+)?(e-?\d+)?", "#", first)[:120]] += 1
                line.append(f"{_f(percentile(t, 50))} / {_f(percentile(t, 95))} ({good}/{len(rs)})")
                curves[m].append((percentile(t, 50), percentile(t, 90)))
            rows.append(line)
        out += [
            f"**{FAULT_LABELS[fault]}**",
            "",
            _table(["level", "old method", "robust + conf + best frame", "joint graph"], rows),
            "",
        ]
        if reasons:
            top = sorted(reasons.items(), key=lambda kv: -kv[1])[:2]
            out += [
                "Graph gate failures, first reason: "
                + "; ".join(f'"{k}" ({n})' for k, n in top)
                + ".",
                "",
            ]
        plots[fault] = (levels, curves)
    figures.robustness(plots, methods, img_dir / "bench_robustness.png")
    return "\n".join(out)


def end_to_end_section(speed: dict) -> str:
    """The CLI rows of speed.py (speed["end_to_end"]) against the goals of issue 18."""
    rows = []
    for r in speed.get("end_to_end", []):
        st = dict(r.get("stages_s", {}))
        rd = r.get("timings_s", {}).get("read_detect")
        split = [f"read+detect {_f(rd)}"] if rd is not None else []
        split += [f"{k} {_f(v)}" for k, v in st.items() if not k.startswith("reading")]
        acc = r.get("accuracy") or {}
        goals = ", ".join(
            f"{k.replace('_', ' ')} {'<=' if not k.endswith('fps') else '>='} {_f(g)}: "
            f"{'met' if r['goals_met'][k] else 'missed'}"
            for k, g in r.get("goals", {}).items()
        )
        rows.append(
            [
                f"`{r['command']}`",
                f"{r['cameras']} x {r['frames_per_camera']}",
                _f(r["wall_s"]),
                _f(r["cpu_s"]),
                _f(r["peak_rss_mb"]),
                "-" if r.get("read_detect_fps") is None else _f(r["read_detect_fps"]),
                "; ".join(split),
                "-"
                if not acc
                else f"{_f(acc['max_trans_err_mm'])} mm / {_f(acc['max_rot_err_deg'])} deg "
                f"(sigma <= {_f(acc['max_sigma_trans_mm'])} mm)",
                goals or "-",
            ]
        )
    if not rows:
        return ""
    load = speed.get("loadavg_start")
    return "\n".join(
        [
            "End to end through the CLI (`speed.py --e2e`; one `extcal-graph` subprocess per row, "
            "inputs written untimed first; CPU = user + sys of that process, peak RSS from "
            "wait4; the split from the log's stage lines, s). "
            + (
                f"Load average at the start: {', '.join(_f(v) for v in load)} on 2 cores: other "
                "jobs shared the machine, so walls are upper bounds; compare the CPU column."
                if load
                else ""
            ),
            "",
            _table(
                [
                    "run",
                    "cameras x frames",
                    "wall s",
                    "CPU s",
                    "peak RSS MB",
                    "read+detect frames/s (wall)",
                    "split s",
                    "max error vs truth",
                    "goal (issue 18)",
                ],
                rows,
            ),  # fmt: skip
            "",
        ]
    )


def stereo_section(stereo: dict) -> str:
    """scripts/bench/stereo_depth.py: depth accuracy and time by SGBM mode, resolution, region."""
    out = []
    for rig in stereo.get("rigs", []):
        rows = [
            [
                v["variant"],
                _f(v["cpu_s_per_pair"]),
                _f(v["wall_s_per_pair"]),
                f"{v['tag_samples_bias_mm']:+.2f}",
                _f(v["tag_samples_mad_mm"]),
                _f(v["tag_samples_abs_p90_mm"]),
                f"{v['face_px_bias_mm']:+.2f}",
                _f(v["face_px_mad_mm"]),
                f"{_f(v['max_trans_err_mm'])} / {_f(v['max_rot_err_deg'])}",
                _f(v["max_sigma_trans_mm"]),
                "pass" if v["all_gates_passed"] else "FAIL",
            ]
            for v in rig["variants"]
        ]
        w, h = rig["image"]
        out += [
            f"Rig seed {rig['seed']} ({rig['cameras']} cameras x {rig['frames_per_camera']} "
            f"frames, {w}x{h}, .svo2 round trip; load average at the start "
            f"{', '.join(_f(x) for x in rig['loadavg_start'])}):",
            "",
            _table(
                [
                    "variant",
                    "CPU s / pair",
                    "wall s / pair",
                    "tag samples bias mm",
                    "tag samples MAD mm",
                    "tag samples p90 abs mm",
                    "face px bias mm",
                    "face px MAD mm",
                    "rig max error mm / deg",
                    "max sigma_trans mm",
                    "gates",
                ],
                rows,
            ),  # fmt: skip
            "",
        ]
    return "\n".join(out)


def speed_section(speed: dict, img_dir: Path) -> tuple[str, dict]:
    rd = speed["read_detect"]
    s = [
        f"Read + detect ({rd['cameras']} cameras x {rd['frames_per_camera']} frames of 1920x1080, "
        f"folder format: PNG images, .npy depth and confidence, {_f(rd['session_mb'])} MB; one "
        "process; the files are read once untimed first, so the OS page cache is warm):",
        "",
        _table(
            ["stage", "frames/s (wall)", "CPU s", "wall s"],
            [
                [
                    "read only (sources.folder)",
                    _f(rd["read"]["fps"]),
                    _f(rd["read"]["cpu_s"]),
                    _f(rd["read"]["wall_s"]),
                ],
                [
                    "read + detect + depth samples (pipeline.observe)",
                    _f(rd["read_detect"]["fps"]),
                    _f(rd["read_detect"]["cpu_s"]),
                    _f(rd["read_detect"]["wall_s"]),
                ],
                [
                    "detect + depth samples, frames in memory",
                    _f(rd["detect_in_memory"]["fps"]),
                    _f(rd["detect_in_memory"]["cpu_s"]),
                    _f(rd["detect_in_memory"]["wall_s"]),
                ],
            ],
        ),
        "",
        "CPU time above wall time means more than one core at work: the folder reader decodes "
        "in a prefetch thread (`open_session(prefetch=2)`) while the main thread detects.",
        "",
    ]
    g = speed["graph"]
    rows = []
    for r in sorted(g, key=lambda r: (r["cameras"], r["frames"])):
        b = r["best"]
        rows.append(
            [
                r["cameras"],
                r["frames"],
                r["graph"]["projection_factors"] + r["graph"].get("edge_rows", 0),
                r["graph"]["depth_samples"],
                _f(b["initialise"] + b["measurements"]),
                _f(b["build"]),
                _f(b["solve"]),
                r["lm_iterations"],
                _f(b["marginals"]),
                _f(b["total_s"]),
                _f(b["cpu_s"]),
                _f(r["peak_rss_mb"]),
                _f(r["peak_rss_mb"] - r["rss_with_observations_mb"]),
            ]
        )
    s += [
        _table(
            [
                "cameras",
                "frames",
                "corner factors",
                "depth samples",
                "init + measurements s",
                "build s",
                "solve s",
                "LM iterations",
                "marginals s",
                "total s",
                "CPU s",
                "peak RSS MB",
                "peak - before MB",
            ],
            rows,
        ),
        "",
    ]
    fr = sorted([r for r in g if r["cameras"] == 4], key=lambda r: r["frames"])
    x = np.array([r["frames"] for r in fr], dtype=float)
    fit = {}
    for key in ("total_s", "build", "solve", "marginals"):
        y = np.array([r["best"][key] for r in fr])
        sel = x >= 30
        if sel.sum() >= 2:
            fit[key] = float(np.polyfit(np.log(x[sel]), np.log(np.maximum(y[sel], 1e-6)), 1)[0])
    s.append(
        "Log-log slope of time against frames (30 to the largest, 4 cameras): "
        + ", ".join(f"{k} {_f(v, 2)}" for k, v in fit.items())
        + " (1 = linear)."
    )

    figures.scaling(x, fr, g, img_dir / "bench_scaling.png")
    return "\n".join(s), fit


# ----------------------------------------------------------------------------- document


def write_doc(out: Path, doc_path: Path, img_dir: Path) -> None:
    docs, arrays = load_seeds(out)
    if not docs:
        raise SystemExit(f"no seeds/seed_*.json in {out}: run scripts/bench/run_all.sh first")
    info = (
        json.loads((out / "run_info.json").read_text()) if (out / "run_info.json").exists() else {}
    )
    machine = (
        json.loads((out / "machine.json").read_text())
        if (out / "machine.json").exists()
        else machine_info()
    )
    models, outliers, noise_info = pooled_noise(arrays)
    crlb = bounds(arrays, models, outliers)
    acc_md, acc = accuracy_section(docs, crlb, img_dir)
    crlb_md, eff = crlb_section(docs, crlb, noise_info, models)
    nees_md, nees_res = nees_section(docs, crlb, img_dir)
    ocv_md, ocv = opencv_section(docs)
    rob_md = robustness_section(docs, img_dir)
    speed = json.loads((out / "speed.json").read_text()) if (out / "speed.json").exists() else None
    speed_md, slope = speed_section(speed, img_dir) if speed else ("(speed.json missing)", {})
    e2e_md = end_to_end_section(speed) if speed else ""
    stereo_path = out / "stereo_depth.json"
    stereo_md = stereo_section(json.loads(stereo_path.read_text())) if stereo_path.exists() else ""
    seeds = sorted(d["seed"] for d in docs)
    frames = docs[0]["config"]["frames"]
    n_cams = len({r["camera"] for r in docs[0]["rows"]})

    old_med = acc["old"]["median_trans_mm"]
    g_med = acc["graph"]["median_trans_mm"]
    ratio_old = g_med / old_med
    rms_ratio = eff["all"]["rms_ratio"]
    nees_mean = nees_res["nees_mean"]
    med_ratio = eff["all"]["median_ratio"]
    med_eff = eff["all"]["median_ratio_efficient"]

    def ok(b: bool) -> str:
        return "**met**" if b else "**not met**"

    targets = _table(
        ["target", "measured", ""],
        [
            [
                "graph translation error <= 0.5 x the old method's (median camera, default rig)",
                f"{_f(g_med)} mm vs {_f(old_med)} mm: {_f(ratio_old, 2)} x",
                ok(ratio_old <= 0.5),
            ],
            [
                "graph translation error <= 1.5 x the Cramer-Rao bound, median camera",
                f"median of error / sqrt(CRLB) per camera = {_f(med_ratio)} (an efficient "
                f"estimator: {_f(med_eff, 2)}, so {_f(med_ratio / med_eff, 2)} x that)",
                ok(med_ratio <= 1.5),
            ],
            [
                "the same over all cameras (RMS; a stricter reading of the target)",
                f"RMS error / sqrt(mean CRLB) = {_f(rms_ratio)} (MSE / CRLB = "
                f"{_f(eff['all']['efficiency'])})",
                ok(rms_ratio <= 1.5),
            ],
            [
                "NEES mean within [0.7, 1.5] x 6 = [4.2, 9]",
                f"{_f(nees_mean)}",
                ok(4.2 <= nees_mean <= 9.0),
            ],
        ],
    )

    dist = float(
        np.median(
            [
                np.linalg.norm(arrays[seed][f"design/{cam}/world_from_cam"][:3, 3])
                for seed, cam in crlb
            ]
        )
    )  # the box centre is the world origin
    fx = float(np.median([arrays[k[0]][f"design/{k[1]}/K"][0, 0] for k in crlb]))
    k_tot = np.hypot(noise_info["depth_k_static"], noise_info["depth_k_temporal"])
    px = models["core"].corner_systematic_px
    med = {v: acc[v]["median_trans_mm"] for v in acc}
    old_note = (
        f"The old method ends further from the truth than its own PnP start (median "
        f"{_f(med.get('old_pnp_only'))} mm after PnP, {_f(med.get('old'))} mm after the depth "
        "refinement): the refinement drops the corners and fits the pose to depth alone, whose "
        f"noise is sigma = k Z^2 = {_f(k_tot * dist**2 * 1e3, 2)} mm per sample at the median "
        f"camera distance {_f(dist, 2)} m, repeated in every frame, while a corner's systematic "
        f"error of {_f(px, 2)} px is {_f(px * dist / fx * 1e3, 2)} mm across the ray there. "
        f"Along the ladder: robust loss {_f(med.get('robust'))} mm, + confidence weighting "
        f"{_f(med.get('robust_conf'))} mm, + best frame {_f(med.get('robust_conf_best'))} mm "
        f"(median); the joint graph {_f(med.get('graph'))} mm, without its depth factors "
        f"{_f(med.get('graph_no_depth'))} mm. On OpenCV's SUBPIX corners the old method gives "
        f"{_f(med.get('old_opencv_subpix'))} mm."
    )
    a = eff["all"]
    en = noise_info["edge"]
    analysis = (
        "**Reading the targets.** (1) The bound is the CRLB under the error law the simulator's "
        "detector really has: corner errors made by fitted edge lines, each line's offset and "
        "angle heavy-tailed (Student-t nu = "
        f"{_f(en['offset']['t_nu'], 2)} and {_f(en['angle']['t_nu'], 2)}, section 3). Against "
        f"it the median camera's error is {_f(med_ratio, 2)} x its own sqrt(CRLB) (an efficient "
        f"estimator: {_f(med_eff, 2)}); over all cameras RMS / sqrt(mean CRLB) = "
        f"{_f(rms_ratio, 2)}. The tail: {_f(100 * a['tail_share'], 2)} % of the cameras are above "
        f"3 x their own sqrt(CRLB) and carry {_f(100 * a['tail_mse_share'], 2)} % of the total "
        "squared error; the graph's Cauchy loss (noise.huber_k = 2 sigmas) down-weights corners "
        "far outside the core but cannot tell one 3-5 sigmas off from a good one in a camera that "
        "sees only 12 corners. Were the corners independent, the bound would be the 'iid t' one: "
        f"the graph's MSE is {_f(a['efficiency_iid_t'], 2)} x that, below 1, because that is not "
        "a bound for the correlated errors the detector makes. (2) NEES: mean "
        f"{_f(nees_mean, 3)}, median {_f(nees_res['nees_median'], 3)} (chi-square(6): 6 and "
        f"5.35), {_f(100 * nees_res['nees_share_p95'], 2)} % beyond chi-square(6)'s 95th "
        f"percentile and {_f(100 * nees_res['nees_share_p997'], 2)} % beyond its 99.7th (5 % and "
        f"0.3 % expected); every per-axis 3-sigma coverage >= "
        f"{_f(100 * nees_res['coverage_min'], 3)} % (99.7 % expected). The covariances are "
        "Gaussian summaries of a heavy-tailed error: their level is set by the core of the "
        "residuals (leverage-corrected, docs/method.md), which makes the typical camera's NEES "
        "a little below chi-square(6) and keeps the tail's coverage."
    )
    note = info.get("note", "")
    dirty = (
        "with uncommitted changes to " + ", ".join(machine.get("git_modified", []) or ["?"])
        if machine.get("git_dirty")
        else "clean"
    )
    cmd = info.get("command", "scripts/bench/run_all.sh")
    stages = info.get("stages_s", {})
    m = machine
    fields = {
        "cmd": cmd,
        "cpu": m.get("cpu"),
        "cores": m.get("cores"),
        "memory_gb": m.get("memory_gb"),
        "os": m.get("os"),
        "python": m.get("python"),
        "numpy": m.get("numpy"),
        "scipy": m.get("scipy"),
        "opencv": m.get("opencv"),
        "gtsam": m.get("gtsam"),
        "git_commit": m.get("git_commit"),
        "dirty": dirty,
        "note": note,
        "loadavg": ", ".join(_f(v, 2) for v in m.get("loadavg", [])),
        "wall_s": _f(info.get("wall_s")),
        "stages": ", ".join(f"{k} {_f(v)} s" for k, v in stages.items()),
        "n_cams": n_cams,
        "frames": frames,
        "first_seed": seeds[0],
        "last_seed": seeds[-1],
        "n_seeds": len(seeds),
        "n_cameras_total": len(seeds) * n_cams,
        "targets": targets,
        "analysis": analysis,
        "acc_md": acc_md,
        "old_note": old_note,
        "ocv_md": ocv_md,
        "crlb_md": crlb_md,
        "nees_md": nees_md,
        "rob_md": rob_md,
        "speed_md": speed_md,
        "e2e_md": e2e_md,
        "stereo_md": stereo_md,
    }
    head = TEMPLATE.read_text().format(**fields)
    _atomic_write(doc_path, head)
    summary = {
        "accuracy": acc,
        "efficiency": eff,
        "nees": nees_res,
        "opencv": ocv,
        "noise": noise_info,
        "slope": slope,
    }
    _atomic_write(out / "summary.json", json.dumps(summary, indent=1, default=str))
    print(
        json.dumps(
            {
                "graph_vs_old": ratio_old,
                "rms_over_crlb": rms_ratio,
                "nees_mean": nees_mean,
                "opencv_ratio": ocv["ratio_median"],
            }
        )
    )


def main() -> int:
    if len(sys.argv) >= 2 and sys.argv[1] == "machine":
        _atomic_write(Path(sys.argv[2]), json.dumps(machine_info(), indent=1))
        return 0
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--out", type=Path, default=Path("outputs/bench"))
    ap.add_argument("--doc", type=Path, default=ROOT / "docs" / "benchmarks.md")
    ap.add_argument("--img", type=Path, default=None, help="default: <doc folder>/img")
    args = ap.parse_args()
    write_doc(args.out, args.doc, args.img or args.doc.parent / "img")
    return 0


if __name__ == "__main__":
    sys.exit(main())
