"""The evaluation runner: recordings scored against their own IMUs (checked with scipy), one loop
for sequences × trackers, saved results that score the same when read back."""

import json
import math

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from posenet_hybrid.body.kinematics import KinematicChain
from posenet_hybrid.data.procedural import procedural_motion
from posenet_hybrid.data.real import export_real, load_real_sequence
from posenet_hybrid.data.synth import make_sequence
from posenet_hybrid.evaluation.report import evaluate_sequence, sensor_errors
from posenet_hybrid.evaluation.runner import evaluate_result, headline_error, run_experiment
from posenet_hybrid.tracking.result import TrackResult

CHEAP_LHT = {"per_camera": 30, "samples": 800, "icp_rounds": 1, "lm_iterations": 2}


@pytest.fixture(scope="module")
def outdoor():
    return make_sequence(procedural_motion("walking", 0.5), "outdoor", seed=2, frames=12)


@pytest.fixture(scope="module")
def recording(outdoor, tmp_path_factory):
    return load_real_sequence(export_real(outdoor, tmp_path_factory.mktemp("rec")))


def _scipy_errors(skel, poses, bones, quats):
    """Per frame/sensor angle (deg) between measured R_TS(t) and R_TB(x_t) R_BS, R_BS from frame 0."""
    R_TB = KinematicChain(skel, torch.float64).bone_rotations(poses)[:, bones].numpy()
    q = quats.numpy()
    meas = [Rotation.from_quat(q[:, s], scalar_first=True) for s in range(q.shape[1])]
    out = np.zeros(q.shape[:2])
    for s in range(q.shape[1]):
        R_BS = Rotation.from_matrix(R_TB[0, s]).inv() * meas[s][0]
        pred = Rotation.from_matrix(R_TB[:, s]) * R_BS
        out[:, s] = np.degrees((meas[s].inv() * pred).magnitude())
    return out


def test_recording_scored_against_its_validation_imus(outdoor, recording):
    assert getattr(recording, "ground_truth", None) is None and recording.validation_imu is not None
    poses = outdoor.ground_truth.poses  # the true motion, scored without the truth
    e = sensor_errors(recording, poses, "validation")
    bones = recording.rig.bone_index(recording.skeleton, "validation")
    ref = _scipy_errors(recording.skeleton, poses, bones, recording.validation_imu.quats.double())
    assert np.allclose(e.numpy(), ref, atol=1e-6)
    m = evaluate_sequence(recording, poses)
    assert m["against"] == "measured IMUs" and "mpjpe_mm" not in m
    assert m["validation_mean_deg"] == pytest.approx(ref[1:].mean(), abs=1e-6)  # Eq. 5.40, frames >= 1
    # the truth is within the outdoor IMU noise of the validation sensors (kappa = 1000, drift,
    # latency, 1-frame desync: a few degrees), a standing pose is not
    assert m["validation_mean_deg"] < 12.0
    still = poses[:1].expand_as(poses)
    assert evaluate_sequence(recording, still)["validation_mean_deg"] > m["validation_mean_deg"] + 3.0


def test_lost_validation_samples_are_left_out(recording, outdoor):
    import dataclasses

    q = recording.validation_imu.quats.clone()
    q[3:6, 1] = float("nan")
    val = dataclasses.replace(recording.validation_imu, quats=q)
    rec = dataclasses.replace(recording, validation_imu=val)
    e = sensor_errors(rec, outdoor.ground_truth.poses, "validation")
    assert torch.isnan(e[3:6, 1]).all() and not torch.isnan(e[:, 0]).any()
    m = evaluate_sequence(rec, outdoor.ground_truth.poses)
    assert math.isfinite(m["validation_mean_deg"])


def test_truth_scores_zero(outdoor):
    m = evaluate_sequence(outdoor, outdoor.ground_truth.poses)
    assert m["against"] == "ground truth" and m["first_frame"] == 1
    assert m["mpjpe_mm"] == pytest.approx(0, abs=1e-6)
    assert m["validation_mean_deg"] == pytest.approx(0, abs=1e-4)
    assert headline_error(m)[0].startswith("validation")


def test_run_experiment_saves_what_it_scores(tmp_path):
    seq = make_sequence(procedural_motion("walking", 0.3), "indoor", seed=0, frames=4)
    exp = run_experiment([seq], ["video-local", "lht"], out=tmp_path,
                         configs={"lht": CHEAP_LHT, "video-local": CHEAP_LHT}, progress=False)
    assert [r.tracker for r in exp.runs] == ["video-local", "lht"]
    table = exp.table()
    assert "lht (LS)" in table and "video-local (L)" in table and table.count("\n") == 3
    for r in exp.runs:
        d = tmp_path / seq.name / r.tracker
        back = TrackResult.load(d, pose_dim=31)
        assert torch.equal(back.poses, r.result.poses)
        saved = json.loads((d / "metrics.json").read_text())
        assert saved["mean_deg"] == pytest.approx(r.metrics["mean_deg"])
        again = evaluate_result(seq, back)
        assert again["mean_deg"] == pytest.approx(r.metrics["mean_deg"])
    paths = exp.plot_curves()
    assert all(p.is_file() and p.stat().st_size > 1000 for p in paths)
    s = json.loads(exp.write_summary().read_text())
    assert set(s["average"]) == {"video-local", "lht"}


def test_plot_curves_file_names_and_title(tmp_path):
    seq = make_sequence(procedural_motion("walking", 0.3), "indoor", seed=0, frames=3)
    seq.name = "walk"
    exp = run_experiment([seq], ["lht"], configs={"lht": CHEAP_LHT}, progress=False)
    assert exp.out is None
    paths = exp.plot_curves(tmp_path, curves="curves_{sequence}.png", histogram=None,
                            title="{sequence}: {which}")
    assert paths == [tmp_path / "curves_walk.png"] and paths[0].stat().st_size > 1000
    paths = exp.plot_curves(tmp_path, curves="c.png", histogram="h.png")
    assert [p.name for p in paths] == ["c.png", "h.png"]
