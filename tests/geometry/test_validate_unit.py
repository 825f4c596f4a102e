"""quaternion.validate_unit: the one check of user-supplied (w, x, y, z) quaternions (issue #9).

References: scipy's ``Rotation.from_quat`` (which normalises) for the repaired values,
numpy norms for the warning threshold.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from posenet_hybrid.errors import FormatError, PosenetError, PosenetWarning, ShapeError
from posenet_hybrid.geometry.quaternion import validate_unit

F64 = torch.float64


def random_quats(n: int, seed: int = 0) -> np.ndarray:
    return Rotation.random(n, random_state=seed).as_quat()[:, [3, 0, 1, 2]]  # (w, x, y, z)


def scipy_unit(q: np.ndarray) -> np.ndarray:
    """scipy's normalisation of (w, x, y, z) quaternions (sign kept)."""
    out = Rotation.from_quat(q[..., [1, 2, 3, 0]]).as_quat(canonical=False)[..., [3, 0, 1, 2]]
    return out * np.sign((out * q).sum(-1, keepdims=True))


def test_unit_input_is_returned_unchanged_without_warning():
    q = torch.from_numpy(random_quats(50)).reshape(10, 5, 4)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        out = validate_unit(q, name="quats")
    assert torch.equal(out, q)
    assert torch.equal(validate_unit(out, name="quats"), out)  # idempotent


def test_small_drift_is_normalised_silently_large_drift_warns():
    q = random_quats(20, 1)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        out = validate_unit(torch.from_numpy(q * (1 + 1e-5)), name="quats").numpy()
    np.testing.assert_allclose(np.linalg.norm(out, axis=-1), 1.0, atol=1e-15)
    scale = np.linspace(0.5, 3.0, 20)[:, None]
    with pytest.warns(PosenetWarning, match=r"quats.*off by up to 2.*renormalised"):
        out = validate_unit(torch.from_numpy(q * scale), name="quats").numpy()
    np.testing.assert_allclose(out, scipy_unit(q * scale), atol=1e-15)
    assert issubclass(PosenetWarning, UserWarning)


def test_tolerance_is_respected():
    q = torch.from_numpy(random_quats(4, 2)) * 1.002
    with pytest.warns(PosenetWarning):
        validate_unit(q, name="q")                       # default tol 1e-3
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        validate_unit(q, name="q", tol=5e-3)


def test_huge_components_do_not_overflow():
    q = torch.tensor([[3e200, 4e200, 0.0, 0.0]], dtype=F64)
    with pytest.warns(PosenetWarning):
        out = validate_unit(q, name="q")
    np.testing.assert_allclose(out.numpy(), [[0.6, 0.8, 0.0, 0.0]], atol=1e-15)


@pytest.mark.parametrize("row, word", [([0.0, 0.0, 0.0, 0.0], "zero-length"),
                                       ([1e-9, 0.0, 0.0, 0.0], "zero-length"),
                                       ([np.inf, 0.0, 0.0, 0.0], "non-finite"),
                                       ([1.0, np.nan, 0.0, 0.0], "non-finite")])
def test_bad_rows_raise_shape_error_naming_field_and_row(row, word):
    q = torch.from_numpy(random_quats(6, 3)).reshape(3, 2, 4)
    q[2, 1] = torch.tensor(row, dtype=F64)
    with pytest.raises(ShapeError) as e:
        validate_unit(q, name="quats", dims=("frame", "sensor"), labels=["back", "chest"],
                      allow_nan_rows=True)
    msg = str(e.value)
    assert word in msg and "quats" in msg and "frame 2" in msg and "'chest'" in msg
    with pytest.raises(FormatError) as e:
        validate_unit(q, name="field 'quats'", path="imu.npz")
    assert "imu.npz" in str(e.value) and "index (2, 1)" in str(e.value)


def test_all_nan_rows_only_where_allowed():
    q = torch.from_numpy(random_quats(4, 4))
    q[1] = float("nan")
    with pytest.raises(ShapeError, match="non-finite"):
        validate_unit(q, name="q")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        out = validate_unit(q * 2, name="q", allow_nan_rows=True, tol=2.0)
    assert torch.isnan(out[1]).all() and torch.isfinite(out[[0, 2, 3]]).all()
    np.testing.assert_allclose(out[[0, 2, 3]].norm(dim=-1).numpy(), 1.0, atol=1e-15)


@pytest.mark.parametrize("bad", [torch.zeros(3, 3), torch.ones(2, 4, dtype=torch.int64),
                                 torch.tensor(1.0)])
def test_wrong_shape_or_dtype(bad):
    with pytest.raises(ShapeError, match="quats"):
        validate_unit(bad, name="quats")
    assert issubclass(ShapeError, PosenetError)


def test_float32_and_array_like_input():
    q = random_quats(8, 5).astype(np.float32) * np.float32(1.5)
    with pytest.warns(PosenetWarning):
        out = validate_unit(q, name="q")
    assert out.dtype == torch.float32
    np.testing.assert_allclose(out.numpy(), scipy_unit(q.astype(np.float64)), atol=1e-6)
