"""posenet_hybrid/cli/demo.py: DemoSettings from --config and --set (the demo run: tests/test_demo.py)."""

import pytest

from posenet_hybrid.cli import build_parser, main
from posenet_hybrid.demo import DemoSettings
from posenet_hybrid.errors import ConfigError
from posenet_hybrid.settings import resolve


def test_demo_settings_are_checked(tmp_path, capsys):
    cfg = tmp_path / "demo.yaml"
    cfg.write_text("secnds: 2\n")
    assert main(["demo", "--quick", "--config", str(cfg), "--out", str(tmp_path / "d")]) == 2
    assert "secnds" in capsys.readouterr().err
    cfg.write_text("motions: [moonwalk]\n")
    assert main(["demo", "--quick", "--config", str(cfg), "--out", str(tmp_path / "d")]) == 2
    assert main(["demo", "--quick", "--set", "seconds=-1", "--out", str(tmp_path / "d")]) == 2
    assert "seconds must be a positive number" in capsys.readouterr().err
    assert main(["demo", "--quick", "--set", "speed=2", "--out", str(tmp_path / "d")]) == 2
    err = capsys.readouterr().err
    assert "speed" in err and "seconds" in err and "motions" in err
    assert not (tmp_path / "d").exists()


def test_demo_settings_resolve(tmp_path):
    cfg = tmp_path / "demo.yaml"
    cfg.write_text("demo:\n  seconds: 1.5\n  motions: [walking, jumping]\n")
    args = build_parser().parse_args(["demo", "--config", str(cfg), "--set", "motions=[kicks]"])
    s = resolve(DemoSettings, args.config, args.set)
    assert s == DemoSettings(seconds=1.5, motions=["kicks"])
    assert DemoSettings() == DemoSettings(seconds=None, motions=None)  # quick decides
    with pytest.raises(ConfigError, match="motions must be a list"):
        DemoSettings(motions=["moonwalk"])
