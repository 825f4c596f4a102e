"""Both trackers under injected faults (posenet_hybrid.data.faults): every output pose finite, also
when frame 0 has no IMU sample (the offsets then come from the first frame with one)."""

import pytest
import torch

from posenet_hybrid.body.kinematics import KinematicChain
from posenet_hybrid.body.motion import Motion
from posenet_hybrid.data import faults
from posenet_hybrid.data.procedural import procedural_motion
from posenet_hybrid.data.synth import make_sequence
from posenet_hybrid.geometry import se3
from posenet_hybrid.tracking.registry import make_tracker

T = 10
CHEAP = {"lht": {"per_camera": 30, "samples": 600, "icp_rounds": 2, "lm_iterations": 2,
                 "jacobian": "analytic"},
         "ikst": {"n_particles": 16, "n_layers": 3, "samples": 150}}


def all_faults(seq):
    """Every fault at its harshest, overlapping: sensors and cameras fail together."""
    s = faults.imu_dropout(seq, 0.5, 1, 7, burst=2, seed=0)
    s = faults.imu_latency(s, 100.0, 2, 8)
    s = faults.heading_misalignment(s, 20.0, 1, T)
    s = faults.camera_loss(s, 0, 2, 9)
    s = faults.silhouette_corruption(s, 3, 6, erase=0.6, blobs=3, seed=1)
    s = faults.silhouette_corruption(s, 6, 7, erase=1.0, blobs=0)  # no silhouettes at all
    return faults.imu_dropout(s, 1.0, 7, 9)  # all sensors lost


@pytest.mark.parametrize("name, suite", [("lht", "indoor"), ("ikst", "outdoor")])
def test_poses_stay_finite_under_all_faults(name, suite):
    seq = make_sequence(procedural_motion("walking", 0.5, 40), suite, seed=1, frames=T)
    bad = all_faults(seq)
    assert torch.isnan(bad.imu.quats).any() and not bad.silhouettes[6].any()
    res = make_tracker(name, bad, CHEAP[name]).track(bad, progress=False)
    assert torch.isfinite(res.poses_all).all()
    assert torch.isfinite(res.energy).all()
    assert res.flagged[6]  # the frame without silhouettes keeps the prediction


def test_ikst_survives_a_full_imu_dropout_away_from_the_origin():
    """Regression: with every sensor lost, g⁻¹ gave NaN poses, which nan_to_num put at the origin;
    with the body 7 m away all particles then had the same cost (1), the adaptive β became
    infinite and resampling crashed (torch.multinomial on NaN weights). Now the prediction's
    sensor orientations stand in for lost samples."""
    m = procedural_motion("walking", 0.5, 40)
    x = m.poses.clone()
    shift = torch.eye(4, dtype=x.dtype)
    shift[:3, 3] = torch.tensor([6.0, -4.0, 0.0])
    x[:, :6] = se3.log(shift @ se3.exp(x[:, :6]))
    seq = make_sequence(Motion(m.skeleton, x, m.fps, "walking_far"), "outdoor", seed=1, frames=8)
    bad = faults.imu_dropout(seq, 1.0, 2, 5)
    res = make_tracker("ikst", bad, CHEAP["ikst"]).track(bad, progress=False)
    assert torch.isfinite(res.poses_all).all()
    chain = KinematicChain(seq.skeleton, torch.float64)
    root_err = (chain.joint_positions(res.poses)[:, 0] - chain.joint_positions(x[:8])[:, 0]).norm(dim=-1)
    assert root_err.max() < 0.5, root_err  # the body was not sent to the origin


@pytest.mark.slow
def test_first_frame_dropout_tracks_with_offsets_from_frame_1():
    # the sensor-to-bone offsets (Eq. 4.9) of sensors without a frame-0 sample come from the
    # trackers' estimate of their first frame with one (here frame 1, every sensor), never from a
    # lost sample (tests/tracking/test_offsets_dropout.py checks the values)
    for name, suite in (("lht", "indoor"), ("ikst", "outdoor")):
        seq = make_sequence(procedural_motion("walking", 0.5, 40), suite, seed=1, frames=12)
        bad = faults.imu_dropout(seq, 1.0, 0, 1)  # only frame 0 is lost, all sensors
        res = make_tracker(name, bad, CHEAP[name]).track(bad, progress=False)
        assert torch.isfinite(res.poses_all).all()
        assert res.info["R_BS_frame"] == [1] * 5
        assert res.info["events"]["1"]["sensor_offsets"] == list(range(5))
