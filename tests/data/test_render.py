"""Rasterisation checked against independent references: 3D ray casting through pixel centres
(Möller–Trumbore, brute force), matplotlib's point-in-polygon test and hand-built scenes."""

import numpy as np
import pytest
import torch
from matplotlib.path import Path as MplPath

from posenet_hybrid.body.mesh import BodyMesh
from posenet_hybrid.body.presets import thesis31
from posenet_hybrid.data.procedural import procedural_motion
from posenet_hybrid.data.render import make_background, render_colour, render_silhouettes
from posenet_hybrid.data.rigs import intrinsics, look_at
from posenet_hybrid.errors import ShapeError
from posenet_hybrid.geometry.camera import CameraRig


@pytest.fixture(scope="module")
def mesh():
    return BodyMesh(thesis31())


def small_rig(size=(64, 48), focal=60.0, eyes=((3.0, 0.4, 1.3), (-0.8, 2.9, 0.6)),
              target=(0.0, 0.0, 0.9)):
    Ks, Rs, ts = [], [], []
    for e in eyes:
        R, t = look_at(e, target)
        Ks.append(intrinsics(focal, size))
        Rs.append(R)
        ts.append(t)
    return CameraRig(torch.stack(Ks), torch.stack(Rs), torch.stack(ts), size[0], size[1])


def front_rig(size=(40, 30), focal=30.0):
    """A camera at z = −2 looking along +z (world = camera axes shifted): R = I."""
    K = intrinsics(focal, size)
    return CameraRig(K[None], torch.eye(3, dtype=torch.float64)[None],
                     torch.tensor([[0.0, 0.0, 2.0]], dtype=torch.float64), size[0], size[1])


def ray_cast_silhouette(vertices, faces, rig):
    """Brute-force reference: does the ray through each pixel centre hit any triangle?

    Möller–Trumbore ray/triangle intersection in float64 for every pixel and face.
    Returns (C, H, W) bool.
    """
    v = np.asarray(vertices, dtype=np.float64)
    tri = v[np.asarray(faces)]
    a, e1, e2 = tri[:, 0], tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    out = []
    for c in range(len(rig)):
        K, R, t = (x.double().numpy() for x in (rig.K[c], rig.R[c], rig.t[c]))
        W, H = rig.widths[c], rig.heights[c]
        u, w = np.meshgrid(np.arange(W), np.arange(H))
        pix = np.stack([u.ravel(), w.ravel(), np.ones(u.size)], 1)
        d = (R.T @ np.linalg.solve(K, pix.T)).T  # world directions
        o = -R.T @ t
        hit = np.zeros(len(d), dtype=bool)
        for s in range(0, len(d), 256):
            dd = d[s:s + 256, None, :]
            p = np.cross(dd, e2[None])
            det = (e1[None] * p).sum(-1)
            ok = np.abs(det) > 1e-15
            inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
            tv = o - a
            uu = (tv[None] * p).sum(-1) * inv
            q = np.cross(tv, e1)[None]
            vv = (dd * q).sum(-1) * inv
            dist = (e2[None] * q).sum(-1) * inv
            hit[s:s + 256] = (ok & (uu >= 0) & (vv >= 0) & (uu + vv <= 1) & (dist > 0)).any(1)
        out.append(hit.reshape(H, W))
    return np.stack(out)


# --------------------------------------------------------------------------- silhouettes
def test_coarse_body_silhouette_equals_ray_casting():
    coarse = BodyMesh(thesis31(), voxel_size=0.045)
    assert coarse.n_faces < 3000
    x = procedural_motion("arm_circles", 1.0, 10).poses[4:5].float()
    x[:, :6] = 0
    verts = coarse.posed_vertices(x, skinning=True)[0]
    rig = small_rig()
    sil = render_silhouettes(verts, coarse.faces, rig)
    assert sil.shape == (2, 48, 64) and sil.dtype == torch.bool
    ref = ray_cast_silhouette(verts.numpy(), coarse.faces.numpy(), rig)
    assert ref.sum() > 300  # the body is really in view
    assert np.array_equal(sil.numpy(), ref)


def test_body_silhouette_boundary_pixels_equal_ray_casting(mesh):
    """The full mesh, at the pixels where a mistake would show: the silhouette's border band."""
    x = procedural_motion("walking", 1.0, 10).poses[6:7].float()
    x[:, :6] = 0
    verts = mesh.posed_vertices(x, skinning=True)[0]
    rig = small_rig(eyes=((2.5, -1.5, 1.6),))
    sil = render_silhouettes(verts, mesh.faces, rig)[0].numpy()
    pad = np.pad(sil, 1)
    border = np.zeros_like(sil)
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            border |= pad[1 + dy:49 + dy, 1 + dx:65 + dx] != sil
    ys, xs = np.nonzero(border)
    assert len(ys) > 100
    pick = np.random.default_rng(0).choice(len(ys), size=min(250, len(ys)), replace=False)
    K = rig.K[0].double()
    # a one-pixel image per picked pixel: shift the principal point onto it
    Ks = K.repeat(len(pick), 1, 1)
    Ks[:, 0, 2] -= torch.as_tensor(xs[pick], dtype=torch.float64)
    Ks[:, 1, 2] -= torch.as_tensor(ys[pick], dtype=torch.float64)
    tiny = CameraRig(Ks, rig.R.double().expand(len(pick), 3, 3), rig.t.double().expand(
        len(pick), 3), 1, 1)
    ref = ray_cast_silhouette(verts.numpy(), mesh.faces.numpy(), tiny)[:, 0, 0]
    assert 0 < ref.sum() < len(ref)
    assert np.array_equal(sil[ys[pick], xs[pick]], ref)


def test_backface_culling_is_exact_for_the_closed_body(mesh):
    x = procedural_motion("kicks", 2.0, 10).poses[[3, 7]].float()
    v = mesh.posed_vertices(x)
    rig = small_rig()
    assert torch.equal(render_silhouettes(v, mesh.faces, rig),
                       render_silhouettes(v, mesh.faces, rig, cull_backfaces=True))


def test_random_triangles_match_matplotlib_point_in_polygon():
    rng = np.random.default_rng(0)
    rig = front_rig()
    W, H = 40, 30
    K = rig.K[0].numpy()
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    centres = np.stack([u.ravel(), v.ravel()], 1)
    for _ in range(20):
        uv = rng.uniform([-5, -5], [W + 5, H + 5], (3, 2))
        z = rng.uniform(0.5, 3.0, 3)
        # lift the pixels to 3D points at depth z in front of the camera (camera at z = −2)
        p = np.concatenate([(uv - K[:2, 2]) / K[0, 0] * z[:, None], z[:, None] - 2.0], 1)
        sil = render_silhouettes(torch.tensor(p), torch.tensor([[0, 1, 2]]), rig)[0].numpy()
        ref = MplPath(uv).contains_points(centres).reshape(H, W)
        assert np.array_equal(sil, ref)


def test_overlapping_triangles_are_a_union():
    """The even-odd pitfall of one fillPoly call: the overlap must stay filled."""
    rig = front_rig()
    K = rig.K[0].numpy()

    def lift(uv, z=1.0):
        uv = np.asarray(uv, dtype=np.float64)
        return np.concatenate([(uv - K[:2, 2]) / K[0, 0] * z, np.full((len(uv), 1), z - 2.0)], 1)

    v = np.concatenate([lift([[2.3, 2.2], [30.1, 3.4], [4.6, 25.8]]),
                        lift([[8.2, 6.1], [36.7, 7.3], [9.9, 28.4]], 1.5)])
    sil = render_silhouettes(torch.tensor(v), torch.tensor([[0, 1, 2], [3, 4, 5]]), rig)[0]
    u, w = np.meshgrid(np.arange(40), np.arange(30))
    c = np.stack([u.ravel(), w.ravel()], 1)
    a = MplPath([[2.3, 2.2], [30.1, 3.4], [4.6, 25.8]]).contains_points(c)
    b = MplPath([[8.2, 6.1], [36.7, 7.3], [9.9, 28.4]]).contains_points(c)
    assert (a & b).sum() > 20
    assert np.array_equal(sil.numpy().ravel(), a | b)


def test_faces_behind_the_camera_are_dropped():
    rig = front_rig()
    behind = torch.tensor([[-1.0, -1.0, -3.0], [1.0, -1.0, -3.0], [0.0, 1.0, -3.0]])
    assert not render_silhouettes(behind, torch.tensor([[0, 1, 2]]), rig).any()
    straddle = torch.tensor([[-0.2, -0.2, -1.0], [0.2, -0.2, -1.0], [0.0, 0.2, -2.5]])
    assert not render_silhouettes(straddle, torch.tensor([[0, 1, 2]]), rig).any()
    front = straddle.clone()
    front[2, 2] = -1.0
    assert render_silhouettes(front, torch.tensor([[0, 1, 2]]), rig).any()


def test_batched_shape_and_consistency(mesh):
    x = procedural_motion("walking", 1.0, 10).poses[:3].float()
    v = mesh.posed_vertices(x)
    rig = small_rig()
    s = render_silhouettes(v, mesh.faces, rig, batch=2)
    assert s.shape == (3, 2, 48, 64)
    for b in range(3):
        assert torch.equal(s[b], render_silhouettes(v[b], mesh.faces, rig))
    s2 = render_silhouettes(v.reshape(1, 3, -1, 3), mesh.faces, rig)
    assert s2.shape == (1, 3, 2, 48, 64) and torch.equal(s2[0], s)


def test_silhouette_errors(mesh):
    rig = small_rig()
    with pytest.raises(ShapeError):
        render_silhouettes(torch.zeros(5, 2), torch.tensor([[0, 1, 2]]), rig)
    with pytest.raises(ShapeError):
        render_silhouettes(torch.zeros(5, 3), torch.tensor([[0, 1, 7]]), rig)
    mixed = CameraRig(rig.K, rig.R, rig.t, [64, 32], [48, 24])
    with pytest.raises(ShapeError):
        render_silhouettes(mesh.vertices, mesh.faces, mixed)


# --------------------------------------------------------------------------- colour
def test_painter_nearest_face_wins_and_shading():
    rig = front_rig()
    K = rig.K[0].numpy()

    def lift(uv, z):
        uv = np.asarray(uv, dtype=np.float64)
        z = np.broadcast_to(np.asarray(z, dtype=np.float64), (len(uv),))[:, None]
        return np.concatenate([(uv - K[:2, 2]) / K[0, 0] * z, z - 2.0], 1)

    A = [[5.3, 4.7], [35.2, 5.4], [4.85, 25.1]]  # no pixel centre on an edge
    B = [[8.1, 3.6], [38.3, 12.2], [10.4, 28.3]]
    near = lift(A, 1.0)
    far = lift(B, [1.7, 2.4, 2.1])  # tilted
    # vertex orders: both face the camera (normal towards −z); light from the camera side
    faces = torch.tensor([[0, 2, 1], [3, 5, 4]])
    assert np.cross(near[2] - near[0], near[1] - near[0])[2] < 0
    far_n = np.cross(far[2] - far[0], far[1] - far[0])
    far_n /= np.linalg.norm(far_n)
    assert far_n[2] < 0
    shade = 0.25 + 0.75 * max(0.0, float(-far_n[2]))
    assert shade < 0.99
    colours = np.array([[200, 40, 40], [40, 40, 200]], dtype=np.uint8)
    bg = np.full((1, 30, 40, 3), 7, dtype=np.uint8)
    u, w = np.meshgrid(np.arange(40), np.arange(30))
    c = np.stack([u.ravel(), w.ravel()], 1)
    a = MplPath(A).contains_points(c).reshape(30, 40)
    b = MplPath(B).contains_points(c).reshape(30, 40)
    only_far = b & ~a
    assert (a & b).sum() > 20 and only_far.sum() > 10
    v = torch.tensor(np.concatenate([near, far]))
    for order in ([0, 1], [1, 0]):  # the result must not depend on the face order
        img = render_colour(v, faces[order], colours[order], rig, bg, light_dir=(0, 0, -1),
                            ambient=0.25)[0]
        assert (img[a] == [200, 40, 40]).all()  # lit head-on: full colour; the near face wins
        want = np.round(np.array([40, 40, 200]) * shade)
        assert np.abs(img[only_far].astype(float) - want).max() <= 1
        assert (img[~(a | b)] == 7).all()


def test_body_colour_shows_part_colours(mesh):
    x = torch.zeros(1, 31)
    v = mesh.posed_vertices(x)[0]
    rig = small_rig(size=(80, 60), focal=75.0)
    parts = mesh.part_colors()
    face_col = parts[mesh.face_bone.numpy()]
    bg = np.zeros((2, 60, 80, 3), dtype=np.uint8)
    img = render_colour(v, mesh.faces, face_col, rig, bg, ambient=1.0)
    sil = render_silhouettes(v, mesh.faces, rig).numpy()
    assert img.shape == (2, 60, 80, 3) and img.dtype == np.uint8
    covered = img.any(-1)
    assert np.array_equal(covered, sil)
    # without shading every body pixel has exactly one part's colour
    pix = img[sil]
    match = (pix[:, None, :] == parts[None]).all(-1)
    assert match.any(1).all()
    seen = {mesh.skeleton.bone_names[b] for b in np.nonzero(match.any(0))[0]}
    assert {"pelvis", "chest", "head", "left_thigh", "right_thigh", "left_shin"} <= seen
    # shaded: every body pixel is its part colour times a factor in [ambient, 1]
    shaded = render_colour(v, mesh.faces, face_col, rig, bg, ambient=0.3)[sil].astype(float)
    k = match.argmax(1)
    ratio = shaded / np.maximum(parts[k].astype(float), 1)
    big = parts[k] >= 60
    assert np.all((ratio[big] >= 0.3 - 0.02) & (ratio[big] <= 1 + 0.01))


def test_make_background():
    a = make_background((64, 48), seed=3, n_cameras=3)
    assert a.shape == (3, 48, 64, 3) and a.dtype == np.uint8
    assert np.array_equal(a, make_background((64, 48), seed=3, n_cameras=3))
    assert not np.array_equal(a[0], a[1])
    assert not np.array_equal(a, make_background((64, 48), seed=4, n_cameras=3))
    assert a.reshape(3, -1).std(1).min() > 5  # textured, not flat
    with pytest.raises(ShapeError):
        make_background((0, 48))


def test_colour_errors(mesh):
    rig = small_rig()
    with pytest.raises(ShapeError):
        render_colour(mesh.vertices, mesh.faces, np.zeros((3, 3), np.uint8), rig)
    with pytest.raises(ShapeError):
        render_colour(mesh.vertices, mesh.faces, np.zeros((mesh.n_faces, 3), np.uint8), rig,
                      background=np.zeros((1, 48, 64, 3), np.uint8))
