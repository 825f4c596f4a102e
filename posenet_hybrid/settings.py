"""Settings dataclasses read from dicts or YAML files (``configs/*.yaml``)."""

from __future__ import annotations

from dataclasses import fields
from pathlib import Path
from typing import ClassVar

from .errors import ConfigError


class YAMLSettings:
    """Mixin for settings dataclasses: strict ``from_dict``, ``from_yaml`` of one section, ``load``.

    Subclasses set ``SECTION`` (the top-level YAML key, e.g. ``"lht"``); a file without that key
    is read as the section itself. Unknown keys raise :class:`ConfigError` listing the known ones.
    """

    SECTION: ClassVar[str] = ""

    @classmethod
    def from_dict(cls, d: dict):
        known = {f.name for f in fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise ConfigError(f"unknown {cls.SECTION.upper()} settings {sorted(unknown)}; "
                              f"known: {sorted(known)}")
        return cls(**d)

    @classmethod
    def from_yaml(cls, path: str | Path):
        import yaml

        data = yaml.safe_load(Path(path).read_text()) or {}
        return cls.from_dict(data.get(cls.SECTION, data))

    @classmethod
    def load(cls, config: str | Path | dict | None = None):
        """Settings from a YAML path, a dict, or the defaults (``None``)."""
        if isinstance(config, (str, Path)):
            return cls.from_yaml(config)
        return cls.from_dict(dict(config or {}))
