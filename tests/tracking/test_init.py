"""Start without the truth: locate the person from the masks, fit a version-2 start; v1 stays as given."""

import math

import pytest
import torch

from posenet_hybrid.body.kinematics import KinematicChain
from posenet_hybrid.data.procedural import procedural_motion
from posenet_hybrid.data.synth import make_sequence
from posenet_hybrid.errors import ConfigError
from posenet_hybrid.evaluation.metrics import mask_iou
from posenet_hybrid.tracking.bodyfit import FitSettings
from posenet_hybrid.tracking.init import SearchSettings, locate_person, prepare

FAST_FIT = FitSettings(samples=500, observed=120, iterations=50, lr=0.02, frames=2)
FAST_SEARCH = SearchSettings(n_particles=120, n_layers=6, samples=300)


@pytest.fixture(scope="module")
def v2():
    return make_sequence(procedural_motion("walking", 0.4), "indoor", seed=4, frames=3, version=2)


def test_locate_person(v2):
    root = v2.ground_truth.joints[0, 0]
    p = locate_person(v2.cameras, v2.silhouettes[0])
    assert float((p[:2] - root[:2]).norm()) < 0.12 and abs(float(p[2] - root[2])) < 0.2
    empty = torch.zeros_like(v2.silhouettes[0])
    with pytest.raises(ConfigError, match="camera"):
        locate_person(v2.cameras, empty)


def test_version_1_start_is_kept():
    v1 = make_sequence(procedural_motion("walking", 0.3), "indoor", seed=0, frames=2)
    p = prepare(v1)
    assert p.report["body"] == "given" and p.report["start"] == "given" and p.shape is None
    assert torch.equal(p.start_pose, v1.ground_truth.poses[0])
    assert not hasattr(p.sequence, "ground_truth")


def test_version_2_start_and_body_are_fitted(v2):
    p = prepare(v2, fit=FAST_FIT, search=FAST_SEARCH)
    assert p.report["body"] == "fit" and p.report["start"] == "search" and p.shape is not None
    assert p.sequence.skeleton.rest_positions.shape == (30, 3) and p.sequence.radius_scale is not None
    before = mask_iou(v2.body(), v2.cameras, v2.start_pose, v2.silhouettes[0])
    after = mask_iou(p.sequence.body(), v2.cameras, p.start_pose, v2.silhouettes[0])
    assert float(after.nanmean()) > float(before.nanmean()) + 0.1
    j_true = v2.ground_truth.joints[0]
    err = lambda sk, x: float((KinematicChain(sk, torch.float64).joint_positions(x[None])[0] - j_true)
                              .norm(dim=-1).mean())
    assert err(p.sequence.skeleton, p.start_pose) < err(v2.skeleton, v2.start_pose)
    assert torch.isfinite(p.start_pose).all() and math.isfinite(p.report["seconds"])
    assert p.report["shape_frames"] == 2 and not p.report["robust_fit"]   # exact masks: `frames`


def test_noisy_masks_fit_the_shape_on_more_frames(v2):
    import dataclasses

    p = prepare(v2, fit=dataclasses.replace(FAST_FIT, robust="on", robust_frames=3, iterations=10),
                search=FAST_SEARCH)
    assert p.report["shape_frames"] == 3 and p.report["robust_fit"]


def test_bad_modes(v2):
    with pytest.raises(ConfigError):
        prepare(v2, body="guess")
    import dataclasses

    with pytest.raises(ConfigError, match="start pose"):
        prepare(dataclasses.replace(v2.observed(), start_pose=None), start="refine")


def test_prepare_leaves_its_inputs_alone_and_repeats_itself(v2):
    """prepare and the trackers do not convert the caller's cameras in place (Module.double() and
    .to() do): a second prepare on the same sequence gives the same start and offsets bit for bit,
    and the cameras stay float32, so the trackers run on what the user handed in."""
    from posenet_hybrid.tracking.registry import make_tracker

    dtype = v2.cameras.K.dtype
    runs = [prepare(v2, fit=FAST_FIT, search=FAST_SEARCH) for _ in range(2)]
    assert v2.cameras.K.dtype == dtype == runs[0].sequence.cameras.K.dtype
    assert torch.equal(runs[0].start_pose, runs[1].start_pose)
    assert torch.equal(runs[0].sequence.sensor_offsets, runs[1].sequence.sensor_offsets)
    make_tracker("lht", runs[0].sequence)
    assert runs[0].sequence.cameras.K.dtype == dtype and v2.cameras.K.dtype == dtype
