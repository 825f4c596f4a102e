"""Retargeting real CMU and DeepMimic motion onto thesis31 (goal: ≤ 25 mm mean joint error)."""


import pytest
import torch

from posenet_hybrid.body.formats import read_asf_amc, read_bvh, read_cmu_expmap, read_deepmimic
from posenet_hybrid.body.kinematics import KinematicChain
from posenet_hybrid.body.retarget import detect_family, retarget
from posenet_hybrid.errors import ShapeError

CMU = 0.056444




# Source joint ↔ thesis31 joint pairs written out here independently of the module's tables.
PAIRS = {
    "cmu_bvh": {"Hips": "root", "LeftHip": "left_hip", "LeftKnee": "left_knee",
                "LeftAnkle": "left_ankle", "RightElbow": "right_elbow",
                "RightWrist": "right_wrist", "Head": "head", "LeftShoulder": "left_shoulder"},
    "cmu_asf": {"root": "root", "lfemur": "left_hip", "ltibia": "left_knee", "lfoot": "left_ankle",
                "rradius": "right_elbow", "rwrist": "right_wrist", "head": "head",
                "lhumerus": "left_shoulder"},
    "deepmimic": {"root": "root", "left_hip": "left_hip", "left_knee": "left_knee",
                  "left_ankle": "left_ankle", "right_elbow": "right_elbow",
                  "right_wrist": "right_wrist", "left_shoulder": "left_shoulder"},
}
UP_Y_TO_Z = {"cmu_bvh": [[0, 0, 1], [1, 0, 0], [0, 1, 0]], "cmu_asf": [[0, 0, 1], [1, 0, 0], [0, 1, 0]],
             "deepmimic": [[1, 0, 0], [0, 0, -1], [0, 1, 0]]}


def check(motion, family, tol_mm=25.0):
    assert detect_family(motion.skeleton) == family
    res = retarget(motion)
    out = res.motion
    assert out.poses.shape == (len(motion), 31)
    lo, hi = out.skeleton.limits()
    assert (out.poses[:, 6:] >= lo[6:] - 1e-9).all() and (out.poses[:, 6:] <= hi[6:] + 1e-9).all()
    src = KinematicChain(motion.skeleton, torch.float64).joint_positions(motion.poses)
    src = src @ torch.tensor(UP_Y_TO_Z[family], dtype=torch.float64).T
    tgt = KinematicChain(out.skeleton, torch.float64).joint_positions(out.poses)
    errs = [(src[:, motion.skeleton.joint_index(a)] - tgt[:, out.skeleton.joint_index(b)]).norm(dim=-1)
            for a, b in PAIRS[family].items()]
    mean_mm = 1000 * torch.stack(errs).mean().item()
    assert mean_mm <= tol_mm, mean_mm
    assert abs(1000 * res.mean_error - mean_mm) < 15  # the reported error is of the same size
    # the retargeted body is upright: head above pelvis in nearly every frame
    up = tgt[:, out.skeleton.joint_index("head"), 2] > tgt[:, 0, 2]
    assert up.float().mean() > 0.9
    return mean_mm


def test_bvh(mocap):
    check(read_bvh(mocap / "cmu_bvh/walk/02_01.bvh", scale=CMU), "cmu_bvh")


def test_expmap(mocap):
    m = read_cmu_expmap(mocap / "cmu38_expmap/train/jumping/jumping_1.txt",
                        mocap / "cmu38_expmap/cmu38_skeleton.json", scale=CMU)
    check(m.slice(0, 600), "cmu_asf")


def test_asf_amc(mocap):
    m = read_asf_amc(mocap / "cmu_asfamc/test.asf", mocap / "cmu_asfamc/test.amc", scale=CMU)
    check(m.slice(0, 800), "cmu_asf")


def test_deepmimic(mocap):
    m = read_deepmimic(mocap / "deepmimic/humanoid3d_kick.txt",
                       mocap / "deepmimic/humanoid3d_character.json")
    check(m, "deepmimic")


def test_unknown_skeleton_is_rejected():
    from posenet_hybrid.body.motion import Motion
    from posenet_hybrid.body.presets import thesis31

    # thesis31 itself is no source family (it shares DeepMimic names but has a 'spine')
    with pytest.raises(ShapeError, match="cannot retarget"):
        retarget(Motion(thesis31(), torch.zeros(2, 31, dtype=torch.float64), fps=30))
