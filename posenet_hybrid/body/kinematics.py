"""Batched forward kinematics and pose Jacobians (thesis §2.1.8–2.1.9, Eq. 2.50–2.58, 4.15–4.17).

The product of exponentials (Eq. 2.50 / 4.2) is evaluated level by level over
the kinematic tree: one batched matrix product per tree depth, never a loop
over particles. The pose Jacobian (Eq. 2.58) is analytic: column ``i`` of a
revolute DoF is ``ξ̂'_i p_s = ω'_i × (p_s − q'_i)``, the spatial twist of the
joint transformed to the current pose (Eq. 2.51), and the first six columns
are ``[I | −p̂_s]`` with respect to a twist increment ``δ`` composed on the left
of the root motion, ``G_root ← se3.exp(δ) · G_root`` (:meth:`KinematicChain.retract`).
An autograd route (``torch.func``) differentiating the same retraction gives the
same Jacobians and is used to test the analytic one.

Without autograd (inputs that do not require grad, no ``torch.func`` transform, CPU),
the FK runs as one compiled C++ op (``posenet_hybrid/_ext/kinematics.cpp``: the same
formulas, one pass per particle instead of ~100 small torch ops); with a pose that requires
grad, :meth:`KinematicChain.state` without axes runs the same op with a closed-form backward
(:mod:`.kinematics_grad`); everywhere else, and where no compiler is there, the eager torch
path below runs. It stays the reference:
tests/body/test_kinematics_native.py checks both equal to float rounding.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from .. import _ext
from ..errors import ShapeError
from ..geometry import se3, so3
from .kinematics_grad import NativeStateFn
from .skeleton import Skeleton


def root_twist(R: torch.Tensor, p: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
    """Root twist coordinates ``x[:6]`` of a root at position ``p`` with orientation ``R``.

    The root bone's motion maps its rest pose (position ``q``, identity
    orientation) to the posed one: ``G = T(p) · R · T(−q)``, and
    ``x[:6] = se3.log(G)`` (Eq. 2.20–2.23).

    Args:
        R: ``(..., 3, 3)`` root orientations in the world frame.
        p: ``(..., 3)`` root positions.
        q: ``(3,)`` rest position of the root joint.

    Returns:
        ``(..., 6)`` twist coordinates ``(v, ω)``.
    """
    t = p - (R @ q.to(R.dtype)[..., None])[..., 0]
    return se3.log(se3.from_rt(R, t))


@dataclass
class ChainState:
    """Global joint frames of a batch of poses.

    Attributes:
        R: ``(B, J, 3, 3)`` rotation of each joint's bone frame (world).
        positions: ``(B, J, 3)`` posed joint positions ``q'_j``.
        axes: ``(B, n, 3)`` DoF axes ``ω'_i`` transformed to the current pose
            (``None`` unless asked for).
        rest: ``(J, 3)`` rest joint positions ``q_j``.
    """

    R: torch.Tensor
    positions: torch.Tensor
    axes: torch.Tensor | None
    rest: torch.Tensor

    @property
    def t(self) -> torch.Tensor:
        """``(B, J, 3)`` translation of each bone transform: ``q'_j − R_j q_j``."""
        return self.positions - (self.R @ self.rest[..., None])[..., 0]


def _mm3(A: torch.Tensor, B: torch.Tensor) -> torch.Tensor:
    """Products of ``(m, 3, 3, P)`` matrix stacks (particles last)."""
    C = A[:, :, 0, None] * B[:, None, 0]
    C = C + A[:, :, 1, None] * B[:, None, 1]
    return C + A[:, :, 2, None] * B[:, None, 2]


def _mv3(A: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """``(m, 3, 3, P) × (m, 3, P or 1) -> (m, 3, P)``."""
    return A[:, :, 0] * v[:, None, 0] + A[:, :, 1] * v[:, None, 1] + A[:, :, 2] * v[:, None, 2]


def _root_motion_batch_last(xi: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``se3.exp`` of root twists ``xi (B, 6)`` (Eq. 2.19) as ``R (1, 3, 3, B)``, ``t (1, 3, B)``.

    ``R = I + A ŵ + B ŵ²``, ``t = v + B (w × v) + C (w × (w × v))`` with the
    coefficients (and their small-angle series) of :func:`~posenet_hybrid.geometry.so3.theta_coefficients`.
    """
    v, w = xi[:, :3].t(), xi[:, 3:].t()                                   # (3, B)
    A, Bc, Cc = so3.theta_coefficients((w * w).sum(0))
    zero = torch.zeros_like(w[0])
    W = torch.stack([torch.stack([zero, -w[2], w[1]]), torch.stack([w[2], zero, -w[0]]),
                     torch.stack([-w[1], w[0], zero])])                   # (3, 3, B)
    W2 = w[:, None] * w[None] - (w * w).sum(0) * torch.eye(3, dtype=w.dtype, device=w.device)[..., None]
    R = torch.eye(3, dtype=w.dtype, device=w.device)[..., None] + A * W + Bc * W2
    wv = torch.linalg.cross(w, v, dim=0)
    t = v + Bc * wv + Cc * torch.linalg.cross(w, wv, dim=0)
    return R[None], t[None]


class KinematicChain(nn.Module):
    """Forward kinematics of a :class:`Skeleton` with analytic and autograd Jacobians.

    All methods take poses ``x`` of shape ``(B, D)`` (``D = 6 + n``; any
    leading shape ``(..., D)`` is accepted and flattened), root twist first
    (Eq. 2.54). Buffers hold the constants, so ``.to(device, dtype)`` moves
    everything.
    """

    def __init__(self, skeleton: Skeleton, dtype: torch.dtype = torch.float32):
        super().__init__()
        self.skeleton = skeleton
        J, n = skeleton.n_joints, skeleton.n_dofs
        # The recursion runs over the "moving" joints only: the root and the joints with DoFs.
        # Every other joint (0-DoF joints, end sites) is rigid with its nearest moving ancestor
        # (its anchor, Skeleton.rigid_anchors) and is placed in one batched step at the end.
        anchor = list(skeleton.rigid_anchors)
        moving = sorted(set(anchor))
        pos_of = {j: k for k, j in enumerate(moving)}
        JA = len(moving)
        self.register_buffer("_moving", torch.tensor(moving, dtype=torch.long))
        self.register_buffer("_anchor_pos", torch.tensor([pos_of[a_] for a_ in anchor]))
        self._anchor = anchor
        # DoF slots per moving joint: slot k holds its (k+1)-th DoF; the root's empty slot 0
        # points at an identity rotation (index n).
        per_joint: list[list[int]] = [[] for _ in range(JA)]
        for i, d in enumerate(skeleton.dofs):
            per_joint[pos_of[d.joint]].append(i)
        self.width = max([len(p) for p in per_joint] + [1])
        self.register_buffer("slot0", torch.tensor([p[0] if p else n for p in per_joint]))
        for k in range(1, self.width):
            sel = [j for j, p in enumerate(per_joint) if len(p) > k]
            self.register_buffer(f"_multi{k}", torch.tensor(sel, dtype=torch.long))
            self.register_buffer(f"_slot{k}", torch.tensor([per_joint[j][k] for j in sel]))
        # Rotation applied before DoF i inside its joint: index into [I, P_1 (JA), P_2 (JA), ...]
        pre = torch.zeros(n, dtype=torch.long)
        for j, p in enumerate(per_joint):
            for k, i in enumerate(p):
                pre[i] = 0 if k == 0 else 1 + (k - 1) * JA + j
        self.register_buffer("_pre_index", pre)
        self.register_buffer("dof_joint", torch.tensor(skeleton.dof_joints, dtype=torch.long))
        self.register_buffer("_dof_moving", torch.tensor([pos_of[d.joint] for d in skeleton.dofs],
                                                         dtype=torch.long))
        # Levels of the reduced tree (moving joints, parent = anchor of the tree parent).
        mparent = [-1] + [pos_of[anchor[skeleton.parents[j]]] for j in moving[1:]]
        depth = [0] * JA
        for k in range(1, JA):
            depth[k] = depth[mparent[k]] + 1
        levels = [[k for k in range(JA) if depth[k] == d] for d in range(max(depth) + 1)]
        self._n_levels = len(levels)
        for d, lev in enumerate(levels):
            self.register_buffer(f"_level{d}", torch.tensor(lev, dtype=torch.long))
            if d > 0:
                prev = {k: i for i, k in enumerate(levels[d - 1])}
                self.register_buffer(f"_parent_pos{d}",
                                     torch.tensor([prev[mparent[k]] for k in lev], dtype=torch.long))
        self._mparent = mparent
        order = [k for lev in levels for k in lev]
        self.register_buffer("_unsort", torch.argsort(torch.tensor(order)))
        # ancestor[j, i]: DoF i moves joint j's bone (its joint is j or an ancestor of j).
        anc = torch.zeros(J, n, dtype=torch.bool)
        for j in range(J):
            path = set(skeleton.ancestors(j))
            for i, d in enumerate(skeleton.dofs):
                anc[j, i] = d.joint in path
        self.register_buffer("ancestor", anc)
        self.register_buffer("bone_joints", torch.tensor(skeleton.bone_joints, dtype=torch.long))
        self.register_buffer("joint_bone", torch.tensor(skeleton.joint_bone, dtype=torch.long))
        # Particles-last layout (bone_frames_batch_last): each bone's anchor in level order.
        self.register_buffer("_bone_level_pos", torch.tensor(
            [order.index(pos_of[anchor[j]]) for j in skeleton.bone_joints], dtype=torch.long))
        # Compiled path (posenet_hybrid/_ext/kinematics.cpp): moving joints in level order
        # (parents first), each with its parent's position and its DoFs in slot order.
        self._order = order
        topo = {k: t for t, k in enumerate(order)}
        self.register_buffer("_nat_parent", torch.tensor(
            [-1 if mparent[k] < 0 else topo[mparent[k]] for k in order], dtype=torch.long),
            persistent=False)
        starts = [0]
        for k in order:
            starts.append(starts[-1] + len(per_joint[k]))
        self.register_buffer("_nat_dof_start", torch.tensor(starts, dtype=torch.long),
                             persistent=False)
        self.register_buffer("_nat_dof_list", torch.tensor(
            [i for k in order for i in per_joint[k]], dtype=torch.long), persistent=False)
        self.register_buffer("_joint_level_pos", torch.tensor(
            [topo[pos_of[a_]] for a_ in anchor], dtype=torch.long), persistent=False)
        self._set_float_constants(dtype, None)

    def _set_float_constants(self, dtype: torch.dtype, device) -> None:
        """(Re-)derive the float buffers from the skeleton's float64 values, then cast.

        Used at construction and by :meth:`_apply`, so that ``chain.double()`` after a float32
        construction keeps full precision and every dtype holds the correctly rounded constants.
        """
        axes = self.skeleton.axes(torch.float64)
        K = so3.hat(axes)
        rest = self.skeleton.rest_positions.to(torch.float64)
        moving = self._moving.tolist()
        mp0 = [moving[max(m_, 0)] for m_ in self._mparent]
        anchor_offset = rest - rest[self._anchor]
        values = {"axes": axes, "K": K, "K2": K @ K, "rest": rest,
                  "offsets": rest[moving] - rest[mp0], "_anchor_offset": anchor_offset,
                  "_bone_anchor_offset": anchor_offset[list(self.skeleton.bone_joints)],
                  "_nat_offsets": (rest[moving] - rest[mp0])[self._order],
                  "_bone_rest": rest[list(self.skeleton.bone_joints)]}
        for name, v in values.items():
            v = v.to(device=device, dtype=dtype)
            if name in self._buffers:
                setattr(self, name, v)
            else:   # the compiled path's derived tables stay out of state_dict
                self.register_buffer(name, v, persistent=name not in ("_nat_offsets", "_bone_rest"))

    def _apply(self, fn, recurse=True):
        super()._apply(fn, recurse)
        self._set_float_constants(self.rest.dtype, self.rest.device)
        return self

    # ------------------------------------------------------------ helpers
    @property
    def pose_dim(self) -> int:
        return self.skeleton.pose_dim

    def _flat(self, x: torch.Tensor) -> tuple[torch.Tensor, tuple[int, ...]]:
        if x.shape[-1:] != (self.pose_dim,):
            raise ShapeError(f"pose must have shape (..., {self.pose_dim}), got {tuple(x.shape)}")
        if x.dtype != self.rest.dtype:
            raise ShapeError(f"pose is {x.dtype} but the chain holds {self.rest.dtype} constants; "
                             "convert one of them (e.g. chain.double() or x.float())")
        return x.reshape(-1, self.pose_dim), tuple(x.shape[:-1])

    def _native_ops(self, *tensors: torch.Tensor):
        """The compiled kinematics op namespace if it may serve these inputs, else ``None`` (eager).

        Compiled only for plain CPU tensors that need no gradient (:func:`posenet_hybrid._ext.
        load_for`, with the chain's own constants, e.g. a fitted shape that requires grad):
        ``torch.func`` transforms and other devices take the eager torch path, which stays the
        reference.
        """
        return _ext.load_for("kinematics", *tensors, self.rest, self.K)

    def _native_fk(self, ops, x: torch.Tensor, mode: int, bones: bool, want_axes: bool = False):
        """Run the compiled FK (``mode`` 0: joints R, p; 1: bone transforms; 2: particles last)."""
        if bones:
            out = (self._bone_level_pos, self._bone_anchor_offset, self._bone_rest)
        else:
            out = (self._joint_level_pos, self._anchor_offset, self.rest)
        return ops.fk(x, self._nat_parent, self._nat_offsets, self._nat_dof_start,
                      self._nat_dof_list, self.K, self.K2, self.axes, self.rest[0], *out,
                      mode, want_axes)

    def dof_rotations(self, theta: torch.Tensor) -> torch.Tensor:
        """``exp(θ_i ω̂_i)`` by Rodrigues with precomputed ``ω̂, ω̂²`` (Eq. 2.16): ``(B, n) -> (B, n, 3, 3)``."""
        s, c = torch.sin(theta)[..., None, None], torch.cos(theta)[..., None, None]
        eye = torch.eye(3, dtype=theta.dtype, device=theta.device)
        return eye + s * self.K + (1 - c) * self.K2

    def state(self, x: torch.Tensor, root: torch.Tensor | None = None, axes: bool = True
              ) -> ChainState:
        """Global frames of all joints for ``(B, D)`` poses (Eq. 2.50), level by level.

        Per level ``p_c = R_parent (q_c − q_parent) + p_parent`` and
        ``R_c = R_parent · R_local,c`` with ``R_local`` the product of the
        joint's DoF rotations; one batched product per tree depth.

        Args:
            x: ``(B, D)`` poses.
            root: optional ``(B, 4, 4)`` root motion to use instead of ``se3.exp(x[:, :6])``.
            axes: also compute the transformed DoF axes ``ω'_i`` (needed by the Jacobians).
        """
        if root is None:
            ops = self._native_ops(x)
            if ops is not None:
                out = self._native_fk(ops, x, 0, False, axes)
                return ChainState(out[0], out[1], out[2] if axes else None, self.rest)
            if not axes and x.requires_grad and torch.is_grad_enabled():
                ops = self._native_ops(x.detach())   # compiled, differentiated in closed form
                if ops is not None:
                    R, p = NativeStateFn.apply(x, self, ops)
                    return ChainState(R, p, None, self.rest)
        B = x.shape[0]
        G0 = se3.exp(x[:, :6]) if root is None else root
        R_root, t_root = G0[:, :3, :3], G0[:, :3, 3]
        eye = torch.eye(3, dtype=x.dtype, device=x.device).expand(B, 1, 3, 3)
        Rd = torch.cat([self.dof_rotations(x[:, 6:]), eye], dim=1)  # identity slot at index n
        R_local = Rd.index_select(1, self.slot0)  # (B, JA, 3, 3) over the moving joints
        partial = [R_local]
        for k in range(1, self.width):
            sel = getattr(self, f"_multi{k}")
            prod = R_local.index_select(1, sel) @ Rd.index_select(1, getattr(self, f"_slot{k}"))
            R_local = R_local.index_copy(1, sel, prod)
            partial.append(R_local)
        Rs, ps, Rps = [], [], []
        q0 = self.rest[0]
        Rp = R_root[:, None]
        pp = ((R_root @ q0[:, None])[..., 0] + t_root)[:, None]
        for d in range(self._n_levels):
            lev = getattr(self, f"_level{d}")
            if d > 0:
                pos = getattr(self, f"_parent_pos{d}")
                Rp, pp = Rs[-1].index_select(1, pos), ps[-1].index_select(1, pos)
                pp = (Rp @ self.offsets.index_select(0, lev)[..., None])[..., 0] + pp
            Rps.append(Rp)
            Rs.append(Rp @ R_local.index_select(1, lev))
            ps.append(pp)
        RA = torch.cat(Rs, 1).index_select(1, self._unsort)
        pA = torch.cat(ps, 1).index_select(1, self._unsort)
        # every joint from its anchor: R_j = R_a, q'_j = R_a (q_j − q_a) + q'_a
        R = RA.index_select(1, self._anchor_pos)
        positions = (R @ self._anchor_offset[..., None])[..., 0] + pA.index_select(1, self._anchor_pos)
        w = None
        if axes:
            # ω'_i = R_parent(joint) · (rotations of the joint's earlier DoFs) · ω_i
            R_parent = torch.cat([r.expand(B, -1, 3, 3) for r in Rps], 1).index_select(
                1, self._unsort)
            pre = torch.cat([eye] + partial[:-1], dim=1).index_select(1, self._pre_index)
            M = R_parent.index_select(1, self._dof_moving) @ pre
            w = (M @ self.axes[..., None])[..., 0]
        return ChainState(R, positions, w, self.rest)

    # --------------------------------------------------------- public API
    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Bone transforms ``(..., n_bones, 4, 4)`` in ``skeleton.bone_names`` order (Eq. 2.50).

        Each maps rest-pose world points of that bone to posed world points.
        """
        xf, lead = self._flat(x)
        ops = self._native_ops(xf)
        if ops is not None:
            return self._native_fk(ops, xf, 1, True)[0].reshape(*lead, self.skeleton.n_bones, 4, 4)
        st = self.state(xf, axes=False)
        R = st.R.index_select(1, self.bone_joints)
        p = st.positions.index_select(1, self.bone_joints)
        q = self.rest.index_select(0, self.bone_joints)
        G = torch.zeros(*R.shape[:2], 4, 4, dtype=R.dtype, device=R.device)
        G[..., :3, :3] = R
        G[..., :3, 3] = p - (R * q[:, None, :]).sum(-1)  # t = q' − R q
        G[..., 3, 3] = 1
        return G.reshape(*lead, self.skeleton.n_bones, 4, 4)

    def joint_positions(self, x: torch.Tensor) -> torch.Tensor:
        """Posed joint positions ``(..., J, 3)`` in metres."""
        xf, lead = self._flat(x)
        return self.state(xf, axes=False).positions.reshape(*lead, self.skeleton.n_joints, 3)

    def bone_rotations(self, x: torch.Tensor) -> torch.Tensor:
        """World rotations of the bones ``(..., n_bones, 3, 3)``."""
        xf, lead = self._flat(x)
        return self.state(xf, axes=False).R[:, self.bone_joints].reshape(*lead, self.skeleton.n_bones, 3, 3)

    # ------------------------------------------------ particles-last layout
    def bone_frames_batch_last(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """World rotations ``(n_bones, 3, 3, B)`` and joint positions ``(n_bones, 3, B)`` of the
        bones (``skeleton.bone_names`` order) for poses ``x (B, D)``, particles last.

        The same map as :meth:`state` (same tree levels and DoF slots), evaluated on
        ``(joints, 3, 3, B)`` stacks so that every element-wise op is vectorised over the
        particles: the layout of the silhouette cost
        (:class:`~posenet_hybrid.observations.likelihoods.SilhouetteCost`). Differentiable.
        """
        if x.dim() != 2 or x.shape[1] != self.pose_dim:
            raise ShapeError(f"pose must have shape (B, {self.pose_dim}), got {tuple(x.shape)}")
        ops = self._native_ops(x) if x.dtype == self.rest.dtype else None
        if ops is not None:
            R, p = self._native_fk(ops, x, 2, True)
            return R, p
        B = x.shape[0]
        th = x[:, 6:].t().contiguous()
        eye = torch.eye(3, dtype=x.dtype, device=x.device)[None, :, :, None]
        K, K2 = self.K[..., None], self.K2[..., None]                      # (n, 3, 3, 1)
        Rd = eye + K * th.sin()[:, None, None] + K2 * (1 - th.cos())[:, None, None]
        Rd = torch.cat([Rd, eye.expand(1, 3, 3, B)], 0)                   # identity slot at index n
        Rl = Rd.index_select(0, self.slot0)                                # (moving, 3, 3, B)
        for k in range(1, self.width):
            sel = getattr(self, f"_multi{k}")
            prod = _mm3(Rl.index_select(0, sel), Rd.index_select(0, getattr(self, f"_slot{k}")))
            Rl.index_copy_(0, sel, prod)
        R0, t0 = _root_motion_batch_last(x[:, :6])
        Rs, ps = [], []
        for d in range(self._n_levels):
            lev = getattr(self, f"_level{d}")
            if d == 0:
                Rp, pp = R0, _mv3(R0, self.rest[0, None, :, None]) + t0
            else:
                par = getattr(self, f"_parent_pos{d}")
                Rp = Rs[-1].index_select(0, par)
                pp = _mv3(Rp, self.offsets.index_select(0, lev)[..., None]) + ps[-1].index_select(0, par)
            Rs.append(_mm3(Rp.expand(len(lev), 3, 3, B), Rl.index_select(0, lev)))
            ps.append(pp)
        # every bone from its anchor: R_b = R_a, q'_b = R_a (q_b − q_a) + q'_a
        R = torch.cat(Rs).index_select(0, self._bone_level_pos)
        p = _mv3(R, self._bone_anchor_offset[..., None]) + torch.cat(ps).index_select(0, self._bone_level_pos)
        return R, p

    def bone_transforms_batch_last(self, x: torch.Tensor) -> torch.Tensor:
        """Bone transforms ``[R | t]`` as ``(n_bones, 3, 4, B)`` for poses ``x (B, D)``: the
        first three rows of :meth:`forward`, particles last (:meth:`bone_frames_batch_last`)."""
        R, p = self.bone_frames_batch_last(x)
        t = p - _mv3(R, self.rest.index_select(0, self.bone_joints)[..., None])
        return torch.cat([R, t[:, :, None]], 2)

    @staticmethod
    def _check_points(points: torch.Tensor, bone_index: torch.Tensor) -> None:
        if points.shape[-1:] != (3,) or bone_index.dim() != 1 or points.shape[-2] != len(bone_index):
            raise ShapeError(
                f"points must be (N, 3) or (B, N, 3) with bone_index (N,), got "
                f"{tuple(points.shape)} and {tuple(bone_index.shape)}"
            )

    def _posed_points(self, st: ChainState, points, bone_index) -> torch.Tensor:
        """Posed ``points`` ``(N, 3)`` or ``(B, N, 3)`` of bones ``bone_index`` ``(N,)`` (shared) or
        ``(B, N)`` (one set per pose): ``(B, N, 3)``."""
        j = self.bone_joints[bone_index]
        local = points - self.rest[j]
        if j.dim() == 2:
            ar = torch.arange(j.shape[0], device=j.device)[:, None]
            return (st.R[ar, j] @ local[..., None])[..., 0] + st.positions[ar, j]
        return (st.R[:, j] @ local[..., None])[..., 0] + st.positions[:, j]

    def transform_points(self, x: torch.Tensor, points: torch.Tensor, bone_index: torch.Tensor
                         ) -> torch.Tensor:
        """Pose rest-frame points: ``(B, D), (N, 3), (N,) -> (B, N, 3)``.

        Args:
            x: ``(B, D)`` poses.
            points: ``(N, 3)`` (or ``(B, N, 3)``) points in the rest pose, world frame.
            bone_index: ``(N,)`` index into ``skeleton.bone_names`` of each point's bone.
        """
        self._check_points(points, bone_index)
        xf, lead = self._flat(x)
        out = self._posed_points(self.state(xf, axes=False), points, bone_index)
        return out.reshape(*lead, *out.shape[-2:])

    def pose_jacobian(self, x: torch.Tensor, points: torch.Tensor, bone_index: torch.Tensor
                      ) -> torch.Tensor:
        """Analytic pose Jacobian ``J_p(x; p_s)`` of Eq. (2.58): ``(B, N, 3, D)``.

        Columns 0–5: ``[I | −p̂_s]`` for a left twist increment of the root
        (``(δv, δω)``); column ``6+i``: ``ω'_i × (p_s − q'_i)`` if DoF ``i``
        moves the point's bone, else 0.
        """
        self._check_points(points, bone_index)
        xf, lead = self._flat(x)
        st = self.state(xf)
        p = self._posed_points(st, points, bone_index)  # (B, N, 3)
        B, N = p.shape[:2]
        eye = torch.eye(3, dtype=p.dtype, device=p.device).expand(B, N, 3, 3)
        root = torch.cat([eye, -so3.hat(p)], dim=-1)
        q = st.positions[:, self.dof_joint]  # (B, n, 3)
        w = st.axes
        cols = torch.cross(w[:, None].expand(B, N, -1, 3),
                           p[:, :, None] - q[:, None], dim=-1)  # (B, N, n, 3)
        mask = self.ancestor[self.bone_joints[bone_index]]  # (N, n)
        cols = cols * mask[None, :, :, None].to(cols.dtype)
        Jp = torch.cat([root, cols.transpose(-1, -2)], dim=-1)
        return Jp.reshape(*lead, N, 3, self.pose_dim)

    def line_jacobian(self, x: torch.Tensor, points: torch.Tensor, bone_index: torch.Tensor,
                      n: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        """Jacobian ``−n̂ J_p(x; p_s)`` of point-to-line residuals ``p × n − m`` (Eq. 4.4 with Eq. 2.58),
        one point set per pose: ``(B, N, 3, D)``, rows scaled by ``valid``.

        Args:
            x: ``(B, D)`` poses.
            points: ``(B, N, 3)`` rest-pose points (world frame, metres) of each pose's matches.
            bone_index: ``(B, N)`` their bones (``skeleton.bone_names`` order).
            n: ``(B, N, 3)`` unit directions of the lines (camera rays).
            valid: ``(B, N)`` row weights (0 or 1 for used / unused matches).

        Without autograd on the CPU the compiled op (``_ext/kinematics.cpp``, ``line_jacobian``:
        only the DoFs that move a point's bone) computes it; else, and as the tested reference,
        ``−(so3.hat(n) @ pose_jacobian(...)) · valid`` one pose at a time.
        """
        B, N = bone_index.shape
        if x.shape != (B, self.pose_dim) or points.shape != (B, N, 3) or n.shape != (B, N, 3) \
                or valid.shape != (B, N):
            raise ShapeError(f"line_jacobian needs x ({B}, {self.pose_dim}), points and n ({B}, {N}, 3), "
                             f"valid ({B}, {N}); got {tuple(x.shape)}, {tuple(points.shape)}, "
                             f"{tuple(n.shape)}, {tuple(valid.shape)}")
        ops = self._native_ops(x, points, n)
        if ops is not None:
            st = self.state(x)
            p = self._posed_points(st, points, bone_index)
            return ops.line_jacobian(p, n, valid.to(x.dtype), st.positions[:, self.dof_joint], st.axes,
                                     self.bone_joints[bone_index], self.ancestor)
        Jp = torch.cat([self.pose_jacobian(x[b:b + 1], points[b], bone_index[b]) for b in range(B)])
        return -(so3.hat(n) @ Jp) * valid.to(Jp.dtype)[..., None, None]

    def orientation_jacobian(self, x: torch.Tensor, bone_index: torch.Tensor) -> torch.Tensor:
        """Angular-velocity Jacobian of bone rotations (Eq. 4.15–4.17): ``(B, S, 3, D)``.

        For ``R_b(retract(x, dx)) ≈ exp(ŵ) R_b(x)``, ``w = J dx``: columns 0–5
        are ``[0 | I]``, column ``6+i`` is ``ω'_i`` if DoF ``i`` moves bone ``b``.

        Args:
            x: ``(B, D)`` poses.
            bone_index: ``(S,)`` bone indices (e.g. the bones carrying IMUs).
        """
        xf, lead = self._flat(x)
        st = self.state(xf)
        B, S = xf.shape[0], len(bone_index)
        mask = self.ancestor[self.bone_joints[bone_index]].to(xf.dtype)  # (S, n)
        cols = st.axes[:, None] * mask[None, :, :, None]  # (B, S, n, 3)
        eye = torch.eye(3, dtype=xf.dtype, device=xf.device).expand(B, S, 3, 3)
        root = torch.cat([torch.zeros_like(eye), eye], dim=-1)
        Jw = torch.cat([root, cols.transpose(-1, -2)], dim=-1)
        return Jw.reshape(*lead, S, 3, self.pose_dim)

    def retract(self, x: torch.Tensor, dx: torch.Tensor) -> torch.Tensor:
        """Apply a step: root ``G ← se3.exp(dx[:6]) · G`` (no gimbal lock), angles ``+ dx[6:]``.

        Args:
            x, dx: ``(..., D)``.

        Returns:
            ``(..., D)`` new poses (the root twist re-expressed by ``se3.log``). Without autograd
            on the CPU the compiled op (``_ext/kinematics.cpp``, ``retract``) computes it, tested
            equal to this eager formula.
        """
        same = x.shape == dx.shape and x.dtype == dx.dtype and x.dim() >= 1 and x.shape[-1] >= 6
        ops = self._native_ops(x, dx) if same else None
        if ops is not None:
            D = x.shape[-1]
            return ops.retract(x.reshape(-1, D), dx.reshape(-1, D)).reshape(x.shape)
        root = se3.log(se3.exp(dx[..., :6]) @ se3.exp(x[..., :6]))
        return torch.cat([root, x[..., 6:] + dx[..., 6:]], dim=-1)

    # ------------------------------------------------------ autograd route
    def _retracted_state(self, dx: torch.Tensor, x: torch.Tensor) -> ChainState:
        """State at ``retract(x, dx)`` for one pose ``(D,)``, composed without the log."""
        G0 = se3.exp(dx[:6]) @ se3.exp(x[:6])
        xr = torch.cat([x[:6], x[6:] + dx[6:]])[None]
        return self.state(xr, root=G0[None])

    def pose_jacobian_autograd(self, x: torch.Tensor, points: torch.Tensor,
                               bone_index: torch.Tensor, mode: str = "jacfwd") -> torch.Tensor:
        """Pose Jacobian by ``torch.func`` (``mode`` = ``"jacfwd"`` or ``"jacrev"``): ``(B, N, 3, D)``.

        Differentiates ``transform_points(retract(x, dx))`` at ``dx = 0``.
        """
        self._check_points(points, bone_index)
        xf, lead = self._flat(x)
        jac = {"jacfwd": torch.func.jacfwd, "jacrev": torch.func.jacrev}[mode]

        def f(dx, x1):
            return self._posed_points(self._retracted_state(dx, x1), points, bone_index)[0]

        J = torch.func.vmap(jac(f))(torch.zeros_like(xf), xf)
        return J.reshape(*lead, *J.shape[-3:])

    def orientation_jacobian_autograd(self, x: torch.Tensor, bone_index: torch.Tensor,
                                      mode: str = "jacfwd") -> torch.Tensor:
        """Orientation Jacobian by ``torch.func``: column k = ``vee(∂R/∂dx_k · Rᵀ)``; ``(B, S, 3, D)``."""
        xf, lead = self._flat(x)
        jac = {"jacfwd": torch.func.jacfwd, "jacrev": torch.func.jacrev}[mode]
        joints = self.bone_joints[bone_index]

        def f(dx, x1):
            return self._retracted_state(dx, x1).R[0, joints]

        dR = torch.func.vmap(jac(f))(torch.zeros_like(xf), xf)  # (B, S, 3, 3, D)
        R = self.state(xf).R[:, joints]
        W = torch.einsum("bsijk,bslj->bsilk", dR, R)  # ∂R/∂dx_k Rᵀ
        Jw = so3.vee(W.movedim(-1, 2)).movedim(2, -1)  # (B, S, 3, D)
        return Jw.reshape(*lead, *Jw.shape[-3:])
