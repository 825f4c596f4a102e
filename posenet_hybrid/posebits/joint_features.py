"""2D-joint features of the posebit classifiers (issue 15 item 6), beside the spatial-pyramid HOG.

The estimator sees the person's 15 2D joints (:data:`~.estimate.DETECTOR_JOINTS`) anyway
(§6.7.3); their geometry tells much of what the posebits ask (a bent knee, a wrist above the
neck, a foreshortened limb pointing at the camera). The classifiers' feature is then
``[HOG, λ · joint_features(z), 1]`` (:func:`~.model.posebit_features`).

The 2D joints are **unlabelled** as far as left and right go (the thesis' Eq. 6.14 and the
default evaluation): the features must not tell the body's left arm from its right one. They
are computed on canonically ordered joints — the two arms (shoulder, elbow, wrist) ordered by
the image ``u`` of their shoulders, the two legs (hip, knee, ankle) by the ``u`` of their hips,
smaller ``u`` first — so swapping the labels of the arms or of the legs leaves them unchanged
(``labelled=True`` keeps the given labels: a diagnostic of what labels would add). The joint
types (wrist, knee, …) are used, as a HumanEva-like detector gives them.

Features of the ordered joints ``p_j`` ``(15, 2)``, in units of the 2D torso length
``s = max(‖p_neck − p_root‖, ¼ h)`` (``h``: the joints' vertical extent, the floor keeps a
torso seen end-on finite): for every pair ``j < k`` of the 15 joints the offset
``(p_k − p_j) / s`` (210 values) and the distance ``‖p_k − p_j‖ / s`` (105 values), i.e.
:data:`JOINT_FEATURE_DIM` = 315 per image. Image ``v`` grows downwards.
"""

from __future__ import annotations

import torch

from ..errors import ShapeError
from .estimate import DETECTOR_JOINTS

_J = len(DETECTOR_JOINTS)
_I = {n: i for i, n in enumerate(DETECTOR_JOINTS)}
_ARM = ("shoulder", "elbow", "wrist")
_LEG = ("hip", "knee", "ankle")
_PAIRS = torch.triu_indices(_J, _J, offset=1)  # (2, 105)
#: Length of :func:`joint_features` per image.
JOINT_FEATURE_DIM = 3 * _PAIRS.shape[1]


def _chain(side: str, parts) -> list[int]:
    return [_I[f"{side}_{p}"] for p in parts]


def canonical_sides(joints2d: torch.Tensor) -> torch.Tensor:
    """``(B, 15, 2)`` joints with the arms and the legs put in image order: the arm whose shoulder
    has the smaller ``u`` takes the ``left_*`` arm slots, likewise the legs by their hips.

    Invariant to swapping the left/right labels of the arms or of the legs (ties keep the
    given order, so exact mirror-symmetric joints stay as they are).
    """
    out = joints2d.clone()
    for parts in (_ARM, _LEG):
        left, right = _chain("left", parts), _chain("right", parts)
        swap = joints2d[:, right[0], 0] < joints2d[:, left[0], 0]  # (B,)
        s = swap[:, None, None]
        out[:, left] = torch.where(s, joints2d[:, right], joints2d[:, left])
        out[:, right] = torch.where(s, joints2d[:, left], joints2d[:, right])
    return out


def joint_features(joints2d: torch.Tensor, labelled: bool = False) -> torch.Tensor:
    """``(B, 315)`` float32 pairwise offsets and distances of the 15 detector joints in torso units.

    Args:
        joints2d: ``(B, 15, 2)`` image positions of :data:`~.estimate.DETECTOR_JOINTS` (pixels,
            ``v`` down; any scale and offset: the features are translation and scale invariant).
        labelled: use the given left/right labels (default: :func:`canonical_sides`, unlabelled).
    """
    if joints2d.dim() != 3 or joints2d.shape[1:] != (_J, 2):
        raise ShapeError(f"joints2d must be (B, {_J}, 2) in DETECTOR_JOINTS order, got "
                         f"{tuple(joints2d.shape)}")
    p = joints2d.double()
    if not labelled:
        p = canonical_sides(p)
    h = p[:, :, 1].amax(1) - p[:, :, 1].amin(1)
    torso = (p[:, _I["neck"]] - p[:, _I["root"]]).norm(dim=-1)
    s = torch.maximum(torso, 0.25 * h).clamp_min(1e-9)[:, None, None]
    d = (p[:, _PAIRS[1]] - p[:, _PAIRS[0]]) / s  # (B, 105, 2)
    return torch.cat([d.flatten(1), d.norm(dim=-1)], 1).float()


__all__ = ["JOINT_FEATURE_DIM", "canonical_sides", "joint_features"]
