"""Sensor-to-bone offsets (Eq. 4.9) from an approximate start: several fitted frames, checked by video.

Eq. (4.9) estimates a sensor's offset ``R_BS = R_TB(x)ᵀ R_TS`` from one frame whose pose
``x`` is known. From an approximate start the pose of frame 0 is a fit, and one limb found
the wrong way round gives an offset that the trackers then trust for the whole sequence:
the IMU holds the limb where the fit put it. The offset is constant (§4.4.2), so

1. the pose of several frames spread over the first second is searched
   (:func:`~.search.search_start_pose`, around the heading of the previous such frame) and
   fitted independently (:func:`~.bodyfit.fit_body`, all frames in one batch), each giving
   one estimate per sensor;
2. per sensor, the estimates are grouped into clusters of agreeing ones
   (:func:`~posenet_hybrid.sensors.imu.consensus_offsets`, repeatedly);
3. each cluster's mean is checked against the video of every fitted frame: the hybrid local
   tracker (Eq. 4.11) refines that frame's fit with this one sensor at the candidate offset,
   and the hybrid energies (video + λ sensor) of the refined poses are summed over the frames.
   The largest cluster is kept unless another candidate's energy is lower by more than
   ``offset_check_margin`` (relative). A wrong offset either leaves the sensor term unmet or
   pulls the limb out of the silhouettes; a cluster of frames that agree on a wrong fit (the
   same limb twisted the same way) is caught here, where a vote would keep it;
4. a **limb sensor** (hands, shins: the nearest ball joint above its bone, shoulder or hip,
   carries no other sensor; :func:`limb_branch`) has its clusters scored instead by
   :class:`LimbOffsetScore`, with the same rule: given an offset, the sensor fixes its bone in
   every fitted frame, the limb is free only in the joints between the ball joint and the
   bone (elbow and wrist; knee), few enough to sweep, and the best silhouette cost over them is
   summed over the frames. The check of step 3 starts from each frame's fitted limb and stays
   near it; this one places the limb anew in every frame. On the five indoor v2 sequences it
   keeps every choice of step 3 that was right and turns basketball_1's right hand from 102°
   to 23° off (the one frame that had it right among four that agreed on wrong ones);
5. optionally (``offset_limb_candidates`` > 0), where a limb sensor's fitted frames disagree
   (more than one cluster), offsets drawn uniformly on SO(3) are scored too
   (:func:`search_limb_offset`) and replace the clusters' choice when they score lower by more
   than ``offset_check_margin``: all the clusters can be wrong (directing_traffic_1's left hand:
   six fitted frames, four clusters, each 73–175° off, the chosen one 169°). Off by default:
   on 10 indoor and 8 outdoor v2 starts it changed only that hand, and whether for the better
   depended on the random candidates (lht 26.3° with one draw, 47.1° with another, 39.5° without;
   RESULTS.md, session 14). In session 8, scored for every limb sensor, it took a wrong hand on
   walking_1, where the arms stay close to the body and all frames agreed;
6. where the masks hold clutter (``offset_refinement="auto"``; :func:`~.bodyfit.masks_have_clutter`),
   the chosen offsets are fitted together with the poses of the fitted frames
   (:func:`~.bodyfit.fit_body` with its sensor term): one offset per sensor shared by all
   frames, so the IMUs' measured rotations between the frames, which do not depend on the
   offset, tie the frames' silhouettes together (``offset_refinement_iterations`` Adam
   steps). Measured on the outdoor v2 starts (8, the true mountings as the reference): the
   mean offset error 31.5° → 24.5°; on the exact indoor masks, whose frames agree already,
   16.5° → 21.1° (10 starts), so "auto" leaves them alone.

Frame 0 is then refined by the hybrid tracker with the chosen offsets.

How well the fitted frames support each kept offset is reported (:func:`offset_agreement`): the
share of the frames with a sample whose own estimate lies within ``offset_inlier_deg`` of it.
Below one half the sensor is listed as ``uncertain`` (a warning, and ``posenet-hybrid track``
prints it). On the indoor v2 starts the gross errors are among them (directing_traffic_1's hands,
104° and 169° off, are held by 1 and 2 of 6 frames; with the true offsets lht's mean error there
falls from 39.5° to 5.3°, RESULTS.md, session 15). With noisy masks the frames' own estimates
scatter and every limb sensor may be listed, right or wrong (outdoor v2 walking_1 and soccer_1:
all eight limb sensors held by 0–2 of 6 frames, 2–36° off). An exact start pose (a calibration
pose, ``"exact": true``) fixes the offsets from frame 0 instead. Then

7. where the masks hold no clutter (``offset_tracking="auto"``), the uncertain offsets are
   re-estimated by tracking (:func:`offsets_by_tracking`): the first ``offset_tracking_frames``
   frames are tracked by the hybrid local tracker with a small λ (the video decides, the IMU
   anchors), each uncertain offset becomes the chordal mean of ``R_TB(x_t)ᵀ R_TS(t)`` (Eq. 4.9)
   over the tracked frames, and the two alternate ``offset_tracking_iterations`` times: a
   coordinate descent of the energy of Eq. 4.6 summed over the window, in the poses and the
   offsets. Only the uncertain ones, because the alternation drifts: started at the true
   offsets on exact masks and the exact body, a hand moves ~2° per alternation (the tracked
   hand is biased); started 169° off it comes to 25°. On the noisy outdoor masks it tipped
   either way (RESULTS.md, session 15), so "auto" leaves them alone.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import time
import warnings
from dataclasses import dataclass

import torch

from ..body.kinematics import KinematicChain
from ..body.pose import heading, upright_pose
from ..body.shape import BodyShape
from ..errors import ConfigError, PosenetWarning
from ..geometry import quaternion, so3
from ..geometry.distances import geodesic
from ..observations.likelihoods import SilhouetteCost
from ..sensors.imu import consensus_offsets, estimate_offsets
from . import ik
from .bodyfit import FitSettings, fit_body, masks_have_clutter
from .local import LHTConfig, LocalHybridTracker
from .manifold import _is_ball_joint
from .search import SearchSettings, limits_grid, locate_person, search_start_pose

#: The local tracker's settings inside these steps: the tracker they were measured with (session
#: 15), each frame started from the last estimate, no fit to the sensors (in step 7 it would pull
#: the tracked poses to the offsets being re-estimated: directing_traffic_1 23.0 → 44.9°), one
#: kernel scale, 4 rounds. The tracker's own defaults start a frame otherwise (:mod:`.local`).
OFFSETS_LHT = dict(icp_rounds=4, motion_prediction=False, sensor_prior=0.0, kernel_scale_start_m=0.0)

__all__ = ["LimbBranch", "LimbOffsetScore", "limb_branch", "limb_poses", "offset_agreement",
           "offset_candidates", "offsets_by_tracking", "offsets_over_frames", "search_limb_offset",
           "uncertain_message"]

UNCERTAIN_BELOW = 0.5
"""A kept offset held by fewer than this share of the fitted frames is reported as uncertain."""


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


def offset_agreement(estimates: torch.Tensor, R_BS: torch.Tensor, inlier_deg: float
                     ) -> tuple[torch.Tensor, torch.Tensor]:
    """Per sensor, how many fitted frames support its kept offset.

    Args:
        estimates: ``(K, S, 3, 3)`` the frames' own estimates (Eq. 4.9; NaN blocks: no sample).
        R_BS: ``(S, 3, 3)`` the kept offsets (NaN block: none).
        inlier_deg: the largest angle between an estimate and the offset it supports.

    Returns:
        ``(agree (S,) long, have (S,) long)``: the frames whose estimate lies within
        ``inlier_deg`` of ``R_BS`` and the frames with an estimate.
    """
    E = torch.as_tensor(estimates)
    R = torch.as_tensor(R_BS).to(E.dtype)
    have = torch.isfinite(E.flatten(2)).all(-1)                                   # (K, S)
    within = have & (geodesic(E, R[None]) <= math.radians(inlier_deg))            # NaN: False
    return within.sum(0), have.sum(0)


def offsets_over_frames(seq, x0: torch.Tensor, settings: SearchSettings | None = None,
                        fit: FitSettings | None = None) -> tuple[torch.Tensor, torch.Tensor, dict]:
    """Sensor-to-bone offsets of ``seq``'s tracking sensors from an approximate start (module docstring).

    Frames ``0 … offset_window − 1`` are sampled evenly (``offset_frames`` of them). Frame 0
    keeps ``x0``; every other frame is located (:func:`~.search.locate_person`) and searched
    around the heading of the previous sampled frame's search; these frames are then fitted
    (pose only, each on its own, in one batch) on the sequence's body. Where the masks hold
    clutter (``offset_refinement``), the chosen offsets are then fitted with those frames'
    poses (step 6).

    Args:
        seq: a :class:`~posenet_hybrid.data.types.Sequence` with its (fitted) body, IMUs and rig.
        x0: ``(D,)`` float64 fitted pose of frame 0.
        settings: ``offset_frames``, ``offset_window``, ``offset_inlier_deg``,
            ``offset_limb_candidates``, ``start_refinement`` and the search settings
            (:class:`~.search.SearchSettings`).
        fit: the pose fit's settings.

    Returns:
        ``(R_BS (S, 3, 3) float64, x0 (D,), info)``: the offsets (a NaN block for a sensor
        without any sample in those frames), the refined frame-0 pose, and ``{"frames",
        "candidates" (per sensor: the member frames and the energy of each cluster),
        "chosen" (per sensor: the index of the winning cluster, or ``"limb_search"``),
        "agreement" (per sensor: ``[frames that support the kept offset, frames with a sample]``,
        :func:`offset_agreement`), "uncertain" (the sensors supported by fewer than half; a
        :class:`~posenet_hybrid.errors.PosenetWarning` names them), "tracking_moved_deg" (with
        step 7: per re-estimated sensor how far its offset moved, degrees),
        "limb_search" (per limb sensor, with ``offset_limb_candidates``: the score of step 5's
        offset), "refined_deg" (with step 6: per sensor how far its offset moved, degrees),
        "seconds"}``.
    """
    cfg = settings or SearchSettings()
    t0 = time.perf_counter()
    # float64 cameras for every cost of this stage: the candidates' scores differ by a few percent,
    # and the float32 silhouette cost's rounding moved the choices (indoor v2 lht 16.9 → 19.0°
    # mean, RESULTS.md session 14). A copy: the caller's rig keeps its dtype.
    seq = dataclasses.replace(seq, cameras=copy.deepcopy(seq.cameras).double())
    W = min(cfg.offset_window, seq.n_frames)
    K = max(1, min(cfg.offset_frames, W))
    frames = sorted({round(i * (W - 1) / max(K - 1, 1)) for i in range(K)})
    body = seq.body()
    chain = KinematicChain(seq.skeleton, torch.float64)
    bones = seq.rig.bone_index(seq.skeleton, "tracking")
    S = len(bones)
    shape = BodyShape.from_skeleton(seq.skeleton, seq.radius_scale)
    x_prev, used, poses, quats = x0, [], [], []
    frame_costs: dict[int, SilhouetteCost] = {}   # per frame its silhouette cost (search, limb scores)

    def frame_cost(k):
        if k not in frame_costs:
            frame_costs[k] = SilhouetteCost(body, seq.cameras, seq.silhouettes[k], n_samples=cfg.samples,
                                            seed=cfg.seed)
        return frame_costs[k]

    for k in frames:
        masks = seq.silhouettes[k]
        q = seq.observation(k).imu_quats
        if q is None or int(torch.as_tensor(masks).flatten(1).any(-1).sum()) < 2:
            continue  # no sample or fewer than two views: no estimate from this frame
        if k == 0:
            x = x0
        else:
            approx = upright_pose(seq.skeleton, locate_person(seq.cameras, masks), float(heading(x_prev)))
            x, _ = search_start_pose(body, seq.cameras, masks, approx, cfg, cost=frame_cost(k))
        quats.append(q)
        poses.append(x)
        used.append(k)
        x_prev = x
    searched = [i for i, k in enumerate(used) if k != 0]
    if searched:  # the searched frames' poses fitted (pose only) in one batch, each on its own
        masks = torch.stack([torch.as_tensor(seq.silhouettes[used[i]]) for i in searched])
        fitted = fit_body(seq.cameras, masks, torch.stack([poses[i] for i in searched]), fit,
                          fit_shape=False, shape=shape, skeleton=seq.skeleton).poses
        for i, x in zip(searched, fitted, strict=True):
            poses[i] = x
    ests = []
    for q, x in zip(quats, poses, strict=True):
        ok = torch.isfinite(q).all(-1)
        est = torch.full((S, 3, 3), float("nan"), dtype=torch.float64)
        if bool(ok.any()):
            est[ok] = estimate_offsets(q[ok].double(), chain.bone_rotations(x[None])[0, bones][ok])
        ests.append(est)
    R_BS = torch.full((S, 3, 3), float("nan"), dtype=torch.float64)
    info = {"frames": used, "candidates": {}, "chosen": {}, "limb_search": {}}
    if not ests:
        return R_BS, x0, {**info, "seconds": time.perf_counter() - t0}
    cands = offset_candidates(torch.stack(ests), cfg.offset_inlier_deg)
    lht = LocalHybridTracker(body, seq.cameras, seq.rig, LHTConfig(**OFFSETS_LHT))
    names = seq.rig.names("tracking")
    bone_list = bones.tolist()
    gen = torch.Generator().manual_seed(cfg.seed)
    for s, found in enumerate(cands):
        if not found:
            continue
        branch = limb_branch(seq.skeleton, bone_list[s], bone_list)
        q = torch.stack([qk[s] for qk in quats])                             # (K, 4), NaN: no sample
        have = torch.isfinite(q).all(-1).nonzero().flatten().tolist()
        score = None
        if branch is not None and have and len(found) > 1:   # the fitted frames disagree
            score = LimbOffsetScore(body, seq.cameras, [seq.silhouettes[used[i]] for i in have],
                                    [poses[i] for i in have], quaternion.to_matrix(q[have].double()), branch,
                                    samples=cfg.samples, seed=cfg.seed,
                                    costs=[frame_cost(used[i]) for i in have])
        if len(found) == 1:
            energies = [float("nan")]
        elif score is not None:   # a limb sensor: step 4 of the module docstring
            energies = [score.fine(R) for R, _ in found]
        else:
            energies = [_video_check(lht, seq, s, R, poses, used) for R, _ in found]
        best = _choose(energies, cfg.offset_check_margin)
        R_BS[s] = found[best][0]
        info["candidates"][names[s]] = [{"frames": [used[i] for i in m], "energy": e}
                                       for (_, m), e in zip(found, energies, strict=True)]
        info["chosen"][names[s]] = best
        if score is not None and cfg.offset_limb_candidates:   # offsets on SO(3) too (step 5)
            R, e = search_limb_offset(score, _rotation_grid(cfg.offset_limb_candidates, gen), seed=cfg.seed,
                                      prefer=R_BS[s], margin=cfg.offset_check_margin)
            info["limb_search"][names[s]] = e
            if not torch.equal(R, R_BS[s]):
                R_BS[s] = R
                info["chosen"][names[s]] = "limb_search"
    masks = torch.stack([torch.as_tensor(seq.silhouettes[k]) for k in used])   # (K, C, H, W), K ≥ 1
    clutter = masks_have_clutter(masks)
    refine = cfg.offset_refinement == "on" or (cfg.offset_refinement == "auto" and clutter)
    if refine and len(used) > 1 and bool(torch.isfinite(R_BS).all()):   # step 6
        R_TS = torch.stack([quaternion.to_matrix(q.double()) for q in quats])      # (K, S, 3, 3)
        steps = dataclasses.replace(fit or FitSettings(), iterations=cfg.offset_refinement_iterations)
        res = fit_body(seq.cameras, masks, torch.stack(poses), steps, fit_shape=False, shape=shape,
                       skeleton=seq.skeleton, imu=(bones, R_TS, R_BS))
        info["refined_deg"] = torch.rad2deg(so3.log(R_BS.mT @ res.sensor_offsets).norm(dim=-1)).tolist()
        R_BS = res.sensor_offsets
    agree, have_n = offset_agreement(torch.stack(ests), R_BS, cfg.offset_inlier_deg)
    info["agreement"] = {names[s]: [int(agree[s]), int(have_n[s])] for s in range(S) if int(have_n[s])}
    info["uncertain"] = [n for n, (a, h) in info["agreement"].items() if a < UNCERTAIN_BELOW * h]
    track = cfg.offset_tracking == "on" or (cfg.offset_tracking == "auto" and not clutter)
    if track and info["uncertain"] and seq.n_frames > 1 and bool(torch.isfinite(R_BS).all()):   # step 7
        which = [names.index(n) for n in info["uncertain"]]
        R_new = offsets_by_tracking(seq, x0, R_BS, which, cfg.offset_tracking_frames,
                                    cfg.offset_tracking_iterations, cfg.offset_tracking_lambda)
        info["tracking_moved_deg"] = {names[s]: math.degrees(float(geodesic(R_BS[s], R_new[s])))
                                      for s in which}
        R_BS = R_new
    if info["uncertain"]:
        warnings.warn(uncertain_message(info), PosenetWarning, stacklevel=3)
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


def offsets_by_tracking(seq, x0: torch.Tensor, R_BS: torch.Tensor, sensors: list[int], frames: int,
                        iterations: int, lambda_sensor: float) -> torch.Tensor:
    """Offsets of ``sensors`` re-estimated by tracking (step 7 of the module docstring).

    Each alternation tracks frames ``0 … frames − 1`` of ``seq`` from ``x0`` with the hybrid
    local tracker (λ = ``lambda_sensor``, the other settings its defaults) at the current
    offsets, then sets each of ``sensors`` to the chordal L2 mean (the SVD projection of the sum
    onto SO(3)) of ``R_TB(x_t)ᵀ R_TS(t)`` over the tracked frames 1 … with a sample: the offset
    that minimises the sensor term of Eq. 4.6 summed over the window at those poses.

    Args:
        seq: the sequence (its fitted body, rig and IMUs).
        x0: ``(D,)`` float64 the pose of frame 0.
        R_BS: ``(S, 3, 3)`` float64 the offsets to start from (all finite).
        sensors: indices of the tracking sensors to re-estimate; the others stay.
        frames, iterations, lambda_sensor: the window, the alternations and the tracks' λ.

    Returns:
        ``(S, 3, 3)`` float64 offsets.
    """
    W = min(int(frames), seq.n_frames)
    lht = LocalHybridTracker(seq.body(), seq.cameras, seq.rig,
                             LHTConfig(lambda_sensor=lambda_sensor, **OFFSETS_LHT))
    chain = KinematicChain(seq.skeleton, torch.float64)
    bones = seq.rig.bone_index(seq.skeleton, "tracking")[sensors]
    lost = torch.full((len(sensors), 4), float("nan"), dtype=torch.float64)
    q = torch.stack([lost if (qk := seq.observation(k).imu_quats) is None else qk[sensors].double()
                     for k in range(1, W)])                                              # (W−1, s, 4)
    ok = torch.isfinite(q).all(-1)
    has = ok.any(0)                                                                   # (s,)
    R_TS = quaternion.to_matrix(torch.where(ok[..., None], q, torch.tensor([1.0, 0.0, 0.0, 0.0]).to(q)))
    R = R_BS.clone()
    for _ in range(iterations):
        res = lht.track(dataclasses.replace(seq, sensor_offsets=R), x0, frames=W, progress=False)
        R_TB = chain.bone_rotations(res.poses[1:W])[:, bones]                         # (W−1, s, 3, 3)
        est = torch.where(ok[..., None, None], R_TB.transpose(-1, -2) @ R_TS, torch.zeros_like(R_TS))
        mean = so3.project_to_so3(est.sum(0))
        R[sensors] = torch.where(has[:, None, None], mean, R[sensors])
    return R


def uncertain_message(info: dict) -> str:
    """One line naming the sensors of ``info["uncertain"]`` (:func:`offsets_over_frames`) with
    how many fitted frames support each kept offset, how far step 7 moved them (where it ran),
    and what fixes them."""
    agree = info["agreement"]
    parts = ", ".join(f"{n} ({agree[n][0]}/{agree[n][1]})" for n in info["uncertain"])
    moved = info.get("tracking_moved_deg", {})
    again = ("; re-estimated by tracking the first frames (moved "
             + ", ".join(f"{n} {v:.0f}°" for n, v in moved.items()) + ")") if moved else ""
    return (f"sensor offsets uncertain: fewer than half of the fitted frames agree with the kept offset of "
            f"{parts}{again}; the IMU holds that bone where this offset puts it for the whole sequence. "
            f"A start pose marked \"exact\" (a calibration pose) fixes the offsets from frame 0")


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


@dataclass(frozen=True)
class LimbBranch:
    """The limb that one sensor's bone closes (step 4 of the module docstring).

    Attributes:
        bone: the sensor's bone.
        ball_dofs: pose-vector indices of the nearest ball joint above the bone (the shoulder
            of a hand sensor, the hip of a shin sensor).
        below: pose-vector indices of the DoFs between that joint and the bone (elbow and
            wrist; knee), which the sensor's orientation leaves free.
        ball_bone: the bone that starts at the ball joint (upper arm; thigh).
    """

    bone: int
    ball_dofs: tuple[int, ...]
    below: tuple[int, ...]
    ball_bone: int


def limb_branch(skeleton, bone: int, other_bones=()) -> LimbBranch | None:
    """The :class:`LimbBranch` of a sensor on ``bone``, or None when the nearest ball joint above it
    is the root's, or also moves the bone of another sensor (``other_bones``: e.g. the spine below a
    neck sensor carries the hands)."""
    path = skeleton.ancestors(skeleton.bone_joints[bone])
    dofs_of: list[list[int]] = [[] for _ in range(skeleton.n_joints)]
    for i, d in enumerate(skeleton.dofs):
        dofs_of[d.joint].append(i)
    ball = next((j for j in reversed(path) if j != 0 and _is_ball_joint(skeleton, dofs_of[j])), None)
    if ball is None:
        return None
    if any(ball in skeleton.ancestors(skeleton.bone_joints[b]) for b in other_bones if b != bone):
        return None
    below = tuple(6 + i for j in path[path.index(ball) + 1:] for i in dofs_of[j])
    ball_bone = next(b for b in range(skeleton.n_bones) if skeleton.bone_joints[b] == ball)
    return LimbBranch(bone, tuple(6 + i for i in dofs_of[ball]), below, ball_bone)


def limb_poses(chain, branch: LimbBranch, x: torch.Tensor, R_TB: torch.Tensor,
               below: torch.Tensor) -> torch.Tensor:
    """Poses whose sensor bone has the orientation ``R_TB``: the limb's ball joint solved (Eq. 5.13–5.14).

    The bone's rotation is ``R_ball_parent · R_ball(θ) · Π_below``; with ``θ = 0`` the posed chain
    gives ``R_ball_parent`` (the ball bone's rotation) and ``R_ball_parent Π_below`` (the sensor
    bone's), so ``R_ball = R_parᵀ R_TB (R_par Π_below)ᵀ R_par``, split into the joint's three angles
    by :func:`~posenet_hybrid.tracking.ik.solve_ball_joint` (the solution inside the joint limits).

    Args:
        chain: the body's :class:`~posenet_hybrid.body.kinematics.KinematicChain` (float64).
        branch: :func:`limb_branch` of the sensor.
        x: ``(D,)`` the pose of the rest of the body.
        R_TB: ``(N, 3, 3)`` target world rotations of the sensor's bone.
        below: ``(G, len(branch.below))`` values (radians) of the DoFs between the joint and the bone.

    Returns:
        ``(N, G, D)`` float64 poses.
    """
    skel = chain.skeleton
    G = below.shape[0]
    xp = x.to(torch.float64).expand(G, -1).clone()
    xp[:, list(branch.below)] = below.to(xp)
    xp[:, list(branch.ball_dofs)] = 0.0
    R = chain.bone_rotations(xp)                                             # (G, n_bones, 3, 3)
    Rpar, Rb = R[:, branch.ball_bone], R[:, branch.bone]
    R_ball = (Rpar.transpose(-1, -2)[None] @ R_TB.to(xp)[:, None] @ Rb.transpose(-1, -2)[None]
              @ Rpar[None])                                                  # (N, G, 3, 3)
    d = [i - 6 for i in branch.ball_dofs]
    lo, hi = skel.limits(torch.float64)
    sols, _ = ik.solve_ball_joint(R_ball, skel.axes(torch.float64)[d])
    theta = ik.select(sols, None, lo[list(branch.ball_dofs)], hi[list(branch.ball_dofs)])
    out = xp.expand(R_TB.shape[0], G, -1).clone()
    out[..., list(branch.ball_dofs)] = theta
    return out


def _rotation_grid(n: int, generator: torch.Generator) -> torch.Tensor:
    """``(n, 3, 3)`` rotations drawn uniformly on SO(3) (normalised Gaussian quaternions)."""
    q = torch.randn(n, 4, generator=generator, dtype=torch.float64)
    return quaternion.to_matrix(q / q.norm(dim=-1, keepdim=True))


class LimbOffsetScore:
    """How well one limb sensor's candidate offsets explain the silhouettes of the fitted frames.

    For an offset ``R_BS`` the sensor fixes its bone at ``R_TB = R_TS R_BSᵀ`` (Eq. 5.11) in every
    frame; the limb is then free only in the DoFs between its ball joint and the bone (elbow and
    wrist; knee), swept on a grid of ``levels`` values per DoF over their limits
    (:func:`limb_poses`). The score is the sum over the frames of the lowest silhouette cost
    (:class:`~posenet_hybrid.observations.likelihoods.SilhouetteCost`) over that grid, the rest of
    each frame's fitted pose kept: a wrong offset puts the limb where some frame's silhouettes
    contradict it, whichever way the elbow bends.

    Args:
        body, cameras: the body and calibration.
        masks: per frame ``(C, H, W)`` silhouettes.
        poses: per frame ``(D,)`` fitted poses.
        R_TS: ``(K, 3, 3)`` the sensor's measured orientations in those frames.
        branch: :func:`limb_branch` of the sensor.
        samples: surface samples per camera of the cost.
        levels: grid values per free DoF.
        chunk: poses per cost call.
        costs: per frame the :class:`~posenet_hybrid.observations.likelihoods.SilhouetteCost` of
            ``masks`` with ``samples`` and ``seed``, when the caller has them already (they depend
            on the frame only, so the limb sensors share them); None: made here.
    """

    def __init__(self, body, cameras, masks: list, poses: list, R_TS: torch.Tensor, branch: LimbBranch,
                 samples: int = 500, levels: int = 5, seed: int = 0, chunk: int = 8192,
                 costs: list | None = None):
        self.skel, self.branch, self.chunk = body.skeleton, branch, chunk
        self.chain = KinematicChain(body.skeleton, torch.float64)
        self.poses, self.R_TS = poses, torch.as_tensor(R_TS, dtype=torch.float64)
        lo, hi = self.skel.limits(torch.float64)
        b = list(branch.below)
        self.lo, self.hi = lo[b], hi[b]
        self.step = (self.hi - self.lo) / (levels - 1)
        self.grid = limits_grid(lo, hi, b, levels)
        self.stencil = torch.cartesian_prod(*[torch.tensor([-1.0, 0.0, 1.0], dtype=torch.float64)] * len(b)
                                            ).reshape(-1, len(b))
        if costs is not None and len(costs) != len(masks):
            raise ConfigError(f"costs must be one per frame ({len(masks)}), got {len(costs)}")
        self.costs = costs or [SilhouetteCost(body, cameras, m, n_samples=samples, seed=seed) for m in masks]

    def _energies(self, cost, P: torch.Tensor) -> torch.Tensor:
        flat = self.skel.clamp_to_limits(P.reshape(-1, P.shape[-1])).float()
        e = torch.cat([cost(flat[i:i + self.chunk]) for i in range(0, len(flat), self.chunk)]).double()
        return torch.where(torch.isfinite(e), e, torch.ones_like(e)).reshape(P.shape[:-1])

    def coarse(self, R_BS: torch.Tensor) -> torch.Tensor:
        """``(M,)`` scores of ``R_BS (M, 3, 3)`` on the grid."""
        total = torch.zeros(len(R_BS), dtype=torch.float64)
        for cost, x, Rts in zip(self.costs, self.poses, self.R_TS, strict=True):
            P = limb_poses(self.chain, self.branch, x, Rts[None] @ R_BS.transpose(-1, -2), self.grid)
            total += self._energies(cost, P).amin(-1)
        return total

    def fine(self, R_BS: torch.Tensor) -> float:
        """The score of one offset ``(3, 3)`` with the free DoFs refined off the grid: per frame the
        grid's best, then two rounds of a 3ⁿ stencil of half and a quarter grid step (so that an
        offset is not judged by how near its limb's angles happen to lie to the grid)."""
        total = 0.0
        for cost, x, Rts in zip(self.costs, self.poses, self.R_TS, strict=True):
            R_TB = (Rts @ R_BS.to(torch.float64).T)[None]
            vals, best_e, best = self.grid, float("inf"), None
            for r in range(3):
                if r:
                    vals = best + self.stencil * self.step / 2 ** r
                    vals = torch.maximum(torch.minimum(vals, self.hi), self.lo)
                e = self._energies(cost, limb_poses(self.chain, self.branch, x, R_TB, vals))[0]
                i = int(e.argmin())
                if float(e[i]) < best_e:
                    best_e, best = float(e[i]), vals[i]
            total += best_e
        return total


def search_limb_offset(score: LimbOffsetScore, candidates: torch.Tensor, refine: int = 2, per_round: int = 16,
                       spread_deg: float = 12.0, finalists: int = 8, seed: int = 0,
                       prefer: torch.Tensor | None = None, margin: float = 0.1
                       ) -> tuple[torch.Tensor, float]:
    """The offset of one limb sensor that best explains the silhouettes of all fitted frames.

    Args:
        score: the sensor's :class:`LimbOffsetScore`.
        candidates: ``(M, 3, 3)`` offsets scored first (e.g. uniform on SO(3)).
        refine: rounds of local refinement: around the best 4 candidates, ``per_round``
            rotations each, drawn with ``spread_deg`` (halved each round).
        finalists: the best this many are scored again by :meth:`LimbOffsetScore.fine`.
        prefer: an offset to keep unless the best finalist's refined score is lower than its own
            by more than the relative ``margin``.

    Returns:
        ``(R_BS (3, 3), score)``: the chosen offset and its refined score.
    """
    gen = torch.Generator().manual_seed(int(seed))
    R_all = candidates.to(torch.float64)
    s_all = score.coarse(R_all)
    spread = math.radians(spread_deg)
    for _ in range(refine):
        top = R_all[torch.argsort(s_all)[:4]]
        w = torch.randn(len(top), per_round, 3, generator=gen, dtype=torch.float64) * spread
        R_new = (top[:, None] @ so3.exp(w)).reshape(-1, 3, 3)
        R_all, s_all = torch.cat([R_all, R_new]), torch.cat([s_all, score.coarse(R_new)])
        spread /= 2
    best = R_all[torch.argsort(s_all)[:finalists]]
    fine = [score.fine(R) for R in best]
    k = min(range(len(fine)), key=fine.__getitem__)
    if prefer is not None:
        f_pref = score.fine(prefer)
        if f_pref <= (1.0 + margin) * fine[k]:
            return prefer.to(torch.float64), f_pref
    return best[k], fine[k]
