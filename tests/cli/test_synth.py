"""posenet_hybrid/cli/synth.py: the ``synth`` options (the generator itself: tests/data/test_synth.py)."""

from pathlib import Path

import pytest

from posenet_hybrid.cli import build_parser


def test_cli_parser():
    ap = build_parser()
    args = ap.parse_args(["synth", "--suite", "outdoor", "--mocap", "a.bvh", "b.txt", "--out",
                          "runs/x", "--frames", "50", "--seed", "7", "--images"])
    assert args.suite == "outdoor" and args.mocap == [Path("a.bvh"), Path("b.txt")]
    assert args.out == Path("runs/x") and args.frames == 50 and args.seed == 7 and args.images
    assert args.fps == 40.0 and callable(args.func)
    with pytest.raises(SystemExit):
        ap.parse_args(["synth", "--suite", "lunar", "--mocap", "a.bvh", "--out", "x"])


def test_configs_synth_yaml_is_valid_option_defaults():
    from posenet_hybrid.cli.common import apply_option_config

    root = Path(__file__).resolve().parents[2]
    sub = build_parser()._subparsers._group_actions[0].choices["synth"]
    got = apply_option_config(sub, "synth", root / "configs" / "synth.yaml")
    assert got == {"suite": "outdoor", "fps": 40.0, "seed": 0, "images": False}
