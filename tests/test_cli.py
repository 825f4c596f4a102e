"""The command line: every command has --config and --device; YAML option defaults; clear errors."""

import json

import pytest

from posenet_hybrid.cli import _prescan, build_parser, main

COMMANDS = ("demo", "synth", "annotate", "track", "evaluate", "render-posebits", "train-posebits", "bench",
            "estimate", "retrieve", "posebit-model")


@pytest.mark.parametrize("command", COMMANDS)
def test_every_command_takes_config_and_device(command):
    sub = build_parser()._subparsers._group_actions[0].choices[command]
    dests = {a.dest for a in sub._actions}
    assert {"config", "device"} <= dests, command
    assert sub.format_help().count("--config") >= 1


def test_prescan_finds_command_and_config():
    assert _prescan(["synth", "--suite", "indoor", "--config", "c.yaml"]) == ("synth", "c.yaml")
    assert _prescan(["track", "--config=x.yaml"]) == ("track", "x.yaml")
    assert _prescan(["--help"]) == (None, None)


def test_yaml_gives_option_defaults_and_the_command_line_wins(tmp_path, mocap):
    src = mocap / "cmu38_expmap" / "train" / "walking" / "walking_1.txt"
    cfg = tmp_path / "synth.yaml"
    cfg.write_text("synth:\n  suite: indoor\n  frames: 2\n  fps: 20\n")
    out = tmp_path / "out"
    assert main(["synth", "--config", str(cfg), "--mocap", str(src), "--out", str(out), "--fps", "25"]) == 0
    meta = json.loads(next(out.glob("*/meta.json")).read_text())
    assert (meta["suite"], meta["frames"], meta["fps"]) == ("indoor", 2, 25.0)


def test_unknown_config_key_is_an_error(tmp_path, capsys):
    cfg = tmp_path / "bad.yaml"
    cfg.write_text("bogus: 1\n")
    assert main(["synth", "--config", str(cfg), "--suite", "indoor", "--mocap", "x", "--out", "y"]) == 2
    err = capsys.readouterr().err
    assert "bogus" in err and "bad.yaml" in err and "suite" in err
    assert main(["synth", "--config", str(tmp_path / "missing.yaml"), "--suite", "indoor",
                 "--mocap", "x", "--out", "y"]) == 2
    cfg.write_text("[1, 2\n")
    assert main(["synth", "--config", str(cfg), "--suite", "indoor", "--mocap", "x", "--out", "y"]) == 2
    assert "YAML" in capsys.readouterr().err


def test_demo_settings_are_checked(tmp_path, capsys):
    cfg = tmp_path / "demo.yaml"
    cfg.write_text("secnds: 2\n")
    assert main(["demo", "--quick", "--config", str(cfg), "--out", str(tmp_path / "d")]) == 2
    assert "secnds" in capsys.readouterr().err
    cfg.write_text("motions: [moonwalk]\n")
    assert main(["demo", "--quick", "--config", str(cfg), "--out", str(tmp_path / "d")]) == 2


def test_evaluate_rejects_a_foreign_npz(tmp_path, capsys):
    import numpy as np

    from posenet_hybrid.data.procedural import procedural_motion
    from posenet_hybrid.data.synth import make_sequence

    seq_dir = make_sequence(procedural_motion("walking", 0.2), "indoor", seed=0).save(tmp_path / "seq")
    res = tmp_path / "res"
    res.mkdir()
    np.savez(res / "poses.npz", other=np.zeros(3))
    assert main(["evaluate", "--sequence", str(seq_dir), "--result", str(res),
                 "--out", str(tmp_path / "e")]) == 2
    assert "poses" in capsys.readouterr().err
    np.savez(res / "poses.npz", poses=np.full((3, 31), np.nan))
    assert main(["evaluate", "--sequence", str(seq_dir), "--result", str(res),
                 "--out", str(tmp_path / "e")]) == 2
