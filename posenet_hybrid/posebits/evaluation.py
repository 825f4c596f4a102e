"""Helpers of the posebits evaluation (thesis §6.8, Fig. 6.9–6.12; ``scripts/eval_posebits.py``).

* :func:`independent_top_k` — the ``n`` best posebytes of independent per-posebit
  classifiers. Without its co-occurrence term the score of the structural SVM is
  additive, ``G(r, a) = Σ_i a_i s_i(r)`` with ``s_i = b_iᵀ r`` and ``a_i ∈ {−1, +1}``
  (Eq. 6.2 with β = 0); with margin rescaling and the Hamming loss its QP then
  splits into one SVM per posebit (a one-bit SSVM; for one bit slack and margin
  rescaling coincide, Δ ∈ {0, 1}), so one set of per-posebit SVMs (the thesis'
  "single SVM for each of the 30 posebit candidates", §6.7.2) ranks the posebytes
  of *any* subset of posebits, also of more than :data:`~.ssvm.MAX_BITS` bits.
* :func:`camera_frame_poses` — the ground-truth pose of a rendered image in the
  frame of :func:`~.estimate.estimate_pose`: the normalised template pose (§6.5)
  turned by the yaw under which the camera sees it.
* :func:`joint_errors_mm` — root-centred mean joint position error (mm).
* :func:`estimate_in_chunks` — :func:`~.estimate.estimate_pose` over chunks of frames and
  blocks of candidates (for proposals as large as the whole MoCap database).
* :func:`procrustes_errors_mm` — the error after a similarity alignment (PA-MPJPE).
* :func:`platt_fit` / :func:`platt_prob` — classifier margins → probabilities (the soft prior).
* :func:`oracle_errors_mm` — the error of the best candidate at the true yaw (what the
  proposals allow; the 2D likelihood's choice among them costs the rest).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

from ..body.kinematics import KinematicChain
from ..body.skeleton import Skeleton
from ..errors import ShapeError
from ..geometry import so3
from .database import normalise_poses, remove_yaw
from .estimate import estimate_pose, rotate_yaw
from .ssvm import all_labelings


def independent_top_k(margins: torch.Tensor, n: int) -> tuple[torch.Tensor, torch.Tensor]:
    """The ``n`` best posebytes ``(B, n, m)`` bool and their scores ``(B, n)``, best first, of the
    additive score ``G(a) = Σ_i a_i s_i`` (``a_i = +1`` for a true bit, −1 for a false one).

    The best posebyte sets bit ``i`` where ``s_i > 0``; flipping a set ``S`` of its bits costs
    ``2 Σ_{i∈S} |s_i|``. A set that contains the bit of rank ``j`` (by ``|s_i|``, from 0) costs at
    least as much as the ``j + 1`` sets ∅ and the single flips of the cheaper bits, so the ``n``
    best posebytes only flip bits among the ``n − 1`` cheapest: ``2^(n−1)`` sets are scored per
    image instead of ``2^m`` (exact; ties in cost may be ordered differently from an
    enumeration of all posebytes).

    Args:
        margins: ``(B, m)`` per-posebit scores ``s_i = b_iᵀ r`` (half the difference of a
            one-bit ``StructuredSVM``'s scores of true and false).
        n: number of posebytes, ``1 ≤ n ≤ 2^m``.

    Returns:
        ``(labelings, scores)`` as :meth:`~.ssvm.StructuredSVM.top_k` returns them.
    """
    if margins.dim() != 2:
        raise ShapeError(f"margins must have shape (B, m), got {tuple(margins.shape)}")
    B, m = margins.shape
    if not (isinstance(n, int) and 1 <= n <= 2 ** m):
        raise ShapeError(f"n must be an integer in [1, 2^{m}], got {n!r}")
    best = margins > 0
    cost = 2 * margins.abs()
    q = min(n - 1, m)
    cheap = cost.argsort(dim=1, stable=True)[:, :q]  # (B, q) the cheapest bits to flip
    subsets = all_labelings(q, margins.device)  # (2^q, q)
    c = cost.gather(1, cheap) @ subsets.to(cost.dtype).T  # (B, 2^q) cost of each flip set
    top = c.topk(n, dim=1, largest=False, sorted=True)
    flips = torch.zeros(B, n, m, dtype=torch.bool, device=margins.device)
    flips.scatter_(2, cheap[:, None, :].expand(B, n, q), subsets[top.indices])
    scores = margins.abs().sum(1, keepdim=True) - top.values
    return best[:, None, :] ^ flips, scores


def stacked_margins(svms: Sequence, features: torch.Tensor) -> torch.Tensor:
    """``(B, M)`` per-posebit scores ``s_i = (G(r, +1) − G(r, −1)) / 2`` of ``M`` one-bit
    :class:`~.ssvm.StructuredSVM` s (``decision_scores`` columns: false, true) on ``features``."""
    cols = []
    for s in svms:
        if s.n_bits != 1:
            raise ShapeError(f"stacked_margins needs one-bit SVMs, got one with {s.n_bits} bits")
        S = s.decision_scores(features)
        cols.append(0.5 * (S[:, 1] - S[:, 0]))
    return torch.stack(cols, 1)


def camera_frame_poses(poses: torch.Tensor, camera_yaw: torch.Tensor, template: Skeleton
                       ) -> torch.Tensor:
    """Ground-truth poses ``(B, D)`` of rendered images in the frame of :func:`~.estimate.estimate_pose`.

    The renderer (:func:`~.render.render_sample`) puts its camera at azimuth ``φ`` about the
    body (eye at ``centre + d (cos φ, sin φ, ·)``, looking back at the body, image right =
    ``z_cam × up``); the estimator's camera looks along −x with image right = +y. Turning the
    world by ``−φ`` about the vertical maps one onto the other, so the pose, normalised onto
    ``template`` (§6.5: template bones, root at the origin, heading ``ψ`` removed), is turned
    by ``ψ − φ`` (:func:`~.estimate.rotate_yaw`).

    Args:
        poses: ``(B, D)`` poses of the rendered bodies (thesis31 DoFs, any proportions).
        camera_yaw: ``(B,)`` camera azimuth ``φ`` (rad) of each image (``meta.json`` ``"yaw"``).
        template: the MoCap database's template skeleton.
    """
    x = poses.to(torch.float64)
    _, psi = remove_yaw(so3.exp(x[:, 3:6]))
    return rotate_yaw(normalise_poses(x, template), psi - camera_yaw.to(torch.float64))


def view_angle(poses: torch.Tensor, camera_yaw: torch.Tensor) -> torch.Tensor:
    """``(B,)`` angle (rad, in ``(−π, π]``) between the body heading ``ψ`` and the camera
    azimuth ``φ``: 0 = the camera sees the person from the front, ±π = from behind."""
    _, psi = remove_yaw(so3.exp(poses.to(torch.float64)[:, 3:6]))
    return wrap_angle(psi - camera_yaw.to(torch.float64))


def joint_errors_mm(chain: KinematicChain, poses_est: torch.Tensor, poses_true: torch.Tensor,
                    joints: Sequence[int] | None = None) -> torch.Tensor:
    """``(B,)`` mean joint position error (mm) of each frame, both poses root-centred.

    Args:
        chain: kinematic chain of the template body (both poses are evaluated on it).
        poses_est, poses_true: ``(B, D)`` pose vectors.
        joints: joint indices averaged over (default: all).
    """
    if poses_est.shape != poses_true.shape:
        raise ShapeError(f"shapes differ: {tuple(poses_est.shape)} vs {tuple(poses_true.shape)}")
    dt = chain.rest.dtype
    Pe = chain.joint_positions(poses_est.to(dt))
    Pt = chain.joint_positions(poses_true.to(dt))
    Pe, Pt = Pe - Pe[:, :1], Pt - Pt[:, :1]  # joint 0 is the root
    if joints is not None:
        sel = list(joints)
        Pe, Pt = Pe[:, sel], Pt[:, sel]
    return 1000.0 * (Pe - Pt).norm(dim=-1).mean(-1)


def estimate_in_chunks(joints2d: torch.Tensor, candidates: torch.Tensor, weights: torch.Tensor,
                       candidate_joints: torch.Tensor, n_yaw: int = 32, chunk: int = 64,
                       block: int | None = None, progress: str | None = None,
                       beta: float | torch.Tensor = 1.0, camera_posebits: Sequence | None = None,
                       camera_vectors: torch.Tensor | None = None,
                       camera_prob: torch.Tensor | None = None, labelled: bool = False
                       ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """:func:`~.estimate.estimate_pose` evaluated ``chunk`` frames and ``block`` candidates at a time.

    The estimate is the hypothesis of largest ``−β Σ e² + log w`` over all candidates and yaws,
    so the best of each block of candidates, compared by that log-posterior, is the overall
    best (exact; small blocks keep the distance tensor in the CPU cache when every database
    pose is a candidate). With ``block`` every block needs a positive weight in every frame.

    Args:
        joints2d: ``(B, J2, 2)`` unlabelled 2D joints.
        candidates: ``(B, K, D)`` (may be an expanded view, e.g. the whole database for every frame).
        weights: ``(B, K)``.
        candidate_joints: ``(B, K, Jm, 3)`` the model joints of the candidates.
        n_yaw: yaw angles.
        chunk: frames per call.
        block: candidates per call (``None``: all).
        progress: tqdm description (``None``: no bar).
        beta: float or ``(B,)``; camera_posebits, camera_vectors ``(B, K, m_c, 3)``, camera_prob
            ``(B, m_c)``, labelled: as :func:`~.estimate.estimate_pose` takes them.

    Returns:
        ``(pose (B, D), yaw (B,), candidate (B,))``: the estimate ``M(θ*; x*)``, ``θ*`` (rad) and
        the index of ``x*`` in ``candidates``.
    """
    from tqdm import tqdm

    B, K = candidates.shape[:2]
    step = K if block is None else max(1, int(block))
    poses, yaws, cands = [], [], []
    beta = torch.as_tensor(beta, dtype=joints2d.dtype)
    beta = beta.expand(B) if beta.dim() == 0 else beta
    cam = camera_posebits is not None and len(camera_posebits) > 0
    for s in tqdm(range(0, B, max(1, chunk)), desc=progress, unit="chunk", disable=progress is None,
                  leave=False):
        sl = slice(s, s + chunk)
        best = None
        for k0 in range(0, K, step):
            ks = slice(k0, k0 + step)
            extra = {} if not cam else dict(
                camera_posebits=camera_posebits, camera_vectors=camera_vectors[sl, ks].contiguous(),
                camera_prob=camera_prob[sl])
            est = estimate_pose(joints2d[sl], candidates[sl, ks].contiguous(), weights[sl, ks].contiguous(),
                                n_yaw=n_yaw, candidate_joints=candidate_joints[sl, ks].contiguous(),
                                beta=beta[sl], labelled=labelled, **extra)
            cur = (est.log_posterior, est.pose, est.yaw, est.candidate + k0)
            if best is None:
                best = cur
            else:
                win = cur[0] > best[0]
                best = tuple(torch.where(win.reshape(-1, *([1] * (c.dim() - 1))), c, b)
                             for c, b in zip(cur, best, strict=True))
        poses.append(best[1])
        yaws.append(best[2])
        cands.append(best[3])
    if not poses:
        z = candidates.new_zeros(0)
        return candidates.new_zeros(0, candidates.shape[-1]), z, z.long()
    return torch.cat(poses), torch.cat(yaws), torch.cat(cands)


def oracle_errors_mm(candidate_joints: torch.Tensor, valid: torch.Tensor, yaw: torch.Tensor,
                     true_joints: torch.Tensor, chunk: int = 32) -> torch.Tensor:
    """``(B,)`` error (mm) of the best candidate if the yaw were known: the minimum over the
    valid candidates of the mean distance between ``Rz(yaw) c_k`` and the true joints.

    Args:
        candidate_joints: ``(B, K, Jm, 3)`` yaw-free candidate joints, root-centred (m).
        valid: ``(B, K)`` bool, the candidates that count (e.g. ``weights > 0``).
        yaw: ``(B,)`` true yaw (rad) of each frame.
        true_joints: ``(B, Jm, 3)`` root-centred true joints in the estimator's frame (m).
        chunk: frames per step (the rotated candidates of one step are materialised).
    """
    out = []
    for s in range(0, candidate_joints.shape[0], chunk):
        sl = slice(s, s + chunk)
        c, sn = torch.cos(yaw[sl]).to(candidate_joints.dtype), torch.sin(yaw[sl]).to(candidate_joints.dtype)
        z, o = torch.zeros_like(c), torch.ones_like(c)
        Rz = torch.stack([c, -sn, z, sn, c, z, z, z, o], -1).reshape(-1, 1, 1, 3, 3)
        P = (Rz @ candidate_joints[sl, ..., None])[..., 0]
        d = (P - true_joints[sl, None].to(P.dtype)).norm(dim=-1).mean(-1)
        out.append(torch.where(valid[sl], d, torch.inf).amin(1))
    return 1000.0 * torch.cat(out)


def procrustes_align(est: torch.Tensor, true: torch.Tensor) -> torch.Tensor:
    """``est`` ``(B, J, 3)`` after the similarity transform (scale, rotation, translation) that
    brings it closest to ``true`` ``(B, J, 3)`` in the least-squares sense (Umeyama; proper
    rotations only: a mirror image is not aligned away)."""
    if est.shape != true.shape or est.dim() != 3 or est.shape[-1] != 3:
        raise ShapeError(f"est and true must be (B, J, 3) of one shape, got {tuple(est.shape)} "
                         f"and {tuple(true.shape)}")
    X = est.double() - est.double().mean(1, keepdim=True)
    Y = true.double() - true.double().mean(1, keepdim=True)
    U, S, Vh = torch.linalg.svd(X.transpose(1, 2) @ Y)  # X^T Y = U S V^T
    d = torch.sign(torch.linalg.det(U @ Vh))
    D = torch.ones_like(S)
    D[:, -1] = torch.where(d == 0, torch.ones_like(d), d)
    R = (U * D[:, None, :]) @ Vh  # maps rows: X R ≈ Y / s
    var = X.square().sum((1, 2)).clamp_min(1e-300)
    scale = (S * D).sum(1) / var
    return scale[:, None, None] * (X @ R) + true.double().mean(1, keepdim=True)


def procrustes_errors_mm(est: torch.Tensor, true: torch.Tensor) -> torch.Tensor:
    """``(B,)`` mean joint error (mm) of joints ``est`` ``(B, J, 3)`` (m) after
    :func:`procrustes_align` onto ``true`` (PA-MPJPE)."""
    return 1000.0 * (procrustes_align(est, true) - true.double()).norm(dim=-1).mean(-1)


def platt_fit(margins: torch.Tensor, labels: torch.Tensor, iters: int = 50,
              reg: float = 1e-3) -> torch.Tensor:
    """Per-column Platt scaling: ``(m, 2)`` ``(a, b)`` with ``p(true) = σ(a s + b)`` fitted by
    Newton's method on the log-loss of margins ``(n, m)`` against bool ``labels`` ``(n, m)``
    (a small ridge ``reg`` keeps separable columns finite)."""
    if margins.shape != labels.shape or margins.dim() != 2:
        raise ShapeError(f"margins and labels must be (n, m) of one shape, got "
                         f"{tuple(margins.shape)} and {tuple(labels.shape)}")
    s, y = margins.double(), labels.double()
    n, m = s.shape
    X = torch.stack([s, torch.ones_like(s)], -1)  # (n, m, 2)
    w = torch.zeros(m, 2, dtype=torch.float64)
    w[:, 0] = 1.0
    for _ in range(iters):
        z = (X * w).sum(-1)
        q = torch.sigmoid(z)
        g = ((q - y)[..., None] * X).sum(0) / n + reg * w
        Hm = ((q * (1 - q))[..., None, None] * X[..., :, None] * X[..., None, :]).sum(0) / n
        Hm = Hm + reg * torch.eye(2, dtype=torch.float64)
        step = torch.linalg.solve(Hm, g[..., None])[..., 0]
        w = w - step
        if float(step.abs().max()) < 1e-10:
            break
    return w


def platt_prob(margins: torch.Tensor, ab: torch.Tensor) -> torch.Tensor:
    """``(B, m)`` probabilities ``σ(a s + b)`` of margins ``(B, m)`` and :func:`platt_fit` ``(m, 2)``."""
    return torch.sigmoid(margins.double() * ab[:, 0] + ab[:, 1])


def wrap_angle(a: torch.Tensor) -> torch.Tensor:
    """Angles (rad) wrapped to ``(−π, π]``."""
    return torch.atan2(torch.sin(a), torch.cos(a))


__all__ = ["camera_frame_poses", "estimate_in_chunks", "independent_top_k", "joint_errors_mm",
           "oracle_errors_mm", "platt_fit", "platt_prob", "procrustes_align", "procrustes_errors_mm",
           "stacked_margins", "view_angle", "wrap_angle"]
