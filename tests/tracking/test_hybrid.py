"""posenet_hybrid/tracking/hybrid.py: loss detector, recovery by IK sampling + LM, settings, modes."""

from pathlib import Path

import pytest
import torch

from posenet_hybrid.errors import ConfigError, ShapeError
from posenet_hybrid.tracking.hybrid import (
    HybridConfig,
    HybridTracker,
    LossDetector,
    LossSignals,
    hybrid_settings,
    make_hybrid,
    search_method,
)
from posenet_hybrid.tracking.local import LHTConfig, LocalHybridTracker
from posenet_hybrid.tracking.sampling import IKSTConfig

ROOT = Path(__file__).resolve().parents[2]
#: small and fast inner settings for the tests (the defaults are the measured ones)
FAST = {"lht": {"samples": 400, "per_camera": 20, "icp_rounds": 2}, "ikst": {"samples": 100},
        "hybrid": {"particles": 8, "layers": 2, "refine": 2}}


def _fast(**hybrid):
    return {**FAST, "hybrid": {**FAST["hybrid"], **hybrid}}


@pytest.fixture(scope="module")
def indoor():
    from posenet_hybrid.data.procedural import procedural_motion
    from posenet_hybrid.data.synth import make_sequence

    return make_sequence(procedural_motion("walking", 0.3), "indoor", seed=1, frames=4)


@pytest.fixture(scope="module")
def outdoor():
    from posenet_hybrid.data.procedural import procedural_motion
    from posenet_hybrid.data.synth import make_sequence

    return make_sequence(procedural_motion("walking", 0.3), "outdoor", seed=2, frames=4)


# ------------------------------------------------------------------ loss detector
def _sig(matched=0.95, video=0.09, sensor=0.001, root_step=0.01):
    return LossSignals(matched, video, sensor, root_step)


def test_detector_root_speed_is_absolute():
    d = LossDetector(HybridConfig(max_root_speed=4.0), fps=40.0)  # 0.1 m per frame
    assert d.check(_sig(root_step=0.09)) == []
    assert d.check(_sig(root_step=0.11)) == ["root jump"]


def test_detector_relative_tests_follow_the_running_median():
    cfg = HybridConfig(warmup=3, energy_ratio=1.5, energy_floor=0.05, energy_max=1.0, matched_min=0.0,
                       matched_drop=0.06, sensor_ratio=4.0, sensor_floor=0.002)
    d = LossDetector(cfg, fps=40.0)
    assert d.check(_sig(video=0.5, matched=0.5, sensor=0.5)) == []  # no levels yet: no relative test
    for v in (0.08, 0.10, 0.09, 0.5):  # the outlier 0.5 does not move the median
        d.accept(_sig(video=v))
    assert d.level("video") == pytest.approx(0.095)
    assert d.check(_sig(video=0.14)) == []  # < 1.5 × 0.095
    assert d.check(_sig(video=0.15)) == ["video energy"]
    assert d.check(_sig(matched=0.90)) == []  # level 0.95 − 0.06 = 0.89
    assert d.check(_sig(matched=0.88)) == ["matched contour"]
    assert d.check(_sig(sensor=0.0039)) == []  # max(0.002, 4 × 0.001) = 0.004
    assert d.check(_sig(sensor=0.0041)) == ["sensor residual"]


def test_detector_absolute_limits_and_window():
    d = LossDetector(HybridConfig(window=2, energy_max=0.2, matched_min=0.8), fps=25.0)
    assert set(d.check(_sig(video=0.21, matched=0.79))) == {"video energy", "matched contour"}
    for v in (0.3, 0.01, 0.02):
        d.accept(_sig(video=v))
    assert len(d.levels) == 2 and d.level("video") == pytest.approx(0.015)
    with pytest.raises(ConfigError):
        LossDetector(HybridConfig(), fps=0.0)


@pytest.mark.parametrize("bad", [{"mode": "both"}, {"particles": 1}, {"window": 0},
                                 {"max_root_speed": 0.0}, {"refine": -1}, {"fallback_rate": 0.0},
                                 {"fallback_rate": 1.5}])
def test_config_errors(bad):
    with pytest.raises(ConfigError):
        HybridConfig(**bad)


# ------------------------------------------------------------------ settings
def test_shipped_config_is_the_defaults():
    got = hybrid_settings(ROOT / "configs" / "hybrid.yaml")
    assert got == {"hybrid": HybridConfig().to_dict(), "lht": LHTConfig().to_dict(),
                   "ikst": IKSTConfig().to_dict()}


def test_settings_precedence_and_prefixes(tmp_path):
    f = tmp_path / "h.yaml"
    f.write_text("hybrid:\n  particles: 30\n  seed: 2\nlht:\n  per_camera: 40\n")
    got = hybrid_settings(f, ["seed=5", "lht.icp_rounds=2", "ikst.kappa=500"])
    assert (got["hybrid"]["particles"], got["hybrid"]["seed"]) == (30, 5)  # --set > YAML > defaults
    assert (got["lht"]["per_camera"], got["lht"]["icp_rounds"]) == (40, 2)
    assert got["ikst"]["kappa"] == 500.0 and got["ikst"]["n_layers"] == IKSTConfig().n_layers
    with pytest.raises(ConfigError, match="per_camera"):
        hybrid_settings(None, ["per_camera=3"])  # an LHT field needs the lht. prefix
    f.write_text("tracker:\n  x: 1\n")
    with pytest.raises(ConfigError, match="sections"):
        hybrid_settings(f)


def test_make_hybrid_reads_every_form(indoor, tmp_path):
    t = make_hybrid(indoor, _fast(seed=3))
    assert t.cfg.seed == 3 and t.local.cfg.per_camera == 20 and t.search.cfg.n_particles == 8
    assert make_hybrid(indoor, {"particles": 9}).search.cfg.n_particles == 9  # a flat dict
    with pytest.raises(ConfigError):
        make_hybrid(indoor, 3)


def test_search_method_follows_the_rig(indoor, outdoor):
    # the indoor rig's neck sensor has no ball joint of its own: no manifold map (§5.4.1)
    assert search_method(indoor.skeleton, indoor.rig) == "global-sensor-cost"
    assert search_method(outdoor.skeleton, outdoor.rig) == "ikst"
    assert search_method(outdoor.skeleton, None) == "video-global"


# ------------------------------------------------------------------ tracking
def test_without_a_loss_it_is_the_local_tracker(indoor):
    """Detector never firing (limits out of reach): poses identical to the LHT alone."""
    never = {"energy_max": 2.0, "energy_floor": 2.0, "matched_min": -1.0, "matched_drop": 2.0,
             "sensor_floor": 2.0, "max_root_speed": 1e6}
    res = make_hybrid(indoor, _fast(**never)).track(indoor, progress=False)
    ref = LocalHybridTracker(indoor.body(), indoor.cameras, indoor.rig,
                             LHTConfig(**FAST["lht"])).track(indoor, progress=False)
    torch.testing.assert_close(res.poses, ref.poses, rtol=0, atol=0)
    assert res.info["hybrid"] == {"losses": 0, "recovered": 0, "kept_local": 0, "fallback_frame": None}
    assert res.info["events"] == {}


def test_every_frame_lost_recovers_or_flags(indoor):
    """Detector always firing: every frame has a loss and a recovery event, the counts add up,
    frames where the local estimate won are flagged, every pose finite and near the truth."""
    res = make_hybrid(indoor, _fast(energy_max=-1.0)).track(indoor, progress=False)
    ev = res.info["events"]
    assert sorted(map(int, ev)) == list(range(1, indoor.n_frames))
    assert all(e["loss"] and e["recovery"] in ("particles", "kept local") for e in ev.values())
    n = res.info["hybrid"]
    assert n["losses"] == indoor.n_frames - 1 == n["recovered"] + n["kept_local"]
    kept = [int(t) for t, e in ev.items() if e["recovery"] == "kept local"]
    assert sorted(kept) == res.flagged.nonzero().flatten().tolist()
    from posenet_hybrid.evaluation.runner import evaluate_result

    m = evaluate_result(indoor, res)  # the evaluation report lists them
    assert m["loss_frames"] == list(range(1, indoor.n_frames)) and m["losses"] == n["losses"]
    assert m["recoveries"] == n["recovered"] and m["flagged_frames"] == sorted(kept)
    assert bool(torch.isfinite(res.poses).all())
    from posenet_hybrid.body.kinematics import KinematicChain

    J = KinematicChain(indoor.skeleton, torch.float64).joint_positions(res.poses)
    err = (J - indoor.ground_truth.joints[:indoor.n_frames]).norm(dim=-1).mean()
    assert float(err) < 0.05  # started from the truth: stays on the body


def test_recovery_that_finds_nothing_better_keeps_the_local_estimate(indoor, monkeypatch):
    t = make_hybrid(indoor, _fast(energy_max=-1.0))
    seen = {}

    def only_first_is_good(self, x, R_meas, ok):  # the local estimate is row 0 of the pool
        seen["rows"] = x.shape[0]
        return torch.arange(x.shape[0], dtype=torch.float64)

    monkeypatch.setattr(HybridTracker, "joint_energy", only_first_is_good)
    lht = LocalHybridTracker(indoor.body(), indoor.cameras, indoor.rig, LHTConfig(**FAST["lht"]))
    res, ref = t.track(indoor, progress=False), lht.track(indoor, progress=False)
    # local, then the search's estimate and best particles refined, then as the search left them
    assert seen["rows"] == 1 + 2 * (1 + t.cfg.refine)
    assert res.flagged[1:].all() and all(e["recovery"] == "kept local" for e in res.info["events"].values())
    torch.testing.assert_close(res.poses, ref.poses, rtol=0, atol=0)  # the LHT's own estimates


def test_a_winning_particle_replaces_the_local_estimate(indoor, monkeypatch):
    t = make_hybrid(indoor, _fast(energy_max=-1.0))
    monkeypatch.setattr(HybridTracker, "joint_energy",
                        lambda self, x, R, ok: -torch.arange(x.shape[0], dtype=torch.float64))
    res = t.track(indoor, frames=3, progress=False)
    assert not res.flagged.any() and t.counts["recovered"] == 2
    assert all(e["recovery"] == "particles" for e in res.info["events"].values())
    # the last refined particle won: the search's history ends at the output pose
    torch.testing.assert_close(t.search.history[-1], res.poses[-1], rtol=0, atol=0)


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1])
def test_recovers_what_the_local_tracker_cannot_reach(indoor, seed):
    """The root 0.25 m off at the start and contour matches limited to 6 px (≈ 7 cm at 4 m): the
    LHT alone stays off (71 mm at the last frame); with recoveries (particles drawn and annealed
    on the silhouette cost, which needs no matches) the error is well below: measured 36, 28,
    23 mm for seeds 0, 1, 2 (≤ 0.51 × the LHT's), asserted < 0.7 ×."""
    from posenet_hybrid.body.kinematics import KinematicChain

    chain = KinematicChain(indoor.skeleton, torch.float64)
    dx = torch.zeros(1, indoor.skeleton.pose_dim, dtype=torch.float64)
    dx[0, 0] = 0.25
    x0 = chain.retract(indoor.start_pose[None], dx)
    lht = {**FAST["lht"], "max_distance_px": 6.0}
    cfg = {"lht": lht, "ikst": FAST["ikst"], "hybrid": {"spread_m": 0.15, "seed": seed}}
    res = make_hybrid(indoor, cfg).track(indoor, x0=x0, progress=False)
    ref = LocalHybridTracker(indoor.body(), indoor.cameras, indoor.rig,
                             LHTConfig(**lht)).track(indoor, x0=x0, progress=False)
    truth = indoor.ground_truth.joints[:indoor.n_frames]

    def err(p):
        return float((chain.joint_positions(p[-1:]) - truth[-1:]).norm(dim=-1).mean())

    assert res.info["hybrid"]["recovered"] >= 1
    assert err(res.poses) < 0.7 * err(ref.poses), (err(res.poses), err(ref.poses))


def test_global_mode_and_video_only(outdoor):
    res = make_hybrid(outdoor, _fast(mode="global")).track(outdoor, progress=False)
    assert bool(torch.isfinite(res.poses).all()) and not res.flagged.any()
    assert res.info["config"]["ikst"]["method"] == "ikst"
    plain = outdoor.observed()
    plain.imu = None  # a recording without IMUs: the video-only trackers inside
    t = make_hybrid(outdoor, _fast(energy_max=-1.0))
    r2 = t.track(plain, progress=False)
    assert t.search.cfg.method == "video-global" and bool(torch.isfinite(r2.poses).all())


def test_falls_back_to_the_full_search_when_the_local_tracker_keeps_losing(outdoor):
    """Every frame lost (window 4: decided from 2 frames on): from frame 2 on the full search
    (the ikst settings, here 10 × 2) tracks alone, its particles around the estimate."""
    cfg = {**_fast(energy_max=-1.0, window=4), "ikst": {"samples": 100, "n_particles": 10, "n_layers": 2}}
    t = make_hybrid(outdoor, cfg)
    res = t.track(outdoor, progress=False)
    ev = res.info["events"]
    assert t.counts["fallback_frame"] == 2 and "fallback" in ev["2"] and ev["2"]["loss"]
    assert [k for k, e in ev.items() if "fallback" in e] == ["2"] and "recovery" in ev["1"]
    assert t.full.cfg.n_particles == 10 and len(t.full.history) == outdoor.n_frames
    torch.testing.assert_close(t.full.history[-1], res.poses[-1], rtol=0, atol=0)
    # the full search samples with the offsets of frame 0 (Eq. 4.9), not with those its reset
    # estimated from the frame-0 IMU samples and the pose of the fallback frame
    torch.testing.assert_close(t.full.manifold.R_BS, t.local.R_BS, rtol=0, atol=1e-12)
    assert bool(torch.isfinite(res.poses).all()) and not res.flagged.any()
    never = make_hybrid(outdoor, {**cfg, "hybrid": {**cfg["hybrid"], "fallback_rate": 1.0}})
    never.track(outdoor, frames=3, progress=False)
    assert never.counts["fallback_frame"] is None and never.counts["losses"] == 2


def test_no_fallback_without_the_manifold_search(indoor):
    """Indoors (no manifold map) the full search would be GS, which loses the body itself."""
    cfg = {**_fast(energy_max=-1.0, window=2), "ikst": {"samples": 100, "n_particles": 10, "n_layers": 2}}
    t = make_hybrid(indoor, cfg)
    t.track(indoor, progress=False)
    assert t.full.cfg.method == "global-sensor-cost" and t.counts["fallback_frame"] is None
    assert t.counts["losses"] == indoor.n_frames - 1


def test_one_start_pose_only(indoor):
    with pytest.raises(ShapeError):
        make_hybrid(indoor, FAST).track(indoor, x0=indoor.start_pose.expand(2, -1), progress=False)


def test_cli_track_hybrid_equals_the_python_api(indoor, tmp_path):
    import numpy as np

    from posenet_hybrid.cli import main

    d = indoor.save(tmp_path / "seq")
    args = ["--set", "particles=8", "layers=2", "refine=2", "energy_max=-1", "lht.samples=400",
            "lht.per_camera=20", "lht.icp_rounds=2", "ikst.samples=100"]
    assert main(["track", "--tracker", "hybrid", "--sequence", str(d), "--out", str(tmp_path / "r"),
                 "--frames", "2", *args]) == 0
    z = np.load(tmp_path / "r" / "poses.npz")
    res = make_hybrid(indoor, _fast(energy_max=-1.0)).track(indoor, frames=2, progress=False)
    np.testing.assert_allclose(z["poses"], res.poses.numpy(), rtol=0, atol=1e-12)
