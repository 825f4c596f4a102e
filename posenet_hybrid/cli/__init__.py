"""The ``posenet-hybrid`` command: one module per subcommand, each with ``register`` and ``run``.

Subcommands (their modules):
    demo (:mod:`.demo`)       the built-in demo on procedural motion (no external data needed)
    synth (:mod:`.synth`)     indoor/outdoor synthetic multi-view + IMU sequences from mocap files
    example-recording (:mod:`.real_example`)  a small worked example of the recording layout
    track (:mod:`.track`)     run a tracker on sequence folders or recordings
    evaluate (:mod:`.evaluate`)  metrics.json and error plots of a tracking result
    render-posebits (:mod:`.render_posebits`)  labelled person images (posebit training/test sets)
    annotate (:mod:`.annotate`)  label images with posebits in a local web app (annotate export: CSV)
    train-posebits (:mod:`.train_posebits`)  train the posebit classifier (Lightning's LightningCLI)
    posebit-model (:mod:`.posebit_model`)  a complete posebit model (classifier + MoCap database)
    estimate (:mod:`.estimate`)  posebits and 3D pose of one person image with its 2D joints
    retrieve (:mod:`.retrieve`)  images whose posebytes match a query image's top two
    bench (:mod:`.bench`)     run every ``scripts/bench_*.py`` and rewrite ``BENCHMARKS.md``

Every command takes ``--device`` and ``--config FILE`` (see :mod:`.common`): ``demo`` and
``track`` read their settings dataclass from it (:func:`posenet_hybrid.settings.resolve`,
with ``--set key=value`` on top), ``train-posebits`` hands it to LightningCLI, the others read
it as defaults of their options. Each module states ``CPU_ONLY`` (``--device`` other than the
CPU gets one note, printed by :func:`main`) and ``OWN_CONFIG`` (its ``--config`` is not option
defaults). Run ``posenet-hybrid <command> --help`` for the options of each.
"""

from __future__ import annotations

import argparse
import sys

from . import (
    annotate,
    bench,
    demo,
    estimate,
    evaluate,
    fit_body,
    posebit_model,
    real_example,
    render_posebits,
    retrieve,
    synth,
    track,
    train_posebits,
)
from .common import CPU_NOTE, apply_option_config, check_device, prescan

__all__ = ["main", "build_parser", "COMMANDS"]

#: the command modules, in the order of ``--help``
MODULES = (demo, synth, real_example, track, fit_body, evaluate, render_posebits, annotate, train_posebits,
           posebit_model, estimate, retrieve, bench)
#: command name → module
COMMANDS = {m.NAME: m for m in MODULES}


def build_parser() -> argparse.ArgumentParser:
    """The ``posenet-hybrid`` parser: one subparser per command module."""
    ap = argparse.ArgumentParser(prog="posenet-hybrid", description="Human pose estimation from "
                                 "multi-view video and IMUs, and from single images (posebits).")
    sub = ap.add_subparsers(dest="command", required=True)
    for m in MODULES:
        p = m.register(sub)
        if p.get_default("func") is None:
            p.set_defaults(func=m.run)
    return ap


def main(argv: list[str] | None = None) -> int:
    """Run ``posenet-hybrid``; returns the exit code (2 with a message for bad input)."""
    from ..errors import PosenetError

    parser = build_parser()
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        command, config = prescan(argv)
        choices = parser._subparsers._group_actions[0].choices
        if config is not None and command in COMMANDS and not COMMANDS[command].OWN_CONFIG:
            apply_option_config(choices[command], command, config)
        args = parser.parse_args(argv)
        device = getattr(args, "device", "cpu")
        if device != "cpu":
            if COMMANDS[args.command].CPU_ONLY:
                print(CPU_NOTE.format(command=args.command, device=device), file=sys.stderr)
            else:
                check_device(device)
        return args.func(args)
    except PosenetError as e:
        print(f"posenet-hybrid: error: {e}", file=sys.stderr)
        return 2
