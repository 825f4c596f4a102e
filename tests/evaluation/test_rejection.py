"""posenet_hybrid/evaluation/rejection.py: rejection sampling vs IK manifold sampling (Fig. 5.15b)."""

import math

import torch

from posenet_hybrid.body.kinematics import KinematicChain
from posenet_hybrid.body.presets import thesis31
from posenet_hybrid.evaluation.rejection import (
    N_PARTICLES,
    centre_pose,
    ik_particles,
    ik_seconds,
    ik_setup,
    measure_rejection,
    plot_rejection_vs_ik,
    rejection_markdown,
)
from posenet_hybrid.geometry import quaternion
from posenet_hybrid.sensors.imu import IMURig, sensor_orientations


def test_centre_pose_inside_the_limits_and_seeded():
    sk = thesis31()
    x = centre_pose(0)
    lo, hi = sk.limits(torch.float64)
    assert x.shape == (1, 31) and bool(((x[0, 6:] >= lo[6:]) & (x[0, 6:] <= hi[6:])).all())
    assert torch.equal(x, centre_pose(0)) and not torch.equal(x, centre_pose(1))


def test_ik_setup_particles_satisfy_the_sensors():
    mm, q, x_a0 = ik_setup(torch.float64)
    assert q.shape == (5, 4) and x_a0.shape == (1, mm.active_dim)
    xa = ik_particles(mm, x_a0, 7)
    assert xa.shape == (7, mm.active_dim) and torch.equal(xa, ik_particles(mm, x_a0, 7))
    x = mm.g_inv(xa, q.expand(7, 5, 4))  # noise-free: the reconstructed poses meet the measurements
    sk, rig = thesis31(), IMURig.thesis_outdoor()
    R = sensor_orientations(KinematicChain(sk, torch.float64), x, rig, torch.eye(3, dtype=torch.float64)
                            .expand(5, 3, 3))
    assert torch.allclose(quaternion.from_matrix(R).abs(), q.abs().expand(7, 5, 4), atol=1e-6)


def test_measure_one_sensor_rejection_finishes():
    r = measure_rejection(1, 0.1, 0.02, max_draws=4000, budget=20.0, tol=10.0, batch=2000)
    assert r["sensors"] == 1 and r["constrained_dof"] == 3 and r["draws"] == 4000
    assert 0 < r["acceptance"] == r["accepted_draws"] / r["draws"] <= 1
    assert r["kind"] == "measured" and r["all_accepted"] and r["seconds_per_frame"] > 0


def test_no_accepted_proposal_gives_a_lower_bound():
    r = measure_rejection(5, 0.5, 0.1, max_draws=1000, budget=20.0, tol=0.5, batch=1000)
    assert r["accepted_draws"] == 0 and r["kind"] == "lower bound"
    assert r["seconds_per_frame"] == N_PARTICLES / (3.0 / r["draws"]) * r["seconds_per_proposal"]


def test_markdown_and_plot(tmp_path):
    rows = [{"sensors": 1, "constrained_dof": 3, "sigma": 0.1, "draws": 100_000, "accepted_draws": 5000,
             "acceptance": 0.05, "seconds_per_proposal": 1e-6, "seconds_per_frame": 0.004,
             "kind": "measured"},
            {"sensors": 5, "constrained_dof": 15, "sigma": 0.1, "draws": 100_000, "accepted_draws": 0,
             "acceptance": 0.0, "seconds_per_proposal": 1e-6, "seconds_per_frame": 7200.0,
             "kind": "lower bound"}]
    md = rejection_markdown(rows, 0.002, "python scripts/bench_rejection.py", 0.02, 1000.0)
    lines = md.splitlines()
    assert lines[2] == ("| 0.1 | 3 | 5.00e-02 (5,000 of 100,000) | 0.004 s | measured | 2.0 ms | 2× "
                        "| `python scripts/bench_rejection.py` |")
    assert "| 2.0 h | lower bound | 2.0 ms | 3,600,000× |" in lines[3] and "κ = 1000" in md
    p = plot_rejection_vs_ik(rows, 0.002, tmp_path / "fig.png")
    assert p.stat().st_size > 5000


def test_ik_seconds_is_a_time():
    s = ik_seconds(repeats=1)
    assert math.isfinite(s) and 0 < s < 5
