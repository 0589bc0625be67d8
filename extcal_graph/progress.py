"""Progress of long work (reading, detection, solving) and the terminal conveniences of the CLI.

`Progress` is the `progress(name, n)` callback of `pipeline.observe` / `pipeline.calibrate`:
a tqdm bar when stderr is a terminal, otherwise (CI, pipes, log files) plain log lines through
`logging`, at most one per `log_every_fraction` of the work or per `log_every_s` seconds.
`stage()` brackets work without a counter (the solve) with start / done lines and a heartbeat.
Nothing here opens a window or needs a display.
"""

from __future__ import annotations

import contextlib
import logging
import os
import sys
import threading
import time
from collections.abc import Iterator, Mapping, Sequence
from typing import IO, Any

log = logging.getLogger("extcal_graph.progress")

# Command-line flags accepted besides Hydra overrides, and the override each one stands for.
FLAG_OVERRIDES = {
    "--debug": "debug=true",
    "--no-preview": "output.preview=false",
    "--preview": "output.preview=true",
}


def expand_flags(argv: Sequence[str]) -> list[str]:
    """Replace the convenience flags (--debug, --no-preview, --preview) by Hydra overrides."""
    return [FLAG_OVERRIDES.get(a, a) for a in argv]


def stream_totals(streams: Sequence[Any], max_frames: int | None = None) -> dict[str, int] | None:
    """Frames each stream will report (len(stream), capped by max_frames); None when any stream
    cannot tell its length (the bar then counts without a total)."""
    out = {}
    for s in streams:
        try:
            n = int(len(s))
        except (TypeError, NotImplementedError, OSError):
            return None
        out[s.name] = n if max_frames is None else min(n, int(max_frames))
    return out


def _is_tty(stream: IO | None) -> bool:
    """A terminal that can show a bar: a zero-width pseudo-terminal (`script`, some `docker -t`)
    shows nothing of a tqdm bar, so it gets the plain lines."""
    try:
        if stream is None or not stream.isatty():
            return False
        return os.get_terminal_size(stream.fileno()).columns > 0
    except (AttributeError, ValueError, OSError):
        return False


def _fmt_s(seconds: float) -> str:
    if seconds < 90:
        return f"{seconds:.0f} s"
    return f"{seconds / 60:.1f} min"


class Progress:
    """Counts work items reported as `progress(name, n)` (name: the camera, n: items done).

    tty=None decides from `stream` (default sys.stderr). The bar redraws at most every
    refresh_s; plain lines come at most once per log_every_fraction of the total and at least
    every log_every_s. Use as a context manager, or call close(): the bar is removed and a
    final "<what>: N frames in T" line is logged.
    """

    def __init__(
        self,
        what: str = "reading",
        totals: Mapping[str, int] | None = None,
        *,
        unit: str = "frame",
        tty: bool | None = None,
        stream: IO | None = None,
        log_every_s: float = 5.0,
        log_every_fraction: float = 0.1,
        refresh_s: float = 0.1,
        logger: logging.Logger | None = None,
    ) -> None:
        self.what = what
        self.unit = unit
        self.totals = dict(totals) if totals else {}
        self.total = sum(self.totals.values()) if totals else None
        self.done = 0
        self.by_name: dict[str, int] = {}
        self.log_every_s = log_every_s
        self.log_every_fraction = log_every_fraction
        self.logger = logger or log
        self._stream = sys.stderr if stream is None else stream
        self._tty = _is_tty(self._stream) if tty is None else tty
        self._t0 = time.monotonic()
        self._last_log_t = self._t0
        self._last_step = 0
        self._bar = None
        self._redirect: contextlib.ExitStack | None = None
        self._closed = False
        if self._tty:
            from tqdm import tqdm
            from tqdm.contrib.logging import logging_redirect_tqdm

            self._bar = tqdm(
                total=self.total,
                desc=what,
                unit=unit,
                file=self._stream,
                dynamic_ncols=True,
                leave=False,
                mininterval=refresh_s,
                miniters=1,
            )
            # log lines printed while the bar is shown go through tqdm.write (no torn bar)
            self._redirect = contextlib.ExitStack()
            self._redirect.enter_context(logging_redirect_tqdm([logging.getLogger()]))

    @property
    def is_tty(self) -> bool:
        return self._tty

    def __call__(self, name: str, n: int = 1) -> None:
        self.done += n
        self.by_name[name] = self.by_name.get(name, 0) + n
        if self._bar is not None:
            self._bar.set_postfix_str(name, refresh=False)
            self._bar.update(n)
            return
        now = time.monotonic()
        # which log_every_fraction step the work is in (integer maths: no float drift)
        step = (
            int(self.done * round(1.0 / self.log_every_fraction) // self.total) if self.total else 0
        )
        if now - self._last_log_t >= self.log_every_s or step > self._last_step:
            self._last_log_t = now
            self._last_step = step
            self.logger.info("%s", self._line(name, now))

    def _line(self, name: str, now: float) -> str:
        elapsed = max(now - self._t0, 1e-9)
        rate = self.done / elapsed
        cam = f"{name} {self.by_name[name]}"
        if name in self.totals:
            cam += f"/{self.totals[name]}"
        if not self.total:
            return f"{self.what}: {self.done} {self.unit}s ({cam}), {rate:.1f} {self.unit}s/s"
        left = (self.total - self.done) / rate if rate > 0 else float("inf")
        return (
            f"{self.what}: {self.done}/{self.total} {self.unit}s "
            f"({100.0 * self.done / self.total:.0f} %, {cam}), {rate:.1f} {self.unit}s/s, "
            f"~{_fmt_s(left)} left"
        )

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        if self._bar is not None:
            self._bar.close()
        if self._redirect is not None:
            self._redirect.close()
        elapsed = time.monotonic() - self._t0
        self.logger.info("%s: %d %ss in %s", self.what, self.done, self.unit, _fmt_s(elapsed))

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@contextlib.contextmanager
def stage(
    what: str, heartbeat_s: float = 30.0, logger: logging.Logger | None = None
) -> Iterator[None]:
    """Log "<what> ..." on entry, "<what>: done in T" on exit, and "<what>: still running (T)"
    every heartbeat_s seconds in between (so CI logs show a long solve is alive)."""
    lg = logger or log
    t0 = time.monotonic()
    lg.info("%s ...", what)
    stop = threading.Event()

    def beat() -> None:
        while not stop.wait(heartbeat_s):
            lg.info("%s: still running (%s)", what, _fmt_s(time.monotonic() - t0))

    thread = threading.Thread(target=beat, name=f"heartbeat {what}", daemon=True)
    thread.start()
    try:
        yield
    finally:
        stop.set()
        thread.join()
    lg.info("%s: done in %s", what, _fmt_s(time.monotonic() - t0))
