"""The benchmark generator end to end: self-consistency of the data (silhouettes re-rendered from
the ground truth, IMU truth = forward kinematics · R_BS, accelerations = second differences of the
sensor points), the BENCHMARK.md suite settings, determinism and real mocap (the command's parser:
tests/cli/test_synth.py)."""

import math

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from posenet_hybrid.body.kinematics import KinematicChain
from posenet_hybrid.body.mesh import BodyMesh
from posenet_hybrid.body.presets import thesis31
from posenet_hybrid.data import SyntheticSequence
from posenet_hybrid.data.procedural import procedural_motion
from posenet_hybrid.data.render import render_silhouettes
from posenet_hybrid.data.synth import make_sequence, read_mocap, synthesize
from posenet_hybrid.errors import ConfigError, FormatError, ShapeError
from posenet_hybrid.sensors.imu import sensor_rest_positions


@pytest.fixture(scope="module")
def indoor():
    return make_sequence(procedural_motion("walking", 1.0, 40), "indoor", seed=3, frames=16)


@pytest.fixture(scope="module")
def outdoor():
    return make_sequence(procedural_motion("jogging", 2.0, 40), "outdoor", seed=4, frames=60)


def angles_deg(q1, q2):
    """Geodesic angles (degrees) between (w, x, y, z) quaternions, via scipy."""
    r1 = Rotation.from_quat(q1.reshape(-1, 4)[:, [1, 2, 3, 0]].numpy())
    r2 = Rotation.from_quat(q2.reshape(-1, 4)[:, [1, 2, 3, 0]].numpy())
    return np.degrees((r1.inv() * r2).magnitude())


def expected_accel(seq):
    """Specific force R_TSᵀ(a − g) (m/s²) of every sensor on the video clock, from the ground truth
    (central second differences of the posed sensor points), frames 1..T−2."""
    skel = seq.skeleton
    chain = KinematicChain(skel).double()
    idx = seq.rig.bone_index(skel, "all")
    G = chain(seq.ground_truth.poses)[:, idx]
    p0 = sensor_rest_positions(skel, idx)
    p = (G[..., :3, :3] @ p0[..., None])[..., 0] + G[..., :3, 3]
    a = (p[2:] - 2 * p[1:-1] + p[:-2]) * seq.fps**2
    R = Rotation.from_quat(seq.ground_truth.sensor_quats[1:-1].reshape(-1, 4)[:, [1, 2, 3, 0]]
                           .numpy()).as_matrix().reshape(*a.shape[:2], 3, 3)
    return np.einsum("tsji,tsj->tsi", R, a.numpy() - np.array([0.0, 0.0, -9.81]))


def check_ground_truth(seq):
    gt = seq.ground_truth
    chain = KinematicChain(seq.skeleton).double()
    assert torch.allclose(gt.joints, chain.joint_positions(gt.poses), atol=1e-10)
    assert torch.allclose(gt.bone_rotations, chain.bone_rotations(gt.poses), atol=1e-10)
    idx = seq.rig.bone_index(seq.skeleton, "all")
    R_TS = chain.bone_rotations(gt.poses)[:, idx] @ gt.R_BS
    R_q = Rotation.from_quat(gt.sensor_quats.reshape(-1, 4)[:, [1, 2, 3, 0]].numpy()).as_matrix()
    assert np.allclose(R_q.reshape(R_TS.shape), R_TS.numpy(), atol=1e-9)


def check_silhouettes_exact(seq):
    mesh = BodyMesh(seq.skeleton)
    v = mesh.posed_vertices(seq.ground_truth.poses.float(), skinning=True)
    assert torch.equal(render_silhouettes(v, mesh.faces, seq.cameras_true), seq.silhouettes)


# --------------------------------------------------------------------------- indoor
def test_indoor_layout(indoor):
    s = indoor
    assert s.silhouettes.shape == (16, 8, 240, 320) and s.silhouettes.dtype == torch.bool
    assert s.imu.quats.shape == (16, 5, 4) and s.imu.names == s.rig.names("tracking")
    assert s.validation_imu is None and s.images is None
    assert s.rig.sensors == {"left_shin": "left_shin", "right_shin": "right_shin",
                             "left_hand": "left_hand", "right_hand": "right_hand", "neck": "neck"}
    for k in ("K", "R", "t"):  # the tracker gets the exact calibration
        assert torch.equal(getattr(s.cameras, k), getattr(s.cameras_true, k))
    m = s.meta
    assert m["benchmark_version"] == 1 and m["suite"] == "indoor" and m["fps"] == 40.0
    assert m["frames"] == 16 and m["camera_imu_offset_frames"] == 0 and m["n_cameras"] == 8
    assert m["imu_noise"]["kappa"] == 10000.0 and m["imu_noise"]["latency_ms"] == 0
    assert m["silhouette_noise"] is None and m["calibration_error"] is None
    assert len(m["body_fully_visible"]) == 8 and min(m["body_fully_visible"]) == 1.0


def test_indoor_data_is_self_consistent(indoor):
    check_ground_truth(indoor)
    check_silhouettes_exact(indoor)  # exact masks, rebuilt from the stored ground truth
    # the rig is centred on the motion and looks at its mid-height
    c = indoor.cameras_true.centers.double()
    centre = torch.tensor(indoor.meta["rig"]["cameras"]["centre"][:2], dtype=torch.float64)
    assert torch.allclose((c[:, :2] - centre).norm(dim=1), torch.full((8,), 4.0,
                                                                      dtype=torch.float64),
                          atol=1e-4)


def test_indoor_imu_noise_and_sync(indoor):
    gt = indoor.ground_truth
    k = len(indoor.imu.names)
    ang = angles_deg(indoor.imu.quats, gt.sensor_quats[:, :k])
    assert 1.2 < ang.mean() < 2.5  # κ = 10,000: mean ≈ 1.8°
    assert ang.max() < 8
    acc = expected_accel(indoor)[:, :k]
    assert np.allclose(indoor.imu.accel[1:-1].numpy(), acc, atol=1e-6)  # same clock


# --------------------------------------------------------------------------- outdoor
def test_outdoor_layout_and_calibration(outdoor):
    s = outdoor
    assert s.silhouettes.shape == (60, 4, 240, 320)
    assert s.validation_imu is not None
    assert s.validation_imu.names == ("chest", "left_upper_arm", "right_upper_arm", "left_thigh",
                                      "right_thigh")
    assert s.ground_truth.sensor_names == s.imu.names + s.validation_imu.names
    R0, R1 = s.cameras_true.R.double().numpy(), s.cameras.R.double().numpy()
    ang = np.degrees(Rotation.from_matrix(np.einsum("cji,cjk->cik", R0, R1)).magnitude())
    assert np.allclose(ang, 0.3, atol=1e-3)
    dc = (s.cameras.centers - s.cameras_true.centers).double().norm(dim=1)
    assert torch.allclose(dc, torch.full((4,), 0.015, dtype=torch.float64), atol=1e-5)
    m = s.meta
    assert m["camera_imu_offset_frames"] == 1 and m["imu_noise"]["kappa"] == 1000.0
    assert m["silhouette_noise"]["hole_fraction"] == 0.05
    assert m["silhouette_noise"]["broken"] == [] or len(m["silhouette_noise"]["broken"]) == 1


def test_outdoor_data_is_self_consistent(outdoor):
    check_ground_truth(outdoor)
    mesh = BodyMesh(outdoor.skeleton)
    v = mesh.posed_vertices(outdoor.ground_truth.poses.float(), skinning=True)
    clean = render_silhouettes(v, mesh.faces, outdoor.cameras_true).numpy()
    noisy = outdoor.silhouettes.numpy()
    assert not np.array_equal(clean, noisy)
    inter = (clean & noisy).sum((-1, -2))
    assert np.median(inter / clean.sum((-1, -2))) > 0.5  # noisy, but of this body


def test_outdoor_imu_lags_video_by_one_frame(outdoor):
    acc = expected_accel(outdoor)  # video frames 1..T−2
    k = len(outdoor.imu.names)
    a = outdoor.imu.accel.numpy()
    # imu[t] was measured at video frame t − 1: imu[2..T−1] matches truth[1..T−2]
    assert np.allclose(a[2:, :], acc[:, :k], atol=1e-6)
    assert not np.allclose(a[1:-1], acc[:, :k], atol=1e-2)
    assert np.allclose(outdoor.validation_imu.accel.numpy()[2:], acc[:, k:], atol=1e-6)


def test_outdoor_orientations_lag_and_heading(outdoor):
    """Orientation stream: 1 frame camera–IMU offset + 25 ms (1 frame) latency, 5° heading."""
    gt = outdoor.ground_truth.sensor_quats[:, :5]
    q = outdoor.imu.quats
    half = math.radians(5.0) / 2
    rz = torch.tensor([math.cos(half), 0.0, 0.0, math.sin(half)], dtype=torch.float64)
    from posenet_hybrid.geometry.quaternion import multiply

    corrected = multiply(rz.expand_as(q), q)  # undo R_TI = Rz(−5°)
    T = len(q)
    means = [angles_deg(corrected[4:], gt[4 - lag:T - lag]).mean() for lag in range(5)]
    assert int(np.argmin(means)) == 2
    assert 4.0 < means[2] < 8.0  # κ = 1,000: mean ≈ 5.8°
    raw = angles_deg(q[4:], gt[2:T - 2]).mean()
    assert raw > means[2]  # the heading offset is there


def test_outdoor_images_illumination():
    s = make_sequence(procedural_motion("walking", 0.5, 40), "outdoor", seed=9, frames=5,
                      images=True)
    g = np.array(s.meta["illumination_gains"])
    assert g.shape == (5,) and np.all((g >= 0.75) & (g <= 1.25))
    from posenet_hybrid.data.render import make_background

    bg = make_background((320, 240), s.meta["seeds"]["background"], 4)
    frame = s.images[3]
    assert frame.shape == (4, 240, 320, 3)
    # away from the exactly rendered body, every pixel is the background times the gain
    mesh = BodyMesh(s.skeleton)
    body = render_silhouettes(mesh.posed_vertices(s.ground_truth.poses[3:4].float(),
                                                  skinning=True), mesh.faces,
                              s.cameras_true)[0].numpy()
    far = ~body
    want = np.clip(np.round(bg.astype(float) * g[3]), 0, 255)
    assert np.array_equal(frame[far], want[far])
    assert not np.array_equal(frame[body], want[body])


# --------------------------------------------------------------------------- determinism, errors
def test_deterministic_from_seed():
    m = procedural_motion("kicks", 0.4, 40)
    a = make_sequence(m, "outdoor", seed=1, frames=8)
    b = make_sequence(m, "outdoor", seed=1, frames=8)
    c = make_sequence(m, "outdoor", seed=2, frames=8)
    assert torch.equal(a.silhouettes, b.silhouettes) and torch.equal(a.cameras.R, b.cameras.R)
    assert torch.equal(torch.nan_to_num(a.imu.quats), torch.nan_to_num(b.imu.quats))
    assert not torch.equal(a.silhouettes, c.silhouettes)
    assert not torch.equal(a.imu.quats, c.imu.quats)


def test_make_sequence_errors():
    m = procedural_motion("walking", 0.25, 40)  # 10 frames
    with pytest.raises(ConfigError):
        make_sequence(m, "space")
    with pytest.raises(ConfigError):
        make_sequence(m, "indoor", frames=0)
    with pytest.raises(ShapeError):
        make_sequence(m, "outdoor", frames=10)  # needs 10 + 1 offset frame
    assert make_sequence(m, "outdoor").meta["frames"] == 9


@pytest.mark.parametrize("suite", ["indoor", "outdoor"])
def test_image_size_scales_the_cameras_and_the_masks(suite):
    """A 640×480 sequence (speed measurements): masks of that size, focal lengths doubled against
    the 320×240 rig of the same seed, the principal point at the image centre, the same camera
    poses, and a body whose silhouette covers about 4× the pixels."""
    m = procedural_motion("walking", 0.3, 40)
    small = make_sequence(m, suite, seed=3, frames=4)
    big = make_sequence(m, suite, seed=3, frames=4, image_size=(640, 480))
    assert big.silhouettes.shape[-2:] == (480, 640) and big.meta["image_size"] == [640, 480]
    torch.testing.assert_close(big.cameras.K[:, :2, :2], 2 * small.cameras.K[:, :2, :2], rtol=1e-6,
                               atol=1e-3)                                 # focal lengths
    centre = torch.tensor([319.5, 239.5])                                # pixel centres: (W - 1) / 2
    torch.testing.assert_close(big.cameras.K[:, :2, 2], centre.expand(len(big.cameras), 2).to(big.cameras.K))
    torch.testing.assert_close(big.cameras.R, small.cameras.R)
    ratio = float(big.silhouettes[0].float().sum() / small.silhouettes[0].float().sum())
    if suite == "indoor":     # exact masks
        assert 3.5 < ratio < 4.5
    else:                     # clutter blobs and holes keep their size in pixels (BENCHMARK.md)
        assert 2.0 < ratio < 4.5
    for bad in ((640,), (640, 8), (640.0, 480), "640x480"):
        with pytest.raises(ConfigError, match="image_size"):
            make_sequence(m, suite, frames=4, image_size=bad)


def test_resamples_to_40_fps():
    m = procedural_motion("walking", 0.5, 120)
    s = make_sequence(m, "indoor", frames=12)
    assert s.fps == 40.0 and s.imu.fps == 40.0
    assert torch.allclose(s.ground_truth.poses, m.poses[:36:3].double(), atol=1e-9)


def test_read_mocap_errors(tmp_path):
    with pytest.raises(FormatError):
        read_mocap(tmp_path / "nothing.bvh")
    (tmp_path / "x.c3d").write_text("")
    with pytest.raises(FormatError, match="unknown mocap format"):
        read_mocap(tmp_path / "x.c3d")
    (tmp_path / "clip.txt").write_text("1,2,3\n")
    with pytest.raises(FormatError, match="cmu38_skeleton.json"):
        read_mocap(tmp_path / "clip.txt")
    (tmp_path / "a.amc").write_text("")
    with pytest.raises(FormatError, match="asf"):
        read_mocap(tmp_path / "a.amc")
    # synthesize checks every file before it starts the first sequence
    (tmp_path / "fine.bvh").write_text("not even parsed")
    with pytest.raises(FormatError, match="x.c3d"):
        synthesize([tmp_path / "fine.bvh", tmp_path / "x.c3d"], "indoor", tmp_path / "out")
    assert not (tmp_path / "out").exists()
    with pytest.raises(ConfigError):
        synthesize([tmp_path / "fine.bvh"], "attic", tmp_path / "out")


# --------------------------------------------------------------------------- real mocap


def test_read_mocap_dispatch(mocap):
    files = {"cmu_bvh/walk/07_01.bvh": 38, "cmu38_expmap/train/walking/walking_1.txt": 38,
             "deepmimic/humanoid3d_jog.txt": 18}
    for rel, joints in files.items():
        p = mocap / rel
        if not p.is_file():
            pytest.skip(f"{p} is missing")
        m = read_mocap(p)
        assert m.skeleton.n_joints == joints and len(m) > 10
        heights = m.joint_positions()[0].numpy()
        assert 1.0 < np.ptp(heights, axis=0).max() < 2.2  # metres: a human


@pytest.mark.slow
def test_read_mocap_asf_amc(mocap):
    m = read_mocap(mocap / "cmu_asfamc" / "test.amc")
    assert m.skeleton.n_joints == 38 and len(m) == 2751


@pytest.mark.slow
def test_synthesize_real_bvh_through_cli(mocap, tmp_path):
    from posenet_hybrid.cli import build_parser

    src = mocap / "cmu_bvh" / "walk" / "07_01.bvh"
    args = build_parser().parse_args(["synth", "--suite", "indoor", "--mocap", str(src), "--out",
                          str(tmp_path), "--frames", "20", "--seed", "5"])
    assert args.func(args) == 0
    seq = SyntheticSequence.load(tmp_path / "indoor_07_01")
    assert seq.meta["source"] == str(src) and seq.meta["seed"] == 5 and len(seq) == 20
    assert seq.meta["retarget_error_m"] < 0.05
    # retargeted: the subject's own proportions, not the default thesis31
    assert not torch.allclose(seq.skeleton.rest_positions, thesis31().rest_positions, atol=1e-3)
    check_ground_truth(seq)
    check_silhouettes_exact(seq)


@pytest.mark.slow
def test_synthesize_outdoor_mixed_formats(mocap, tmp_path):
    files = [mocap / "deepmimic" / "humanoid3d_jog.txt",
             mocap / "cmu38_expmap" / "train" / "walking" / "walking_1.txt"]
    files.append(files[0])  # the same stem twice: the folder name and a counter tell them apart
    out = synthesize(files, "outdoor", tmp_path, frames=12, seed=3, progress=False)
    assert [p.name for p in out] == ["outdoor_deepmimic_humanoid3d_jog", "outdoor_walking_1",
                                     "outdoor_deepmimic_humanoid3d_jog_2"]
    for i, d in enumerate(out):
        seq = SyntheticSequence.load(d)
        assert seq.meta["seed"] == 3 + i and seq.validation_imu is not None
        check_ground_truth(seq)
        assert np.allclose(seq.imu.accel.numpy()[2:], expected_accel(seq)[:, :5], atol=1e-5)


# --------------------------------------------------------------------------- benchmark version 2
def test_version_2_gives_the_template_and_an_approximate_start(tmp_path):
    import math

    from posenet_hybrid.body.pose import heading
    from posenet_hybrid.body.presets import thesis31
    from posenet_hybrid.body.shape import BodyShape
    from posenet_hybrid.data.procedural import procedural_motion
    from posenet_hybrid.data.sequence import SyntheticSequence
    from posenet_hybrid.data.synth import make_sequence

    seq = make_sequence(procedural_motion("walking", 0.3), "indoor", seed=5, frames=3, version=2)
    m = seq.meta
    assert m["benchmark_version"] == 2 and m["start_pose"] == "approximate" and m["body"]["given"] is False
    t = thesis31()
    assert torch.equal(seq.skeleton.rest_positions, t.rest_positions)  # the tracker gets the template
    sub = BodyShape.from_dict(m["body"]["subject"])
    assert 0.92 <= sub.height_scale <= 1.08
    assert all(0.95 <= v <= 1.05 for v in sub.lengths.values())
    assert all(0.75 <= v <= 1.30 for v in sub.radii.values())
    gt = seq.ground_truth
    assert torch.allclose(gt.rest_positions, sub.rest_positions())  # the subject's body, stored
    assert torch.allclose(gt.radius_scale, torch.tensor([sub.radii[b.replace("left_", "").replace(
        "right_", "")] for b in t.bone_names], dtype=torch.float64))
    # the start: neutral angles, no tilt, root within 4 sigma, heading within 30 degrees
    x0 = seq.start_pose
    assert (x0[6:] == 0).all()
    from posenet_hybrid.body.kinematics import KinematicChain

    root = KinematicChain(t, torch.float64).joint_positions(x0[None])[0, 0]
    off = root - gt.joints[0, 0]
    assert float(off[:2].abs().max()) < 0.4 and abs(float(off[2])) < 0.2
    dyaw = (float(heading(x0) - heading(gt.poses[0])) + math.pi) % (2 * math.pi) - math.pi
    assert abs(math.degrees(dyaw)) <= 30.0 + 1e-6
    # the subject's feet stay on the ground (the root was re-based for the subject's legs)
    assert float(gt.joints[0, :, 2].min()) < 0.08
    back = SyntheticSequence.load(seq.save(tmp_path / "v2"))
    assert torch.equal(back.start_pose, seq.start_pose) and back.meta["benchmark_version"] == 2
    assert torch.equal(back.skeleton.rest_positions, t.rest_positions)
    assert torch.allclose(back.ground_truth.radius_scale, gt.radius_scale)
    # version 1 is unchanged: the subject's body and the true first pose
    v1 = make_sequence(procedural_motion("walking", 0.3), "indoor", seed=5, frames=3)
    assert v1.meta["start_pose"] == "exact" and torch.equal(v1.start_pose, v1.ground_truth.poses[0])
