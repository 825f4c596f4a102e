"""Posebit annotation tool (thesis §6.6): people label images by answering yes/no questions.

"Annotating posebits in images [...] simplifies the task to answering simple yes/no
questions"; the thesis splits its 30 posebits "into 3 sets of 10 questions" and "the
interface questions and layout is also automatically generated from the list of
posebits" (20–40 s per image for untrained workers, against well over 5 minutes for
a 3D pose).

Modules:
    :mod:`.store`   SQLite store of the answers (WAL, one transaction per answer, resume).
    :mod:`.server`  the local web app (:func:`~.server.serve`; the command: ``posenet_hybrid.cli.annotate``).
    :mod:`.helpers` helper pictures: the body model in a pose where a posebit is true and
                    one where it is false.
    :mod:`.export`  majority merge of annotators into the trainer's CSV, agreement
                    statistics (percent agreement, Fleiss' kappa).

This module holds the two inputs of a campaign: :func:`load_posebits` (the posebit set)
and :func:`scan_images` (the image folder).
"""

from __future__ import annotations

import json
import re
from pathlib import Path

from ..errors import ConfigError, FormatError

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".gif", ".bmp", ".webp")
NAME_RE = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.\-]{0,99}$")
_FIELDS = ("name", "kind", "joints", "threshold", "greater", "direction", "question")


def load_posebits(spec: str | Path) -> list:
    """The posebit set named by ``spec``.

    ``spec`` is one of:

    * ``"thesis"``: :data:`~posenet_hybrid.posebits.definitions.THESIS_POOL` (30 posebits);
      ``"thesis:N"``: its first (best ranked) ``N``; ``"camera"``: the 9 camera-relative
      posebits (:data:`~posenet_hybrid.posebits.definitions.CAMERA_POOL`); ``"full"``: both (39);
    * ``"generated:N"`` or ``"generated:N:SEED"``: ``generate_pool(N, SEED)``;
    * a JSON file: a list (or ``{"posebits": [...]}``) whose entries are thesis posebit
      names or objects with the :class:`~posenet_hybrid.posebits.definitions.Posebit`
      fields ``kind``, ``joints`` and optionally ``threshold`` (0), ``greater`` (true),
      ``direction``, ``name`` and ``question`` (both generated when missing), e.g.
      ``{"kind": "relative", "joints": ["left_wrist", "neck"], "direction": "above"}``.

    Names must match ``[A-Za-z0-9_][A-Za-z0-9_.-]*`` (they become CSV columns) and be
    unique; joints must be joints of :func:`~posenet_hybrid.body.presets.thesis31`.

    Raises:
        FormatError: a bad JSON file (with the entry's index).
        ConfigError: an unknown named set.
    """
    from ..body.presets import thesis31
    from ..errors import ShapeError
    from ..posebits.definitions import (
        CAMERA_POOL,
        FULL_POOL,
        THESIS_POOL,
        Posebit,
        generate_pool,
        make_posebit,
    )

    text = str(spec)
    if text in ("camera", "full") and not Path(text).is_file():
        return list(CAMERA_POOL if text == "camera" else FULL_POOL)
    head, _, rest = text.partition(":")
    if head in ("thesis", "generated") and not Path(text).is_file():
        try:
            args = [int(a) for a in rest.split(":")] if rest else []
        except ValueError:
            raise ConfigError(f"bad posebit set {text!r}: expected thesis[:N] or "
                              "generated:N[:SEED]") from None
        if head == "thesis" and len(args) <= 1:
            n = args[0] if args else len(THESIS_POOL)
            if not 1 <= n <= len(THESIS_POOL):
                raise ConfigError(f"thesis:N needs 1 ≤ N ≤ {len(THESIS_POOL)}, got {n}")
            return list(THESIS_POOL[:n])
        if head == "generated" and len(args) in (1, 2) and args[0] >= 1:
            return generate_pool(args[0], args[1] if len(args) == 2 else 0)
        raise ConfigError(f"bad posebit set {text!r}: expected thesis[:N] or generated:N[:SEED]")
    path = Path(text)
    if not path.is_file():
        raise ConfigError(f"posebit set {text!r} is neither 'thesis', 'generated:N' nor a file")
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except UnicodeDecodeError:
        raise FormatError(path, "not UTF-8 text") from None
    except json.JSONDecodeError as e:
        raise FormatError(path, f"invalid JSON: {e.msg}", e.lineno) from None
    if isinstance(data, dict):
        data = data.get("posebits")
    if not isinstance(data, list) or not data:
        raise FormatError(path, "expected a non-empty list of posebits (or {\"posebits\": [...]})")
    pool = {p.name: p for p in FULL_POOL}
    joints = set(thesis31().joint_names)
    out: list[Posebit] = []
    for i, entry in enumerate(data):
        where = f"posebit {i}"
        if isinstance(entry, str):
            if entry not in pool:
                raise FormatError(path, f"{where}: {entry!r} is not a thesis or camera posebit name")
            out.append(pool[entry])
            continue
        if not isinstance(entry, dict):
            raise FormatError(path, f"{where}: expected a name or an object, got {entry!r}")
        unknown = sorted(set(entry) - set(_FIELDS))
        if unknown:
            raise FormatError(path, f"{where}: unknown field(s) {unknown}; known: {list(_FIELDS)}")
        js = entry.get("joints")
        if not isinstance(js, list) or not all(isinstance(j, str) for j in js):
            raise FormatError(path, f"{where}: 'joints' must be a list of joint names")
        bad = [j for j in js if j not in joints]
        if bad:
            raise FormatError(path, f"{where}: unknown joint(s) {bad} (thesis31 joints: "
                                    f"{', '.join(sorted(joints))})")
        threshold, greater = entry.get("threshold", 0.0), entry.get("greater", True)
        if not isinstance(threshold, int | float) or isinstance(threshold, bool):
            raise FormatError(path, f"{where}: 'threshold' must be a number")
        if not isinstance(greater, bool):
            raise FormatError(path, f"{where}: 'greater' must be true or false")
        for key in ("name", "question", "direction", "kind"):
            if key in entry and not isinstance(entry[key], str):
                raise FormatError(path, f"{where}: {key!r} must be a string")
        try:
            p = make_posebit(entry.get("kind", ""), js, threshold, greater,
                             entry.get("direction"), entry.get("name"))
        except ShapeError as e:
            raise FormatError(path, f"{where}: {e}") from None
        except (KeyError, IndexError):  # the wording needs a direction / enough joints
            raise FormatError(path, f"{where}: kind {entry.get('kind')!r} with joints {js} and "
                                    f"direction {entry.get('direction')!r} is not a posebit "
                                    "(relative: 2 joints and a direction; distance: 2 "
                                    "joints; angle: 2 or 3 joints)") from None
        if entry.get("question", "").strip():
            p = Posebit(p.name, p.kind, p.joints, p.threshold, p.greater, p.direction,
                        entry["question"].strip())
        out.append(p)
    names = [p.name for p in out]
    for i, n in enumerate(names):
        if not NAME_RE.match(n):
            raise FormatError(path, f"posebit {i}: name {n!r} must match {NAME_RE.pattern}")
        if n in names[:i]:
            raise FormatError(path, f"posebit {i}: duplicate name {n!r}")
    return out


def check_image(path: Path) -> str | None:
    """``None`` if the image at ``path`` decodes (Pillow, JPEGs at reduced scale), else why not."""
    from PIL import Image

    try:
        with Image.open(path) as im:
            im.draft("RGB", (64, 64))
            im.load()
            if im.width < 1 or im.height < 1:
                return "empty image"
    except Exception as e:  # noqa: BLE001 - every decoding failure makes the image unusable
        return f"{type(e).__name__}: {e}".replace(str(path), path.name)
    return None


def scan_images(root: str | Path) -> tuple[list[str], list[tuple[str, str]]]:
    """Images under ``root`` (recursively, hidden entries skipped), checked by decoding.

    Args:
        root: the image folder.

    Returns:
        ``(good, bad)``: sorted relative POSIX paths of the readable images with a suffix
        in :data:`IMAGE_SUFFIXES`, and ``(relative path, reason)`` of those that cannot be
        read or that resolve outside ``root`` (symbolic links).

    Raises:
        ConfigError: ``root`` is not a folder.
    """
    root = Path(root)
    if not root.is_dir():
        raise ConfigError(f"image folder {str(root)!r} not found")
    base = root.resolve()
    good, bad = [], []
    for p in sorted(root.rglob("*")):
        rel = p.relative_to(root)
        hidden = any(part.startswith(".") for part in rel.parts)
        if hidden or p.suffix.lower() not in IMAGE_SUFFIXES:
            continue
        name = rel.as_posix()
        real = p.resolve()
        if not real.is_relative_to(base):
            bad.append((name, "links outside the image folder"))
        elif not real.is_file():
            bad.append((name, "not a regular file"))
        elif (why := check_image(real)) is not None:
            bad.append((name, why))
        else:
            good.append(name)
    return good, bad
