"""posenet_hybrid/cli/bench.py: one command per scripts/bench_*.py, all writing BENCHMARKS.md."""

import sys

from posenet_hybrid.cli.bench import ROOT, bench_commands


def test_bench_commands(tmp_path):
    cmds = bench_commands(ROOT, quick=True)
    names = sorted(p.name for p in (ROOT / "scripts").glob("bench_*.py"))
    assert [c[1].rsplit("/", 1)[-1] for c in cmds] == names and names
    for c in cmds:
        assert c[0] == sys.executable and c[2:] == ["--write", str(ROOT / "BENCHMARKS.md"), "--quick"]
    assert bench_commands(tmp_path, quick=False) == []
