"""How the annealer of :class:`~.sampling.IKSamplingTracker` searches: one strategy per method of §5.5.

Every strategy answers three questions for one frame, given the tracker's state
(its body chain, sensor offsets ``R_BS``, image energy ``trk.image_energy`` — silhouette
plus optional appearance term, Eq. 5.36 —, generator):

- ``energy(trk, quats)``: the annealer's ``particles -> (energies (B,), full poses (B, D))``;
- ``start(trk, propose, particles, quats, stats)``: the particles the search starts from
  (in its own coordinates) and the diffusion the annealer uses (None: Gaussian);
- ``prepare(trk)``: what it builds once per sequence, after the offsets are known.

=================  =====================================================================
``ikst`` (P)        :class:`ManifoldSearch`: the 16 manifold coordinates (Eq. 5.8); each
                    particle mapped back with a fresh vMF sensor-noise sample and ``g⁻¹``
``video-global``    :class:`FullSpaceSearch`: all 31 parameters, image term only
(G)
``global-sensor-``  :class:`SensorCostSearch`: all 31 parameters, ``µ1 E_im + µ2 E2_sens``
``cost`` (GS)
``rejection`` (RS)  :class:`RejectionSearch`: all 31 parameters, every particle redrawn until
                    each tracking sensor is within the tolerance (time budget per frame)
=================  =====================================================================

Quaternions are (w, x, y, z); poses ``(B, D)`` float64.
"""

from __future__ import annotations

import time

import torch

from .annealing import diffuse
from .baselines import accept_within, global_sensor_energy, rejection_sample
from .manifold import ManifoldMap

__all__ = ["STRATEGIES", "FullSpaceSearch", "ManifoldSearch", "RejectionSearch", "SensorCostSearch"]


class FullSpaceSearch:
    """G: anneal over the full pose, weighted by the silhouette cost alone (no sensors)."""

    uses_sensors = False

    def prepare(self, trk) -> None:
        pass

    def energy(self, trk, quats):
        def full_space(x):
            x = trk.skeleton.clamp_to_limits(x)
            return trk.image_energy(x), x

        return full_space

    def start(self, trk, propose, particles, quats, stats: list):
        return propose(particles), None


class SensorCostSearch(FullSpaceSearch):
    """GS: the full pose, energy ``(1 − µ2) E_im + µ2 E2_sens`` (piecewise-linear sensor term)."""

    uses_sensors = True

    def energy(self, trk, quats):
        cfg = trk.cfg

        def sensor_cost(x):
            x = trk.skeleton.clamp_to_limits(x)
            e_sens = global_sensor_energy(trk.sensor_angles(x, quats), cfg.sensor_knee_deg, cfg.sensor_slope)
            return (1 - cfg.sensor_weight) * trk.image_energy(x) + cfg.sensor_weight * e_sens, x

        return sensor_cost


class RejectionSearch(FullSpaceSearch):
    """RS: the full pose; proposals and diffusions redrawn until every tracking sensor is within
    ``rejection_tol_deg``. All rejection sampling of one frame shares ``rejection_budget_s``;
    once it is spent, every later call proposes once and keeps what it gets."""

    uses_sensors = True

    def start(self, trk, propose, particles, quats, stats: list):
        cfg = trk.cfg
        deadline = time.perf_counter() + cfg.rejection_budget_s

        def accept(x):
            return accept_within(trk.sensor_angles(trk.skeleton.clamp_to_limits(x), quats),
                                 cfg.rejection_tol_deg)

        def constrained(prop, x):
            left = max(deadline - time.perf_counter(), 1e-9)
            out, _, st = rejection_sample(prop, accept, x, left, generator=trk.gen)
            stats.append(st)
            return out

        def diffusion(x, cov):
            return constrained(lambda s: diffuse(s, cov, trk.gen), x)

        return constrained(propose, particles), diffusion


class ManifoldSearch:
    """P (Alg. 2): anneal over the manifold coordinates ``g(x)``; energies of ``g⁻¹`` with noise."""

    uses_sensors = True

    def prepare(self, trk) -> None:
        trk.manifold = ManifoldMap(trk.skeleton, trk.imu_rig, trk.R_BS, dtype=torch.float64)

    def energy(self, trk, quats):
        cfg = trk.cfg

        def manifold_space(xa):
            x = trk.manifold.sample_manifold(xa, quats, model=cfg.noise, kappa=cfg.kappa,
                                             sigma=cfg.sigma, generator=trk.gen, limits=True)
            x = torch.nan_to_num(x.double())
            return trk.image_energy(x), x

        return manifold_space

    def start(self, trk, propose, particles, quats, stats: list):
        return trk.manifold.g(propose(particles)), None


#: method name → strategy (``IKSTConfig.method``)
STRATEGIES = {"ikst": ManifoldSearch(), "video-global": FullSpaceSearch(),
              "global-sensor-cost": SensorCostSearch(), "rejection": RejectionSearch()}

