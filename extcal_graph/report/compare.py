"""Output of extcal-graph-compare: the text table and the JSON (schema extcal-graph/compare,
documented in docs/compare.md)."""

from __future__ import annotations

import math

import numpy as np

from extcal_graph import __version__
from extcal_graph.compare import CHI2_THRESHOLD, CONFIDENCE, DOF, Comparison

SCHEMA = "extcal-graph/compare"
SCHEMA_VERSION = 1


def _num(x: float) -> float | None:
    return float(x) if math.isfinite(float(x)) else None


def comparison_json(comparisons: list[Comparison]) -> dict:
    """The JSON document of one or more comparisons (every later file against the first)."""
    return {
        "schema": SCHEMA,
        "schema_version": SCHEMA_VERSION,
        "extcal_graph_version": __version__,
        "test": {"dof": DOF, "confidence": CONFIDENCE, "chi2_threshold": CHI2_THRESHOLD},
        "all_consistent": all(c.consistent for cmp in comparisons for c in cmp.cameras),
        "comparisons": [
            {
                "a": str(cmp.a),
                "b": str(cmp.b),
                "reference_camera": cmp.reference,
                "share_consistent": _num(cmp.share_consistent),
                "median_trans_diff_over_sigma": _num(cmp.median_trans_ratio),
                "median_rot_diff_over_sigma": _num(cmp.median_rot_ratio),
                "not_compared": cmp.only_in_one,
                "cameras": {
                    c.name: {
                        "trans_diff_mm": _num(c.trans_diff_mm),
                        "rot_diff_deg": _num(c.rot_diff_deg),
                        "delta": [_num(v) for v in np.asarray(c.delta)],
                        "mahalanobis": _num(c.mahalanobis),
                        "mahalanobis_a": _num(c.mahalanobis_a),
                        "mahalanobis_b": _num(c.mahalanobis_b),
                        "sigma_trans_mm": _num(c.sigma_trans_mm),
                        "sigma_rot_deg": _num(c.sigma_rot_deg),
                        "trans_diff_over_sigma": _num(c.trans_ratio),
                        "rot_diff_over_sigma": _num(c.rot_ratio),
                        "verdict": "consistent" if c.consistent else "differs",
                    }
                    for c in cmp.cameras
                },
            }
            for cmp in comparisons
        ],
    }


def comparison_table(comparisons: list[Comparison]) -> str:
    """One table per comparison, then its two summary figures."""
    lines = []
    for cmp in comparisons:
        lines.append(f"A: {cmp.a}\nB: {cmp.b}\nrelative to {cmp.reference} (B minus A)")
        head = ("camera", "diff mm", "diff deg", "sigma mm", "sigma deg", "mahal", "mahal A",
                "mahal B", "verdict")  # fmt: skip
        rows = [
            (
                c.name,
                f"{c.trans_diff_mm:.2f}",
                f"{c.rot_diff_deg:.3f}",
                f"{c.sigma_trans_mm:.2f}",
                f"{c.sigma_rot_deg:.3f}",
                f"{c.mahalanobis:.2f}",
                f"{c.mahalanobis_a:.2f}",
                f"{c.mahalanobis_b:.2f}",
                "consistent" if c.consistent else "DIFFERS",
            )
            for c in cmp.cameras
        ]
        widths = [max(len(r[i]) for r in [head, *rows]) for i in range(len(head))]
        for r in [head, tuple("-" * w for w in widths), *rows]:
            lines.append("  ".join(v.ljust(w) for v, w in zip(r, widths, strict=True)).rstrip())
        lines.append(
            f"consistent (Mahalanobis^2 <= chi2({DOF}) {CONFIDENCE:.0%} = {CHI2_THRESHOLD:.2f}): "
            f"{sum(c.consistent for c in cmp.cameras)} of {len(cmp.cameras)} cameras; "
            f"median |diff| / sigma: {cmp.median_trans_ratio:.2f} (translation), "
            f"{cmp.median_rot_ratio:.2f} (rotation)"
        )
        if cmp.only_in_one:
            lines.append(f"not compared (no pose or covariance in one result): "
                         f"{', '.join(cmp.only_in_one)}")  # fmt: skip
        lines.append("")
    return "\n".join(lines).rstrip() + "\n"
