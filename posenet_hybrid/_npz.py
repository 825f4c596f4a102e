"""Reading ``.npz`` archives from users without pickles and with one error type."""

from __future__ import annotations

import struct
import tokenize
import zipfile
import zlib
from pathlib import Path

import numpy as np
from numpy.lib.npyio import NpzFile

from .errors import FormatError

__all__ = ["load_npz"]

#: What numpy / zipfile / zlib raise on a damaged or hostile archive (bad CRC, bad
#: deflate stream, truncated member, absurd header shape, encrypted member, a ``.npy``
#: header that numpy's literal parser or tokenizer rejects, ...).
NPZ_ERRORS = (OSError, ValueError, EOFError, KeyError, TypeError, RuntimeError,
              NotImplementedError, MemoryError, OverflowError, RecursionError, SyntaxError,
              struct.error, zlib.error, zipfile.BadZipFile, tokenize.TokenError)


def load_npz(path: str | Path) -> dict[str, np.ndarray]:
    """All arrays of an ``.npz`` file, ``np.load(..., allow_pickle=False)``.

    Raises:
        FormatError: naming ``path`` when it is missing, not a zip archive, damaged,
            or holds object arrays (pickles are never loaded).
    """
    path = Path(path)
    if not path.is_file():
        raise FormatError(path, "missing file")
    try:
        z = np.load(path, allow_pickle=False)
        if not isinstance(z, NpzFile):
            raise FormatError(path, "expected an .npz archive, found a single .npy array")
        with z:
            return {k: z[k] for k in z.files}
    except NPZ_ERRORS as e:
        raise FormatError(path, f"not a readable .npz file ({type(e).__name__}: {e})") from None
