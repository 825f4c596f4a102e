"""Error measures against scipy rotations and hand computations."""

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from posenet_hybrid.body.kinematics import KinematicChain
from posenet_hybrid.body.presets import thesis31
from posenet_hybrid.errors import ShapeError
from posenet_hybrid.evaluation.metrics import bone_orientation_errors, d_ang, d_quat, mpjpe, tau


def test_d_ang_is_the_relative_rotation_angle():
    r1, r2 = Rotation.random(500, random_state=0), Rotation.random(500, random_state=1)
    q1 = torch.tensor(r1.as_quat(scalar_first=True))
    q2 = torch.tensor(r2.as_quat(scalar_first=True))
    ref = np.degrees((r1 * r2.inv()).magnitude())
    assert np.allclose(d_ang(q1, q2).numpy(), ref, atol=1e-9)
    assert np.allclose(d_ang(q1, -q2).numpy(), ref, atol=1e-9)  # sign invariant
    assert np.allclose(d_quat(q1[:, None], q2[:, None]).item(), ref.mean())


def test_tau_and_mpjpe():
    e = torch.tensor([[10.0, 50.0], [5.0, 5.0], [46.0, 0.0], [1.0, 2.0]])
    assert tau(e, 45).item() == 50.0
    a = torch.zeros(2, 3, 3)
    b = a.clone()
    b[..., 0] = 0.003
    assert abs(mpjpe(a, b).item() - 3.0) < 1e-6
    with pytest.raises(ShapeError):
        tau(e[0])


def test_bone_orientation_errors_match_scipy():
    s = thesis31()
    chain = KinematicChain(s, torch.float64)
    gen = torch.Generator().manual_seed(0)
    x = torch.randn(6, s.pose_dim, generator=gen, dtype=torch.float64) * 0.4
    y = x + torch.randn(x.shape, generator=gen, dtype=torch.float64) * 0.05
    bones = torch.tensor([s.bone_index("left_shin"), s.bone_index("neck")])
    e = bone_orientation_errors(chain, y, x, bones)
    Rx, Ry = chain.bone_rotations(x)[:, bones], chain.bone_rotations(y)[:, bones]
    ref = np.degrees(Rotation.from_matrix((Rx @ Ry.transpose(-1, -2)).reshape(-1, 3, 3).numpy())
                     .magnitude()).reshape(6, 2)
    assert np.allclose(e.numpy(), ref, atol=1e-8)


def _rendered_walk(frames=3):
    from posenet_hybrid.data.procedural import procedural_motion
    from posenet_hybrid.data.synth import make_sequence

    return make_sequence(procedural_motion("walking", seconds=1.0), "indoor", seed=0, frames=frames)


def test_mask_iou_frames_against_numpy_counts():
    """IoU per frame and camera = |A ∩ B| / |A ∪ B| of the rendered body and the masks (numpy
    counts); the true poses on the indoor suite's exact masks give ~1, a shifted pose less."""
    from posenet_hybrid.data.render import render_silhouettes
    from posenet_hybrid.evaluation.metrics import mask_iou_frames

    seq = _rendered_walk()
    body, poses = seq.body(), seq.ground_truth.poses.double().clone()
    poses[1, 0] += 0.08                                    # frame 1 shifted by 8 cm along x
    per = mask_iou_frames(body, seq.cameras, poses, seq.silhouettes, frames=[0, 1])
    assert per.shape == (2, seq.n_cameras)
    for i, t in enumerate([0, 1]):
        v = body.posed_vertices(poses[t][None].to(body.vertices.dtype), skinning=True)[0]
        model = render_silhouettes(v, body.faces, seq.cameras).numpy()
        m = seq.silhouettes[t].numpy().astype(bool)
        ref = (model & m).sum((1, 2)) / (model | m).sum((1, 2))
        assert np.allclose(per[i].numpy(), ref, atol=1e-12)
    assert per[0].min() > 0.97             # the rendering of the truth on exact masks
    assert per[1].mean() < per[0].mean() - 0.1
    with pytest.raises(ShapeError, match="frames"):
        mask_iou_frames(body, seq.cameras, poses, seq.silhouettes, frames=[3])


def test_mask_iou_metrics_of_a_track():
    """mask_iou_metrics on the ground truth as a track: tracked = truth IoU, start IoU of frame 0."""
    from posenet_hybrid.evaluation.runner import mask_iou_metrics
    from posenet_hybrid.tracking.result import TrackResult

    seq = _rendered_walk(frames=5)
    T, D = seq.ground_truth.poses.shape
    poses = seq.ground_truth.poses.double()
    res = TrackResult(poses=poses, poses_all=poses[:, None], energy=torch.zeros(T, 1),
                      iterations=torch.zeros(T, 1, dtype=torch.long),
                      converged=torch.ones(T, 1, dtype=torch.bool), flagged=torch.zeros(T, dtype=torch.bool),
                      seconds=torch.zeros(T), fps=float("nan"), info={}, tracker="truth")
    m = mask_iou_metrics(seq, res, every=2)
    assert m["mask_iou_frames"] == [0, 2, 4]
    assert len(m["mask_iou_per_camera"]) == seq.n_cameras
    assert m["mask_iou"] == pytest.approx(m["truth_mask_iou"], abs=1e-12) and m["mask_iou"] > 0.97
    assert m["start_mask_iou"] > 0.97      # version 1: the start pose is the truth
    assert m["mask_iou_min_frame"] <= m["mask_iou"]
