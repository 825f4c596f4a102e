"""The shared tracker loop: trackers see only the observed inputs; start poses; finite outputs; timing."""

import dataclasses
import math

import pytest
import torch

from posenet_hybrid.data.procedural import procedural_motion
from posenet_hybrid.data.synth import make_sequence
from posenet_hybrid.data.types import Observation, Sequence
from posenet_hybrid.errors import ConfigError, PosenetWarning, ShapeError
from posenet_hybrid.tracking.driver import run, start_poses
from posenet_hybrid.tracking.result import Step


@pytest.fixture(scope="module")
def seq():
    return make_sequence(procedural_motion("walking", 0.3), "outdoor", seed=3, frames=6)


class Spy:
    """A tracker that records what it was given and walks a fixed offset per frame."""

    name = "spy"
    uses_images = False

    def __init__(self, bad_frame=None):
        self.bad_frame = bad_frame
        self.seen = []

    def reset(self, sequence, x0):
        self.sequence, self.x = sequence, x0.clone()

    def step(self, t, obs):
        self.seen.append(obs)
        self.x = self.x + 0.01
        p = self.x.clone()
        if t == self.bad_frame:
            p[:, 3] = float("nan")
        B = p.shape[0]
        return Step(p, torch.full((B,), float(t)), torch.ones(B, dtype=torch.long),
                    torch.ones(B, dtype=torch.bool))

    def info(self):
        return {"config": {"k": 1}}


def test_tracker_never_sees_the_truth(seq):
    spy = Spy()
    res = run(spy, seq, progress=False)
    assert type(spy.sequence) is Sequence  # the plain inputs: no ground_truth, no cameras_true
    assert not hasattr(spy.sequence, "ground_truth") and not hasattr(spy.sequence, "cameras_true")
    assert [o.t for o in spy.seen] == list(range(1, seq.n_frames))
    assert all(isinstance(o, Observation) and o.images is None for o in spy.seen)
    # the observation of frame t is that frame's masks and IMU samples
    o = spy.seen[2]
    assert torch.equal(o.masks, seq.silhouettes[3])
    assert torch.equal(o.imu_quats, seq.imu.quats[3].double())
    # frame 0 is the start pose (v1: the truth of frame 0), then the tracker's steps
    assert torch.equal(res.poses[0], seq.ground_truth.poses[0])
    assert torch.allclose(res.poses[-1], seq.ground_truth.poses[0] + 0.01 * (seq.n_frames - 1))
    assert res.energy[1:, 0].tolist() == [float(t) for t in range(1, seq.n_frames)]
    assert res.tracker == "spy" and res.info["config"] == {"k": 1} and res.info["sequence"] == seq.name
    assert res.seconds.shape == (seq.n_frames,) and math.isfinite(res.fps) and res.fps > 0


def test_explicit_start_poses_and_frames(seq):
    x0 = torch.zeros(3, seq.skeleton.pose_dim, dtype=torch.float64)
    res = run(Spy(), seq, x0=x0, frames=3, progress=False)
    assert res.poses_all.shape == (3, 3, seq.skeleton.pose_dim)
    assert torch.equal(res.poses_all[0], x0)


def test_start_pose_errors(seq):
    plain = dataclasses.replace(seq.observed(), start_pose=None)
    with pytest.raises(ConfigError, match="no start pose"):
        start_poses(plain)
    with pytest.raises(ShapeError):
        start_poses(seq, torch.zeros(5))
    with pytest.raises(ConfigError, match="NaN"):
        start_poses(seq, torch.full((seq.skeleton.pose_dim,), float("nan")))


def test_non_finite_estimate_is_never_emitted(seq):
    with pytest.warns(PosenetWarning, match="non-finite"):
        res = run(Spy(bad_frame=2), seq, progress=False)
    assert torch.isfinite(res.poses).all()
    assert res.flagged.tolist() == [t == 2 for t in range(seq.n_frames)]
    assert torch.equal(res.poses[2], res.poses[1])
    assert res.events[2] == {"flag": "non-finite estimate"}


def test_one_frame_sequence(seq):
    res = run(Spy(), seq, frames=1, progress=False)
    assert res.poses.shape == (1, seq.skeleton.pose_dim) and math.isnan(res.fps)
