"""posenet_hybrid/cli/train_posebits.py: the arguments handed to LightningCLI."""

from pathlib import Path

from posenet_hybrid.cli import build_parser
from posenet_hybrid.cli.train_posebits import lightning_argv


def test_lightning_arguments():
    ap = build_parser()
    args = ap.parse_args(["train-posebits", "--config", "configs/posebits/train.yaml"])
    assert args.config == Path("configs/posebits/train.yaml")
    assert lightning_argv(args) == ["fit", "--config", "configs/posebits/train.yaml",
                                    "--trainer.accelerator", "cpu"]
    args = ap.parse_args(["train-posebits", "--device", "cuda", "validate", "--data.train_dir", "d"])
    assert lightning_argv(args) == ["validate", "--data.train_dir", "d", "--trainer.accelerator", "auto"]
    # after the subcommand everything is LightningCLI's
    args = ap.parse_args(["train-posebits", "fit", "--device", "cuda"])
    assert args.device == "cpu" and args.lightning_args == ["--device", "cuda"]
