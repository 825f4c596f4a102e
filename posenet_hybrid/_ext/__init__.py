"""Compiled CPU ops of posenet_hybrid: C++ sources built on first use and cached.

The one loader of every compiled kernel of the package. Each kernel ``<name>.cpp``
beside this module (a key of :data:`KERNELS`) registers its ops with ``torch.library``
in the ``torch.ops.posenet_hybrid_<name>`` namespace. :func:`load` builds the file
once with ``torch.utils.cpp_extension.load`` (``ninja`` and a C++ compiler; the
``ninja`` PyPI package is a dependency) with that kernel's compiler flags, into a
cache folder keyed by the source's hash, the torch and Python versions and the
flags, loads it, and returns the op namespace. A later process finds the build and
loads it in well under a second; the first build takes ~30–60 s per kernel.

The eager torch code stays the reference: callers run it whenever :func:`load`
returns ``None`` — compiled ops switched off (:func:`enabled`), no compiler or
``ninja``, a build error (said once per process in a one-line
:class:`~posenet_hybrid.errors.PosenetWarning`; :func:`load_error` gives the
reason) — when the inputs need autograd, and inside :func:`disabled`.

Environment:
    ``POSENET_HYBRID_EXT=0`` (or ``off``/``false``/``no``): never build or load compiled
    ops (eager everywhere). ``POSENET_NATIVE=0``, the former switch of the FK, vMF and
    g⁻¹ kernels, is still honoured as a deprecated alias.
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
from dataclasses import dataclass
from pathlib import Path

import torch

from ..errors import PosenetWarning

__all__ = ["KERNELS", "Kernel", "load", "load_for", "load_error", "enabled", "disabled", "cache_dir"]

log = logging.getLogger(__name__)

_ENV = "POSENET_HYBRID_EXT"
_ENV_DEPRECATED = "POSENET_NATIVE"
_OFF = ("0", "off", "false", "no")


@dataclass(frozen=True)
class Kernel:
    """How one ``<name>.cpp`` is built.

    Attributes:
        probe: one op the file registers (tells whether it is already loaded).
        cflags: compiler flags added to the common ``-O3 -fno-math-errno``.
        isa: ``None`` (generic build), ``"avx2"`` (``-mavx2 -mfma`` where the CPU has
            them) or ``"avx512"`` (also AVX-512 on 256-bit vectors where it has those).
    """

    probe: str
    cflags: tuple[str, ...] = ()
    isa: str | None = None


#: the compiled kernels, by source file stem. FK and g⁻¹ follow the eager formulas step by
#: step (the same rounding up to association): -O3, no -ffast-math, generic ISA. The vMF
#: sampler's block loops need glibc's vector math (libmvec), which GCC only uses under
#: -ffast-math; it is given at compile time only (not at link time, so crtfastmath's
#: flush-to-zero is not switched on for the process). The silhouette cost's gathers and the
#: posebit fit's yaw lanes want AVX2.
KERNELS: dict[str, Kernel] = {
    "silhouette_cost": Kernel("silhouette_terms", isa="avx2"),
    "kinematics": Kernel("fk"),
    "manifold": Kernel("g_inv"),
    "vmf": Kernel("sample", ("-ffast-math",), isa="avx512"),
    "posebit_fit": Kernel("fit_energy", isa="avx2"),
    "contours": Kernel("match"),
    "annealing": Kernel("ess_bracket"),
    "normal_equations": Kernel("twist_rows"),
}
# -fopenmp: ATen's at::parallel_for is an inline template that runs its loop on one thread unless
# the including file is compiled with OpenMP (ATen/ParallelOpenMP.h); linked with it, the kernels
# use torch's own libgomp (the same soname, already loaded), so torch.set_num_threads governs them.
_CFLAGS = ("-O3", "-fno-math-errno", "-fopenmp")
_LDFLAGS = ("-fopenmp",)
_STALE_LOCK_S = 900.0            # a build lock older than this was left by a killed build

_loaded: dict[str, object | None] = {}
_errors: dict[str, str] = {}
_lock = threading.Lock()                # one build per op and process, whichever thread asks
_state = threading.local()
_warned_deprecated = False


def _isa_flags(level: str | None) -> list[str]:
    """ISA flags of ``level`` (see :class:`Kernel`) that the running CPU supports, by torch's
    own dispatch test."""
    if level is None:
        return []
    try:
        cap = torch.backends.cpu.get_cpu_capability()
    except Exception:  # noqa: BLE001 (very old torch: stay generic)
        return []
    if cap not in ("AVX2", "AVX512"):
        return []
    flags = ["-mavx2", "-mfma"]
    if level == "avx512" and cap == "AVX512":  # its 64-bit integer ops, on 256-bit vectors
        flags += ["-mavx512f", "-mavx512dq", "-mavx512vl", "-mavx512bw",
                  "-mprefer-vector-width=256"]
    return flags


def cflags(name: str) -> list[str]:
    """The compiler flags of kernel ``name`` on this CPU."""
    k = KERNELS[name]
    return [*_CFLAGS, *k.cflags, *_isa_flags(k.isa)]


# The switches are read at every call (a test or a user may set them after the ops were loaded).
# ``os.environ.get`` encodes the key and decodes the value each time (~3 µs here, and the
# trackers ask hundreds of times a frame), so the raw mapping behind ``os.environ`` is read with
# the key encoded once; it is what ``os.environ`` itself reads and writes.
try:
    _RAW_ENV = os.environ._data
    _RAW_KEYS = {v: os.environ.encodekey(v) for v in (_ENV, _ENV_DEPRECATED)}
    _decode = os.environ.decodevalue
except AttributeError:  # pragma: no cover (not CPython's os.environ)
    _RAW_ENV = None


def _off_by(var: str) -> bool:
    if _RAW_ENV is not None:
        raw = _RAW_ENV.get(_RAW_KEYS[var])
        return raw is not None and _decode(raw).strip().lower() in _OFF
    return os.environ.get(var, "1").strip().lower() in _OFF


def enabled() -> bool:
    """Whether compiled ops may be used now (not ``POSENET_HYBRID_EXT=0``, nor the deprecated
    ``POSENET_NATIVE=0``, and not inside :func:`disabled`)."""
    if getattr(_state, "off", False) or _off_by(_ENV):
        return False
    if _off_by(_ENV_DEPRECATED):
        global _warned_deprecated
        if not _warned_deprecated:
            _warned_deprecated = True
            warnings.warn(f"{_ENV_DEPRECATED} is deprecated; set {_ENV}=0 to turn the "
                          "compiled ops off", DeprecationWarning, stacklevel=3)
        return False
    return True


@contextlib.contextmanager
def disabled():
    """Run the eager torch reference path inside this block (this thread only)."""
    old = getattr(_state, "off", False)
    _state.off = True
    try:
        yield
    finally:
        _state.off = old


def cache_dir() -> Path:
    """Root folder of the cached builds (see the module docstring)."""
    if os.environ.get("POSENET_HYBRID_EXT_DIR"):
        return Path(os.environ["POSENET_HYBRID_EXT_DIR"])
    if os.environ.get("TORCH_EXTENSIONS_DIR"):
        return Path(os.environ["TORCH_EXTENSIONS_DIR"]) / "posenet_hybrid"
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "posenet_hybrid" / "ext"


def _tag(source: Path, flags: list[str]) -> str:
    h = hashlib.sha1(source.read_bytes())
    for part in (torch.__version__, sys.version, platform.machine(), " ".join(flags),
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


def _namespace(name: str) -> str:
    return f"posenet_hybrid_{name}"


def _registered(name: str):
    """The op namespace of kernel ``name`` if a library that defines it is already loaded in
    this process, else ``None``."""
    ns = getattr(torch.ops, _namespace(name))
    return ns if hasattr(ns, KERNELS[name].probe) else None


def _build(name: str):
    if (ns := _registered(name)) is not None:                     # loaded some other way
        return ns
    source = Path(__file__).with_name(f"{name}.cpp")
    cxx = os.environ.get("CXX", "c++")
    if shutil.which(cxx) is None:
        raise RuntimeError(f"no C++ compiler ({cxx!r} not found)")
    from torch.utils import cpp_extension  # noqa: PLC0415 (slow import)

    flags = cflags(name)
    tag = _tag(source, flags)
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
        cpp_extension.load(f"posenet_hybrid_{name}_{tag}", [str(source)], extra_cflags=flags,
                           extra_ldflags=list(_LDFLAGS),
                           build_directory=str(build), is_python_module=False, verbose=False)
    log.info("posenet_hybrid._ext: %s ready in %.1f s (%s)", name, time.perf_counter() - t0, build)
    return getattr(torch.ops, _namespace(name))


def load(name: str):
    """The op namespace ``torch.ops.posenet_hybrid_<name>`` of ``<name>.cpp``, or ``None``.

    ``name`` is a key of :data:`KERNELS`. Built and loaded on first use, then cached for
    the process. ``None`` when compiled ops are off (:func:`enabled`, asked at every
    call) or when the build fails (no compiler or ``ninja``, a compile error): a one-line
    :class:`~posenet_hybrid.errors.PosenetWarning` says so once per process and
    :func:`load_error` gives the reason.

    Raises:
        KeyError: ``name`` is not a known kernel.
    """
    _check_known(name)
    return _load_enabled(name) if enabled() else None


def _check_known(name: str) -> None:
    if name not in KERNELS:
        raise KeyError(f"unknown compiled op {name!r}; known: {', '.join(KERNELS)}")


def _load_enabled(name: str):
    """:func:`load` once :func:`enabled` has said yes."""
    if name in _loaded:
        return _loaded[name]
    with _lock:
        if name not in _loaded:
            _loaded[name] = _load_once(name)
    return _loaded[name]


def load_for(name: str, *tensors: torch.Tensor | None):
    """:func:`load` ``name`` if its compiled op may serve these inputs, else ``None`` (eager path).

    Plain CPU tensors only: one on another device, one that requires grad (while grad mode is
    on) or a ``torch.func`` wrapper sends the caller to the eager torch path, which stays the
    reference and the differentiable one. ``None`` entries are skipped.
    """
    _check_known(name)
    if not enabled():
        return None
    grad = torch.is_grad_enabled()
    wrapped = torch._C._functorch.is_functorch_wrapped_tensor
    for t in tensors:
        if t is None:
            continue
        if not t.is_cpu or (grad and t.requires_grad) or wrapped(t):
            return None
    return _load_enabled(name)


def _load_once(name: str):
    try:
        return _build(name)
    except Exception as e:                                        # noqa: BLE001 (any build failure)
        lines = [ln.strip() for ln in str(e).splitlines() if ln.strip()]
        reason = f"{type(e).__name__}: {lines[0] if lines else ''}"[:300]
        _errors[name] = reason
        warnings.warn(f"posenet_hybrid: compiled {name} unavailable ({reason}); "
                      "running the eager torch path", PosenetWarning, stacklevel=3)
        return None


def load_error(name: str) -> str | None:
    """Why :func:`load` returns ``None`` for ``name`` (``None`` if it does not, or was not called)."""
    if getattr(_state, "off", False):
        return "compiled ops disabled in this thread (posenet_hybrid._ext.disabled())"
    if _off_by(_ENV) or _off_by(_ENV_DEPRECATED):
        return f"disabled by {_ENV}=0" if _off_by(_ENV) else f"disabled by {_ENV_DEPRECATED}=0"
    return _errors.get(name)
