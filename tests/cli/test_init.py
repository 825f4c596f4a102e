"""posenet_hybrid/cli/__init__.py: every command has --config and --device, one module per command,
the --device note in one place, ``python -m posenet_hybrid.cli``."""

import subprocess
import sys
from pathlib import Path

import pytest

from posenet_hybrid import cli
from posenet_hybrid.cli import COMMANDS, build_parser, main

ROOT = Path(__file__).resolve().parents[2]
ALL = ("demo", "synth", "annotate", "track", "evaluate", "render-posebits", "train-posebits", "bench",
       "estimate", "retrieve", "posebit-model", "example-recording", "fit-body")


def subparser(command):
    return build_parser()._subparsers._group_actions[0].choices[command]


@pytest.mark.parametrize("command", ALL)
def test_every_command_takes_config_and_device(command):
    sub = subparser(command)
    dests = {a.dest for a in sub._actions}
    assert {"config", "device"} <= dests, command
    assert sub.format_help().count("--config") >= 1


def test_one_module_per_command():
    assert set(COMMANDS) == set(ALL)
    for name, m in COMMANDS.items():
        assert m.NAME == name
        assert callable(m.register) and callable(m.run)
        assert isinstance(m.CPU_ONLY, bool) and isinstance(m.OWN_CONFIG, bool)
        assert m.__name__ == "posenet_hybrid.cli." + {"example-recording": "real_example"}.get(
            name, name.replace("-", "_"))
    # the commands with settings of their own read --config and --set through settings.resolve
    assert {n for n, m in COMMANDS.items() if m.OWN_CONFIG} == {"demo", "track", "train-posebits"}
    for name in ("demo", "track"):
        assert "set" in {a.dest for a in subparser(name)._actions}
    # the commands that use --device: the demo's kinematics, the trainer's accelerator
    assert {n for n, m in COMMANDS.items() if not m.CPU_ONLY} == {"demo", "train-posebits"}


def test_cpu_only_commands_say_device_has_no_effect(tmp_path, capsys):
    rc = main(["evaluate", "--sequence", str(tmp_path / "none"), "--result", str(tmp_path),
               "--out", str(tmp_path / "e"), "--device", "cuda"])
    assert rc == 2  # the sequence is missing; the note comes first
    err = capsys.readouterr().err
    note = "posenet-hybrid: note: 'evaluate' computes on the CPU; --device cuda has no effect"
    assert err.splitlines()[0] == note
    assert cli.common.CPU_NOTE.format(command="evaluate", device="cuda") == note


def test_device_of_a_device_command_is_checked(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path / "d"), "--device", "abacus"]) == 2
    assert "--device 'abacus' is not a torch device" in capsys.readouterr().err
    assert not (tmp_path / "d").exists()
    import torch

    if not torch.cuda.is_available():
        assert main(["demo", "--out", str(tmp_path / "d"), "--device", "cuda"]) == 2
        assert "no CUDA device" in capsys.readouterr().err


def test_python_m_posenet_hybrid_cli():
    p = subprocess.run([sys.executable, "-m", "posenet_hybrid.cli", "--help"], cwd=ROOT,
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 0 and "example-recording" in p.stdout and "track" in p.stdout


def test_entry_point_is_still_cli_main():
    text = (ROOT / "pyproject.toml").read_text()
    assert 'posenet-hybrid = "posenet_hybrid.cli:main"' in text
