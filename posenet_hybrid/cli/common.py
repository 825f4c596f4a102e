"""What every command shares: ``--device``, ``--config``, ``--set`` and the YAML option defaults.

Two kinds of ``--config`` file:

* a command with a settings dataclass of its own (``demo``: :class:`~posenet_hybrid.demo.DemoSettings`,
  ``track``: the tracker's ``LHTConfig`` / ``IKSTConfig``) reads it with
  :func:`posenet_hybrid.settings.resolve`, and ``--set key=value`` overrides single fields;
* the other commands read it as defaults of their own options: :func:`option_settings`
  turns the options of the command into a settings dataclass (option defaults are its
  defaults, the types and choices its annotations), and :func:`apply_option_config`
  reads the file through the same strict check (:meth:`~posenet_hybrid.settings.YAMLSettings.read_yaml`)
  before argparse sees the command line, so the command line wins.

``train-posebits`` hands ``--config`` to Lightning's own LightningCLI.
"""

from __future__ import annotations

import argparse
import dataclasses
import typing
from pathlib import Path

from ..errors import ConfigError

#: the one-line note of commands that compute on the CPU whatever ``--device`` says
CPU_NOTE = "posenet-hybrid: note: '{command}' computes on the CPU; --device {device} has no effect"
#: options that are never read from a ``--config`` file
_NOT_IN_CONFIG = ("help", "config", "set")


def add_common(p: argparse.ArgumentParser, config_help: str | None = None) -> None:
    """``--device`` and ``--config`` (``config_help``: what the file holds, when it is not the
    defaults of the options)."""
    p.add_argument("--device", default="cpu", help="torch device, e.g. cpu or cuda (default cpu)")
    p.add_argument("--config", type=Path, default=None, metavar="FILE",
                   help=config_help or "YAML file with defaults of the options above (keys as "
                        "the option names, optionally under a section named after the command; "
                        "the command line wins)")


def add_set(p: argparse.ArgumentParser, what: str) -> None:
    """``--set KEY=VALUE ...`` (repeatable): single fields of the settings ``what`` names."""
    p.add_argument("--set", action="extend", nargs="+", default=[], metavar="KEY=VALUE",
                   help=f"override a field of {what} (value read as YAML: 3, 0.5, true, [a, b]); "
                        "wins over --config")


def prescan(argv: list[str]) -> tuple[str | None, str | None]:
    """The subcommand and the ``--config`` value of ``argv``, before argparse checks anything."""
    command = next((a for a in argv if not a.startswith("-")), None)
    config = None
    for i, a in enumerate(argv):
        if a == "--config" and i + 1 < len(argv):
            config = argv[i + 1]
        elif a.startswith("--config="):
            config = a.split("=", 1)[1]
    return command, config


def _configurable(sub: argparse.ArgumentParser) -> list[argparse.Action]:
    return [a for a in sub._actions
            if a.option_strings and a.dest not in _NOT_IN_CONFIG
            and not isinstance(a, (argparse._HelpAction, argparse._SubParsersAction))]


def _annotation(a: argparse.Action):
    """The settings-field type of an option: bool for flags, else from ``type``, ``choices``
    and ``nargs`` (``list[...]`` for several values), ``| None`` where None is allowed."""
    if a.nargs == 0:
        return bool
    tp = {int: int, float: float, None: str, str: str, Path: str}.get(a.type, typing.Any)
    if a.choices is not None:
        tp = typing.Literal[tuple(a.choices)]
    if a.nargs in ("+", "*", argparse.REMAINDER) or isinstance(a.nargs, int):
        tp = list[tp]
    return tp if tp is typing.Any else tp | None


def option_settings(sub: argparse.ArgumentParser, command: str) -> type:
    """A :class:`~posenet_hybrid.settings.YAMLSettings` dataclass of ``sub``'s options.

    Fields are the option destinations (``--per-file`` → ``per_file``; YAML keys may use
    either spelling), defaults the option defaults, ``SECTION`` the command name.
    """
    from ..settings import YAMLSettings

    specs = []
    for a in _configurable(sub):
        default = a.default
        f = (dataclasses.field(default_factory=lambda d=default: list(d))
             if isinstance(default, (list, tuple)) else dataclasses.field(default=default))
        specs.append((a.dest, _annotation(a), f))
    name = "".join(w.capitalize() for w in command.split("-")) + "Options"
    return dataclasses.make_dataclass(name, specs, bases=(YAMLSettings,),
                                      namespace={"SECTION": command, "DASHED_KEYS": True})


def apply_option_config(sub: argparse.ArgumentParser, command: str, path: str | Path) -> dict:
    """Set ``sub``'s option defaults from the YAML file ``path``; returns what it set.

    The file is read by :meth:`~posenet_hybrid.settings.YAMLSettings.read_yaml` of
    :func:`option_settings` (unknown keys and wrong types are a :class:`ConfigError` naming
    the file and the key, listing the known ones). An option the file gives is no longer
    required on the command line.
    """
    cls = option_settings(sub, command)
    if not Path(path).is_file():
        raise ConfigError(f"--config {path}: no such file")
    data = cls.read_yaml(path)
    actions = {a.dest: a for a in _configurable(sub)}
    defaults = {}
    for dest, value in data.items():
        a = actions[dest]
        if value is not None and a.type is not None and a.nargs != 0:
            try:
                value = [a.type(v) for v in value] if isinstance(value, list) else a.type(value)
            except (TypeError, ValueError) as e:
                raise ConfigError(f"{path}: option {dest} = {value!r}: {e}") from None
        a.required = False
        for group in sub._mutually_exclusive_groups:
            if a in group._group_actions:
                group.required = False
        defaults[dest] = value
    sub.set_defaults(**defaults)
    return defaults


def check_device(device: str) -> None:
    """A :class:`ConfigError` unless ``device`` is a torch device that exists here."""
    import torch

    try:
        d = torch.device(device)
    except RuntimeError:
        raise ConfigError(f"--device {device!r} is not a torch device (e.g. cpu, cuda, cuda:1)") from None
    if d.type == "cuda" and not torch.cuda.is_available():
        raise ConfigError(f"--device {device}: no CUDA device is available here")


def load_thesis31_motions(paths) -> list:
    """The mocap files ``paths`` as thesis31 motions (retargeted where they are not)."""
    from ..body.formats import read_motion
    from ..body.retarget import to_thesis31

    return [to_thesis31(read_motion(p)) for p in paths]
