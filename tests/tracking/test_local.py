"""Local hybrid tracker: autograd == analytic Jacobians on its real residuals; it tracks a sequence."""

import dataclasses

import pytest
import torch

from posenet_hybrid.body.kinematics import KinematicChain
from posenet_hybrid.body.mesh import BodyMesh
from posenet_hybrid.data.procedural import procedural_motion
from posenet_hybrid.data.synth import make_sequence
from posenet_hybrid.errors import ConfigError
from posenet_hybrid.evaluation.metrics import mpjpe
from posenet_hybrid.geometry import quaternion
from posenet_hybrid.sensors import imu as imu_mod
from posenet_hybrid.tracking.local import LHTConfig, LocalHybridTracker

FAST = dict(samples=1500, per_camera=60, icp_rounds=3, lm_iterations=3)


@pytest.fixture(scope="module")
def seq():
    return make_sequence(procedural_motion("walking", 0.35), suite="indoor", seed=1)


def _tracker(seq, **kw):
    return LocalHybridTracker(BodyMesh(seq.skeleton), seq.cameras, seq.rig, LHTConfig(**{**FAST, **kw}))


def _linearisation_inputs(seq, sensors_ok=(True,) * 5):
    """A tracker with offsets from frame 0, frame 2's masks and IMU rotations, three hypotheses
    near frame 1's truth and their correspondences."""
    trk = _tracker(seq)
    gt = seq.ground_truth.poses.double()
    R_TB0 = trk.chain.bone_rotations(gt[:1])[0, trk.sensor_bones]
    trk.R_BS = imu_mod.estimate_offsets(seq.imu.quats[0].double(), R_TB0)
    trk.matcher.set_masks(seq.silhouettes[2])
    x = torch.stack([gt[1], gt[1] + 0.01, gt[1] - 0.02])
    corr = trk.correspondences(x)
    R_meas = quaternion.to_matrix(seq.imu.quats[2].double())
    return trk, x, corr, R_meas, torch.tensor(sensors_ok)


def test_analytic_jacobian_equals_autograd_on_real_residuals(seq):
    trk, x, corr, R_meas, ok = _linearisation_inputs(seq)
    assert corr[3].sum() > 100
    trk.cfg.jacobian = "autograd"
    Ja = trk.linearize(x, corr, R_meas, ok)
    trk.cfg.jacobian = "analytic"
    Jn = trk.analytic_jacobian(x, corr, True)
    assert torch.allclose(Ja.jacobian, Jn, atol=1e-10, rtol=1e-8)
    # the default linearisation: the same residuals, and normal equations equal to JᵀWJ, JᵀWe
    # of the autograd Jacobian (compiled: summed from the twist rows without the dense J)
    lin = trk.linearize(x, corr, R_meas, ok)
    assert torch.allclose(Ja.residuals, lin.residuals)
    for a, b in zip(lin.normal_equations(), Ja.normal_equations(), strict=True):
        torch.testing.assert_close(a, b, atol=1e-9 * float(b.abs().max()), rtol=1e-8)


@pytest.mark.parametrize("sensors", ["all", "some", "none"])
def test_compiled_normal_equations_equal_the_dense_jacobians(seq, sensors, compiled_op):
    """The normal_equations ops (_ext/normal_equations.cpp) against the eager residuals and JᵀWJ,
    JᵀWe of the eager dense twist Jacobians (line Jacobian, Eq. 4.26–4.28), with unmatched slots
    and lost sensors;
    the same bits on 1 and 2 threads; the objective it returns is energy(x), bit for bit."""
    from posenet_hybrid import _ext

    ops = compiled_op("normal_equations")
    ok = {"all": (True,) * 5, "some": (True, False, True, True, False), "none": None}[sensors]
    trk, x, corr, R_meas, sok = _linearisation_inputs(seq, ok or (True,) * 5)
    sok = None if ok is None else sok
    assert not bool(corr[3].all())                     # some slots are unmatched
    old = torch.get_num_threads()
    try:
        runs = []
        for t in (1, 2):
            torch.set_num_threads(t)
            runs.append(trk.linearize(x, corr, R_meas, sok))
    finally:
        torch.set_num_threads(old)
    lin = runs[0]
    assert lin.jacobian is None
    assert all(torch.equal(a, b) for a, b in zip(lin.normal, runs[1].normal, strict=True))
    with _ext.disabled():
        ref = trk.linearize(x, corr, R_meas, sok)
    assert ref.jacobian is not None
    # the residuals (line_residuals: posed samples and p × n − m in one pass; unmatched slots 0)
    torch.testing.assert_close(lin.residuals, ref.residuals, atol=1e-13, rtol=1e-12)
    M = corr[3].shape[1]
    assert bool((lin.residuals[:, :3 * M].reshape(3, M, 3)[~corr[3]] == 0).all())
    for a, b in zip(lin.normal_equations(), ref.normal_equations(), strict=True):
        torch.testing.assert_close(a, b, atol=1e-11 * float(b.abs().max()), rtol=1e-10)
    H = lin.normal[0]
    assert torch.equal(H, H.transpose(-1, -2))
    assert torch.equal(lin.objective, trk.energy(x, corr, R_meas, sok))
    sample, n, m, valid = corr
    G = trk.chain(x)
    # float32 inputs give the float64 results to float32 precision
    e64, p64 = ops.line_residuals(G, trk.matcher.points, trk.matcher.bone_index, sample, n, m, valid)
    e32, p32 = ops.line_residuals(G.float(), trk.matcher.points.float(), trk.matcher.bone_index,
                                  sample, n.float(), m.float(), valid)
    assert e32.dtype == torch.float32
    torch.testing.assert_close(e32.double(), e64, atol=1e-5, rtol=1e-4)
    torch.testing.assert_close(p32.double(), p64, atol=1e-5, rtol=1e-4)
    # bad indices are errors, not reads out of bounds
    with pytest.raises(RuntimeError, match="sample index out of range"):
        ops.line_residuals(G, trk.matcher.points, trk.matcher.bone_index,
                           sample.clamp_min(0) + len(trk.matcher.points), n, m, valid)
    with pytest.raises(RuntimeError, match="bone index out of range"):
        ops.line_residuals(G, trk.matcher.points, trk.matcher.bone_index + G.shape[1], sample, n, m,
                           valid)


def test_tracks_a_walking_sequence_with_sensors(seq):
    trk = _tracker(seq, jacobian="analytic")
    res = trk.track(seq, frames=8, progress=False)
    chain = KinematicChain(seq.skeleton, torch.float64)
    gt = seq.ground_truth.poses[:8].double()
    err = mpjpe(chain.joint_positions(res.poses), chain.joint_positions(gt))
    hold = mpjpe(chain.joint_positions(gt[:1].expand(8, -1)), chain.joint_positions(gt))
    assert err < 30.0 and err < 0.5 * hold  # far better than standing still
    assert res.poses.shape == (8, 31) and torch.isfinite(res.poses).all()
    lo, hi = seq.skeleton.limits()
    assert (res.poses[:, 6:] >= lo[6:] - 1e-9).all() and (res.poses[:, 6:] <= hi[6:] + 1e-9).all()


def test_missing_silhouettes_and_sensor_dropout(seq):
    trk = _tracker(seq, jacobian="analytic")

    sil = seq.silhouettes.clone()
    sil[2] = False
    imu = type(seq.imu)(seq.imu.quats.clone(), seq.imu.accel, seq.imu.fps, seq.imu.names,
                        seq.imu.R_BS_true, seq.imu.truth)
    imu.quats[1:, 0] = float("nan")  # one sensor lost after frame 0
    broken = dataclasses.replace(seq, silhouettes=sil, imu=imu)
    res = trk.track(broken, frames=4, progress=False)
    assert res.flagged.tolist() == [False, False, True, False]
    assert torch.equal(res.poses[2], res.poses[1])  # prediction kept
    assert torch.isfinite(res.poses).all()


def test_config_errors(tmp_path):
    with pytest.raises(ConfigError):
        LHTConfig(jacobian="numeric")
    p = tmp_path / "c.yaml"
    p.write_text("lht:\n  lambda_sensor: 0.5\n  bogus: 1\n")
    with pytest.raises(ConfigError, match="bogus"):
        LHTConfig.from_yaml(p)
