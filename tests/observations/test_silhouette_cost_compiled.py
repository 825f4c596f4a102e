"""The compiled SilhouetteCost path (posenet_hybrid/_ext/silhouette_cost.cpp) against the eager
torch path (the reference), and the fallback when the op cannot be built.

The first test to need the op builds it (~30-60 s once per machine, then cached under
~/.cache/posenet_hybrid/ext); every other test reuses that build.
"""

from __future__ import annotations

import warnings

import pytest
import torch

from posenet_hybrid import _ext
from posenet_hybrid.body.mesh import BodyMesh
from posenet_hybrid.data.procedural import procedural_motion
from posenet_hybrid.data.synth import make_sequence
from posenet_hybrid.errors import ConfigError, PosenetWarning
from posenet_hybrid.geometry.camera import CameraRig
from posenet_hybrid.observations import silhouette_compiled
from posenet_hybrid.observations.likelihoods import SilhouetteCost


@pytest.fixture(scope="module")
def op(compiled_op):
    """The compiled op, built once. Where a C++ compiler exists it must build."""
    return compiled_op("silhouette_cost").silhouette_terms


@pytest.fixture(scope="module")
def seq():
    """Two frames of the procedural walk, indoor suite (8 cameras, rendered LBS silhouettes)."""
    return make_sequence(procedural_motion("walking", seconds=1.0), "indoor", seed=3, frames=2)


@pytest.fixture(scope="module")
def body(seq):
    return BodyMesh(seq.skeleton)


def _cost(seq, body, C=8, dtype=torch.float64, masks=None, **kw) -> SilhouetteCost:
    rig = CameraRig.from_cameras(seq.cameras.cameras()[:C])
    m = seq.silhouettes[0][:C] if masks is None else masks
    return SilhouetteCost(body, rig, m, **kw).to(dtype)


def _poses(seq, B, scale=0.05, seed=0, dtype=torch.float64) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    x = seq.ground_truth.poses[0:1].double()
    return (x + scale * torch.randn(B, x.shape[1], generator=g, dtype=torch.float64)).to(dtype)


def _both(cost: SilhouetteCost, x: torch.Tensor):
    with torch.no_grad():
        cost.backend = "eager"
        ref = cost.terms(x)
        cost.backend = "compiled"
        got = cost.terms(x)
    return ref, got


def _assert_equal_f64(ref, got):
    # float64: the two paths differ only in the order of float64 operations (~1e-16 px), far
    # from any nearest-pixel rounding tie, so every lookup is the same
    for r, g in zip(ref, got, strict=True):
        assert r.shape == g.shape and r.dtype == g.dtype
        torch.testing.assert_close(g, r, atol=1e-10, rtol=0)


# --------------------------------------------------------------------------- equality
@pytest.mark.parametrize("B, C, kw", [
    (1, 8, {}),
    (5, 4, {"n_samples": 100}),                          # blocks of 4 samples
    (33, 8, {"block_size": 7, "levels": 3}),             # padded blocks, 3 dilation levels
    (17, 2, {"n_samples": 1000, "cell": 4, "splat": 8}),
    (6, 4, {"cell": 1, "levels": 2}),                    # 115 cells per row: 2 words per row
    (9, 3, {"n_observed": 300, "weights": (0.4, 0.6), "tau": 8.0}),
])
def test_compiled_equals_eager_float64(op, seq, body, B, C, kw):
    cost = _cost(seq, body, C, **kw)
    ref, got = _both(cost, _poses(seq, B, seed=B))
    assert float(ref[0].std()) > 0 and float(ref[1].std()) > 0       # non-trivial values
    _assert_equal_f64(ref, got)
    with torch.no_grad():
        cost.backend = "eager"
        c_ref = cost(_poses(seq, B, seed=B))
        cost.backend = "auto"
        torch.testing.assert_close(cost(_poses(seq, B, seed=B)), c_ref, atol=1e-10, rtol=0)


def test_compiled_equals_eager_rigid_blocks(op, seq, body):
    from posenet_hybrid.body.kinematics import KinematicChain

    smp = body.surface_samples(300, 2)
    cost = SilhouetteCost((KinematicChain(seq.skeleton), smp), seq.cameras, seq.silhouettes[0],
                          skinning=False).double()
    _assert_equal_f64(*_both(cost, _poses(seq, 7, seed=3)))


def test_compiled_float32_matches_eager(op, seq, body):
    """float32 (what the annealer runs): both paths project in float32, in a different order of
    operations, so a sample lying within ~1e-5 px of a rounding tie may land on the
    neighbouring pixel in one of them. Each such flip moves the model → image term by at most
    max(w)/τ (the truncated distance is 1-Lipschitz in pixels); nearly all entries agree."""
    cost = _cost(seq, body, 8, torch.float32)
    x = _poses(seq, 64, seed=11, dtype=torch.float32)
    (m_ref, i_ref), (m_got, i_got) = _both(cost, x)
    assert m_got.dtype == torch.float32
    flip = float(cost.blocks.weights.max()) / cost.tau
    dm, di = (m_got - m_ref).abs(), (i_got - i_ref).abs()
    assert float(dm.max()) <= 2 * flip + 1e-5
    assert float((dm > 1e-5).float().mean()) < 0.02 and float((di > 1e-5).float().mean()) < 0.02
    assert float(dm.mean()) < 1e-5 and float(di.mean()) < 1e-4


def test_edge_cases_outside_behind_and_empty_camera(op, seq, body):
    masks = seq.silhouettes[0].clone()
    masks[2] = False                                                  # a camera sees nothing
    masks[5, ::3] = False                                             # ragged, holed silhouette
    cost = _cost(seq, body, 8, masks=masks)
    x = _poses(seq, 6, seed=5)
    x[1, 2] += 4.0                                                    # 4 m up: outside every view
    x[2, 0] += 60.0                                                   # far outside the images
    x[3, :3] = -x[3, :3] * 20                                         # behind some cameras
    x[4, 3:6] = 0                                                     # zero root rotation
    x[5, 6:] += 3.0                                                   # wild joint angles
    ref, got = _both(cost, x)
    _assert_equal_f64(ref, got)
    assert float(got[0][1].min()) > 0.99 and float(got[1][1].min()) > 0.99
    assert bool(torch.isfinite(got[0]).all() and torch.isfinite(got[1]).all())


def test_set_masks_and_dtype_moves_refresh_the_tables(op, seq, body):
    cost = _cost(seq, body, 8)
    x = _poses(seq, 4, seed=2)
    _both(cost, x)
    cost.set_masks(seq.silhouettes[1])
    _assert_equal_f64(*_both(cost, x))
    cost.float()
    (m_ref, _), (m_got, _) = _both(cost, x.float())
    assert m_got.dtype == torch.float32
    torch.testing.assert_close(m_got, m_ref, atol=2 * float(cost.blocks.weights.max()) / cost.tau,
                               rtol=0)


def test_one_and_two_threads_agree(op, seq, body):
    cost = _cost(seq, body, 8, torch.float32)
    x = _poses(seq, 100, seed=9, dtype=torch.float32)
    n0 = torch.get_num_threads()
    try:
        with torch.no_grad():
            torch.set_num_threads(1)
            one = cost.terms(x)
            torch.set_num_threads(2)
            two = cost.terms(x)
    finally:
        torch.set_num_threads(n0)
    for a, b in zip(one, two, strict=True):                 # each particle is computed the same way
        assert torch.equal(a, b)


# --------------------------------------------------------------------------- gradients
def test_requires_grad_takes_the_eager_path(op, seq, body, monkeypatch):
    cost = _cost(seq, body, 4)
    x = _poses(seq, 3, seed=4).requires_grad_(True)

    def boom(*a, **k):
        raise AssertionError("the compiled op has no backward and must not see grad inputs")

    monkeypatch.setattr(silhouette_compiled, "silhouette_terms", boom)
    m2i, _ = cost.terms(x)
    g, = torch.autograd.grad(m2i.sum(), x)
    cost.backend = "eager"
    g_ref, = torch.autograd.grad(cost.terms(x)[0].sum(), x)
    torch.testing.assert_close(g, g_ref)


# --------------------------------------------------------------------------- fallback
def test_build_failure_falls_back_to_eager_with_one_warning(seq, body, monkeypatch):
    _ext.load("kinematics")              # the eager cost's FK kernel: loaded before the compiler goes
    monkeypatch.setattr(_ext, "_loaded", {k: v for k, v in _ext._loaded.items()
                                          if k != "silhouette_cost"})
    monkeypatch.setattr(_ext, "_errors", {})
    monkeypatch.setattr(_ext, "_registered", lambda name: None)      # as in a fresh process
    monkeypatch.setenv("CXX", "/nonexistent/c++")                    # no compiler
    with pytest.warns(PosenetWarning, match="compiled silhouette_cost unavailable"):
        assert _ext.load("silhouette_cost") is None
    assert "no C++ compiler" in _ext.load_error("silhouette_cost")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert _ext.load("silhouette_cost") is None                    # said once per process
        cost = _cost(seq, body, 4)                                     # auto: quietly eager
        x = _poses(seq, 3, seed=8)
        with torch.no_grad():
            auto = cost(x)
            cost.backend = "eager"
            torch.testing.assert_close(auto, cost(x), atol=0, rtol=0)
    cost.backend = "compiled"                                          # asked for: one warning
    with pytest.warns(PosenetWarning, match="eager torch path"):
        with torch.no_grad():
            cost(x)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with torch.no_grad():
            cost(x)


def test_compile_error_falls_back(monkeypatch):
    monkeypatch.setattr(_ext, "_loaded", {})
    monkeypatch.setattr(_ext, "_errors", {})

    def failing_build(name):
        raise RuntimeError("Error building extension 'silhouette_cost'\nsilhouette_cost.cpp:1: error")

    monkeypatch.setattr(_ext, "_build", failing_build)
    with pytest.warns(PosenetWarning, match="Error building extension"):
        assert _ext.load("silhouette_cost") is None


def test_disabled_by_environment_and_bad_names(seq, body, monkeypatch):
    monkeypatch.setattr(_ext, "_loaded", {})
    monkeypatch.setattr(_ext, "_errors", {})
    monkeypatch.setenv("POSENET_HYBRID_EXT", "0")
    assert _ext.load("silhouette_cost") is None
    assert "POSENET_HYBRID_EXT" in _ext.load_error("silhouette_cost")
    with pytest.raises(KeyError):
        _ext.load("no_such_op")
    with pytest.raises(ConfigError):
        _cost(seq, body, 4, backend="fast")
