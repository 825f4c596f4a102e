"""The compiled ops give the same bits on 1 and on 2 torch threads.

The kernels split their batches with ``at::parallel_for`` (OpenMP, torch's own runtime: see
``posenet_hybrid/_ext``); every particle, block or hypothesis is computed by one thread, so
the split must not change a single bit. Batches here are large enough to be split.
"""

import contextlib

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from posenet_hybrid.body.kinematics import KinematicChain
from posenet_hybrid.body.presets import thesis31
from posenet_hybrid.sensors.imu import IMURig
from posenet_hybrid.sensors.vmf import VonMisesFisher, perturb_quaternions
from posenet_hybrid.tracking.manifold import ManifoldMap


@contextlib.contextmanager
def threads(n):
    old = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(old)


def on_1_and_2_threads(f):
    with threads(1):
        a = f()
    with threads(2):
        b = f()
    return a, b


def same(a, b):
    if isinstance(a, (tuple, list)):
        return all(same(x, y) for x, y in zip(a, b, strict=True))
    return torch.equal(a, b)


@pytest.fixture(scope="module", autouse=True)
def kernels(compiled_op):
    return {k: compiled_op(k) for k in ("kinematics", "vmf", "manifold")}


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_fk_and_retract(dtype):
    sk = thesis31()
    chain = KinematicChain(sk, dtype)
    g = torch.Generator().manual_seed(0)
    lo, hi = (v.to(dtype) for v in sk.limits(dtype))
    x = lo + (hi - lo) * torch.rand(3000, sk.pose_dim, generator=g, dtype=dtype)
    x[:, :6] = torch.randn(3000, 6, generator=g, dtype=dtype)
    dx = 0.1 * torch.randn(3000, sk.pose_dim, generator=g, dtype=dtype)

    def run():
        st = chain.state(x)
        return st.R, st.positions, st.axes, chain.retract(x, dx)

    a, b = on_1_and_2_threads(run)
    assert same(a, b)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_vmf_sampling_and_perturbation(dtype):
    mu = torch.tensor([1.0, 0, 0, 0], dtype=dtype)
    q = torch.from_numpy(Rotation.random(20000, random_state=1).as_quat()[:, [3, 0, 1, 2]]).to(dtype)

    def run():
        s = VonMisesFisher(mu, 1000.0).sample((100000,), generator=torch.Generator().manual_seed(2))
        return s, perturb_quaternions(q, 300.0, torch.Generator().manual_seed(3))

    a, b = on_1_and_2_threads(run)
    assert same(a, b)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_g_inv(dtype):
    sk, rig = thesis31(), IMURig.thesis_outdoor()
    mm = ManifoldMap(sk, rig, dtype=dtype)
    g = torch.Generator().manual_seed(4)
    B = 2000
    xa = 0.5 * torch.randn(B, mm.active_dim, generator=g, dtype=dtype)
    quats = Rotation.random(B * mm.n_sensors, random_state=5).as_quat()[:, [3, 0, 1, 2]]
    q = torch.from_numpy(np.ascontiguousarray(quats)).to(dtype).reshape(B, mm.n_sensors, 4)
    ref = 0.3 * torch.randn(B, sk.pose_dim, generator=g, dtype=dtype)
    a, b = on_1_and_2_threads(lambda: mm.g_inv(xa, q, reference=ref, return_valid=True))
    assert same(a, b)
