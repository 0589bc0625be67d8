"""Moving-target sigma honesty with and without the per-view error model (noise.view_errors),
on simulated board rigs: independent corner noise (the per-view model must leave the sigmas
alone) and the same plus a 2-D shift shared by all corners of a view (it must widen them).

    python3 -m uv run python scripts/eval_moving_view_errors.py [--seeds 12] [--shift-px 0.5]

Prints RMS(error / sigma) of the cameras' translations (relative to cam0, truth known) and the
share within 3 sigmas, per model and per noise case."""

from __future__ import annotations

import argparse

import numpy as np

from extcal_graph.graph.moving import MovingConfig, calibrate_moving
from extcal_graph.graph.noise import NoiseConfig
from extcal_graph.sim.moving import grid_board_map, ring_rig, simulate_moving_target


def add_view_shifts(obs, shift_px: float, seed: int) -> None:
    """Add one N(0, shift_px^2 I) 2-D shift to all corners of each view (in place)."""
    rng = np.random.default_rng(1000 + seed)
    for o in obs:
        for f in o.frames:
            if len(f.ids):
                f.corners_px[...] = f.corners_px + rng.normal(0.0, shift_px, 2)


def ratios(seeds: int, shift_px: float, view_errors: bool, board) -> np.ndarray:
    out = []
    for seed in range(seeds):
        obs, truth = simulate_moving_target(
            board, ring_rig(5, seed), 60, seed, corner_sigma_px=0.15
        )
        if shift_px:
            add_view_shifts(obs, shift_px, seed)
        cfg = MovingConfig(noise=NoiseConfig(view_errors=view_errors))
        res, _ = calibrate_moving(obs, board, cfg)
        for c in res.cameras[1:]:
            d = (c.world_from_cam[:3, 3] - truth.world_from_cam[c.name][:3, 3]) * 1e3
            out.append(d / c.marginal.sigma_trans_mm)
    return np.asarray(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--seeds", type=int, default=12)
    ap.add_argument("--shift-px", type=float, default=0.5)
    a = ap.parse_args()
    board = grid_board_map()
    for shift in (0.0, a.shift_px):
        for ve in (False, True):
            r = ratios(a.seeds, shift, ve, board)
            print(
                f"view shift {shift:.2f} px, noise.view_errors={str(ve).lower():5s}: "
                f"RMS(error/sigma) {np.sqrt(np.mean(r**2)):.2f}, "
                f"within 3 sigma {100 * np.mean(np.abs(r) < 3):.0f} % ({r.size} axes)"
            )


if __name__ == "__main__":
    main()
