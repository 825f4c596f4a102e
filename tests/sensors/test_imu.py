"""IMU rig, offsets (Eq. 4.9), residuals (Eq. 4.25–4.28) and the synthetic IMU, checked against
scipy rotations, analytic kinematics, numerical integrals and finite differences."""

import json
import math
import warnings

import numpy as np
import pytest
import torch
from scipy import integrate
from scipy.spatial.transform import Rotation, Slerp

from posenet_hybrid.body.kinematics import KinematicChain
from posenet_hybrid.body.motion import Motion
from posenet_hybrid.body.presets import thesis31
from posenet_hybrid.errors import ConfigError, FormatError
from posenet_hybrid.geometry.distances import quaternion_angle
from posenet_hybrid.sensors.imu import (
    IMUData,
    IMUNoise,
    IMURig,
    UnknownBoneError,
    estimate_offsets,
    orientation_residual,
    orientation_residual_jacobian,
    sensor_orientations,
    simulate_imu,
    synchronize,
)

G = 9.81


@pytest.fixture(scope="module")
def skel():
    return thesis31()


@pytest.fixture(scope="module")
def chain(skel):
    return KinematicChain(skel).double()


def smooth_motion(skel, T, seed=0, fps=40.0):
    """A random-walk motion (T frames, float64) with moderate angles."""
    gen = torch.Generator().manual_seed(seed)
    steps = torch.randn(T, skel.pose_dim, generator=gen, dtype=torch.float64) * 0.03
    x = torch.cumsum(steps, 0) + 0.2 * torch.randn(skel.pose_dim, generator=gen,
                                                   dtype=torch.float64)
    return Motion(skel, x, fps)


def scipy_rot(q):
    """(..., 4) (w, x, y, z) torch quaternions -> scipy Rotation (flattened)."""
    q = q.reshape(-1, 4).numpy()
    return Rotation.from_quat(q[:, [1, 2, 3, 0]])


# --------------------------------------------------------------------------- rig
def test_rig_presets_and_bone_index(skel):
    indoor = IMURig.thesis_indoor()
    assert set(indoor.bones()) == {"left_shin", "right_shin", "left_hand", "right_hand", "neck"}
    assert indoor.validation == {}
    out = IMURig.thesis_outdoor()
    assert out.bones() == ("pelvis", "left_forearm", "right_forearm", "left_shin", "right_shin")
    assert out.names()[0] == "back"
    assert set(out.bones("validation")) == {"chest", "left_upper_arm", "right_upper_arm",
                                            "left_thigh", "right_thigh"}
    for which in ("tracking", "validation", "all"):
        idx = out.bone_index(skel, which)
        assert idx.dtype == torch.long
        assert idx.tolist() == [skel.bone_index(b) for b in out.bones(which)]
    assert out.names("all") == out.names() + out.names("validation")


def test_rig_json_round_trip_and_errors(skel):
    rig = IMURig.thesis_outdoor()
    again = IMURig.from_dict(json.loads(json.dumps(rig.to_dict())))
    assert again == rig and again.names("all") == rig.names("all")
    bad = IMURig({"a": "left_shin", "b": "tail"})
    with pytest.raises(UnknownBoneError) as err:
        bad.bone_index(skel)
    assert isinstance(err.value, KeyError) and isinstance(err.value, ConfigError)
    assert "tail" in str(err.value) and "left_forearm" in str(err.value)
    with pytest.raises(ConfigError):
        IMURig({"a": "pelvis"}, {"a": "chest"})
    with pytest.raises(ConfigError):
        IMURig({})
    with pytest.raises(ConfigError):
        IMURig.from_dict({"sensor": {"a": "pelvis"}})
    with pytest.raises(ConfigError):
        IMURig({"a": 3})


def test_noise_presets_match_benchmark():
    ind, out = IMUNoise.indoor(), IMUNoise.outdoor()
    assert (ind.kappa, ind.latency_ms, ind.heading_misalignment_deg, ind.gyro_drift_deg_per_min,
            ind.mounting, ind.dropout_rate, ind.dropouts) == (10000, 0, 0, 0, True, 0, ())
    assert (out.kappa, out.latency_ms, out.heading_misalignment_deg, out.gyro_drift_deg_per_min,
            out.mounting, out.dropout_rate, out.dropouts) == (1000, 25, 5, 0.5, True, 0, ())
    assert IMUNoise.from_dict(json.loads(json.dumps(out.to_dict()))) == out
    for bad in ({"kappa": -1.0}, {"dropout_rate": 1.5}, {"latency_ms": -3.0},
                {"dropout_span": 0}, {"dropouts": (("a", 5, 2),)}):
        with pytest.raises(ConfigError):
            IMUNoise(**bad)
    with pytest.raises(ConfigError):
        IMUNoise.from_dict({"sigma": 1.0})


# --------------------------------------------------------------------------- offsets, truth
def test_offsets_from_first_frame_recover_mounting(skel, chain):
    motion = smooth_motion(skel, 30, seed=1)
    rig = IMURig.thesis_outdoor()
    data = simulate_imu(motion, rig, IMUNoise(mounting=True, seed=4), chain)
    idx = rig.bone_index(skel, "all")
    R_TB0 = chain.bone_rotations(motion.poses[:1])[0, idx]
    R_BS = estimate_offsets(data.quats[0], R_TB0)
    assert torch.allclose(R_BS, data.R_BS_true, atol=1e-12)
    ref = (Rotation.from_matrix(R_TB0.numpy()).inv() * scipy_rot(data.quats[0])).as_matrix()
    assert np.allclose(R_BS.numpy(), ref, atol=1e-12)
    assert Rotation.from_matrix(data.R_BS_true.numpy()).magnitude().min() > 1e-3  # not identity
    # Eq. (5.10) with matrices in: R_SB = R_TS(0)^T R_TB(0) is the transpose
    R_TS0 = Rotation.from_quat(data.quats[0].numpy()[:, [1, 2, 3, 0]]).as_matrix()
    R_BS_m = estimate_offsets(torch.from_numpy(R_TS0), R_TB0)
    assert torch.allclose(R_BS_m.transpose(-1, -2), torch.from_numpy(R_TS0).transpose(-1, -2)
                          @ R_TB0, atol=1e-12)


def test_predicted_orientations_equal_noise_free_measurements(skel, chain):
    motion = smooth_motion(skel, 40, seed=2)
    rig = IMURig.thesis_outdoor()
    data = simulate_imu(motion, rig, IMUNoise(mounting=True, seed=5), chain)
    R_pred = sensor_orientations(chain, motion.poses, rig, data.R_BS_true, which="all")
    assert R_pred.shape == (40, 10, 3, 3)
    R_meas = scipy_rot(data.quats).as_matrix().reshape(40, 10, 3, 3)
    assert np.allclose(R_pred.numpy(), R_meas, atol=1e-12)
    assert torch.equal(data.quats, data.truth)
    # a different pose no longer matches
    other = sensor_orientations(chain, motion.poses.flip(0), rig, data.R_BS_true, which="all")
    assert not np.allclose(other.numpy(), R_meas, atol=1e-3)


# --------------------------------------------------------------------------- noise
def vmf_mean_angle_deg(kappa):
    """Mean rotation angle of vMF quaternion noise on S^3: density ∝ exp(κ cos φ) sin²φ, θ = 2φ."""
    f = lambda phi: np.exp(kappa * (np.cos(phi) - 1)) * np.sin(phi) ** 2
    top = 40 / math.sqrt(kappa)
    num = integrate.quad(lambda p: 2 * p * f(p), 0, top, limit=200)[0]
    den = integrate.quad(f, 0, top, limit=200)[0]
    return math.degrees(num / den)


@pytest.mark.parametrize("kappa, benchmark_mean", [(1e4, 1.8), (1e3, 5.8)])
def test_vmf_noise_angle_matches_kappa(skel, chain, kappa, benchmark_mean):
    motion = smooth_motion(skel, 2000, seed=3)
    data = simulate_imu(motion, IMURig.thesis_outdoor(), IMUNoise(kappa=kappa, seed=7), chain)
    ang = torch.rad2deg(quaternion_angle(data.quats, data.truth))
    mean = float(ang.mean())
    assert abs(mean - benchmark_mean) < 0.3
    assert abs(mean - vmf_mean_angle_deg(kappa)) < 0.05
    # noise acts in the sensor frame: q̃ = q ∘ q_w (Eq. 5.34), uniform axis in the sensor frame
    local = (scipy_rot(data.truth).inv() * scipy_rot(data.quats)).as_rotvec()
    axes = local / np.linalg.norm(local, axis=1, keepdims=True)
    assert np.all(np.abs(axes.mean(0)) < 0.03)


def test_heading_misalignment_is_constant_rotation_about_z(skel, chain):
    motion = smooth_motion(skel, 50, seed=4)
    data = simulate_imu(motion, IMURig.thesis_outdoor(),
                        IMUNoise(mounting=True, heading_misalignment_deg=5.0, seed=1), chain)
    rel = (scipy_rot(data.quats) * scipy_rot(data.truth).inv()).as_rotvec(degrees=True)
    # R_IS = R_TI^T R_TS with R_TI = Rz(+5°): the stream is rotated by −5° about z (Eq. 3.12)
    assert np.allclose(rel, np.tile([0.0, 0.0, -5.0], (len(rel), 1)), atol=1e-9)


def test_latency_shifts_stream(skel, chain):
    motion = smooth_motion(skel, 60, seed=5)
    rig = IMURig.thesis_indoor()
    data = simulate_imu(motion, rig, IMUNoise(latency_ms=25.0), chain)  # 1 frame at 40 fps
    assert float(quaternion_angle(data.quats[1:], data.truth[:-1]).max()) < 1e-9
    assert float(quaternion_angle(data.quats[0], data.truth[0]).max()) < 1e-9
    assert float(quaternion_angle(data.quats[1:], data.truth[1:]).max()) > 1e-3
    half = simulate_imu(motion, rig, IMUNoise(latency_ms=12.5), chain)  # half a frame
    for s in range(len(rig.names())):
        ref = Slerp(np.arange(60), scipy_rot(half.truth[:, s]))(np.arange(1, 60) - 0.5)
        got = scipy_rot(half.quats[1:, s])
        assert np.all((got * ref.inv()).magnitude() < 1e-9)


def test_gyro_drift_grows_like_sqrt_time(skel):
    fps, minutes, rate = 10.0, 1.0, 2.0
    T = int(minutes * 60 * fps) + 1
    n = 300
    rig = IMURig({f"s{i}": "pelvis" for i in range(n)})
    motion = Motion(skel, torch.zeros(T, skel.pose_dim, dtype=torch.float64), fps)
    data = simulate_imu(motion, rig, IMUNoise(gyro_drift_deg_per_min=rate, seed=2))
    rel = (scipy_rot(data.quats) * scipy_rot(data.truth).inv()).as_rotvec(degrees=True)
    rel = rel.reshape(T, n, 3)
    assert np.allclose(rel[..., :2], 0, atol=1e-9)  # heading only (about z)
    heading = rel[..., 2]
    assert np.all(heading[0] == 0)
    var = lambda t_s: float(np.mean(heading[int(t_s * fps)] ** 2))
    assert 3.0 < var(60) / var(15) < 5.0  # var ∝ t (a linear drift would give 16)
    assert 1.5 < var(30) / var(15) < 2.5
    assert abs(math.sqrt(var(60)) - rate) < 0.2 * rate  # std after 1 min = rate


def test_dropouts_are_nan_rows_and_counted(skel, chain):
    motion = smooth_motion(skel, 400, seed=6)
    rig = IMURig.thesis_outdoor()
    noise = IMUNoise(kappa=1000.0, dropout_rate=0.1, dropout_span=4,
                     dropouts=(("back", 10, 20),), seed=3)
    data = simulate_imu(motion, rig, noise, chain)
    q, a = data.quats.numpy(), data.accel.numpy()
    rows = np.isnan(q).any(-1)
    assert np.array_equal(rows, np.isnan(q).all(-1))  # whole rows
    assert np.array_equal(rows, np.isnan(a).all(-1))
    assert np.isfinite(q[~rows]).all() and np.isfinite(a[~rows]).all()
    assert data.n_dropped == rows.sum() and np.array_equal(~rows, data.valid.numpy())
    assert rows[10:20, 0].all()
    assert 0.05 < rows.mean() < 0.2
    runs = np.diff(np.concatenate([[0], rows[:, 3].astype(int), [0]]))
    lengths = np.flatnonzero(runs == -1) - np.flatnonzero(runs == 1)
    assert lengths.min() >= 4  # spans of dropout_span frames (possibly merged)
    with pytest.raises(ConfigError):
        simulate_imu(motion, rig, IMUNoise(dropouts=(("nose", 0, 3),)), chain)


def test_simulation_is_deterministic(skel, chain):
    motion = smooth_motion(skel, 30, seed=7)
    rig = IMURig.thesis_outdoor()
    a = simulate_imu(motion, rig, IMUNoise.outdoor(seed=11), chain)
    b = simulate_imu(motion, rig, IMUNoise.outdoor(seed=11), chain)
    c = simulate_imu(motion, rig, IMUNoise.outdoor(seed=12), chain)
    assert torch.equal(a.quats, b.quats) and torch.equal(a.R_BS_true, b.R_BS_true)
    assert not torch.allclose(a.quats, c.quats)


def test_eager_noise_stream_is_said(skel, chain):
    """Without the compiled vMF sampler the noise comes from another random stream: a warning says
    the sequence is not the published one; with it, no warning."""
    from posenet_hybrid import _ext
    from posenet_hybrid.errors import PosenetWarning

    motion = smooth_motion(skel, 10, seed=7)
    rig = IMURig.thesis_outdoor()
    with _ext.disabled(), pytest.warns(PosenetWarning, match="another random stream"):
        eager = simulate_imu(motion, rig, IMUNoise.outdoor(seed=11), chain)
    if _ext.load("vmf") is not None:
        with warnings.catch_warnings():
            warnings.simplefilter("error", PosenetWarning)
            compiled = simulate_imu(motion, rig, IMUNoise.outdoor(seed=11), chain)
        assert not torch.equal(eager.quats, compiled.quats)   # the two streams differ


def test_float32_chain_and_batched_shapes(skel, chain):
    motion = smooth_motion(skel, 20, seed=12)
    rig = IMURig.thesis_indoor()
    data32 = simulate_imu(motion, rig, IMUNoise.outdoor(seed=3), KinematicChain(skel))
    data64 = simulate_imu(motion, rig, IMUNoise.outdoor(seed=3), chain)
    assert data32.quats.dtype == torch.float32 and data32.accel.dtype == torch.float32
    assert torch.allclose(data32.quats.double(), data64.quats, atol=1e-4)
    assert torch.allclose(data32.accel.double(), data64.accel, atol=1e-2)
    x = motion.poses[:6].reshape(2, 3, -1)
    R = sensor_orientations(chain, x, rig, data64.R_BS_true)
    J = orientation_residual_jacobian(chain, x, rig, data64.R_BS_true)
    assert R.shape == (2, 3, 5, 3, 3) and J.shape == (2, 3, 5, 9, skel.pose_dim)
    flat = orientation_residual_jacobian(chain, x.reshape(6, -1), rig, data64.R_BS_true)
    assert torch.equal(J.reshape(6, 5, 9, -1), flat)


# --------------------------------------------------------------------------- accelerations
def test_accel_at_rest_is_gravity_in_sensor_frame(skel, chain):
    gen = torch.Generator().manual_seed(8)
    x = (0.4 * torch.randn(skel.pose_dim, generator=gen, dtype=torch.float64)).expand(12, -1)
    data = simulate_imu(Motion(skel, x.clone(), 40.0), IMURig.thesis_outdoor(),
                        IMUNoise(mounting=True, seed=2), chain)
    ref = scipy_rot(data.truth).inv().apply([0.0, 0.0, G]).reshape(12, 10, 3)
    assert np.allclose(data.accel.numpy(), ref, atol=1e-9)


def test_accel_of_constant_acceleration_root_motion(skel, chain):
    fps, T = 40.0, 30
    t = np.arange(T) / fps
    w = np.array([0.3, -0.2, 0.9])
    p0, v0, acc = np.array([0.1, 0.2, 0.0]), np.array([0.5, -0.3, 0.2]), np.array([1.5, -2.0, 3.0])
    p = p0 + v0 * t[:, None] + 0.5 * acc * t[:, None] ** 2
    # exp((v, ω)) translates by V(ω) v; choose v = V⁻¹ p so the root moves exactly along p(t)
    th = np.linalg.norm(w)
    W = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
    V = np.eye(3) + (1 - np.cos(th)) / th**2 * W + (th - np.sin(th)) / th**3 * W @ W
    v = np.linalg.solve(V, p.T).T
    gen = torch.Generator().manual_seed(9)
    angles = 0.3 * torch.randn(skel.n_dofs, generator=gen, dtype=torch.float64)
    x = torch.cat([torch.from_numpy(v), torch.from_numpy(w).expand(T, 3),
                   angles.expand(T, -1)], 1)
    data = simulate_imu(Motion(skel, x, fps), IMURig.thesis_outdoor(),
                        IMUNoise(mounting=True, seed=1), chain)
    ref = scipy_rot(data.truth).inv().apply(acc + [0.0, 0.0, G]).reshape(T, 10, 3)
    assert np.allclose(data.accel.numpy(), ref, atol=1e-8)


# --------------------------------------------------------------------------- residuals
def test_orientation_residual_is_column_difference():
    R1 = Rotation.random(12, random_state=1)
    R2 = Rotation.random(12, random_state=2)
    A, B = R1.as_matrix().reshape(3, 4, 3, 3), R2.as_matrix().reshape(3, 4, 3, 3)
    e = orientation_residual(torch.from_numpy(A), torch.from_numpy(B)).numpy()
    assert e.shape == (3, 4, 9)
    for i in range(3):  # Eq. (4.26)-(4.28): r_i^TS(t) − r̂_i^TS(x)
        assert np.allclose(e[..., 3 * i:3 * i + 3], B[..., :, i] - A[..., :, i], atol=1e-15)
    theta = (R1.inv() * R2).magnitude().reshape(3, 4)
    assert np.allclose((e**2).sum(-1), 8 * np.sin(theta / 2) ** 2, atol=1e-12)  # Eq. (4.10)
    qa, qb = R1.as_quat()[:, [3, 0, 1, 2]], R2.as_quat()[:, [3, 0, 1, 2]]
    eq = orientation_residual(torch.from_numpy(qa.reshape(3, 4, 4)),
                              torch.from_numpy(qb.reshape(3, 4, 4)))
    assert np.allclose(eq.numpy(), e, atol=1e-12)


def test_residual_jacobian_analytic_autograd_finite_differences(skel, chain):
    gen = torch.Generator().manual_seed(10)
    B = 3
    x = 0.5 * torch.randn(B, skel.pose_dim, generator=gen, dtype=torch.float64)
    rig = IMURig.thesis_outdoor()
    S = len(rig.names("all"))
    R_BS = torch.from_numpy(Rotation.random(S, random_state=3).as_matrix())
    R_meas = torch.from_numpy(Rotation.random(B * S, random_state=4).as_matrix()).reshape(
        B, S, 3, 3)
    J = orientation_residual_jacobian(chain, x, rig, R_BS, which="all")
    assert J.shape == (B, S, 9, skel.pose_dim)

    def f(dx, xb, Rm):
        return orientation_residual(
            sensor_orientations(chain, chain.retract(xb, dx)[None], rig, R_BS, "all")[0], Rm)

    h = 1e-6
    eye = torch.eye(skel.pose_dim, dtype=torch.float64)
    for b in range(B):
        zero = torch.zeros(skel.pose_dim, dtype=torch.float64)
        Ja = torch.func.jacfwd(f)(zero, x[b], R_meas[b])
        assert torch.allclose(J[b], Ja, atol=1e-10)
        Jfd = torch.stack([(f(h * eye[k], x[b], R_meas[b]) - f(-h * eye[k], x[b], R_meas[b]))
                           / (2 * h) for k in range(skel.pose_dim)], -1)
        assert torch.allclose(J[b], Jfd, atol=1e-7)
    # consistent with KinematicChain.orientation_jacobian: block i = hat(r̂_i) J_ori
    Jw = chain.orientation_jacobian(x, rig.bone_index(skel, "all"))
    r1 = sensor_orientations(chain, x, rig, R_BS, "all")[..., :, 0]
    cross = torch.linalg.cross(Jw.transpose(-1, -2), r1[..., None, :].expand(
        B, S, skel.pose_dim, 3)).transpose(-1, -2)  # (J_ori Δx) × r̂_1 for unit Δx
    assert torch.allclose(J[..., 0:3, :], -cross, atol=1e-12)


# --------------------------------------------------------------------------- synchronisation
def clap_signals(tau, fps_imu=40.0, fps_video=30.0, t_clap=3.1, dur=10.0, seed=0, vector=False):
    rng = np.random.default_rng(seed)
    ti = np.arange(int(dur * fps_imu)) / fps_imu
    tv = np.arange(int(dur * fps_video)) / fps_video
    spike = lambda t, c: np.exp(-0.5 * ((t - c) / 0.03) ** 2)
    mag = G + 25 * spike(ti, t_clap) + 0.3 * rng.standard_normal(len(ti))
    video = 5 * spike(tv, t_clap + tau) + 0.2 * rng.standard_normal(len(tv)) + 2.0
    if vector:
        d = rng.standard_normal(3)
        d /= np.linalg.norm(d)
        accel = np.array([0, 0, G]) + (mag - G)[:, None] * d
        return accel, video
    return mag, video


@pytest.mark.parametrize("tau", [0.37, -0.52, 0.0, 0.913])
def test_synchronize_recovers_clap_shift(tau):
    for vector in (False, True):
        a, v = clap_signals(tau, seed=int(tau * 100) % 7, vector=vector)
        lag = synchronize(a, v, 40.0, 30.0, max_lag_s=1.5)
        assert abs(lag - tau) < 1 / 40.0


# --------------------------------------------------------------------------- files
def test_save_load_round_trip(tmp_path, skel, chain):
    motion = smooth_motion(skel, 20, seed=11)
    data = simulate_imu(motion, IMURig.thesis_outdoor(),
                        IMUNoise(kappa=1000.0, mounting=True, dropouts=(("chest", 2, 5),)),
                        chain)
    path = tmp_path / "imu.npz"
    data.save(path)
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)
        back = IMUData.load(path)
    assert back.names == data.names and back.fps == data.fps
    assert torch.allclose(back.quats, data.quats, atol=1e-15, equal_nan=True)
    assert torch.equal(back.accel.isnan(), data.accel.isnan())
    assert torch.allclose(back.accel, data.accel, equal_nan=True)
    assert torch.equal(back.truth, data.truth) and torch.equal(back.R_BS_true, data.R_BS_true)
    assert back.n_dropped == 3
    sub = back.select(["chest", "back"])
    assert sub.names == ("chest", "back") and torch.equal(sub.quats[:, 1], back.quats[:, 0])


def write(path, **arrays):
    with open(path, "wb") as f:
        np.savez(f, **arrays)
    return path


def good_arrays(T=5, S=2):
    q = Rotation.random(T * S, random_state=0).as_quat()[:, [3, 0, 1, 2]].reshape(T, S, 4)
    return {"quats": q, "accel": np.zeros((T, S, 3)) + [0, 0, G],
            "names": np.array(["a", "b"]), "fps": np.array(40.0)}


@pytest.mark.parametrize("change, field", [
    ({"quats": None}, "quats"),
    ({"quats": np.zeros((5, 2, 3))}, "quats"),
    ({"accel": np.zeros((5, 3, 3))}, "accel"),
    ({"names": np.array(["a"])}, "names"),
    ({"fps": None}, "fps"),
    ({"fps": np.array(-1.0)}, "fps"),
])
def test_load_rejects_bad_fields(tmp_path, change, field):
    arrays = good_arrays()
    for k, v in change.items():
        if v is None:
            arrays.pop(k)
        else:
            arrays[k] = v
    path = write(tmp_path / "bad.npz", **arrays)
    with pytest.raises(FormatError) as err:
        IMUData.load(path)
    assert str(path) in str(err.value) and field in str(err.value)


def test_load_quaternion_validation(tmp_path):
    arrays = good_arrays()
    arrays["quats"][1, 0] = 0.0
    with pytest.raises(FormatError, match="frame 1"):
        IMUData.load(write(tmp_path / "zero.npz", **arrays))
    arrays = good_arrays()
    arrays["quats"][2, 1, 0] = np.nan  # partly NaN is not a dropout row
    with pytest.raises(FormatError, match="quats"):
        IMUData.load(write(tmp_path / "part.npz", **arrays))
    arrays = good_arrays()
    arrays["quats"][3, 1] = np.nan  # a whole NaN row is a dropout
    arrays["accel"][3, 1] = np.nan
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        data = IMUData.load(write(tmp_path / "drop.npz", **arrays))
    assert data.n_dropped == 1 and torch.isnan(data.quats[3, 1]).all()
    assert torch.isfinite(data.quats[:3]).all()
    arrays = good_arrays()
    arrays["accel"][0, 0, 1] = np.inf
    with pytest.raises(FormatError, match="accel"):
        IMUData.load(write(tmp_path / "acc.npz", **arrays))
    arrays = good_arrays()
    arrays["quats"] *= 1.01
    with pytest.warns(UserWarning, match="renormalised"):
        data = IMUData.load(write(tmp_path / "scaled.npz", **arrays))
    assert torch.allclose(data.quats.norm(dim=-1), torch.ones(5, 2, dtype=torch.float64))
    arrays = good_arrays()
    arrays["quats"] *= 1 + 1e-5
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        data = IMUData.load(write(tmp_path / "ok.npz", **arrays))
    assert torch.allclose(data.quats.norm(dim=-1), torch.ones(5, 2, dtype=torch.float64))
    (tmp_path / "junk.npz").write_text("not a zip")
    with pytest.raises(FormatError, match="junk"):
        IMUData.load(tmp_path / "junk.npz")
