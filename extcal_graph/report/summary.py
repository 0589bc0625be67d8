"""The terminal summary table printed at the end of every run."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from extcal_graph.gates import GateResult
from extcal_graph.graph.result import CalibrationResult


def _f(x: float | None, fmt: str) -> str:
    return "-" if x is None or not np.isfinite(x) else format(x, fmt)


def summary_table(
    calibration: CalibrationResult,
    gates: dict[str, GateResult],
    warnings: Sequence[str] = (),
) -> str:
    """The per-camera table, each failed gate's reason, then the run's warnings (e.g. the
    checks of extcal_graph/checks.py that do not fail a gate)."""
    head = ("camera", "tags", "corners", "reproj px", "depth mm", "sig_rot deg", "sig_t mm",
            "margin", "gate")  # fmt: skip
    rows = []
    for c in calibration.cameras:
        g = gates[c.name]
        m = c.marginal
        rows.append(
            (
                c.name,
                str(c.n_tags),
                str(c.n_corners_distinct),
                _f(c.reprojection_rmse_px, ".3f"),
                _f(None if c.depth_rmse_m is None else c.depth_rmse_m * 1e3, ".1f"),
                _f(None if m is None else float(np.max(m.sigma_rot_deg)), ".4f"),
                _f(None if m is None else float(np.max(m.sigma_trans_mm)), ".2f"),
                "-" if g.margin is None else f"{g.margin:.1f}x",
                "PASS" if g.passed else "FAIL",
            )
        )
    widths = [max(len(r[i]) for r in [head, *rows]) for i in range(len(head))]

    def line(r: tuple) -> str:
        cells = zip(r, widths, strict=True)
        return "  ".join(v.rjust(w) if i else v.ljust(w) for i, (v, w) in enumerate(cells))

    out = [line(head), line(tuple("-" * w for w in widths)), *map(line, rows)]
    for c in calibration.cameras:
        g = gates[c.name]
        if g.passed and g.verdict:
            out.append(f"  {c.name}: {g.verdict}")
        for reason in g.failed:
            out.append(f"  {c.name}: {reason}")
        for gate in gates[c.name].not_run:
            out.append(f"  {c.name}: not run: {gate}")
    out += [f"warning: {w}" for w in warnings]
    return "\n".join(out)
