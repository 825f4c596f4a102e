"""Helper pictures (annotate.helpers): examples far from the decision boundary, a visible face."""

import numpy as np
import pytest
import torch

from posenet_hybrid.annotate.helpers import (
    MARGIN,
    MARGIN_STEPS,
    PANEL,
    candidate_poses,
    find_examples,
    render_pose,
)
from posenet_hybrid.body.kinematics import KinematicChain
from posenet_hybrid.body.presets import thesis31
from posenet_hybrid.posebits.definitions import THESIS_POOL, evaluate, features


@pytest.fixture(scope="module")
def candidates():
    skel = thesis31()
    x = candidate_poses(skel, n_random=150, seed=3)
    return skel, KinematicChain(skel, dtype=torch.float64).joint_positions(x)


def test_examples_are_the_clearest_not_borderline(candidates):
    """Each side's example clears the threshold by the largest step of MARGIN that any candidate
    of that answer clears: never a borderline pose when a clear one exists."""
    skel, J = candidates
    bits = list(THESIS_POOL)
    pairs = find_examples(bits, J, skel)
    truth, f = evaluate(bits, J, skel), features(bits, J, skel)
    wide = 0
    for k, (p, pair) in enumerate(zip(bits, pairs, strict=True)):
        gap = (f[:, k] - p.threshold).abs()
        for value, i in zip((True, False), pair, strict=True):
            assert i is not None and bool(truth[i, k]) == value, p.name
            side = gap[truth[:, k] == value]
            best = next(s for s in MARGIN_STEPS if bool((side >= s * MARGIN[p.kind]).any()))
            assert float(gap[i]) >= best * MARGIN[p.kind] - 1e-12, (p.name, value)
        wide += all(float(gap[i]) >= 0.5 * MARGIN[p.kind] for i in pair)
    assert wide >= 22  # most pairs are at least half the margin away on both sides


def _dark_columns(img, top, bottom):
    band = img[top:bottom]
    dark = (np.abs(band.astype(int) - 80).max(-1) < 30)  # the head's outline and face colour
    return np.nonzero(dark.any(0))[0]


def test_side_view_shows_where_the_person_faces():
    """The nose points forward: facing +x (towards the picture's right in the side view) the
    head's dark pixels reach further right than left; turned around, the other way."""
    skel = thesis31()
    P = skel.rest_positions.to(torch.float64)
    turned = P.clone()
    turned[:, :2] *= -1                       # the same body turned by 180° about the vertical
    w, h = PANEL
    out = []
    for joints in (P, turned):
        img = render_pose(joints, skel)
        side = img[:, w + 2:]                 # the right panel: side view from the person's right
        cols = _dark_columns(side, 40, 110)   # rows of the head (top of the figure)
        face = np.nonzero((np.abs(side[40:110].astype(int) - 235).max(-1) < 3).any(0))[0]
        out.append((cols.max() - face.mean(), face.mean() - cols.min()))  # reach right, left
    (right0, left0), (right1, left1) = out
    assert right0 > left0 + 3          # facing right: the nose sticks out on the right
    assert left1 > right1 + 3          # turned around: on the left


def test_camera_posebit_helpers_show_the_camera_view(tmp_path):
    """Camera posebits get examples among turned candidates, far from the boundary, and the
    pictures' first panel is the camera of the question (the estimator's +x camera)."""
    from posenet_hybrid.annotate.helpers import MARGIN_FACING, helper_pictures
    from posenet_hybrid.posebits.definitions import CAMERA_POOL

    bits = list(CAMERA_POOL[:3])
    folder, index = helper_pictures(bits, tmp_path, n_random=300)
    for p in bits:
        e = index[p.name]
        margin = MARGIN_FACING if p.direction == "facing" else 0.0
        assert e["yes"] and e["no"] and (folder / e["yes"]).is_file()
        assert e["yes_feature"] > p.threshold + margin and e["no_feature"] < p.threshold - margin
    facing = index["facing_camera"]
    assert facing["yes_feature"] > MARGIN_FACING and facing["no_feature"] < -MARGIN_FACING
