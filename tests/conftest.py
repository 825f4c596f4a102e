"""Shared test fixtures."""

import contextlib
import os
import shutil
import tempfile
from pathlib import Path

import pytest


def _compiled_op(name: str):
    """The compiled kernel ``name`` of ``posenet_hybrid._ext``, built once: a skip (with the
    reason) only where no C++ compiler exists; where one exists the kernel must build."""
    from posenet_hybrid import _ext

    if shutil.which("c++") is None and shutil.which("g++") is None:
        pytest.skip(f"no C++ compiler: the compiled {name} kernel cannot be built here "
                    "(the eager path is tested)")
    ops = _ext.load(name)
    assert ops is not None, f"the compiled {name} kernel did not build: {_ext.load_error(name)}"
    return ops


@pytest.fixture(scope="session")
def compiled_op():
    """``compiled_op(name)``: the kernel ``name`` (:func:`_compiled_op`)."""
    return _compiled_op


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
