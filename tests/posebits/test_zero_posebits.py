"""No posebits at all (the 0 of Fig. 6.12): one class holding the whole database, K code poses."""

import torch

from posenet_hybrid.body.kinematics import KinematicChain
from posenet_hybrid.body.presets import thesis31
from posenet_hybrid.data.procedural import procedural_motion
from posenet_hybrid.posebits.database import MoCapDatabase
from posenet_hybrid.posebits.definitions import evaluate
from posenet_hybrid.posebits.proposals import proposals


def test_zero_posebits_give_one_class_of_k_code_poses():
    skel = thesis31()
    j = KinematicChain(skel).joint_positions(torch.zeros(3, skel.pose_dim))
    bits = evaluate([], j, skel)
    assert bits.shape == (3, 0) and bits.dtype == torch.bool
    db = MoCapDatabase.from_motions([procedural_motion("walking", 1.0), procedural_motion("jumping", 1.0)])
    med = db.class_medoids([], K=5)
    pr = proposals(torch.zeros(2, 1, 0, dtype=torch.bool), torch.zeros(2, 1), db, [], N=1, K=5, tau=0.5,
                   medoids=med)
    assert pr.poses.shape[:2] == (2, 5)
    torch.testing.assert_close(pr.weights, torch.full((2, 5), 0.2, dtype=pr.weights.dtype))
    # the 5 code poses are distinct database poses
    flat = pr.poses[0].reshape(5, -1)
    assert torch.cdist(flat, flat).fill_diagonal_(1).min() > 0
    assert all(bool((db.poses - p).abs().amax(-1).min() < 1e-6) for p in pr.poses[0])
