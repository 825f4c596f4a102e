"""posenet_hybrid/cli/real_example.py: ``posenet-hybrid example-recording DIR`` and its options."""

import numpy as np
import torch

from posenet_hybrid.cli import main
from posenet_hybrid.data.real import load_real_sequence, write_real_example


def test_example_recording_equals_the_library_function(tmp_path, capsys):
    out = tmp_path / "rec"
    assert main(["example-recording", str(out), "--frames", "2", "--calibration", "opencv",
                 "--imu-column", "time_s", "--start-pose", "npy", "--seed", "1"]) == 0
    assert capsys.readouterr().out.strip() == str(out)
    assert (out / "calibration").is_dir() and (out / "start_pose.npy").is_file()
    assert "time_s" in (out / "imu.csv").read_text().splitlines()[0]
    seq = write_real_example(tmp_path / "ref", frames=2, calibration="opencv", imu_column="time_s",
                             start_pose="npy", seed=1)
    got = load_real_sequence(out)
    assert got.n_frames == 2 and torch.equal(got.silhouettes, seq.silhouettes[:2])
    np.testing.assert_allclose(got.start_pose.numpy(), seq.ground_truth.poses[0].double().numpy(),
                               atol=1e-12)


def test_example_recording_options_from_config(tmp_path, capsys):
    cfg = tmp_path / "ex.yaml"
    cfg.write_text("example-recording:\n  frames: 1\n  suite: outdoor\n  start-pose: json\n")
    assert main(["example-recording", str(tmp_path / "rec"), "--config", str(cfg)]) == 0
    assert load_real_sequence(tmp_path / "rec").n_frames == 1
    cfg.write_text("frames: 1\nmotion: moonwalk\n")
    assert main(["example-recording", str(tmp_path / "x"), "--config", str(cfg)]) == 2
    assert "moonwalk" in capsys.readouterr().err and not (tmp_path / "x").exists()
