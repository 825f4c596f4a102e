"""3D pose from unlabelled 2D joints and posebit proposals (§6.4, §6.7.3, Eq. 6.12–6.14).

The image likelihood is a product of isotropic Gaussians on the 2D joints
``z = (m_1 … m_J2)`` without body-part labels (Eq. 6.13):
``p(z|x) = exp(−Σ_i e²(m_i|x)) / C`` with ``e(m_i|x) = min_j ‖m_i − Proj(F(x; j))‖``
(Eq. 6.14), the distance from each detected point to the *closest* projected
model joint (the minimum runs over the model joints ``j`` for every detection
``i`` independently: no labelling, permutation or left/right assignment is
solved; a point may match any joint). ``Proj`` is an orthographic camera whose
scale matches the person's height in the image: ``s = h_img / h_pose`` with
``h_img`` the extent of the 2D joints (max − min, §6.7.3) and ``h_pose`` the
vertical extent of the hypothesis' joints; the hypothesis' projected bounding
box is centred on the detections' bounding box. The root orientation is
searched over ``n_yaw`` equally spaced rotations ``M(θ; x)`` about the vertical
axis (32 in the thesis), and the estimate is (§6.4)

``x* = argmax_{x_{k,a_n}} max_θ p(z | M(θ; x_{k,a_n})) w_{k,a_n}``

evaluated for every candidate and yaw of a frame in one batched computation.

Camera-relative posebits (:data:`~.definitions.CAMERA_POOL`, issue 15) depend on the
hypothesis' yaw, so they weigh every (candidate, yaw) pair instead of the candidate:
``log p(c(M(θ; x)) | r) = Σ_i log p_i^{c_i} (1 − p_i)^{1 − c_i}`` with ``p_i`` the probability
that camera bit ``i`` is true (:func:`camera_log_prior`), added to the log-posterior.

Camera: the person at yaw ``θ`` is seen from the front (along −x of the
rotated pose), image ``u`` = world ``y`` (the person's left appears on the
image's right) and image ``v`` = ``−z`` (image rows grow downwards) or ``+z``
with ``image_y_down=False``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import torch

from .. import _ext
from ..body.kinematics import KinematicChain
from ..body.presets import thesis31
from ..body.skeleton import Skeleton
from ..errors import ShapeError
from ..geometry import se3, so3

#: 15 joints of a HumanEva-like 2D detector: head, neck, pelvis, and per side shoulder, elbow,
#: wrist, hip, knee, ankle (thesis31 names).
DETECTOR_JOINTS = ("head", "neck", "root") + tuple(
    f"{s}_{j}" for s in ("left", "right")
    for j in ("shoulder", "elbow", "wrist", "hip", "knee", "ankle"))


@dataclass
class PoseEstimate:
    """Result of :func:`estimate_pose` for a batch of images.

    Attributes:
        pose: ``(B, D)`` estimated pose vector ``M(θ*; x*)`` (yaw applied about the root).
        yaw: ``(B,)`` yaw ``θ*`` (rad) of the best hypothesis.
        error: ``(B,)`` ``Σ_i e²(m_i|x*)`` (Eq. 6.13–6.14), squared image units.
        candidate: ``(B,)`` index of the best candidate in ``candidates``.
        yaw_index: ``(B,)`` index of ``θ*`` in ``2π k / n_yaw``.
        log_posterior: ``(B,)`` ``−β Σ_i e² + log w`` of the best hypothesis.
        projection: ``(B, Jm, 2)`` image positions of the model joints of ``x*``.
        scale: ``(B,)`` orthographic scale (image units per metre).
    """

    pose: torch.Tensor
    yaw: torch.Tensor
    error: torch.Tensor
    candidate: torch.Tensor
    yaw_index: torch.Tensor
    log_posterior: torch.Tensor
    projection: torch.Tensor
    scale: torch.Tensor


def yaw_angles(n_yaw: int, dtype=torch.float32, device=None) -> torch.Tensor:
    """``(n_yaw,)`` angles ``2π k / n_yaw`` (rad)."""
    return torch.arange(n_yaw, dtype=dtype, device=device) * (2 * math.pi / n_yaw)


def project_hypotheses(joints3d: torch.Tensor, yaws: torch.Tensor, image_height: torch.Tensor,
                       image_center: torch.Tensor, image_y_down: bool = True
                       ) -> tuple[torch.Tensor, torch.Tensor]:
    """Orthographic projection of candidate joints at every yaw (``Proj ∘ M(θ; ·)``, §6.4).

    Args:
        joints3d: ``(B, K, Jm, 3)`` model joints of ``K`` candidates (m, yaw-free frame).
        yaws: ``(Y,)`` rotation angles about +z (rad), shared, or ``(B, Y)`` per frame.
        image_height: ``(B,)`` height of the person in the image (max − min of the 2D joints).
        image_center: ``(B, 2)`` centre of the 2D joints' bounding box.
        image_y_down: image ``v`` grows downwards (``v = −z``).

    Returns:
        ``(B, K, Y, Jm, 2)`` image points and ``(B, K)`` scale ``s = h_img / h_pose``.
    """
    B, K, Jm, _ = joints3d.shape
    z = joints3d[..., 2]
    h_pose = (z.amax(-1) - z.amin(-1)).clamp_min(1e-9)  # (B, K), yaw invariant
    scale = image_height[:, None] / h_pose
    P = joints3d * scale[:, :, None, None]
    yw = yaws if yaws.dim() == 2 else yaws[None].expand(B, -1)
    rot = torch.stack([torch.sin(yw), torch.cos(yw)], 1)  # (B, 2, Y): u = sin θ x + cos θ y
    u = (P[..., :2].reshape(B, K * Jm, 2) @ rot).reshape(B, K, Jm, -1).transpose(2, 3)
    u = u - 0.5 * (u.amax(-1, keepdim=True) + u.amin(-1, keepdim=True))  # (B, K, Y, Jm)
    v = -P[..., 2] if image_y_down else P[..., 2]
    v = v - 0.5 * (v.amax(-1, keepdim=True) + v.amin(-1, keepdim=True))  # (B, K, Jm)
    uv = torch.stack([u, v[:, :, None].expand_as(u)], dim=-1)
    return uv + image_center[:, None, None, None, :], scale


def chamfer_energy(points2d: torch.Tensor, projected: torch.Tensor,
                   center: torch.Tensor | None = None) -> torch.Tensor:
    """``Σ_i min_j ‖m_i − P_j‖²`` (Eq. 6.13–6.14) for detections ``(B, J2, 2)`` and projected
    model joints ``(B, ..., Jm, 2)``; returns ``(B, ...)``.

    Evaluated as ``‖m_i‖² + min_j (‖P_j‖² − 2 m_i·P_j)``: one batched matrix product per
    frame over all hypotheses, the minimum over ``j`` taken across rows of a
    ``(B, J2, Jm, H)`` layout (coordinates relative to ``center`` ``(B, 2)``, default the
    detections' mean, to keep float32 cancellation small).
    """
    B, J2 = points2d.shape[:2]
    lead, Jm = projected.shape[1:-2], projected.shape[-2]
    c = points2d.mean(1) if center is None else center
    m = points2d - c[:, None]
    P = projected.reshape(B, -1, Jm, 2) - c[:, None, None, :]
    P = P.transpose(1, 2).reshape(B, -1, 2)  # (B, Jm·H, 2), joint-major
    q = torch.baddbmm(P.square().sum(-1)[:, None, :], m, P.transpose(1, 2), alpha=-2)
    q = q.reshape(B, J2, Jm, -1).amin(2) + m.square().sum(-1)[:, :, None]  # (B, J2, H)
    return q.clamp_min(0).sum(1).reshape(B, *lead)


def fit_energies(P3: torch.Tensor, yaws: torch.Tensor, image_height: torch.Tensor,
                 image_center: torch.Tensor, joints2d: torch.Tensor, image_y_down: bool = True,
                 labelled: bool = False, max_elements: int = 2 ** 20
                 ) -> tuple[torch.Tensor, torch.Tensor]:
    """Energy of every (candidate, yaw) hypothesis: :func:`project_hypotheses` then
    :func:`chamfer_energy` (Eq. 6.14; ``labelled``: ``Σ_i ‖m_i − P_i‖²`` joint by joint).

    Args:
        P3: ``(B, K, Jm, 3)`` model joints (m, yaw-free frame).
        yaws: ``(Y,)`` angles (rad).
        image_height, image_center: ``(B,)``, ``(B, 2)`` of the detections' bounding box.
        joints2d: ``(B, J2, 2)`` detections (image units).
        max_elements: the eager path's ``(b, J2, Jm, K·Y)`` distance tensor is evaluated in
            chunks of frames of at most this many elements (small chunks stay in the CPU cache).

    Returns:
        ``(B, K, Y)`` energies (squared image units) and ``(B, K)`` scales. On the CPU without
        autograd the compiled op (``posenet_hybrid/_ext/posebit_fit.cpp``, one pass per
        candidate) computes them; the eager torch path, which it is tested equal to, runs
        everywhere else (and when :func:`posenet_hybrid._ext.load` gives ``None``).
    """
    ops = (_ext.load_for("posebit_fit", P3, joints2d)
           if P3.dtype in (torch.float32, torch.float64) and P3.shape[2] <= 64 else None)
    if ops is not None:
        dt = P3.dtype
        E, scale = ops.fit_energy(P3, yaws.to(dt), image_height.to(dt), image_center.to(dt),
                                  joints2d.to(dt), image_y_down, labelled)
        return E, scale
    B, K, Jm, _ = P3.shape
    chunk = max(1, max_elements // max(1, K * len(yaws) * joints2d.shape[1] * Jm))
    E_all, s_all = [], []
    for b0 in range(0, B, chunk):
        sl = slice(b0, b0 + chunk)
        uv, scale = project_hypotheses(P3[sl], yaws, image_height[sl], image_center[sl], image_y_down)
        if labelled:
            E_all.append((uv - joints2d[sl, None, None]).square().sum((-1, -2)))
        else:
            E_all.append(chamfer_energy(joints2d[sl], uv, image_center[sl]))
        s_all.append(scale)
    return torch.cat(E_all), torch.cat(s_all)


def camera_log_prior(vectors: torch.Tensor, posebits: Sequence, prob: torch.Tensor,
                     yaws: torch.Tensor, eps: float = 1e-6) -> torch.Tensor:
    """``(B, K, Y)`` log-probability of the camera posebits of every (candidate, yaw) hypothesis.

    At yaw ``θ`` the candidate's joints are ``Rz(θ) P``, seen by the estimator's camera on the
    +x axis, so the feature ``v · Rz(θ)ᵀ e_x = v_x cos θ − v_y sin θ`` of the vector ``v`` of
    :func:`~.definitions.camera_vectors` (yaw-free frame) decides the bit ``c_i(θ)``; the prior
    is ``Σ_i log(p_i)`` where the bit is true and ``log(1 − p_i)`` where false, ``p_i`` clamped
    to ``[eps, 1 − eps]`` (finite when ``p`` is 0 or 1: a hard gate with a floor).

    Args:
        vectors: ``(B, K, m, 3)`` camera vectors of the candidates (yaw-free frame).
        posebits: the ``m`` camera posebits (thresholds, ``greater``).
        prob: ``(B, m)`` probability that each bit is true (e.g. classifier output).
        yaws: ``(Y,)`` yaw angles (rad).
        eps: probability floor.
    """
    B, K, m, _ = vectors.shape
    if len(posebits) != m or prob.shape != (B, m):
        raise ShapeError(f"camera prior needs {m} posebits and prob of shape ({B}, {m}), got "
                         f"{len(posebits)} and {tuple(prob.shape)}")
    dt = vectors.dtype
    c, s = torch.cos(yaws).to(dt), torch.sin(yaws).to(dt)
    f = vectors[..., 0, None] * c - vectors[..., 1, None] * s  # (B, K, m, Y)
    t = vectors.new_tensor([p.threshold for p in posebits])[:, None]
    g = torch.tensor([p.greater for p in posebits], device=vectors.device)[:, None]
    bit = torch.where(g, f > t, f < t)
    p = prob.to(dt).clamp(eps, 1 - eps)[:, None, :, None]
    return torch.where(bit, p.log(), (1 - p).log()).sum(2)


def _default_chain(skeleton: Skeleton | None, dtype, device) -> KinematicChain:
    return KinematicChain(skeleton or thesis31(), dtype=dtype).to(device)


def rotate_yaw(poses: torch.Tensor, yaw: torch.Tensor) -> torch.Tensor:
    """``M(θ; x)``: pose vectors ``(..., D)`` rotated by ``yaw`` ``(...)`` about the world +z axis
    through the origin (the root of normalised poses): ``G_root ← Rz(θ) G_root``."""
    G = se3.exp(poses[..., :6])
    z = torch.zeros_like(yaw)
    Rz = so3.exp(torch.stack([z, z, yaw], dim=-1))
    out = poses.clone()
    out[..., :6] = se3.log(se3.from_rt(Rz, torch.zeros_like(yaw)[..., None].expand(*yaw.shape, 3))
                           @ G)
    return out


def estimate_pose(joints2d: torch.Tensor, candidates: torch.Tensor, weights: torch.Tensor,
                  n_yaw: int = 32, candidate_joints: torch.Tensor | None = None,
                  model_joints: Sequence[int] | Sequence[str] | None = None,
                  skeleton: Skeleton | None = None, chain: KinematicChain | None = None,
                  beta: float | torch.Tensor = 1.0, image_y_down: bool = True,
                  max_elements: int = 2 ** 20, camera_posebits: Sequence | None = None,
                  camera_vectors: torch.Tensor | None = None,
                  camera_prob: torch.Tensor | None = None, labelled: bool = False) -> PoseEstimate:
    """Pose estimate from unlabelled 2D joints and weighted candidates (§6.4, Eq. 6.12–6.14).

    Args:
        joints2d: ``(B, J2, 2)`` detected joint locations, no labels (image units).
        candidates: ``(B, K, D)`` candidate pose vectors (e.g. :class:`~.proposals.Proposals`
            ``.poses``; normalised: root at the origin).
        weights: ``(B, K)`` importance weights ``w_{k,a_n}`` (zeros exclude a candidate).
        n_yaw: number of root yaw angles (32 in §6.4).
        candidate_joints: optional ``(B, K, J, 3)`` joint positions of the candidates (skips
            forward kinematics).
        model_joints: joints projected as ``F(x; j)`` (indices or names; default: all).
        skeleton: skeleton of the candidates (default :func:`thesis31`), used for FK and names.
        chain: optional prebuilt :class:`KinematicChain` of ``skeleton``.
        beta: factor of ``Σ e²`` in the log-likelihood (1: Eq. 6.13 as written), a float or
            ``(B,)`` per frame (e.g. ``1 / (2 σ²)`` with ``σ`` a fraction of the person's height).
        image_y_down: image rows grow downwards.
        max_elements: the ``(B, J2, Jm, K·Y)`` distance tensor is evaluated in chunks of
            frames of at most this many elements (small chunks stay in the CPU cache).
        camera_posebits: optional ``m_c`` camera posebits; with ``camera_vectors``
            ``(B, K, m_c, 3)`` (:func:`~.definitions.camera_vectors` of the candidates' full
            joints) and ``camera_prob`` ``(B, m_c)`` (probability each bit is true)
            :func:`camera_log_prior` is added to every hypothesis' log-posterior.
        labelled: the detections are labelled, ``joints2d[:, i]`` is model joint ``i``: the energy
            is ``Σ_i ‖m_i − P_i‖²`` joint by joint instead of Eq. 6.14's nearest joint (needs
            ``J2 = Jm``).

    Returns:
        :class:`PoseEstimate`.
    """
    if joints2d.dim() != 3 or joints2d.shape[-1] != 2:
        raise ShapeError(f"joints2d must have shape (B, J2, 2), got {tuple(joints2d.shape)}")
    B, J2, _ = joints2d.shape
    if candidates.dim() != 3 or candidates.shape[0] != B:
        raise ShapeError(f"candidates must have shape ({B}, K, D), got {tuple(candidates.shape)}")
    K = candidates.shape[1]
    if weights.shape != (B, K):
        raise ShapeError(f"weights must have shape ({B}, {K}), got {tuple(weights.shape)}")
    if (weights < 0).any() or not (weights > 0).any(-1).all():
        raise ShapeError("weights must be non-negative with a positive entry per frame")
    if n_yaw < 1 or J2 < 1 or K < 1:
        raise ShapeError(f"need n_yaw, J2, K ≥ 1, got {n_yaw}, {J2}, {K}")
    skel = skeleton or (chain.skeleton if chain is not None else None)
    dtype, dev = joints2d.dtype, joints2d.device
    if candidate_joints is None:
        skel = skel or thesis31()
        chain = chain or _default_chain(skel, dtype, dev)
        candidate_joints = chain.joint_positions(
            candidates.reshape(B * K, -1).to(dtype)).reshape(B, K, -1, 3)
    elif candidate_joints.shape[:2] != (B, K) or candidate_joints.shape[-1] != 3:
        raise ShapeError(f"candidate_joints must have shape ({B}, {K}, J, 3), "
                         f"got {tuple(candidate_joints.shape)}")
    use_cam = camera_posebits is not None and len(camera_posebits) > 0
    if use_cam and (camera_vectors is None or camera_prob is None
                    or camera_vectors.shape[:3] != (B, K, len(camera_posebits))):
        raise ShapeError(f"camera posebits need camera_vectors ({B}, {K}, {len(camera_posebits)}, 3) "
                         "and camera_prob")
    beta_t = torch.as_tensor(beta, dtype=joints2d.dtype, device=joints2d.device)
    if beta_t.dim() == 0:
        beta_t = beta_t.expand(B)
    if beta_t.shape != (B,) or not (beta_t > 0).all():
        raise ShapeError(f"beta must be positive, a float or ({B},), got shape {tuple(beta_t.shape)}")
    if model_joints is not None:
        if skel is None and any(isinstance(j, str) for j in model_joints):
            skel = thesis31()
        sel = [skel.joint_index(j) if isinstance(j, str) else int(j) for j in model_joints]
        candidate_joints = candidate_joints[:, :, sel]
    P3 = candidate_joints.to(dtype)
    Jm = P3.shape[2]
    if labelled and Jm != J2:
        raise ShapeError(f"a labelled fit needs one model joint per detection, got {Jm} and {J2}")
    yaws = yaw_angles(n_yaw, dtype, dev)
    lo, hi = joints2d.amin(1), joints2d.amax(1)
    h_img = hi[:, 1] - lo[:, 1]
    center = 0.5 * (lo + hi)
    logw = torch.log(weights.to(dtype))
    E, scale = fit_energies(P3, yaws, h_img, center, joints2d, image_y_down, labelled,
                            max_elements)  # (B, K, Y), (B, K)
    score = -beta_t[:, None, None] * E + logw[:, :, None]
    if use_cam:
        score = score + camera_log_prior(camera_vectors.to(dtype), camera_posebits, camera_prob,
                                         yaws).to(dtype)
    best = score.reshape(B, -1).argmax(-1)
    k, y = best // n_yaw, best % n_yaw
    ar = torch.arange(B, device=dev)
    yaw = yaws[y]
    pose = rotate_yaw(candidates[ar, k].to(dtype), yaw)
    uv, _ = project_hypotheses(P3[ar, k][:, None], yaw[:, None], h_img, center, image_y_down)
    return PoseEstimate(pose=pose, yaw=yaw, error=E[ar, k, y], candidate=k, yaw_index=y,
                        log_posterior=score[ar, k, y], projection=uv[:, 0, 0],
                        scale=scale[ar, k])
