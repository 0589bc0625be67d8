"""Levenberg-Marquardt with the diagnostics GTSAM does not return (termination reason), and the
one build -> solve -> re-weight loop of both targets (`solve_passes`)."""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass

import gtsam

log = logging.getLogger("extcal_graph.progress")  # the progress lines of a long solve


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


def solve_passes(
    build: Callable[[int], tuple[gtsam.NonlinearFactorGraph, gtsam.Values | None]],
    after_solve: Callable[[int, gtsam.Values, bool], bool],
    n_passes: int,
    cfg: SolverConfig,
    timings: dict[str, float] | None = None,
) -> tuple[gtsam.NonlinearFactorGraph | None, gtsam.Values | None, SolveReport | None]:
    """Build, solve and re-weight, at most n_passes times: pass k builds the graph with the
    current weights, build(k) -> (graph, initial values); initial None: only the weights
    changed, not what the solve would find, so the last solution stands with the new graph
    (its marginals carry the new weights). after_solve(k, values, last) reads the solution,
    re-estimates the weights unless `last`, and says whether another pass is wanted.
    (graph, values, report) of the last pass; timings accumulates "build" and "solve" (s).
    Each pass logs a progress line (pass k of at most n, its times, the time elapsed)."""
    graph = values = report = None
    timings = {} if timings is None else timings
    timings.setdefault("build", 0.0)
    timings.setdefault("solve", 0.0)
    start = time.perf_counter()
    for k in range(n_passes):
        t0 = time.perf_counter()
        graph, initial = build(k)
        built = time.perf_counter() - t0
        timings["build"] += built
        if initial is None:
            break
        t0 = time.perf_counter()
        values, report = solve(graph, initial, cfg)
        timings["solve"] += time.perf_counter() - t0
        log.info(
            "solving: pass %d of at most %d done (%d factors built in %.1f s, %d iterations in "
            "%.1f s, %s; %.0f s elapsed)", k + 1, n_passes, graph.size(), built,
            report.iterations, report.wall_time_s, report.termination,
            time.perf_counter() - start,
        )  # fmt: skip
        if not after_solve(k, values, k == n_passes - 1) or k == n_passes - 1:
            break
    return graph, values, report
