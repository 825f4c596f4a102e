"""Body fit: the smooth silhouette energy is lowest near the truth, and the fit recovers a perturbed
pose and the subject's height from masks rendered by the package's rasteriser."""

import math

import pytest
import torch

from posenet_hybrid.body.kinematics import KinematicChain
from posenet_hybrid.body.shape import BodyShape
from posenet_hybrid.data.procedural import procedural_motion
from posenet_hybrid.data.render import render_silhouettes
from posenet_hybrid.data.rigs import indoor_rig
from posenet_hybrid.errors import ConfigError, ShapeError
from posenet_hybrid.geometry import so3
from posenet_hybrid.tracking.bodyfit import FitSettings, SilhouetteFitEnergy, fit_body, masks_have_clutter

CHEAP = dict(samples=500, observed=120, iterations=60, lr=0.02)


@pytest.fixture(scope="module")
def scene():
    truth = BodyShape(1.05, {}, {"thigh": 1.2, "chest": 1.15})
    body = truth.body()
    x = procedural_motion("walking", 0.5).poses[8:9].double()
    rig = indoor_rig(seed=0, centre=(float(x[0, 0]), float(x[0, 1])), aim_height=0.9).double()
    masks = render_silhouettes(body.posed_vertices(x.float(), skinning=True), body.faces, rig)
    return truth, x, rig, masks


def test_energy_prefers_the_truth(scene):
    truth, x, rig, masks = scene
    from posenet_hybrid.body.mesh import BodyMesh

    body = truth.body()
    E0 = SilhouetteFitEnergy(rig, masks, 150, 20.0, (0.5, 0.5), 0, torch.float64)
    spacing = math.sqrt(float(body.face_geometry()[1].sum()) / 600)
    E = lambda p: E0(p, spacing=spacing)
    S = body.surface_samples(600, 0)
    p0 = body.pose_samples(S, x.float())[0].double()
    moved = x.clone()
    moved[0, :3] += torch.tensor([0.08, 0.0, 0.0], dtype=torch.float64)
    p1 = body.pose_samples(S, moved.float())[0].double()
    bent = x.clone()
    bent[0, 6 + 20] += 0.8  # one joint far off
    p2 = body.pose_samples(S, bent.float())[0].double()
    e = E(torch.stack([p0, p1, p2]))
    assert e.shape == (3,) and bool(e[0] < e[1]) and bool(e[0] < e[2])
    thin = BodyMesh(truth.skeleton(), shape=0.7)
    p3 = thin.pose_samples(thin.surface_samples(600, 0), x.float())[0].double()
    sp = math.sqrt(float(thin.face_geometry()[1].sum()) / 600)
    assert float(E0(p3[None], spacing=sp)[0]) > float(e[0])  # too thin: the image → model term grows
    # without the sample discs a thin body scores better than the true one (the bias they remove)
    assert float(E0(p3[None])[0]) < float(E0(p0[None])[0])


def test_fit_recovers_pose_and_height(scene):
    truth, x, rig, masks = scene
    start = x[0].clone()
    start[6:] = 0.0                   # limbs neutral
    start[:3] += torch.tensor([0.05, -0.04, 0.0], dtype=torch.float64)
    res = fit_body(rig, masks, start, FitSettings(**CHEAP, frames=1), fit_shape=True)
    assert res.energy < 0.6 * res.energy_start and res.poses.shape == (1, 31)
    sk = res.shape.skeleton()
    j_fit = KinematicChain(sk, torch.float64).joint_positions(res.poses)
    j_true = KinematicChain(truth.skeleton(), torch.float64).joint_positions(x)
    j_start = KinematicChain(sk, torch.float64).joint_positions(start[None])
    err = float((j_fit - j_true).norm(dim=-1).mean())
    assert err < 0.6 * float((j_start - j_true).norm(dim=-1).mean())
    assert abs(res.shape.height_scale / truth.height_scale - 1) < 0.06
    assert torch.isfinite(res.poses).all() and all(math.isfinite(v) for v in res.history)


def test_pose_fit_of_several_frames_fits_each_frame_alone(scene):
    """A pose-only fit of F frames in one batch minimises the sum of their energies: frame 0 comes
    out as from a fit of frame 0 alone (Adam is per coordinate; frame 0 draws the same observed
    pixels), and no frame's start moves another frame's result."""
    truth, x, rig, masks = scene
    g = torch.Generator().manual_seed(5)
    starts = x[0].expand(2, -1).clone()
    starts[:, 6:] += 0.1 * torch.randn(2, starts.shape[1] - 6, generator=g, dtype=torch.float64)
    starts[1, :3] += torch.tensor([0.04, 0.0, 0.0], dtype=torch.float64)
    both = masks.expand(2, -1, -1, -1)
    cfg = FitSettings(samples=300, observed=80, iterations=15, lr=0.02)
    sk = truth.skeleton()
    batch = fit_body(rig, both, starts, cfg, fit_shape=False, shape=truth, skeleton=sk).poses
    alone = fit_body(rig, both[:1], starts[0], cfg, fit_shape=False, shape=truth, skeleton=sk).poses
    assert torch.allclose(batch[0], alone[0], atol=1e-9)
    assert not torch.allclose(alone[0], starts[0], atol=1e-3)   # it did move
    other = starts.clone()
    other[1, 6:] += 0.2
    moved = fit_body(rig, both, other, cfg, fit_shape=False, shape=truth, skeleton=sk).poses
    assert torch.allclose(moved[0], batch[0], atol=1e-9) and not torch.allclose(moved[1], batch[1], atol=1e-3)


def test_bad_input(scene):
    truth, x, rig, masks = scene
    with pytest.raises(ShapeError):
        fit_body(rig, masks, torch.zeros(2, 31), FitSettings(**CHEAP))
    with pytest.raises(ShapeError):
        SilhouetteFitEnergy(rig, masks[:, :3], 10)
    with pytest.raises(ConfigError):
        FitSettings(weights=[0.0, 0.0])
    with pytest.raises(ConfigError, match="robust"):
        FitSettings(robust="maybe")
    with pytest.raises(ConfigError, match="trim"):
        FitSettings(trim=1.0)


def test_clutter_detection_counts_foreground_outside_the_person():
    m = torch.zeros(2, 60, 80, dtype=torch.bool)
    m[:, 10:50, 30:45] = True                     # one person-sized region: 600 px
    assert not masks_have_clutter(m)
    m[1, 2:4, 2:4] = True                         # 4 px speck: 0.7 % of the foreground
    assert not masks_have_clutter(m)
    m[1, 52:58, 60:70] = True                     # a 60 px blob apart from the person: 9 %
    assert masks_have_clutter(m) and not masks_have_clutter(m, fraction=0.2)


def test_trimmed_image_to_model_term_is_the_mean_of_the_nearest_pixels(scene):
    # brute force: per camera, the distances of the observed pixels to the nearest projected sample,
    # truncated, sorted, the smallest (1 − trim) share averaged
    truth, x, rig, masks = scene
    body = truth.body()
    pts = body.pose_samples(body.surface_samples(300, 0), x.float())[0].double()
    pts = pts + torch.tensor([0.03, 0.0, 0.0], dtype=torch.float64)   # off the masks a little
    E = SilhouetteFitEnergy(rig, masks, 100, 20.0, (0.0, 1.0), 0, torch.float64, trim=0.35)
    uv, _ = rig.project_with_depth(pts[None])                            # (1, 1, C, N, 2)
    want = []
    for c in range(len(rig)):
        if not bool(masks[0, c].any()):
            continue
        d = torch.cdist(E.fg[0, c], uv[0, 0, c]).min(-1).values.clamp(max=20.0) / 20.0
        want.append(d.sort().values[: round(0.65 * 100)].mean())
    got = float(E(pts[None])[0])
    assert abs(got - float(torch.stack(want).mean())) < 1e-9
    plain = SilhouetteFitEnergy(rig, masks, 100, 20.0, (0.0, 1.0), 0, torch.float64)
    assert got < float(plain(pts[None])[0])


def _angle_deg(A, B):
    return torch.rad2deg(so3.log(A.mT @ B).norm(dim=-1))


@pytest.fixture(scope="module")
def imu_scene():
    """Three frames of a walk with exact masks and four limb sensors at random mountings; the
    sensors' orientations are the truth's, ``R_TS = R_TB(x) R_BS`` (Eq. 4.9)."""
    truth = BodyShape(1.0, {}, {})
    body = truth.body()
    x = procedural_motion("walking", 1.0).poses[[4, 16, 28]].double()
    rig = indoor_rig(seed=1, centre=(float(x[:, 0].mean()), float(x[:, 1].mean())), aim_height=0.9).double()
    masks = torch.stack([render_silhouettes(body.posed_vertices(x[k:k + 1].float(), skinning=True),
                                            body.faces, rig)[0] for k in range(3)])
    sk = truth.skeleton()
    bones = torch.tensor([sk.bone_names.index(n) for n in ("left_shin", "right_shin", "left_forearm",
                                                          "right_forearm")])
    g = torch.Generator().manual_seed(3)
    R_BS = so3.exp(torch.randn(4, 3, generator=g, dtype=torch.float64) * 1.5)
    R_TS = KinematicChain(sk, torch.float64).bone_rotations(x)[:, bones] @ R_BS
    return truth, x, rig, masks, bones, R_BS, R_TS


def test_sensor_term_fits_the_offsets_shared_by_the_frames(imu_scene):
    """From offsets 25° off and limbs 0.15 rad off, the fit with the IMUs brings every offset
    closer to the truth (brute-force reference: the true mounting of the synthetic sensors), and
    the fitted frames' bones carry the sensors' measured orientations."""
    truth, x, rig, masks, bones, R_BS, R_TS = imu_scene
    g = torch.Generator().manual_seed(4)
    axis = torch.nn.functional.normalize(torch.randn(4, 3, generator=g, dtype=torch.float64), dim=-1)
    R0 = R_BS @ so3.exp(axis * math.radians(25.0))
    start = x.clone()
    start[:, 6:] += 0.15 * torch.randn(3, x.shape[1] - 6, generator=g, dtype=torch.float64)
    cfg = FitSettings(samples=600, observed=150, iterations=150, lr=0.01)
    sk = truth.skeleton()
    res = fit_body(rig, masks, start, cfg, fit_shape=False, shape=truth, skeleton=sk, imu=(bones, R_TS, R0))
    before, after = _angle_deg(R0, R_BS), _angle_deg(res.sensor_offsets, R_BS)
    assert res.sensor_offsets.shape == (4, 3, 3) and bool((after < 0.5 * before).all()), (before, after)
    R_fit = KinematicChain(sk, torch.float64).bone_rotations(res.poses)[:, bones] @ res.sensor_offsets
    assert float(_angle_deg(R_fit, R_TS).mean()) < 8.0
    plain = fit_body(rig, masks, start, cfg, fit_shape=False, shape=truth, skeleton=sk)
    assert plain.sensor_offsets is None


def test_sensor_term_skips_lost_samples_and_checks_shapes(imu_scene):
    truth, x, rig, masks, bones, R_BS, R_TS = imu_scene
    lost = R_TS.clone()
    lost[1, 2] = float("nan")                       # one sensor without a sample in frame 1
    cfg = FitSettings(samples=300, observed=80, iterations=5, lr=0.01)
    res = fit_body(rig, masks, x, cfg, fit_shape=False, shape=truth, skeleton=truth.skeleton(),
                   imu=(bones, lost, R_BS))
    assert torch.isfinite(res.sensor_offsets).all() and torch.isfinite(res.poses).all()
    assert float(_angle_deg(res.sensor_offsets, R_BS).max()) < 3.0   # started at the truth: stays
    with pytest.raises(ShapeError, match="imu"):
        fit_body(rig, masks, x, cfg, fit_shape=False, imu=(bones, R_TS[:2], R_BS))
