"""Shared test fixtures."""

import os
from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def mocap() -> Path:
    """The shared real mocap folder from ``POSENET_MOCAP_DIR``; the test is skipped without it."""
    d = os.environ.get("POSENET_MOCAP_DIR")
    if not d or not Path(d).is_dir():
        pytest.skip("real mocap data not available: set POSENET_MOCAP_DIR to the shared "
                    "data/mocap folder (e.g. ../shared/data/mocap)")
    return Path(d)
