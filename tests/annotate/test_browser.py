"""End to end in headless Chromium: keyboard annotation, server restart, resume, export (§6.6).

Needs Debian's ``chromium`` and the ``playwright`` Python package (driven with
``executable_path``; ``playwright install`` is never run). The CI setup installs them:
``apt-get install -y chromium`` and ``pip install playwright``; without them this test
skips with the reason.
"""

import csv
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

import cv2
import numpy as np
import pytest

from posenet_hybrid.cli import main as cli_main
from posenet_hybrid.posebits.definitions import THESIS_POOL

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[2]
CHROMIUM = os.environ.get("POSENET_CHROMIUM") or shutil.which("chromium") or "/usr/bin/chromium"
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
        "--disable-background-networking", "--disable-component-update", "--disable-sync"]
HTML_QUESTION = '<img src=x onerror="window.__xss=1">Is the <b>head</b> up?'
KEYS = "ynsyynnsyn"  # answer pattern, cycled over the questions


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Server:
    """The real ``annotate`` command in a subprocess, stopped with SIGINT (Ctrl-C)."""

    def __init__(self, args, log: Path):
        self.log = log.open("a")
        self.proc = subprocess.Popen([sys.executable, "-m", "posenet_hybrid.cli",
                                      "annotate", *args], cwd=ROOT, stdout=self.log,
                                     stderr=subprocess.STDOUT)

    def wait_ready(self, url: str, timeout: float = 180.0) -> None:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            assert self.proc.poll() is None, "the annotation server exited while starting"
            try:
                with urllib.request.urlopen(url + "api/config", timeout=5) as r:
                    if r.status == 200:
                        return
            except OSError:
                time.sleep(0.3)
        raise AssertionError("the annotation server did not start")

    def stop(self) -> None:
        self.proc.send_signal(signal.SIGINT)
        assert self.proc.wait(timeout=60) == 0
        self.log.close()

    def kill(self) -> None:
        """Teardown after a failure: end this test's own server process."""
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(timeout=60)
        self.log.close()


@pytest.fixture
def started():
    servers = []
    yield servers
    for s in servers:
        s.kill()


@pytest.fixture
def browser():
    pw = pytest.importorskip("playwright.sync_api", reason="the playwright package is not "
                             "installed (pip install playwright)")
    if not Path(CHROMIUM).is_file():
        pytest.skip(f"no Chromium at {CHROMIUM} (apt-get install -y chromium)")
    with pw.sync_playwright() as p, tempfile.TemporaryDirectory() as profile:
        try:
            ctx = p.chromium.launch_persistent_context(profile, executable_path=CHROMIUM,
                                                       headless=True, args=ARGS)
        except Exception as e:  # noqa: BLE001 - a browser that cannot start is unavailable
            pytest.skip(f"Chromium at {CHROMIUM} does not start: {e}")
        yield ctx
        ctx.close()


def answer_page(page, start: int, n: int) -> list[str]:
    """Answer the ``n`` questions of the shown page by keyboard; returns the words given."""
    words = []
    for k in range(n):
        key = KEYS[(start + k) % len(KEYS)]
        page.keyboard.press(key)
        words.append({"y": "yes", "n": "no", "s": "skip"}[key])
    items = page.locator("#questions li")
    for k in range(n):
        assert f"answered-{words[k]}" in items.nth(k).get_attribute("class")
    return words


def test_keyboard_annotation_restart_resume_export(browser, started, tmp_path):
    images = tmp_path / "images"
    images.mkdir()
    names = [f"im{i}.png" for i in range(5)]
    for i, n in enumerate(names):
        cv2.imwrite(str(images / n), np.full((64, 48, 3), 40 * i, np.uint8))
    (images / "bad.jpg").write_bytes(b"not a jpeg")
    bits = [p.name for p in THESIS_POOL[:20]]
    spec = [*bits, {"kind": "distance", "joints": ["head", "neck"], "greater": True,
                    "threshold": 0.01, "name": "head_up", "question": HTML_QUESTION}]
    set_file = tmp_path / "set.json"
    set_file.write_text(json.dumps(spec))
    columns = [*bits, "head_up"]  # 21 questions: pages of 10, 10, 1
    db = tmp_path / "labels.sqlite"
    port = free_port()
    url = f"http://127.0.0.1:{port}/"
    args = ["--images", str(images), "--posebits", str(set_file), "--db", str(db), "--port",
            str(port), "--helpers-dir", str(tmp_path / "helpers"), "--helper-poses", "200"]
    log = tmp_path / "server.log"
    server = Server(args, log)
    started.append(server)
    server.wait_ready(url)

    page = browser.new_page()
    errors = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(url)
    page.wait_for_selector("#login:not([hidden])")
    assert "1 unreadable image(s) skipped" in page.inner_text("#notices")
    page.fill("#name", "tester")
    page.keyboard.press("Enter")
    page.wait_for_selector("#work:not([hidden])")
    given = {}
    pages = [columns[:10], columns[10:20], columns[20:]]
    for i in range(3):
        page.wait_for_selector(f"body[data-index='{i}']")
        assert page.inner_text("#image-name") == names[i]
        for k, cols in enumerate(pages):
            page.wait_for_selector(f"body[data-page='{k}']")
            texts = page.locator("#questions .qtext").all_inner_texts()
            assert [t.split("  ")[0] for t in texts] == [
                HTML_QUESTION if c == "head_up" else THESIS_POOL[bits.index(c)].question
                for c in cols]
            words = answer_page(page, i * 21 + k * 10, len(cols))
            given.update({(names[i], c): w for c, w in zip(cols, words, strict=True)})
            if i == 1 and k == 1:  # back one page and forward again, with b and Enter
                page.keyboard.press("b")
                page.wait_for_selector("body[data-page='0']")
                assert page.locator("#questions li.answered-yes").count() > 0
                page.keyboard.press("Enter")
                page.wait_for_selector("body[data-page='1']")
            page.keyboard.press("ArrowRight")
    # image 4 (index 3): its first page only
    page.wait_for_selector("body[data-index='3']")
    words = answer_page(page, 3 * 21, 10)
    given.update({(names[3], c): w for c, w in zip(pages[0], words, strict=True)})
    page.wait_for_selector("#save-status[data-pending='0']")
    assert page.evaluate("window.__xss") is None  # the HTML in the question stayed text
    assert page.locator("#questions img").count() == 0
    helper = page.get_attribute("#helper-yes", "src")
    assert helper and helper.startswith("/helpers/")

    # stop the server; an answer given meanwhile waits and is saved after the restart
    server.stop()
    page.keyboard.press("ArrowRight")  # to page 2 of image index 3 (no server needed)
    page.wait_for_selector("body[data-page='1']")
    page.keyboard.press("y")
    given[(names[3], pages[1][0])] = "yes"
    page.wait_for_selector("#save-status.error", timeout=20000)
    assert "unreachable" in page.inner_text("#save-status")
    server = Server(args, log)
    started.append(server)
    server.wait_ready(url)
    page.wait_for_selector("#save-status[data-pending='0']:not(.error)", timeout=30000)

    # resume: a fresh load goes to the first image with unanswered questions, first such page
    page.reload()
    page.wait_for_selector("#work:not([hidden])")
    page.wait_for_selector("body[data-index='3']")
    assert page.inner_text("#image-name") == names[3]
    assert page.evaluate("document.body.dataset.page") == "1"
    assert page.evaluate("document.body.dataset.current") == pages[1][1]
    server.stop()
    assert not errors

    out = tmp_path / "labels.csv"
    assert cli_main(["annotate", "export", "--db", str(db), "--out", str(out), "--quiet"]) == 0
    with out.open(newline="") as fh:
        rows = list(csv.reader(fh))
    assert rows[0] == ["image", *columns]
    value = {"yes": "1", "no": "0", "skip": ""}
    expect = [[n, *(value[given[(n, c)]] if (n, c) in given else "" for c in columns)]
              for n in names[:4]]
    assert rows[1:] == expect
    stats = json.loads((tmp_path / "labels.agreement.json").read_text())
    assert stats["annotators"] == ["tester"]
    assert stats["seconds_per_image"]["tester"]["images"] == 3
