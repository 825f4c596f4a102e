"""GS and RS baselines (§5.5): the sensor penalty, the 10° acceptance, rejection sampling, the trackers."""

import math

import pytest
import torch
from scipy.spatial.transform import Rotation

from posenet_hybrid.body.kinematics import KinematicChain
from posenet_hybrid.body.presets import thesis31
from posenet_hybrid.data.procedural import procedural_motion
from posenet_hybrid.data.synth import make_sequence
from posenet_hybrid.errors import ConfigError, ShapeError
from posenet_hybrid.evaluation.report import evaluate_sequence
from posenet_hybrid.sensors.imu import IMURig
from posenet_hybrid.tracking.baselines import (
    accept_within,
    global_sensor_energy,
    piecewise_sensor_penalty,
    rejection_sample,
    sensor_angle_errors,
)
from posenet_hybrid.tracking.registry import make_tracker
from posenet_hybrid.tracking.sampling import IKSTConfig


def test_piecewise_penalty_is_linear_with_slope_five_above_the_knee():
    deg = torch.tensor([0.0, 5.0, 10.0, 12.0, 30.0], dtype=torch.float64)
    f = torch.rad2deg(piecewise_sensor_penalty(torch.deg2rad(deg)))
    expected = torch.tensor([0.0, 5.0, 10.0, 10.0 + 5 * 2.0, 10.0 + 5 * 20.0], dtype=torch.float64)
    torch.testing.assert_close(f, expected)
    e = global_sensor_energy(torch.deg2rad(torch.tensor([[10.0, 30.0]], dtype=torch.float64)))
    assert float(e) == pytest.approx(math.radians((10 + 110) / 2) / math.pi)


def test_sensor_angles_match_scipy_and_ignore_dropped_sensors():
    skel = thesis31()
    chain = KinematicChain(skel, torch.float64)
    rig = IMURig.thesis_outdoor()
    bones = rig.bone_index(skel)
    S = len(bones)
    gen = torch.Generator().manual_seed(0)
    x = 0.3 * torch.randn(4, skel.pose_dim, generator=gen, dtype=torch.float64)
    R_BS = torch.from_numpy(Rotation.random(S, random_state=1).as_matrix())
    meas = torch.from_numpy(Rotation.random(S, random_state=2).as_quat(scalar_first=True))
    meas[1] = float("nan")
    theta = sensor_angle_errors(chain, x, bones, R_BS, meas)
    R_TB = chain.bone_rotations(x)[:, bones].numpy()
    for b in range(4):
        for s in range(S):
            if s == 1:
                assert theta[b, s] == 0
                continue
            pred = Rotation.from_matrix(R_TB[b, s] @ R_BS[s].numpy())
            ref = (pred.inv() * Rotation.from_quat(meas[s].numpy(), scalar_first=True)).magnitude()
            assert float(theta[b, s]) == pytest.approx(ref, abs=1e-9)
    with pytest.raises(ShapeError):
        sensor_angle_errors(chain, x, bones, R_BS, meas[:2])


def test_accept_within_needs_every_sensor():
    th = torch.deg2rad(torch.tensor([[1.0, 9.9], [1.0, 10.1], [11.0, 0.0]]))
    assert accept_within(th).tolist() == [True, False, False]


def test_rejection_sampling_draws_from_the_truncated_proposal():
    # accept |x| < 0.5 from N(0, 1): the accepted samples follow the truncated normal
    gen = torch.Generator().manual_seed(3)
    x = torch.zeros(20000, 1, dtype=torch.float64)
    out, ok, st = rejection_sample(lambda s: s + torch.randn(s.shape, generator=gen, dtype=s.dtype),
                                   lambda s: s[:, 0].abs() < 0.5, x)
    assert bool(ok.all()) and st.accepted == 20000 and not st.exhausted
    from scipy.stats import kstest, truncnorm

    assert kstest(out[:, 0].numpy(), truncnorm(-0.5, 0.5).cdf).pvalue > 1e-3
    from scipy.stats import norm

    p_acc = norm.cdf(0.5) - norm.cdf(-0.5)
    assert st.draw_acceptance == pytest.approx(p_acc, rel=0.05)


def test_rejection_budget_stops_an_impossible_constraint():
    x = torch.zeros(10, 2)
    out, ok, st = rejection_sample(lambda s: s + 1.0, lambda s: s[:, 0] < 0, x, budget_s=0.05)
    assert st.exhausted and st.accepted == 0 and not bool(ok.any()) and out.shape == (10, 2)
    with pytest.raises(ConfigError):
        rejection_sample(lambda s: s, lambda s: s[:, 0] > 0, x, budget_s=0)


@pytest.fixture(scope="module")
def seq():
    return make_sequence(procedural_motion("walking", 0.4), suite="outdoor", seed=2)


@pytest.mark.slow
def test_gs_and_rs_track_and_respect_the_sensors(seq):
    small = {"n_particles": 30, "n_layers": 3, "samples": 150, "rejection_budget_s": 5.0}
    trackers = {n: make_tracker(n, seq, small) for n in ("global-sensor-cost", "rejection")}
    res = {n: t.track(seq, frames=4, progress=False) for n, t in trackers.items()}
    for r in res.values():
        assert torch.isfinite(r.poses).all()
    rs = res["rejection"].info["rejection"]
    assert len(rs["proposed_per_frame"]) == 3 and min(rs["proposed_per_frame"]) >= 30 * 3
    assert 0 < rs["acceptance_rate"] <= 1
    assert evaluate_sequence(seq, res["global-sensor-cost"].poses)["validation_mean_deg"] < 90


def test_gs_estimates_are_closer_to_the_tracking_sensors_than_g(seq):
    """GS adds the sensor term to G's energy: its estimates agree better with the measured tracking
    sensors. One run is chaotic (a few tenths of a degree move between machines), so this compares
    the mean over seeds. Measured (4 frames, 30 particles x 3 layers, seeds 0-7, OMP_NUM_THREADS=1
    and 2): mean angle to the tracking sensors GS 6.27 ± 0.13°, G 6.96 ± 0.29°, per seed
    G - GS 0.69 ± 0.30° (min 0.32°)."""
    chain = KinematicChain(seq.skeleton, torch.float64)
    meas = seq.imu.quats.double()
    diffs = []
    for s in range(6):
        small = {"n_particles": 30, "n_layers": 3, "samples": 150, "seed": s}
        gs = make_tracker("global-sensor-cost", seq, small)
        est = {"gs": gs.track(seq, frames=4, progress=False).poses,
               "g": make_tracker("video-global", seq, small).track(seq, frames=4, progress=False).poses}
        # angles to the measured tracking sensors, with GS's sensor-to-bone offsets for both
        ang = {k: torch.stack([sensor_angle_errors(chain, x[t:t + 1].double(), gs.bones, gs.R_BS, meas[t])
                               for t in range(1, 4)]).mean() for k, x in est.items()}
        diffs.append(math.degrees(float(ang["g"] - ang["gs"])))
    # 0.2° is ~4 standard errors of the 6-seed mean (0.12°) below the measured 0.69°
    assert sum(diffs) / len(diffs) > 0.2, f"G - GS per seed (deg): {diffs}"


def test_rs_particles_satisfy_the_sensors_indoors():
    # indoor sensors (κ = 10⁴, ~1.8°): the truth is well inside the 10° tolerance
    seq = make_sequence(procedural_motion("walking", 0.2), suite="indoor", seed=1)
    small = {"n_particles": 20, "n_layers": 2, "samples": 100, "rejection_budget_s": 20.0}
    tr = make_tracker("rejection", seq, small)
    res = tr.track(seq, frames=3, progress=False)
    rs = res.info["rejection"]
    assert rs["frames_budget_exhausted"] == 0 and rs["accepted_per_frame"] == [20 * 2, 20 * 2]
    chain = KinematicChain(seq.skeleton, torch.float64)
    for t in (1, 2):
        a = sensor_angle_errors(chain, res.poses[t:t + 1].double(), tr.bones, tr.R_BS,
                                seq.imu.quats[t].double())
        assert math.degrees(float(a.max())) < 10.0   # the weighted mean of accepted particles


def test_config_rejects_unknown_method():
    with pytest.raises(ConfigError, match="method"):
        IKSTConfig(method="bogus")
