"""Levenberg-Marquardt with the diagnostics GTSAM does not return (termination reason)."""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass

import gtsam


@dataclass(frozen=True)
class SolverConfig:
    max_iterations: int = 100
    relative_error_tol: float = 1e-7
    absolute_error_tol: float = 1e-9
    lambda_upper_bound: float = 1e10
    verbose: bool = False


@dataclass
class SolveReport:
    iterations: int
    initial_error: float
    final_error: float
    termination: str  # converged | max_iterations | lambda_limit | error_increased
    wall_time_s: float
    final_lambda: float

    def to_json(self) -> dict:
        return asdict(self)


def solve(
    graph: gtsam.NonlinearFactorGraph, initial: gtsam.Values, cfg: SolverConfig
) -> tuple[gtsam.Values, SolveReport]:
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(cfg.max_iterations)
    params.setRelativeErrorTol(cfg.relative_error_tol)
    params.setAbsoluteErrorTol(cfg.absolute_error_tol)
    params.setlambdaUpperBound(cfg.lambda_upper_bound)
    if cfg.verbose:
        params.setVerbosityLM("SUMMARY")
    t0 = time.perf_counter()
    initial_error = graph.error(initial)
    optimizer = gtsam.LevenbergMarquardtOptimizer(graph, initial, params)
    values = optimizer.optimize()
    wall = time.perf_counter() - t0
    final_error = graph.error(values)
    iters = optimizer.iterations()
    lam = optimizer.lambda_()
    if lam >= cfg.lambda_upper_bound:
        term = "lambda_limit"
    elif iters >= cfg.max_iterations:
        term = "max_iterations"
    elif final_error > initial_error * (1 + 1e-12):
        term = "error_increased"
    else:
        term = "converged"
    return values, SolveReport(
        iters, float(initial_error), float(final_error), term, wall, float(lam)
    )
