"""User-facing errors and the process exit codes (documented in docs/exit-codes.md)."""

from __future__ import annotations

import os
import shlex
from enum import IntEnum
from pathlib import Path


class ExitCode(IntEnum):
    """Exit codes of every extcal-graph command."""

    OK = 0  # calibration finished, every camera passed its gates
    INTERNAL = 1  # a bug: unexpected exception (traceback printed)
    USAGE = 2  # bad command line or configuration
    GATE_FAILED = 3  # calibration finished, at least one camera failed its gates
    INPUT = 4  # bad input file (marker map, recording, ...): message names file, problem, fix
    NO_DATA = 5  # inputs were readable but held nothing to calibrate with (no detections)
    INTERRUPTED = 130  # SIGINT / SIGTERM: no partial output was left behind


class InputError(Exception):
    """A problem with something the user gave us: names the file, the problem and the fix."""

    exit_code = ExitCode.INPUT

    def __init__(self, path: str | Path | None, problem: str, fix: str) -> None:
        self.path = None if path is None else Path(path)
        self.problem = problem
        self.fix = fix
        super().__init__(self.message)

    @property
    def message(self) -> str:
        where = f"{self.path}: " if self.path is not None else ""
        return f"{where}{self.problem}\n  fix: {self.fix}"


class ConfigError(InputError):
    """A bad configuration value or command-line override."""

    exit_code = ExitCode.USAGE


class NoDataError(InputError):
    """Inputs were valid but contain nothing usable (e.g. no tag detections at all)."""

    exit_code = ExitCode.NO_DATA


def permission_denied(path: str | Path) -> InputError:
    """The InputError for a file or folder the user running the command may not read: names the
    outermost folder on the way that cannot be opened (or the file itself) and the fix."""
    path = Path(path)
    blocked = path
    for folder in reversed(path.parents):  # from the root down: the first one we cannot enter
        if folder.is_dir() and not os.access(folder, os.R_OK | os.X_OK):
            blocked = folder
            break
    what = "folder" if blocked != path or path.is_dir() else "file"
    flag = "-R u+rX" if what == "folder" else "u+r"
    return InputError(
        blocked,
        f"permission denied: the user running extcal-graph may not open this {what}",
        f"give that user permission to read it (chmod {flag} {shlex.quote(str(blocked))}), or run "
        "as its owner",
    )
