"""The real-data locator: sets in tests/data are present; a missing ../shared set skips, or fails
under EXTCAL_REQUIRE_REAL_DATA=1 (what .ci/run sets when ../shared/data exists)."""

from __future__ import annotations

import pytest
from real_data import REQUIRE_ENV, TAGSLAM_TEST4, shared_data


def test_tagslam_set_is_in_the_repository_with_its_licence():
    for name in ("LICENSE", "README.md", "tag_detections.bag.bz2", "reference.bag.bz2",
                 "cameras.yaml", "tagslam.yaml", "camera_poses.yaml"):  # fmt: skip
        assert (TAGSLAM_TEST4 / name).is_file(), name
    assert "Apache License" in (TAGSLAM_TEST4 / "LICENSE").read_text()
    size = sum(p.stat().st_size for p in TAGSLAM_TEST4.iterdir())
    assert 0.9e6 < size < 1.2e6  # about 1 MB: the budget for data inside the repository


def test_missing_shared_set_skips_with_the_reason(monkeypatch):
    monkeypatch.delenv(REQUIRE_ENV, raising=False)
    with pytest.raises(pytest.skip.Exception, match="no_such_set.*not found"):
        shared_data("no_such_set")


def test_missing_shared_set_fails_when_real_data_is_required(monkeypatch):
    monkeypatch.setenv(REQUIRE_ENV, "1")
    with pytest.raises(pytest.fail.Exception, match=f"no_such_set.*{REQUIRE_ENV}=1"):
        shared_data("no_such_set")
