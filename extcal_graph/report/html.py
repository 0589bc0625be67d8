"""The calibration report: one self-contained HTML page per run (figures embedded as base64 PNG,
no script, no network), written beside the JSON, with the PNGs also saved in `figures/`.

Every number on the page is read from the result JSON document, so the two cannot disagree.
Each per-camera number carries `data-camera`, `data-field` (its path inside
`doc["cameras"][camera]`, e.g. "counts.tags", "sigma_rot_deg.max", "sigma_trans_mm.0") and
`data-value` (the JSON value itself); docs/report.md describes the page.
"""

from __future__ import annotations

import base64
import dataclasses
import html
import json
import logging
import re
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from extcal_graph.atomic import atomic_path
from extcal_graph.ground_frame import up_vector
from extcal_graph.markers import MarkerMap
from extcal_graph.report import plots
from extcal_graph.report.cloud import marker_map_in_world

log = logging.getLogger(__name__)

FIGURES_DIR = "figures"
REPORT_NAME = "report.html"

# (label, field, display scale, format, gate threshold key, "max" | "min")
SUMMARY_COLUMNS = (
    ("tags", "counts.tags", 1.0, "d", None, None),
    ("corners", "counts.corners_distinct", 1.0, "d", None, None),
    ("reproj RMSE [px]", "reprojection_rmse_px", 1.0, ".3f", None, None),
    ("depth RMSE [mm]", "depth_rmse_m", 1e3, ".2f", None, None),
    ("sigma rot [deg]", "sigma_rot_deg.max", 1.0, ".4f", None, None),
    ("sigma t [mm]", "sigma_trans_mm.max", 1.0, ".2f", None, None),
)
# (label, JSON field, value scale, format, GateConfig key, max | min, threshold scale): a cell
# shows value x value scale against threshold x threshold scale (the sigma rows: the largest
# sigma against the requirement / 3, i.e. 3 sigma within the requirement)
GATE_ROWS = (
    ("largest rotation sigma [deg] (3 sigma within the requirement)", "sigma_rot_deg.max", 1.0,
     ".4f", "required_rot_deg", "max", 1 / 3),
    ("largest translation sigma [mm] (3 sigma within the requirement)", "sigma_trans_mm.max",
     1.0, ".2f", "required_trans_mm", "max", 1 / 3),
    ("reprojection RMSE / expected", "residual_ratio", 1.0, ".2f", "max_residual_ratio", "max",
     1.0),
    ("reprojection RMSE [px]", "reprojection_rmse_px", 1.0, ".3f", "max_reprojection_rmse_px",
     "max", 1.0),
    ("depth RMSE [mm]", "depth_rmse_m", 1e3, ".2f", "max_depth_rmse_m", "max", 1e3),
    ("map tags seen", "counts.tags", 1.0, "d", "min_tags", "min", 1.0),
    ("distinct corners seen", "counts.corners_distinct", 1.0, "d", "min_corners", "min", 1.0),
)  # fmt: skip


def field_value(camera_doc: Mapping[str, Any], field: str) -> Any:
    """The value at a data-field path inside one camera's JSON ("a.b", "a.0", "a.max")."""
    v: Any = camera_doc
    for part in field.split("."):
        if v is None:
            return None
        if part == "max":
            vals = [x for x in v if x is not None]
            v = max(vals) if vals else None
        elif part.isdigit():
            v = v[int(part)]
        else:
            v = v.get(part)
    return v


def _fmt(value: Any, scale: float, fmt: str) -> str:
    if value is None or isinstance(value, bool):
        return "-" if value is None else str(value)
    if fmt == "d":
        return str(int(value))
    return format(float(value) * scale, fmt)


def _num_cell(
    camera: str, camera_doc: Mapping, field: str, scale: float, fmt: str, extra_class: str = ""
) -> str:
    value = field_value(camera_doc, field)
    attrs = (
        f'data-camera="{html.escape(camera)}" data-field="{html.escape(field)}" '
        f'data-value="{html.escape(json.dumps(value))}"'
    )
    cls = f' class="num {extra_class}"' if extra_class else ' class="num"'
    return f"<td{cls} {attrs}>{_fmt(value, scale, fmt)}</td>"


def _within(value: Any, limit: float, kind: str) -> bool | None:
    if value is None:
        return None
    return value <= limit if kind == "max" else value >= limit


def _atomic_write_bytes(data: bytes, path: Path) -> None:
    with atomic_path(path, mode=0o644) as tmp:  # a report is meant to be shared
        tmp.write_bytes(data)


def _slug(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name) or "camera"


def _gate_dict(gate_cfg: Any) -> dict[str, float]:
    if dataclasses.is_dataclass(gate_cfg):
        return dataclasses.asdict(gate_cfg)
    return dict(gate_cfg)


def default_floor(
    doc: Mapping, world_map: MarkerMap | None
) -> tuple[np.ndarray, float, str] | None:
    """(normal, offset, where from) of the floor plane n . x = offset in the result's world:
    height 0 along world.up for a ground-aligned world, else the plane of the map's face named
    "bottom" (assumed to stand on the floor), else None."""
    world = doc.get("world") or {}
    if world.get("frame") == "ground" and world.get("up"):
        return up_vector(world["up"]), 0.0, f"ground-aligned world, up {world['up']}"
    bottom = None if world_map is None else world_map.face_named("bottom")
    if bottom is not None:
        up = -bottom.normal
        return up, float(up @ bottom.centre_m), "assumed: the plane of the object's bottom face"
    return None


class _Figures:
    """Collects PNGs: saved under figures/ and embedded in the page."""

    def __init__(self, out_dir: Path) -> None:
        self.dir = out_dir / FIGURES_DIR
        self.files: dict[str, Path] = {}

    def remove_others(self) -> None:
        """A run owns its figures: PNGs an earlier run left in figures/ are removed."""
        mine = {p.name for p in self.files.values()}
        for old in self.dir.glob("*.png") if self.dir.is_dir() else ():
            if old.name not in mine:
                old.unlink(missing_ok=True)

    def add(self, name: str, png: bytes, alt: str, element_id: str = "") -> str:
        path = self.dir / f"{name}.png"
        _atomic_write_bytes(png, path)
        self.files[name] = path
        b64 = base64.b64encode(png).decode("ascii")
        eid = f' id="{element_id}"' if element_id else ""
        return (
            f'<figure{eid}><img src="data:image/png;base64,{b64}" alt="{html.escape(alt)}" '
            f'data-file="{FIGURES_DIR}/{name}.png"><figcaption>{html.escape(alt)} '
            f'(<a href="{FIGURES_DIR}/{name}.png">{FIGURES_DIR}/{name}.png</a>)'
            "</figcaption></figure>"
        )


CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Roboto,sans-serif;margin:1.5em auto;
max-width:1250px;color:#222;padding:0 1em}
h1{margin-bottom:.2em} h2{border-bottom:1px solid #ccc;padding-bottom:.2em;margin-top:1.6em}
table{border-collapse:collapse;margin:.6em 0} td,th{border:1px solid #ccc;padding:.25em .6em}
th{background:#f2f2f2;text-align:left} td.num{text-align:right;font-variant-numeric:tabular-nums}
.pass{color:#11772b;font-weight:bold} .fail{color:#b00020;font-weight:bold}
td.bad{background:#fde7ea} td.good{background:#eaf6ec}
.badge{display:inline-block;padding:.2em .7em;border-radius:.3em;color:#fff;font-weight:bold}
.badge.pass{background:#11772b;color:#fff} .badge.fail{background:#b00020;color:#fff}
figure{margin:.8em 0} figure img{max-width:100%;border:1px solid #ddd}
figcaption{font-size:.85em;color:#555} .swatch{display:inline-block;width:.9em;height:.9em;
margin-right:.35em;vertical-align:-.1em;border-radius:.15em}
.meta{color:#555;font-size:.9em} code{background:#f5f5f5;padding:0 .2em}
ul.reasons{margin:.2em 0 .6em 1.2em}
"""


def write_report(
    doc: dict,
    run: Any,
    marker_map: MarkerMap,
    out_dir: str | Path,
    gate_cfg: Any,
    *,
    floor: tuple[np.ndarray, float] | None = None,
    confidence_threshold: float = 50.0,
) -> Path:
    """Write out_dir/report.html (self-contained) and out_dir/figures/*.png; returns the page.

    doc: the result JSON document (numbers, poses and the world frame are read from it);
    run: the RunResult (its observations give images, detections and depth); marker_map: in
    its own (object) frame, moved into the world with `marker_map_in_world`; gate_cfg: the
    GateConfig (or a dict of its fields) whose thresholds are shown; floor: (normal, offset)
    of the plane n . x = offset, default `default_floor`; confidence_threshold: for the
    depth-residual maps (ZED convention, pixels above it are not shown)."""
    t0 = time.perf_counter()
    out_dir = Path(out_dir)
    gates = _gate_dict(gate_cfg)
    cams: dict[str, dict] = doc["cameras"]
    obs_by_name = {o.name: o for o in run.observations}
    order = [o.name for o in run.observations]
    colours = {n: plots.colour_hex(order.index(n) if n in order else i) for i, n in enumerate(cams)}
    poses = {
        n: (None if c.get("world_from_cam") is None else np.asarray(c["world_from_cam"]))
        for n, c in cams.items()
    }
    figs = _Figures(out_dir)
    world_map = marker_map_in_world(doc.get("world"), marker_map)  # None: the object moves

    floor_src = "given"
    if floor is None:
        found = default_floor(doc, world_map)
        floor, floor_src = (found[:2], found[2]) if found else (None, "none")
    rig_cams = [
        plots.RigCamera(
            n, poses[n], obs_by_name[n].intrinsics, colours[n], bool(c["gates"]["passed"])
        )
        for n, c in cams.items()
        if poses[n] is not None and n in obs_by_name
    ]
    unsolved = [n for n in cams if poses[n] is None]
    rig_html = figs.add(
        "rig",
        plots.rig_png(rig_cams, world_map, floor),
        "The rig: camera frusta (dashed: failed its gates), the object's tags and "
        f"extent, the floor ({floor_src}), world axes x red, y green, z blue"
        + (f"; not drawn (no pose): {', '.join(unsolved)}" if unsolved else ""),
        element_id="rig-plot",
    )

    residuals = {}
    for n, c in cams.items():
        if poses[n] is not None and n in obs_by_name and world_map is not None:
            residuals[n] = plots.camera_residuals(
                obs_by_name[n], poses[n], c.get("depth_scale"), world_map
            )
    hist_html = figs.add(
        "residuals",
        plots.histograms_png(residuals, colours),
        "Residuals at the solved poses over every detected corner / depth sample "
        "of a map tag in every frame (including those the solver rejected)",
        element_id="residual-histograms",
    )
    sigma_html = figs.add(
        "sigma",
        plots.sigma_png(
            {n: c for n, c in cams.items() if c.get("sigma_rot_deg")},
            colours,
            gates["required_rot_deg"] / 3.0,
            gates["required_trans_mm"] / 3.0,
        ),
        "Per-camera 1-sigma (marginal covariance) per world axis; red dashed line: the "
        "requirement / 3 (3 sigma within gates.required_rot_deg / gates.required_trans_mm)",
        element_id="sigma-plot",
    )

    parts = [
        _header(doc),
        _checks_section(doc.get("checks") or []),
        _summary_table(cams, colours),
        "<h2>Rig</h2>",
        rig_html,
        _gate_table(cams, gates),
        "<h2>Uncertainty</h2>",
        sigma_html,
        _sigma_table(cams),
        "<h2>Residuals</h2>",
        hist_html,
    ]
    if doc.get("cloud"):
        parts.append(_cloud_section(doc["cloud"]))
    parts.append("<h2>Cameras</h2>")
    for n, c in cams.items():
        parts.append(
            _camera_section(
                n,
                c,
                obs_by_name.get(n),
                poses[n],
                residuals.get(n),
                colours[n],
                world_map,
                figs,
                confidence_threshold,
            )
        )
    parts.append(_footer(doc))
    title = "extcal-graph calibration report"
    page = (
        '<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
        '<meta name="viewport" content="width=device-width, initial-scale=1">'
        f'<title>{title}</title><link rel="icon" href="data:,"><style>{CSS}</style>'
        "</head><body>\n" + "\n".join(parts) + "\n</body></html>\n"
    )
    path = out_dir / REPORT_NAME
    _atomic_write_bytes(page.encode("utf-8", "backslashreplace"), path)
    figs.remove_others()
    log.info("report: %s (%d figures, %.1f s)", path, len(figs.files), time.perf_counter() - t0)
    return path


def _header(doc: Mapping) -> str:
    ok = bool(doc.get("all_passed"))
    n_fail = sum(1 for c in doc["cameras"].values() if not c["gates"]["passed"])
    badge = (
        '<span class="badge pass" id="status">ALL CAMERAS PASSED</span>'
        if ok
        else f'<span class="badge fail" id="status">{n_fail} CAMERA(S) FAILED</span>'
    )
    inputs = doc.get("inputs") or {}
    rows = "".join(
        f"<tr><th>{html.escape(str(k))}</th><td>{html.escape(json.dumps(v))}</td></tr>"
        for k, v in inputs.items()
    )
    world = doc.get("world") or {}
    return (
        f"<h1>Calibration report</h1><p>{badge}</p>"
        f'<p class="meta">extcal-graph {html.escape(str(doc.get("extcal_graph_version")))}, '
        f"{html.escape(str(doc.get('schema')))} v{doc.get('schema_version')}. World frame: "
        f"{html.escape(str(world.get('frame')))} - {html.escape(str(world.get('description')))}"
        f"</p><h2>Inputs</h2><table>{rows}</table>"
    )


def _summary_table(cams: Mapping[str, dict], colours: Mapping[str, str]) -> str:
    head = "".join(f"<th>{html.escape(c[0])}</th>" for c in SUMMARY_COLUMNS)
    rows = []
    for n, c in cams.items():
        cells = "".join(_num_cell(n, c, f, s, fmt) for _, f, s, fmt, _, _ in SUMMARY_COLUMNS)
        passed = bool(c["gates"]["passed"])
        gate = (
            f'<td class="{"pass" if passed else "fail"}" data-camera="{html.escape(n)}" '
            f'data-field="gates.passed" data-value="{json.dumps(passed)}">'
            f"{'PASS' if passed else 'FAIL'}</td>"
        )
        rows.append(
            f'<tr data-camera="{html.escape(n)}"><th><span class="swatch" '
            f'style="background:{colours[n]}"></span>{html.escape(n)}</th>'
            f"<td>{html.escape(str(c.get('serial') or '-'))}</td>{cells}{gate}</tr>"
        )
    return (
        '<h2>Summary</h2><table id="summary"><tr><th>camera</th><th>serial</th>'
        f"{head}<th>gate</th></tr>{''.join(rows)}</table>"
    )


def _gate_table(cams: Mapping[str, dict], gates: Mapping[str, float]) -> str:
    names = list(cams)
    head = "".join(f"<th>{html.escape(n)}</th>" for n in names)
    rows = []
    for label, field, scale, fmt, key, kind, limit_scale in GATE_ROWS:
        limit = gates.get(key)
        if limit is None:  # a gate that is off (e.g. the absolute RMSE limit)
            continue
        shown = _fmt(limit, limit_scale, fmt)
        cells = []
        for n in names:
            value = field_value(cams[n], field)
            ok = _within(None if value is None else value * scale, limit * limit_scale, kind)
            cls = "" if ok is None else ("good" if ok else "bad")
            cells.append(_num_cell(n, cams[n], field, scale, fmt, cls))
        sign = "&le;" if kind == "max" else "&ge;"
        rows.append(
            f'<tr><th>{html.escape(label)}</th><td class="num">{sign} {shown} '
            f"<code>{key}</code></td>{''.join(cells)}</tr>"
        )
    verdict = "".join(
        f'<td class="{"pass" if cams[n]["gates"]["passed"] else "fail"}">'
        f"{'PASS' if cams[n]['gates']['passed'] else 'FAIL'}</td>"
        for n in names
    )
    reasons = []
    for n in names:
        failed = cams[n]["gates"].get("failed") or []
        if failed:
            items = "".join(
                f'<li data-camera="{html.escape(n)}" data-field="gates.failed">'
                f"{html.escape(r)}</li>"
                for r in failed
            )
            reasons.append(
                f'<p><b>{html.escape(n)}</b> failed because:</p><ul class="reasons">{items}</ul>'
            )
    if not reasons:
        reasons.append("<p>Every camera passed every gate that could run.</p>")
    for n in names:
        g = cams[n]["gates"]
        lines = "".join(
            f'<li data-gate-camera="{html.escape(n)}">{html.escape(e)}</li>'
            for e in g.get("evidence") or []
        )
        reasons.append(
            f'<p><b>{html.escape(n)}</b> <span data-gate-camera="{html.escape(n)}">'
            f"{html.escape(g.get('verdict') or '')}</span></p>"
            f'<ul class="evidence">{lines}</ul>'
        )
    for n in names:
        not_run = cams[n]["gates"].get("not_run") or []
        if not_run:
            items = "".join(f'<li class="not-run">{html.escape(r)}</li>' for r in not_run)
            reasons.append(
                f"<p><b>{html.escape(n)}</b>: gates not run (neither passed nor failed):</p>"
                f'<ul class="reasons">{items}</ul>'
            )
    return (
        f'<h2>Gates</h2><table id="gates"><tr><th>gate</th><th>threshold</th>{head}</tr>'
        f"{''.join(rows)}<tr><th>verdict</th><td></td>{verdict}</tr></table>" + "".join(reasons)
    )


def _sigma_table(cams: Mapping[str, dict]) -> str:
    head = (
        "<tr><th>camera</th><th>rot x [deg]</th><th>rot y</th><th>rot z</th>"
        "<th>t x [mm]</th><th>t y</th><th>t z</th></tr>"
    )
    rows = []
    for n, c in cams.items():
        cells = "".join(_num_cell(n, c, f"sigma_rot_deg.{a}", 1.0, ".4f") for a in range(3))
        cells += "".join(_num_cell(n, c, f"sigma_trans_mm.{a}", 1.0, ".3f") for a in range(3))
        rows.append(f"<tr><th>{html.escape(n)}</th>{cells}</tr>")
    return f'<table id="sigmas">{head}{"".join(rows)}</table>'


def _pair_cell(key: str, p: Mapping, field: str) -> str:
    return (
        f'<td class="num" data-pair="{html.escape(key)}" data-field="{field}" '
        f'data-value="{json.dumps(p.get(field))}">{_fmt(p.get(field), 1.0, ".2f")}</td>'
    )


def _cloud_section(cloud: Mapping) -> str:
    cons = cloud.get("consistency") or {}
    rows = []
    for key, p in (cons.get("pairs") or {}).items():
        faces = ", ".join(
            f"{html.escape(f)} {v['median_nn_mm']:.2f}" for f, v in (p.get("faces") or {}).items()
        )
        rows.append(
            f'<tr data-pair="{html.escape(key)}"><th>{html.escape(" / ".join(p["cameras"]))}</th>'
            + _pair_cell(key, p, "median_nn_mm")
            + _pair_cell(key, p, "max_face_median_nn_mm")
            + _pair_cell(key, p, "p90_nn_mm")
            + f'<td class="num">{p["n_points"]}</td><td>{faces}</td></tr>'
        )
    ply = cloud.get("ply")
    link = f'<a href="{html.escape(ply)}">{html.escape(ply)}</a>' if ply else "not written"
    mm = lambda v: "-" if v is None else f"{v:.2f} mm"  # noqa: E731
    skipped = "".join(
        f"<li>{html.escape(n)}: {html.escape(r)}</li>"
        for n, r in (cloud.get("skipped") or {}).items()
    )
    reason = f"<p>{html.escape(cons['reason'])}</p>" if cons.get("reason") else ""
    return (
        "<h2>Fused point cloud</h2>"
        f"<p>{cloud.get('n_points', 0)} points, one colour per camera (the report's colours): "
        f"{link}. Cross-camera consistency on the object, worst pair: "
        f'<b id="cloud-worst">{mm(cons.get("max_median_nn_mm"))}</b>, worst single face: '
        f'<b id="cloud-worst-face">{mm(cons.get("max_face_median_nn_mm"))}</b>.</p>{reason}'
        f'<p class="meta">{html.escape(str(cons.get("method", "")))}. A shift along a face '
        "does not show on that face, only on the faces across it: the worst face is the sharper "
        "figure.</p>"
        '<table id="cloud-consistency"><tr><th>cameras</th><th>median NN [mm]</th>'
        "<th>worst face [mm]</th><th>90 % NN [mm]</th><th>points</th>"
        "<th>per face, median [mm]</th></tr>"
        f"{''.join(rows)}</table>" + (f"<p>Left out:</p><ul>{skipped}</ul>" if skipped else "")
    )


def _checks_section(checks: list) -> str:
    """The run checks (extcal_graph/checks.py): failures first, then warnings."""
    if not checks:
        return ""
    items = "".join(
        f'<li class="{"fail" if c.get("fails_gate") else "warn"}" data-kind='
        f'"{html.escape(str(c.get("kind")))}">{html.escape(str(c.get("message")))}</li>'
        for c in sorted(checks, key=lambda c: not c.get("fails_gate"))
    )
    return f'<h2>Checks</h2><ul id="checks">{items}</ul>'


def _depth_blocks_table(name: str, cam: Mapping) -> str:
    """The depth unit check and what the depth changed (docs/output-json.md, depth blocks)."""
    uc = (cam.get("depth_verify") or {}).get("unit_check")
    eff = cam.get("depth_effect")
    if uc is None and eff is None:
        return ""
    row = ""
    if uc is not None:
        row += (
            f"<th>depth units</th><td>{html.escape(str(uc.get('status')))}</td>"
            "<th>median depth [m]</th>"
            + _num_cell(name, cam, "depth_verify.unit_check.median_depth_m", 1.0, ".3f")
        )
    if eff is not None:
        row += (
            "<th>depth moved the pose [deg / mm / sigmas]</th>"
            + _num_cell(name, cam, "depth_effect.delta_rotation_deg", 1.0, ".4f")
            + _num_cell(name, cam, "depth_effect.delta_translation_mm", 1.0, ".3f")
            + _num_cell(name, cam, "depth_effect.change_sigmas", 1.0, ".2f")
            + f"<td>{'changed' if eff.get('changed_pose') else 'no effective change'}</td>"
        )
    why = " ".join(str(b.get("reason")) for b in (uc or {}, eff or {}) if b.get("reason"))
    note = f'<p class="meta">{html.escape(why)}</p>' if why else ""
    return f'<table class="depth-blocks"><tr>{row}</tr></table>{note}'


def _camera_section(
    name: str,
    cam: Mapping,
    obs: Any,
    world_from_cam: np.ndarray | None,
    residuals: plots.CameraResiduals | None,
    colour: str,
    world_map: MarkerMap | None,
    figs: _Figures,
    confidence_threshold: float,
) -> str:
    slug = _slug(name)
    out = [
        f'<section id="camera-{html.escape(slug)}" data-camera="{html.escape(name)}">'
        f'<h3><span class="swatch" style="background:{colour}"></span>{html.escape(name)}'
        f" ({'PASS' if cam['gates']['passed'] else 'FAIL'})</h3>"
    ]
    dv = cam.get("depth_verify") or {}
    before, after = dv.get("before") or {}, dv.get("after") or {}
    out.append(
        "<table><tr><th>depth scale</th>"
        + _num_cell(name, cam, "depth_scale", 1.0, ".5f")
        + "<th>depth outliers</th>"
        + _num_cell(name, cam, "depth_outlier_fraction", 100.0, ".2f")
        + "<td>%</td><th>depth check before / after [mm]</th>"
        + _num_cell(name, cam, "depth_verify.before.rmse_m", 1e3, ".2f")
        + _num_cell(name, cam, "depth_verify.after.rmse_m", 1e3, ".2f")
        + f"<td>n={before.get('n_valid', 0)}/{after.get('n_valid', 0)}</td></tr></table>"
    )
    out.append(_depth_blocks_table(name, cam))
    if world_from_cam is not None:
        mat = "\n".join("  ".join(f"{v: .6f}" for v in row) for row in world_from_cam)
        out.append(f"<p>world_from_cam:</p><pre>{html.escape(mat)}</pre>")
    if obs is None:
        out.append("<p>No observations for this camera.</p></section>")
        return "".join(out)
    over = plots.overlay_png(obs, world_from_cam if world_map else None, world_map)
    if over is not None:
        png, magnify = over
        rc = residuals.corner_px if residuals is not None else np.zeros((0, 2))
        out.append(
            figs.add(
                f"overlay_{slug}",
                png,
                f"{name}, frame {obs.verify_frame_index}: detected corners (green circles), "
                f"solved reprojections of the map corners (red crosses), residuals drawn "
                f"x{magnify:g} (yellow); tags not in the map outlined in magenta. "
                f"{len(rc)} corners over all frames",
            )
        )
    if world_from_cam is not None and world_map is None:
        out.append("<p>The object moves (target.moving): no depth-residual map.</p>")
    elif world_from_cam is not None:
        res = plots.depth_residual_map(
            obs, world_from_cam, cam.get("depth_scale"), world_map, confidence_threshold
        )
        if res is not None:
            out.append(
                figs.add(
                    f"depth_{slug}",
                    plots.depth_map_png(obs, res),
                    f"{name}: depth residual map over the object faces (confidence "
                    f"<= {confidence_threshold:g})",
                )
            )
        else:
            out.append("<p>No depth map for this camera.</p>")
    out.append("</section>")
    return "".join(out)


def _footer(doc: Mapping) -> str:
    solver = doc.get("solver") or {}
    timings = doc.get("timings_s") or {}
    t = ", ".join(f"{k} {v:.2f} s" for k, v in timings.items() if isinstance(v, int | float))
    s = ", ".join(f"{k} {v}" for k, v in solver.items())
    return (
        f'<h2>Solver</h2><p class="meta">{html.escape(s)}</p><p class="meta">timings: '
        f'{html.escape(t)}</p><p class="meta">graph: '
        f"{html.escape(json.dumps(doc.get('graph')))}</p>"
    )
