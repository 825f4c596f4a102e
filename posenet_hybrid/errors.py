"""The one error family of posenet_hybrid.

Every problem with data a user hands in raises a subclass of
:class:`PosenetError`, with a message that names the file, the field (or line)
and what was expected.
"""

from __future__ import annotations

from pathlib import Path


class PosenetError(Exception):
    """Base class of every error raised on purpose by posenet_hybrid."""


class FormatError(PosenetError, ValueError):
    """A file does not follow its format.

    Args:
        path: the offending file.
        message: what is wrong and what was expected.
        line: 1-based line number, when known.
    """

    def __init__(self, path: str | Path | None, message: str, line: int | None = None):
        self.path = None if path is None else Path(path)
        self.line = line
        where = "<input>" if path is None else str(path)
        if line is not None:
            where += f", line {line}"
        super().__init__(f"{where}: {message}")


class ShapeError(PosenetError, ValueError):
    """A tensor argument has the wrong shape, dtype or value range."""


class ConfigError(PosenetError, ValueError):
    """A configuration value is missing or invalid."""


class PosenetWarning(UserWarning):
    """Input that was usable only after a repair (e.g. quaternions renormalised); the message says what."""


def check_last_dims(name: str, tensor, dims: tuple[int, ...]) -> None:
    """Raise :class:`ShapeError` unless ``tensor.shape[-len(dims):] == dims``.

    Args:
        name: argument name used in the message.
        tensor: the tensor to check.
        dims: expected trailing dimensions, e.g. ``(3, 3)``.
    """
    shape = tuple(tensor.shape)
    if len(shape) < len(dims) or shape[len(shape) - len(dims):] != tuple(dims):
        expected = "(..., " + ", ".join(str(d) for d in dims) + ")"
        raise ShapeError(f"{name} must have shape {expected}, got {shape}")
