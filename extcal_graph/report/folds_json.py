"""The JSON `validate` block of validate.folds=K (docs/moving-target.md, "Folds")."""

from __future__ import annotations

import numpy as np

from extcal_graph.graph.folds import FoldValidation


def _num(x: float) -> float | None:
    return float(x) if np.isfinite(x) else None


def _list(x: np.ndarray | None) -> list[float | None] | None:
    return None if x is None else [_num(v) for v in np.asarray(x, dtype=float)]


def folds_json(v: FoldValidation) -> dict:
    """Per camera the analytic and the fold (empirical) sigmas and their ratio; the camera's
    `sigma_*` and `covariance` in `cameras` are then the larger (the honest one)."""
    return {
        "folds": v.folds,
        "fold_bounds_ns": [[int(a), int(b)] for a, b in v.fold_bounds_ns],
        "fold_failures": {str(i + 1): why for i, why in sorted(v.fold_failures.items())},
        "cameras": {
            name: {
                "folds_solved": c.n_folds,
                "sigma_inflation": None
                if c.sigma_inflation_rot is None
                else {"rot": _num(c.sigma_inflation_rot), "trans": _num(c.sigma_inflation_trans)},
                "sigma_rot_deg_analytic": _list(c.sigma_rot_deg_analytic),
                "sigma_trans_mm_analytic": _list(c.sigma_trans_mm_analytic),
                "sigma_rot_deg_empirical": _list(c.sigma_rot_deg_empirical),
                "sigma_trans_mm_empirical": _list(c.sigma_trans_mm_empirical),
                "fold_diff_mm": [_num(x) for x in c.fold_diff_mm],
                "fold_diff_deg": [_num(x) for x in c.fold_diff_deg],
            }
            for name, c in v.cameras.items()
        },
    }
