"""Two-sided honesty bands for normalised errors z = error / reported sigma (shared by the
honesty tests; not a test module).

Derivation. If the reported sigma is honest, each axis' z is N(0, 1). Over n cameras whose
errors are independent (different rigs, or cameras that share only the target's frame), the sum
of z^2 on one axis is chi-square with n degrees of freedom, so RMS(z) = sqrt(chi2_n / n) and the
two-sided (1 - alpha) band is sqrt(chi2.ppf(alpha / 2, n) / n) .. sqrt(chi2.ppf(1 - alpha / 2, n)
/ n). The three axes of one camera are not independent, so pooled checks count cameras, not
camera-axes (the per-camera mean of z^2 over axes has variance between 2/3, independent axes,
and 2, fully correlated: chi2_n covers the worst case). alpha = 1e-3 per check: a correct
estimator trips one of a test's six per-axis checks with probability ~0.6 %. The sigma is itself
estimated (sigma_b from ~10^2 residual dof per camera), which widens the spread of z by a few
per cent; the band's width at these n (e.g. 0.79-1.22 at n = 120) dwarfs that.

Examples: n = 40 -> 0.65-1.38; n = 96 -> 0.77-1.24; n = 120 -> 0.79-1.22.
Coverage (the share of |z| < k) is binomial(n, p_k), p_1 = 0.6827, p_2 = 0.9545, p_3 = 0.9973,
with the same alpha."""

from __future__ import annotations

import numpy as np
from scipy.stats import binom, chi2, norm

ALPHA = 1e-3


def rms_band(n: int, alpha: float = ALPHA) -> tuple[float, float]:
    """Two-sided band for RMS(z) over n independent N(0, 1) values."""
    lo, hi = chi2.ppf([alpha / 2, 1 - alpha / 2], n)
    return float(np.sqrt(lo / n)), float(np.sqrt(hi / n))


def coverage_band(n: int, k: float, alpha: float = ALPHA) -> tuple[float, float]:
    """Two-sided band for the share of n independent N(0, 1) values inside +-k."""
    p = 2 * norm.cdf(k) - 1
    lo, hi = binom.ppf([alpha / 2, 1 - alpha / 2], n, p)
    return float(lo / n), float(hi / n)


def check_honest(z: np.ndarray, label: str) -> dict:
    """Assert per-axis RMS(z) and the 1-, 2-, 3-sigma coverage of z (n cameras x 3 axes) inside
    their bands; return the figures (printed with -s)."""
    z = np.asarray(z, dtype=float)
    assert z.ndim == 2 and z.shape[1] == 3 and np.isfinite(z).all(), (label, z.shape)
    n = len(z)
    lo, hi = rms_band(n)
    rms = np.sqrt(np.mean(z**2, axis=0))
    out = {"n_cameras": n, "band": (round(lo, 3), round(hi, 3)), "rms_axes": rms.round(3)}
    assert np.all((rms >= lo) & (rms <= hi)), (label, out)
    for k in (1.0, 2.0, 3.0):
        c_lo, c_hi = coverage_band(n, k)
        cov = np.mean(np.abs(z) < k, axis=0)
        out[f"coverage_{k:.0f}sigma"] = cov.round(3)
        assert np.all((cov >= c_lo) & (cov <= c_hi)), (label, k, (c_lo, c_hi), out)
    print(f"\n{label}: {out}")
    return out


def rotation_error_axes_deg(world_from_cam_est: np.ndarray, world_from_cam_true: np.ndarray):
    """(3,) world-axis rotation error (deg) of an estimate, small-angle: the axial vector of
    R_true R_est^T (the same convention as the world-axis rotation sigmas)."""
    dR = world_from_cam_true[:3, :3] @ world_from_cam_est[:3, :3].T
    v = np.array([dR[2, 1] - dR[1, 2], dR[0, 2] - dR[2, 0], dR[1, 0] - dR[0, 1]]) / 2
    return np.degrees(v)


def normalised_errors(cameras, truth_world_from_cam) -> tuple[np.ndarray, np.ndarray]:
    """(z_trans, z_rot), each (n, 3): error / reported sigma per world axis for solved cameras;
    truth_world_from_cam(name) gives the true pose."""
    zt, zr = [], []
    for c in cameras:
        assert c.world_from_cam is not None and c.marginal is not None, (c.name, c.failure)
        T = truth_world_from_cam(c.name)
        zt.append((c.world_from_cam[:3, 3] - T[:3, 3]) * 1e3 / c.marginal.sigma_trans_mm)
        zr.append(rotation_error_axes_deg(c.world_from_cam, T) / c.marginal.sigma_rot_deg)
    return np.asarray(zt), np.asarray(zr)
