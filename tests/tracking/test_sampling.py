"""IK sampling tracker: particles satisfy the sensors; beats the video-only global tracker outdoors."""

import pytest
import torch

from posenet_hybrid.body.mesh import BodyMesh
from posenet_hybrid.data.procedural import procedural_motion
from posenet_hybrid.data.synth import make_sequence
from posenet_hybrid.errors import ConfigError
from posenet_hybrid.evaluation.report import evaluate_sequence
from posenet_hybrid.tracking.registry import make_tracker
from posenet_hybrid.tracking.sampling import IKSamplingTracker, IKSTConfig


@pytest.fixture(scope="module")
def seq():
    return make_sequence(procedural_motion("walking", 0.4), suite="outdoor", seed=2)


# P (ikst) against G (video-global) with the same small particle budget. One run of a particle
# filter is chaotic: another CPU's float rounding (or thread count) gives another run, so single
# runs with a margin of a few percent flip between machines. Each comparison below runs several
# seeds and tests statistics whose spread was measured (seeds 0-7, OMP_NUM_THREADS=1 and 2):
# arm circles, 40 frames, 20 particles x 3 layers, 150 samples: validation d_quat P 7.93 ± 0.20°,
# G 14.72 ± 0.58°, per-seed G - P 6.78 ± 0.57° (min 6.0°).
P_VS_G = {"n_particles": 20, "n_layers": 3, "samples": 150}


def validation_errors(sequence, seeds, frames):
    """Per-seed mean validation-sensor error (d_quat, degrees) of P and of G, as ``(S,)`` tensors."""
    out = {"ikst": [], "video-global": []}
    for s in seeds:
        for name, errs in out.items():
            res = make_tracker(name, sequence, {**P_VS_G, "seed": s}).track(sequence, frames=frames,
                                                                              progress=False)
            assert torch.isfinite(res.poses).all()
            errs.append(evaluate_sequence(sequence, res.poses)["validation_mean_deg"])
    return torch.tensor(out["ikst"]), torch.tensor(out["video-global"])


def test_ikst_beats_video_global_on_validation_sensors():
    arms = make_sequence(procedural_motion("arm_circles", 1.1), suite="outdoor", seed=2)
    p, g = validation_errors(arms, seeds=range(3), frames=40)
    msg = f"validation d_quat per seed (deg): P {p.tolist()}, G {g.tolist()}"
    # measured G - P 6.78 ± 0.57° per seed: 4° is ~8 standard errors of the 3-seed mean below it,
    # and still more than a quarter of G's error
    assert float((g - p).mean()) > 4.0, msg
    assert bool((p < g).all()), msg  # every seed: the smallest measured gap is > 10 sd


def test_particles_live_on_the_sensor_manifold(seq):
    trk = IKSamplingTracker(BodyMesh(seq.skeleton), seq.cameras, seq.rig,
                            IKSTConfig(n_particles=20, n_layers=2, samples=200, noise="none"))
    trk.track(seq, frames=2, progress=False)
    # without sensor noise, the manifold map reproduces the measured sensor orientations
    q = seq.imu.quats[1].double()
    xa = trk.manifold.g(seq.ground_truth.poses[1:2].double().expand(5, -1))
    x = trk.manifold.sample_manifold(xa, q, model="none", generator=torch.Generator())
    from posenet_hybrid.body.kinematics import KinematicChain
    from posenet_hybrid.geometry import distances
    from posenet_hybrid.sensors.imu import sensor_orientations

    chain = KinematicChain(seq.skeleton, torch.float64)
    R = sensor_orientations(chain, x, trk.imu_rig.bone_index(seq.skeleton), trk.manifold.R_BS)
    from posenet_hybrid.geometry import quaternion

    err = distances.geodesic(R, quaternion.to_matrix(q).expand_as(R))
    assert err.max() < 1e-5


def test_config_errors():
    with pytest.raises(ConfigError):
        IKSTConfig(noise="uniform")
    with pytest.raises(ConfigError, match="bogus"):
        IKSTConfig.from_dict({"bogus": 1})


def test_video_global_keeps_up_with_a_walking_person():
    """G diffuses its particles by at least DIFFUSION_FLOORS per frame: a smooth track that lags
    the person has a collapsed prediction variance, and with the earlier 3e-4 floor G fell behind
    a person walking 3 cm/frame (measured: root 13–27 cm behind after 15 frames, seeds 0–2,
    against 1–3.4 cm with the floor)."""
    from posenet_hybrid.body.kinematics import KinematicChain
    from posenet_hybrid.data.procedural import procedural_motion
    from posenet_hybrid.data.synth import make_sequence
    from posenet_hybrid.tracking.registry import make_tracker

    seq = make_sequence(procedural_motion("walking", seconds=1.0), "indoor", seed=0, frames=16)
    chain = KinematicChain(seq.skeleton, torch.float64)
    truth = chain.joint_positions(seq.ground_truth.poses.double())[-1, 0]

    def lag(floor, seed):
        cfg = {"n_particles": 100, "n_layers": 8, "seed": seed, "appearance_weight": 0,
               "diffusion_floor": floor}
        r = make_tracker("video-global", seq, cfg).track(seq, progress=False)
        return float((chain.joint_positions(r.poses)[-1, 0] - truth).norm())

    assert max(lag(None, s) for s in range(3)) < 0.08
    assert sum(lag([3e-4] * 3, s) for s in range(3)) / 3 > 0.08      # the collapse it prevents


def test_diffusion_floor_setting():
    from posenet_hybrid.tracking.sampling import DIFFUSION_FLOORS, IKSTConfig

    f = IKSTConfig(method="video-global").floor(31)
    assert f.shape == (31,) and f[:3].eq(DIFFUSION_FLOORS["video-global"][0]).all()
    assert f[3:6].eq(DIFFUSION_FLOORS["video-global"][1]).all() and f[6:].eq(0.03).all()
    assert IKSTConfig(diffusion_floor=[0.1, 0.2, 0.3]).floor(8).tolist() == [0.1] * 3 + [0.2] * 3 + [0.3] * 2
    for bad in ([0.1, 0.2], [0.1, -1, 0.2]):
        with pytest.raises(ConfigError, match="diffusion_floor"):
            IKSTConfig(diffusion_floor=bad)
