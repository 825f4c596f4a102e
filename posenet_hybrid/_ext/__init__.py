"""Compiled CPU ops of posenet_hybrid: C++ sources built on first use and cached.

Each op lives in a ``.cpp`` file beside this module that registers it with
``torch.library`` in the ``posenet_hybrid`` namespace (``TORCH_LIBRARY_FRAGMENT``,
so that several files can add ops). :func:`load` builds the file once with
``torch.utils.cpp_extension.load`` (``ninja`` and a C++ compiler; the ``ninja``
PyPI package is a dependency) into a cache folder keyed by the source's hash,
the torch version and the flags, loads it, and returns the op. A later process
finds the build and loads it in well under a second; the first build takes
~30–60 s.

Where no compiler is found or the build fails, :func:`load` returns ``None``
and says so once in a one-line :class:`~posenet_hybrid.errors.PosenetWarning`;
callers then run their eager torch path (the reference).

Environment:
    ``POSENET_HYBRID_EXT=0``: never build or load compiled ops (eager everywhere).
    ``POSENET_HYBRID_EXT_DIR``: the cache folder (default
    ``$TORCH_EXTENSIONS_DIR/posenet_hybrid`` if that is set, else
    ``$XDG_CACHE_HOME/posenet_hybrid/ext`` or ``~/.cache/posenet_hybrid/ext``).
"""

from __future__ import annotations

import contextlib
import hashlib
import logging
import os
import platform
import shutil
import sys
import threading
import time
import warnings
from collections.abc import Callable
from pathlib import Path

import torch

from ..errors import PosenetWarning

__all__ = ["OPS", "load", "load_error", "cache_dir"]

log = logging.getLogger(__name__)

#: source file and registered op name of each compiled op
OPS: dict[str, tuple[str, str]] = {
    "silhouette_cost": ("silhouette_cost.cpp", "silhouette_terms"),
}



def _cpu_flags() -> set[str]:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("flags"):
                return set(line.split(":", 1)[1].split())
    except OSError:
        pass
    return set()


#: compiler flags; AVX2 + FMA (vector gathers) where this CPU has them, else the generic build
CFLAGS = ["-O3", "-fno-math-errno"] + (
    ["-mavx2", "-mfma"] if {"avx2", "fma"} <= _cpu_flags() else [])
_STALE_LOCK_S = 900.0            # a build lock older than this was left by a killed build

_loaded: dict[str, Callable | None] = {}
_errors: dict[str, str] = {}
_lock = threading.Lock()                # one build per op and process, whichever thread asks


def cache_dir() -> Path:
    """Root folder of the cached builds (see the module docstring)."""
    if os.environ.get("POSENET_HYBRID_EXT_DIR"):
        return Path(os.environ["POSENET_HYBRID_EXT_DIR"])
    if os.environ.get("TORCH_EXTENSIONS_DIR"):
        return Path(os.environ["TORCH_EXTENSIONS_DIR"]) / "posenet_hybrid"
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "posenet_hybrid" / "ext"


def _tag(source: Path) -> str:
    h = hashlib.sha1(source.read_bytes())
    for part in (torch.__version__, sys.version, platform.machine(), " ".join(CFLAGS),
                 os.environ.get("CXX", "c++")):
        h.update(part.encode())
    return h.hexdigest()[:12]


@contextlib.contextmanager
def _ninja_on_path():
    """Put the ``ninja`` PyPI package's binary on ``PATH`` while building, if none is there
    (a venv's ``bin`` is not on ``PATH`` when its python is run directly)."""
    old = os.environ.get("PATH", "")
    if shutil.which("ninja") is None:
        try:
            import ninja  # noqa: PLC0415
            os.environ["PATH"] = ninja.BIN_DIR + os.pathsep + old
        except ImportError:
            pass
    try:
        yield
    finally:
        os.environ["PATH"] = old


def _registered(op_name: str) -> Callable | None:
    """The op if a library that defines it is already loaded in this process."""
    ns = torch.ops.posenet_hybrid
    return getattr(ns, op_name) if hasattr(ns, op_name) else None


def _build(name: str) -> Callable:
    source_name, op_name = OPS[name]
    if (op := _registered(op_name)) is not None:                  # loaded some other way
        return op
    source = Path(__file__).with_name(source_name)
    cxx = os.environ.get("CXX", "c++")
    if shutil.which(cxx) is None:
        raise RuntimeError(f"no C++ compiler ({cxx!r} not found)")
    from torch.utils import cpp_extension  # noqa: PLC0415 (slow import)

    tag = _tag(source)
    build = cache_dir() / f"{name}_{tag}"
    build.mkdir(parents=True, exist_ok=True)
    lock = build / "lock"
    if lock.exists() and time.time() - lock.stat().st_mtime > _STALE_LOCK_S:
        lock.unlink(missing_ok=True)
    with _ninja_on_path():
        if not cpp_extension.is_ninja_available():
            raise RuntimeError("ninja not found (pip install ninja)")
        t0 = time.perf_counter()
        if not any(build.glob("*.so")):
            print(f"posenet_hybrid: building the compiled {name} op (first use, about a minute; "
                  f"cached in {build})", file=sys.stderr, flush=True)
        cpp_extension.load(f"posenet_hybrid_{name}_{tag}", [str(source)], extra_cflags=CFLAGS,
                           build_directory=str(build), is_python_module=False, verbose=False)
    log.info("posenet_hybrid._ext: %s ready in %.1f s (%s)", name, time.perf_counter() - t0, build)
    return getattr(torch.ops.posenet_hybrid, op_name)


def load(name: str) -> Callable | None:
    """The compiled op ``name`` (a key of :data:`OPS`), built and loaded on first use, or ``None``.

    ``None`` when ``POSENET_HYBRID_EXT=0`` or when the build fails (no compiler or
    ``ninja``, a compile error): a one-line :class:`~posenet_hybrid.errors.PosenetWarning`
    says so once per process and :func:`load_error` gives the reason. The result is cached
    for the process.
    """
    if name not in OPS:
        raise KeyError(f"unknown compiled op {name!r}; known: {', '.join(OPS)}")
    if name in _loaded:
        return _loaded[name]
    with _lock:
        if name not in _loaded:
            _loaded[name] = _load_once(name)
    return _loaded[name]


def _load_once(name: str) -> Callable | None:
    if os.environ.get("POSENET_HYBRID_EXT", "1").strip().lower() in ("0", "off", "false", "no"):
        _errors[name] = "disabled by POSENET_HYBRID_EXT"
        log.info("posenet_hybrid._ext: %s disabled by POSENET_HYBRID_EXT; eager torch path", name)
        return None
    try:
        op = _build(name)
    except Exception as e:                                        # noqa: BLE001 (any build failure)
        lines = [ln.strip() for ln in str(e).splitlines() if ln.strip()]
        reason = f"{type(e).__name__}: {lines[0] if lines else ''}"[:300]
        _errors[name] = reason
        warnings.warn(f"posenet_hybrid: compiled {name} unavailable ({reason}); "
                      "running the eager torch path", PosenetWarning, stacklevel=3)
        op = None
    return op


def load_error(name: str) -> str | None:
    """Why :func:`load` returned ``None`` for ``name`` (``None`` if it did not, or was not called)."""
    return _errors.get(name)
