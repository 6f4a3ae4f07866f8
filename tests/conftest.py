"""Shared fixtures: paths to the real frames in ../shared/data/real."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def shared_real_dir() -> Path:
    """Folder of the real frames: $STARTRACK_SHARED_DATA, or ../shared/data/real beside the repo."""
    env = os.environ.get("STARTRACK_SHARED_DATA")
    if env:
        return Path(env)
    return REPO.parent / "shared" / "data" / "real"


@pytest.fixture(scope="session")
def real_dir() -> Path:
    d = shared_real_dir()
    if not (d / "tetra3_2019-07-29T204726_Alt40_Azi-45_Try1.tiff").exists():
        pytest.skip(f"real frames not found in {d} (set STARTRACK_SHARED_DATA or place ../shared beside the repo)")
    return d


@pytest.fixture(scope="session", autouse=True)
def isolated_cache_dir(tmp_path_factory):
    """Pattern databases built by the tests go to a temporary folder, never the user's cache."""
    mp = pytest.MonkeyPatch()
    mp.setenv("STARTRACK_CACHE_DIR", str(tmp_path_factory.mktemp("startrack-cache")))
    yield
    mp.undo()
