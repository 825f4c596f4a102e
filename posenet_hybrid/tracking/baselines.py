"""The hybrid global baselines of thesis §5.5: GS (sensor term in the weighting) and RS (rejection sampling).

* **GS** anneals over all 31 parameters like the video-only G, with the energy
  ``E(x) = µ1 E_im(x) + µ2 E2_sens(x)``. ``E2_sens`` is, per tracking sensor, a
  piecewise increasing linear function of the geodesic angle ``θ`` between the
  measured and the predicted sensor orientation — slope 1 up to 10°, ×5 above
  (:func:`piecewise_sensor_penalty`) — averaged over the sensors and divided by
  π so that it is in the units of the image term (``[0, 1]`` for small errors).
* **RS** draws particles from ``p(x_t | z_sens)`` by rejection: a proposal is
  accepted when every tracking sensor's angle is within 10° (:func:`accept_within`);
  :func:`rejection_sample` redraws the rejected ones until all are accepted or a
  time budget is spent, and says how many it had to draw. Its cost grows with
  the number of constrained degrees of freedom (Fig. 5.15b), which
  ``scripts/eval_ik_tracker.py`` measures against IK sampling.

Quaternions are (w, x, y, z); angles in radians unless a name says ``_deg``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import torch

from ..body.kinematics import KinematicChain
from ..errors import ConfigError, ShapeError
from ..geometry import quaternion
from ..geometry.distances import geodesic
from ..sensors.imu import sensor_orientations


def sensor_angle_errors(chain: KinematicChain, x: torch.Tensor, bones: torch.Tensor, R_BS: torch.Tensor,
                        measured: torch.Tensor) -> torch.Tensor:
    """Geodesic angle between predicted and measured sensor orientations: ``(B, S)`` radians.

    Args:
        chain: forward kinematics of the body.
        x: ``(B, D)`` poses.
        bones: ``(S,)`` bone index of each sensor.
        R_BS: ``(S, 3, 3)`` sensor-to-bone offsets.
        measured: ``(S, 4)`` measured (w, x, y, z) sensor orientations or ``(S, 3, 3)``.
            A sensor whose measurement is NaN (dropped) gets angle 0: it constrains nothing.
    """
    if x.dim() != 2:
        raise ShapeError(f"x must be (B, D), got {tuple(x.shape)}")
    missing = ~torch.isfinite(measured).flatten(1).all(1)
    if measured.shape[-1] == 4:                   # a lost sample stands in as the identity ...
        identity = torch.tensor([1.0, 0.0, 0.0, 0.0], dtype=measured.dtype, device=measured.device)
        R_meas = quaternion.to_matrix(torch.where(missing[:, None], identity, measured))
    else:
        R_meas = torch.where(missing[:, None, None], torch.eye(3, dtype=measured.dtype,
                                                               device=measured.device), measured)
    if R_meas.shape != (len(bones), 3, 3):
        raise ShapeError(f"measured must be ({len(bones)}, 4) or ({len(bones)}, 3, 3), "
                         f"got {tuple(measured.shape)}")
    R_meas = R_meas.to(x)
    theta = geodesic(sensor_orientations(chain, x, bones, R_BS), R_meas)
    return torch.where(missing.to(x.device), torch.zeros_like(theta), theta)   # ... and counts 0


def piecewise_sensor_penalty(theta: torch.Tensor, knee_deg: float = 10.0, slope: float = 5.0
                             ) -> torch.Tensor:
    """GS's penalty of an angular error (§5.5): ``θ`` up to the knee, ``slope`` times steeper above.

    ``f(θ) = θ`` for ``θ ≤ θ_k``, ``θ_k + slope · (θ − θ_k)`` above; same shape as ``theta`` (radians).
    """
    k = math.radians(knee_deg)
    return torch.where(theta <= k, theta, k + slope * (theta - k))


def global_sensor_energy(theta: torch.Tensor, knee_deg: float = 10.0, slope: float = 5.0) -> torch.Tensor:
    """``E2_sens`` of GS: the mean penalty over the sensors, divided by π: ``(B, S) -> (B,)``."""
    return piecewise_sensor_penalty(theta, knee_deg, slope).mean(-1) / math.pi


def accept_within(theta: torch.Tensor, tol_deg: float = 10.0) -> torch.Tensor:
    """RS's acceptance: every sensor's angle within ``tol_deg``: ``(B, S) -> (B,)`` bool."""
    return (theta <= math.radians(tol_deg)).all(-1)


@dataclass
class RejectionStats:
    """What one :func:`rejection_sample` call did.

    Attributes:
        accepted: particles that satisfy the constraints at the end (≤ N).
        proposed: proposals drawn in all.
        seconds: wall time spent.
        exhausted: True when the time budget ended the sampling before all were accepted.
        draw_acceptance: share of all proposals that satisfied the constraints (an
            estimate of the acceptance probability of the proposal distribution).
    """

    accepted: int
    proposed: int
    seconds: float
    exhausted: bool
    draw_acceptance: float = 0.0

    @property
    def acceptance_rate(self) -> float:
        """Particles accepted / proposals drawn (0 if nothing was proposed)."""
        return self.accepted / self.proposed if self.proposed else 0.0


def rejection_sample(propose: Callable[[torch.Tensor], torch.Tensor],
                     accept: Callable[[torch.Tensor], torch.Tensor], x: torch.Tensor,
                     budget_s: float = float("inf"), max_rounds: int = 100_000,
                     max_batch: int = 16384, generator: torch.Generator | None = None
                     ) -> tuple[torch.Tensor, torch.Tensor, RejectionStats]:
    """Redraw every rejected particle until all are accepted or the budget is spent (RS, §5.5).

    The proposal distribution is the mixture ``(1/N) Σ_i propose(x_i)`` (for a tracker: the
    dynamic prior of the particle set). The first round proposes once from every source;
    each later round draws ``k`` proposals for every still-rejected particle, from sources
    picked uniformly at random, in one batch, and keeps the first accepted one;
    ``k ≈ 1.5 / (acceptance rate so far)``, capped so that a round holds at most ``max_batch``
    proposals. The accepted samples follow the mixture truncated to the constraints.

    Args:
        propose: ``(n, d) -> (n, d)``: one fresh proposal per given source row (e.g. the
            diffusion of the particle), batched.
        accept: ``(n, d) -> (n,)`` bool.
        x: ``(N, d)`` the sources.
        generator: picks the sources of the later rounds.
        budget_s: wall-time budget in seconds.
        max_rounds: a bound on the rounds whatever the budget.
        max_batch: most proposals per round.

    Returns:
        ``(samples (N, d), accepted (N,) bool, stats)``: rejected rows hold their last proposal.
    """
    if not budget_s > 0:
        raise ConfigError(f"budget_s must be > 0, got {budget_s}")
    t0 = time.perf_counter()
    out = propose(x)
    ok = accept(out).clone()
    proposed, accepted_draws, rounds = len(x), int(ok.sum()), 1
    while not bool(ok.all()) and rounds < max_rounds and time.perf_counter() - t0 < budget_s:
        bad = (~ok).nonzero()[:, 0]
        nb = len(bad)
        rate = max(accepted_draws / proposed, 1e-4)
        k = int(min(max(1, math.ceil(1.5 / rate)), max(1, max_batch // nb)))
        src = torch.randint(len(x), (k * nb,), generator=generator, device=x.device)
        new = propose(x[src]).view(k, nb, -1)
        good = accept(new.flatten(0, 1)).view(k, nb)
        hit = good.any(0)
        first = good.float().argmax(0)              # first accepted candidate of each particle
        pick = new[first, torch.arange(nb)]
        out[bad] = torch.where(hit[:, None], pick, new[-1])
        ok[bad] = hit
        proposed += k * nb
        accepted_draws += int(good.sum())
        rounds += 1
    secs = time.perf_counter() - t0
    stats = RejectionStats(int(ok.sum()), proposed, secs, not bool(ok.all()))
    stats.draw_acceptance = accepted_draws / proposed
    return out, ok, stats
