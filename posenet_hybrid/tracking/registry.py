"""Trackers by name, as ``posenet-hybrid track --tracker NAME`` selects them (thesis §5.5 names).

Available: ``lht`` (LS, ch. 4) and ``video-local`` (L, the same tracker without sensors).
"""

from __future__ import annotations

from pathlib import Path

from ..body.mesh import BodyMesh
from ..errors import ConfigError
from .local import LHTConfig, LocalHybridTracker

TRACKERS = ("lht", "video-local")


def make_tracker(name: str, sequence, config: str | Path | dict | None = None):
    """A tracker for ``sequence`` (its body, cameras and IMU rig).

    Args:
        name: one of :data:`TRACKERS`.
        sequence: a loaded :class:`~posenet_hybrid.data.SyntheticSequence`.
        config: YAML path or dict of settings (default ``configs/lht.yaml`` values).
    """
    if name not in TRACKERS:
        raise ConfigError(f"unknown tracker {name!r}; available: {', '.join(TRACKERS)}")
    if isinstance(config, (str, Path)):
        cfg = LHTConfig.from_yaml(config)
    else:
        cfg = LHTConfig.from_dict(dict(config or {}))
    if name == "video-local":
        cfg.use_sensors = False
    return LocalHybridTracker(BodyMesh(sequence.skeleton), sequence.cameras, sequence.rig, cfg)
