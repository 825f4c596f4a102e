"""The manifold of poses that satisfy the IMU orientations, and its sensor-noise model (§5.4.1, §5.4.3).

With ``N_s`` orientation sensors, each fixing the orientation of the bone it
sits on, the ``D``-dimensional pose ``x`` is split into active parameters
``x_a`` (``d = D − 3N_s``, the manifold coordinates) and passive parameters
``x_p`` solved in closed form from ``x_a`` and the sensors (Eq. 5.8–5.9):
``g(x) = x_a``, ``g⁻¹(x_a, z_sens) = (x_a, f(x_a, z_sens))``. The passive set
holds, per sensor, the free 3-DoF joint of its kinematic branch closest to the
root (Eq. 5.12–5.14) — for the thesis' outdoor rig on ``thesis31`` the root
rotation (back sensor on the pelvis), both shoulders (forearm sensors) and
both hips (shin sensors): 15 passive, 16 active parameters.

Root coordinates: the pose vector stores the root as a twist ``(v, ω)``
(``x[:6]``, ``G_root = se3.exp(x[:6])``). Here the root **position** (the posed
root joint, ``R_root q_0 + t``, metres) is always active; the root rotation
vector ``ω = x[3:6]`` is passive when a sensor's branch starts at the root and
active otherwise. Conversions to and from the twist keep the position exact.

Sensor noise (Eq. 5.33–5.35): ``"vmf"`` rotates each sensor quaternion of each
particle by a von Mises-Fisher sample about the identity, ``q̃ = q ∘ q_w``
(Eq. 5.34), before ``g⁻¹``; ``"gaussian"`` (GN of §5.5) adds Gaussian noise to
the passive parameters after ``g⁻¹``; ``"none"`` uses the measurements as they
are. Quaternions are (w, x, y, z); rotations act on column vectors.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import nn

from .. import _ext
from ..body.skeleton import Skeleton
from ..errors import ConfigError, ShapeError, check_last_dims
from ..geometry import quaternion, so3
from ..geometry.quaternion import about_axis_components as q_axis
from ..geometry.quaternion import conjugate_components as q_conj
from ..geometry.quaternion import multiply_components as q_mul
from ..geometry.quaternion import normalize_components as q_normalize
from ..geometry.quaternion import rotate_components as q_rotate
from ..geometry.quaternion import to_axis_angle_components as q_log
from ..sensors.imu import IMURig
from ..sensors.vmf import perturb_quaternions
from . import ik

__all__ = ["NOISE_MODELS", "ManifoldMap", "SensorBranch", "perturb_sensors", "plan_branches",
           "vmf_equivalent_sigma"]

NOISE_MODELS = ("vmf", "gaussian", "none")
_ORTHO_TOL = 1e-6


def vmf_equivalent_sigma(kappa: float) -> float:
    """Per-component standard deviation (rad) of the rotation vector of vMF noise, ``2/√κ``.

    For large κ the density ``∝ exp(κ cos(θ/2)) ≈ exp(κ − κθ²/8)`` (Eq. 5.35)
    makes the rotation vector of ``q_w`` approximately ``N(0, (4/κ) I)``; this is
    the "equivalent dispersion" used for the Gaussian noise model (κ = 1000 →
    3.6° per component, mean angle 5.8°).
    """
    if not (isinstance(kappa, (int, float)) and math.isfinite(kappa) and kappa > 0):
        raise ConfigError(f"kappa must be a number > 0, got {kappa!r}")
    return 2.0 / math.sqrt(kappa)


def perturb_sensors(quats: torch.Tensor, n_particles: int | None = None, model: str = "vmf",
                    kappa: float = 1000.0, generator: torch.Generator | None = None
                    ) -> torch.Tensor:
    """Per-particle sensor measurements under a noise model (§5.4.3, Eq. 5.34).

    Args:
        quats: ``(S, 4)`` measured (w, x, y, z) sensor orientations ``q_TS`` of one
            frame, or ``(B, S, 4)`` already one set per particle.
        n_particles: ``B`` for ``(S, 4)`` input (required there); for ``(B, S, 4)``
            input None or ``B``.
        model: ``"vmf"`` — ``q̃ = q ∘ q_w`` with an independent ``q_w`` per particle
            and sensor drawn from the von Mises-Fisher distribution on S³ about the
            identity with concentration ``kappa`` (Eq. 5.33–5.34); ``"gaussian"`` and
            ``"none"`` — the measurements unchanged (the Gaussian model perturbs the
            passive angles after ``g⁻¹``, see :meth:`ManifoldMap.sample_manifold`).
        kappa: vMF concentration (the thesis uses 1000).
        generator: ``torch.Generator`` on the quaternions' device.

    Returns:
        ``(B, S, 4)`` unit (w, x, y, z) quaternions (``w ≥ 0`` for ``"vmf"``).
    """
    check_last_dims("quats", quats, (4,))
    if model not in NOISE_MODELS:
        raise ConfigError(f"unknown sensor noise model {model!r}; use one of {NOISE_MODELS}")
    if quats.dim() == 2:
        if isinstance(n_particles, bool) or not isinstance(n_particles, int) or n_particles < 0:
            raise ShapeError(f"n_particles must be an int >= 0 for (S, 4) quats, got {n_particles!r}")
        q = quats.expand(n_particles, *quats.shape)
    elif quats.dim() == 3:
        if n_particles is not None and n_particles != quats.shape[0]:
            raise ShapeError(f"quats has {quats.shape[0]} particles but n_particles = {n_particles}")
        q = quats
    else:
        raise ShapeError(f"quats must be (S, 4) or (B, S, 4), got {tuple(quats.shape)}")
    if model == "vmf":
        return perturb_quaternions(q.contiguous(), kappa, generator)
    return q.clone()


@dataclass(frozen=True)
class SensorBranch:
    """How one tracking sensor constrains the pose (Eq. 5.12–5.13).

    The sensor's bone rotation is ``R_root · Π above · R_j · Π below`` (products
    of the DoF rotations ``exp(θ_i ω̂_i)`` in the listed order), where ``R_j`` is
    the passive joint's rotation: the root rotation itself when
    ``passive_joint == 0`` (then ``above`` is empty), else the ball joint of DoFs
    ``passive_dofs``.

    Attributes:
        sensor: sensor name; bone: bone index; passive_joint: joint index (0 = root rotation);
        passive_dofs: DoF indices of the ball joint (empty for the root);
        above, below: DoF indices (into ``x[6:]``) before and after it on the path;
        level: solve order (sensors of level k use passive joints of levels < k).
    """

    sensor: str
    bone: int
    passive_joint: int
    passive_dofs: tuple[int, ...]
    above: tuple[int, ...]
    below: tuple[int, ...]
    level: int


def _is_ball_joint(skeleton: Skeleton, dofs: list[int]) -> bool:
    if len(dofs) != 3:
        return False
    axes = [skeleton.dofs[i].axis for i in dofs]
    return all(abs(sum(a * b for a, b in zip(axes[i], axes[k], strict=True))) < _ORTHO_TOL
               for i in range(3) for k in range(i + 1, 3))


def plan_branches(skeleton: Skeleton, rig: IMURig) -> list[SensorBranch]:
    """Choose the passive joint of every tracking sensor (§5.4.1); ConfigError if a rig has none.

    The branch of sensor ``s`` is the part of its root-to-bone path that no
    other sensor's path shares, except sensors whose bones hang below ``s``'s
    bone (their passive joints lie further down). The passive joint is the
    branch's joint closest to the root that is either the root (its rotation,
    3 parameters) or a ball joint (3 DoFs with mutually orthogonal axes). A
    sensor's bone is then fixed by its passive joint once the active DoFs and
    the passive joints of the sensors above it are known, so the sensors are
    solved top-down (``level``).
    """
    rig.validate(skeleton)
    names = rig.names("tracking")
    bones = rig.bone_index(skeleton).tolist()
    seen: dict[int, str] = {}
    for n, b in zip(names, bones, strict=True):
        if b in seen:
            raise ConfigError(f"sensors {seen[b]!r} and {n!r} sit on the same bone "
                              f"{skeleton.bone_names[b]!r}: their orientations constrain the same "
                              "3 DoF, the manifold map needs one sensor per bone")
        seen[b] = n
    joints = [skeleton.bone_joints[b] for b in bones]
    paths = [skeleton.ancestors(j) for j in joints]
    dofs_of: list[list[int]] = [[] for _ in range(skeleton.n_joints)]
    for i, d in enumerate(skeleton.dofs):
        dofs_of[d.joint].append(i)
    plans: list[SensorBranch] = []
    passive_of: list[int] = []
    for s, (name, path) in enumerate(zip(names, paths, strict=True)):
        blocked: set[int] = set()
        sharers = []
        for s2, path2 in enumerate(paths):
            if s2 != s and joints[s] not in path2:     # s2 is not below sensor s
                blocked |= set(path2)
                if set(path2) & set(path):
                    sharers.append(names[s2])
        branch = [j for j in path if j not in blocked]
        chosen = next((j for j in branch if j == 0 or _is_ball_joint(skeleton, dofs_of[j])), None)
        if chosen is None:
            lst = ", ".join(skeleton.joint_names[j] for j in branch) or "none"
            raise ConfigError(
                f"IMU rig: sensor {name!r} on bone {skeleton.bone_names[bones[s]]!r} has no free ball "
                f"joint (3 DoFs with orthogonal axes) on its own branch (joints: {lst}); the joints "
                f"above are shared with sensor(s) {', '.join(sharers) or 'none'}. The manifold map "
                "(§5.4.1) needs one such joint per sensor branch, e.g. not two sensors on one limb "
                "without a ball joint between them.")
        passive_of.append(chosen)
        k = path.index(chosen)
        if chosen == 0:
            above, below, pdofs = (), tuple(i for j in path for i in dofs_of[j]), ()
        else:
            above = tuple(i for j in path[:k] for i in dofs_of[j])
            below = tuple(i for j in path[k + 1:] for i in dofs_of[j])
            pdofs = tuple(dofs_of[chosen])
        plans.append(SensorBranch(name, bones[s], chosen, pdofs, above, below, 0))
    # levels: a sensor depends on every other sensor whose passive joint lies on its path.
    level = [0] * len(plans)
    order = sorted(range(len(plans)), key=lambda s: len(paths[s]))
    for s in order:
        deps = [s2 for s2 in range(len(plans)) if s2 != s and passive_of[s2] in paths[s]]
        level[s] = 1 + max((level[s2] for s2 in deps), default=-1)
    return [SensorBranch(p.sensor, p.bone, p.passive_joint, p.passive_dofs, p.above, p.below,
                         level[s]) for s, p in enumerate(plans)]


def _as_rotations(sensors: torch.Tensor, S: int) -> torch.Tensor:
    if sensors.shape[-1:] == (4,) and sensors.dim() >= 2 and sensors.shape[-2] == S:
        return quaternion.to_matrix(sensors)
    if sensors.shape[-2:] == (3, 3) and sensors.dim() >= 3 and sensors.shape[-3] == S:
        return sensors
    raise ShapeError(f"sensor orientations must be (..., {S}, 4) (w, x, y, z) quaternions or "
                     f"(..., {S}, 3, 3) rotations, got {tuple(sensors.shape)}")


def _as_quaternions(sensors: torch.Tensor, S: int) -> torch.Tensor:
    if sensors.shape[-1:] == (4,) and sensors.dim() >= 2 and sensors.shape[-2] == S:
        return sensors
    return quaternion.from_matrix(_as_rotations(sensors, S))


class ManifoldMap(nn.Module):
    """The map ``g`` and its inverse ``g⁻¹`` between poses and manifold coordinates (Eq. 5.8–5.14).

    Args:
        skeleton: the body (pose vector ``x (…, D)``, D = 6 + n).
        imu_rig: the tracking sensors (:meth:`IMURig.names` order is the sensor order ``S``).
        R_BS: optional ``(S, 3, 3)`` sensor-to-bone offsets (Eq. 5.10); default identity.
            The sensor bone orientation of Eq. (5.11) is ``R_TB = R_TS R_BSᵀ``.
        dtype: dtype of the buffers (``.to()`` / ``.double()`` move them; float
            constants are re-derived from float64 masters, so no precision is lost).

    Attributes:
        branches: one :class:`SensorBranch` per sensor.
        active_dim, passive_dim: ``d = D − 3S`` and ``3S``.
        active_names, passive_names: labels of ``x_a`` and ``x_p`` (``x_a`` =
            root position ``root_px/py/pz`` (m), then ``root_wx/wy/wz`` if the root
            rotation is active, then the active DoF angles in pose order; ``x_p`` =
            root rotation vector if passive, then the passive DoF angles in pose order).

    Raises:
        ConfigError: a sensor bone is unknown, two sensors share a bone, or a
            sensor branch holds no free ball joint (:func:`plan_branches`).
    """

    def __init__(self, skeleton: Skeleton, imu_rig: IMURig, R_BS: torch.Tensor | None = None,
                 dtype: torch.dtype = torch.float32):
        super().__init__()
        if not isinstance(imu_rig, IMURig):
            raise ConfigError(f"imu_rig must be an IMURig, got {type(imu_rig).__name__}")
        self.skeleton, self.rig = skeleton, imu_rig
        self.branches = plan_branches(skeleton, imu_rig)
        S, n = len(self.branches), skeleton.n_dofs
        self.n_sensors = S
        if R_BS is None:
            R_BS = torch.eye(3, dtype=torch.float64).expand(S, 3, 3)
        if not isinstance(R_BS, torch.Tensor) or R_BS.shape != (S, 3, 3):
            raise ShapeError(f"R_BS must be a ({S}, 3, 3) tensor, got "
                             f"{tuple(R_BS.shape) if isinstance(R_BS, torch.Tensor) else R_BS!r}")
        self._masters: dict[str, torch.Tensor] = {}
        self._const("R_BS", R_BS.to(torch.float64), dtype)
        self._identity_offsets = bool((R_BS.to(torch.float64) == torch.eye(3, dtype=torch.float64)).all())
        self._const("_qBS", quaternion.from_matrix(R_BS.to(torch.float64)), dtype)     # (S, 4)
        self._const("rest_root", skeleton.rest_positions[0].to(torch.float64), dtype)
        self.root_passive = any(b.passive_joint == 0 for b in self.branches)
        passive = sorted(i for b in self.branches for i in b.passive_dofs)
        active = [i for i in range(n) if i not in set(passive)]
        self.register_buffer("active_index", torch.tensor(active, dtype=torch.long) + 6)
        self.register_buffer("passive_index", torch.tensor(passive, dtype=torch.long) + 6)
        self.register_buffer("_active_dofs", torch.tensor(active, dtype=torch.long))
        self.register_buffer("_perm_compose", torch.argsort(torch.tensor(active + passive)))
        self._root_offset = 3 if self.root_passive else 6      # where the angles start in x_a
        self.active_dim = skeleton.pose_dim - 3 * S
        self.passive_dim = 3 * S
        dn = skeleton.dof_names
        self.active_names = (("root_px", "root_py", "root_pz")
                             + (() if self.root_passive else ("root_wx", "root_wy", "root_wz"))
                             + tuple(dn[i] for i in active))
        self.passive_names = ((("root_wx", "root_wy", "root_wz") if self.root_passive else ())
                              + tuple(dn[i] for i in passive))
        axes = skeleton.axes(torch.float64)
        lo, hi = skeleton.limits(torch.float64)

        def chain(name: str, lists: list[tuple[int, ...]]) -> None:
            # (m, L) DoF indices padded with n (the zero row of the angle table), (m, L, 3) axes
            m = max((len(c) for c in lists), default=0)
            idx = torch.full((m, len(lists)), n, dtype=torch.long)
            ax = torch.zeros(m, len(lists), 3, dtype=torch.float64)
            ax[..., 2] = 1
            for li, c in enumerate(lists):
                for k, i in enumerate(c):
                    idx[k, li], ax[k, li] = i, axes[i]
            self.register_buffer(f"_{name}_idx", idx)
            self._const(f"_{name}_ax", ax, dtype)

        self._root_sensor = next((s for s, b in enumerate(self.branches) if b.passive_joint == 0), -1)
        if self.root_passive:
            chain("root_below", [self.branches[self._root_sensor].below])
        self._levels: list[list[int]] = []
        for lev in range(max(b.level for b in self.branches) + 1):
            ss = [s for s, b in enumerate(self.branches) if b.level == lev and b.passive_joint != 0]
            if not ss:
                continue
            k = len(self._levels)
            self._levels.append(ss)
            dofs = torch.tensor([self.branches[s].passive_dofs for s in ss], dtype=torch.long)
            self.register_buffer(f"_sens{k}", torch.tensor(ss, dtype=torch.long))
            self.register_buffer(f"_dofs{k}", dofs.T.contiguous())                  # (3, L)
            chain(f"above{k}", [self.branches[s].above for s in ss])
            chain(f"below{k}", [self.branches[s].below for s in ss])
            ax = ik._unit_t(axes[dofs])                                             # (L, 3, 3)
            self._const(f"_axes{k}", ax.permute(1, 0, 2), dtype)                    # (3, L, 3)
            self._const(f"_p3{k}", ik._perpendicular(ax), dtype)                    # (L, 3)
            self._const(f"_lo{k}", lo[dofs + 6].T, dtype)                           # (3, L)
            self._const(f"_hi{k}", hi[dofs + 6].T, dtype)
            self._const(f"_ctr{k}", ik._center(lo[dofs + 6].T, hi[dofs + 6].T), dtype)
        self._native_plan(n, axes, lo, hi, active, dtype)

    def _native_plan(self, n: int, axes: torch.Tensor, lo: torch.Tensor, hi: torch.Tensor,
                     active: list[int], dtype: torch.dtype) -> None:
        """The compiled g⁻¹'s description of the branches (posenet_hybrid/_ext/manifold.cpp):
        one long ``plan`` (layout in the .cpp) and per-sensor float rows (ball-joint axes,
        ⊥ vector, limits, their centre), the same constants as the eager path's buffers."""
        entries = [s for ss in self._levels for s in ss]
        plan = [n, self.n_sensors, len(entries), len(self._levels),
                self._root_sensor if self.root_passive else -1, self._root_offset,
                int(self._identity_offsets), len(active), *active]
        starts = [0]
        for ss in self._levels:
            starts.append(starts[-1] + len(ss))
        plan += starts
        below = list(self.branches[self._root_sensor].below) if self.root_passive else []
        plan += [len(below), *below]
        rows = []
        for s in entries:
            b = self.branches[s]
            plan += [s, *b.passive_dofs, len(b.above), *b.above, len(b.below), *b.below]
            dofs = torch.tensor(b.passive_dofs, dtype=torch.long)
            ax = ik._unit_t(axes[dofs])                                              # (3, 3)
            lo_, hi_ = lo[dofs + 6], hi[dofs + 6]
            rows.append(torch.cat([ax.reshape(-1), ik._perpendicular(ax), lo_, hi_,
                                   ik._center(lo_, hi_)]))
        # derived tables: kept out of state_dict
        self.register_buffer("_nat_plan", torch.tensor(plan, dtype=torch.long), persistent=False)
        self._const("_nat_ent", torch.stack(rows) if rows else torch.zeros(0, 21, dtype=torch.float64),
                    dtype, persistent=False)
        self._const("_nat_chain_axes", axes.reshape(-1, 3), dtype, persistent=False)

    def _native_ops(self, *tensors: torch.Tensor | None):
        """The compiled g⁻¹ op namespace if it may serve these inputs, else ``None`` (eager;
        :func:`posenet_hybrid._ext.load_for`)."""
        return _ext.load_for("manifold", *tensors)

    def _const(self, name: str, value64: torch.Tensor, dtype: torch.dtype,
               persistent: bool = True) -> None:
        """Register a float buffer and keep its float64 master for :meth:`_apply`."""
        self._masters[name] = value64.clone()
        self.register_buffer(name, value64.to(dtype).contiguous(), persistent=persistent)

    def _buf(self, name: str, like: torch.Tensor) -> torch.Tensor:
        """Float buffer ``name`` in ``like``'s dtype/device (from the float64 master if they differ)."""
        b = getattr(self, name)
        if b.dtype == like.dtype and b.device == like.device:
            return b
        return self._masters[name].to(like)

    def _apply(self, fn, recurse=True):
        # Re-derive float buffers from their float64 masters so that .double() after a
        # float32 construction keeps full precision (R_BS must stay orthonormal to 1e-15).
        super()._apply(fn, recurse)
        for name, master in self._masters.items():
            cur = getattr(self, name)
            setattr(self, name, master.to(cur.device, cur.dtype))
        return self

    # ------------------------------------------------------------------ helpers
    def extra_repr(self) -> str:
        return f"{self.skeleton.name!r}, S={self.n_sensors}, d={self.active_dim}, {self.passive_dim} passive"

    @property
    def pose_dim(self) -> int:
        return self.skeleton.pose_dim

    def _flat(self, t: torch.Tensor, dim: int, name: str) -> tuple[torch.Tensor, tuple[int, ...]]:
        if t.shape[-1:] != (dim,):
            raise ShapeError(f"{name} must have shape (..., {dim}), got {tuple(t.shape)}")
        return t.reshape(-1, dim), tuple(t.shape[:-1])

    def _root_twist(self, p: torch.Tensor, w: torch.Tensor, R: torch.Tensor) -> torch.Tensor:
        """Root twist ``(v, ω)`` with rotation ``R = exp(ω̂)`` that puts the root joint at ``p``."""
        t = p - (R @ self._buf("rest_root", p)[:, None])[..., 0]
        v = (so3.left_jacobian_inverse(w) @ t[..., None])[..., 0]
        return torch.cat([v, w], dim=-1)

    def root_position(self, x: torch.Tensor) -> torch.Tensor:
        """Posed root joint ``R_root q_0 + t`` (m; Eq. 2.50 at the root): ``(..., D) -> (..., 3)``."""
        w, v = x[..., 3:6], x[..., :3]
        Rq = (so3.exp(w) @ self._buf("rest_root", x)[:, None])[..., 0]
        return Rq + (so3.left_jacobian(w) @ v[..., None])[..., 0]

    # ------------------------------------------------------------------ g and friends
    def g(self, x: torch.Tensor) -> torch.Tensor:
        """Manifold coordinates ``x_a = g(x)`` (Eq. 5.8): ``(..., D) -> (..., d)``.

        ``x_a`` = root position (m), the root rotation vector if it is active,
        then the active joint angles (see :attr:`active_names`).
        """
        xf, lead = self._flat(x, self.pose_dim, "x")
        parts = [self.root_position(xf)]
        if not self.root_passive:
            parts.append(xf[:, 3:6])
        parts.append(xf.index_select(1, self.active_index))
        return torch.cat(parts, -1).reshape(*lead, self.active_dim)

    def passive(self, x: torch.Tensor) -> torch.Tensor:
        """Passive parameters ``x_p`` (Eq. 5.9): ``(..., D) -> (..., 3S)``, see :attr:`passive_names`."""
        xf, lead = self._flat(x, self.pose_dim, "x")
        parts = [xf[:, 3:6]] if self.root_passive else []
        parts.append(xf.index_select(1, self.passive_index))
        return torch.cat(parts, -1).reshape(*lead, self.passive_dim)

    def compose(self, x_a: torch.Tensor, x_p: torch.Tensor) -> torch.Tensor:
        """The pose with active part ``x_a (..., d)`` and passive part ``x_p (..., 3S)`` (Eq. 5.9).

        Inverse of ``(g(x), passive(x))``; the root twist is rebuilt so that the
        root joint stays at the position stored in ``x_a``.
        """
        xa, lead = self._flat(x_a, self.active_dim, "x_a")
        xp, lead_p = self._flat(x_p.to(xa), self.passive_dim, "x_p")
        if lead_p != lead:
            raise ShapeError(f"x_a {tuple(x_a.shape)} and x_p {tuple(x_p.shape)} batch shapes differ")
        o = self._root_offset
        if self.root_passive:
            w, pa = xp[:, :3], xp[:, 3:]
        else:
            w, pa = xa[:, 3:6], xp
        angles = torch.cat([xa[:, o:], pa], -1).index_select(1, self._perm_compose)
        root = self._root_twist(xa[:, :3], w, so3.exp(w))
        return torch.cat([root, angles], -1).reshape(*lead, self.pose_dim)

    def sensor_bone_targets(self, sensors: torch.Tensor) -> torch.Tensor:
        """Sensor bone orientations ``R_TS R_BSᵀ`` (Eq. 5.11): ``(..., S, 4 | 3, 3) -> (..., S, 3, 3)``."""
        R = _as_rotations(sensors, self.n_sensors)
        return R @ self._buf("R_BS", R).transpose(-1, -2)

    def g_inv(self, x_a: torch.Tensor, sensors: torch.Tensor, reference: torch.Tensor | None = None,
              limits: bool = True, return_valid: bool = False):
        """Full poses ``x = g⁻¹(x_a, z_sens)`` (Eq. 5.8–5.14), all particles at once.

        Solves the root rotation first (``R_root = R_TB,s (Π below)ᵀ`` for the
        sensor whose branch starts at the root, e.g. the back sensor on the
        pelvis), then, level by level, each sensor's ball joint
        ``R_j = (R_root Π above)ᵀ R_TS R_BSᵀ (Π below)ᵀ`` (Eq. 5.13) by the
        ball-joint solver of :func:`~posenet_hybrid.tracking.ik.solve_ball_joint`
        (Eq. 5.14–5.32), choosing per particle the branch inside the joint limits
        and closest to ``reference`` (:func:`~posenet_hybrid.tracking.ik.select`).
        The products are evaluated on quaternion components, all sensors of a
        level in one batch (chains padded with identity rotations). Without autograd
        on the CPU the same formulas run as one compiled C++ op, one pass per particle
        (``posenet_hybrid/_ext/manifold.cpp``); this eager path stays the reference
        (tests/tracking/test_manifold_native.py) and the differentiable one.

        Args:
            x_a: ``(..., d)`` manifold coordinates (float32 or float64).
            sensors: ``(..., S, 4)`` (w, x, y, z) sensor orientations ``q_TS`` or
                ``(..., S, 3, 3)`` rotations ``R_TS``; batch dims broadcast with ``x_a``'s.
            reference: optional ``(..., D)`` poses (e.g. the particles' previous
                poses) whose passive angles pick the ball-joint solution and its 2π shift.
            limits: prefer solutions inside the skeleton's joint limits.
            return_valid: also return ``(..., S)`` bool: the sensor's IK has a
                solution (always True for orthogonal ball joints and rotations).

        Returns:
            ``(..., D)`` poses (and the validity mask).
        """
        if x_a.shape[-1:] != (self.active_dim,):
            raise ShapeError(f"x_a must have shape (..., {self.active_dim}), got {tuple(x_a.shape)}")
        S, n, D = self.n_sensors, self.skeleton.n_dofs, self.pose_dim
        q = _as_quaternions(sensors, S).to(x_a)
        lead = torch.broadcast_shapes(x_a.shape[:-1], q.shape[:-2])
        xa = x_a.expand(*lead, self.active_dim).reshape(-1, self.active_dim)
        B = xa.shape[0]
        qc = q.expand(*lead, S, 4).reshape(B, S, 4).permute(2, 1, 0)     # (4, S, B) components
        if reference is not None and reference.shape[-1:] != (D,):
            raise ShapeError(f"reference must be (..., {D}), got {tuple(reference.shape)}")
        tol = ik._default_tol(xa.dtype, None)
        ops = self._native_ops(xa, q, reference) if xa.dtype in (torch.float32, torch.float64) \
            else None
        if ops is not None:       # the compiled kernel: same formulas, one pass per particle
            ref = xa.new_zeros(0) if reference is None else \
                reference.to(xa).expand(*lead, D).reshape(B, D)
            x, valid = ops.g_inv(xa, q.expand(*lead, S, 4).reshape(B, S, 4), ref, bool(limits),
                                 tol, self._nat_plan, self._buf("_nat_chain_axes", xa),
                                 self._buf("_nat_ent", xa), self._buf("_qBS", xa),
                                 self._buf("rest_root", xa))
            x = x.reshape(*lead, D)
            return (x, valid.reshape(*lead, S)) if return_valid else x
        refT = None
        if reference is not None:
            refT = reference.to(xa).expand(*lead, D).reshape(B, D).T          # (D, B)
        o = self._root_offset
        # angle table: one row per DoF (active rows filled now, passive rows per level), + a zero row
        table = xa.new_zeros(n + 1, B).index_copy(0, self._active_dofs, xa[:, o:].T)
        qBS = self._buf("_qBS", xa)

        def targets(sens: torch.Tensor) -> tuple:
            """Sensor bone orientations q_TS ∘ q_BSᶜ (Eq. 5.11) of sensors ``sens``: 4 × (L, B)."""
            qs = q_normalize(qc.index_select(1, sens).unbind(0))
            if self._identity_offsets:
                return qs
            return q_mul(qs, q_conj(tuple(qBS[sens, k, None] for k in range(4))))

        def chain_product(name: str, table: torch.Tensor, start: tuple | None = None) -> tuple | None:
            """Π_k exp(θ_k ω̂_k) along a padded DoF chain, as a quaternion (Eq. 5.2)."""
            idx, ax = getattr(self, f"_{name}_idx"), self._buf(f"_{name}_ax", xa)
            out = start
            for k in range(idx.shape[0]):
                f = q_axis(table.index_select(0, idx[k]), tuple(ax[k][:, c, None] for c in range(3)))
                out = f if out is None else q_mul(out, f)
            return out

        valid = torch.ones(S, B, dtype=torch.bool, device=xa.device)
        if self.root_passive:                     # R_root = R_TB,s (Π below)ᵀ
            sens = torch.tensor([self._root_sensor], device=xa.device)
            q_root = targets(sens)
            below = chain_product("root_below", table)
            if below is not None:
                q_root = q_mul(q_root, q_conj(below))
            q_root = tuple(c[0] for c in q_root)
            w_root = q_log(q_root)
        else:
            w_root = tuple(xa[:, 3 + k] for k in range(3))
            q_root = tuple(quaternion.from_axis_angle(xa[:, 3:6]).unbind(-1))
        for k in range(len(self._levels)):
            sens = getattr(self, f"_sens{k}")
            A = chain_product(f"above{k}", table, tuple(c[None] for c in q_root))
            Bq = chain_product(f"below{k}", table)
            qj = q_mul(q_conj(A), targets(sens))            # R_j = (R_root Π above)ᵀ R_TB (Π below)ᵀ
            if Bq is not None:
                qj = q_mul(qj, q_conj(Bq))                  # Eq. (5.13)
            axes, p3 = self._buf(f"_axes{k}", xa), self._buf(f"_p3{k}", xa)
            a = [tuple(axes[m, :, c, None] for c in range(3)) for m in range(3)]
            pv = tuple(p3[:, c, None] for c in range(3))
            sols, ok = ik._ball(q_rotate(qj, a[2]), q_rotate(qj, pv), *a, pv, tol)   # Eq. (5.14)–(5.32)
            valid[sens] = ok
            dofs = getattr(self, f"_dofs{k}")                                  # (3, L)
            ref = None if refT is None else [refT.index_select(0, 6 + dofs[m]) for m in range(3)]
            lo = hi = ctr = None
            if limits:
                lo, hi, ctr = (list(self._buf(f"_{nm}{k}", xa)[..., None].unbind(0))
                               for nm in ("lo", "hi", "ctr"))
            ang, _ = ik._select(sols, ref, lo, hi, ctr)
            table = table.index_copy(0, dofs.reshape(-1), torch.stack(ang, 0).reshape(-1, B))
        # root twist (v, ω) with the root joint at the active position p: t = p − R q0, v = V⁻¹(ω) t
        q0 = self._buf("rest_root", xa)
        Rq0 = q_rotate(q_root, (q0[0], q0[1], q0[2]))
        t = tuple(xa[:, c] - Rq0[c] for c in range(3))
        v = so3.left_jacobian_inverse_components(w_root, t)
        x = torch.cat([torch.stack([*v, *w_root], 0), table[:n]], 0).T.contiguous()
        x = x.reshape(*lead, D)
        return (x, valid.T.reshape(*lead, S)) if return_valid else x

    # ------------------------------------------------------------------ sampling
    def sample_manifold(self, x_a: torch.Tensor, sensor_quats: torch.Tensor, model: str = "vmf",
                        kappa: float = 1000.0, sigma: float | None = None,
                        generator: torch.Generator | None = None,
                        reference: torch.Tensor | None = None, limits: bool = True) -> torch.Tensor:
        """Particles on the sensor manifold under a sensor-noise model (Eq. 5.7, 5.34): ``(B, D)``.

        Args:
            x_a: ``(B, d)`` manifold coordinates of the particles.
            sensor_quats: ``(S, 4)`` measured (w, x, y, z) orientations of the frame, or
                ``(B, S, 4)`` per particle.
            model: ``"vmf"`` (``g⁻¹(x_a, q ∘ q_w)``, one vMF ``q_w`` per particle and
                sensor, Eq. 5.34), ``"gaussian"`` (``g⁻¹(x_a, q)`` plus
                ``N(0, σ²)`` on each passive parameter — the GN baseline of §5.5)
                or ``"none"``.
            kappa: vMF concentration (1000 in the thesis).
            sigma: Gaussian standard deviation (rad); default
                :func:`vmf_equivalent_sigma` ``(kappa)``.
            generator: ``torch.Generator`` for all randomness.
            reference, limits: passed to :meth:`g_inv`.
        """
        xa, _ = self._flat(x_a, self.active_dim, "x_a")
        if x_a.dim() != 2:
            raise ShapeError(f"x_a must be (B, {self.active_dim}), got {tuple(x_a.shape)}")
        q = perturb_sensors(sensor_quats.to(xa), xa.shape[0], model, kappa, generator)
        x = self.g_inv(xa, q, reference=reference, limits=limits)
        if model == "gaussian":
            sd = vmf_equivalent_sigma(kappa) if sigma is None else float(sigma)
            if not (math.isfinite(sd) and sd >= 0):
                raise ConfigError(f"sigma must be a number >= 0, got {sigma!r}")
            noise = torch.randn(xa.shape[0], self.passive_dim, generator=generator,
                                dtype=xa.dtype, device=xa.device)
            x = self.compose(xa, self.passive(x) + sd * noise)
        return x
