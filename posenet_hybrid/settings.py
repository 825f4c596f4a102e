"""Settings dataclasses read from dicts, YAML files and ``--set key=value`` overrides.

There is one way to build settings from outside the code, :func:`resolve`: the dataclass
defaults (the best measured settings), then the fields a YAML file names, then single
fields given as ``key=value`` (the ``--set`` options of the command line and the
scripts). Each step is checked the same strict way (:meth:`YAMLSettings.from_dict`):
an unknown key is an error that names it and lists the known ones, and a value of the
wrong type an error that names the field, the type and where the value came from.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Iterable, Mapping
from dataclasses import fields
from pathlib import Path
from typing import ClassVar

from .errors import ConfigError

__all__ = ["YAMLSettings", "resolve", "parse_overrides", "read_settings_file", "type_ok"]


def type_ok(value, tp) -> bool:
    """Whether ``value`` (as parsed from YAML) fits the annotation ``tp``.

    Knows ``bool``, ``int`` (no bools), ``float`` (ints accepted, NaN refused), ``str``,
    ``pathlib.Path`` (a string), ``None``, ``Literal[...]`` (one of the values),
    ``list[X]`` / ``tuple[X, ...]`` (a YAML list of ``X``) and unions of them
    (``float | None``); other annotations accept anything.
    """
    origin = typing.get_origin(tp)
    if origin is typing.Union or origin is types.UnionType:
        return any(type_ok(value, a) for a in typing.get_args(tp))
    if origin is typing.Literal:
        return any(value == a and type(value) is type(a) for a in typing.get_args(tp))
    if origin in (list, tuple):
        args = [a for a in typing.get_args(tp) if a is not Ellipsis]
        return isinstance(value, (list, tuple)) and (
            not args or all(type_ok(v, args[0]) for v in value))
    if tp is type(None):
        return value is None
    if tp is bool:
        return isinstance(value, bool)
    if tp is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if tp is float:
        return (isinstance(value, (int, float)) and not isinstance(value, bool)
                and not (isinstance(value, float) and math.isnan(value)))
    if tp is str or tp is Path:
        return isinstance(value, str)
    return True


def read_settings_file(path: str | Path):
    """The parsed YAML of a settings file (``{}`` for an empty one); an unreadable file or
    malformed YAML is a :class:`ConfigError` naming the file."""
    import yaml

    try:
        data = yaml.safe_load(Path(path).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as e:
        raise ConfigError(f"{path}: cannot read the settings file ({e})") from None
    except yaml.YAMLError as e:
        raise ConfigError(f"{path}: not valid YAML ({e})") from None
    return {} if data is None else data


def _type_name(tp) -> str:
    """``float | None``, ``'indoor' | 'outdoor'``, ``list[int]``: an annotation as messages say it."""
    origin = typing.get_origin(tp)
    if origin is typing.Union or origin is types.UnionType:
        return " | ".join(_type_name(a) for a in typing.get_args(tp))
    if origin is typing.Literal:
        return " | ".join(map(repr, typing.get_args(tp)))
    if origin is not None:
        return str(tp)
    if tp is type(None):
        return "None"
    return getattr(tp, "__name__", None) or str(tp)


def _is_float_text(v) -> bool:
    try:
        return isinstance(v, str) and math.isfinite(float(v))
    except ValueError:
        return False


class YAMLSettings:
    """Mixin for settings dataclasses: strict ``from_dict``, ``from_yaml`` of one section, ``load``.

    Subclasses set ``SECTION`` (the top-level YAML key, e.g. ``"lht"``); a file without that key
    is read as the section itself. Unknown keys, values of the wrong type (checked against the
    field annotations ``bool``, ``int``, ``float``, ``str``, ``X | None``, ``Literal``, lists;
    NaN is refused for floats) and unreadable or malformed YAML raise :class:`ConfigError`
    naming the file and key. Build settings from files and ``key=value`` overrides with
    :func:`resolve`.
    """

    SECTION: ClassVar[str] = ""
    #: read a key ``per-file`` as the field ``per_file`` (option names on the command line)
    DASHED_KEYS: ClassVar[bool] = False

    @classmethod
    def check_dict(cls, d, source: str | Path | None = None) -> dict:
        """``d`` if it is a mapping of known field names to values of the right types (a copy
        with ``-`` read as ``_`` in the keys when ``DASHED_KEYS``).

        Raises:
            ConfigError: naming ``source`` (a file, ``--set``), the key and what was expected.
        """
        where = f"{source}: " if source is not None else ""
        if not isinstance(d, dict):
            raise ConfigError(f"{where}{cls.SECTION or cls.__name__} settings must be a mapping "
                              f"of names to values, got {type(d).__name__}")
        if cls.DASHED_KEYS:
            d = {k.replace("-", "_") if isinstance(k, str) else k: v for k, v in d.items()}
        known = {f.name for f in fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise ConfigError(f"{where}unknown {cls.SECTION.upper()} settings "
                              f"{sorted(map(str, unknown))}; known: {sorted(known)}")
        hints = typing.get_type_hints(cls)
        for k, v in d.items():
            if not type_ok(v, hints.get(k, typing.Any)):
                want = _type_name(hints[k])
                hint = (" (YAML reads 1e-3 as a string: write 1.0e-3)"
                        if want.startswith("float") and _is_float_text(v) else "")
                raise ConfigError(f"{where}setting {cls.SECTION + '.' if cls.SECTION else ''}{k} "
                                  f"must be {want}, got {v!r} ({type(v).__name__}){hint}")
        return d

    @classmethod
    def from_dict(cls, d: dict, source: str | Path | None = None):
        """Settings from a mapping of field names to values (``source``: its file, for messages)."""
        d = cls.check_dict(d, source)
        try:
            return cls(**d)
        except ConfigError as e:
            if source is None:
                raise
            raise ConfigError(f"{source}: {e}") from None

    @classmethod
    def read_yaml(cls, path: str | Path) -> dict:
        """The checked ``SECTION`` of a YAML file (or the whole file when it has no such key):
        the fields the file overrides, not yet applied to the defaults."""
        data = read_settings_file(path)
        if isinstance(data, dict) and cls.SECTION and cls.SECTION in data:
            data = data[cls.SECTION]
            data = {} if data is None else data
        return cls.check_dict(data, source=path)

    @classmethod
    def from_yaml(cls, path: str | Path):
        """The ``SECTION`` of a YAML file (or the whole file when it has no such key)."""
        return cls.from_dict(cls.read_yaml(path), source=path)

    @classmethod
    def load(cls, config=None):
        """Settings from a YAML path, a dict, an instance (copied), or the defaults (``None``)."""
        if isinstance(config, cls):
            return dataclasses.replace(config)
        if isinstance(config, (str, Path)):
            return cls.from_yaml(config)
        return cls.from_dict(dict(config or {}))

    def to_dict(self) -> dict:
        """Every field as a plain value (what ``from_dict`` reads back)."""
        return dataclasses.asdict(self)


def parse_overrides(cls, overrides: Iterable[str] | Mapping | None) -> dict:
    """``key=value`` strings (or a mapping) as checked field values of ``cls``.

    Each value is parsed with ``yaml.safe_load`` (``3`` an int, ``1.0e-3`` a float, ``true``
    a bool, ``[a, b]`` a list, ``null`` None, anything else a string) and checked like a
    YAML file's. A later key wins over an earlier one.

    Raises:
        ConfigError: an item without ``=``, an unknown key (the message lists the known
            ones) or a value of the wrong type; the message quotes ``--set key=value``.
    """
    import yaml

    if overrides is None:
        return {}
    if isinstance(overrides, Mapping):
        return cls.check_dict(dict(overrides), source="overrides")
    if isinstance(overrides, str):
        overrides = [overrides]
    out: dict = {}
    for item in overrides:
        key, eq, text = str(item).partition("=")
        key = key.strip()
        if not eq or not key:
            raise ConfigError(f"--set {item}: expected KEY=VALUE (e.g. --set seed=1)")
        try:
            value = yaml.safe_load(text) if text.strip() else ""
        except yaml.YAMLError as e:
            raise ConfigError(f"--set {item}: the value is not valid YAML ({e})") from None
        cls.check_dict({key: value}, source=f"--set {item}")
        out[key] = value
    return out


def resolve(cls, config_path: str | Path | None = None,
            overrides: Iterable[str] | Mapping | None = ()):
    """Settings of the dataclass ``cls`` (a :class:`YAMLSettings`): the one way to build them
    from a file and the command line.

    Precedence: ``overrides`` > the YAML file > the dataclass defaults. The file and the
    overrides name only the fields they change.

    Args:
        cls: the settings class (its ``SECTION`` is the file's section).
        config_path: a YAML file, or None.
        overrides: ``"key=value"`` strings (``--set``; values parsed with ``yaml.safe_load``)
            or a mapping of field names to values.

    Raises:
        ConfigError: an unreadable or malformed file, an unknown key (naming it and listing
            the known ones), a value of the wrong type or out of range.
    """
    data = cls.read_yaml(config_path) if config_path is not None else {}
    sets = parse_overrides(cls, overrides)
    source = config_path if not sets else (
        f"{config_path} with --set" if config_path is not None else "--set")
    return cls.from_dict({**data, **sets}, source=source)
