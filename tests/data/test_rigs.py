"""Camera rigs of the synthetic benchmark, checked against the BENCHMARK.md numbers, scipy
rotations and the projection of the real body mesh."""

import math

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from posenet_hybrid.body.mesh import BodyMesh
from posenet_hybrid.body.presets import thesis31
from posenet_hybrid.data.rigs import (
    indoor_rig,
    intrinsics,
    look_at,
    outdoor_rig,
    perturb_calibration,
)
from posenet_hybrid.errors import ShapeError


@pytest.fixture(scope="module")
def mesh():
    return BodyMesh(thesis31())


def project(rig, pts):
    """Independent float64 pinhole projection: (N, 3) -> uv (C, N, 2), z (C, N)."""
    K, R, t = (a.detach().double().numpy() for a in (rig.K, rig.R, rig.t))
    pc = np.einsum("cij,nj->cni", R, pts) + t[:, None]
    h = np.einsum("cij,cnj->cni", K, pc)
    return h[..., :2] / h[..., 2:], pc[..., 2]


def circular_gaps(az):
    a = np.sort(np.mod(az, 2 * math.pi))
    return np.diff(np.append(a, a[0] + 2 * math.pi))


# --------------------------------------------------------------------------- look_at
def test_look_at_geometry():
    eye, target = np.array([3.0, -2.0, 2.2]), np.array([0.5, 0.3, 0.9])
    R, t = look_at(eye, target)
    R, t = R.numpy(), t.numpy()
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-12) and np.isclose(np.linalg.det(R), 1)
    assert np.allclose(-R.T @ t, eye)  # camera centre
    pc = R @ target + t
    assert np.allclose(pc[:2], 0, atol=1e-12) and pc[2] > 0  # target on the optical axis
    assert abs(R[0, 2]) < 1e-12  # image x axis horizontal: no roll
    above = R @ (target + np.array([0, 0, 0.5])) + t
    assert above[1] < 0  # world up is image up (y down)


def test_look_at_errors():
    with pytest.raises(ShapeError):
        look_at([1, 2, 3], [1, 2, 3])
    with pytest.raises(ShapeError):
        look_at([0, 0, 3], [0, 0, 1])  # looking straight down along up
    with pytest.raises(ShapeError):
        look_at([0, 0], [1, 1, 1])


def test_intrinsics_centre():
    K = intrinsics(300.0, (320, 240)).numpy()
    assert K[0, 0] == K[1, 1] == 300 and K[0, 2] == 159.5 and K[1, 2] == 119.5


# --------------------------------------------------------------------------- indoor
@pytest.mark.parametrize("seed", [0, 5])
def test_indoor_rig_matches_benchmark(seed):
    centre = (0.7, -1.2, 0.05)
    aim = 0.88
    rig = indoor_rig(seed=seed, centre=centre, aim_height=aim)
    assert len(rig) == 8 and set(rig.widths) == {320} and set(rig.heights) == {240}
    c = rig.centers.double().numpy()
    d = c[:, :2] - np.array(centre[:2])
    assert np.allclose(np.linalg.norm(d, axis=1), 4.0, atol=1e-5)  # ring radius 4 m
    h = np.sort(c[:, 2] - centre[2])
    assert np.allclose(h, np.linspace(1.2, 2.6, 8), atol=1e-5)  # heights 1.2–2.6 m
    assert np.allclose(circular_gaps(np.arctan2(d[:, 1], d[:, 0])), math.pi / 4, atol=1e-5)
    K = rig.K.double().numpy()
    assert np.all(np.abs(K[:, 0, 0] - 330) <= 3.3 + 1e-4) and np.allclose(K[:, 0, 0], K[:, 1, 1])
    # aimed at mid-height: that point projects onto the image centre in every camera
    uv, z = project(rig, np.array([[centre[0], centre[1], centre[2] + aim]]))
    assert np.all(z > 0)
    assert np.allclose(uv[:, 0], [159.5, 119.5], atol=1e-3)


def test_indoor_rig_deterministic_and_seeded():
    a, b, c = indoor_rig(seed=3), indoor_rig(seed=3), indoor_rig(seed=4)
    assert torch.equal(a.R, b.R) and torch.equal(a.K, b.K)
    assert not torch.allclose(a.centers, c.centers)


def test_indoor_rig_image_size_scales_focal():
    rig = indoor_rig(image_size=(640, 480), seed=0)
    assert set(rig.widths) == {640} and np.all(np.abs(rig.K[:, 0, 0].numpy() - 660) <= 6.6 + 1e-3)


# --------------------------------------------------------------------------- outdoor
@pytest.mark.parametrize("seed", range(6))
def test_outdoor_rig_matches_benchmark(seed):
    centre = (-0.4, 0.9)
    rig = outdoor_rig(seed=seed, centre=centre, aim_height=0.875, body_height=1.75)
    assert len(rig) == 4
    c = rig.centers.double().numpy()
    d = c[:, :2] - np.array(centre)
    dist = np.linalg.norm(d, axis=1)
    assert np.all((dist >= 3 - 1e-5) & (dist <= 7 + 1e-5))
    assert np.all((c[:, 2] >= 0.8 - 1e-5) & (c[:, 2] <= 3 + 1e-5))
    f = rig.K[:, 0, 0].double().numpy()
    assert np.all((f >= 280 - 1e-3) & (f <= 380 + 1e-3))
    gaps = np.degrees(circular_gaps(np.arctan2(d[:, 1], d[:, 0])))
    assert gaps.max() - gaps.min() >= 30 - 1e-6  # not evenly spread
    assert gaps.min() >= 35 - 1e-6


def test_outdoor_rig_deterministic():
    assert torch.equal(outdoor_rig(seed=2).R, outdoor_rig(seed=2).R)
    assert not torch.allclose(outdoor_rig(seed=2).centers, outdoor_rig(seed=3).centers)


# --------------------------------------------------------------------------- the body in view
@pytest.mark.parametrize("kind,seed", [("indoor", 0), ("indoor", 1), ("outdoor", 0),
                                       ("outdoor", 1), ("outdoor", 2), ("outdoor", 3)])
def test_rest_body_inside_every_image(mesh, kind, seed):
    centre = np.array([1.5, -0.5, 0.0])
    v = mesh.vertices.double().numpy() + centre
    height = float(v[:, 2].max())
    make = indoor_rig if kind == "indoor" else outdoor_rig
    rig = make(seed=seed, centre=centre, aim_height=height / 2)
    uv, z = project(rig, v)
    assert np.all(z > 0)
    assert np.all((uv[..., 0] >= 0) & (uv[..., 0] <= 319) & (uv[..., 1] >= 0) & (uv[..., 1] <= 239))
    # and the package's own visibility test agrees
    assert bool(rig.visible(torch.as_tensor(v, dtype=rig.K.dtype)).all())


# --------------------------------------------------------------------------- perturbation
def test_perturb_calibration_sizes():
    rig = outdoor_rig(seed=1)
    p = perturb_calibration(rig, 0.3, 0.015, generator=7)
    R0, R1 = rig.R.double().numpy(), p.R.double().numpy()
    ang = np.degrees(Rotation.from_matrix(np.einsum("cji,cjk->cik", R0, R1)).magnitude())
    assert np.allclose(ang, 0.3, atol=1e-3)
    dc = np.linalg.norm((p.centers - rig.centers).double().numpy(), axis=1)
    assert np.allclose(dc, 0.015, atol=1e-5)
    assert torch.equal(p.K, rig.K) and p.widths == rig.widths
    # random per camera: the directions differ
    axes = Rotation.from_matrix(np.einsum("cji,cjk->cik", R0, R1)).as_rotvec()
    assert np.linalg.matrix_rank(axes, tol=1e-6) >= 2
    assert torch.equal(perturb_calibration(rig, generator=7).R,
                       perturb_calibration(rig, generator=7).R)
    assert not torch.equal(perturb_calibration(rig, generator=7).R,
                           perturb_calibration(rig, generator=8).R)


def test_perturb_calibration_errors():
    with pytest.raises(ShapeError):
        perturb_calibration(indoor_rig(), rot_deg=-1.0)
