"""Sensor-to-bone offsets (Eq. 4.9) agreed on by several fitted frames, and trackers that take given ones.

References: the chordal L2 mean of scipy's ``Rotation.mean`` and a brute-force inlier count over
every pair of estimates; the true mounting of the synthetic sensors.
"""

import dataclasses
import math

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from posenet_hybrid.data.procedural import procedural_motion
from posenet_hybrid.data.synth import make_sequence
from posenet_hybrid.errors import ConfigError, ShapeError
from posenet_hybrid.sensors.imu import consensus_offsets, start_offsets
from posenet_hybrid.tracking.offsets import offset_candidates
from posenet_hybrid.tracking.registry import make_tracker

LHT_CHEAP = {"per_camera": 30, "samples": 800, "icp_rounds": 1, "lm_iterations": 2}
IKST_CHEAP = {"n_particles": 16, "n_layers": 3, "samples": 150, "method": "ikst"}


def _angle_deg(A: np.ndarray, B: np.ndarray) -> float:
    return float(np.degrees((Rotation.from_matrix(A).inv() * Rotation.from_matrix(B)).magnitude()))


def _brute_force(E: np.ndarray, inlier_deg: float):
    """Per sensor: the estimate with the most others within inlier_deg (first on ties), the scipy
    chordal mean of its inliers."""
    K, S = E.shape[:2]
    out, inl = np.zeros((S, 3, 3)), np.zeros((K, S), bool)
    for s in range(S):
        ok = [k for k in range(K) if np.isfinite(E[k, s]).all()]
        counts = [sum(_angle_deg(E[k, s], E[m, s]) <= inlier_deg for m in ok) for k in ok]
        best = ok[int(np.argmax(counts))]
        members = [m for m in ok if _angle_deg(E[best, s], E[m, s]) <= inlier_deg]
        inl[members, s] = True
        out[s] = Rotation.from_matrix(E[members, s]).mean().as_matrix()
    return out, inl


def test_consensus_matches_brute_force_and_rejects_flipped_frames():
    rng = np.random.default_rng(3)
    K, S = 7, 4
    truth = Rotation.random(S, random_state=rng)
    E = np.zeros((K, S, 3, 3))
    for k in range(K):
        noise = Rotation.from_rotvec(rng.normal(scale=np.radians(4), size=(S, 3)))
        E[k] = (truth * noise).as_matrix()
    # wrong fits: sensor 0 flipped in frames 1 and 4, sensor 2 twisted 120° in frame 0, sensor 3
    # lost in frames 2, 3 (NaN)
    flip = Rotation.from_rotvec([0, 0, np.pi])
    E[1, 0] = (truth[0] * flip).as_matrix()
    E[4, 0] = (truth[0] * flip * Rotation.from_rotvec([0.05, 0, 0])).as_matrix()
    E[0, 2] = (truth[2] * Rotation.from_rotvec([0, np.radians(120), 0])).as_matrix()
    E[2:4, 3] = np.nan
    R, inliers = consensus_offsets(torch.from_numpy(E), 25.0)
    R_ref, inl_ref = _brute_force(E, 25.0)
    assert np.array_equal(inliers.numpy(), inl_ref)
    np.testing.assert_allclose(R.numpy(), R_ref, atol=1e-9)
    assert not inliers[1, 0] and not inliers[4, 0] and not inliers[0, 2] and not inliers[2:4, 3].any()
    for s in range(S):  # the agreed offsets are near the truth; the flipped frames did not pull them
        assert _angle_deg(R[s].numpy(), truth[s].as_matrix()) < 5.0


def test_consensus_of_one_frame_is_that_frame_and_a_sensor_never_seen_is_nan():
    E = torch.from_numpy(Rotation.random(3, random_state=1).as_matrix())[None].clone()
    E[0, 1] = float("nan")
    R, inliers = consensus_offsets(E)
    assert torch.allclose(R[0], E[0, 0], atol=1e-12) and torch.allclose(R[2], E[0, 2], atol=1e-12)
    assert torch.isnan(R[1]).all() and inliers.tolist() == [[True, False, True]]


def test_consensus_bad_input():
    with pytest.raises(ShapeError):
        consensus_offsets(torch.zeros(3, 3, 3))
    with pytest.raises(ConfigError):
        consensus_offsets(torch.eye(3).expand(2, 1, 3, 3), inlier_deg=0.0)


def test_start_offsets_given_then_frame_0():
    rng = np.random.default_rng(0)
    R_TB0 = torch.from_numpy(Rotation.random(3, random_state=rng).as_matrix())
    q0 = torch.from_numpy(Rotation.random(3, random_state=rng).as_quat(scalar_first=True))
    given = torch.from_numpy(Rotation.random(3, random_state=rng).as_matrix())
    given[1] = float("nan")                        # sensor 1 not given: Eq. 4.9 at frame 0
    q0[2] = float("nan")                           # sensor 2 lost at frame 0 but given
    R, known, source = start_offsets(given, q0, R_TB0)
    assert source == ["given", 0, "given"] and known.all()
    assert torch.allclose(R[0], given[0]) and torch.allclose(R[2], given[2])
    R1 = R_TB0[1].T @ torch.from_numpy(Rotation.from_quat(q0[1].numpy(), scalar_first=True).as_matrix())
    assert torch.allclose(R[1], R1, atol=1e-12)
    R, known, source = start_offsets(None, q0, R_TB0)
    assert source == [0, 0, None] and known.tolist() == [True, True, False]
    with pytest.raises(ConfigError, match="rotation"):
        start_offsets(2 * torch.eye(3, dtype=torch.float64).expand(3, 3, 3), q0, R_TB0)
    with pytest.raises(ShapeError):
        start_offsets(torch.eye(3).expand(2, 3, 3), q0, R_TB0)


@pytest.fixture(scope="module")
def indoor():
    return make_sequence(procedural_motion("walking", 8 / 40, 40), "indoor", seed=2, frames=6)


def test_sequence_checks_the_offsets_shape(indoor):
    with pytest.raises(ShapeError, match="sensor_offsets"):
        dataclasses.replace(indoor.observed(), sensor_offsets=torch.eye(3).expand(2, 3, 3))


@pytest.mark.parametrize("name, cfg", [("lht", LHT_CHEAP), ("ikst", IKST_CHEAP)])
def test_trackers_take_the_sequence_offsets(indoor, name, cfg):
    # The true mounting given, and a start pose with the left arm and leg turned: the frame-0
    # estimate of Eq. 4.9 would be off, the given offsets are used as they are.
    seq = make_sequence(procedural_motion("walking", 8 / 40, 40), "outdoor" if name == "ikst" else "indoor",
                        seed=2, frames=4)
    S = len(seq.rig.names("tracking"))
    R_true = seq.ground_truth.R_BS[:S].double()
    x0 = seq.start_pose.clone()
    x0[6:] += 0.3
    given = dataclasses.replace(seq.observed(), sensor_offsets=R_true)
    res = make_tracker(name, given, cfg).track(given, x0, progress=False)
    assert res.info["R_BS_frame"] == ["given"] * S
    assert torch.allclose(torch.tensor(res.info["R_BS"], dtype=torch.float64), R_true, atol=1e-12)
    own = make_tracker(name, seq, cfg).track(seq, x0, frames=2, progress=False)
    assert own.info["R_BS_frame"] == [0] * S
    assert not torch.allclose(torch.tensor(own.info["R_BS"], dtype=torch.float64), R_true, atol=1e-3)


def test_candidates_are_greedy_clusters_largest_first():
    rng = np.random.default_rng(7)
    a, b = Rotation.random(2, random_state=rng)
    small = lambda: Rotation.from_rotvec(rng.normal(scale=np.radians(3), size=3))
    rows = [a * small(), b * small(), a * small(), b * small(), a * small(),
            Rotation.random(random_state=rng)]
    E = torch.from_numpy(np.stack([r.as_matrix() for r in rows]))[:, None]        # (6, 1, 3, 3)
    (found,) = offset_candidates(E, 25.0, max_candidates=4)
    assert [m for _, m in found] == [[0, 2, 4], [1, 3], [5]]
    mean = Rotation.from_matrix(E[[0, 2, 4], 0].numpy()).mean().as_matrix()
    assert _angle_deg(found[0][0].numpy(), mean) < 1e-6
    (two,) = offset_candidates(E, 25.0, max_candidates=2)
    assert [m for _, m in two] == [[0, 2, 4], [1, 3]]


def test_video_check_prefers_the_true_offset(indoor):
    # The refined hybrid energy over frames with the true poses: lower at the true mounting than
    # at one turned 120° (each sensor alone), the check that picks among the clusters.
    from posenet_hybrid.tracking.local import LHTConfig, LocalHybridTracker
    from posenet_hybrid.tracking.offsets import _video_check

    seq = indoor.observed()
    S = len(seq.rig.names("tracking"))
    R_true = indoor.ground_truth.R_BS[:S].double()
    lht = LocalHybridTracker(seq.body(), seq.cameras, seq.rig, LHTConfig(**LHT_CHEAP))
    frames = [0, 2, 4]
    poses = [indoor.ground_truth.poses[k].double() for k in frames]
    turn = torch.from_numpy(Rotation.from_rotvec([np.radians(120), 0, 0]).as_matrix())
    for s in range(S):
        right = _video_check(lht, seq, s, R_true[s], poses, frames)
        wrong = _video_check(lht, seq, s, turn @ R_true[s], poses, frames)
        assert right < wrong, (s, right, wrong)


def test_offsets_over_frames_on_a_fitted_start(indoor):
    from posenet_hybrid.tracking.bodyfit import FitSettings
    from posenet_hybrid.tracking.init import SearchSettings
    from posenet_hybrid.tracking.offsets import offsets_over_frames

    seq = indoor.observed()
    cheap = SearchSettings(n_particles=60, n_layers=3, samples=200, offset_frames=3, offset_window=5,
                           start_refinement=1)
    fit = FitSettings(samples=300, observed=80, iterations=10)
    R, x0, info = offsets_over_frames(seq, indoor.ground_truth.poses[0].double(), cheap, fit)
    assert info["frames"] == [0, 2, 4] and R.shape == (5, 3, 3)
    from posenet_hybrid.geometry import so3

    assert bool(so3.is_rotation(R, atol=1e-9).all()) and torch.isfinite(x0).all()
    names = seq.rig.names("tracking")
    assert set(info["chosen"]) == set(names)
    for n in names:  # each frame in one cluster, the choice one of them or the SO(3) search's
        members = [f for c in info["candidates"][n] for f in c["frames"]]
        assert sorted(members) == sorted(set(members))
        assert info["chosen"][n] == "limb_search" or 0 <= info["chosen"][n] < len(info["candidates"][n])
    # the SO(3) search (step 5) runs only for a limb sensor whose fitted frames disagree
    assert all(len(info["candidates"][n]) > 1 for n in info["limb_search"])
    assert all(info["chosen"][n] != "limb_search" or n in info["limb_search"] for n in names)
    # the truth at frame 0: the shins' offsets agree with the true mounting
    R_true = indoor.ground_truth.R_BS[:5].double()
    for s in (0, 1):
        assert _angle_deg(R[s].numpy(), R_true[s].numpy()) < 15.0


def test_so3_search_runs_only_where_the_frames_disagree(indoor, monkeypatch):
    """Step 5 scores offsets on SO(3) for a limb sensor whose fitted frames fall into several
    clusters (here the left hand's split in two, one of them turned 180°), and for no other."""
    import posenet_hybrid.tracking.offsets as off
    from posenet_hybrid.geometry import so3
    from posenet_hybrid.tracking.bodyfit import FitSettings
    from posenet_hybrid.tracking.init import SearchSettings

    names = indoor.rig.names("tracking")
    hand = names.index("left_hand")
    real = off.offset_candidates

    def split(E, deg, *a, **k):
        out = real(E, deg, *a, **k)
        (R, members), *rest = out[hand]
        turn = so3.exp(torch.tensor([math.pi, 0.0, 0.0], dtype=torch.float64))
        out[hand] = [(R, members[:-1]), (turn @ R, members[-1:]), *rest]
        return out

    monkeypatch.setattr(off, "offset_candidates", split)
    cheap = SearchSettings(n_particles=60, n_layers=3, samples=200, offset_frames=3, offset_window=5,
                           start_refinement=0, offset_limb_candidates=16)
    fit = FitSettings(samples=300, observed=80, iterations=10)
    _, _, info = off.offsets_over_frames(indoor.observed(), indoor.ground_truth.poses[0].double(), cheap, fit)
    assert len(info["candidates"]["left_hand"]) == 2
    assert set(info["limb_search"]) == {"left_hand"}
    off_ = dataclasses.replace(cheap, offset_limb_candidates=0)
    _, _, info = off.offsets_over_frames(indoor.observed(), indoor.ground_truth.poses[0].double(), off_, fit)
    assert not info["limb_search"]


def test_offset_agreement_counts_the_frames_near_the_kept_offset():
    """Against a brute-force count of scipy angles; NaN estimates (no sample) and a NaN offset count
    for nothing."""
    from posenet_hybrid.tracking.offsets import offset_agreement

    rng = np.random.default_rng(5)
    K, S = 8, 3
    R = Rotation.random(S, random_state=rng)
    E = np.zeros((K, S, 3, 3))
    for k in range(K):
        E[k] = (R * Rotation.from_rotvec(rng.normal(scale=np.radians(18), size=(S, 3)))).as_matrix()
    E[5, 1] = np.nan
    R_BS = R.as_matrix().copy()
    R_BS[2] = np.nan
    agree, have = offset_agreement(torch.from_numpy(E), torch.from_numpy(R_BS), 25.0)
    for s in range(S):
        ok = [k for k in range(K) if np.isfinite(E[k, s]).all()]
        want = 0 if s == 2 else sum(_angle_deg(R_BS[s], E[k, s]) <= 25.0 for k in ok)
        assert int(agree[s]) == want and int(have[s]) == len(ok)
    assert 0 < int(agree[0]) < K  # the noise leaves some frames out: the count is not trivially all


def test_a_kept_offset_no_frame_supports_is_reported(indoor, monkeypatch):
    """offsets_over_frames names a sensor whose kept offset few fitted frames support (here the left
    hand's candidates replaced by its cluster turned 180°), warns, and leaves the agreeing ones out."""
    import posenet_hybrid.tracking.offsets as off
    from posenet_hybrid.errors import PosenetWarning
    from posenet_hybrid.geometry import so3
    from posenet_hybrid.tracking.bodyfit import FitSettings
    from posenet_hybrid.tracking.init import SearchSettings

    names = indoor.rig.names("tracking")
    hand = names.index("left_hand")
    real = off.offset_candidates

    def turned(E, deg, *a, **k):
        out = real(E, deg, *a, **k)
        R, members = out[hand][0]
        out[hand] = [(so3.exp(torch.tensor([math.pi, 0.0, 0.0], dtype=torch.float64)) @ R, members)]
        return out

    monkeypatch.setattr(off, "offset_candidates", turned)
    cheap = SearchSettings(n_particles=60, n_layers=3, samples=200, offset_frames=3, offset_window=5,
                           start_refinement=0)
    fit = FitSettings(samples=300, observed=80, iterations=10)
    with pytest.warns(PosenetWarning, match=r"left_hand \(0/3\)"):
        _, _, info = off.offsets_over_frames(indoor.observed(), indoor.ground_truth.poses[0].double(),
                                             cheap, fit)
    assert info["agreement"]["left_hand"] == [0, 3] and "left_hand" in info["uncertain"]
    assert set(info["agreement"]) == set(names)
    for n in ("left_shin", "right_shin"):   # the truth at frame 0: the shins' frames agree
        assert n not in info["uncertain"] and info["agreement"][n][0] >= 2
    # step 7 (exact masks: "auto" runs it) re-estimated the uncertain ones by tracking, and only them
    moved = info["tracking_moved_deg"]
    assert set(moved) == set(info["uncertain"]) and moved["left_hand"] > 90
    with pytest.warns(PosenetWarning):
        _, _, info = off.offsets_over_frames(indoor.observed(), indoor.ground_truth.poses[0].double(),
                                             dataclasses.replace(cheap, offset_tracking="off"), fit)
    assert "tracking_moved_deg" not in info


@pytest.mark.parametrize("s, axis", [(0, (1.0, 0.0, 0.0)), (0, (0.0, 1.0, 0.0)), (2, (1.0, 0.0, 0.0)),
                                     (4, (1.0, 0.0, 0.0))])
def test_offsets_by_tracking_brings_a_turned_offset_back(indoor, s, axis):
    """Step 7: one sensor's offset turned 90° from the true mounting (left shin, left hand, neck)
    comes back near it after three alternations of tracking and the chordal mean over 6 frames
    (measured 2–9°), one alternation already most of the way (5–16°); the other offsets stay."""
    from posenet_hybrid.geometry import so3
    from posenet_hybrid.tracking.offsets import offsets_by_tracking

    R_true = indoor.ground_truth.R_BS[:5].double()
    R = R_true.clone()
    R[s] = so3.exp(torch.tensor(axis, dtype=torch.float64) * math.radians(90)) @ R_true[s]
    x0 = indoor.ground_truth.poses[0].double()
    others = [i for i in range(5) if i != s]
    for iterations, within in ((1, 25.0), (3, 20.0)):
        out = offsets_by_tracking(indoor.observed(), x0, R, [s], 6, iterations, 0.1)
        assert _angle_deg(out[s].numpy(), R_true[s].numpy()) < within
        assert torch.equal(out[others], R[others]) and bool(so3.is_rotation(out, atol=1e-9).all())
    assert torch.equal(R[s], so3.exp(torch.tensor(axis, dtype=torch.float64) * math.radians(90)) @ R_true[s])


def test_offset_tracking_settings():
    from posenet_hybrid.tracking.init import SearchSettings

    for bad in ({"offset_tracking": "yes"}, {"offset_tracking_frames": 1}, {"offset_tracking_iterations": 0},
                {"offset_tracking_lambda": -0.1}):
        with pytest.raises(ConfigError, match="offset_tracking"):
            SearchSettings(**bad)


def test_the_largest_cluster_stays_unless_clearly_beaten():
    from posenet_hybrid.tracking.offsets import _choose

    assert _choose([0.84, 0.89, 0.81], 0.1) == 0          # 4 % lower: noise, the largest stays
    assert _choose([2.51, 1.96, 1.70], 0.1) == 2          # 32 % lower: that candidate
    assert _choose([1.0], 0.1) == 0 and _choose([1.0, 0.99], 0.0) == 1


def test_offset_refinement_runs_where_the_masks_hold_clutter(indoor):
    """Step 6: "auto" leaves exact masks alone; "on" fits the chosen offsets with the frames and
    keeps the shins (whose frames agree at the truth) near their true mounting."""
    import dataclasses

    from posenet_hybrid.errors import ConfigError
    from posenet_hybrid.geometry import so3
    from posenet_hybrid.tracking.bodyfit import FitSettings
    from posenet_hybrid.tracking.init import SearchSettings
    from posenet_hybrid.tracking.offsets import offsets_over_frames

    seq = indoor.observed()
    cheap = SearchSettings(n_particles=60, n_layers=3, samples=200, offset_frames=3, offset_window=5,
                           start_refinement=0)
    fit = FitSettings(samples=300, observed=80, iterations=30)
    x0 = indoor.ground_truth.poses[0].double()
    R_auto, _, info_auto = offsets_over_frames(seq, x0, cheap, fit)
    assert "refined_deg" not in info_auto                      # exact masks: off
    on = dataclasses.replace(cheap, offset_refinement="on")
    R_on, _, info_on = offsets_over_frames(seq, x0, on, fit)
    moved = torch.tensor(info_on["refined_deg"], dtype=torch.float64)
    assert moved.shape == (5,) and bool(torch.isfinite(moved).all())
    assert bool(so3.is_rotation(R_on, atol=1e-9).all())
    angle = torch.rad2deg(so3.log(R_auto.mT @ R_on).norm(dim=-1))
    assert torch.allclose(angle, moved, atol=1e-6)             # the report says how far each moved
    R_true = indoor.ground_truth.R_BS[:5].double()
    for s in (0, 1):
        assert _angle_deg(R_on[s].numpy(), R_true[s].numpy()) < 15.0
    with pytest.raises(ConfigError, match="offset_refinement"):
        SearchSettings(offset_refinement="yes")
