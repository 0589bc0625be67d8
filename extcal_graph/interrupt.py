"""SIGINT and SIGTERM for the command line (docs/reliability.md).

Both signals end a run the same way: as a KeyboardInterrupt (`Interrupted`), so `finally` blocks
and the atomic writers' clean-up run and no half-written or temporary file is left. `StageLog`
records what the run finished, so the message says what was done and what was not. A write
wrapped in `signals_deferred()` either completes or never starts (the signal is delivered
right after it).
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

DEFAULT_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class Interrupted(KeyboardInterrupt):
    """The run was stopped by a signal (SIGINT from Ctrl-C, SIGTERM from kill or a scheduler)."""

    def __init__(self, signum: int) -> None:
        self.signum = int(signum)
        super().__init__(self.signal_name)

    @property
    def signal_name(self) -> str:
        try:
            return signal.Signals(self.signum).name
        except ValueError:
            return f"signal {self.signum}"


def _in_main_thread() -> bool:
    # Python runs signal handlers in the main thread only, and only it may install them.
    return threading.current_thread() is threading.main_thread()


@contextlib.contextmanager
def _handlers(signums: Sequence[int], handler: Callable) -> Iterator[dict[int, object]]:
    previous = {s: signal.getsignal(s) for s in signums}
    for s in signums:
        signal.signal(s, handler)
    try:
        yield previous
    finally:
        for s, h in previous.items():
            signal.signal(s, signal.SIG_DFL if h is None else h)


@contextlib.contextmanager
def signals_as_interrupt(signums: Sequence[int] = DEFAULT_SIGNALS) -> Iterator[None]:
    """Inside the block, the first of `signums` to arrive raises `Interrupted` (a
    KeyboardInterrupt); later ones inside the block are ignored.

    Outside the main thread this does nothing (Python delivers signals to the main thread).
    """
    if not _in_main_thread():
        yield
        return
    raised: list[int] = []

    def once(signum: int, frame: object) -> None:
        # the first signal ends the run; more while it cleans up and reports (Ctrl-C pressed
        # twice, a TERM after an INT) are ignored, so clean-up finishes and the exit code is 130
        if not raised:
            raised.append(signum)
            raise Interrupted(signum)

    with _handlers(signums, once):
        yield


def _deliver(signum: int, handler: object) -> None:
    """Act on a held signal as the handler in force before the hold would have."""
    if handler is signal.SIG_IGN:
        return
    if callable(handler):
        handler(signum, None)
        return
    signal.raise_signal(signum)  # SIG_DFL / unknown: the default action (usually: terminate)


@contextlib.contextmanager
def signals_deferred(signums: Sequence[int] = DEFAULT_SIGNALS) -> Iterator[None]:
    """Hold `signums` until the block ends, then deliver the first one to the handler that
    was installed before: a file write inside the block completes or never starts."""
    if not _in_main_thread():
        yield
        return
    held: list[int] = []
    try:
        with _handlers(signums, lambda signum, frame: held.append(signum)) as previous:
            yield
    finally:
        if held:  # handlers restored: deliver outside the hold
            _deliver(held[0], previous[held[0]])


@dataclass
class StageLog:
    """What a run has finished: stages (`begin` closes the previous one) and complete outputs."""

    finished: list[str] = field(default_factory=list)
    current: str | None = None  # e.g. "reading the recording"
    current_done: str | None = None  # how it reads once finished, e.g. "recording read"
    outputs: list[Path] = field(default_factory=list)

    def begin(self, doing: str, done_as: str | None = None) -> None:
        """Start a stage (`doing`: "loading the marker map", `done_as`: "marker map loaded");
        the stage under way before it counts as finished."""
        self.done()
        self.current, self.current_done = doing, done_as or doing

    def done(self, what: str | None = None) -> None:
        """Mark the current stage finished (as `what` when given)."""
        label = what if what is not None else self.current_done
        if label:
            self.finished.append(label)
        self.current = self.current_done = None

    def wrote(self, path: str | Path) -> None:
        """A complete output file now exists at `path` (finishes the current stage)."""
        self.outputs.append(Path(path))
        self.done()

    def interrupted_message(self, exc: BaseException | None = None) -> str:
        """What the CLI prints on an interrupt: the signal, the stage cut short, what finished
        and which complete outputs exist (none were left half-written)."""
        by = f" by {exc.signal_name}" if isinstance(exc, Interrupted) else ""
        during = f" while {self.current}" if self.current else ""
        lines = [f"interrupted{by}{during}"]
        lines.append("  finished: " + ("; ".join(self.finished) if self.finished else "nothing"))
        if self.outputs:
            lines.append("  complete outputs: " + ", ".join(str(p) for p in self.outputs))
        else:
            lines.append("  no output was written (outputs are written whole or not at all)")
        return "\n".join(lines)
