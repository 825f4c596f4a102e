"""posenet_hybrid/cli/track.py: --config is the tracker's YAML, --set overrides single fields."""

import numpy as np
import pytest

from posenet_hybrid.cli import main
from posenet_hybrid.cli.track import tracker_settings
from posenet_hybrid.tracking.local import LHTConfig
from posenet_hybrid.tracking.sampling import IKSTConfig


def test_tracker_settings_precedence(tmp_path):
    cfg = tmp_path / "t.yaml"
    cfg.write_text("lht:\n  per_camera: 40\n  seed: 3\nikst:\n  n_layers: 4\n")
    assert tracker_settings("lht") == LHTConfig().to_dict()  # the defaults
    got = tracker_settings("video-local", cfg, ["seed=5"])
    assert (got["per_camera"], got["seed"]) == (40, 5)  # --set > YAML > defaults
    assert got["icp_rounds"] == LHTConfig().icp_rounds
    got = tracker_settings("rejection", cfg, ["n_particles=12", "sigma=0.1"])
    assert (got["n_layers"], got["n_particles"], got["sigma"]) == (4, 12, 0.1)
    assert set(got) == set(IKSTConfig().to_dict())


def test_set_errors_name_the_key(tmp_path, capsys):
    base = ["track", "--tracker", "lht", "--sequence", str(tmp_path), "--out", str(tmp_path / "o")]
    (tmp_path / "meta.json").write_text("{}")  # a sequence folder by its kind; never read
    assert main([*base, "--set", "n_particles=10"]) == 2  # an IKST field, not LHT's
    err = capsys.readouterr().err
    assert "n_particles" in err and "per_camera" in err  # the known ones are listed
    assert main([*base, "--set", "per_camera=many"]) == 2
    err = capsys.readouterr().err
    assert "--set per_camera=many" in err and "lht.per_camera must be int" in err
    assert main([*base, "--set", "per_camera"]) == 2
    assert "KEY=VALUE" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


@pytest.fixture(scope="module")
def tiny_sequence(tmp_path_factory):
    from posenet_hybrid.data.procedural import procedural_motion
    from posenet_hybrid.data.synth import make_sequence

    seq = make_sequence(procedural_motion("walking", 0.2), "outdoor", seed=2, frames=3)
    return seq, seq.save(tmp_path_factory.mktemp("seq") / "walk")


def test_track_with_config_and_set_equals_the_python_api(tiny_sequence, tmp_path):
    from posenet_hybrid.tracking.registry import make_tracker

    seq, d = tiny_sequence
    cfg = tmp_path / "ikst.yaml"
    cfg.write_text("ikst:\n  n_particles: 8\n  n_layers: 2\n  samples: 60\n  seed: 1\n")
    assert main(["track", "--tracker", "video-global", "--sequence", str(d), "--out",
                 str(tmp_path / "r"), "--frames", "2", "--config", str(cfg), "--set", "seed=4",
                 "n_layers=3"]) == 0
    z = np.load(tmp_path / "r" / "poses.npz")
    ref = make_tracker("video-global", seq, {"n_particles": 8, "n_layers": 3, "samples": 60, "seed": 4})
    res = ref.track(seq, frames=2, progress=False)
    np.testing.assert_array_equal(z["poses"], res.poses.numpy())
