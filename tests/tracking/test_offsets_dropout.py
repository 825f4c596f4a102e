"""Sensor-to-bone offsets (Eq. 4.9) of sensors without a frame-0 sample: both trackers estimate them at
each sensor's first sample, from their own estimate of that frame, and track on."""

import dataclasses
import math

import pytest
import torch

from posenet_hybrid.body.kinematics import KinematicChain
from posenet_hybrid.data import faults
from posenet_hybrid.data.procedural import procedural_motion
from posenet_hybrid.data.synth import make_sequence
from posenet_hybrid.evaluation.metrics import mpjpe
from posenet_hybrid.geometry import quaternion
from posenet_hybrid.sensors import imu as imu_mod
from posenet_hybrid.tracking.registry import make_tracker

# each frame started from the last estimate, no fit to the sensors (the settings the margin below
# was measured with; the start of session 16's defaults is tested in test_local_start.py: with it
# this cheap config tracks the clean walk at 19 mm instead of 71, and loses 29 ± 16 mm to the
# dropout, 48 mm on average against 59 mm before, RESULTS.md)
LHT_CHEAP = {"per_camera": 30, "samples": 800, "icp_rounds": 1, "lm_iterations": 2,
             "motion_prediction": False, "sensor_prior": 0.0}
IKST_CHEAP = {"n_particles": 16, "n_layers": 3, "samples": 150}
T = 10
DROPOUT_SEED = 5  # loses the frame-0 samples of 4 of the 5 sensors; measured +3.5 mm (see below)


@pytest.fixture(scope="module")
def indoor():
    return make_sequence(procedural_motion("walking", (T + 2) / 40, 40), "indoor", seed=1, frames=T)


def test_lht_tracks_through_fifty_percent_dropout_from_frame_0(indoor):
    # Each sensor loses half of its frames at random (its own frames), frame 0 included. The spread
    # was measured over dropout seeds 0-9 on this sequence and config (1 thread; 12 frames and 2
    # threads gave the same picture): MPJPE with dropout minus without, +2.9 ± 2.9 mm, at most
    # +7.0 mm (the cheap config's error without dropout is 56 mm; video only, no sensors at all:
    # +16 mm). A margin of 10 mm is 2.4 standard deviations above the mean and above every seed.
    bad = faults.imu_dropout(indoor, 0.5, burst=1, independent=True, seed=DROPOUT_SEED)
    lost0 = torch.isnan(bad.imu.quats[0]).any(-1)
    assert lost0.sum() >= 2 and not lost0.all()
    chain = KinematicChain(indoor.skeleton, torch.float64)
    gt = chain.joint_positions(indoor.ground_truth.poses[:T].double())
    clean = make_tracker("lht", indoor, LHT_CHEAP).track(indoor, progress=False)
    res = make_tracker("lht", bad, LHT_CHEAP).track(bad, progress=False)
    assert torch.isfinite(res.poses_all).all() and torch.isfinite(res.energy).all()
    assert not res.flagged.any()
    e0 = float(mpjpe(chain.joint_positions(clean.poses), gt))
    e1 = float(mpjpe(chain.joint_positions(res.poses), gt))
    print(f"MPJPE without dropout {e0:.1f} mm, with {e1:.1f} mm")
    assert e1 < e0 + 10.0, (e0, e1)
    # offsets: frame 0 where there was a sample, else the first frame with one
    q = bad.imu.quats
    first = [int(torch.isfinite(q[:, s, 0]).nonzero()[0]) for s in range(q.shape[1])]
    assert res.info["R_BS_frame"] == first
    assert all(res.info["events"][str(f)]["sensor_offsets"].count(s) == 1
               for s, f in enumerate(first) if f > 0)
    # a sensor's offset is R_TB(t)^T R_TS(t) of the tracker's estimate of its first frame t
    for s, f in enumerate(first):
        R_TB = chain.bone_rotations(res.poses[f:f + 1])[0, bad.rig.bone_index(bad.skeleton)[s]]
        want = R_TB.T @ quaternion.to_matrix(q[f, s].double())
        assert torch.allclose(torch.tensor(res.info["R_BS"][s], dtype=torch.float64), want, atol=1e-9)


def test_lht_offsets_wait_for_a_frame_with_silhouettes(indoor):
    imu = dataclasses.replace(indoor.imu, quats=indoor.imu.quats.clone())
    imu.quats[:3, 2] = float("nan")             # sensor 2: first sample at frame 3 ...
    sil = indoor.silhouettes.clone()
    sil[3] = False                              # ... which has no silhouettes: held, not tracked
    seq = dataclasses.replace(indoor, imu=imu, silhouettes=sil)
    res = make_tracker("lht", seq, LHT_CHEAP).track(seq, frames=6, progress=False)
    assert res.flagged.tolist() == [False, False, False, True, False, False]
    assert res.info["R_BS_frame"] == [0, 0, 4, 0, 0]
    assert torch.isfinite(res.poses).all()


def test_a_sensor_that_never_has_a_sample_has_no_offset(indoor):
    imu = dataclasses.replace(indoor.imu, quats=indoor.imu.quats.clone())
    imu.quats[:, 4] = float("nan")
    seq = dataclasses.replace(indoor, imu=imu)
    res = make_tracker("lht", seq, LHT_CHEAP).track(seq, frames=3, progress=False)
    assert res.info["R_BS_frame"] == [0, 0, 0, 0, None] and res.info["R_BS"][4] is None
    assert torch.isfinite(res.poses).all()


@pytest.mark.parametrize("method", ["ikst", "global-sensor-cost"])
def test_ikst_estimates_late_offsets_and_rebuilds_its_manifold(method):
    seq = make_sequence(procedural_motion("walking", 0.3, 40), "outdoor", seed=2, frames=6)
    imu = dataclasses.replace(seq.imu, quats=seq.imu.quats.clone())
    imu.quats[0, [0, 3]] = float("nan")         # two sensors lost at frame 0 ...
    imu.quats[1, 3] = float("nan")              # ... one of them also at frame 1
    bad = dataclasses.replace(seq, imu=imu)
    trk = make_tracker(method, bad, IKST_CHEAP)
    res = trk.track(bad, progress=False)
    assert torch.isfinite(res.poses_all).all()
    assert res.info["R_BS_frame"] == [1, 0, 0, 2, 0]
    assert res.info["events"]["1"]["sensor_offsets"] == [0]
    assert res.info["events"]["2"]["sensor_offsets"] == [3]
    chain = KinematicChain(seq.skeleton, torch.float64)
    bones = bad.rig.bone_index(bad.skeleton)
    for s, f in ((0, 1), (3, 2)):
        R_TB = chain.bone_rotations(res.poses[f:f + 1])[0, bones[s]]
        want = R_TB.T @ quaternion.to_matrix(imu.quats[f, s].double())
        assert torch.allclose(torch.tensor(res.info["R_BS"][s], dtype=torch.float64), want, atol=1e-9)
    if method == "ikst":  # the manifold map holds the offsets: rebuilt with the new ones
        assert torch.allclose(trk.manifold.R_BS.double(), trk.R_BS, atol=1e-12)


def test_update_offsets_per_sensor():
    g = torch.Generator().manual_seed(0)
    R_TB = quaternion.to_matrix(quaternion.normalize(torch.randn(3, 5, 4, generator=g, dtype=torch.float64)))
    q = quaternion.normalize(torch.randn(3, 5, 4, generator=g, dtype=torch.float64))
    q[0, [1, 3]] = float("nan")
    q[1, 3] = float("nan")
    R_BS, known, new = imu_mod.update_offsets(None, None, q[0], R_TB[0])
    assert known.tolist() == new.tolist() == [True, False, True, False, True]
    ok = [0, 2, 4]
    assert torch.allclose(R_BS[ok], imu_mod.estimate_offsets(q[0, ok], R_TB[0, ok]))
    assert torch.equal(R_BS[[1, 3]], torch.eye(3, dtype=torch.float64).expand(2, 3, 3))
    R_BS1, known1, new1 = imu_mod.update_offsets(R_BS, known, q[1], R_TB[1])
    assert new1.tolist() == [False, True, False, False, False]
    assert known1.tolist() == [True, True, True, False, True]
    assert torch.equal(R_BS1[ok], R_BS[ok])      # known offsets are constant
    assert torch.allclose(R_BS1[1], R_TB[1, 1].T @ quaternion.to_matrix(q[1, 1]))
    R_BS2, known2, new2 = imu_mod.update_offsets(R_BS1, known1, quaternion.to_matrix(q[2]), R_TB[2])
    assert known2.all() and new2.tolist() == [False, False, False, True, False]
    assert torch.allclose(R_BS2[3], R_TB[2, 3].T @ quaternion.to_matrix(q[2, 3]))
    # the offsets are rotations: R_TB R_BS reproduces the measurement of their frame
    assert torch.allclose(R_TB[0, ok] @ R_BS2[ok], quaternion.to_matrix(q[0, ok]), atol=1e-12)
    with pytest.raises(Exception, match="same"):
        imu_mod.update_offsets(None, None, q[0, :4], R_TB[0])
    with pytest.raises(Exception, match="known"):
        imu_mod.update_offsets(R_BS, None, q[0], R_TB[0])
    # estimate_offsets itself stays strict for frame-0 use
    with pytest.raises(Exception, match="first frame"):
        imu_mod.estimate_offsets(q[0], R_TB[0])
    assert math.isclose(float(torch.linalg.det(R_BS2).min()), 1.0, rel_tol=1e-9)
