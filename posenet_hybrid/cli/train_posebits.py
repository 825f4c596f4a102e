"""``posenet-hybrid train-posebits``: the posebit classifier's LightningCLI
(:func:`posenet_hybrid.posebits.training.main`, also ``python -m trainers.posebits``).

Its ``--config`` is Lightning's own (``configs/posebits/train.yaml``; jsonargparse, with
``--data.x VALUE`` / ``--model.x VALUE`` overrides): this command passes it on unchanged
rather than reading it through :func:`posenet_hybrid.settings.resolve`.
"""

from __future__ import annotations

import argparse

from .common import add_common

NAME = "train-posebits"
CPU_ONLY = False  # --device other than cpu: Lightning's accelerator "auto"
OWN_CONFIG = True  # --config goes to LightningCLI


def register(subparsers):
    p = subparsers.add_parser(NAME, help="train the posebit classifier (LightningCLI)",
                              description="Runs python -m trainers.posebits: e.g. "
                              "posenet-hybrid train-posebits --config configs/posebits/train.yaml")
    p.add_argument("subcommand", nargs="?", default="fit", choices=["fit", "validate", "predict"])
    add_common(p, config_help="LightningCLI configuration (e.g. configs/posebits/train.yaml)")
    p.add_argument("lightning_args", nargs=argparse.REMAINDER,
                   help="further LightningCLI arguments, e.g. --data.train_dir DIR")
    return p


def lightning_argv(args) -> list[str]:
    """The LightningCLI arguments of the parsed command line."""
    lightning_args = list(args.lightning_args)
    if args.config is not None:
        lightning_args = ["--config", str(args.config)] + lightning_args
    return [args.subcommand, *lightning_args,
            "--trainer.accelerator", "cpu" if args.device == "cpu" else "auto"]


def run(args) -> int:
    from ..posebits.training import main as train_main

    train_main(lightning_argv(args))
    return 0
