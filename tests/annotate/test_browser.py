"""End to end in headless Chromium: keyboard annotation, server restart, resume, export (§6.6).

Needs Debian's ``chromium`` and the ``playwright`` Python package (driven with
``executable_path``; ``playwright install`` is never run). The CI setup installs them:
``apt-get install -y chromium`` and ``pip install playwright``; without them this test
skips with the reason.
"""

import csv
import json
import signal
import socket
import subprocess
import sys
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
def browser(launch_chromium):
    with launch_chromium(ARGS) as ctx:
        yield ctx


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
    # the offline warning is visible: the id's grey does not override .error's colours
    look = page.evaluate("(() => { const s = getComputedStyle(document.getElementById('save-status'));"
                         " return [s.color, s.backgroundColor]; })()")
    assert look == ["rgb(255, 255, 255)", "rgb(179, 38, 30)"]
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
    assert rows[0] == ["image", "annotators", *columns]
    value = {"yes": "1", "no": "0", "skip": ""}
    expect = [[n, "1", *(value[given[(n, c)]] if (n, c) in given else "" for c in columns)]
              for n in names[:4]]
    assert rows[1:] == expect
    stats = json.loads((tmp_path / "labels.agreement.json").read_text())
    assert stats["annotators"] == ["tester"]
    assert stats["seconds_per_image"]["tester"]["images"] == 3


def start(started, tmp_path, images, bits, extra=()):
    """The ``annotate`` command on ``images`` with the posebit set ``bits``; returns its URL."""
    set_file = tmp_path / "set.json"
    set_file.write_text(json.dumps(bits))
    port = free_port()
    url = f"http://127.0.0.1:{port}/"
    server = Server(["--images", str(images), "--posebits", str(set_file), "--db",
                     str(tmp_path / "labels.sqlite"), "--port", str(port), *extra],
                    tmp_path / "server.log")
    started.append(server)
    server.wait_ready(url)
    return url


def image_folder(tmp_path, n, size=(128, 64)):
    images = tmp_path / "images"
    images.mkdir()
    rng = np.random.default_rng(0)
    names = [f"im{i}.png" for i in range(n)]
    for name in names:
        cv2.imwrite(str(images / name), rng.integers(0, 255, (*size, 3), dtype=np.uint8))
    return images, names


def test_gaps_are_warned_counted_and_linked(browser, started, tmp_path):
    """Enter never moves past unanswered questions silently; the end screen counts the gaps
    (from the server) and links to the first one; small crops zoom; 800 px keeps the helpers
    beside the questions."""
    images, names = image_folder(tmp_path, 3)
    bits = [p.name for p in THESIS_POOL[:12]]                     # pages of 10 and 2
    url = start(started, tmp_path, images, bits,
                ["--helpers-dir", str(tmp_path / "helpers"), "--helper-poses", "200"])
    page = browser.new_page()
    errors = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.set_viewport_size({"width": 800, "height": 900})
    page.goto(url)
    page.fill("#name", "gaps")
    page.keyboard.press("Enter")
    page.wait_for_selector("body[data-index='0'][data-page='0']")

    # the layout holds at 800 px: image | questions | helpers side by side, helpers sharp
    boxes = {k: page.locator(k).bounding_box() for k in ("#image-pane", "#question-pane",
                                                        "#helper-pane")}
    assert boxes["#image-pane"]["x"] + boxes["#image-pane"]["width"] <= boxes["#question-pane"]["x"]
    assert boxes["#question-pane"]["x"] + boxes["#question-pane"]["width"] <= boxes["#helper-pane"]["x"]
    assert boxes["#helper-pane"]["x"] + boxes["#helper-pane"]["width"] <= 800
    page.wait_for_function("document.getElementById('helper-yes').naturalWidth > 0")
    shown = page.evaluate("document.getElementById('helper-yes').getBoundingClientRect().width")
    assert shown <= page.evaluate("document.getElementById('helper-yes').naturalWidth")
    assert "from straight" in page.inner_text("#helper-pane") or "cm" in page.inner_text("#helper-pane")
    # the 64×128 crop is shown upscaled with hard pixel edges; a click enlarges it
    img = page.locator("#image")
    page.wait_for_function("document.getElementById('image').naturalWidth === 64")
    assert img.bounding_box()["width"] > 64
    assert page.evaluate("getComputedStyle(document.getElementById('image')).imageRendering") == "pixelated"
    img.click()
    page.wait_for_selector("#zoom:not([hidden])")
    assert page.locator("#zoom-image").bounding_box()["height"] > 0.8 * 900
    page.keyboard.press("Escape")
    page.wait_for_selector("#zoom", state="hidden")

    # page 1 of image 1: two answers, then Enter warns and selects the first gap instead
    page.keyboard.press("y")
    page.keyboard.press("n")
    page.keyboard.press("Enter")
    page.wait_for_selector("#gap-warning:not([hidden])")
    assert "8 unanswered questions" in page.inner_text("#gap-warning")
    assert page.evaluate("document.body.dataset.page") == "0"
    assert page.evaluate("document.body.dataset.current") == bits[2]
    page.keyboard.press("Enter")                                   # again: leave them
    page.wait_for_selector("body[data-page='1']")
    assert page.locator("#gap-warning").is_hidden()
    # page 2 complete; leaving the image warns about page 1's gaps
    page.keyboard.press("y")
    page.keyboard.press("y")
    page.keyboard.press("Enter")
    page.wait_for_selector("#gap-warning:not([hidden])")
    assert "This image still has 8 unanswered questions (3, 4, 5" in page.inner_text("#gap-warning")
    page.keyboard.press("Enter")
    page.wait_for_selector("body[data-index='1'][data-page='0']")
    # images 2 and 3 answered completely: no warnings on the way
    for i in (1, 2):
        for _ in range(2):
            for _ in range(10 if page.evaluate("document.body.dataset.page") == "0" else 2):
                page.keyboard.press("s")
            page.keyboard.press("Enter")
            assert page.locator("#gap-warning").is_hidden()
        if i == 1:
            page.wait_for_selector("body[data-index='2'][data-page='0']")
    page.wait_for_selector("#done:not([hidden])")
    page.wait_for_selector("#save-status[data-pending='0']", state="attached")
    # the end screen counts what the server still lacks and links to it
    page.wait_for_selector("body[data-unanswered='8']")
    assert "unanswered" in page.inner_text("#done-title")
    assert "8 questions on 1 image still have no answer" in page.inner_text("#done-gaps")
    page.click("#first-gap")
    page.wait_for_selector("body[data-index='0'][data-page='0']")
    assert page.evaluate("document.body.dataset.current") == bits[2]
    for _ in range(8):
        page.keyboard.press("y")
    page.keyboard.press("Enter")
    page.wait_for_selector("body[data-page='1']")
    page.keyboard.press("Enter")
    page.wait_for_selector("body[data-index='1']")
    page.evaluate("loadImage(3)")
    page.wait_for_selector("#done:not([hidden])")
    page.wait_for_selector("body[data-unanswered='0']")
    assert page.inner_text("#done-title") == "All 3 images are annotated — thank you!"
    assert page.locator("#first-gap").is_hidden()
    assert not errors


def test_retrieval_keeps_the_query_and_clears_stale_results(browser, started, tmp_path):
    from posenet_hybrid.annotate.store import AnnotationStore

    images, names = image_folder(tmp_path, 6)
    bits = [p.name for p in THESIS_POOL[:4]]
    store = AnnotationStore(tmp_path / "labels.sqlite")
    store.register_posebits([p for p in THESIS_POOL[:4]])
    store.register_images(names)
    store.add_annotator("a")
    answers = {0: (1, 1, 0, 0), 1: (1, 1, 0, 1), 2: (1, 1, 1, 1), 3: (1, 0, 0, 0), 4: (1, 1, 0, 0),
               5: (0, 0, 0, 0)}
    for i, row in answers.items():
        for b, v in zip(bits, row, strict=True):
            store.record(names[i], b, "a", bool(v), 1.0)
    url = start(started, tmp_path, images, bits, ["--no-helpers"])
    page = browser.new_page()
    errors = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    query = bits[:2]                                              # posebyte over 2 questions
    page.goto(f"{url}retrieval?image=0&bits={','.join(query)}")
    page.wait_for_selector("body[data-state='done']")
    assert "Posebyte:" in page.inner_text("body")                 # explained on the page
    rows = page.locator("#query-bits tbody tr").all_inner_texts()
    assert rows[0].split("\t") == [THESIS_POOL[0].question, "yes"]
    matches = page.locator("#matches a.match")
    assert sorted(matches.evaluate_all("l => l.map(a => a.dataset.image)")) == sorted(
        names[i] for i in (1, 2, 4))                              # 11 on the first two bits
    # a clicked match keeps the query's posebits
    page.locator("#matches a.match[data-image='im2.png']").click()
    page.wait_for_url("**/retrieval?image=2*")
    page.wait_for_selector("body[data-state='done']")
    chosen = page.evaluate("[...document.querySelectorAll('#bits input:checked')].map(c => c.value)")
    assert chosen == query
    assert page.input_value("#image-select") == "2"
    assert sorted(matches.evaluate_all("l => l.map(a => a.dataset.image)")) == sorted(
        names[i] for i in (0, 1, 4))
    # one trigger: a posebit ticked searches at once (no button), with the new posebyte
    page.locator("summary").click()
    page.locator(f"#bits input[value='{bits[2]}']").check()
    page.wait_for_selector("body[data-state='done']")
    assert sorted(matches.evaluate_all("l => l.map(a => a.dataset.image)")) == []  # 111 alone
    assert page.locator("#query button[type='submit']").count() == 0
    # an invalid selection clears the old results: the message never sits above stale ones
    page.click("#no-bits")
    page.wait_for_selector("body[data-state='invalid']")
    assert page.inner_text("#error") == "Choose at least one posebit."
    assert page.locator("#result").is_hidden() and matches.count() == 0
    page.click("#all-bits")
    page.wait_for_selector("body[data-state='done']")
    assert page.locator("#result").is_visible() and page.inner_text("#error") == ""
    assert not errors
