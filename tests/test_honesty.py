"""Sigma honesty under an error law the estimator does not assume.

The fast simulator's default corner errors follow exactly the edge-line Gaussian law the graph's
noise model assumes (model circularity). Here the same edge-line structure is driven by
Student-t shocks (nu = 4: heavy tails, kurtosis infinite), scaled to the same variance, for both
the systematic (per camera and tag) and the temporal (per frame) parts. The estimator assumes
Gaussian errors and a robust (Huber) loss; its reported sigma must still match the errors
(bands: tests/honesty_bands.py).

Measured (30 seeds, 120 cameras, this commit): RMS(error / sigma) translation x y z 0.99 / 0.96
/ 1.01, rotation 1.07 / 0.96 / 1.00 (nu = 6: 1.04 / 1.07 / 0.99, 1.02 / 1.02 / 1.10).

Not covered, and a known limit: with the simulator's `corner_error_model="corners"` (independent
errors per corner, no edge structure) the default edge model under-reports the sigma by ~30 %
(RMS 1.26-1.38 over 120 cameras; each corner feeds two edge lines, whose errors the edge model
then takes as independent). docs/accuracy.md records it; `noise.corner_model=corners` is the
model for such a detector."""

from __future__ import annotations

import numpy as np
import pytest
from honesty_bands import check_honest, normalised_errors

from extcal_graph.graph.calibrate import CalibrationConfig, calibrate_observations
from extcal_graph.markers import box_marker_map
from extcal_graph.sim.observations import ObservationNoise, corner_errors, simulate_observations
from extcal_graph.sim.rig import default_rig

MAP = box_marker_map()


class StudentT:
    """A generator whose normal() draws Student-t(nu) scaled to the normal's variance (so
    sim.observations.corner_errors builds its edge-line errors from heavy-tailed shocks)."""

    def __init__(self, rng: np.random.Generator, nu: float):
        self.rng, self.nu = rng, nu

    def normal(self, loc=0.0, scale=1.0, size=None):
        return loc + scale * self.rng.standard_t(self.nu, size) * np.sqrt((self.nu - 2) / self.nu)


def _student_t_corners(obs, seed: int, nu: float, noise: ObservationNoise) -> None:
    """Replace the (noise-free) corners by truth + systematic (per camera and tag, fixed over
    frames) + temporal (per frame) edge-line errors with Student-t shocks."""
    rng = StudentT(np.random.default_rng(500 + seed), nu)
    for cam in obs:
        bias: dict[int, np.ndarray] = {}
        for f in cam.frames:
            for i, t in enumerate(f.ids):
                uv = f.corners_px[i]
                if t not in bias:
                    bias[t] = corner_errors(rng, uv, noise.corner_systematic_px, noise)
                f.corners_px[i] = uv + bias[t] + corner_errors(rng, uv, noise.corner_temporal_px,
                                                               noise)  # fmt: skip


def test_student_t_shocks_scale_to_the_normal_variance():
    x = StudentT(np.random.default_rng(0), 4.0).normal(0.0, 2.0, 400_000)
    # the variance of t4 has no finite fourth moment: a loose 3 % check on 4e5 draws
    assert abs(np.std(x) - 2.0) < 0.06
    assert np.mean(np.abs(x) > 4 * 2.0) > 3 * (2 * 3.2e-5)  # heavier tail than the normal's


@pytest.mark.slow
def test_sigma_honest_under_student_t_edge_errors():
    noise = ObservationNoise()
    clean = ObservationNoise(corner_systematic_px=0.0, corner_temporal_px=0.0)
    zt, zr = [], []
    for seed in range(30):
        rig = default_rig(MAP, 4, seed)
        obs = simulate_observations(MAP, rig, 10, clean, seed)
        _student_t_corners(obs, seed, 4.0, noise)
        res = calibrate_observations(obs, MAP, CalibrationConfig())
        t, r = normalised_errors(res.cameras, lambda n, rig=rig: rig.camera(n).world_from_cam)
        zt.append(t)
        zr.append(r)
    check_honest(np.concatenate(zt), "Student-t(4) edge errors, translation")
    check_honest(np.concatenate(zr), "Student-t(4) edge errors, rotation")
