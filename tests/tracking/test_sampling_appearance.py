"""IK sampling tracker with the appearance term λ2·E_app of Eq. (5.36) in the annealer's energy."""

import pytest
import torch

from posenet_hybrid.body.mesh import BodyMesh
from posenet_hybrid.data.procedural import procedural_motion
from posenet_hybrid.data.synth import make_sequence
from posenet_hybrid.errors import ConfigError, PosenetWarning
from posenet_hybrid.tracking.registry import make_tracker
from posenet_hybrid.tracking.sampling import IKSamplingTracker, IKSTConfig

SMALL = {"n_particles": 12, "n_layers": 2, "samples": 120, "appearance_samples": 120}


@pytest.fixture(scope="module")
def seq():
    return make_sequence(procedural_motion("walking", 0.2), suite="outdoor", seed=2, images=True)


def test_default_uses_appearance_where_images_exist(seq):
    assert IKSTConfig().appearance_weight > 0                  # the best measured (RESULTS.md)
    small = {k: v for k, v in SMALL.items() if k != "appearance_weight"}
    trk = make_tracker("ikst", seq, small)
    assert trk.uses_images
    trk.track(seq, frames=2, progress=False)
    assert trk.appearance is not None and trk._app_on
    plain = make_sequence(procedural_motion("walking", 0.1), suite="outdoor", seed=2)  # no images
    trk = make_tracker("ikst", plain, small)
    with pytest.warns(PosenetWarning, match="no colour images"):
        res = trk.track(plain, frames=2, progress=False)
    assert bool(torch.isfinite(res.poses).all()) and trk.appearance is None


def test_without_images_a_warning_and_silhouettes_only():
    seq = make_sequence(procedural_motion("walking", 0.1), suite="outdoor", seed=2)
    trk = make_tracker("ikst", seq, {**SMALL, "appearance_weight": 1.0})
    with pytest.warns(PosenetWarning, match="no colour images"):
        res = trk.track(seq, frames=2, progress=False)
    ref = make_tracker("ikst", seq, {**SMALL, "appearance_weight": 0.0}).track(seq, frames=2,
                                                                              progress=False)
    assert trk.appearance is None and torch.equal(res.poses, ref.poses)
    for bad in ({"appearance_weight": -1.0}, {"appearance_sigma": 0.0}, {"appearance_samples": 0}):
        with pytest.raises(ConfigError):
            IKSTConfig(**bad)


@pytest.mark.parametrize("method", ["ikst", "video-global", "global-sensor-cost"])
def test_energy_is_silhouette_plus_weighted_appearance(seq, method):
    w = 2.5
    trk = make_tracker(method, seq, {**SMALL, "appearance_weight": w})
    assert trk.uses_images
    res = trk.track(seq, frames=3, progress=False)
    assert bool(torch.isfinite(res.poses).all())
    app = trk.appearance
    assert app is not None and trk._app_on
    # the part colours come from the start frame at the start pose
    assert torch.equal(app.part_colours, type(app)(
        trk.body, trk.cameras, seq.images[0], seq.ground_truth.poses[0].float(),
        n_samples=SMALL["appearance_samples"], sigma=trk.cfg.appearance_sigma,
        chromaticity=True, seed=trk.cfg.seed).part_colours)
    x = seq.ground_truth.poses[1:3].double() + 0.02
    with torch.no_grad():
        e = trk.image_energy(x)
        sil, a = trk.cost(x.float()).double(), app(x.float()).double()
    torch.testing.assert_close(e, sil + w * a)
    assert float(a.min()) > 0                  # the term is really there


def test_appearance_changes_the_search(seq):
    """Same seed, weight 0 vs 5: the energies differ, so the estimates do."""
    runs = [make_tracker("ikst", seq, {**SMALL, "appearance_weight": w}).track(
        seq, frames=3, progress=False).poses for w in (0.0, 5.0)]
    assert float((runs[0][1:] - runs[1][1:]).abs().max()) > 1e-6


def test_frame_without_images_uses_silhouettes_only(seq):
    trk = IKSamplingTracker(BodyMesh(seq.skeleton), seq.cameras, seq.rig,
                            IKSTConfig(**SMALL, appearance_weight=1.0))
    trk.reset(seq.observed(), seq.ground_truth.poses[0])
    obs = seq.observed().observation(1, images=False)
    trk.step(1, obs)
    assert not trk._app_on
    x = seq.ground_truth.poses[1:2].double()
    torch.testing.assert_close(trk.image_energy(x), trk.cost(x.float()).double())


def test_float64_cameras_with_a_float32_body(seq):
    # A prepared (body-fitted) recording carries float64 cameras beside the float32 mesh: the
    # reference colours are read in the cameras' dtype (this raised a dtype error in the einsum).
    import dataclasses

    dbl = dataclasses.replace(seq.observed(), cameras=seq.cameras.double())
    assert dbl.cameras.K.dtype == torch.float64 and dbl.body().vertices.dtype == torch.float32
    trk = make_tracker("ikst", dbl, {**SMALL, "appearance_weight": 0.3})
    res = trk.track(dbl, frames=2, progress=False)
    assert trk.appearance is not None and bool(torch.isfinite(res.poses).all())
    x = seq.start_pose[None]
    assert torch.allclose(trk.appearance(x), trk.appearance.reference(x), atol=1e-6)
