"""What every benchmark and evaluation script shares: timers, the machine, its command, its section.

``scripts/bench_*.py`` write ``BENCHMARKS.md`` and ``scripts/eval_*.py`` write ``RESULTS.md``,
one ``## title`` section each (:func:`update_benchmarks_section`, which keeps every other
section as it is). :func:`median_time` / :func:`median_times` time a callable,
:func:`repeat_times` until a time budget is spent, :func:`interleaved_medians` several callables
in turn; :func:`machine_info` describes the
machine; :func:`command_line` is the command a section quotes (without ``--write``);
:func:`fmt_seconds` prints a duration from seconds to hours.
"""

from __future__ import annotations

import datetime
import os
import platform
import re
import statistics
import time
from collections.abc import Callable, Sequence
from pathlib import Path

__all__ = ["command_line", "cpu_model", "fmt_seconds", "interleaved_medians", "machine_info", "median_time",
           "median_times", "repeat_times", "update_benchmarks_section"]

_FILE_HEADER = (
    "# Benchmarks\n\n"
    "Speed of posenet_hybrid's hot paths against reference implementations. Each\n"
    "section is written by the script named in it (`--write BENCHMARKS.md`); rerun\n"
    "the script to refresh its section. Timings are medians of several runs.\n"
)


def cpu_model() -> str:
    """The CPU's model name (from ``/proc/cpuinfo`` on Linux), else ``platform.processor()``."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown CPU"


def machine_info() -> dict[str, str]:
    """CPU model, core count, torch threads and versions, for the record of a benchmark."""
    info = {
        "cpu": cpu_model(),
        "cores": str(os.cpu_count()),
        "python": platform.python_version(),
        "os": f"{platform.system()} {platform.release()}",
    }
    try:
        import torch

        info["torch"] = torch.__version__
        info["torch threads"] = str(torch.get_num_threads())
        if torch.cuda.is_available():
            info["gpu"] = torch.cuda.get_device_name(0)
    except ImportError:  # pragma: no cover - torch is a dependency
        info["torch"] = "not installed"
    for name in ("numpy", "scipy"):
        try:
            info[name] = __import__(name).__version__
        except ImportError:  # pragma: no cover
            pass
    return info


def median_times(fn: Callable[[], object], repeats: int = 7, warmup: int = 1) -> tuple[float, float]:
    """Median wall-clock and median process CPU seconds of ``fn()`` over ``repeats`` runs after
    ``warmup`` runs."""
    if repeats < 1:
        raise ValueError(f"repeats must be >= 1, got {repeats}")
    for _ in range(warmup):
        fn()
    wall, cpu = [], []
    for _ in range(repeats):
        start, start_cpu = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - start)
        cpu.append(time.process_time() - start_cpu)
    return statistics.median(wall), statistics.median(cpu)


def median_time(fn: Callable[[], object], repeats: int = 7, warmup: int = 1) -> float:
    """Median wall-clock seconds of ``fn()`` over ``repeats`` runs after ``warmup`` runs."""
    return median_times(fn, repeats, warmup)[0]


def repeat_times(fn: Callable[[], object], min_time: float, min_reps: int = 3,
                 max_reps: int | None = None, warmup: int = 1) -> list[float]:
    """Wall-clock seconds of each call of ``fn()`` after ``warmup`` calls: at least ``min_reps``
    calls and until ``min_time`` seconds are spent, at most ``max_reps`` calls."""
    for _ in range(warmup):
        fn()
    times, start = [], time.perf_counter()
    while max_reps is None or len(times) < max_reps:
        if len(times) >= min_reps and time.perf_counter() - start >= min_time:
            break
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return times


def interleaved_medians(fns: dict[str, Callable[[], object]], repeats: int,
                        warmup: int = 0) -> dict[str, float]:
    """Median wall-clock seconds of each of ``fns`` over ``repeats`` rounds that call each once in
    turn (so that a change of load hits all alike), after ``warmup`` such rounds."""
    times: dict[str, list[float]] = {k: [] for k in fns}
    for r in range(warmup + repeats):
        for name, fn in fns.items():
            start = time.perf_counter()
            fn()
            if r >= warmup:
                times[name].append(time.perf_counter() - start)
    return {k: statistics.median(v) for k, v in times.items()}


def command_line(script: str, argv: Sequence[str], drop: Sequence[str] = ("--write",)) -> str:
    """``python scripts/<script> ARGS`` for a section of a results file: ``argv`` without empty
    arguments and without the options ``drop`` and their value (where the file is written, not
    what was measured)."""
    args = [str(a) for a in argv if str(a)]
    for flag in drop:
        while flag in args:
            i = args.index(flag)
            del args[i:i + 2]
    return (f"python scripts/{script} " + " ".join(args)).strip()


def fmt_seconds(s: float) -> str:
    """``s`` seconds as ``"1.5 h"``, ``"2.0 min"`` or ``"0.123 s"``."""
    if s >= 3600:
        return f"{s / 3600:,.1f} h"
    if s >= 60:
        return f"{s / 60:.1f} min"
    return f"{s:.3g} s"


def _headings(lines: list[str]) -> list[tuple[int, str]]:
    """``(line index, title)`` of the level-2 headings outside fenced code blocks."""
    out, fence = [], None
    for i, line in enumerate(lines):
        stripped = line.lstrip()
        m = re.match(r"(`{3,}|~{3,})", stripped)
        if m:
            if fence is None:
                fence = m.group(1)[0] * len(m.group(1))
            elif stripped.startswith(fence):
                fence = None
            continue
        if fence is None:
            h = re.match(r"##(?!#)\s+(.*?)\s*#*\s*$", line)
            if h:
                out.append((i, h.group(1)))
    return out


def update_benchmarks_section(path: str | Path, title: str, markdown: str,
                              record_machine: bool = True) -> Path:
    """Write ``## title`` with ``markdown`` into the file at ``path``; keep all other sections.

    The section runs from its heading to the next level-2 heading (or the end
    of the file). An existing section of that title is replaced in place; a new
    one is appended; a missing file is created with a short header. With
    ``record_machine`` the section ends with the date, CPU model, cores and
    torch version.

    Returns the path written.
    """
    path = Path(path)
    body = markdown.strip("\n")
    if record_machine:
        info = machine_info()
        date = datetime.date.today().isoformat()
        details = ", ".join(f"{k} {v}" for k, v in info.items() if k != "cpu")
        body += f"\n\nMeasured {date} on {info['cpu']} ({details})."
    section = [f"## {title}", "", *body.splitlines(), ""]

    text = path.read_text() if path.exists() else _FILE_HEADER
    lines = text.splitlines()
    heads = _headings(lines)
    match = [k for k, (_, t) in enumerate(heads) if t == title]
    if match:
        start = heads[match[0]][0]
        end = heads[match[0] + 1][0] if match[0] + 1 < len(heads) else len(lines)
        lines = lines[:start] + section + lines[end:]
    else:
        while lines and not lines[-1].strip():
            lines.pop()
        lines = lines + [""] + section
    while lines and not lines[-1].strip():
        lines.pop()
    path.write_text("\n".join(lines) + "\n")
    return path
