"""Paths built from names that come from inside files (image names, sequence names, cache indices).

Such a name is data, not a trusted path: ``safe_join`` refuses anything that would
leave the intended folder (absolute paths, ``..``, drive letters, backslashes,
NUL bytes, or a symbolic link inside the folder that points out of it).
"""

from __future__ import annotations

from pathlib import Path, PurePosixPath, PureWindowsPath

from .errors import FormatError

__all__ = ["safe_join"]


def safe_join(root: str | Path, name: str | Path, *, source: str | Path | None = None,
              line: int | None = None, field: str = "name") -> Path:
    """``root / name``, checked to stay inside ``root``.

    Args:
        root: the folder the name must stay in (need not exist yet).
        name: a relative path with ``/`` separators, e.g. ``"images/000001.png"``.
        source: the file the name was read from (named in the error).
        line: 1-based line of ``source`` holding the name, if known.
        field: what the name is (``"image"``, ``"file"``, ...), for the message.

    Returns:
        ``Path(root) / name`` (not resolved).

    Raises:
        FormatError: ``name`` is empty, absolute, contains ``..``, a backslash, a
            drive letter or a NUL byte, or resolves (through a symbolic link) outside
            ``root``. The message names ``source``/``line`` and the offending value.
    """
    text = str(name)

    def bad(why: str) -> FormatError:
        return FormatError(source, f"{field} {text!r} {why}; expected a relative path inside "
                                   f"{str(root)!r}", line)

    if not text or not text.strip():
        raise bad("is empty")
    if "\x00" in text:
        raise bad("contains a NUL byte")
    if "\\" in text or PureWindowsPath(text).drive:
        raise bad("contains a backslash or a drive letter")
    rel = PurePosixPath(text)
    if rel.is_absolute():
        raise bad("is an absolute path")
    if ".." in rel.parts:
        raise bad("contains '..'")
    root = Path(root)
    out = root / rel
    base = root.resolve()
    if not out.resolve().is_relative_to(base):
        raise bad("points outside the folder (symbolic link)")
    return out
