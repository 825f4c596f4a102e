"""The posebit MoCap database: normalised poses, posebyte classes, k-medoids, queries (§6.3.3, §6.5).

Poses from real motion capture are retargeted onto :func:`thesis31` and
normalised as in §6.5: "all bones are re-scaled to the size of a template
pose. In addition, all poses are centred to the origin and the yaw angle is
removed". Rescaling keeps the joint angles and evaluates them on the template
skeleton (the pose vector's angles mean the same rotations on any thesis31
proportions, :mod:`posenet_hybrid.body.skeleton`); the root rotation keeps its
pitch and roll and loses its yaw (the heading of the pelvis forward axis
``R e_x`` in the ground plane, or of ``−90°·(R e_y)`` where the pelvis points
up or down); the root joint is moved to the origin.

Each posebyte (string of ``m`` posebits) is a class (§6.3.3); a class is
represented by ``K`` code poses, its k-medoids (:func:`kmedoids`, PAM), which
the proposal distribution (Eq. 6.6) samples with equal weights.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from ..body.kinematics import KinematicChain, root_twist
from ..body.motion import Motion
from ..body.presets import thesis31
from ..body.skeleton import Skeleton
from ..errors import FormatError, ShapeError
from ..geometry import so3
from .definitions import THESIS_POOL, Posebit, evaluate


def pack_bits(bits: torch.Tensor) -> torch.Tensor:
    """Posebyte index ``Σ_i a_i 2^i`` ``(...)`` int64 of bool posebits ``(..., m)`` (bit 0 first)."""
    m = bits.shape[-1]
    if m > 62:
        raise ShapeError(f"at most 62 posebits can be packed, got {m}")
    w = 2 ** torch.arange(m, device=bits.device, dtype=torch.int64)
    return (bits.to(torch.int64) * w).sum(-1)


def unpack_bits(index: torch.Tensor, m: int) -> torch.Tensor:
    """Bool posebits ``(..., m)`` of posebyte indices ``(...)`` (inverse of :func:`pack_bits`)."""
    w = 2 ** torch.arange(m, device=index.device, dtype=torch.int64)
    return (index[..., None] & w) != 0


def remove_yaw(R: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Split the heading off root rotations ``R`` ``(..., 3, 3)``: ``R = Rz(ψ) R'`` (§6.5).

    ``ψ`` is the heading of the pelvis forward axis ``R e_x`` projected on the ground
    plane; where that projection is shorter than 0.1 (pelvis pointing up or down) the
    heading of the hips line turned by −90° (``(l_y, −l_x)`` for ``l = R e_y``) is used.

    Returns:
        ``R'`` ``(..., 3, 3)`` (its forward axis in the x–z half-plane ``x ≥ 0`` unless the
        pelvis points up or down) and ``ψ`` ``(...)`` radians.
    """
    f, l = R[..., :, 0], R[..., :, 1]
    fx, fy = f[..., 0], f[..., 1]
    flat = torch.hypot(fx, fy) < 0.1
    hx = torch.where(flat, l[..., 1], fx)
    hy = torch.where(flat, -l[..., 0], fy)
    psi = torch.atan2(hy, hx)
    c, s = torch.cos(psi), torch.sin(psi)
    z, o = torch.zeros_like(c), torch.ones_like(c)
    Rz_inv = torch.stack([c, s, z, -s, c, z, z, z, o], dim=-1).reshape(*psi.shape, 3, 3)
    return Rz_inv @ R, psi


def normalise_poses(poses: torch.Tensor, template: Skeleton) -> torch.Tensor:
    """§6.5 normalisation of thesis31 pose vectors ``(T, D)`` onto ``template``.

    Joint angles are kept (bones take the template's lengths), the yaw is removed from the
    root rotation (:func:`remove_yaw`) and the root translation puts the root joint at the
    origin. Returns ``(T, D)`` pose vectors of the template (root twist ``(v, ω)`` first).
    """
    if poses.dim() != 2 or poses.shape[1] != template.pose_dim:
        raise ShapeError(f"poses must have shape (T, {template.pose_dim}), got {tuple(poses.shape)}")
    R = so3.exp(poses[:, 3:6])
    R0, _ = remove_yaw(R)
    out = poses.clone()
    out[:, :6] = root_twist(R0, torch.zeros_like(R0[:, :, 0]), template.rest_positions[0].to(poses))
    return out


def _mirror_names(names: Sequence[str]) -> list[int]:
    """Index of the left–right counterpart of every name (itself when it has no side)."""
    swap = [n.replace("left_", "\0").replace("right_", "left_").replace("\0", "right_") for n in names]
    index = {n: i for i, n in enumerate(names)}
    return [index[n] for n in swap]


def mirror_poses(poses: torch.Tensor, template: Skeleton) -> torch.Tensor:
    """Left–right mirror images ``(T, D)`` of normalised thesis31 pose vectors ``(T, D)`` (§6.5).

    The mirror reflects the body in its sagittal plane (world ``y → −y`` with ``M = diag(1, −1,
    1)``) and swaps the sides: a rotation ``R(a, θ)`` becomes ``M R(a, θ) M = R(−M a, θ)``, so
    DoF ``d`` (axis ``a``) gives its counterpart ``d'`` (axis ``a'``) the angle ``θ (a'·(−M a))``;
    the root rotation becomes ``M R M``. The result is normalised again (root at the origin, yaw
    removed). Needs a left–right symmetric template (thesis31 is).

    Raises:
        ShapeError: the template is not symmetric or a DoF has no mirror axis.
    """
    if poses.dim() != 2 or poses.shape[1] != template.pose_dim:
        raise ShapeError(f"poses must have shape (T, {template.pose_dim}), got {tuple(poses.shape)}")
    M = torch.tensor([1.0, -1.0, 1.0], dtype=torch.float64)
    rest = template.rest_positions.to(torch.float64)
    jm = _mirror_names(template.joint_names)
    if not torch.allclose(rest[jm] * M, rest, atol=1e-9):
        raise ShapeError(f"template {template.name!r} is not left–right symmetric")
    names = [d.name for d in template.dofs]
    dm = _mirror_names(names)
    sign = []
    for i, d in enumerate(template.dofs):
        a = -M * torch.tensor(d.axis, dtype=torch.float64)
        b = torch.tensor(template.dofs[dm[i]].axis, dtype=torch.float64)
        dot = float(a @ b)
        if abs(abs(dot) - 1) > 1e-9:
            raise ShapeError(f"DoF {d.name!r} has no mirror axis in {names[dm[i]]!r}")
        sign.append(dot)
    x = poses.to(torch.float64)
    out = x.clone()
    out[:, 6:] = x[:, 6 + torch.tensor(dm)] * torch.tensor(sign, dtype=torch.float64)
    R = so3.exp(x[:, 3:6])
    Rm = M[:, None] * R * M[None, :]  # M R M
    out[:, :6] = root_twist(Rm, torch.zeros_like(Rm[:, :, 0]), rest[0])
    return normalise_poses(out, template).to(poses.dtype)


def _min_distance_subsample(joints: torch.Tensor, min_distance: float) -> torch.Tensor:
    """Indices of frames kept greedily: each at RMS joint distance ≥ ``min_distance`` (m) from
    the previously kept frame (the first frame is always kept)."""
    J = joints.shape[1]
    X = joints.reshape(joints.shape[0], -1).double().numpy()
    keep, last = [0], X[0]
    for i in range(1, X.shape[0]):
        if np.sqrt(((X[i] - last) ** 2).sum() / J) >= min_distance:
            keep.append(i)
            last = X[i]
    return torch.tensor(keep, dtype=torch.long)


# ---------------------------------------------------------------------------- k-medoids
def pairwise_pose_distance(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """RMS joint distance ``(N, M)`` (m) between joint sets ``a`` ``(N, J, 3)`` and ``b`` ``(M, J, 3)``:
    ``‖a_i − b_j‖_F / √J``."""
    J = a.shape[1]
    return torch.cdist(a.reshape(a.shape[0], -1), b.reshape(b.shape[0], -1)) / math.sqrt(J)


@dataclass
class KMedoidsResult:
    """Result of :func:`kmedoids`.

    Attributes:
        medoids: ``(K,)`` indices of the medoids into the input.
        labels: ``(N,)`` index (into ``medoids``) of each point's nearest medoid.
        cost: ``Σ_i min_k d(x_i, x_{medoid k})``.
    """

    medoids: torch.Tensor
    labels: torch.Tensor
    cost: float


def _pam_swap(D: torch.Tensor, med: torch.Tensor, max_iter: int) -> torch.Tensor:
    """PAM SWAP from the medoids ``med`` ``(K,)``: apply the best (medoid, non-medoid) exchange
    until none lowers ``Σ_i min_k D[i, m_k]``; all exchanges of a medoid slot are scored at once."""
    N, K = D.shape[0], med.numel()
    for _ in range(max_iter):
        Dm = D[:, med]  # (N, K)
        two = Dm.topk(2, dim=1, largest=False)
        d1, d2, n1 = two.values[:, 0], two.values[:, 1], two.indices[:, 0]
        cost = float(d1.sum())
        best, best_k, best_h = cost - 1e-12 * max(1.0, cost), -1, -1
        is_med = torch.zeros(N, dtype=torch.bool, device=D.device)
        is_med[med] = True
        for k in range(K):
            others = torch.where(n1 == k, d2, d1)  # (N,) distance to the other medoids
            new = torch.minimum(D, others[None, :]).sum(1)  # new[h]: cost after m_k <- h
            new[is_med] = math.inf
            h = int(new.argmin())
            if float(new[h]) < best:
                best, best_k, best_h = float(new[h]), k, h
        if best_k < 0:
            break
        med = med.clone()
        med[best_k] = best_h
    return med


def kmedoids(D: torch.Tensor, K: int, n_init: int = 8, seed: int = 0,
             max_iter: int = 100) -> KMedoidsResult:
    """k-medoids by PAM (BUILD, then SWAP) on a distance matrix ``D`` ``(N, N)`` (§6.3.3).

    BUILD adds greedily the point that lowers the cost ``Σ_i min_k D[i, m_k]`` most; SWAP
    (:func:`_pam_swap`) then exchanges medoids while the cost drops. SWAP is a local search,
    so it is also started from ``n_init − 1`` random medoid sets (k-medoids++ seeding: each
    next medoid drawn with probability ∝ its distance to the nearest chosen one, with
    ``torch.Generator().manual_seed(seed)``); the cheapest result is kept (deterministic).
    With ``N ≤ K`` every point is a medoid.
    """
    if D.dim() != 2 or D.shape[0] != D.shape[1]:
        raise ShapeError(f"D must be a square (N, N) matrix, got {tuple(D.shape)}")
    N = D.shape[0]
    if N == 0 or K < 1:
        raise ShapeError(f"need N ≥ 1 points and K ≥ 1 medoids, got N={N}, K={K}")
    if N <= K:
        idx = torch.arange(N, device=D.device)
        return KMedoidsResult(idx, idx.clone(), 0.0)
    D = D.double()
    first = int(D.sum(1).argmin())
    med = [first]
    near = D[:, first].clone()
    for _ in range(1, K):
        gain = (near[None, :] - D).clamp_min(0).sum(1)  # gain[h] of adding h
        gain[med] = -1.0
        h = int(gain.argmax())
        med.append(h)
        near = torch.minimum(near, D[:, h])
    starts = [torch.tensor(med, device=D.device)]
    gen = torch.Generator().manual_seed(int(seed))
    for _ in range(n_init - 1):  # k-medoids++ seeding: next medoid ∝ distance to the chosen
        pick = [int(torch.randint(N, (1,), generator=gen))]
        near = D[:, pick[0]].clone()
        for _ in range(1, K):
            w = near.cpu().clone()
            w[pick] = 0.0
            pick.append(int(torch.multinomial(w, 1, generator=gen)) if w.sum() > 0
                        else next(i for i in range(N) if i not in pick))
            near = torch.minimum(near, D[:, pick[-1]])
        starts.append(torch.tensor(pick, device=D.device))
    best = None
    for s in starts:
        m = _pam_swap(D, s, max_iter)
        cost = float(D[:, m].min(1).values.sum())
        if best is None or cost < best[0] - 1e-12 * max(1.0, cost):
            best = (cost, m)
    cost, m = best
    return KMedoidsResult(m, D[:, m].argmin(1), cost)


@dataclass
class ClassMedoids:
    """K code poses per posebyte class (§6.3.3).

    Attributes:
        posebits: the ``m`` posebits that define the classes.
        classes: ``(C,)`` int64 posebyte indices present in the database, ascending.
        medoids: ``(C, K)`` database indices of the code poses, ``−1`` padding where a
            class has fewer than ``K`` poses (those keep all their poses).
        counts: ``(C,)`` number of code poses of each class (``min(K, size)``).
        sizes: ``(C,)`` number of database poses in each class.
    """

    posebits: tuple[Posebit, ...]
    classes: torch.Tensor
    medoids: torch.Tensor
    counts: torch.Tensor
    sizes: torch.Tensor

    @property
    def K(self) -> int:
        return self.medoids.shape[1]

    def rows(self, posebytes: torch.Tensor) -> torch.Tensor:
        """Row of each posebyte index ``(...)`` in :attr:`classes`, ``−1`` where absent."""
        c = self.classes.to(posebytes.device)
        pos = torch.searchsorted(c, posebytes.contiguous()).clamp(max=max(len(c) - 1, 0))
        found = (c[pos] == posebytes) if len(c) else torch.zeros_like(posebytes, dtype=torch.bool)
        return torch.where(found, pos, torch.full_like(pos, -1))


# ----------------------------------------------------------------------------- database
class MoCapDatabase:
    """Normalised MoCap poses on the thesis31 template, with their source and category (§6.5).

    Attributes:
        skeleton: the template (:func:`thesis31`).
        poses: ``(N, D)`` float32 normalised pose vectors (root twist ``(v, ω)``, angles).
        joints: ``(N, J, 3)`` float32 joint positions (m), root at the origin, no yaw.
        source: ``(N,)`` int64 index into :attr:`sources` (file/motion names).
        frame: ``(N,)`` int64 frame of each pose in its source motion.
        category: ``(N,)`` int64 index into :attr:`categories` (motion category).
        sources, categories: name lists.
    """

    def __init__(self, poses: torch.Tensor, joints: torch.Tensor, source: torch.Tensor,
                 frame: torch.Tensor, category: torch.Tensor, sources: Sequence[str],
                 categories: Sequence[str], skeleton: Skeleton | None = None):
        self.skeleton = skeleton or thesis31()
        N = poses.shape[0]
        J, D = self.skeleton.n_joints, self.skeleton.pose_dim
        if poses.shape != (N, D) or joints.shape != (N, J, 3):
            raise ShapeError(f"poses must be (N, {D}) and joints (N, {J}, 3), got "
                             f"{tuple(poses.shape)} and {tuple(joints.shape)}")
        for name, t in (("source", source), ("frame", frame), ("category", category)):
            if t.shape != (N,):
                raise ShapeError(f"{name} must have shape ({N},), got {tuple(t.shape)}")
        self.poses, self.joints = poses.float(), joints.float()
        self.source, self.frame, self.category = source.long(), frame.long(), category.long()
        self.sources, self.categories = list(sources), list(categories)
        self._medoid_cache: dict = {}

    def __len__(self) -> int:
        return self.poses.shape[0]

    def __repr__(self) -> str:
        return (f"MoCapDatabase({len(self)} poses from {len(self.sources)} motions, "
                f"categories: {', '.join(self.categories)})")

    # ----------------------------------------------------------------- building
    @classmethod
    def from_motions(cls, motions: Sequence[Motion], categories: Sequence[str] | None = None,
                     step: int | Sequence[int] = 1, min_distance: float | None = None,
                     template: Skeleton | None = None, progress: bool = False) -> MoCapDatabase:
        """Build the database from motions (§6.5).

        Motions not on thesis31 are retargeted first (:func:`~posenet_hybrid.body.retarget.retarget`).

        Args:
            motions: motions in metres, thesis31 or any retargetable skeleton.
            categories: one motion category per motion (default: the motion's name).
            step: keep every ``step``-th frame (applied before retargeting); one int for all
                motions or one per motion.
            min_distance: then keep a frame only if its RMS joint distance (m) to the last
                kept frame of its motion is at least this (``None``: keep all).
            template: template skeleton (default :func:`thesis31`).
            progress: show a tqdm progress bar.
        """
        from ..body.retarget import to_thesis31

        template = template or thesis31()
        if categories is not None and len(categories) != len(motions):
            raise ShapeError(f"{len(categories)} categories for {len(motions)} motions")
        steps = [int(step)] * len(motions) if isinstance(step, int) else [int(s) for s in step]
        if len(steps) != len(motions) or min(steps, default=1) < 1:
            raise ShapeError(f"step must be ≥ 1, one for all or one per motion, got {step}")
        chain = KinematicChain(template, dtype=torch.float64)
        cats = list(categories) if categories is not None else [m.name for m in motions]
        cat_names = sorted(set(cats))
        parts = {k: [] for k in ("poses", "joints", "source", "frame", "category")}
        it = motions
        if progress:
            from tqdm import tqdm

            it = tqdm(motions, desc="MoCap database", unit="motion")
        for s, motion in enumerate(it):
            frames = torch.arange(0, len(motion), steps[s])
            m = to_thesis31(motion.slice(0, None, steps[s]))
            x = normalise_poses(m.poses.to(torch.float64), template)
            P = chain.joint_positions(x)
            if min_distance is not None:
                keep = _min_distance_subsample(P, float(min_distance))
                x, P, frames = x[keep], P[keep], frames[keep]
            n = x.shape[0]
            parts["poses"].append(x)
            parts["joints"].append(P)
            parts["source"].append(torch.full((n,), s))
            parts["frame"].append(frames)
            parts["category"].append(torch.full((n,), cat_names.index(cats[s])))
        if not parts["poses"]:
            raise ShapeError("no motions given")
        cat = {k: torch.cat(v) for k, v in parts.items()}
        return cls(cat["poses"], cat["joints"], cat["source"], cat["frame"], cat["category"],
                   [m.name for m in motions], cat_names, template)

    @classmethod
    def from_mocap_dir(cls, directory: str | Path, files: Sequence[str | Path] | None = None,
                       fps: float = 15.0, min_distance: float | None = None,
                       progress: bool = True) -> MoCapDatabase:
        """Build the database from the shared mocap folder (its README describes the layout).

        Reads ``cmu38_expmap/train/<category>/*.txt`` (category = folder),
        ``cmu_bvh/<category>/*.bvh``, ``cmu_asfamc/*.asf`` + ``.amc`` (category ``asfamc``)
        and ``deepmimic/humanoid3d_<clip>.txt`` (category = clip), in CMU units × 0.056444
        (m) and metres, then :meth:`from_motions`.

        Args:
            directory: the mocap folder.
            files: optional subset, paths relative to ``directory`` (or absolute); for ASF/AMC
                name the ``.amc`` file.
            fps: target frame rate: every ``round(fps_file / fps)``-th frame is kept.
            min_distance: see :meth:`from_motions`.
            progress: tqdm progress bar over files.
        """
        from ..body.formats import motion_source, read_motion

        root = Path(directory)
        if not root.is_dir():
            raise FormatError(root, "mocap directory not found")
        if files is None:
            found = sorted((root / "cmu38_expmap" / "train").glob("*/*.txt"))
            found += sorted((root / "cmu_bvh").glob("*/*.bvh"))
            found += sorted((root / "cmu_asfamc").glob("*.amc"))
            found += sorted((root / "deepmimic").glob("humanoid3d_*.txt"))
        else:
            found = [Path(f) if Path(f).is_absolute() else root / f for f in files]
        if not found:
            raise FormatError(root, "no motion files found")
        it = found
        if progress:
            from tqdm import tqdm

            it = tqdm(found, desc="reading mocap", unit="file")
        motions, cats, steps = [], [], []
        for path in it:
            if not path.is_file():
                raise FormatError(path, "motion file not found")
            kind = motion_source(path)[0]
            # the database keeps every frame of the files (no leading-glitch trimming)
            m = read_motion(path, trim_glitches=False)
            c = {"asf_amc": "asfamc", "deepmimic": path.stem.removeprefix("humanoid3d_")}.get(
                kind, path.parent.name)
            steps.append(max(1, int(round(m.fps / fps))))
            motions.append(m)
            cats.append(c)
        db = cls.from_motions(motions, cats, steps, min_distance, progress=progress)
        db.sources = [str(p.relative_to(root)) if p.is_relative_to(root) else str(p) for p in found]
        return db

    def with_mirrors(self) -> MoCapDatabase:
        """This database followed by the left–right mirror of every pose (:func:`mirror_poses`);
        a mirrored pose keeps the source, frame and category of its original."""
        chain = KinematicChain(self.skeleton, dtype=torch.float64)
        m = mirror_poses(self.poses.double(), self.skeleton)
        return MoCapDatabase(torch.cat([self.poses, m.float()]),
                             torch.cat([self.joints, chain.joint_positions(m).float()]),
                             self.source.repeat(2), self.frame.repeat(2), self.category.repeat(2),
                             self.sources, self.categories, self.skeleton)

    def subsample(self, min_distance: float) -> MoCapDatabase:
        """The poses kept by a greedy min-distance pass over the whole database: a pose is kept
        when its RMS joint distance (m) to every kept pose is at least ``min_distance``
        (blocks of 256 against the kept set; order: database order)."""
        X = self.joints.reshape(len(self), -1).double()
        J = self.joints.shape[1]
        keep: list[int] = []
        kept = X[:0]
        for s in range(0, len(self), 256):
            blk = X[s:s + 256]
            d = (torch.cdist(blk, kept) / math.sqrt(J)).amin(1) if len(kept) else torch.full(
                (len(blk),), math.inf, dtype=X.dtype)
            for i in range(len(blk)):
                if d[i] < min_distance:
                    continue
                if keep and keep[-1] >= s:  # compare with the poses just kept in this block
                    new = X[[k for k in keep if k >= s]]
                    if float((blk[i] - new).norm(dim=1).min()) / math.sqrt(J) < min_distance:
                        continue
                keep.append(s + i)
            kept = X[keep]
        idx = torch.tensor(keep, dtype=torch.long)
        return MoCapDatabase(self.poses[idx], self.joints[idx], self.source[idx], self.frame[idx],
                             self.category[idx], self.sources, self.categories, self.skeleton)

    # ---------------------------------------------------------------- posebits
    def posebits(self, posebits: Sequence[Posebit] = THESIS_POOL) -> torch.Tensor:
        """``(N, m)`` bool posebits of every pose (:func:`~.definitions.evaluate`)."""
        return evaluate(list(posebits), self.joints, self.skeleton)

    def posebytes(self, posebits: Sequence[Posebit]) -> torch.Tensor:
        """``(N,)`` int64 class of every pose: its posebits packed, ``Σ_i a_i 2^i``."""
        return pack_bits(self.posebits(posebits))

    def class_medoids(self, posebits: Sequence[Posebit], K: int = 10, seed: int = 0,
                      max_points: int = 3000) -> ClassMedoids:
        """K-medoids of every posebyte class (§6.3.3) on the joint positions.

        Distances are RMS joint distances (:func:`pairwise_pose_distance`); PAM with restarts
        (:func:`kmedoids`, seeded by ``seed``). Classes with fewer than ``K`` poses keep them
        all. A class larger than ``max_points`` is clustered on a random subset of that size
        drawn with ``torch.Generator().manual_seed(seed)``. Results are cached per
        (posebits, K, seed, max_points).
        """
        key = (tuple(posebits), int(K), int(seed), int(max_points))
        if key in self._medoid_cache:
            return self._medoid_cache[key]
        codes = self.posebytes(posebits)
        classes, inverse, sizes = torch.unique(codes, sorted=True, return_inverse=True,
                                               return_counts=True)
        C = classes.shape[0]
        med = torch.full((C, K), -1, dtype=torch.long)
        counts = torch.zeros(C, dtype=torch.long)
        gen = torch.Generator().manual_seed(int(seed))
        order = torch.argsort(inverse, stable=True)
        starts = torch.cumsum(sizes, 0) - sizes
        for c in range(C):
            members = order[starts[c]: starts[c] + sizes[c]]
            if members.numel() > max_points:
                members = members[torch.randperm(members.numel(), generator=gen)[:max_points]]
                members = members.sort().values
            X = self.joints[members].double()
            res = kmedoids(pairwise_pose_distance(X, X), K, seed=seed)
            k = res.medoids.numel()
            med[c, :k] = members[res.medoids]
            counts[c] = k
        out = ClassMedoids(tuple(posebits), classes, med, counts, sizes)
        self._medoid_cache[key] = out
        return out

    def query(self, conditions: Mapping[str, bool], posebits: Sequence[Posebit] = THESIS_POOL
              ) -> torch.Tensor:
        """Indices ``(n,)`` of the poses whose posebits match every condition (Fig. 6.13).

        Args:
            conditions: posebit name → required value, e.g.
                ``{"left_ankle_left_of_left_hip": True, "left_ankle_far_from_right_ankle": True}``.
            posebits: where the names are looked up (default :data:`THESIS_POOL`).
        """
        table = {p.name: p for p in posebits}
        unknown = [n for n in conditions if n not in table]
        if unknown:
            raise KeyError(f"unknown posebit(s) {unknown}; known: {', '.join(table)}")
        if not conditions:
            return torch.arange(len(self))
        bits = self.posebits([table[n] for n in conditions])
        want = torch.tensor([bool(v) for v in conditions.values()])
        return torch.nonzero((bits == want).all(1)).flatten()

    # ------------------------------------------------------------------ storage
    def save(self, path: str | Path) -> Path:
        """Write the database into the folder ``path``: ``tensors.pt`` (torch.save of the
        tensors) and ``meta.json`` (sources, categories, template rest pose)."""
        path = Path(path)
        path.mkdir(parents=True, exist_ok=True)
        torch.save({"poses": self.poses, "joints": self.joints, "source": self.source,
                    "frame": self.frame, "category": self.category}, path / "tensors.pt")
        meta = {"format": "posenet_hybrid.MoCapDatabase", "version": 1,
                "skeleton": self.skeleton.name, "sources": self.sources,
                "categories": self.categories,
                "rest_positions": self.skeleton.rest_positions.tolist()}
        (path / "meta.json").write_text(json.dumps(meta, indent=1))
        return path

    @classmethod
    def load(cls, path: str | Path) -> MoCapDatabase:
        """Read a database written by :meth:`save` (``torch.load(weights_only=True)``)."""
        path = Path(path)
        meta_path, tensor_path = path / "meta.json", path / "tensors.pt"
        for p in (meta_path, tensor_path):
            if not p.is_file():
                raise FormatError(p, "missing (not a MoCapDatabase folder)")
        try:
            meta = json.loads(meta_path.read_text())
        except json.JSONDecodeError as e:
            raise FormatError(meta_path, f"invalid JSON: {e.msg}", e.lineno) from None
        if not isinstance(meta, dict) or meta.get("format") != "posenet_hybrid.MoCapDatabase":
            raise FormatError(meta_path, "not a posenet_hybrid.MoCapDatabase metadata file")
        try:
            t = torch.load(tensor_path, weights_only=True)
        except Exception as e:  # noqa: BLE001 - any unpickling failure is a format error
            raise FormatError(tensor_path, f"cannot read tensors: {e}") from None
        need = ("poses", "joints", "source", "frame", "category")
        if not isinstance(t, dict) or any(k not in t for k in need):
            raise FormatError(tensor_path, f"expected a dict with keys {need}")
        skel = thesis31()
        if "rest_positions" in meta:
            skel = skel.with_rest_positions(meta["rest_positions"], name=meta.get("skeleton"))
        try:
            return cls(*(t[k] for k in need), meta["sources"], meta["categories"], skel)
        except ShapeError as e:
            raise FormatError(tensor_path, str(e)) from None
