"""The start of a local-tracker frame: the motion prediction, the IMU fit and the kernel schedule."""

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from posenet_hybrid.body.kinematics import KinematicChain
from posenet_hybrid.body.mesh import BodyMesh
from posenet_hybrid.data.procedural import procedural_motion
from posenet_hybrid.data.synth import make_sequence
from posenet_hybrid.errors import ConfigError
from posenet_hybrid.geometry import quaternion
from posenet_hybrid.tracking.local import LHTConfig, LocalHybridTracker

FAST = dict(samples=1500, per_camera=60)


@pytest.fixture(scope="module")
def seq():
    return make_sequence(procedural_motion("walking", 0.5), suite="indoor", seed=2)


def _tracker(seq, **kw):
    return LocalHybridTracker(BodyMesh(seq.skeleton), seq.cameras, seq.rig, LHTConfig(**{**FAST, **kw}))


def test_kernel_scales_are_geometric_then_final():
    cfg = LHTConfig(icp_rounds=5, kernel_scale_start_m=0.2, kernel_scale_m=0.05, kernel_anneal_rounds=2)
    np.testing.assert_allclose(cfg.kernel_scales(), [0.2, 0.1, 0.05, 0.05, 0.05], rtol=1e-12)
    # never more anneal rounds than icp_rounds - 1: the last round has the final scale
    cfg = LHTConfig(icp_rounds=3, kernel_scale_start_m=0.45, kernel_scale_m=0.05, kernel_anneal_rounds=9)
    np.testing.assert_allclose(cfg.kernel_scales(), np.geomspace(0.45, 0.05, 3), rtol=1e-12)
    for off in (dict(kernel_scale_start_m=0.0), dict(kernel_scale_start_m=0.03),
                dict(kernel_anneal_rounds=0)):
        assert LHTConfig(icp_rounds=4, kernel_scale_m=0.05, **off).kernel_scales() == [0.05] * 4
    assert LHTConfig(icp_rounds=1).kernel_scales() == [LHTConfig().kernel_scale_m]


@pytest.mark.parametrize("bad", [dict(sensor_prior=-1.0), dict(sensor_fit_iterations=0),
                                 dict(sensor_fit_min_deg=-5.0),
                                 dict(kernel_scale_m=0.0), dict(kernel_scale_start_m=-0.1),
                                 dict(kernel_anneal_rounds=-1)])
def test_start_settings_errors(bad):
    with pytest.raises(ConfigError):
        LHTConfig(**bad)


def test_kernel_scale_enters_weights_and_energy(seq):
    """E_video at scale s is the mean of d²/(d² + s²) (Eq. 4.3–4.7), by hand from the residuals."""
    trk = _tracker(seq)
    trk.reset(seq, seq.ground_truth.poses[:1].double())
    trk.matcher.set_masks(seq.silhouettes[3])
    x = seq.ground_truth.poses[1:2].double()
    corr = trk.correspondences(x)
    e = trk._video_terms(x, *corr)
    d2, valid = e.square().sum(-1), corr[3]
    for s in (0.05, 0.15):
        want = (valid * d2 / (d2 + s * s)).sum() / valid.sum()
        Ev, _ = trk.energy_terms(x, corr, None, None, scale=s)
        torch.testing.assert_close(Ev[0], want)
    Ev_default, _ = trk.energy_terms(x, corr, None, None)
    torch.testing.assert_close(Ev_default, trk.energy_terms(x, corr, None, None, scale=0.05)[0])


def test_start_of_frame_extrapolates_the_tracked_motion_not_the_start(seq):
    trk = _tracker(seq)
    x0 = seq.ground_truth.poses[:1].double()
    trk.reset(seq, x0)
    assert torch.equal(trk.start_of_frame(), trk.x)          # nothing tracked yet
    # tracked frames moving the root by a constant 8 cm a frame along x (pure translation)
    step = torch.zeros(1, 31, dtype=torch.float64)
    step[0, 0] = 0.08
    x1 = x0 + 0.3                                           # a large start-up correction
    x1[:, 3:6] = x0[:, 3:6]                                  # (no rotation: the twist's v is the move)
    trk.history.append(x1)
    trk.x = x1
    assert torch.equal(trk.start_of_frame(), x1)             # one tracked frame: held, not x1 + 0.3
    for k in range(2, 5):
        trk.x = x1 + (k - 1) * step
        trk.history.append(trk.x)
    want = x1 + 4 * step                                      # constant velocity, by hand
    torch.testing.assert_close(trk.start_of_frame(), want, atol=1e-9, rtol=0)
    # a caller that replaced the estimate (the hybrid's recovery) is extrapolated from
    trk.x = x1 + 2.5 * step
    got = trk.start_of_frame()
    assert float(got[0, 0]) < float(want[0, 0]) - 0.05
    trk.cfg.motion_prediction = False
    assert torch.equal(trk.start_of_frame(), trk.x)


def test_fit_to_sensors_moves_the_joints_to_the_measured_orientations(seq):
    """From frame 0's truth, the fit to a hand turned 50° lands on the measured orientation
    (geodesic angle by scipy), the root held, and the joints that move no fitted sensor kept."""
    trk = _tracker(seq, sensor_prior=0.01, sensor_fit_iterations=8)
    x = seq.ground_truth.poses[:1].double()
    trk.reset(seq, x)
    R_meas = trk._sensor_terms(x, quaternion.to_matrix(seq.imu.quats[0].double()),
                               with_orientations=True)[1][0].clone()
    s = 2                                                    # a hand sensor of thesis_indoor
    turn = torch.tensor(Rotation.from_rotvec([0.0, 0.0, np.radians(50.0)]).as_matrix())
    R_meas[s] = turn @ R_meas[s]
    ok = torch.zeros(len(R_meas), dtype=torch.bool)
    ok[s] = True
    y = trk.fit_to_sensors(x, R_meas, ok)
    R_fit = trk._sensor_terms(y, R_meas, with_orientations=True)[1][0]

    def angle(a, b):
        rel = Rotation.from_matrix(a.numpy()).inv() * Rotation.from_matrix(b.numpy())
        return np.degrees(rel.magnitude())

    assert angle(R_fit[s], R_meas[s]) < 5.0 < 45.0 < angle(
        trk._sensor_terms(x, R_meas, with_orientations=True)[1][0][s], R_meas[s])
    assert torch.equal(y[:, :6], x[:, :6])                   # the root is held
    # the joint angles that move the hand, by brute force: perturb each and look at its rotation
    R_hand = trk.chain.bone_rotations(x)[0, trk.sensor_bones[s]]
    free = torch.zeros(x.shape[1] - 6, dtype=torch.bool)
    for i in range(len(free)):
        xi = x.clone()
        xi[0, 6 + i] += 0.1
        free[i] = (trk.chain.bone_rotations(xi)[0, trk.sensor_bones[s]] - R_hand).abs().max() > 1e-9
    assert 3 <= int(free.sum()) < len(free) - 10
    torch.testing.assert_close(y[0, 6:][~free], x[0, 6:][~free], atol=1e-12, rtol=0)
    assert (y[0, 6:][free] - x[0, 6:][free]).abs().max() > 0.1
    lo, hi = seq.skeleton.limits(torch.float64)
    assert (y[0] >= lo - 1e-12).all() and (y[0] <= hi + 1e-12).all()
    # a sensor within sensor_fit_min_deg of its measurement is noise: nothing moves
    R_meas[s] = trk._sensor_terms(x, R_meas, with_orientations=True)[1][0][s] @ torch.tensor(
        Rotation.from_rotvec([0.0, np.radians(3.0), 0.0]).as_matrix())
    assert torch.equal(trk.fit_to_sensors(x, R_meas, ok), x)
    # the other sensors, at their measurements, are held: they stay within 1° of them
    R_x = trk._sensor_terms(x, R_meas, with_orientations=True)[1][0]
    R_meas2 = R_x.clone()
    R_meas2[s] = turn @ R_x[s]
    all_ok = torch.ones(len(R_meas), dtype=torch.bool)
    y2 = trk.fit_to_sensors(x, R_meas2, all_ok)
    R_y2 = trk._sensor_terms(y2, R_meas2, with_orientations=True)[1][0]
    others = [k for k in range(len(R_meas)) if k != s]
    assert max(angle(R_y2[k], R_x[k]) for k in others) < 1.0 and angle(R_y2[s], R_meas2[s]) < 5.0


def test_the_start_of_frame_follows_a_real_jump(mocap):
    """jumping_3 of the shared CMU mocap (indoor v1, seed 108, 100 frames), one of the held-out
    files the start settings were chosen on (RESULTS.md, session 16): MPJPE 16 mm with the
    defaults, 85 mm with every frame started from the last estimate, no fit to the sensors,
    one kernel scale and 4 rounds (the tracker before)."""
    from posenet_hybrid.data.synth import read_mocap
    from posenet_hybrid.evaluation.metrics import mpjpe

    seq = make_sequence(read_mocap(mocap / "cmu38_expmap/train/jumping/jumping_3.txt"), suite="indoor",
                        seed=108, frames=100)
    chain = KinematicChain(seq.skeleton, torch.float64)
    truth = chain.joint_positions(seq.ground_truth.poses.double())
    err = {}
    for name, kw in (("defaults", {}), ("before", dict(motion_prediction=False, sensor_prior=0.0,
                                                     kernel_scale_start_m=0.0, icp_rounds=4))):
        trk = LocalHybridTracker(seq.body(), seq.cameras, seq.rig, LHTConfig(**kw))
        err[name] = float(mpjpe(chain.joint_positions(trk.track(seq, progress=False).poses), truth))
    assert err["defaults"] < 40.0 < 60.0 < err["before"], err
