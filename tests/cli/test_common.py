"""posenet_hybrid/cli/common.py: --config as option defaults (one strict check), prescan, --set."""

import json
import typing
from pathlib import Path

import pytest

from posenet_hybrid.cli import build_parser, main
from posenet_hybrid.cli.common import apply_option_config, option_settings, prescan
from posenet_hybrid.errors import ConfigError


def subparser(command):
    return build_parser()._subparsers._group_actions[0].choices[command]


def test_prescan_finds_command_and_config():
    assert prescan(["synth", "--suite", "indoor", "--config", "c.yaml"]) == ("synth", "c.yaml")
    assert prescan(["track", "--config=x.yaml"]) == ("track", "x.yaml")
    assert prescan(["--help"]) == (None, None)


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


def test_option_settings_types_follow_the_options():
    cls = option_settings(subparser("render-posebits"), "render-posebits")
    hints = typing.get_type_hints(cls)
    assert cls.SECTION == "render-posebits"
    assert hints["per_file"] == int | None and hints["mocap"] == list[str] | None
    assert hints["size"] == list[int] | None
    defaults = cls()
    assert (defaults.per_file, defaults.size, defaults.seed) == (100, [128, 64], 0)
    synth = typing.get_type_hints(option_settings(subparser("synth"), "synth"))
    assert synth["images"] is bool and synth["fps"] == float | None
    assert synth["suite"] == typing.Literal["indoor", "outdoor"] | None
    assert "config" not in synth and "help" not in synth


@pytest.mark.parametrize("text, words", [
    ("synth:\n  suite: lunar\n", ["synth.suite", "'indoor'", "lunar"]),
    ("synth:\n  frames: two\n", ["synth.frames", "int"]),
    ("synth:\n  images: 1\n", ["synth.images", "bool"]),
    ("synth:\n  fps: 1e1\n", ["synth.fps", "1.0e-3"]),
    ("synth:\n  mocap: a.bvh\n", ["synth.mocap", "list"]),
    ("- 1\n", ["must be a mapping"]),
])
def test_option_values_are_checked_like_settings(tmp_path, text, words):
    cfg = tmp_path / "opts.yaml"
    cfg.write_text(text)
    with pytest.raises(ConfigError) as e:
        apply_option_config(subparser("synth"), "synth", cfg)
    for w in ["opts.yaml", *words]:
        assert w in str(e.value)


def test_config_makes_required_options_optional_and_takes_dashed_names(tmp_path):
    sub = subparser("render-posebits")
    cfg = tmp_path / "r.yaml"
    cfg.write_text("mocap: [a.bvh, b.bvh]\nout: runs/x\nper-file: 3\nsize: [64, 32]\n")
    got = apply_option_config(sub, "render-posebits", cfg)
    assert got == {"mocap": ["a.bvh", "b.bvh"], "out": Path("runs/x"), "per_file": 3, "size": [64, 32]}
    args = sub.parse_args(["--seed", "4"])
    assert args.out == Path("runs/x") and args.per_file == 3 and args.seed == 4
    assert args.mocap == ["a.bvh", "b.bvh"] and args.size == [64, 32]
    assert sub.parse_args(["--per-file", "9"]).per_file == 9  # the command line wins


def test_config_satisfies_a_required_group(tmp_path):
    sub = subparser("posebit-model")
    cfg = tmp_path / "p.yaml"
    cfg.write_text("posebit-model:\n  procedural: [walking]\n  out: m\n")
    apply_option_config(sub, "posebit-model", cfg)
    args = sub.parse_args([])
    assert args.procedural == ["walking"] and args.out == Path("m")
    cfg.write_text("procedural: [flying]\n")
    with pytest.raises(ConfigError, match="flying"):
        apply_option_config(subparser("posebit-model"), "posebit-model", cfg)
