"""Error measures of single-photo pose estimates (``scripts/eval_detector.py``), numpy.

- :func:`pck`: share of joints within ``α`` torso diameters of the truth (2D, PCK);
- :func:`torso_diameter`: the 2D distance from the left shoulder to the right hip (the
  usual PCK normaliser);
- :func:`centred_errors_mm`: per-joint 3D errors after subtracting each set's hip midpoint;
- :func:`procrustes_errors_mm`: per-joint 3D errors after the best similarity transform
  (rotation, uniform scale, translation; Umeyama 1991) of the estimate onto the truth.
"""

from __future__ import annotations

import numpy as np

from ..errors import ShapeError


def torso_diameter(gt2d, names) -> np.ndarray:
    """``(...)`` pixels: ``‖left_shoulder − right_hip‖`` of ``(..., J, 2)`` joints named ``names``."""
    g = np.asarray(gt2d, dtype=np.float64)
    n = list(names)
    return np.linalg.norm(g[..., n.index("left_shoulder"), :] - g[..., n.index("right_hip"), :], axis=-1)


def pck(pred, gt, scale, alpha: float = 0.2) -> np.ndarray:
    """``(..., J)`` bool: ``‖pred − gt‖ ≤ α · scale`` (a non-finite prediction is a miss).

    Args:
        pred, gt: ``(..., J, 2)`` pixels.
        scale: ``(...)`` normaliser per image (e.g. :func:`torso_diameter`).
    """
    p, g = np.asarray(pred, dtype=np.float64), np.asarray(gt, dtype=np.float64)
    if p.shape != g.shape or p.shape[-1] != 2:
        raise ShapeError(f"pred and gt must both be (..., J, 2), got {p.shape} and {g.shape}")
    d = np.linalg.norm(p - g, axis=-1)
    return np.isfinite(d) & (d <= alpha * np.asarray(scale, dtype=np.float64)[..., None])


def _check3(est, gt):
    e, g = np.asarray(est, dtype=np.float64), np.asarray(gt, dtype=np.float64)
    if e.shape != g.shape or e.ndim != 2 or e.shape[-1] != 3:
        raise ShapeError(f"est and gt must both be (J, 3), got {e.shape} and {g.shape}")
    return e, g


def centred_errors_mm(est, gt, centre_index) -> np.ndarray:
    """``(J,)`` mm: ``‖(est − est_c) − (gt − gt_c)‖`` with ``_c`` the mean of the joints
    ``centre_index`` (e.g. both hips) of each set; ``(J, 3)`` inputs in metres, the same axes."""
    e, g = _check3(est, gt)
    c = list(centre_index)
    return 1000.0 * np.linalg.norm((e - e[c].mean(0)) - (g - g[c].mean(0)), axis=-1)


def similarity_align(est, gt) -> np.ndarray:
    """``est`` ``(J, 3)`` moved by the similarity ``s R x + t`` minimising ``Σ ‖s R e_j + t − g_j‖²``
    (Umeyama 1991: SVD of the centred cross-covariance, ``det R = +1``)."""
    e, g = _check3(est, gt)
    me, mg = e.mean(0), g.mean(0)
    E, G = e - me, g - mg
    U, S, Vt = np.linalg.svd(G.T @ E)
    d = np.sign(np.linalg.det(U @ Vt)) or 1.0
    D = np.diag([1.0, 1.0, d])
    R = U @ D @ Vt
    var = (E ** 2).sum()
    s = float(np.trace(np.diag(S) @ D) / var) if var > 0 else 1.0
    return s * E @ R.T + mg


def procrustes_errors_mm(est, gt) -> np.ndarray:
    """``(J,)`` mm per joint after :func:`similarity_align` of ``est`` onto ``gt`` (metres)."""
    e, g = _check3(est, gt)
    return 1000.0 * np.linalg.norm(similarity_align(e, g) - g, axis=-1)
