"""SQLite store of posebit annotations (thesis §6.6).

One file holds everything a labelling campaign produces:

``answers(image, posebit, annotator, answer, seconds, timestamp)``
    one row per (image, posebit, annotator): ``answer`` is 1 (yes), 0 (no) or NULL
    (skipped: the annotator could not tell), ``seconds`` the time the annotator took for
    this question, ``timestamp`` the UTC time of the (last) answer in ISO 8601. Answering
    the same question again replaces the row (the annotator went back and changed it).
``images(name, added)``
    images offered for labelling (paths relative to the image folder, ``/`` separated).
``posebits(name, position, question, definition)``
    the posebits asked, in the order first registered (the CSV column order of
    :mod:`.export`); ``definition`` is the posebit as JSON.
``annotators(name, created)``
    everyone who logged in by name.

The database runs in WAL mode with ``synchronous=FULL``; every answer is committed in
its own ``BEGIN IMMEDIATE`` transaction on a fresh connection, so a server stopped
mid-way loses nothing, and concurrent writers (threads of one server, or two servers on
one file) serialise on SQLite's lock instead of corrupting the file (``busy_timeout``
30 s).
"""

from __future__ import annotations

import json
import math
import sqlite3
from collections.abc import Iterable, Sequence
from contextlib import closing, contextmanager
from dataclasses import asdict, dataclass
from datetime import datetime, timezone
from pathlib import Path

from ..errors import ConfigError, FormatError

SCHEMA_VERSION = 1
MAX_NAME = 64

_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta(key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS images(name TEXT PRIMARY KEY, added TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS posebits(
    name TEXT PRIMARY KEY, position INTEGER NOT NULL UNIQUE,
    question TEXT NOT NULL, definition TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS annotators(name TEXT PRIMARY KEY, created TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS answers(
    image TEXT NOT NULL REFERENCES images(name),
    posebit TEXT NOT NULL REFERENCES posebits(name),
    annotator TEXT NOT NULL REFERENCES annotators(name),
    answer INTEGER CHECK (answer IN (0, 1) OR answer IS NULL),
    seconds REAL NOT NULL CHECK (seconds >= 0),
    timestamp TEXT NOT NULL,
    PRIMARY KEY (image, posebit, annotator));
CREATE INDEX IF NOT EXISTS answers_by_annotator ON answers(annotator, image);
"""


@dataclass(frozen=True)
class Answer:
    """One stored answer.

    Attributes:
        image: image name (relative path).
        posebit: posebit name.
        annotator: annotator name.
        answer: ``True`` (yes), ``False`` (no) or ``None`` (skipped).
        seconds: time taken for the question (s).
        timestamp: UTC time of the answer, ISO 8601.
    """

    image: str
    posebit: str
    annotator: str
    answer: bool | None
    seconds: float
    timestamp: str


def _now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="milliseconds")


def check_annotator(name: str) -> str:
    """The annotator name stripped; :class:`ConfigError` unless 1–64 printable characters."""
    if not isinstance(name, str):
        raise ConfigError("annotator name must be a string")
    name = name.strip()
    if not 1 <= len(name) <= MAX_NAME or not name.isprintable():
        raise ConfigError(f"annotator name must be 1 to {MAX_NAME} printable characters")
    return name


class AnnotationStore:
    """The annotation database at ``path`` (created with its schema when missing).

    Every method opens its own short-lived connection, so one store may be shared by
    any number of threads.

    Args:
        path: the SQLite file.

    Raises:
        FormatError: the file exists but is not an annotation database of this version.
    """

    def __init__(self, path: str | Path):
        self.path = Path(path)
        try:
            with closing(self._connect()) as con:
                mode = con.execute("PRAGMA journal_mode=WAL").fetchone()[0]
                if str(mode).lower() != "wal":
                    raise FormatError(self.path, f"cannot switch the database to WAL mode ({mode})")
                with self._write(con):
                    for statement in filter(str.strip, _SCHEMA.split(";")):
                        con.execute(statement)
                    row = con.execute(
                        "SELECT value FROM meta WHERE key='schema_version'").fetchone()
                    if row is None:
                        con.execute("INSERT INTO meta VALUES ('schema_version', ?)",
                                    (str(SCHEMA_VERSION),))
                    elif row[0] != str(SCHEMA_VERSION):
                        raise FormatError(self.path, f"annotation schema version {row[0]}, "
                                                     f"this program reads {SCHEMA_VERSION}")
        except sqlite3.DatabaseError as e:
            raise FormatError(self.path, f"not an annotation database: {e}") from None

    # ------------------------------------------------------------------ plumbing
    def _connect(self) -> sqlite3.Connection:
        con = sqlite3.connect(self.path, timeout=30.0, isolation_level=None)
        con.execute("PRAGMA busy_timeout=30000")
        con.execute("PRAGMA synchronous=FULL")
        con.execute("PRAGMA foreign_keys=ON")
        return con

    @staticmethod
    @contextmanager
    def _write(con: sqlite3.Connection):
        """One ``BEGIN IMMEDIATE`` transaction: committed on success, rolled back on error."""
        con.execute("BEGIN IMMEDIATE")
        try:
            yield con
        except BaseException:
            con.execute("ROLLBACK")
            raise
        con.execute("COMMIT")

    def _read(self, sql: str, args: Sequence = ()) -> list[tuple]:
        with closing(self._connect()) as con:
            return con.execute(sql, tuple(args)).fetchall()

    # ------------------------------------------------------------------ registration
    def register_images(self, names: Iterable[str]) -> None:
        """Add image names (relative paths); known names are kept as they are."""
        now = _now()
        with closing(self._connect()) as con, self._write(con):
            con.executemany("INSERT OR IGNORE INTO images VALUES (?, ?)", [(n, now) for n in names])

    def register_posebits(self, posebits: Sequence) -> None:
        """Add :class:`~posenet_hybrid.posebits.definitions.Posebit` s after the known ones.

        A name already stored with another definition raises :class:`ConfigError` (its
        stored answers would mean something else).
        """
        with closing(self._connect()) as con, self._write(con):
            known = {n: d for n, d in con.execute("SELECT name, definition FROM posebits")}
            pos = con.execute("SELECT COALESCE(MAX(position) + 1, 0) FROM posebits").fetchone()[0]
            for p in posebits:
                definition = json.dumps(asdict(p), sort_keys=True)
                if p.name in known:
                    if json.loads(known[p.name]) != json.loads(definition):
                        raise ConfigError(
                            f"{self.path}: posebit {p.name!r} is stored with another definition "
                            f"({known[p.name]}); use a new name or another database")
                    continue
                con.execute("INSERT INTO posebits VALUES (?, ?, ?, ?)",
                            (p.name, pos, p.question, definition))
                known[p.name] = definition
                pos += 1

    def add_annotator(self, name: str) -> str:
        """Add an annotator (idempotent), returns its stripped name (:func:`check_annotator`)."""
        name = check_annotator(name)
        with closing(self._connect()) as con, self._write(con):
            con.execute("INSERT OR IGNORE INTO annotators VALUES (?, ?)", (name, _now()))
        return name

    # ------------------------------------------------------------------ answers
    def record(self, image: str, posebit: str, annotator: str, answer: bool | None,
               seconds: float) -> Answer:
        """Store (or replace) one answer in its own transaction.

        Args:
            image, posebit, annotator: registered names.
            answer: ``True`` yes, ``False`` no, ``None`` skipped.
            seconds: time taken (s), finite and ≥ 0.

        Raises:
            ConfigError: unknown image/posebit/annotator, or a bad answer or time.
        """
        if answer is not None and not isinstance(answer, bool):
            raise ConfigError(f"answer must be true, false or null, got {answer!r}")
        try:
            seconds = float(seconds)
        except (TypeError, ValueError):
            raise ConfigError(f"seconds must be a number, got {seconds!r}") from None
        if not math.isfinite(seconds) or seconds < 0:
            raise ConfigError(f"seconds must be finite and ≥ 0, got {seconds}")
        stamp = _now()
        value = None if answer is None else int(answer)
        try:
            with closing(self._connect()) as con, self._write(con):
                con.execute("INSERT OR REPLACE INTO answers VALUES (?, ?, ?, ?, ?, ?)",
                            (image, posebit, annotator, value, seconds, stamp))
        except sqlite3.IntegrityError:
            raise ConfigError(f"unknown image {image!r}, posebit {posebit!r} or annotator "
                              f"{annotator!r}") from None
        return Answer(image, posebit, annotator, answer, seconds, stamp)

    def answers(self, annotator: str | None = None, image: str | None = None) -> list[Answer]:
        """Stored answers, optionally of one annotator and/or one image, ordered by time."""
        where, args = [], []
        if annotator is not None:
            where.append("annotator = ?")
            args.append(annotator)
        if image is not None:
            where.append("image = ?")
            args.append(image)
        sql = "SELECT image, posebit, annotator, answer, seconds, timestamp FROM answers"
        if where:
            sql += " WHERE " + " AND ".join(where)
        rows = self._read(sql + " ORDER BY timestamp, image, posebit", args)
        return [Answer(i, p, a, None if v is None else bool(v), s, t) for i, p, a, v, s, t in rows]

    def answered(self, annotator: str, posebits: Sequence[str]) -> dict[str, int]:
        """Image name → number of the given posebits ``annotator`` answered (skips count)."""
        names = list(posebits)
        if not names:
            return {}
        marks = ",".join("?" * len(names))
        rows = self._read(f"SELECT image, COUNT(*) FROM answers WHERE annotator = ? AND posebit "
                          f"IN ({marks}) GROUP BY image", [annotator, *names])
        return dict(rows)

    def resume_index(self, annotator: str, images: Sequence[str], posebits: Sequence[str]) -> int:
        """Index into ``images`` of the first image with a question of ``posebits`` that
        ``annotator`` has not answered; ``len(images)`` when all are done."""
        done = self.answered(annotator, posebits)
        for i, name in enumerate(images):
            if done.get(name, 0) < len(posebits):
                return i
        return len(images)

    # ------------------------------------------------------------------ listings
    def images(self) -> list[str]:
        """Registered image names, sorted."""
        return [r[0] for r in self._read("SELECT name FROM images ORDER BY name")]

    def posebit_names(self) -> list[str]:
        """Registered posebit names in registration order."""
        return [r[0] for r in self._read("SELECT name FROM posebits ORDER BY position")]

    def annotators(self) -> list[str]:
        """Registered annotator names, sorted."""
        return [r[0] for r in self._read("SELECT name FROM annotators ORDER BY name")]

    def integrity_check(self) -> str:
        """SQLite's ``PRAGMA integrity_check`` result (``"ok"`` when sound)."""
        return self._read("PRAGMA integrity_check")[0][0]
