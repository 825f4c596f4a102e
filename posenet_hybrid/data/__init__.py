"""Synthetic scenes and data sets (thesis §4.5, §5.5; ``../shared/BENCHMARK.md``).

Submodules: :mod:`procedural` (built-in motions), :mod:`rigs` (camera rigs),
:mod:`render` (silhouettes and colour images), :mod:`noise` (outdoor
segmentation noise, illumination), :mod:`sequence` (on-disk format and
loader), :mod:`synth` (the benchmark generator and the ``synth`` command).
"""

from .sequence import SyntheticSequence
from .types import Observation, Sequence

__all__ = ["Observation", "Sequence", "SyntheticSequence"]
