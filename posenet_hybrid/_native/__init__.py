"""Compiled CPU kernels: C++ ops registered with ``torch.library``, built on first use.

Each kernel file ``<name>.cpp`` in this folder registers its ops in the
``torch.ops.posenet_hybrid_<name>`` namespace. :func:`load` builds it with
``torch.utils.cpp_extension.load`` the first time it is asked for (cached by
torch under ``$TORCH_EXTENSIONS_DIR``, default ``~/.cache/torch_extensions``,
and rebuilt only when the source changes) and returns the op namespace, or
``None`` — after one line on stderr saying that the eager torch path runs — when
no compiler is there or the build fails. The eager torch code stays the
reference: callers fall back to it whenever :func:`load` returns ``None``, when
the inputs need autograd, and inside :func:`disabled`.

Environment: ``POSENET_NATIVE=0`` turns the compiled kernels off for the process.
"""

from __future__ import annotations

import contextlib
import os
import sys
import threading
from pathlib import Path

import torch

__all__ = ["disabled", "enabled", "load"]

_DIR = Path(__file__).resolve().parent
_loaded: dict[str, object] = {}
_lock = threading.Lock()
_state = threading.local()
# -O3 but no -ffast-math for the kernels that follow the eager formulas step by step (FK:
# the same rounding up to association). The sampler's block loops need glibc's vector
# math (libmvec), which GCC only uses under -ffast-math; it is given at compile time only
# (not at link time, so crtfastmath's flush-to-zero is not switched on for the process).
_CFLAGS = ["-O3", "-fno-math-errno"]
_EXTRA_CFLAGS = {"vmf": ["-ffast-math"]}


def _isa_flags() -> list[str]:
    """``-mavx2 -mfma`` (and AVX-512 on 256-bit vectors) where the running CPU has them, by
    torch's own dispatch test."""
    try:
        cap = torch.backends.cpu.get_cpu_capability()
    except Exception:  # very old torch: stay generic
        return []
    if cap == "AVX512":   # its 64-bit integer multiplies and conversions, on 256-bit vectors
        return ["-mavx2", "-mfma", "-mavx512f", "-mavx512dq", "-mavx512vl", "-mavx512bw",
                "-mprefer-vector-width=256"]
    return ["-mavx2", "-mfma"] if cap == "AVX2" else []


def enabled() -> bool:
    """Whether compiled kernels may be used now (not ``POSENET_NATIVE=0``, not in :func:`disabled`)."""
    return os.environ.get("POSENET_NATIVE", "1") != "0" and not getattr(_state, "off", False)


@contextlib.contextmanager
def disabled():
    """Run the eager torch reference path inside this block (this thread only)."""
    old = getattr(_state, "off", False)
    _state.off = True
    try:
        yield
    finally:
        _state.off = old


def load(name: str):
    """The op namespace ``torch.ops.posenet_hybrid_<name>`` of ``<name>.cpp``, or ``None``.

    Builds the kernel on first use (a one-time compile of some tens of seconds, then
    cached). Returns ``None`` when compiled kernels are off (:func:`enabled`) or
    cannot be built; the reason is printed once, as one line on stderr.
    """
    if not enabled():
        return None
    if name in _loaded:
        return _loaded[name]
    with _lock:
        if name not in _loaded:
            _loaded[name] = _build(name)
    return _loaded[name]


def _build(name: str):
    src = _DIR / f"{name}.cpp"
    namespace = f"posenet_hybrid_{name}"
    try:
        from torch.utils import cpp_extension

        flags = _CFLAGS + (_EXTRA_CFLAGS[name] + _isa_flags() if name in _EXTRA_CFLAGS else [])
        build = Path(cpp_extension._get_build_directory(namespace, False))
        if not (build / f"{namespace}.so").exists():
            print(f"posenet_hybrid: building the compiled '{name}' kernels (first use, about a "
                  f"minute; cached in {build})", file=sys.stderr)
        cpp_extension.load(name=namespace, sources=[str(src)], extra_cflags=flags,
                           is_python_module=False, verbose=False)
        return getattr(torch.ops, namespace)
    except Exception as exc:  # no compiler, no headers, a build error: eager path
        reason = " ".join(str(exc).split())[:200]
        print(f"posenet_hybrid: compiled '{name}' kernels unavailable ({type(exc).__name__}: "
              f"{reason}); using the eager torch path", file=sys.stderr)
        return None
