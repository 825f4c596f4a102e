"""Settings dataclasses read from dicts or YAML files (``configs/*.yaml``)."""

from __future__ import annotations

import math
import types
import typing
from dataclasses import fields
from pathlib import Path
from typing import ClassVar

from .errors import ConfigError


def _type_ok(value, tp) -> bool:
    """Whether ``value`` (as parsed from YAML) fits the annotation ``tp``.

    Knows ``bool``, ``int`` (no bools), ``float`` (ints accepted, NaN refused), ``str``,
    ``None`` and unions of them (``float | None``); other annotations accept anything.
    """
    origin = typing.get_origin(tp)
    if origin is typing.Union or origin is types.UnionType:
        return any(_type_ok(value, a) for a in typing.get_args(tp))
    if tp is type(None):
        return value is None
    if tp is bool:
        return isinstance(value, bool)
    if tp is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if tp is float:
        return (isinstance(value, (int, float)) and not isinstance(value, bool)
                and not (isinstance(value, float) and math.isnan(value)))
    if tp is str:
        return isinstance(value, str)
    return True


def _is_float_text(v) -> bool:
    try:
        return isinstance(v, str) and math.isfinite(float(v))
    except ValueError:
        return False


class YAMLSettings:
    """Mixin for settings dataclasses: strict ``from_dict``, ``from_yaml`` of one section, ``load``.

    Subclasses set ``SECTION`` (the top-level YAML key, e.g. ``"lht"``); a file without that key
    is read as the section itself. Unknown keys, values of the wrong type (checked against the
    field annotations ``bool``, ``int``, ``float``, ``str``, ``X | None``; NaN is refused for
    floats) and unreadable or malformed YAML raise :class:`ConfigError` naming the file and key.
    """

    SECTION: ClassVar[str] = ""

    @classmethod
    def from_dict(cls, d: dict, source: str | Path | None = None):
        """Settings from a mapping of field names to values (``source``: its file, for messages)."""
        where = f"{source}: " if source is not None else ""
        if not isinstance(d, dict):
            raise ConfigError(f"{where}{cls.SECTION or cls.__name__} settings must be a mapping "
                              f"of names to values, got {type(d).__name__}")
        known = {f.name for f in fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise ConfigError(f"{where}unknown {cls.SECTION.upper()} settings "
                              f"{sorted(map(str, unknown))}; known: {sorted(known)}")
        hints = typing.get_type_hints(cls)
        for k, v in d.items():
            if not _type_ok(v, hints.get(k, typing.Any)):
                want = getattr(hints[k], "__name__", None) or str(hints[k])
                hint = (" (YAML reads 1e-3 as a string: write 1.0e-3)"
                        if want.startswith("float") and _is_float_text(v) else "")
                raise ConfigError(f"{where}setting {cls.SECTION + '.' if cls.SECTION else ''}{k} "
                                  f"must be {want}, got {v!r} ({type(v).__name__}){hint}")
        try:
            return cls(**d)
        except ConfigError as e:
            if source is None:
                raise
            raise ConfigError(f"{where}{e}") from None

    @classmethod
    def from_yaml(cls, path: str | Path):
        """The ``SECTION`` of a YAML file (or the whole file when it has no such key)."""
        import yaml

        try:
            data = yaml.safe_load(Path(path).read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError) as e:
            raise ConfigError(f"{path}: cannot read the settings file ({e})") from None
        except yaml.YAMLError as e:
            raise ConfigError(f"{path}: not valid YAML ({e})") from None
        data = {} if data is None else data
        if isinstance(data, dict) and cls.SECTION in data:
            data = data[cls.SECTION]
            data = {} if data is None else data
        return cls.from_dict(data, source=path)

    @classmethod
    def load(cls, config: str | Path | dict | None = None):
        """Settings from a YAML path, a dict, or the defaults (``None``)."""
        if isinstance(config, (str, Path)):
            return cls.from_yaml(config)
        return cls.from_dict(dict(config or {}))
