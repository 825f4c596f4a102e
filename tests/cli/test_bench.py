"""posenet_hybrid/cli/bench.py: one command per scripts/bench_*.py, all writing BENCHMARKS.md."""

import subprocess
import sys
from pathlib import Path

from posenet_hybrid.cli.bench import ROOT, bench_commands


def test_bench_commands(tmp_path):
    cmds = bench_commands(ROOT, quick=True)
    names = sorted(p.name for p in (ROOT / "scripts").glob("bench_*.py"))
    assert [c[1].rsplit("/", 1)[-1] for c in cmds] == names and names
    quick = 0
    for c in cmds:
        assert c[0] == sys.executable and c[2:4] == ["--write", str(ROOT / "BENCHMARKS.md")]
        help_text = subprocess.run([sys.executable, c[1], "--help"], capture_output=True, text=True,
                                   cwd=ROOT).stdout
        # --quick only where the script accepts it (its --help lists it)
        assert (c[4:] == ["--quick"]) == ("--quick" in help_text), Path(c[1]).name
        quick += c[4:] == ["--quick"]
    assert quick >= 1
    assert bench_commands(tmp_path, quick=False) == []
