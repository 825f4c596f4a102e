"""SQLite annotation store (§6.6): answers, resume, durability, concurrent writers."""

import sqlite3
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from posenet_hybrid.annotate.store import AnnotationStore, check_annotator
from posenet_hybrid.errors import ConfigError, FormatError
from posenet_hybrid.posebits.definitions import THESIS_POOL, make_posebit

BITS = list(THESIS_POOL[:4])
NAMES = [p.name for p in BITS]
IMAGES = [f"img{i:02d}.png" for i in range(6)]


@pytest.fixture
def store(tmp_path):
    s = AnnotationStore(tmp_path / "labels.sqlite")
    s.register_images(IMAGES)
    s.register_posebits(BITS)
    s.add_annotator("alice")
    s.add_annotator("bob")
    return s


def raw(path: Path, sql: str, args=()):
    con = sqlite3.connect(path)
    try:
        return con.execute(sql, args).fetchall()
    finally:
        con.close()


def test_schema_wal_and_rows(store):
    assert raw(store.path, "PRAGMA journal_mode")[0][0] == "wal"
    a = store.record("img00.png", NAMES[0], "alice", True, 2.5)
    store.record("img00.png", NAMES[1], "alice", None, 1.0)
    rows = raw(store.path, "SELECT image, posebit, annotator, answer, seconds, timestamp "
                           "FROM answers ORDER BY posebit")
    by_bit = {r[1]: r for r in rows}
    assert by_bit[NAMES[0]][:5] == ("img00.png", NAMES[0], "alice", 1, 2.5)
    assert by_bit[NAMES[1]][3] is None  # skip
    assert by_bit[NAMES[0]][5] == a.timestamp and a.timestamp.endswith("+00:00")
    assert store.annotators() == ["alice", "bob"]
    assert store.posebit_names() == NAMES
    assert store.images() == sorted(IMAGES)


def test_answer_is_replaced_not_duplicated(store):
    store.record("img01.png", NAMES[2], "bob", True, 3.0)
    store.record("img01.png", NAMES[2], "bob", False, 4.0)
    got = store.answers("bob")
    assert len(got) == 1 and got[0].answer is False and got[0].seconds == 4.0


@pytest.mark.parametrize("kwargs", [
    dict(image="nope.png"), dict(posebit="nope"), dict(annotator="carol"),
    dict(answer="yes"), dict(answer=1), dict(seconds=-1.0), dict(seconds=float("nan")),
    dict(seconds="soon"),
])
def test_bad_answers_raise(store, kwargs):
    args = dict(image="img00.png", posebit=NAMES[0], annotator="alice", answer=True, seconds=1.0)
    args.update(kwargs)
    with pytest.raises(ConfigError):
        store.record(**args)
    assert raw(store.path, "SELECT COUNT(*) FROM answers")[0][0] == 0


def test_resume_first_image_with_unanswered_questions(store):
    assert store.resume_index("alice", IMAGES, NAMES) == 0
    for n in NAMES:
        store.record("img00.png", n, "alice", True, 1.0)
    store.record("img01.png", NAMES[0], "alice", False, 1.0)
    assert store.resume_index("alice", IMAGES, NAMES) == 1
    for n in NAMES[1:]:
        store.record("img01.png", n, "alice", None, 1.0)  # skipped questions are answered
    assert store.resume_index("alice", IMAGES, NAMES) == 2
    # another annotator's answers do not move alice, and alice's do not move bob
    assert store.resume_index("bob", IMAGES, NAMES) == 0
    # only the asked posebits count: a subset already fully answered on image 2
    store.record("img02.png", NAMES[0], "alice", True, 1.0)
    assert store.resume_index("alice", IMAGES, NAMES[:1]) == 3
    for img in IMAGES[2:]:
        for n in NAMES:
            store.record(img, n, "alice", False, 0.5)
    assert store.resume_index("alice", IMAGES, NAMES) == len(IMAGES)


def test_reopen_keeps_answers_and_checks_definitions(store):
    store.record("img03.png", NAMES[3], "alice", True, 7.0)
    again = AnnotationStore(store.path)
    got = [(a.image, a.posebit, a.answer) for a in again.answers()]
    assert got == [("img03.png", NAMES[3], True)]
    again.register_posebits(BITS)  # the same definitions: fine
    changed = make_posebit("distance", ("left_wrist", "right_wrist"), 0.3, False, name=NAMES[0])
    with pytest.raises(ConfigError, match="another definition"):
        again.register_posebits([changed])
    extra = make_posebit("distance", ("left_wrist", "right_wrist"), 0.3, False, name="wrists_close")
    again.register_posebits([extra])
    assert again.posebit_names() == [*NAMES, "wrists_close"]


def test_killed_writer_loses_nothing(tmp_path):
    """A process killed (SIGKILL) right after answering: every answer it stored is there."""
    db = tmp_path / "kill.sqlite"
    s = AnnotationStore(db)
    s.register_images(IMAGES)
    s.register_posebits(BITS)
    s.add_annotator("alice")
    code = (
        "import os, sys\n"
        "from posenet_hybrid.annotate.store import AnnotationStore\n"
        f"s = AnnotationStore({str(db)!r})\n"
        f"for i, img in enumerate({IMAGES!r}):\n"
        f"    for n in {NAMES!r}:\n"
        "        s.record(img, n, 'alice', i % 2 == 0, 1.0)\n"
        "os.kill(os.getpid(), 9)\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], cwd=Path(__file__).resolve().parents[2],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == -9, proc.stderr
    got = AnnotationStore(db).answers("alice")
    assert len(got) == len(IMAGES) * len(NAMES)
    assert all(a.answer == (IMAGES.index(a.image) % 2 == 0) for a in got)
    assert AnnotationStore(db).integrity_check() == "ok"


@pytest.mark.parametrize("shared", [True, False])
def test_concurrent_threads(tmp_path, shared):
    """8 threads write 4 × 6 answers each (and fight over one shared key): no loss, no damage."""
    db = tmp_path / "threads.sqlite"
    first = AnnotationStore(db)
    first.register_images(IMAGES)
    first.register_posebits(BITS)
    names = [f"annotator{k}" for k in range(8)]
    errors = []
    barrier = threading.Barrier(len(names))

    def work(who):
        try:
            s = first if shared else AnnotationStore(db)
            s.add_annotator(who)
            barrier.wait()
            for img in IMAGES:
                for n in NAMES:
                    s.record(img, n, who, (hash((img, n, who)) & 1) == 1, 0.25)
                if who != "annotator0":  # everyone also overwrites one shared row
                    s.record("img00.png", NAMES[0], "annotator0", True, 0.1)
        except Exception as e:  # noqa: BLE001 - reported by the assertion below
            errors.append(e)

    threads = [threading.Thread(target=work, args=(w,)) for w in names]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=120)
    assert not errors
    assert first.integrity_check() == "ok"
    rows = raw(db, "SELECT annotator, COUNT(*) FROM answers GROUP BY annotator")
    assert dict(rows) == {w: len(IMAGES) * len(NAMES) for w in names}
    for a in first.answers():
        if (a.image, a.posebit, a.annotator) != ("img00.png", NAMES[0], "annotator0"):
            assert a.answer == ((hash((a.image, a.posebit, a.annotator)) & 1) == 1)


def test_not_a_database(tmp_path):
    bad = tmp_path / "x.sqlite"
    bad.write_bytes(b"this is not sqlite" * 100)
    with pytest.raises(FormatError, match="not an annotation database"):
        AnnotationStore(bad)


@pytest.mark.parametrize("name", ["", "   ", "a" * 65, "tab\tname", 42])
def test_bad_annotator_names(name):
    with pytest.raises(ConfigError):
        check_annotator(name)


def test_annotator_name_is_stripped():
    assert check_annotator("  Zoë Smith ") == "Zoë Smith"
