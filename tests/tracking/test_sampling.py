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


def test_ikst_beats_video_global_on_validation_sensors(seq):
    small = {"n_particles": 60, "n_layers": 6, "samples": 300}
    res_p = make_tracker("ikst", seq, small).track(seq, frames=8, progress=False)
    res_g = make_tracker("video-global", seq, small).track(seq, frames=8, progress=False)
    mp = evaluate_sequence(seq, res_p.poses)
    mg = evaluate_sequence(seq, res_g.poses)
    assert torch.isfinite(res_p.poses).all() and torch.isfinite(res_g.poses).all()
    assert mp["validation_mean_deg"] < mg["validation_mean_deg"]
    assert mp["mpjpe_mm"] < mg["mpjpe_mm"]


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
