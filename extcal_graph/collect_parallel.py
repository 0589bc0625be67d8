"""Cameras collected in parallel worker processes (`collect.workers`).

Each camera is collected whole by one process (`collect.collect_camera`), so the observations
are the same as a serial run's, bit for bit, whatever the order the workers finish in. Workers
are forked: they inherit the opened streams and read each camera's frames themselves; only the
observations come back (pickled). A worker that fails leaves its camera to the parent, which
collects it again in process, so a bad input raises the same clear error as a serial run.
Ctrl-C / SIGTERM reach the parent only (workers ignore them); it stops the workers.
A worker that dies (killed) leaves its camera to the parent too.
"""

from __future__ import annotations

import logging
import multiprocessing
import queue
import signal
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool

from extcal_graph.observations import CameraObservations

log = logging.getLogger(__name__)

# The jobs of the running pool, inherited by the forked workers (never pickled).
_JOBS: list[Callable[[Callable[[int], None] | None], CameraObservations]] = []
_PROGRESS: multiprocessing.Queue | None = None


def _init_worker() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles interrupts
    signal.signal(signal.SIGTERM, signal.SIG_DFL)  # Pool.terminate() ends a worker


def _run(index: int) -> CameraObservations | None:
    """One job in a worker; None when it raised (the parent re-runs it to raise the error)."""
    q = _PROGRESS

    def tick(n: int) -> None:
        if q is not None:
            q.put((index, n))

    try:
        return _JOBS[index](tick)
    except Exception:  # noqa: BLE001 - re-raised by the parent's own run of this job
        log.debug("worker: job %d failed; the parent collects it again", index, exc_info=True)
        return None


def fork_available() -> bool:
    """Whether this platform can fork workers (Linux, macOS)."""
    return "fork" in multiprocessing.get_all_start_methods()


def run_parallel(
    jobs: Sequence[Callable[[Callable[[int], None] | None], CameraObservations]],
    workers: int,
    progress: Sequence[Callable[[int], None] | None],
) -> list[CameraObservations]:
    """Run jobs(progress_callback) -> CameraObservations in `workers` forked processes, in
    job order; progress[i] is called in the parent with job i's frame counts."""
    global _PROGRESS
    ctx = multiprocessing.get_context("fork")
    _JOBS[:] = list(jobs)
    _PROGRESS = ctx.Queue()
    results: list[CameraObservations | None] = [None] * len(jobs)

    def drain(timeout: float) -> None:
        try:
            while True:
                i, n = _PROGRESS.get(timeout=timeout)
                timeout = 0.0
                if progress[i] is not None:
                    progress[i](n)
        except queue.Empty:
            return

    pool = ProcessPoolExecutor(min(workers, len(jobs)), ctx, initializer=_init_worker)
    try:
        pending = [pool.submit(_run, i) for i in range(len(jobs))]
        while not all(f.done() for f in pending):
            drain(0.2)
        drain(0.0)
        for i, f in enumerate(pending):
            try:
                results[i] = f.result()
            except BrokenProcessPool:  # a worker died (e.g. killed): the parent collects it
                log.warning("a collect worker died; collecting camera %d in process", i)
    except BaseException:
        for proc in list(getattr(pool, "_processes", {}).values()):  # stop, do not wait
            proc.terminate()
        pool.shutdown(wait=True, cancel_futures=True)
        raise
    finally:
        _PROGRESS.close()
        _PROGRESS = None
        _JOBS.clear()
    pool.shutdown(wait=True)
    # a failed worker: the same job in process raises its error here
    return [jobs[i](progress[i]) if r is None else r for i, r in enumerate(results)]
