"""Shared helpers of the ``scripts/bench_*.py`` benchmarks (not part of the package).

``update_benchmarks_section(path, title, markdown)`` keeps one ``## title``
section of ``BENCHMARKS.md`` up to date and leaves every other section as it
is; ``median_time`` times a callable; ``machine_info`` describes the machine.
Import from a script in ``scripts/`` with ``from _benchlib import ...`` (the
script's folder is on ``sys.path`` when it is run as ``python scripts/x.py``).
"""

from __future__ import annotations

import datetime
import os
import platform
import re
import statistics
import time
from collections.abc import Callable
from pathlib import Path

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
    except ImportError:
        info["torch"] = "not installed"
    for name in ("numpy", "scipy"):
        try:
            info[name] = __import__(name).__version__
        except ImportError:
            pass
    return info


def median_time(fn: Callable[[], object], repeats: int = 7, warmup: int = 1) -> float:
    """Median wall-clock seconds of ``fn()`` over ``repeats`` runs after ``warmup`` runs."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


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
