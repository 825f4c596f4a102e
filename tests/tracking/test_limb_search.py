"""Limbs searched over their whole range: the start-pose sweep and the limb sensors' offsets.

References: forward kinematics (the chain of ``KinematicChain``, itself tested against
pytorch_kinematics) for the ball joint solved from a sensor bone's orientation; the true poses
and true mounting of the synthetic sequence; silhouettes rendered from a known pose.
"""

import math

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from posenet_hybrid.data.procedural import procedural_motion
from posenet_hybrid.data.synth import make_sequence
from posenet_hybrid.errors import ConfigError
from posenet_hybrid.evaluation.media import render_tracked
from posenet_hybrid.observations.likelihoods import SilhouetteCost
from posenet_hybrid.tracking.offsets import (
    LimbOffsetScore,
    _rotation_grid,
    limb_branch,
    limb_poses,
    search_limb_offset,
)
from posenet_hybrid.tracking.search import sweep_limb


@pytest.fixture(scope="module")
def indoor():
    return make_sequence(procedural_motion("walking", 8 / 40, 40), "indoor", seed=2, frames=6)


def _angle_deg(A, B) -> float:
    return float(np.degrees((Rotation.from_matrix(np.asarray(A)).inv()
                             * Rotation.from_matrix(np.asarray(B))).magnitude()))


def test_limb_branches_of_the_indoor_rig(indoor):
    sk = indoor.skeleton
    bones = indoor.rig.bone_index(sk, "tracking").tolist()
    names = indoor.rig.names("tracking")
    dof = {n: 6 + i for i, n in enumerate(sk.dof_names)}
    got = {n: limb_branch(sk, b, bones) for n, b in zip(names, bones, strict=True)}
    for side in ("left", "right"):
        hand, shin = got[f"{side}_hand"], got[f"{side}_shin"]
        assert hand.ball_dofs == tuple(dof[f"{side}_shoulder_{a}"] for a in ("flexion", "abduction", "twist"))
        assert hand.below == (dof[f"{side}_elbow_flexion"], dof[f"{side}_wrist_flexion"])
        assert sk.bone_names[hand.ball_bone] == f"{side}_upper_arm"
        assert shin.ball_dofs == tuple(dof[f"{side}_hip_{a}"] for a in ("flexion", "abduction", "twist"))
        assert shin.below == (dof[f"{side}_knee_flexion"],)
        assert sk.bone_names[shin.ball_bone] == f"{side}_thigh"
    assert got["neck"] is None            # the spine's ball joint also carries both hands
    assert limb_branch(sk, bones[names.index("neck")]) is not None   # ... unless no hand sensor


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_limb_poses_put_the_sensor_bone_where_asked(indoor, seed):
    # Targets: the bone rotations of other random poses; below-values: random. The returned poses'
    # sensor bones (forward kinematics) have exactly the target rotation, the rest is unchanged.
    sk = indoor.skeleton
    chain = indoor.body().chain.double()
    g = torch.Generator().manual_seed(seed)
    lo, hi = sk.limits(torch.float64)

    def rand(n):  # inside the joint limits; the root (no limits) a small twist
        x = lo + (hi - lo) * torch.rand(n, sk.pose_dim, generator=g, dtype=torch.float64)
        x[:, :6] = 0.3 * torch.randn(n, 6, generator=g, dtype=torch.float64)
        return x

    bones = indoor.rig.bone_index(sk, "tracking").tolist()
    x = rand(1)[0]
    for b in bones:
        br = limb_branch(sk, b, bones)
        if br is None:
            continue
        T = chain.bone_rotations(rand(7))[:, b]                                  # (7, 3, 3)
        below = rand(5)[:, list(br.below)]                                       # (5, nb)
        P = limb_poses(chain, br, x, T, below)
        assert P.shape == (7, 5, sk.pose_dim)
        R = chain.bone_rotations(P.reshape(-1, sk.pose_dim))[:, b].reshape(7, 5, 3, 3)
        assert torch.allclose(R, T[:, None].expand_as(R), atol=1e-12)
        assert torch.equal(P[..., list(br.below)], below[None].expand(7, -1, -1))
        rest = [i for i in range(sk.pose_dim) if i not in br.below + br.ball_dofs]
        assert torch.equal(P[..., rest], x[rest].expand(7, 5, -1))
    # the pose's own bone rotation gives back its own ball-joint angles (inside the limits)
    xt = indoor.ground_truth.poses[0].double()
    for b in bones:
        br = limb_branch(sk, b, bones)
        if br is not None:
            P = limb_poses(chain, br, xt, chain.bone_rotations(xt[None])[:, b], xt[list(br.below)][None])
            assert torch.allclose(P[0, 0], xt, atol=1e-9)


def _arms_out(indoor):
    """Three poses with both arms away from the body in different ways, their rendered masks."""
    seq = indoor.observed()
    sk = seq.skeleton
    dof = {n: 6 + i for i, n in enumerate(sk.dof_names)}
    poses = []
    for flex, abd, twist, elbow, wrist in ((0.2, 1.2, 0.3, 0.5, 0.3), (0.9, 1.6, -0.2, 1.2, -0.3),
                                           (-0.3, 0.9, 0.6, 0.3, 0.0)):
        x = indoor.ground_truth.poses[0].double().clone()
        for side in ("left", "right"):
            for n, v in (("shoulder_flexion", flex), ("shoulder_abduction", abd), ("shoulder_twist", twist),
                         ("elbow_flexion", elbow), ("wrist_flexion", wrist)):
                x[dof[f"{side}_{n}"]] = v
        poses.append(x)
    masks = render_tracked(seq, torch.stack(poses))
    return seq, poses, list(masks)


def test_limb_offset_search_finds_the_true_mounting(indoor):
    # Arms away from the body in three frames: from offsets drawn uniformly on SO(3) (the truth
    # not among them) the search ends near the true mounting of each hand; the truth scores well below
    # the truth turned by 120 degrees; a preferred offset is kept when it is nearly right and
    # dropped when it is far off.
    seq, poses, masks = _arms_out(indoor)
    sk, body = seq.skeleton, seq.body()
    chain = body.chain.double()
    bones = seq.rig.bone_index(sk, "tracking").tolist()
    names = seq.rig.names("tracking")
    turn = torch.from_numpy(Rotation.from_rotvec([0, 0, math.radians(120)]).as_matrix())
    nudge = torch.from_numpy(Rotation.from_rotvec([0, math.radians(3), 0]).as_matrix())
    for side in ("left", "right"):
        s = names.index(f"{side}_hand")
        br = limb_branch(sk, bones[s], bones)
        R_true = indoor.ground_truth.R_BS[s].double()
        R_TS = chain.bone_rotations(torch.stack(poses))[:, bones[s]] @ R_true     # Eq. 4.9
        score = LimbOffsetScore(body, seq.cameras, masks, poses, R_TS, br, samples=300)
        cands = _rotation_grid(512, torch.Generator().manual_seed(3))
        R, e = search_limb_offset(score, cands)
        # measured 11.6 and 20.0 degrees: the silhouettes of a hand fix its offset to about 20
        # degrees (offsets that near the truth fit 300 samples as well); the search is for the
        # gross errors (100-180 degrees) of fitted frames that agree on a wrong hand
        assert _angle_deg(R, R_true) < 25.0, side
        right, wrong = score.fine(R_true), score.fine(turn @ R_true)
        assert right < 0.8 * wrong and e <= right + 0.01
        assert float(score.coarse(torch.stack([R_true, turn @ R_true])).argmin()) == 0
        R_kept, _ = search_limb_offset(score, cands, prefer=R_true @ nudge)
        assert torch.equal(R_kept, R_true @ nudge)
        R_drop, _ = search_limb_offset(score, cands, prefer=turn @ R_true)
        assert _angle_deg(R_drop, R_true) < 25.0


def test_sweep_reaches_a_raised_arm(indoor):
    # Silhouettes of a pose with the right arm raised sideways; the search starts with it hanging.
    # The sweep over the shoulder and elbow finds the raised arm: the wrist within 12 cm of the
    # truth (it starts over 50 cm away), and never at a higher cost than where it started.
    seq = indoor.observed()
    sk, body = seq.skeleton, seq.body()
    chain = body.chain.double()
    dof = {n: 6 + i for i, n in enumerate(sk.dof_names)}
    arm = [dof[f"right_{n}"] for n in ("shoulder_flexion", "shoulder_abduction", "shoulder_twist",
                                       "elbow_flexion")]
    truth = indoor.ground_truth.poses[0].double().clone()
    truth[arm] = torch.tensor([0.3, 1.9, 0.2, 0.6], dtype=torch.float64)
    masks = render_tracked(seq, truth[None])[0]
    cost = SilhouetteCost(body, seq.cameras, masks, n_samples=400, seed=0)

    def energy(p):
        p = sk.clamp_to_limits(p)
        return cost(p.float()).double(), p

    start = truth.clone()
    start[arm] = 0.0
    lo, hi = sk.limits(torch.float64)
    top, e = sweep_limb(energy, start, arm, lo, hi, budget=4096, keep=10)
    assert top.shape == (10, 4) and bool((e[1:] >= e[:-1]).all())
    assert float(e[0]) <= float(energy(start[None])[0][0])
    wrist = sk.joint_names.index("right_wrist")
    best = start.clone()
    best[arm] = top[0]
    J = lambda p: chain.joint_positions(p[None])[0, wrist]  # noqa: E731
    assert float((J(start) - J(truth)).norm()) > 0.5
    assert float((J(best) - J(truth)).norm()) < 0.12


def test_shared_silhouette_costs_score_as_the_scores_own(indoor):
    # offsets_over_frames builds one SilhouetteCost per fitted frame and hands it to every limb
    # sensor's score: the same numbers as each score building its own; a wrong count is an error
    seq, poses, masks = _arms_out(indoor)
    sk, body = seq.skeleton, seq.body()
    bones = seq.rig.bone_index(sk, "tracking").tolist()
    s = seq.rig.names("tracking").index("left_hand")
    br = limb_branch(sk, bones[s], bones)
    R_true = indoor.ground_truth.R_BS[s].double()
    R_TS = body.chain.double().bone_rotations(torch.stack(poses))[:, bones[s]] @ R_true
    costs = [SilhouetteCost(body, seq.cameras, m, n_samples=300, seed=0) for m in masks]
    own = LimbOffsetScore(body, seq.cameras, masks, poses, R_TS, br, samples=300)
    shared = LimbOffsetScore(body, seq.cameras, masks, poses, R_TS, br, samples=300, costs=costs)
    assert shared.fine(R_true) == own.fine(R_true)
    with pytest.raises(ConfigError, match="one per frame"):
        LimbOffsetScore(body, seq.cameras, masks, poses, R_TS, br, samples=300, costs=costs[:2])
