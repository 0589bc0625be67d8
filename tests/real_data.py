"""Where the real recordings are, for the tests that use them (tests/data/README.md).

Sets inside the repository (tests/data/) are always there. Sets too large for it stay in
../shared/data beside the clone: a test needing one skips with the reason when it is absent, and
fails instead when EXTCAL_REQUIRE_REAL_DATA=1 (.ci/run sets it when ../shared/data exists), so
real-data tests cannot vanish quietly from a run that is meant to have them.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

TESTS_DATA = Path(__file__).resolve().parent / "data"
TAGSLAM_TEST4 = TESTS_DATA / "tagslam_test4"
SHARED_DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
REQUIRE_ENV = "EXTCAL_REQUIRE_REAL_DATA"


def real_data_required() -> bool:
    """True when EXTCAL_REQUIRE_REAL_DATA=1: a missing shared data set fails the test."""
    return os.environ.get(REQUIRE_ENV, "").strip() == "1"


def shared_data(name: str) -> Path:
    """The folder ../shared/data/<name>; skips the calling test (or fixture) when it is absent,
    or fails it when EXTCAL_REQUIRE_REAL_DATA=1."""
    path = SHARED_DATA / name
    if path.is_dir():
        return path
    reason = (
        f"real data set {name!r} not found at {path} (it lives in shared/data beside the "
        "clone, too large for tests/data; see tests/data/README.md)"
    )
    if real_data_required():
        pytest.fail(f"{reason}, and {REQUIRE_ENV}=1 requires it", pytrace=False)
    pytest.skip(reason)
