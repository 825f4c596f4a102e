"""Posebit definitions (§6.3.1, Fig. 6.3, Fig. 6.11): hand-computed cases, scipy angles, pool."""

import math
import os
from pathlib import Path

import numpy as np
import pytest
import torch
from scipy.spatial import distance as scipy_distance
from scipy.spatial.transform import Rotation

from posenet_hybrid.body.kinematics import KinematicChain
from posenet_hybrid.body.presets import thesis31
from posenet_hybrid.errors import ShapeError
from posenet_hybrid.posebits.definitions import (
    THESIS_POOL,
    Posebit,
    body_size,
    by_name,
    evaluate,
    features,
    generate_pool,
    make_posebit,
)

SKEL = thesis31()
CHAIN = KinematicChain(SKEL, dtype=torch.float64)
J = {n: i for i, n in enumerate(SKEL.joint_names)}


def pose(**angles) -> torch.Tensor:
    """A (1, D) pose vector with the named DoFs set (radians)."""
    x = torch.zeros(1, SKEL.pose_dim, dtype=torch.float64)
    for k, v in angles.items():
        x[0, 6 + SKEL.dof_index(k)] = v
    return x


def joints_of(x):
    return CHAIN.joint_positions(x)


def bit(name, joints):
    return bool(evaluate(by_name([name]), joints, SKEL)[0, 0])


def test_thesis_pool_has_the_30_posebits_of_fig_6_11():
    assert len(THESIS_POOL) == 30
    assert len({p.name for p in THESIS_POOL}) == 30
    kinds = [p.kind for p in THESIS_POOL]
    assert kinds.count("angle") == 5  # 2 knees, 2 elbows, torso upright
    assert kinds.count("distance") == 8  # 2 "far from", 6 "close to"
    assert kinds.count("relative") == 17
    assert THESIS_POOL[0].question == "Is the right wrist above the hips?"
    for p in THESIS_POOL:
        assert p.question.endswith("?")
        for j in p.joints:
            assert j in SKEL.joint_names


def test_raised_right_wrist_is_above_hips_and_neck():
    rest = joints_of(pose())
    assert not bit("right_wrist_above_hips", rest)
    assert not bit("right_wrist_above_neck", rest)
    # right arm straight up over the head (shoulder flexion 180°)
    up = joints_of(pose(right_shoulder_flexion=math.pi))
    assert up[0, J["right_wrist"], 2] > up[0, J["head_end"], 2]  # the pose really is raised
    assert bit("right_wrist_above_hips", up)
    assert bit("right_wrist_above_neck", up)
    assert not bit("left_wrist_above_hips", up)


def test_hand_made_joints_relative_position():
    """Joints written by hand (no FK): the right wrist moved in front, out to the right, up."""
    P = SKEL.rest_positions.clone()[None]
    P[0, J["right_wrist"]] = torch.tensor([0.40, -0.20, 1.30], dtype=torch.float64)
    assert bit("right_wrist_front_of_torso", P)
    assert bit("right_wrist_above_hips", P)
    assert not bit("right_wrist_above_neck", P)  # the neck is at 1.50 m
    P[0, J["right_wrist"]] = torch.tensor([0.0, -0.60, 1.44], dtype=torch.float64)
    assert bit("right_wrist_right_of_right_shoulder", P)
    assert not bit("right_wrist_left_of_right_shoulder", P)
    P[0, J["right_wrist"]] = torch.tensor([0.0, 0.10, 1.20], dtype=torch.float64)  # across the body
    assert bit("right_wrist_left_of_right_shoulder", P)
    # signed distance by hand: plane through the right shoulder, normal = -y (to the right)
    f = features(by_name(["right_wrist_left_of_right_shoulder"]), P, SKEL)[0, 0]
    assert float(f) == pytest.approx((0.10 - (-0.20)) / body_size(SKEL), abs=1e-9)


def test_relative_bits_follow_the_body_not_the_world():
    """Left/right/front relations are body-relative: a whole-body rotation changes none of them."""
    g = torch.Generator().manual_seed(3)
    x = torch.zeros(16, SKEL.pose_dim, dtype=torch.float64)
    lo, hi = SKEL.limits(torch.float64)
    x[:, 6:] = lo[6:] + (hi[6:] - lo[6:]) * torch.rand(16, SKEL.n_dofs, generator=g,
                                                       dtype=torch.float64)
    P = joints_of(x)
    R = torch.from_numpy(Rotation.random(16, random_state=5).as_matrix())
    Q = P @ R.transpose(1, 2) + torch.randn(16, 1, 3, generator=g, dtype=torch.float64)
    pool = [p for p in THESIS_POOL if p.name != "torso_upright"]
    assert torch.equal(evaluate(pool, P, SKEL), evaluate(pool, Q, SKEL))
    f1, f2 = features(pool, P, SKEL), features(pool, Q, SKEL)
    assert torch.allclose(f1, f2, atol=1e-9)


def test_knee_angle_against_scipy():
    g = torch.Generator().manual_seed(0)
    B = 64
    x = torch.zeros(B, SKEL.pose_dim, dtype=torch.float64)
    lo, hi = SKEL.limits(torch.float64)
    x[:, 6:] = lo[6:] + (hi[6:] - lo[6:]) * torch.rand(B, SKEL.n_dofs, generator=g,
                                                       dtype=torch.float64)
    x[:, :6] = 0.3 * torch.randn(B, 6, generator=g, dtype=torch.float64)
    P = joints_of(x).numpy()
    bits = by_name(["right_knee_bent", "left_knee_bent", "right_elbow_bent"])
    f = features(bits, torch.from_numpy(P), SKEL).numpy()
    b = evaluate(bits, torch.from_numpy(P), SKEL).numpy()
    for k, (side, a, m, c) in enumerate([("right", "hip", "knee", "ankle"),
                                         ("left", "hip", "knee", "ankle"),
                                         ("right", "shoulder", "elbow", "wrist")]):
        for i in range(B):
            thigh = P[i, J[f"{side}_{m}"]] - P[i, J[f"{side}_{a}"]]
            shin = P[i, J[f"{side}_{c}"]] - P[i, J[f"{side}_{m}"]]
            ang = math.acos(np.clip(1.0 - scipy_distance.cosine(thigh, shin), -1.0, 1.0))
            assert f[i, k] == pytest.approx(ang, abs=1e-7)
            assert b[i, k] == (ang > bits[k].threshold)
    # the knee is a hinge perpendicular to the straight leg: the bend is the flexion angle
    theta = x[:, 6 + SKEL.dof_index("right_knee_flexion")].numpy()
    assert np.allclose(f[:, 0], np.abs(theta), atol=0.03)


def test_distance_against_scipy_and_close_far_sense():
    P = joints_of(pose(right_elbow_flexion=2.3, right_shoulder_flexion=0.8))
    names = ["right_wrist_close_to_chest", "left_wrist_far_from_right_wrist",
             "right_wrist_close_to_right_hip"]
    f = features(by_name(names), P, SKEL)[0]
    b = evaluate(by_name(names), P, SKEL)[0]
    Pn = P[0].numpy()
    H = body_size(SKEL)
    for k, (a, c) in enumerate([("right_wrist", "chest"), ("left_wrist", "right_wrist"),
                                ("right_wrist", "right_hip")]):
        d = scipy_distance.euclidean(Pn[J[a]], Pn[J[c]]) / H
        assert float(f[k]) == pytest.approx(d, abs=1e-9)
        p = by_name([names[k]])[0]
        assert bool(b[k]) == ((d > p.threshold) if p.greater else (d < p.threshold))


def test_torso_upright():
    assert bit("torso_upright", joints_of(pose()))
    assert bit("torso_upright", joints_of(pose(spine_flexion=math.radians(20))))
    assert not bit("torso_upright", joints_of(pose(spine_flexion=math.radians(60))))
    # a pitched root (lying forward) is not upright even with a straight spine
    x = pose()
    x[0, 4] = math.radians(80)  # root rotation about +y
    assert not bit("torso_upright", joints_of(x))


def test_batched_equals_one_by_one():
    g = torch.Generator().manual_seed(1)
    B = 20
    x = 0.6 * torch.randn(B, SKEL.pose_dim, generator=g, dtype=torch.float64)
    P = joints_of(x)
    all_at_once = evaluate(THESIS_POOL, P, SKEL)
    for i in range(B):
        assert torch.equal(all_at_once[i:i + 1], evaluate(THESIS_POOL, P[i:i + 1], SKEL))
    assert all_at_once.shape == (B, 30) and all_at_once.dtype == torch.bool


def test_gradients_finite_at_straight_limbs_and_coincident_joints():
    P = joints_of(pose()).clone().requires_grad_(True)
    pool = [*THESIS_POOL, make_posebit("distance", ("left_hip", "left_hip_root"), 0.1)]
    Q = P.clone()
    Q[:, J["left_hip_root"]] = P[:, J["left_hip"]]  # two joints at one point
    f = features(pool, Q, SKEL)
    assert float(f[0, -1].detach()) == 0.0
    assert float(features(by_name(["left_elbow_bent"]), P.detach(), SKEL)[0, 0]) == 0.0  # straight
    f.sum().backward()
    assert torch.isfinite(f).all() and torch.isfinite(P.grad).all()


def test_bad_input():
    with pytest.raises(ShapeError):
        evaluate(THESIS_POOL, torch.zeros(2, 5, 3), SKEL)
    with pytest.raises(ShapeError):
        evaluate([make_posebit("distance", ("left_wrist", "nose"), 0.1)], torch.zeros(1, 30, 3), SKEL)
    with pytest.raises(ShapeError):
        Posebit("x", "relative", ("left_wrist", "root"), 0.0, True, "sideways")
    with pytest.raises(ShapeError):
        Posebit("x", "angle", ("left_wrist",), 0.3)
    with pytest.raises(KeyError):
        by_name(["no_such_posebit"])


def test_generate_pool_is_deterministic_and_distinct():
    a, b = generate_pool(30, seed=7), generate_pool(30, seed=7)
    assert a == b
    assert generate_pool(30, seed=8) != a
    assert len({p.name for p in a}) == 30
    keys = {(p.kind, p.joints, p.direction) for p in a}
    assert len(keys) == 30
    assert {p.kind for p in a} == {"distance", "angle", "relative"}


@pytest.fixture(scope="module")
def mocap_joints():
    d = os.environ.get("POSENET_MOCAP_DIR")
    if not d or not Path(d).is_dir():
        pytest.skip("POSENET_MOCAP_DIR is not set to the shared mocap directory")
    from posenet_hybrid.posebits.database import MoCapDatabase

    db = MoCapDatabase.from_mocap_dir(
        d, files=["cmu38_expmap/train/walking/walking_1.txt",
                  "cmu38_expmap/train/basketball/basketball_1.txt",
                  "deepmimic/humanoid3d_kick.txt"], fps=15, progress=False)
    return db.joints


def test_generate_pool_is_balanced_on_real_mocap(mocap_joints):
    pool = generate_pool(30, seed=0, joints=mocap_joints)
    assert pool == generate_pool(30, seed=0, joints=mocap_joints)
    frac = evaluate(pool, mocap_joints, SKEL).double().mean(0)
    for p, f in zip(pool, frac.tolist(), strict=True):
        if p.kind == "relative":
            assert p.threshold == 0.0
            assert 0.1 <= f <= 0.9, (p.name, f)
        else:  # median threshold: half the poses on each side (up to the median itself)
            assert abs(f - 0.5) <= 1.5 / len(mocap_joints), (p.name, f)
            values = features([p], mocap_joints, SKEL)[:, 0].double()
            assert p.threshold == pytest.approx(float(values.median()), abs=1e-6)


def test_questions_state_the_thresholds_they_test():
    """What an annotator reads is what is computed: distance thresholds as fractions of the
    body height with their length, angles in degrees from straight or from vertical."""
    from posenet_hybrid.posebits.definitions import QUESTION_HEIGHT_M

    assert QUESTION_HEIGHT_M == pytest.approx(body_size(thesis31()), abs=5e-3)
    for p in THESIS_POOL:
        q = p.question
        if p.kind == "distance":
            word = "far from" if p.greater else "close to"
            limit = "more than" if p.greater else "less than"
            cm = round(100 * p.threshold * body_size(thesis31()))
            assert word in q and f"{limit} {p.threshold:.2f} of the body height" in q, q
            assert f"about {cm} cm" in q, q
        elif p.kind == "angle":
            deg = round(math.degrees(p.threshold))
            assert f"{deg}°" in q, q
            if len(p.joints) == 3:
                assert f"bent more than {deg}° from straight" in q, q
    by = {p.name: p.question for p in THESIS_POOL}
    assert by["left_ankle_far_from_right_ankle"] == (
        "Is the left ankle far from the right ankle (more than 0.25 of the body height apart, "
        "about 43 cm)?")
    assert by["right_knee_bent"] == "Is the right knee bent more than 30° from straight?"
    assert by["torso_upright"] == "Is the torso upright (within 30° of vertical)?"
    straight = make_posebit("angle", ("left_hip", "left_knee", "left_ankle"), math.radians(20),
                            greater=False)
    assert straight.question == "Is the left knee straight (bent less than 20° from straight)?"


def test_describe_feature_in_the_questions_words():
    from posenet_hybrid.posebits.definitions import describe_feature

    by = {p.name: p for p in THESIS_POOL}
    assert describe_feature(by["left_ankle_far_from_right_ankle"], 0.36) == (
        "0.36 of the body height apart (about 62 cm)")
    assert describe_feature(by["right_knee_bent"], math.radians(64)) == "bent 64° from straight"
    assert describe_feature(by["torso_upright"], math.radians(12)) == "12° from vertical"
    p = by["right_ankle_front_of_torso"]
    assert describe_feature(p, 0.15) == "right ankle 26 cm in front of the torso"
    assert describe_feature(p, -0.1) == "right ankle 17 cm behind the torso"
