"""scripts/eval_hybrid.py --collect: runs of one suite merge sequence by sequence, tracker by tracker."""

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _run(d: Path, seq: str, metrics: dict, suite="indoor"):
    d.mkdir(parents=True)
    (d / "summary.json").write_text(json.dumps({
        "suite": suite, "files": [f"{seq}.txt"], "command": f"cmd {d.name}",
        "sequences": {seq: {"file": f"{seq}.txt", "frames": 400, "metrics": metrics}}}))
    return d


def _m(deg, mm, fps, **extra):
    return {"headline_deg": deg, "mpjpe_mm": mm, "tau45_percent": 1.0, "fps": fps, **extra}


def test_collect_merges_trackers_and_sequences(tmp_path):
    a = _run(tmp_path / "a", "jump", {"lht": _m(15.0, 110, 0.5, median_ms=200.0)})
    b = _run(tmp_path / "b", "jump", {"hybrid": _m(5.0, 43, 0.3, median_ms_without_loss=210.0,
                                                   hybrid={"losses": 9, "recovered": 8})})
    c = _run(tmp_path / "c", "ball", {"lht": _m(7.0, 50, 0.6, median_ms=300.0),
                                      "hybrid": _m(3.0, 30, 0.4, median_ms_without_loss=310.0,
                                                   hybrid={"losses": 0})})
    out = subprocess.run([sys.executable, "scripts/eval_hybrid.py", "--collect", str(a), str(b), str(c)],
                         cwd=ROOT, capture_output=True, text=True, check=True).stdout
    rows = {line.split("|")[1].strip(): [x.strip() for x in line.split("|")[2:-1]]
            for line in out.splitlines() if line.startswith("| ") and "sequence" not in line}
    # columns: frames, LS deg, LS+P deg, LS mm, LS+P mm, LS tau, LS+P tau, LS fps, LS+P fps, events
    assert rows["jump"][:5] == ["400", "15.0", "5.0", "110", "43"] and rows["jump"][-1] == "9 / 8"
    assert rows["ball"][1:3] == ["7.0", "3.0"]
    assert rows["**average**"][1:5] == ["11.0", "4.0", "80", "36"]  # the mean of the two sequences
    # frame times are compared only within one run (c), not across runs (a, b)
    assert "hybrid 310 ms vs LS 300 ms" in out and "210 ms" not in out
    assert "`cmd a`; `cmd b`; `cmd c`" in out
    d = _run(tmp_path / "d", "walk", {"ikst": _m(9.0, 70, 1.0)}, suite="outdoor")
    bad = subprocess.run([sys.executable, "scripts/eval_hybrid.py", "--collect", str(a), str(d)],
                         cwd=ROOT, capture_output=True, text=True)
    assert bad.returncode == 2 and "one suite" in bad.stderr
