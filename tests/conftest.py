"""Shared test fixtures."""

import contextlib
import os
import shutil
import tempfile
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


CHROMIUM = os.environ.get("POSENET_CHROMIUM") or shutil.which("chromium") or "/usr/bin/chromium"


@pytest.fixture
def launch_chromium():
    """``launch(args) -> context manager`` of a headless Chromium context (playwright), one temporary
    profile each; skips with a reason when playwright or a startable Chromium is missing."""

    @contextlib.contextmanager
    def launch(args):
        pw = pytest.importorskip("playwright.sync_api", reason="the playwright package is not "
                                 "installed (pip install playwright)")
        if not Path(CHROMIUM).is_file():
            pytest.skip(f"no Chromium at {CHROMIUM} (apt-get install -y chromium)")
        with pw.sync_playwright() as p, tempfile.TemporaryDirectory() as profile:
            try:
                ctx = p.chromium.launch_persistent_context(profile, executable_path=CHROMIUM,
                                                           headless=True, args=args)
            except Exception as e:  # noqa: BLE001 - a browser that cannot start is unavailable
                pytest.skip(f"Chromium at {CHROMIUM} does not start: {e}")
            try:
                yield ctx
            finally:
                ctx.close()

    return launch
