"""Sensor-to-bone offsets (Eq. 4.9) from an approximate start: several fitted frames, checked by video.

Eq. (4.9) estimates a sensor's offset ``R_BS = R_TB(x)ᵀ R_TS`` from one frame whose pose
``x`` is known. From an approximate start the pose of frame 0 is a fit, and one limb found
the wrong way round gives an offset that the trackers then trust for the whole sequence:
the IMU holds the limb where the fit put it. The offset is constant (§4.4.2), so

1. the pose of several frames spread over the first second is searched and fitted
   independently (:func:`~.search.search_start_pose`, :func:`~.bodyfit.fit_body`), each
   giving one estimate per sensor;
2. per sensor, the estimates are grouped into clusters of agreeing ones
   (:func:`~posenet_hybrid.sensors.imu.consensus_offsets`, repeatedly);
3. each cluster's mean is checked against the video of every fitted frame: the hybrid local
   tracker (Eq. 4.11) refines that frame's fit with this one sensor at the candidate offset,
   and the hybrid energies (video + λ sensor) of the refined poses are summed over the frames.
   The largest cluster is kept unless another candidate's energy is lower by more than
   ``offset_check_margin`` (relative). A wrong offset either leaves the sensor term unmet or pulls
   the limb out of the silhouettes; a cluster of frames that agree on a wrong fit (the same
   limb twisted the same way) is caught here, where a vote would keep it.

Frame 0 is then refined by the hybrid tracker with the chosen offsets.
"""

from __future__ import annotations

import dataclasses
import time

import torch

from ..body.pose import heading, upright_pose
from ..body.shape import BodyShape
from ..sensors.imu import consensus_offsets, estimate_offsets
from .bodyfit import FitSettings, fit_body
from .local import LHTConfig, LocalHybridTracker
from .search import SearchSettings, locate_person, search_start_pose

__all__ = ["offset_candidates", "offsets_over_frames"]


def offset_candidates(estimates: torch.Tensor, inlier_deg: float, max_candidates: int = 4
                      ) -> list[list[tuple[torch.Tensor, list[int]]]]:
    """Per sensor, the clusters of agreeing offset estimates, largest first.

    Args:
        estimates: ``(K, S, 3, 3)`` per-frame estimates (NaN blocks: no sample).
        inlier_deg: the largest angle between estimates of one cluster.
        max_candidates: at most this many clusters per sensor (the largest; a single frame's
            estimate is a cluster too: the one right fit among wrong ones may be alone).

    Returns:
        For each of the ``S`` sensors, a list of ``(R (3, 3) chordal mean, member frames
        indices into K)``; empty for a sensor without any estimate.
    """
    E = torch.as_tensor(estimates)
    K, S = E.shape[:2]
    out: list[list] = []
    for s in range(S):
        left = torch.isfinite(E[:, s].flatten(1)).all(-1)
        found: list = []
        while bool(left.any()):
            sub = torch.where(left[:, None, None], E[:, s], torch.full_like(E[:, s], float("nan")))
            R, inl = consensus_offsets(sub[:, None], inlier_deg)
            members = inl[:, 0].nonzero().flatten().tolist()
            found.append((R[0], members))
            if len(found) == max_candidates:
                break
            left &= ~inl[:, 0]
        out.append(found)
    return out


def offsets_over_frames(seq, x0: torch.Tensor, settings: SearchSettings | None = None,
                        fit: FitSettings | None = None) -> tuple[torch.Tensor, torch.Tensor, dict]:
    """Sensor-to-bone offsets of ``seq``'s tracking sensors from an approximate start (module docstring).

    Frames ``0 … offset_window − 1`` are sampled evenly (``offset_frames`` of them). Frame 0
    keeps ``x0``; every other frame is located (:func:`~.search.locate_person`), searched around
    the heading of the previous sampled frame and fitted (pose only) on the sequence's body.

    Args:
        seq: a :class:`~posenet_hybrid.data.types.Sequence` with its (fitted) body, IMUs and rig.
        x0: ``(D,)`` float64 fitted pose of frame 0.
        settings: ``offset_frames``, ``offset_window``, ``offset_inlier_deg``,
            ``start_refinement`` and the search settings (:class:`~.search.SearchSettings`).
        fit: the pose fit's settings.

    Returns:
        ``(R_BS (S, 3, 3) float64, x0 (D,), info)``: the offsets (a NaN block for a sensor
        without any sample in those frames), the refined frame-0 pose, and ``{"frames",
        "candidates" (per sensor: the member frames and the energy of each cluster),
        "chosen" (per sensor: the index of the winning cluster), "seconds"}``.
    """
    cfg = settings or SearchSettings()
    t0 = time.perf_counter()
    W = min(cfg.offset_window, seq.n_frames)
    K = max(1, min(cfg.offset_frames, W))
    frames = sorted({round(i * (W - 1) / max(K - 1, 1)) for i in range(K)})
    body = seq.body()
    chain = body.chain.double()
    bones = seq.rig.bone_index(seq.skeleton, "tracking")
    S = len(bones)
    shape = BodyShape.from_skeleton(seq.skeleton, seq.radius_scale)
    x_prev, used, poses, ests = x0, [], [], []
    for k in frames:
        masks = seq.silhouettes[k]
        q = seq.observation(k).imu_quats
        if q is None or int(torch.as_tensor(masks).flatten(1).any(-1).sum()) < 2:
            continue  # no sample or fewer than two views: no estimate from this frame
        if k == 0:
            x = x0
        else:
            approx = upright_pose(seq.skeleton, locate_person(seq.cameras, masks), float(heading(x_prev)))
            x, _ = search_start_pose(body, seq.cameras, masks, approx, cfg)
            x = fit_body(seq.cameras, masks[None], x, fit, fit_shape=False, shape=shape,
                         skeleton=seq.skeleton).poses[0]
        ok = torch.isfinite(q).all(-1)
        est = torch.full((S, 3, 3), float("nan"), dtype=torch.float64)
        if bool(ok.any()):
            est[ok] = estimate_offsets(q[ok].double(), chain.bone_rotations(x[None])[0, bones][ok])
        ests.append(est)
        poses.append(x)
        used.append(k)
        x_prev = x
    R_BS = torch.full((S, 3, 3), float("nan"), dtype=torch.float64)
    info = {"frames": used, "candidates": {}, "chosen": {}}
    if not ests:
        return R_BS, x0, {**info, "seconds": time.perf_counter() - t0}
    cands = offset_candidates(torch.stack(ests), cfg.offset_inlier_deg)
    lht = LocalHybridTracker(body, seq.cameras, seq.rig, LHTConfig())
    names = seq.rig.names("tracking")
    for s, found in enumerate(cands):
        if not found:
            continue
        energies = [_video_check(lht, seq, s, R, poses, used) if len(found) > 1 else float("nan")
                    for R, _ in found]
        best = _choose(energies, cfg.offset_check_margin)
        R_BS[s] = found[best][0]
        info["candidates"][names[s]] = [{"frames": [used[i] for i in m], "energy": e}
                                       for (_, m), e in zip(found, energies, strict=True)]
        info["chosen"][names[s]] = best
    if cfg.start_refinement and bool(torch.isfinite(R_BS).all()):
        with_offsets = dataclasses.replace(seq, sensor_offsets=R_BS, start_pose=x0)
        lht.reset(with_offsets, x0[None])
        obs = with_offsets.observation(0)
        x = x0[None]
        for _ in range(cfg.start_refinement):
            x, *_ = lht.track_frame(x, obs.masks, lht.usable_quats(obs))
        x0 = x[0].clone()
    info["seconds"] = time.perf_counter() - t0
    return R_BS, x0, info


def _choose(energies: list[float], margin: float) -> int:
    """The candidate to keep: the largest cluster (index 0), unless another one's checked energy is
    lower by more than the relative ``margin`` (differences of a few percent are the noise of a
    one-frame candidate on a small part such as a hand; a wrong offset costs far more)."""
    if len(energies) == 1:
        return 0
    best = min(range(len(energies)), key=lambda i: energies[i])
    return best if energies[best] < (1.0 - margin) * energies[0] else 0


def _video_check(lht: LocalHybridTracker, seq, s: int, R: torch.Tensor, poses, frames) -> float:
    """Sum over the fitted ``frames`` of the hybrid energy (Eq. 4.11) after refining each frame's
    fit with sensor ``s`` alone at offset ``R`` (step 3 of the module docstring)."""
    S = len(lht.sensor_bones)
    R_BS = torch.eye(3, dtype=torch.float64).expand(S, 3, 3).clone()
    R_BS[s] = R
    only = torch.zeros(S, dtype=torch.bool)
    only[s] = True
    lht.reset(dataclasses.replace(seq, sensor_offsets=R_BS), poses[0][None])
    total = 0.0
    for x, k in zip(poses, frames, strict=True):
        obs = seq.observation(k)
        q = obs.imu_quats.masked_fill(~only[:, None], float("nan"))
        if not bool(torch.isfinite(q[s]).all()):
            continue
        _, E, *_ = lht.track_frame(x[None], obs.masks, q)
        total += float(E[0])
    return total
