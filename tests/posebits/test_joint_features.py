"""2D-joint features of the posebit classifiers (posebits/joint_features.py)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import torch

from posenet_hybrid.errors import ShapeError
from posenet_hybrid.posebits.estimate import DETECTOR_JOINTS
from posenet_hybrid.posebits.joint_features import JOINT_FEATURE_DIM, canonical_sides, joint_features

IDX = {n: i for i, n in enumerate(DETECTOR_JOINTS)}
ARM = [(IDX[f"left_{p}"], IDX[f"right_{p}"]) for p in ("shoulder", "elbow", "wrist")]
LEG = [(IDX[f"left_{p}"], IDX[f"right_{p}"]) for p in ("hip", "knee", "ankle")]


def _joints(B=6, seed=0):
    g = torch.Generator().manual_seed(seed)
    size = torch.tensor([64.0, 128.0], dtype=torch.float64)
    return torch.rand(B, len(DETECTOR_JOINTS), 2, generator=g, dtype=torch.float64) * size


def _swap(j, pairs):
    out = j.clone()
    for a, b in pairs:
        out[:, [a, b]] = j[:, [b, a]]
    return out


def _reference(j: np.ndarray) -> np.ndarray:
    """Loops: order the arms and legs by the u of shoulder / hip, then every pair's offset and
    distance over s = max(|neck − root|, h / 4)."""
    p = j.copy()
    for pairs in (ARM, LEG):
        (a0, b0) = pairs[0]
        if p[b0, 0] < p[a0, 0]:
            for a, b in pairs:
                p[[a, b]] = p[[b, a]]
    h = p[:, 1].max() - p[:, 1].min()
    s = max(np.linalg.norm(p[IDX["neck"]] - p[IDX["root"]]), h / 4)
    offs, dist = [], []
    for a, b in itertools.combinations(range(len(p)), 2):
        d = (p[b] - p[a]) / s
        offs += [d[0], d[1]]
        dist.append(np.hypot(*d))
    return np.array(offs + dist)


def test_matches_a_loop_reference():
    j = _joints()
    F = joint_features(j)
    assert F.shape == (6, JOINT_FEATURE_DIM) and F.dtype == torch.float32
    ref = np.stack([_reference(x) for x in j.numpy()])
    np.testing.assert_allclose(F.numpy(), ref, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("pairs", [ARM, LEG, ARM + LEG])
def test_left_right_labels_are_not_read(pairs):
    j = _joints(seed=1)
    F = joint_features(j)
    assert torch.equal(joint_features(_swap(j, pairs)), F)
    # with labels the swap shows (the diagnostic mode reads them)
    lab = joint_features(j, labelled=True)
    assert not torch.allclose(joint_features(_swap(j, pairs), labelled=True), lab)


def test_translation_and_scale_invariant():
    j = _joints(seed=2)
    F = joint_features(j)
    moved = 3.5 * j + torch.tensor([100.0, -40.0], dtype=torch.float64)
    torch.testing.assert_close(joint_features(moved), F, rtol=1e-5, atol=1e-5)


def test_canonical_sides_puts_the_smaller_u_shoulder_and_hip_first():
    j = _joints(B=32, seed=3)
    c = canonical_sides(j)
    for pairs in (ARM, LEG):
        a, b = pairs[0]
        assert (c[:, a, 0] <= c[:, b, 0]).all()
        # each chain moves as a whole: the set of (shoulder, elbow, wrist) rows is kept
        swapped = c[:, a, 0] != j[:, a, 0]
        for x, y in pairs:
            assert torch.equal(torch.where(swapped[:, None], j[:, y], j[:, x]), c[:, x])


def test_end_on_torso_stays_finite():
    j = _joints(seed=4)
    j[:, IDX["neck"]] = j[:, IDX["root"]]  # torso seen end-on: the h / 4 floor
    F = joint_features(j)
    assert torch.isfinite(F).all()
    np.testing.assert_allclose(F.numpy(), np.stack([_reference(x) for x in j.numpy()]), rtol=1e-5, atol=1e-5)


def test_bad_shapes():
    with pytest.raises(ShapeError, match="DETECTOR_JOINTS"):
        joint_features(torch.zeros(2, 14, 2))
    with pytest.raises(ShapeError):
        joint_features(torch.zeros(15, 2))
