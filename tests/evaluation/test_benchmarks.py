"""posenet_hybrid/evaluation/benchmarks.py: the BENCHMARKS.md / RESULTS.md section writer, timers,
the machine record and the quoted command line."""

import time

import pytest

from posenet_hybrid.evaluation.benchmarks import (
    command_line,
    cpu_model,
    fmt_seconds,
    interleaved_medians,
    machine_info,
    median_time,
    median_times,
    repeat_times,
    update_benchmarks_section,
)


def test_new_file_gets_header_and_section(tmp_path):
    p = tmp_path / "BENCHMARKS.md"
    assert update_benchmarks_section(p, "Speed", "| a |\n|---|\n| 1 |\n", record_machine=False) == p
    text = p.read_text()
    assert text.startswith("# Benchmarks\n") and text.endswith("| 1 |\n")
    assert "## Speed\n\n| a |" in text


def test_section_replaced_in_place_others_kept(tmp_path):
    p = tmp_path / "RESULTS.md"
    p.write_text("# Results\n\nintro\n\n## A\n\nold a\n\n## B\n\nold b\n\n### B.1\n\nsub\n\n## C\n\nc\n")
    update_benchmarks_section(p, "B", "new b", record_machine=False)
    text = p.read_text()
    assert text == "# Results\n\nintro\n\n## A\n\nold a\n\n## B\n\nnew b\n\n## C\n\nc\n"
    update_benchmarks_section(p, "D", "d", record_machine=False)  # appended
    assert p.read_text().endswith("## C\n\nc\n\n## D\n\nd\n")
    update_benchmarks_section(p, "D", "d2", record_machine=False)  # the last section replaced
    assert p.read_text().endswith("## C\n\nc\n\n## D\n\nd2\n") and p.read_text().count("## D") == 1


def test_headings_inside_code_fences_are_not_sections(tmp_path):
    p = tmp_path / "R.md"
    p.write_text("## A\n\n```\n## B\n```\n\n## B\n\nreal b\n")
    update_benchmarks_section(p, "B", "new", record_machine=False)
    text = p.read_text()
    assert "```\n## B\n```" in text and "real b" not in text and text.endswith("## B\n\nnew\n")


def test_machine_record(tmp_path):
    info = machine_info()
    assert {"cpu", "cores", "python", "os", "torch", "torch threads"} <= set(info)
    assert info["cpu"] == cpu_model() and cpu_model()
    p = update_benchmarks_section(tmp_path / "B.md", "T", "x")
    last = p.read_text().strip().splitlines()[-1]
    assert last.startswith("Measured ") and cpu_model() in last and f"torch {info['torch']}" in last


def test_timers_count_calls_and_measure_time():
    calls = []

    def fn():
        calls.append(1)
        time.sleep(0.002)

    assert median_time(fn, repeats=3, warmup=2) >= 0.002 and len(calls) == 5
    calls.clear()
    wall, cpu = median_times(fn, repeats=3, warmup=0)
    assert len(calls) == 3 and wall >= 0.002 and 0 <= cpu < wall  # sleeping costs no CPU time
    with pytest.raises(ValueError, match="repeats"):
        median_times(fn, repeats=0)
    calls.clear()
    t = repeat_times(fn, min_time=0.0, min_reps=4)
    assert len(t) == 4 and len(calls) == 5 and min(t) >= 0.002  # one warm-up call
    calls.clear()
    t = repeat_times(fn, min_time=10.0, min_reps=1, max_reps=3, warmup=0)
    assert len(t) == 3 == len(calls)  # max_reps ends it before min_time
    t = repeat_times(fn, min_time=0.02, min_reps=1, warmup=0)
    assert sum(t) >= 0.02 - 1e-3


def test_interleaved_medians_alternate():
    order = []
    med = interleaved_medians({"a": lambda: order.append("a"), "b": lambda: order.append("b")}, 3,
                              warmup=1)
    assert order == ["a", "b"] * 4 and set(med) == {"a", "b"} and all(v >= 0 for v in med.values())


def test_command_line_drops_the_output_options():
    argv = ["--frames", "20", "--write", "BENCHMARKS.md", "--plot", "x.png", "--quick"]
    assert command_line("bench_x.py", argv) == "python scripts/bench_x.py --frames 20 --plot x.png --quick"
    assert command_line("bench_x.py", argv, drop=("--write", "--plot")) == \
        "python scripts/bench_x.py --frames 20 --quick"
    assert command_line("bench_x.py", []) == "python scripts/bench_x.py"


def test_fmt_seconds():
    assert fmt_seconds(0.0123) == "0.0123 s"
    assert fmt_seconds(90) == "1.5 min"
    assert fmt_seconds(5400) == "1.5 h"
    assert fmt_seconds(36_000_000) == "10,000.0 h"
