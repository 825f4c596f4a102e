"""Fault injection: each fault against a closed form or an independent reference (scipy Rotation and
Slerp, scipy.optimize.linprog, scipy.ndimage, skimage), windows, purity, and the on-disk format."""

import math

import numpy as np
import pytest
import torch
from scipy import ndimage
from scipy.optimize import linprog
from scipy.spatial.transform import Rotation, Slerp
from skimage.morphology import convex_hull_image

from posenet_hybrid.data import SyntheticSequence, faults
from posenet_hybrid.data.procedural import procedural_motion
from posenet_hybrid.data.sequence import ImageStack
from posenet_hybrid.data.synth import make_sequence
from posenet_hybrid.errors import ConfigError

T = 16


@pytest.fixture(scope="module")
def seq():
    return make_sequence(procedural_motion("walking", 1.0, 40), "indoor", seed=5, frames=T)


def rot(q):
    """scipy Rotation of (w, x, y, z) quaternions ``(..., 4)``."""
    return Rotation.from_quat(np.asarray(q).reshape(-1, 4)[:, [1, 2, 3, 0]])


def same_up_to_sign(q1, q2, atol=1e-12):
    d = torch.minimum((q1 - q2).abs().amax(-1), (q1 + q2).abs().amax(-1))
    return bool((d <= atol).all())


def nan_equal(a, b):
    return torch.equal(torch.isnan(a), torch.isnan(b)) and torch.equal(torch.nan_to_num(a),
                                                                       torch.nan_to_num(b))


def snapshot(s):
    return (s.imu.quats.clone(), s.imu.accel.clone(), s.silhouettes.clone(), dict(s.meta))


def unchanged(s, snap):
    q, a, sil, meta = snap
    return nan_equal(s.imu.quats, q) and nan_equal(s.imu.accel, a) and torch.equal(
        s.silhouettes, sil) and s.meta == meta


def runs(flags):
    """Lengths of the maximal runs of True in a 1-d bool array."""
    out, n = [], 0
    for f in list(flags) + [False]:
        if f:
            n += 1
        elif n:
            out.append(n)
            n = 0
    return out


# --------------------------------------------------------------------------- windows
@pytest.mark.parametrize("start, stop", [(-1, 4), (4, 4), (5, 3), (0, T + 1), (1.0, 4)])
def test_bad_windows_raise(seq, start, stop):
    with pytest.raises(ConfigError):
        faults.heading_misalignment(seq, 5.0, start, stop)


def test_bad_arguments_raise(seq):
    for call in (lambda: faults.imu_dropout(seq, 1.5), lambda: faults.imu_dropout(seq, 0.2, burst=0),
                 lambda: faults.imu_dropout(seq, 0.2, sensors=["nope"]),
                 lambda: faults.imu_latency(seq, -1.0), lambda: faults.imu_latency(seq, math.inf),
                 lambda: faults.heading_misalignment(seq, math.nan),
                 lambda: faults.camera_loss(seq, seq.n_cameras),
                 lambda: faults.silhouette_corruption(seq, erase=1.2),
                 lambda: faults.silhouette_corruption(seq, cameras=[99]),
                 lambda: faults.silhouette_corruption(seq, blobs=-1)):
        with pytest.raises(ConfigError):
            call()


# --------------------------------------------------------------------------- IMU faults
def test_latency_of_one_frame_is_a_shift(seq):
    snap = snapshot(seq)
    q = seq.imu.quats
    out = faults.imu_latency(seq, 1000.0 / seq.fps, 4, 11)  # 25 ms at 40 fps = one frame
    assert unchanged(seq, snap)
    assert same_up_to_sign(out.imu.quats[4:11], q[3:10])
    assert torch.equal(out.imu.quats[:4], q[:4]) and torch.equal(out.imu.quats[11:], q[11:])
    assert torch.equal(out.imu.accel, seq.imu.accel)
    assert out.meta["faults"][-1]["frames"] == 1.0


def test_fractional_latency_matches_scipy_slerp(seq):
    q = seq.imu.quats
    ms = 2.5 * 1000.0 / seq.fps  # 2.5 frames
    out = faults.imu_latency(seq, ms, 5, T).imu.quats
    for s in range(q.shape[1]):
        ref = Slerp(np.arange(T), rot(q[:, s]))(np.arange(5, T) - 2.5)
        got = rot(out[5:, s])
        assert np.degrees((ref.inv() * got).magnitude()).max() < 1e-9
    # before frame 0 the first sample is held
    early = faults.imu_latency(seq, 4000.0 / seq.fps, 0, 3).imu.quats
    assert same_up_to_sign(early[:3], q[:1].expand(3, -1, -1))


def test_latency_moves_dropouts_with_the_samples(seq):
    drop = faults.imu_dropout(seq, 0.25, 4, 12, burst=2, seed=0)
    lost = torch.isnan(drop.imu.quats).all(-1)
    one = faults.imu_latency(drop, 1000.0 / seq.fps, 0, T).imu.quats  # one frame
    assert torch.equal(torch.isnan(one).all(-1)[1:], lost[:-1])
    assert same_up_to_sign(one[1:][~lost[:-1]], drop.imu.quats[:-1][~lost[:-1]])
    half = faults.imu_latency(drop, 500.0 / seq.fps, 0, T).imu.quats  # half a frame
    want = lost.clone()
    want[1:] |= lost[:-1]  # t interpolates t − 1 and t
    assert torch.equal(torch.isnan(half).any(-1), want)
    assert torch.equal(torch.isnan(half).all(-1), want)


def test_heading_misalignment_is_a_world_z_rotation(seq):
    snap = snapshot(seq)
    out = faults.heading_misalignment(seq, 17.0, 3, 9)
    assert unchanged(seq, snap)
    q, qf = seq.imu.quats, out.imu.quats
    rel = rot(qf[3:9]) * rot(q[3:9]).inv()  # R' R^T: the rotation applied in the world frame
    assert np.abs(rel.as_rotvec() - [0.0, 0.0, math.radians(17.0)]).max() < 1e-12
    # in the sensor frame it is not a z rotation in general
    local = (rot(q[3:9]).inv() * rot(qf[3:9])).as_rotvec()
    assert np.abs(local[:, :2]).max() > 1e-3
    assert torch.equal(qf[:3], q[:3]) and torch.equal(qf[9:], q[9:])
    assert torch.equal(out.imu.accel, seq.imu.accel)


@pytest.mark.parametrize("fraction, burst", [(0.5, 3), (0.3, 4), (1.0, 5), (0.0, 2)])
def test_dropout_loses_exact_count_in_bursts(seq, fraction, burst):
    snap = snapshot(seq)
    a, b = 2, 14
    out = faults.imu_dropout(seq, fraction, a, b, burst=burst, seed=7)
    assert unchanged(seq, snap)
    lost = torch.isnan(out.imu.quats).all(-1)
    assert torch.equal(torch.isnan(out.imu.quats).any(-1), lost)  # whole samples only
    assert torch.equal(torch.isnan(out.imu.accel).all(-1), lost)
    n_lost = round(fraction * (b - a))
    assert not lost[:a].any() and not lost[b:].any()
    assert (lost == lost[:, :1]).all()  # the whole network drops together
    col = lost[a:b, 0].numpy()
    assert int(col.sum()) == n_lost
    rem = n_lost % burst
    lengths = runs(col)
    # each maximal run is whole bursts, plus the one short burst at most once
    assert all(L % burst in (0, rem) for L in lengths)
    assert sum(L % burst == rem for L in lengths if rem) <= 1
    keep = ~lost
    assert torch.equal(out.imu.quats[keep], seq.imu.quats[keep])


def test_dropout_independent_and_selected_sensors(seq):
    names = seq.imu.names
    out = faults.imu_dropout(seq, 0.5, 0, T, burst=2, independent=True, seed=3)
    lost = torch.isnan(out.imu.quats).all(-1)
    assert (lost.sum(0) == 8).all()
    assert not all(torch.equal(lost[:, 0], lost[:, s]) for s in range(1, len(names)))
    one = faults.imu_dropout(seq, 0.5, 0, T, sensors=[names[1]])
    lost = torch.isnan(one.imu.quats).all(-1)
    assert lost[:, 1].sum() == 8 and lost.sum() == 8


def test_dropout_sequence_saves_and_loads(seq, tmp_path):
    out = faults.imu_dropout(seq, 0.4, 3, 13, burst=2, seed=1)
    back = SyntheticSequence.load(out.save(tmp_path / "s"))
    assert nan_equal(back.imu.quats, out.imu.quats.to(back.imu.quats.dtype))
    assert back.meta["faults"] == out.meta["faults"]


def test_faults_compose_and_are_recorded(seq):
    out = faults.heading_misalignment(faults.imu_latency(seq, 25.0, 2, 8), 5.0, 4, 10)
    assert [f["fault"] for f in out.meta["faults"]] == ["imu_latency", "heading_misalignment"]
    assert "faults" not in seq.meta
    ref = rot(seq.imu.quats[3:7])  # latency shifts 4..7 by one, then the heading turns them
    got = rot(out.imu.quats[4:8])
    rel = got * ref.inv()
    assert np.abs(rel.as_rotvec() - [0, 0, math.radians(5.0)]).max() < 1e-12


# --------------------------------------------------------------------------- camera faults
def test_camera_loss(seq):
    snap = snapshot(seq)
    imgs = np.random.default_rng(0).integers(1, 255, (T, seq.n_cameras, 4, 5, 3), dtype=np.uint8)
    from dataclasses import replace

    s = replace(seq, images=ImageStack.from_array(imgs))
    out = faults.camera_loss(s, 2, 5, 9)
    assert unchanged(seq, snap)
    sil, ref = out.silhouettes, seq.silhouettes
    assert ref[5:9, 2].any() and not sil[5:9, 2].any()
    mask = torch.ones_like(ref, dtype=torch.bool)
    mask[5:9, 2] = False
    assert torch.equal(sil[mask], ref[mask])
    for t in (4, 5, 8, 9):
        frame = out.images[t]
        assert (frame[2] == 0).all() == (5 <= t < 9)
        assert np.array_equal(np.delete(frame, 2, 0), np.delete(imgs[t], 2, 0))
    assert (s.images[6][2] == imgs[6][2]).all()


def test_corruption_erases_share_cut_by_a_line(seq):
    snap = snapshot(seq)
    out = faults.silhouette_corruption(seq, 4, 8, cameras=[0, 3], erase=0.4, blobs=0, seed=1)
    assert unchanged(seq, snap)
    ref, sil = seq.silhouettes, out.silhouettes
    changed = (ref != sil).any(-1).any(-1)  # (T, C)
    assert not changed[:4].any() and not changed[8:].any() and not changed[4:8][:, [1, 2]].any()
    for t in range(4, 8):
        for c in (0, 3):
            m0, m1 = ref[t, c].numpy(), sil[t, c].numpy()
            assert not (m1 & ~m0).any()  # only erased
            removed, kept = np.argwhere(m0 & ~m1), np.argwhere(m1)
            assert len(removed) == round(0.4 * m0.sum())
            # strictly linearly separable: some (w, b) with w·p + b <= -1 (removed), >= 1 (kept)
            P = np.vstack([removed, kept]).astype(float)
            sgn = np.r_[np.ones(len(removed)), -np.ones(len(kept))]
            A = np.c_[P * sgn[:, None], sgn]
            lp = linprog(np.zeros(3), A_ub=A, b_ub=-np.ones(len(P)), bounds=[(None, None)] * 3,
                         method="highs")
            assert lp.status == 0


def test_corruption_blobs_are_discs(seq):
    r = 12.0
    tested = 0
    for seed in range(6):
        out = faults.silhouette_corruption(seq, 0, 1, cameras=[1], erase=1.0, blobs=1,
                                           blob_radius_px=r, seed=seed)
        m = out.silhouettes[0, 1].numpy()
        lab, n = ndimage.label(m)
        assert n == 1
        H, W = m.shape
        ys, xs = np.nonzero(m)
        if ys.min() == 0 or xs.min() == 0 or ys.max() == H - 1 or xs.max() == W - 1:
            continue  # the disc is cut by the image border
        tested += 1
        # lattice points of a disc of radius r: between the areas of radius r ∓ √2/2
        assert math.pi * (r - 0.5 ** 0.5) ** 2 <= m.sum() <= math.pi * (r + 0.5 ** 0.5) ** 2
        assert np.array_equal(convex_hull_image(m, offset_coordinates=False), m)  # digitally convex
        assert max(ys.max() - ys.min(), xs.max() - xs.min()) <= 2 * r
    assert tested >= 2
    many = faults.silhouette_corruption(seq, 0, 1, cameras=[1], erase=1.0, blobs=4, seed=0)
    assert 1 <= ndimage.label(many.silhouettes[0, 1].numpy())[1] <= 4


# --------------------------------------------------------------------------- recovery
def test_recovery_frames_closed_form_and_brute_force():
    ref = np.full(20, 3.0)
    err = ref.copy()
    err[5:13] = 20.0  # the fault ends at 10; the error stays high until 12
    assert faults.recovery_frames(err, ref, 10, margin=5.0, hold=3) == 3
    assert faults.recovery_frames(err, ref, 13, margin=5.0) == 0
    err[14] = 9.0  # a blip above ref + margin delays it: frames 15..19 are the first 5 within
    assert faults.recovery_frames(err, ref, 10, margin=5.0, hold=5) == 5
    assert faults.recovery_frames(err, ref, 10, margin=5.0, hold=6) is None
    err[13] = np.nan  # NaN is never within
    assert faults.recovery_frames(err, ref, 13, margin=5.0, hold=1) == 2
    rng = np.random.default_rng(0)
    for _ in range(50):
        e, r0 = rng.uniform(0, 10, 30), rng.uniform(0, 10, 30)
        stop, hold = int(rng.integers(0, 30)), int(rng.integers(1, 6))
        ok = [e[t] <= r0[t] + 2.0 for t in range(30)]
        want = next((k for k in range(30 - stop) if stop + k + hold <= 30
                     and all(ok[stop + k:stop + k + hold])), None)
        assert faults.recovery_frames(e, r0, stop, 2.0, hold) == want
    with pytest.raises(ConfigError):
        faults.recovery_frames(e, r0[:5], 0, 1.0)
