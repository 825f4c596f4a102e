"""Trackers by name, as ``posenet-hybrid track --tracker NAME`` selects them (thesis §5.5 names).

Available: ``lht`` (LS, ch. 4), ``video-local`` (L, the same tracker without sensors),
``ikst`` (P, the IK sampling tracker of ch. 5), ``video-global`` (G, annealing without
sensors), ``global-sensor-cost`` (GS, annealing with the sensor term in the energy) and
``rejection`` (RS, annealing over particles rejection-sampled within 10° of the sensors) and
``hybrid`` (LS+P: the local hybrid tracker with IK-sampling recovery when it loses the body,
:mod:`.hybrid`).
"""

from __future__ import annotations

from pathlib import Path

from ..errors import ConfigError
from .local import LHTConfig, LocalHybridTracker
from .sampling import METHODS, IKSamplingTracker, IKSTConfig

TRACKERS = ("lht", "video-local", "ikst", "video-global", "global-sensor-cost", "rejection", "hybrid")
#: the thesis' short names (§5.5)
LABELS = {"video-local": "L", "lht": "LS", "video-global": "G", "ikst": "P",
          "global-sensor-cost": "GS", "rejection": "RS", "hybrid": "LS+P"}


def make_tracker(name: str, sequence, config: str | Path | dict | None = None):
    """A tracker for ``sequence`` (its body, cameras and IMU rig).

    Args:
        name: one of :data:`TRACKERS`.
        sequence: a loaded :class:`~posenet_hybrid.data.SyntheticSequence`.
        config: YAML path or dict of settings (``configs/lht.yaml`` / ``configs/ikst.yaml``;
            for ``hybrid`` ``configs/hybrid.yaml`` or the dict of
            :func:`~.hybrid.hybrid_settings`).
    """
    if name not in TRACKERS:
        raise ConfigError(f"unknown tracker {name!r}; available: {', '.join(TRACKERS)}")
    if name == "hybrid":
        from .hybrid import make_hybrid

        return make_hybrid(sequence, config)
    if name in METHODS:
        icfg = IKSTConfig.load(config)
        icfg.method = name
        return IKSamplingTracker(sequence.body(), sequence.cameras, sequence.rig, icfg)
    cfg = LHTConfig.load(config)
    if name == "video-local":
        cfg.use_sensors = False
    return LocalHybridTracker(sequence.body(), sequence.cameras, sequence.rig, cfg)
