"""Tests of posenet_hybrid.geometry.camera against OpenCV, numpy/scipy and autograd."""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest
import scipy.linalg
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from posenet_hybrid.errors import FormatError, ShapeError
from posenet_hybrid.geometry import camera as cam_mod
from posenet_hybrid.geometry.camera import (
    CameraRig,
    PinholeCamera,
    calibrate_dlt,
    point_to_line_residual,
    rq_decomposition,
    stack_cameras,
)

DTYPES = [torch.float32, torch.float64]
# dtype -> tolerance, per unit: pixels (coordinates of order 1e3), metres (of order 10),
# Jacobian entries (pixels per metre, of order 1e2)
PIX = {torch.float32: 2e-3, torch.float64: 1e-8}
MET = {torch.float32: 5e-5, torch.float64: 1e-10}
JAC = {torch.float32: 1e-3, torch.float64: 1e-8}
W, H = 640, 480


def _random_camera(seed: int, skew: float = 0.0):
    """K, R, t (float64 numpy) of a camera ~4–6 m from the origin looking roughly at it."""
    rng = np.random.default_rng(seed)
    f = rng.uniform(600, 1400)
    K = np.array([[f, skew, rng.uniform(300, 340)],
                  [0, f * rng.uniform(0.9, 1.1), rng.uniform(220, 260)],
                  [0, 0, 1.0]])
    R = Rotation.random(random_state=seed).as_matrix()
    t = np.array([rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3), rng.uniform(4, 6)])
    return K, R, t


def _camera(seed: int, dtype=torch.float64, skew: float = 0.0) -> PinholeCamera:
    K, R, t = _random_camera(seed, skew)
    return PinholeCamera(torch.tensor(K, dtype=dtype), torch.tensor(R, dtype=dtype),
                         torch.tensor(t, dtype=dtype), W, H)


def _points(shape, seed: int) -> np.ndarray:
    """World points in the cube [−1, 1]³ (all in front of the cameras above)."""
    return np.random.default_rng(seed + 1000).uniform(-1, 1, (*shape, 3))


def _np_project(K, R, t, X):
    h = (X @ R.T + t) @ K.T
    return h[..., :2] / h[..., 2:]


def _close(a: torch.Tensor, b, atol: float) -> None:
    torch.testing.assert_close(a.double(), torch.as_tensor(np.asarray(b), dtype=torch.float64),
                               atol=atol, rtol=0)


# --------------------------------------------------------------------------- projection
@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("shape", [(), (7,), (2, 3, 4)])
def test_project_matches_cv2_project_points(dtype, shape):
    X = _points(shape, 0)
    for seed in range(5):
        K, R, t = _random_camera(seed)
        cam = _camera(seed, dtype)
        rvec = cv2.Rodrigues(R)[0]
        ref, _ = cv2.projectPoints(X.reshape(-1, 3), rvec, t, K, None)
        uv = cam.project(torch.tensor(X, dtype=dtype))
        assert uv.shape == (*shape, 2) and uv.dtype == dtype
        _close(uv, ref.reshape(*shape, 2), PIX[dtype])
        _close(cam(torch.tensor(X, dtype=dtype)), ref.reshape(*shape, 2), PIX[dtype])


@pytest.mark.parametrize("dtype", DTYPES)
def test_project_with_skew_and_depth(dtype):
    K, R, t = _random_camera(3, skew=4.0)
    cam = _camera(3, dtype, skew=4.0)
    X = _points((20,), 1)
    uv, z = cam.project_with_depth(torch.tensor(X, dtype=dtype))
    _close(uv, _np_project(K, R, t, X), PIX[dtype])
    _close(z, (X @ R.T + t)[:, 2], MET[dtype])
    _close(cam.depth(torch.tensor(X, dtype=dtype)), (X @ R.T + t)[:, 2], MET[dtype])


def test_center_projection_matrix_and_visibility():
    K, R, t = _random_camera(4)
    cam = _camera(4)
    c = cam.center
    _close(c, -R.T @ t, 1e-12)
    _close(cam.R @ c + cam.t, np.zeros(3), 1e-12)
    P = cam.projection_matrix
    X = _points((6,), 2)
    h = np.concatenate([X, np.ones((6, 1))], 1) @ P.numpy().T
    _close(cam.project(torch.tensor(X)), h[:, :2] / h[:, 2:], 1e-8)
    # visible: in front and inside the image
    front = torch.tensor(X)
    behind = 2 * c - front  # mirrored through the centre: negative depth
    far_side = c + 50 * torch.tensor(R[0])  # along the camera's x axis: depth 0
    vis = cam.visible(torch.stack([front[0], behind[0], far_side]))
    inside = cam.in_image(cam.project(front[:1]))
    assert vis.tolist() == [bool(inside[0]), False, False]
    uv = torch.tensor([[0.0, 0.0], [W - 0.5, H - 0.5], [W, 10.0], [-0.1, 5.0]])
    assert cam.in_image(uv).tolist() == [True, True, False, False]


def test_projection_at_zero_depth_is_finite_with_finite_gradients():
    for dtype in DTYPES:
        cam = _camera(5, dtype)
        c = cam.center
        on_plane = c + 2.0 * cam.R[0]  # z = 0: in the plane through the centre
        pts = torch.stack([c, on_plane, c + 1e-9 * cam.R[2]]).requires_grad_(True)
        uv = cam.project(pts)
        J = cam.projection_jacobian(pts)
        assert torch.isfinite(uv).all() and torch.isfinite(J).all()
        (uv.sum() + J.sum()).backward()
        assert torch.isfinite(pts.grad).all()


# --------------------------------------------------------------------------- Jacobian
@pytest.mark.parametrize("skew", [0.0, 3.0])
def test_projection_jacobian_vs_autograd_and_finite_differences(skew):
    K, R, t = _random_camera(6, skew)
    cam = _camera(6, skew=skew)
    X = torch.tensor(_points((8,), 3))
    J = cam.projection_jacobian(X)
    assert J.shape == (8, 2, 3)
    full = torch.autograd.functional.jacobian(cam.project, X)  # (8, 2, 8, 3)
    auto = torch.stack([full[i, :, i] for i in range(8)])
    _close(J, auto.numpy(), JAC[torch.float64])
    # central differences of the numpy projection
    h = 1e-6
    fd = np.zeros((8, 2, 3))
    for k in range(3):
        e = np.zeros(3)
        e[k] = h
        fd[:, :, k] = (_np_project(K, R, t, X.numpy() + e) - _np_project(K, R, t, X.numpy() - e))
    fd /= 2 * h
    _close(J, fd, 1e-5)


def test_projection_jacobian_vs_cv2_translation_jacobian():
    """cv2's ∂uv/∂tvec is ∂uv/∂p_c; chained with ∂p_c/∂p_w = R (Eq. 2.77)."""
    K, R, t = _random_camera(7)
    X = _points((5,), 4)
    _, jac = cv2.projectPoints(X, cv2.Rodrigues(R)[0], t, K, None)
    ref = jac[:, 3:6].reshape(5, 2, 3) @ R
    for dtype in DTYPES:
        J = _camera(7, dtype).projection_jacobian(torch.tensor(X, dtype=dtype))
        _close(J, ref, JAC[dtype])


# --------------------------------------------------------------------------- Plücker rays
@pytest.mark.parametrize("dtype", DTYPES)
def test_back_projected_points_lie_on_pixel_rays(dtype):
    rng = np.random.default_rng(8)
    for seed in range(4):
        K, R, t = _random_camera(seed, skew=2.0 * seed)
        cam = _camera(seed, dtype, skew=2.0 * seed)
        uv = rng.uniform([0, 0], [W, H], (30, 2))
        depth = rng.uniform(0.5, 10, 30)
        pc = depth[:, None] * (np.concatenate([uv, np.ones((30, 1))], 1) @ np.linalg.inv(K).T)
        pw = (pc - t) @ R  # Rᵀ (p_c − t)
        n, m = cam.pixel_rays(torch.tensor(uv, dtype=dtype))
        assert n.shape == m.shape == (30, 3)
        res = point_to_line_residual(torch.tensor(pw, dtype=dtype), n, m)
        _close(res, np.zeros((30, 3)), MET[dtype])
        # n is a unit vector pointing into the scene, m ⟂ n
        _close(n.norm(dim=-1), np.ones(30), MET[dtype])
        assert bool((cam.depth(cam.center + n) > cam.depth(cam.center)).all())
        _close((n * m).sum(-1), np.zeros(30), MET[dtype])


@pytest.mark.parametrize("dtype", DTYPES)
def test_projected_points_have_zero_residual(dtype):
    cam = _camera(9, dtype, skew=1.5)
    X = torch.tensor(_points((4, 10), 5), dtype=dtype)
    n, m = cam.pixel_rays(cam.project(X))
    assert n.shape == (4, 10, 3)
    _close(cam.point_to_line_residual(X, n, m), np.zeros((4, 10, 3)), MET[dtype])


def test_residual_norm_is_distance_to_the_ray():
    K, R, t = _random_camera(10)
    cam = _camera(10)
    rng = np.random.default_rng(10)
    uv = rng.uniform([0, 0], [W, H], (25, 2))
    P = _points((25,), 6) * 3
    n, m = cam.pixel_rays(torch.tensor(uv))
    dist = point_to_line_residual(torch.tensor(P), n, m).norm(dim=-1)
    c = -R.T @ t
    ref = []
    for i in range(25):  # brute force: least squares over the line parameter s of c + s d
        d = R.T @ np.linalg.solve(K, [uv[i, 0], uv[i, 1], 1.0])
        s = np.linalg.lstsq(d[:, None], P[i] - c, rcond=None)[0]
        ref.append(np.linalg.norm(c + d * s - P[i]))
    _close(dist, ref, 1e-10)


def test_points_along_ray_project_back_to_the_pixel():
    cam = _camera(11)
    uv = torch.tensor([[10.0, 20.0], [320.0, 240.0], [600.0, 470.0]], dtype=torch.float64)
    n, _ = cam.pixel_rays(uv)
    for s in [0.1, 1.0, 30.0]:
        _close(cam.project(cam.center + s * n), uv.numpy(), 1e-8)


def test_point_to_line_residual_broadcasts_and_checks_shapes():
    n = torch.tensor([0.0, 0.0, 1.0])
    m = torch.zeros(3)
    p = torch.tensor([[1.0, 2.0, 5.0], [0.0, 0.0, -3.0]])
    res = point_to_line_residual(p, n, m)
    np.testing.assert_allclose(res.numpy(), np.cross(p.numpy(), n.numpy()))
    with pytest.raises(ShapeError):
        point_to_line_residual(torch.zeros(2, 2), n, m)


def test_pixel_ray_gradients_finite():
    for dtype in DTYPES:
        cam = _camera(12, dtype)
        uv = torch.tensor([[cam.K[0, 2], cam.K[1, 2]], [0.0, 0.0]], dtype=dtype,
                          requires_grad=True)
        n, m = cam.pixel_rays(uv)
        X = torch.zeros(2, 3, dtype=dtype, requires_grad=True)
        point_to_line_residual(X, n, m).square().sum().backward()
        assert torch.isfinite(uv.grad).all() and torch.isfinite(X.grad).all()


def test_gradcheck_camera_functions():
    cam = _camera(13, skew=2.0)
    X = torch.tensor(_points((3,), 7), requires_grad=True)
    uv = torch.tensor([[100.0, 50.0], [300.0, 400.0], [600.0, 10.0]], dtype=torch.float64,
                      requires_grad=True)
    K = cam.K.clone().requires_grad_(True)
    assert torch.autograd.gradcheck(cam.project, (X,))
    assert torch.autograd.gradcheck(cam.projection_jacobian, (X,))
    assert torch.autograd.gradcheck(lambda u: cam.pixel_rays(u), (uv,))
    assert torch.autograd.gradcheck(
        lambda k, p: cam_mod.project(k, cam.R, cam.t, p), (K, X))


@settings(max_examples=50, deadline=None)
@given(st.floats(0, W), st.floats(0, H), st.floats(0.2, 50.0))
def test_property_ray_points_reproject(u, v, s):
    cam = _camera(14, skew=1.0)
    n, m = cam.pixel_rays(torch.tensor([u, v], dtype=torch.float64))
    p = cam.center + s * n
    np.testing.assert_allclose(cam.project(p).numpy(), [u, v], atol=1e-7)
    np.testing.assert_allclose(point_to_line_residual(p, n, m).numpy(), 0, atol=1e-10)


# --------------------------------------------------------------------------- validation and I/O
@pytest.mark.parametrize("bad", ["lower", "focal", "k22", "reflection", "scaled", "t", "nan",
                                 "width", "K_shape"])
def test_invalid_cameras_raise_shape_error(bad):
    K, R, t = _random_camera(15)
    width = W
    if bad == "lower":
        K[1, 0] = 3.0
    elif bad == "focal":
        K[1, 1] = -K[1, 1]
    elif bad == "k22":
        K[2, 2] = 2.0
    elif bad == "reflection":
        R = -R
    elif bad == "scaled":
        R = 1.01 * R
    elif bad == "t":
        t = np.zeros(4)
    elif bad == "nan":
        t[0] = np.nan
    elif bad == "width":
        width = 0
    elif bad == "K_shape":
        K = K[:2]
    with pytest.raises(ShapeError):
        PinholeCamera(torch.tensor(K), torch.tensor(R), torch.tensor(t), width, H)


def test_dict_round_trip_through_json():
    cam = _camera(16, skew=0.5)
    d = json.loads(json.dumps(cam.to_dict()))
    assert set(d) == {"K", "R", "t", "width", "height"}
    back = PinholeCamera.from_dict(d, dtype=torch.float64)
    for name in ("K", "R", "t"):
        torch.testing.assert_close(getattr(back, name), getattr(cam, name), atol=0, rtol=0)
    assert (back.width, back.height) == (W, H)
    rig = stack_cameras([cam, _camera(17)])
    rig2 = CameraRig.from_list(json.loads(json.dumps(rig.to_list())), dtype=torch.float64)
    torch.testing.assert_close(rig2.K, rig.K)
    torch.testing.assert_close(rig2.t, rig.t)


def test_from_dict_errors_name_the_file():
    d = _camera(18).to_dict()
    del d["R"]
    with pytest.raises(FormatError, match="cameras.json.*'R'"):
        PinholeCamera.from_dict(d, path="cameras.json")
    d = _camera(18).to_dict()
    d["K"][1][0] = 5.0
    with pytest.raises(FormatError, match="cameras.json.*upper triangular"):
        PinholeCamera.from_dict(d, path="cameras.json")
    d = _camera(18).to_dict()
    d["t"] = "x"
    with pytest.raises(FormatError, match="cameras.json"):
        PinholeCamera.from_dict(d, path="cameras.json")
    with pytest.raises(FormatError):
        CameraRig.from_list([], path="cameras.json")


def test_from_opencv_matches_cv2_and_round_trips():
    K, R, t = _random_camera(19)
    rvec = cv2.Rodrigues(R)[0]
    cam = PinholeCamera.from_opencv(K, rvec, t.reshape(3, 1), (W, H), dtype=torch.float64)
    X = _points((12,), 8)
    ref, _ = cv2.projectPoints(X, rvec, t, K, None)
    _close(cam.project(torch.tensor(X)), ref.reshape(12, 2), 1e-8)
    Kc, rv, tv, size = cam.to_opencv()
    np.testing.assert_allclose(Kc, K)
    np.testing.assert_allclose(cv2.Rodrigues(rv)[0], R, atol=1e-12)
    np.testing.assert_allclose(tv, t)
    assert size == (W, H)


def test_module_buffers_follow_dtype():
    cam = _camera(20, torch.float32)
    assert {k for k, _ in cam.named_buffers()} == {"K", "R", "t"}
    cam64 = cam.double()
    assert cam64.K.dtype == cam64.R.dtype == cam64.t.dtype == torch.float64
    K, R, t = _random_camera(20)
    from_lists = PinholeCamera(K.tolist(), R.tolist(), t.tolist(), W, H)
    assert from_lists.K.dtype == torch.get_default_dtype() == torch.float32
    with pytest.raises(ShapeError):
        PinholeCamera(K, R, t, None, H)


# --------------------------------------------------------------------------- DLT
def test_rq_decomposition_matches_scipy():
    rng = np.random.default_rng(21)
    for _ in range(5):
        M = rng.standard_normal((3, 3))
        if np.linalg.det(M) < 0:
            M[0] *= -1
        K, R = rq_decomposition(torch.tensor(M))
        Ks, Rs = scipy.linalg.rq(M)
        D = np.diag(np.sign(np.diag(Ks)))
        np.testing.assert_allclose(K.numpy(), Ks @ D, atol=1e-12)
        np.testing.assert_allclose(R.numpy(), D @ Rs, atol=1e-12)
        np.testing.assert_allclose((K @ R).numpy(), M, atol=1e-12)
        assert np.all(np.diag(K.numpy()) > 0) and abs(np.linalg.det(R.numpy()) - 1) < 1e-12


@pytest.mark.parametrize("skew", [0.0, 5.0])
def test_dlt_recovers_camera_from_exact_correspondences(skew):
    for seed in range(5):
        K, R, t = _random_camera(seed, skew)
        X = _points((40,), seed)
        uv = _np_project(K, R, t, X)
        Kd, Rd, td = calibrate_dlt(torch.tensor(X), torch.tensor(uv))
        np.testing.assert_allclose(Kd.numpy(), K, atol=1e-6 * K[0, 0])
        np.testing.assert_allclose(Rd.numpy(), R, atol=1e-9)
        np.testing.assert_allclose(td.numpy(), t, atol=1e-9)
        PinholeCamera(Kd, Rd, td, W, H)  # a valid camera


def test_dlt_minimum_six_points_and_float32():
    K, R, t = _random_camera(22)
    X = _points((6,), 9)
    uv = _np_project(K, R, t, X)
    Kd, Rd, td = calibrate_dlt(torch.tensor(X), torch.tensor(uv))
    np.testing.assert_allclose(Kd.numpy(), K, atol=1e-5 * K[0, 0])
    X = _points((50,), 10)
    uv = _np_project(K, R, t, X)
    Kd, Rd, td = calibrate_dlt(torch.tensor(X, dtype=torch.float32),
                               torch.tensor(uv, dtype=torch.float32))
    assert Kd.dtype == Rd.dtype == td.dtype == torch.float32
    np.testing.assert_allclose(Kd.numpy(), K, atol=1e-3 * K[0, 0])
    np.testing.assert_allclose(Rd.numpy(), R, atol=1e-4)


@pytest.mark.parametrize("seed", range(4))
def test_dlt_with_noise_matches_cv2_calibrate_camera(seed):
    """0.5 px noise, 200 points of a non-planar rig: DLT vs OpenCV's LM calibration."""
    K, R, t = _random_camera(seed)
    rng = np.random.default_rng(100 + seed)
    X = rng.uniform(-1, 1, (200, 3))
    uv = _np_project(K, R, t, X) + 0.5 * rng.standard_normal((200, 2))
    Kd, Rd, td = (a.numpy() for a in calibrate_dlt(torch.tensor(X), torch.tensor(uv)))
    flags = (cv2.CALIB_USE_INTRINSIC_GUESS | cv2.CALIB_FIX_K1 | cv2.CALIB_FIX_K2
             | cv2.CALIB_FIX_K3 | cv2.CALIB_ZERO_TANGENT_DIST)
    guess = np.array([[1000.0, 0, W / 2], [0, 1000.0, H / 2], [0, 0, 1]])
    _, Kc, _, rv, tv = cv2.calibrateCamera([X.astype(np.float32)], [uv.astype(np.float32)],
                                           (W, H), guess, np.zeros(5), flags=flags)
    Rc, tc = cv2.Rodrigues(rv[0])[0], tv[0].ravel()

    def rms(K_, R_, t_):
        return math.sqrt(((_np_project(K_, R_, t_, X) - uv) ** 2).sum(-1).mean())

    def angle_deg(A, B):
        return math.degrees(Rotation.from_matrix(A @ B.T).magnitude())

    # the DLT (with its extra skew parameter) fits as well as OpenCV's geometric optimum
    assert rms(Kd, Rd, td) <= 1.02 * rms(Kc, Rc, tc)
    assert rms(Kd, Rd, td) <= rms(K, R, t)
    # and both agree with each other and with the truth
    assert np.abs(Kd - Kc).max() < 3.0
    assert angle_deg(Rd, Rc) < 0.2 and np.abs(td - tc).max() < 0.01
    assert np.abs(Kd - K).max() < 0.01 * K[0, 0]
    assert angle_deg(Rd, R) < 0.5 and np.abs(td - t).max() < 0.03


@pytest.mark.parametrize("case", ["few", "coplanar", "tilted_plane", "collinear2d", "mismatch",
                                  "shape3d", "shape2d", "nan"])
def test_dlt_bad_input_raises_shape_error(case):
    K, R, t = _random_camera(23)
    X = _points((20,), 11)
    if case == "coplanar":
        X[:, 2] = 0.0
    elif case == "tilted_plane":
        X = X @ Rotation.random(random_state=1).as_matrix().T
        X[:, 2] = 0.3
        X = X @ Rotation.random(random_state=2).as_matrix()
    uv = _np_project(K, R, t, X)
    match = None
    if case == "few":
        X, uv = X[:5], uv[:5]
        match = "at least 6"
    elif case in ("coplanar", "tilted_plane"):
        match = "coplanar"
    elif case == "collinear2d":
        uv[:, 1] = 2 * uv[:, 0] + 1
    elif case == "mismatch":
        uv = uv[:-1]
    elif case == "shape3d":
        X = X[:, :2]
    elif case == "shape2d":
        uv = np.concatenate([uv, uv[:, :1]], 1)
    elif case == "nan":
        uv[3, 0] = np.nan
    with pytest.raises(ShapeError, match=match):
        calibrate_dlt(torch.tensor(X), torch.tensor(uv))


# --------------------------------------------------------------------------- rig
def _rig(dtype=torch.float64, C=4):
    cams = [_camera(30 + i, dtype, skew=float(i)) for i in range(C)]
    return stack_cameras(cams), cams


@pytest.mark.parametrize("dtype", DTYPES)
def test_rig_equals_looping_single_cameras(dtype):
    rig, cams = _rig(dtype)
    assert len(rig) == 4
    X = torch.tensor(_points((3, 11), 12), dtype=dtype)  # (B, N, 3)
    uv, z = rig.project_with_depth(X)
    assert uv.shape == (3, 4, 11, 2) and z.shape == (3, 4, 11)
    J = rig.projection_jacobian(X)
    assert J.shape == (3, 4, 11, 2, 3)
    uv_rays = uv + 0.0
    n, m = rig.pixel_rays(uv_rays)
    for c, cam in enumerate(cams):
        torch.testing.assert_close(uv[:, c], cam.project(X), atol=PIX[dtype], rtol=0)
        torch.testing.assert_close(rig(X)[:, c], cam.project(X), atol=PIX[dtype], rtol=0)
        torch.testing.assert_close(z[:, c], cam.depth(X), atol=MET[dtype], rtol=0)
        torch.testing.assert_close(rig.depth(X)[:, c], cam.depth(X), atol=MET[dtype], rtol=0)
        torch.testing.assert_close(J[:, c], cam.projection_jacobian(X), atol=JAC[dtype], rtol=0)
        n1, m1 = cam.pixel_rays(uv_rays[:, c])
        torch.testing.assert_close(n[:, c], n1, atol=MET[dtype], rtol=0)
        torch.testing.assert_close(m[:, c], m1, atol=MET[dtype], rtol=0)
        torch.testing.assert_close(rig.centers[c], cam.center, atol=MET[dtype], rtol=0)
        assert torch.equal(rig.visible(X)[:, c], cam.visible(X))
    # against OpenCV as well
    for c in range(4):
        K, R, t = _random_camera(30 + c, skew=float(c))
        _close(uv[:, c], _np_project(K, R, t, X.double().numpy()), PIX[dtype])


def test_rig_gradients_match_loop_and_are_finite():
    rig, cams = _rig()
    X = torch.tensor(_points((2, 5), 13), requires_grad=True)
    w = torch.randn(2, 4, 5, 2, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    (rig.project(X) * w).sum().backward()
    g_rig = X.grad.clone()
    X.grad = None
    sum(((cam.project(X) * w[:, c]).sum() for c, cam in enumerate(cams))).backward()
    torch.testing.assert_close(g_rig, X.grad)
    assert torch.isfinite(g_rig).all()
    assert torch.autograd.gradcheck(rig.project, (X,))
    # the centre of camera 0 has depth 0 in camera 0: finite values and gradients
    c0 = rig.centers[0].reshape(1, 1, 3).clone().requires_grad_(True)
    uv = rig.project(c0)
    assert torch.isfinite(uv).all()
    uv.sum().backward()
    assert torch.isfinite(c0.grad).all()


def test_rig_indexing_sizes_and_errors():
    rig, cams = _rig(C=3)
    assert rig[1].width == cams[1].width and torch.equal(rig[1].K, cams[1].K)
    assert [c.height for c in rig.cameras()] == [H] * 3
    r2 = CameraRig(rig.K, rig.R, rig.t, [640, 800, 320], 480)
    assert r2.widths == (640, 800, 320) and r2.heights == (480,) * 3
    uv = torch.tensor([700.0, 100.0]).double().expand(1, 3, 1, 2)
    assert r2.in_image(uv)[0, :, 0].tolist() == [False, True, False]
    with pytest.raises(ShapeError):
        CameraRig(rig.K, rig.R[:2], rig.t, 640, 480)
    with pytest.raises(ShapeError):
        CameraRig(rig.K, rig.R, rig.t, [640, 640], 480)
    with pytest.raises(ShapeError):
        rig.project(torch.zeros(5, 2, dtype=torch.float64))
    with pytest.raises(ShapeError):
        stack_cameras([])
    assert rig.double().K.dtype == torch.float64
    assert rig.float().t.dtype == torch.float32
