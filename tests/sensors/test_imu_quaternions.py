"""IMU quaternions are validated where they enter: IMUData construction and IMUData.load (issue #9).

Contract of posenet_hybrid.sensors.imu: NaN rows (all four components) are dropouts;
zero, infinite or partly NaN quaternions are errors; norms off by more than 1e-3 are
renormalised with a PosenetWarning.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from posenet_hybrid.errors import FormatError, PosenetWarning, ShapeError
from posenet_hybrid.sensors.imu import IMUData


def stream(T=6, S=3, seed=0):
    q = Rotation.random(T * S, random_state=seed).as_quat()[:, [3, 0, 1, 2]].reshape(T, S, 4)
    a = np.zeros((T, S, 3)) + [0.0, 0.0, 9.81]
    return torch.from_numpy(q), torch.from_numpy(a), ("back", "left_shin", "right_shin")


def test_valid_stream_with_dropouts_is_kept_bit_identical():
    q, a, names = stream()
    q[2, 1] = float("nan")
    a[2, 1] = float("nan")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        imu = IMUData(q.clone(), a, 40.0, names)
    assert torch.equal(torch.isnan(imu.quats), torch.isnan(q))
    assert torch.equal(torch.nan_to_num(imu.quats), torch.nan_to_num(q))
    assert imu.n_dropped == 1
    sub = imu.select(["right_shin", "back"])  # re-construction changes nothing
    assert torch.equal(sub.quats[:, 1], imu.quats[:, 0])


@pytest.mark.parametrize("row, word", [([0.0, 0.0, 0.0, 0.0], "zero-length"),
                                       ([np.nan, 0.5, 0.5, 0.5], "non-finite"),
                                       ([np.inf, 0.0, 0.0, 0.0], "non-finite")])
def test_construction_rejects_bad_quaternions(row, word):
    q, a, names = stream()
    q[4, 2] = torch.tensor(row, dtype=torch.float64)
    with pytest.raises(ShapeError) as e:
        IMUData(q, a, 40.0, names)
    msg = str(e.value)
    assert word in msg and "IMUData.quats" in msg and "frame 4" in msg and "right_shin" in msg


def test_construction_renormalises_with_warning():
    q, a, names = stream(seed=1)
    with pytest.warns(PosenetWarning, match="renormalised"):
        imu = IMUData(q * 1.1, a, 40.0, names)
    ref = Rotation.from_quat(q.numpy().reshape(-1, 4)[:, [1, 2, 3, 0]]).as_matrix()
    np.testing.assert_allclose(imu.matrices().numpy().reshape(-1, 3, 3), ref, atol=1e-13)
    np.testing.assert_allclose(imu.quats.norm(dim=-1).numpy(), 1.0, atol=1e-15)


def test_load_names_the_file_and_warns(tmp_path):
    q, a, names = stream(seed=2)
    arrays = {"quats": q.numpy() * 0.9, "accel": a.numpy(), "names": np.array(names),
              "fps": np.array(60.0)}
    path = tmp_path / "imu.npz"
    np.savez(path, **arrays)
    with pytest.warns(PosenetWarning, match="imu.npz"):
        imu = IMUData.load(path)
    np.testing.assert_allclose(imu.quats.norm(dim=-1).numpy(), 1.0, atol=1e-15)
    arrays["quats"][1, 0] = 0.0
    np.savez(path, **arrays)
    with pytest.raises(FormatError) as e:
        IMUData.load(path)
    assert "imu.npz" in str(e.value) and "frame 1" in str(e.value) and "'back'" in str(e.value)
    arrays["quats"] = arrays["quats"].astype(np.int64)
    np.savez(path, **arrays)
    with pytest.raises(FormatError, match="quats"):
        IMUData.load(path)
    arrays = {**arrays, "quats": q.numpy(), "fps": np.array(["fast"])}
    np.savez(path, **arrays)
    with pytest.raises(FormatError, match="fps"):
        IMUData.load(path)


def test_offsets_need_a_first_frame_sample():
    import pytest
    import torch

    from posenet_hybrid.errors import ShapeError
    from posenet_hybrid.sensors.imu import estimate_offsets

    q = torch.tensor([[1.0, 0, 0, 0], [float("nan")] * 4, [1.0, 0, 0, 0]])
    with pytest.raises(ShapeError, match=r"\[1\]"):
        estimate_offsets(q, torch.eye(3).expand(3, 3, 3))
    R = estimate_offsets(q[[0, 2]], torch.eye(3).expand(2, 3, 3))
    assert torch.allclose(R, torch.eye(3).expand(2, 3, 3))
