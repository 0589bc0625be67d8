"""Analysis of a recorded benchmark run (docs/benchmarks.md; scripts/bench/report.py draws the
figures and writes the page): the seeds' rows and arrays, the measurement model pooled from the
detector's errors against the truth, and every camera's Cramer-Rao bound under it."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

OUTLIER_GATE = 5.0  # corner groups beyond this many robust sigmas: outliers of the core model
CHI2_6 = {"mean": 6.0, "median": 5.348, "p95": 12.592, "p997": 20.062}


def percentile(a, q) -> float:
    """The q-th percentile of the finite values of `a` (NaN if there are none)."""
    a = np.asarray([v for v in a if v is not None and np.isfinite(v)], dtype=float)
    return float(np.percentile(a, q)) if len(a) else float("nan")


def load_seeds(out: Path) -> tuple[list[dict], dict[int, dict]]:
    """The seeds' JSON documents (sorted by file name) and their arrays (.npz), by seed."""
    docs, arrays = [], {}
    for p in sorted((out / "seeds").glob("seed_*.json")):
        d = json.loads(p.read_text())
        docs.append(d)
        with np.load(p.with_suffix(".npz")) as z:
            arrays[d["seed"]] = {k: z[k] for k in z.files}
    return docs, arrays


def pooled_noise(arrays: dict[int, dict]):
    """The measurement model from the detector's errors against the truth, all seeds pooled."""
    from dataclasses import replace

    from extcal_graph.baselines.crlb import (
        GroupErrorStats,
        MeasurementModel,
        student_t_location_information,
    )
    from extcal_graph.geometry import invert_pose, project_points
    from extcal_graph.graph.measurements import foreshortening_direction
    from extcal_graph.markers import box_marker_map

    def stats(kind: str) -> GroupErrorStats:
        parts = []
        for a in arrays.values():
            cams = sorted({k.split("/")[1] for k in a if k.startswith(f"{kind}_stats/")})
            for c in cams:
                p = f"{kind}_stats/{c}/"
                parts.append(
                    GroupErrorStats(
                        a[p + "mean"], a[p + "count"], a[p + "within_ss"], a[p + "keys"]
                    )
                )
        return GroupErrorStats.concat(parts)

    cs, ds, es = stats("corner"), stats("depth"), stats("edge")
    sb, se, bias, inl = cs.sigmas(gate=OUTLIER_GATE)
    sb_all, se_all, _, _ = cs.sigmas()
    kb, ke, kbias, _ = ds.sigmas()
    robust = 1.4826 * np.median(np.abs(cs.mean - np.median(cs.mean, axis=0)), axis=0)
    threshold = OUTLIER_GATE * robust  # the gate GroupErrorStats.sigmas applied
    outliers: dict[tuple[int, str], set] = {}
    cbi = box_marker_map().corners_by_id()
    # (viewing angle of the tag in deg, outlier?, |mean error| x, y, along / across the
    # foreshortening direction, measurements.foreshortening_direction)
    rows_angle = []
    for seed, a in arrays.items():
        for c in sorted({k.split("/")[1] for k in a if k.startswith("corner_stats/")}):
            keys, mean = a[f"corner_stats/{c}/keys"], a[f"corner_stats/{c}/mean"]
            bad = np.any(np.abs(mean) > threshold, axis=1)
            outliers[(seed, c)] = {(int(t), int(k)) for (t, k) in keys[bad]}
            T, K = a[f"design/{c}/world_from_cam"], a[f"design/{c}/K"]
            eye = T[:3, 3]
            for (t, k), b, m in zip(keys, bad, mean, strict=True):
                q = cbi[int(t)]
                n = -np.cross(q[1] - q[0], q[3] - q[0])
                v = eye - q.mean(axis=0)
                cosang = n @ v / (np.linalg.norm(n) * np.linalg.norm(v))
                ang = np.degrees(np.arccos(np.clip(cosang, -1, 1)))
                d = foreshortening_direction(K, invert_pose(T), q[int(k)], n / np.linalg.norm(n))
                along, across = m @ d, m[1] * d[0] - m[0] * d[1]
                rows_angle.append((ang, float(b), abs(m[0]), abs(m[1]), abs(along), abs(across)))
    ra = np.array(rows_angle)
    by_angle = []
    for lo, hi in ((0, 45), (45, 60), (60, 70), (70, 80), (80, 90)):
        sel = (ra[:, 0] >= lo) & (ra[:, 0] < hi)
        core_sel = sel & (ra[:, 1] == 0)
        if not sel.any():
            continue

        def core_rms(cols, core_sel=core_sel):
            return float(np.sqrt(np.mean(ra[core_sel][:, cols] ** 2))) if core_sel.any() else np.nan

        inv_cos = float(np.mean(1.0 / np.cos(np.radians(ra[sel, 0]))))
        by_angle.append([f"{lo}-{hi}", int(sel.sum()), float(ra[sel, 1].mean()),
                         core_rms([2, 3]), inv_cos, core_rms([4]), core_rms([5])])  # fmt: skip
    # adjacent corners of one tag (they share an edge line in the edge fit): correlation of
    # their systematic errors, per axis
    corr = []
    for a in arrays.values():
        cams = sorted({k.split("/")[1] for k in a if k.startswith("corner_stats/")})
        for c in cams:
            keys, mean = a[f"corner_stats/{c}/keys"], a[f"corner_stats/{c}/mean"]
            lut = {(int(t), int(k)): m for (t, k), m in zip(keys, mean, strict=True)}
            for (t, k), m in lut.items():
                n = lut.get((t, (k + 1) % 4))
                if (
                    n is not None
                    and np.all(np.abs(m) <= threshold)
                    and np.all(np.abs(n) <= threshold)
                ):
                    corr.append(np.concatenate([m, n]))
    corr = np.array(corr)
    # the same pairs along their shared edge's normal (true normal), per edge of the tag
    along = {e: [] for e in range(4)}
    for a in arrays.values():
        for c in sorted({k.split("/")[1] for k in a if k.startswith("corner_stats/")}):
            keys, mean = a[f"corner_stats/{c}/keys"], a[f"corner_stats/{c}/mean"]
            T, K = a[f"design/{c}/world_from_cam"], a[f"design/{c}/K"]
            lut = {(int(t), int(k)): m for (t, k), m in zip(keys, mean, strict=True)}
            for t in sorted({int(t) for t, _ in keys}):
                uv = project_points(K, invert_pose(T), cbi[t])
                for e in range(4):
                    ma, mb = lut.get((t, e)), lut.get((t, (e + 1) % 4))
                    if ma is None or mb is None:
                        continue
                    if np.any(np.abs(ma) > threshold) or np.any(np.abs(mb) > threshold):
                        continue
                    d = uv[(e + 1) % 4] - uv[e]
                    n = np.array([-d[1], d[0]]) / np.linalg.norm(d)
                    along[e].append((n @ ma, n @ mb))
    rho_normal = [
        float(np.corrcoef(np.array(v).T)[0, 1]) if len(v) > 3 else float("nan")
        for v in along.values()
    ]
    rho = (
        [float(np.corrcoef(corr[:, i], corr[:, 2 + i])[0, 1]) for i in range(2)]
        if len(corr) > 3
        else [float("nan")] * 2
    )
    model = MeasurementModel(
        corner_systematic_px=float(np.sqrt(np.mean(sb**2))),
        corner_temporal_px=float(np.sqrt(np.mean(se**2))),
        depth_static_k_per_m=float(kb[0]),
        depth_temporal_k_per_m=float(ke[0]),
    )
    model_all = MeasurementModel(
        corner_systematic_px=float(np.sqrt(np.mean(sb_all**2))),
        corner_temporal_px=float(np.sqrt(np.mean(se_all**2))),
        depth_static_k_per_m=float(kb[0]),
        depth_temporal_k_per_m=float(ke[0]),
    )
    nu, t_scale, t_info = student_t_location_information(cs.mean)
    model_t = replace(model_all, corner_group_information=t_info)
    # the edge-line law (graph/edges.py): offsets and angles, in units of (L / 100 px)^-1/2
    edge = {}
    for kind, label in ((0, "offset"), (1, "angle")):
        sel = es.keys[:, 2] == kind
        part = GroupErrorStats(es.mean[sel], es.count[sel], es.within_ss[sel], es.keys[sel])
        e_sb, e_se, e_bias, e_inl = part.sigmas(gate=OUTLIER_GATE)
        e_nu, e_scale, e_info = student_t_location_information(part.mean)
        edge[label] = {
            "groups": int(sel.sum()),
            "sigma_b": float(e_sb[0]),
            "sigma_e": float(e_se[0]),
            "bias": float(e_bias[0]),
            "outlier_groups": int((~e_inl).sum()),
            "t_nu": e_nu,
            "t_scale": e_scale,
            "t_information": e_info,
        }
    # independence of the 8 line parameters of a tag (the model's assumption), core groups
    vecs = []
    for a in arrays.values():
        for c in sorted({k.split("/")[1] for k in a if k.startswith("edge_stats/")}):
            keys, mean = a[f"edge_stats/{c}/keys"], a[f"edge_stats/{c}/mean"]
            by = {tuple(int(v) for v in k): float(m[0]) for k, m in zip(keys, mean, strict=True)}
            for t in sorted({int(k[0]) for k in keys}):
                v = [by.get((t, e, kd)) for kd in (0, 1) for e in range(4)]
                if all(x is not None for x in v):
                    vecs.append(v)
    vecs = np.array(vecs)
    if len(vecs) > 8:
        core_v = np.all(np.abs(vecs) < OUTLIER_GATE * 1.4826 * np.median(np.abs(vecs), 0), 1)
        cm = np.corrcoef(vecs[core_v].T)
        edge["max_abs_corr"] = float(np.max(np.abs(cm - np.eye(8))))
        edge["tags"] = int(core_v.sum())
    model_edges = replace(
        model_all,
        edge_offset_information=edge["offset"]["t_information"],
        edge_angle_information=edge["angle"]["t_information"],
    )
    big = np.linalg.norm(cs.mean, axis=1)
    info = {
        "t_nu": nu,
        "t_scale_px": t_scale,
        "t_information_px2": t_info,
        "t_equivalent_sigma_px": float(1.0 / np.sqrt(t_info)),
        "corner_group_counts": np.unique(cs.count).tolist(),
        "corner_groups": int(len(cs.count)),
        "corner_measurements": int(cs.count.sum()),
        "corner_outlier_groups": int((~inl).sum()),
        "corner_outliers_by_view_angle": by_angle,
        "corner_outlier_threshold_px": threshold.tolist(),
        "corner_sigma_b_px": sb.tolist(),
        "corner_sigma_e_px": se.tolist(),
        "corner_sigma_b_all_px": sb_all.tolist(),
        "corner_sigma_e_all_px": se_all.tolist(),
        "corner_bias_px": bias.tolist(),
        "corner_adjacent_corr": rho,
        "corner_adjacent_corr_along_edge_normal": rho_normal,
        "corner_err_p50_p99_max_px": [
            float(np.median(big)),
            float(np.percentile(big, 99)),
            float(big.max()),
        ],
        "depth_groups": int(len(ds.count)),
        "depth_measurements": int(ds.count.sum()),
        "depth_k_static": float(kb[0]),
        "depth_k_temporal": float(ke[0]),
        "depth_bias_k": float(kbias[0]),
    }
    info["edge"] = edge
    models = {"edges_t": model_edges, "t": model_t, "core": model, "gauss": model_all}
    return models, outliers, info


def bounds(arrays: dict[int, dict], models: dict, outliers) -> dict[tuple[int, str], dict]:
    """Every camera's CRLB under three corner laws (see crlb_section): "t" (the measured
    heavy-tailed law, every corner: the bound used), "gauss" (a Gaussian of the measured
    variance, every corner) and "core" (the core Gaussian, outlier corners left out), plus two
    sensitivities of the "t" bound (depth scale known, corners only)."""
    from dataclasses import replace

    from extcal_graph.baselines.crlb import CameraDesign, cramer_rao_bound

    out = {}
    for seed, a in arrays.items():
        cams = sorted({k.split("/")[1] for k in a if k.startswith("design/")})
        for c in cams:
            full = CameraDesign.from_arrays(
                c, {k.split("/")[2]: v for k, v in a.items() if k.startswith(f"design/{c}/")}
            )
            core = full.without_corners(outliers.get((seed, c), set()))
            b = cramer_rao_bound(full, models["edges_t"])
            out[(seed, c)] = {
                "bound": b,
                "trans_mse_mm2": b.trans_mse_mm2,
                "rot_mse_deg2": b.rot_mse_deg2,
                "trans_mse_iid_t_mm2": cramer_rao_bound(full, models["t"]).trans_mse_mm2,
                "trans_mse_gauss_mm2": cramer_rao_bound(full, models["gauss"]).trans_mse_mm2,
                "trans_mse_core_mm2": cramer_rao_bound(core, models["core"]).trans_mse_mm2,
                "trans_mse_scale_known_mm2": cramer_rao_bound(
                    full, replace(models["edges_t"], depth_scale_prior_sigma=None)
                ).trans_mse_mm2,
                "trans_mse_corners_only_mm2": cramer_rao_bound(
                    full, replace(models["edges_t"], use_depth=False)
                ).trans_mse_mm2,
                "n_corner_groups": len(full.corner_counts),
                "n_outlier_corners": len(full.corner_counts) - len(core.corner_counts),
                "n_depth_groups": len(full.depth_counts),
            }
    return out
