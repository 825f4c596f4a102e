"""Inertial sensors: rig, bone offsets, orientation residuals, synthetic IMUs, clap sync.

Frames (thesis §3.2–3.3, §4.4.2): the IMU reports ``R_IS(t)``, sensor frame
``F^S`` → inertial frame ``F^I``; the tracker works in the tracking frame
``F^T``, ``R_TS = R_TI R_IS`` (Eq. 3.12), with ``R_TI`` a heading rotation about
the vertical (z in ``thesis31``). A bone's orientation is ``R_TB(x)`` (forward
kinematics) and the sensor sits on it with a constant offset ``R_BS``
(Eq. 4.9 / 5.10), so the tracking orientation is ``R̂_TS(x) = R_TB(x) R_BS``.
Quaternions are (w, x, y, z); rotations act on column vectors; SI units.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch

from .. import _ext
from .._npz import load_npz
from ..body.kinematics import KinematicChain
from ..body.skeleton import Skeleton
from ..errors import ConfigError, FormatError, PosenetWarning, ShapeError
from ..geometry import quaternion, so3
from .sync import synchronize  # noqa: F401  (re-exported; §3.3)
from .vmf import _native_sampler, sample_rotation_noise

GRAVITY = 9.81
"""Magnitude of gravity in m/s²; gravity is ``g = (0, 0, −GRAVITY)`` in ``F^T`` (z up)."""
VERTICAL = (0.0, 0.0, 1.0)
"""The world's vertical axis (``thesis31``: z up); heading rotations are about it."""
QUAT_TOLERANCE = 1e-3
"""Loaded quaternions whose norm differs from 1 by more are renormalised with a warning."""


class UnknownBoneError(ConfigError, KeyError):
    """A sensor is placed on a bone the skeleton does not have (a ConfigError and a KeyError)."""

    def __str__(self) -> str:
        return str(self.args[0]) if self.args else ""


# --------------------------------------------------------------------------- rig
class IMURig:
    """Where the IMUs sit: sensor name → bone name, tracking and validation sensors (§4.5, §5.3.1).

    Args:
        sensors: tracking sensors ``{name: bone}``, in order.
        validation: optional validation sensors ``{name: bone}`` (used only to
            evaluate, Eq. 5.40); names must differ from the tracking ones.
    """

    def __init__(self, sensors: dict[str, str], validation: dict[str, str] | None = None):
        validation = dict(validation or {})
        for label, group in (("sensors", sensors), ("validation", validation)):
            if not isinstance(group, dict) or not all(
                    isinstance(k, str) and isinstance(v, str) and k for k, v in group.items()):
                raise ConfigError(f"IMURig {label} must map sensor names to bone names, "
                                  f"got {group!r}")
        if not sensors:
            raise ConfigError("IMURig needs at least one tracking sensor")
        both = set(sensors) & set(validation)
        if both:
            raise ConfigError(f"sensor names used for tracking and validation: {sorted(both)}")
        self.sensors = dict(sensors)
        self.validation = validation

    @classmethod
    def thesis_indoor(cls) -> IMURig:
        """Ch. 4 / MPI08: five sensors on the lower legs, the hands (wrists) and the neck (§4.5)."""
        return cls({"left_shin": "left_shin", "right_shin": "right_shin",
                    "left_hand": "left_hand", "right_hand": "right_hand", "neck": "neck"})

    @classmethod
    def thesis_outdoor(cls) -> IMURig:
        """Ch. 5: tracking on back, forearms, shins; validation on chest, upper arms, thighs.

        The "back" sensor is on the ``pelvis`` bone: §5.4.1 takes the root joint's
        three rotations as passive parameters solved from one sensor, and in
        ``thesis31`` the root drives the pelvis (the abdomen hangs below the 3-DoF
        spine joint and would mix both). This gives the 31 − 15 = 16-dimensional
        manifold of ``presets.thesis31``.
        """
        return cls({"back": "pelvis", "left_forearm": "left_forearm",
                    "right_forearm": "right_forearm", "left_shin": "left_shin",
                    "right_shin": "right_shin"},
                   {"chest": "chest", "left_upper_arm": "left_upper_arm",
                    "right_upper_arm": "right_upper_arm", "left_thigh": "left_thigh",
                    "right_thigh": "right_thigh"})

    def _group(self, which: str) -> dict[str, str]:
        if which == "tracking":
            return self.sensors
        if which == "validation":
            return self.validation
        if which == "all":
            return {**self.sensors, **self.validation}
        raise ConfigError(f"which must be 'tracking', 'validation' or 'all', got {which!r}")

    def names(self, which: str = "tracking") -> tuple[str, ...]:
        """Sensor names of ``which`` ∈ {"tracking", "validation", "all" (tracking first)}."""
        return tuple(self._group(which))

    def bones(self, which: str = "tracking") -> tuple[str, ...]:
        """Bone name of each sensor of ``which``."""
        return tuple(self._group(which).values())

    def validate(self, skeleton: Skeleton) -> None:
        """Raise :class:`UnknownBoneError` (listing the valid bones) if a bone is missing."""
        bad = {s: b for s, b in self._group("all").items() if b not in skeleton.bone_names}
        if bad:
            raise UnknownBoneError(
                f"IMU rig: unknown bone(s) {bad} for skeleton {skeleton.name!r}; valid bones: "
                f"{', '.join(skeleton.bone_names)}")

    def bone_index(self, skeleton: Skeleton, which: str = "tracking") -> torch.Tensor:
        """``(S,)`` long tensor: index into ``skeleton.bone_names`` of each sensor's bone."""
        self.validate(skeleton)
        return torch.tensor([skeleton.bone_names.index(b) for b in self.bones(which)],
                            dtype=torch.long)

    def to_dict(self) -> dict:
        """JSON-ready ``{"sensors": {...}, "validation": {...}}``."""
        return {"sensors": dict(self.sensors), "validation": dict(self.validation)}

    @classmethod
    def from_dict(cls, d: dict) -> IMURig:
        """Inverse of :meth:`to_dict`; ConfigError on a malformed mapping."""
        if not isinstance(d, dict) or "sensors" not in d or set(d) - {"sensors", "validation"}:
            raise ConfigError(f"IMU rig must be {{'sensors': {{...}}, 'validation': {{...}}}}, "
                              f"got {d!r}")
        return cls(d["sensors"], d.get("validation"))

    def __eq__(self, other) -> bool:
        return isinstance(other, IMURig) and self.to_dict() == other.to_dict()


def sensor_rest_positions(skeleton: Skeleton, bone_index: torch.Tensor, offset: float = 0.04
                          ) -> torch.Tensor:
    """Rest-pose positions ``(S, 3)`` (m) of sensors: bone midpoint moved ``offset`` outward.

    The bone of joint ``j`` runs from ``q_j`` to the mean of its children's rest
    positions. Outward is the horizontal direction away from the root's vertical
    line; for bones on the midline (within 2 cm) it is −x, the back.
    """
    rest = skeleton.rest_positions
    up = torch.tensor(VERTICAL, dtype=rest.dtype)
    out = []
    for b in bone_index.tolist():
        j = skeleton.bone_joints[b]
        kids = skeleton.children[j]
        end = rest[list(kids)].mean(0) if kids else rest[j]
        mid = 0.5 * (rest[j] + end)
        radial = mid - rest[0]
        radial = radial - (radial @ up) * up
        if radial.norm() < 0.02:
            radial = torch.tensor([-1.0, 0.0, 0.0], dtype=rest.dtype)
        out.append(mid + offset * radial / radial.norm())
    return torch.stack(out)


# --------------------------------------------------------------------------- offsets, residuals
def _as_matrix(R: torch.Tensor, name: str) -> torch.Tensor:
    if R.shape[-1:] == (4,):
        return quaternion.to_matrix(R)
    if R.shape[-2:] == (3, 3):
        return R
    raise ShapeError(f"{name} must be (..., 4) (w, x, y, z) quaternions or (..., 3, 3) "
                     f"rotations, got {tuple(R.shape)}")


def estimate_offsets(R_TS0: torch.Tensor, R_TB0: torch.Tensor) -> torch.Tensor:
    """Sensor-to-bone offsets from the first frame, ``R_BS = R_TB(0)ᵀ R_TS(0)`` (Eq. 4.9).

    Eq. (5.10) is the same relation transposed, ``R_SB = R_TS(0)ᵀ R_TB(0)``.

    Args:
        R_TS0: ``(..., S, 3, 3)`` or ``(..., S, 4)`` (w, x, y, z) measured sensor orientations.
        R_TB0: ``(..., S, 3, 3)`` bone orientations of the first frame.

    Returns:
        ``(..., S, 3, 3)`` constant offsets ``R_BS``.

    Raises:
        ShapeError: a sensor has no (finite) sample in that frame — a lost sample would
            otherwise give a wrong offset that is trusted for the whole sequence. The
            trackers use :func:`update_offsets`, which estimates each sensor's offset at its
            own first sample instead.
    """
    R_TS0 = torch.as_tensor(R_TS0)
    lost = ~torch.isfinite(R_TS0).flatten(R_TS0.dim() - (1 if R_TS0.shape[-1] == 4 else 2)).all(-1)
    if bool(lost.any()):
        idx = lost.reshape(-1, lost.shape[-1]).any(0).nonzero().flatten().tolist()
        raise ShapeError(f"sensor(s) {idx} have no sample in the first frame; the sensor-to-bone "
                         "offsets (Eq. 4.9) are estimated there: start at a frame where every "
                         "tracking sensor has a sample")
    R_TS0 = _as_matrix(R_TS0, "R_TS0")
    R_TB0 = _as_matrix(R_TB0, "R_TB0")
    if R_TS0.shape != R_TB0.shape:
        raise ShapeError(f"R_TS0 {tuple(R_TS0.shape)} and R_TB0 {tuple(R_TB0.shape)} differ")
    return R_TB0.transpose(-1, -2) @ R_TS0.to(R_TB0.dtype)


def update_offsets(R_BS: torch.Tensor | None, known: torch.Tensor | None, R_TS: torch.Tensor,
                   R_TB: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Sensor-to-bone offsets (Eq. 4.9) per sensor, at the first frame where it has a sample.

    A sensor whose offset is not known yet and that has a finite sample in this frame gets
    ``R_BS = R_TB(t)ᵀ R_TS(t)`` (:func:`estimate_offsets` of that sensor); known offsets
    stay as they are (they are constant, §4.4.2). Sensors without a sample keep an
    unknown offset (an identity placeholder): the caller treats them as lost until then.

    Args:
        R_BS: ``(S, 3, 3)`` offsets so far, or None (none known: start of a sequence).
        known: ``(S,)`` bool, which offsets of ``R_BS`` are estimated (None with ``R_BS=None``).
        R_TS: ``(S, 4)`` (w, x, y, z) or ``(S, 3, 3)`` measured sensor orientations of the
            frame, NaN where a sample is lost.
        R_TB: ``(S, 3, 3)`` the tracker's bone orientations of the same frame.

    Returns:
        ``(R_BS (S, 3, 3), known (S,), new (S,))``: updated offsets (a new tensor where any
        changed) in ``R_TB``'s dtype, which are known now, and which were estimated in this
        call.
    """
    R_TS = torch.as_tensor(R_TS)
    R_TB = _as_matrix(torch.as_tensor(R_TB), "R_TB")
    S = R_TB.shape[0]
    if R_TB.dim() != 3 or R_TS.shape[0] != S:
        raise ShapeError(f"R_TS {tuple(R_TS.shape)} and R_TB {tuple(R_TB.shape)} must hold the same "
                         f"S sensors of one frame")
    if R_BS is None:
        R_BS = torch.eye(3, dtype=R_TB.dtype, device=R_TB.device).expand(S, 3, 3).clone()
        known = torch.zeros(S, dtype=torch.bool, device=R_TB.device)
    elif known is None or R_BS.shape != (S, 3, 3) or known.shape != (S,):
        raise ShapeError(f"R_BS must be ({S}, 3, 3) with known ({S},), got "
                         f"{tuple(R_BS.shape)} and {None if known is None else tuple(known.shape)}")
    valid = torch.isfinite(R_TS.reshape(S, -1)).all(-1)
    new = valid & ~known
    if bool(new.any()):
        R_BS = R_BS.clone()
        R_BS[new] = estimate_offsets(R_TS[new], R_TB[new]).to(R_BS.dtype)
        known = known | new
    return R_BS, known, new


def start_offsets(given: torch.Tensor | None, R_TS0: torch.Tensor, R_TB0: torch.Tensor
                  ) -> tuple[torch.Tensor, torch.Tensor, list]:
    """The offsets a tracker starts with: the given ones, the rest from frame 0 (Eq. 4.9).

    Args:
        given: ``(S, 3, 3)`` offsets estimated before tracking (``Sequence.sensor_offsets``,
            e.g. :func:`consensus_offsets` over several fitted frames), a NaN block for a
            sensor without one; or None (every offset from frame 0).
        R_TS0: ``(S, 4)`` (w, x, y, z) or ``(S, 3, 3)`` measured orientations of frame 0 (NaN
            where lost). R_TB0: ``(S, 3, 3)`` bone orientations of the start pose.

    Returns:
        ``(R_BS (S, 3, 3), known (S,), source)``: as :func:`update_offsets`, and per sensor
        where its offset came from: ``"given"``, ``0`` (frame 0) or None (not known yet: the
        tracker estimates it at its first sample).
    """
    R_TB0 = _as_matrix(torch.as_tensor(R_TB0), "R_TB0")
    S = R_TB0.shape[0]
    if given is None:
        R_BS, known = None, None
        have = torch.zeros(S, dtype=torch.bool)
    else:
        G = torch.as_tensor(given).to(R_TB0)
        if G.shape != (S, 3, 3):
            raise ShapeError(f"given sensor offsets must be ({S}, 3, 3), got {tuple(G.shape)}")
        have = torch.isfinite(G.flatten(1)).all(-1)
        if bool(have.any()) and not bool(so3.is_rotation(G[have], atol=1e-6).all()):
            raise ConfigError("given sensor offsets must be rotation matrices (or NaN for unknown)")
        eye = torch.eye(3, dtype=R_TB0.dtype, device=R_TB0.device)
        R_BS, known = torch.where(have[:, None, None], G, eye), have.clone()
    R_BS, known, new = update_offsets(R_BS, known, R_TS0, R_TB0)
    source = ["given" if bool(h) else (0 if bool(n) else None) for h, n in zip(have, new, strict=True)]
    return R_BS, known, source


def consensus_offsets(estimates: torch.Tensor, inlier_deg: float = 25.0
                      ) -> tuple[torch.Tensor, torch.Tensor]:
    """Sensor-to-bone offsets (Eq. 4.9) agreed on by several frames' estimates.

    Eq. (4.9) gives ``R_BS = R_TB(t)ᵀ R_TS(t)`` at any frame ``t`` whose pose is known; the
    offset is constant (§4.4.2), so estimates from frames whose poses were fitted
    independently agree where those poses are right and scatter where a fit went wrong (a
    limb found the wrong way round). Per sensor, the estimate with the most others within
    ``inlier_deg`` is the consensus (ties: the earlier frame); its inliers are averaged by the
    chordal L2 mean (``argmin Σ ‖R − R_k‖²_F``, the SVD projection of their sum onto SO(3)).

    Args:
        estimates: ``(K, S, 3, 3)`` offsets of ``K`` frames, a NaN block where a frame has no
            estimate for that sensor (a lost sample).
        inlier_deg: the largest angle (degrees) between two estimates that agree.

    Returns:
        ``(R_BS (S, 3, 3), inliers (K, S) bool)``; a sensor without any estimate gets a NaN
        block and no inliers.
    """
    E = torch.as_tensor(estimates)
    if E.dim() != 4 or E.shape[-2:] != (3, 3) or E.shape[0] < 1:
        raise ShapeError(f"estimates must be (K, S, 3, 3) with K >= 1, got {tuple(E.shape)}")
    if not (isinstance(inlier_deg, (int, float)) and 0 < inlier_deg <= 180):
        raise ConfigError(f"inlier_deg must be in (0, 180], got {inlier_deg!r}")
    K, S = E.shape[:2]
    valid = torch.isfinite(E.flatten(2)).all(-1)                                # (K, S)
    Ez = torch.where(valid[..., None, None], E, torch.eye(3, dtype=E.dtype, device=E.device))
    # angle between every pair of one sensor's estimates: cos = (tr(Aᵀ B) − 1) / 2
    cos = ((torch.einsum("ksij,lsij->skl", Ez, Ez) - 1.0) / 2.0).clamp(-1.0, 1.0)  # (S, K, K)
    agree = (cos >= math.cos(math.radians(inlier_deg))) & valid.T[:, :, None] & valid.T[:, None, :]
    best = agree.sum(-1).argmax(-1)                                               # (S,) first max
    inliers = agree[torch.arange(S), best].T.contiguous()                         # (K, S)
    M = (Ez * inliers[..., None, None]).sum(0)                                    # (S, 3, 3)
    R_BS = so3.project_to_so3(M)
    return torch.where(valid.any(0)[:, None, None], R_BS, torch.full_like(R_BS, float("nan"))), inliers


def _index(rig, skeleton: Skeleton, which: str) -> torch.Tensor:
    if isinstance(rig, IMURig):
        return rig.bone_index(skeleton, which)
    idx = torch.as_tensor(rig, dtype=torch.long)
    if idx.dim() != 1:
        raise ShapeError(f"bone index must be (S,), got {tuple(idx.shape)}")
    return idx


def sensor_orientations(chain: KinematicChain, x: torch.Tensor, rig, R_BS: torch.Tensor,
                        which: str = "tracking", bone_rotations: torch.Tensor | None = None
                        ) -> torch.Tensor:
    """Tracking orientations ``R̂_TS(x) = R_TB(x) R_BS`` (§4.4.2, Eq. 4.10): ``(..., S, 3, 3)``.

    Args:
        chain: forward kinematics of the body.
        x: ``(..., D)`` poses.
        rig: an :class:`IMURig` (sensors of ``which``) or an ``(S,)`` bone index.
        R_BS: ``(S, 3, 3)`` sensor-to-bone offsets.
        bone_rotations: optional ``(..., n_bones, 3, 3)`` ``chain.bone_rotations(x)`` (or a
            view of ``chain(x)``'s rotation blocks) where the caller already has them.
    """
    idx = _index(rig, chain.skeleton, which).to(x.device)
    if R_BS.shape != (len(idx), 3, 3):
        raise ShapeError(f"R_BS must be ({len(idx)}, 3, 3), got {tuple(R_BS.shape)}")
    R_TB = chain.bone_rotations(x) if bone_rotations is None else bone_rotations
    return R_TB[..., idx, :, :] @ R_BS.to(x)


def orientation_residual(R_pred: torch.Tensor, R_meas: torch.Tensor) -> torch.Tensor:
    """The 9 orientation residuals per sensor of Eq. (4.25)–(4.28): ``(..., S, 9)``.

    Eq. (4.25) asks the tracking sensor axes ``r̂_i^TS(x)`` (columns of
    ``R̂_TS(x)``) to match the measured axes ``r_i^TS(t)``; the residual is their
    difference, columns stacked: ``e[3(i−1)+k] = r_i^TS(t)[k] − r̂_i^TS(x)[k]``,
    i = 1..3. Its squared norm is the Frobenius cost of Eq. (4.10).

    Args:
        R_pred: ``(..., S, 3, 3)`` or ``(..., S, 4)`` (w, x, y, z) tracking orientations.
        R_meas: same shape, measured sensor orientations ``R_TS(t)`` (NaN rows give NaN).
    """
    R_pred, R_meas = _as_matrix(R_pred, "R_pred"), _as_matrix(R_meas, "R_meas")
    diff = R_meas.to(R_pred.dtype) - R_pred
    return diff.transpose(-1, -2).reshape(*diff.shape[:-2], 9)


def orientation_residual_jacobian(chain: KinematicChain, x: torch.Tensor, rig,
                                  R_BS: torch.Tensor, which: str = "tracking",
                                  bone_rotations: torch.Tensor | None = None) -> torch.Tensor:
    """``∂e/∂Δx (..., S, 9, D)`` of :func:`orientation_residual` at ``retract(x, Δx)``, Δx = 0.

    With ``R_TB(retract(x, Δx)) ≈ exp([J_ori Δx]^) R_TB(x)`` (Eq. 4.12,
    :meth:`KinematicChain.orientation_jacobian`), each tracking axis moves by
    ``[J_ori Δx]^ r̂_i`` (Eq. 4.26–4.28), so block ``i`` is ``+r̂_i^ J_ori``. The
    linear system of Eq. (4.8), ``J_sens Δx = e_sens``, uses ``J_sens = −∂e/∂Δx``.
    ``bone_rotations``: as in :func:`sensor_orientations`.
    """
    idx = _index(rig, chain.skeleton, which).to(x.device)
    R = sensor_orientations(chain, x, idx, R_BS, bone_rotations=bone_rotations)  # (..., S, 3, 3)
    Jw = chain.orientation_jacobian(x.reshape(-1, x.shape[-1]), idx)
    Jw = Jw.reshape(*R.shape[:-2], 3, x.shape[-1])
    cols = so3.hat(R.transpose(-1, -2))  # (..., S, 3 columns, 3, 3)
    J = cols @ Jw.unsqueeze(-3)  # (..., S, 3, 3, D)
    return J.reshape(*R.shape[:-2], 9, x.shape[-1])


# --------------------------------------------------------------------------- noise model
@dataclass
class IMUNoise:
    """Error sources of a synthetic IMU stream (§3.2.2, §5.4.3; BENCHMARK.md).

    Attributes:
        kappa: vMF concentration of the per-sample orientation noise
            ``q̃ = q ∘ q_w`` (Eq. 5.34); None = none.
        mounting: random fixed rotation ``R_BS`` of each sensor on its bone (else I).
        heading_misalignment_deg: heading ψ of the inertial frame in the tracking
            frame, ``R_TI = Rz(ψ)``; the stream reports ``R_IS = R_TIᵀ R_TS`` (Eq. 3.12).
        latency_ms: the orientation stream (Kalman-filter output, §3.2.2) shows
            at ``t`` the orientation at ``t − latency`` (slerp; held before frame 0).
        gyro_drift_deg_per_min: heading random walk per sensor, ``std = rate·√(t / 1 min)``.
        dropout_rate: about this fraction of ``(frame, sensor)`` samples is lost (NaN rows),
            lost in spans of ``dropout_span`` frames.
        dropouts: explicit spans ``(sensor name, start frame, stop frame)`` (stop excluded).
        seed: all randomness derives from it.
    """

    kappa: float | None = None
    mounting: bool = False
    heading_misalignment_deg: float = 0.0
    latency_ms: float = 0.0
    gyro_drift_deg_per_min: float = 0.0
    dropout_rate: float = 0.0
    dropout_span: int = 1
    dropouts: tuple = field(default_factory=tuple)
    seed: int = 0

    def __post_init__(self):
        if self.kappa is not None and not (isinstance(self.kappa, (int, float))
                                           and math.isfinite(self.kappa) and self.kappa > 0):
            raise ConfigError(f"IMUNoise.kappa must be a number > 0 or None, got {self.kappa!r}")
        for name in ("heading_misalignment_deg", "latency_ms", "gyro_drift_deg_per_min"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v)):
                raise ConfigError(f"IMUNoise.{name} must be a finite number, got {v!r}")
            if v < 0 and name != "heading_misalignment_deg":
                raise ConfigError(f"IMUNoise.{name} must be >= 0, got {v}")
        if not 0 <= self.dropout_rate < 1:
            raise ConfigError(f"IMUNoise.dropout_rate must be in [0, 1), got {self.dropout_rate}")
        if not (isinstance(self.dropout_span, int) and self.dropout_span >= 1):
            raise ConfigError(f"IMUNoise.dropout_span must be an int >= 1, got {self.dropout_span}")
        self.dropouts = tuple(tuple(d) for d in self.dropouts)
        for d in self.dropouts:
            if len(d) != 3 or not isinstance(d[0], str) or not all(
                    isinstance(v, int) and v >= 0 for v in d[1:]) or d[2] < d[1]:
                raise ConfigError(f"IMUNoise.dropouts entries must be (sensor, start, stop), "
                                  f"got {d!r}")

    @classmethod
    def indoor(cls, seed: int = 0) -> IMUNoise:
        """BENCHMARK.md indoor: κ = 10,000, random mounting, no latency/misalignment/drift."""
        return cls(kappa=10000.0, mounting=True, seed=seed)

    @classmethod
    def outdoor(cls, seed: int = 0) -> IMUNoise:
        """BENCHMARK.md outdoor: κ = 1,000, 25 ms latency, 5° heading, 0.5°/min drift."""
        return cls(kappa=1000.0, mounting=True, heading_misalignment_deg=5.0, latency_ms=25.0,
                   gyro_drift_deg_per_min=0.5, seed=seed)

    def to_dict(self) -> dict:
        """JSON-ready field values."""
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> IMUNoise:
        """Inverse of :meth:`to_dict`; ConfigError on unknown keys."""
        unknown = sorted(set(d) - set(cls.__dataclass_fields__))
        if unknown:
            raise ConfigError(f"unknown IMUNoise fields {unknown}")
        return cls(**d)


def _heading(angle: torch.Tensor) -> torch.Tensor:
    """(w, x, y, z) quaternions ``(..., 4)`` of rotations by ``angle (...)`` rad about z."""
    z = torch.zeros_like(angle)
    return torch.stack([torch.cos(angle / 2), z, z, torch.sin(angle / 2)], -1)


def _generators(seed: int, n: int) -> list[torch.Generator]:
    states = np.random.SeedSequence(seed).generate_state(n, dtype=np.uint64)
    return [torch.Generator().manual_seed(int(s) >> 1) for s in states]


def second_difference(p: torch.Tensor, fps: float) -> torch.Tensor:
    """Accelerations ``(T, ..., 3)`` of positions ``(T, ..., 3)`` sampled at ``fps`` (m/s²).

    Central ``(p[t+1] − 2p[t] + p[t−1])·fps²`` inside; at the edges the one-sided
    ``(2p0 − 5p1 + 4p2 − p3)·fps²`` (exact for cubics), or the 3-point stencil
    for T = 3; zeros for T < 3.
    """
    T = p.shape[0]
    a = torch.zeros_like(p)
    if T < 3:
        return a
    a[1:-1] = p[2:] - 2 * p[1:-1] + p[:-2]
    if T == 3:
        a[0], a[-1] = a[1], a[1]
    else:
        a[0] = 2 * p[0] - 5 * p[1] + 4 * p[2] - p[3]
        a[-1] = 2 * p[-1] - 5 * p[-2] + 4 * p[-3] - p[-4]
    return a * fps**2


def delay(q: torch.Tensor, frames: float) -> torch.Tensor:
    """Stream ``(T, ..., 4)`` (w, x, y, z) delayed by ``frames``: out[t] = slerp at ``t − frames``.

    Times before frame 0 hold the first sample; a whole number of frames is an
    exact shift.
    """
    T = q.shape[0]
    if frames == 0 or T == 1:
        return q.clone()
    u = torch.arange(T, dtype=torch.float64, device=q.device) - frames
    u = u.clamp(0, T - 1)
    i0 = u.floor().long().clamp(max=T - 2)
    s = (u - i0).to(q.dtype).reshape(T, *([1] * (q.dim() - 2)))
    return quaternion.slerp(q[i0], q[i0 + 1], s.expand(q.shape[:-1]))


# --------------------------------------------------------------------------- data
@dataclass
class IMUData:
    """A recorded or simulated IMU stream.

    Attributes:
        quats: ``(T, S, 4)`` (w, x, y, z) measured orientations; NaN rows are dropouts.
            Checked and normalised on construction by
            :func:`~posenet_hybrid.geometry.quaternion.validate_unit` (a zero, infinite or
            partly NaN row raises :class:`ShapeError`; norms off by > 1e-3 warn).
        accel: ``(T, S, 3)`` specific force in the sensor frame, m/s² (gravity included,
            ``R_TSᵀ (a_T − g)``; (0, 0, +9.81) rotated into the sensor frame at rest).
        fps: samples per second.
        names: ``S`` sensor names.
        R_BS_true: ``(S, 3, 3)`` true mounting of each sensor (simulation only).
        truth: ``(T, S, 4)`` noise-free ``R_TS`` (simulation only).
    """

    quats: torch.Tensor
    accel: torch.Tensor
    fps: float
    names: tuple[str, ...]
    R_BS_true: torch.Tensor | None = None
    truth: torch.Tensor | None = None

    def __post_init__(self):
        self.names = tuple(self.names)
        T, S = self.quats.shape[:2] if self.quats.dim() == 3 else (None, None)
        if self.quats.shape != (T, S, 4) or self.accel.shape != (T, S, 3) or len(self.names) != S:
            raise ShapeError(f"IMUData needs quats (T, S, 4), accel (T, S, 3) and S names; got "
                             f"{tuple(self.quats.shape)}, {tuple(self.accel.shape)}, "
                             f"{len(self.names)} names")
        # unit quaternions, whole-NaN rows = dropouts (zero / partly NaN rows raise ShapeError)
        self.quats = quaternion.validate_unit(self.quats, name="IMUData.quats", tol=QUAT_TOLERANCE,
                                              allow_nan_rows=True, dims=("frame", "sensor"),
                                              labels=self.names, stacklevel=4)

    @property
    def valid(self) -> torch.Tensor:
        """``(T, S)`` bool: the sample arrived (no NaN in its quaternion)."""
        return ~torch.isnan(self.quats).any(-1)

    @property
    def n_dropped(self) -> int:
        """Number of lost ``(frame, sensor)`` samples."""
        return int((~self.valid).sum())

    def matrices(self) -> torch.Tensor:
        """``(T, S, 3, 3)`` measured rotation matrices ``R_TS``."""
        return quaternion.to_matrix(self.quats)

    def select(self, names) -> IMUData:
        """The sensors ``names`` (in that order)."""
        try:
            k = [self.names.index(n) for n in names]
        except ValueError:
            raise KeyError(f"unknown sensor in {list(names)}; have {list(self.names)}") from None
        pick = lambda t, dim: None if t is None else t.index_select(
            dim, torch.tensor(k, device=t.device))
        return IMUData(pick(self.quats, 1), pick(self.accel, 1), self.fps, tuple(names),
                       pick(self.R_BS_true, 0), pick(self.truth, 1))

    def save(self, path: str | Path) -> None:
        """Write an ``.npz`` with quats, accel, names, fps (and truth, R_BS_true if set)."""
        arrays = {"quats": self.quats.detach().cpu().numpy(),
                  "accel": self.accel.detach().cpu().numpy(),
                  "names": np.array(self.names, dtype=str), "fps": np.array(float(self.fps))}
        if self.truth is not None:
            arrays["truth"] = self.truth.detach().cpu().numpy()
        if self.R_BS_true is not None:
            arrays["R_BS_true"] = self.R_BS_true.detach().cpu().numpy()
        with open(path, "wb") as f:
            np.savez(f, **arrays)

    @classmethod
    def load(cls, path: str | Path, fps: float | None = None) -> IMUData:
        """Read an ``.npz`` written by :meth:`save` (or by hand: quats, accel, names[, fps]).

        Validation: FormatError naming the file and field for a missing field or
        wrong shape, for zero, infinite or partly-NaN quaternions, or non-finite
        accelerations outside dropout rows (all four components NaN). Quaternions
        are renormalised by :func:`~posenet_hybrid.geometry.quaternion.validate_unit`,
        with a :class:`~posenet_hybrid.errors.PosenetWarning` if a norm is off by more
        than 1e-3.
        ``fps`` overrides / supplies the rate.
        """
        data = load_npz(path)
        for k in ("quats", "accel", "names"):
            if k not in data:
                raise FormatError(path, f"missing field {k!r} (have {sorted(data)})")
        q, a, names = data["quats"], data["accel"], data["names"]
        if q.ndim != 3 or q.shape[2] != 4 or not np.issubdtype(q.dtype, np.floating):
            raise FormatError(path, f"field 'quats' must be float (T, S, 4), got {q.shape}")
        T, S = q.shape[:2]
        if a.shape != (T, S, 3) or not np.issubdtype(a.dtype, np.floating):
            raise FormatError(path, f"field 'accel' must be float ({T}, {S}, 3), got {a.shape}")
        if names.shape != (S,) or names.dtype.kind != "U":
            raise FormatError(path, f"field 'names' must be ({S},) strings, got {names.shape} "
                                    f"{names.dtype}")
        if fps is None:
            if "fps" not in data:
                raise FormatError(path, "missing field 'fps' (or pass fps=)")
            f = data["fps"]
            if f.shape not in ((), (1,)) or f.dtype.kind not in "iuf":
                raise FormatError(path, f"field 'fps' must be one number (samples per second), "
                                        f"got {f.dtype} {f.shape}")
            fps = float(f.reshape(()))
        if not (math.isfinite(fps) and fps > 0):
            raise FormatError(path, f"field 'fps' must be positive, got {fps}")
        drop = np.isnan(q).all(-1)
        qt = quaternion.validate_unit(torch.from_numpy(q), name="field 'quats'", path=path,
                                      tol=QUAT_TOLERANCE, allow_nan_rows=True,
                                      dims=("frame", "sensor"), labels=names.tolist(), stacklevel=3)
        if not np.isfinite(a[~drop]).all():
            raise FormatError(path, "field 'accel': non-finite values outside dropout rows")
        opt = {}
        for k, shape in (("truth", (T, S, 4)), ("R_BS_true", (S, 3, 3))):
            if k in data:
                if data[k].shape != shape or not np.issubdtype(data[k].dtype, np.floating):
                    raise FormatError(path, f"field {k!r} must be float {shape}, got "
                                            f"{data[k].dtype} {data[k].shape}")
                opt[k] = torch.from_numpy(data[k])
        return cls(qt, torch.from_numpy(a), fps, tuple(str(n) for n in names), **opt)


# --------------------------------------------------------------------------- simulation
def _random_rotations(n: int, generator: torch.Generator) -> torch.Tensor:
    """``n`` uniformly distributed (w, x, y, z) unit quaternions ``(n, 4)``, float64."""
    g = torch.randn(n, 4, generator=generator, dtype=torch.float64)
    return quaternion.normalize(g)


def _warn_if_eager_noise_stream() -> None:
    """The compiled vMF sampler and its eager reference draw the same distribution from different
    random streams, so a synthetic sequence's IMU noise depends on which one runs: say so when it
    is the eager one (RESULTS.md's sequences were drawn by the compiled sampler)."""
    if _native_sampler(None) is None:       # the sampler's own test (CPU noise)
        warnings.warn("simulate_imu: the compiled vMF sampler is not in use "
                      f"({_ext.load_error('vmf') or 'unavailable'}); the IMU noise is drawn by the eager "
                      "sampler, another random stream of the same distribution, so this synthetic "
                      "sequence differs from the one the compiled sampler gives for the same seed "
                      "(RESULTS.md's)", PosenetWarning, stacklevel=3)


def simulate_imu(motion, rig: IMURig, noise: IMUNoise | None = None,
                 chain: KinematicChain | None = None, sensor_offset: float = 0.04) -> IMUData:
    """Synthetic IMU stream of all sensors of ``rig`` (tracking, then validation).

    The truth is ``R_TS(t) = R_TB(x_t) R_BS`` (Eq. 4.9); the stream is
    ``q̃(t) = Rz(δ_s(t) − ψ) ∘ q_TS(t − latency) ∘ q_w`` — heading drift δ and
    misalignment ψ (Eq. 3.12) act in the inertial frame, vMF noise ``q_w``
    (Eq. 5.34) in the sensor frame. Accelerations are the specific force
    ``R_TSᵀ(a_T − g)`` of the sensor point (:func:`sensor_rest_positions`),
    ``a_T`` by :func:`second_difference`, in the true (undelayed) sensor frame.
    Dropout samples are NaN in ``quats`` and ``accel``. Batched over frames;
    deterministic from ``noise.seed``.

    Args:
        motion: a :class:`~posenet_hybrid.body.motion.Motion` (poses ``(T, D)``, fps).
        rig: sensor placement.
        noise: error model (None: noise-free, identity mounting).
        chain: forward kinematics (default: ``KinematicChain(motion.skeleton)`` in the
            poses' dtype); the poses are converted to its dtype.
        sensor_offset: distance (m) of the sensor point outward from the bone midpoint.

    Returns:
        :class:`IMUData` in the chain's dtype, with ``truth`` and ``R_BS_true``.
    """
    noise = noise or IMUNoise()
    skel = motion.skeleton
    if chain is None:
        chain = KinematicChain(skel).to(motion.poses.dtype)
    dtype = chain.rest.dtype
    x = motion.poses.to(dtype)
    T, fps = x.shape[0], float(motion.fps)
    names = rig.names("all")
    idx = rig.bone_index(skel, "all").to(x.device)
    S = len(idx)
    g_mount, g_drift, g_vmf, g_drop = _generators(noise.seed, 4)

    if noise.mounting:
        R_BS = quaternion.to_matrix(_random_rotations(S, g_mount))
    else:
        R_BS = torch.eye(3, dtype=torch.float64).expand(S, 3, 3).clone()
    R_BS = R_BS.to(x)
    G = chain(x)[:, idx]  # (T, S, 4, 4)
    R_TS = G[..., :3, :3] @ R_BS
    truth = quaternion.from_matrix(R_TS)

    p0 = sensor_rest_positions(skel, idx.cpu(), sensor_offset).to(x)
    p = (G[..., :3, :3] @ p0[..., None])[..., 0] + G[..., :3, 3]
    g = torch.tensor([0.0, 0.0, -GRAVITY], dtype=dtype, device=x.device)
    a_T = second_difference(p, fps)
    accel = (R_TS.transpose(-1, -2) @ (a_T - g)[..., None])[..., 0]

    shift = noise.latency_ms * 1e-3 * fps
    shift = float(round(shift)) if abs(shift - round(shift)) < 1e-9 else shift
    q = delay(truth, shift)
    heading = torch.full((T, S), -math.radians(noise.heading_misalignment_deg), dtype=torch.float64)
    if noise.gyro_drift_deg_per_min > 0 and T > 1:
        sigma = math.radians(noise.gyro_drift_deg_per_min) * math.sqrt(1.0 / (60.0 * fps))
        steps = torch.randn(T - 1, S, generator=g_drift, dtype=torch.float64) * sigma
        heading[1:] += torch.cumsum(steps, 0)
    if noise.heading_misalignment_deg != 0 or noise.gyro_drift_deg_per_min > 0:
        q = quaternion.multiply(_heading(heading).to(q), q)
    if noise.kappa is not None:
        _warn_if_eager_noise_stream()
        qw = sample_rotation_noise(T * S, float(noise.kappa), g_vmf, dtype=torch.float64)
        q = quaternion.multiply(q, qw.reshape(T, S, 4).to(q))
    q = torch.where(q[..., :1] < 0, -q, q)

    lost = torch.zeros(T, S, dtype=torch.bool)
    if noise.dropout_rate > 0:
        start = torch.rand(T, S, generator=g_drop, dtype=torch.float64) < (
            noise.dropout_rate / noise.dropout_span)
        for k in range(noise.dropout_span):
            lost[k:] |= start[:T - k]
    for name, a, b in noise.dropouts:
        if name not in names:
            raise ConfigError(f"IMUNoise.dropouts: unknown sensor {name!r}; sensors: {names}")
        lost[a:b, names.index(name)] = True
    lost = lost.to(x.device)
    q = q.masked_fill(lost[..., None], float("nan"))
    accel = accel.masked_fill(lost[..., None], float("nan"))
    return IMUData(q, accel, fps, names, R_BS, truth)
