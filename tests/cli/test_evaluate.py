"""posenet_hybrid/cli/evaluate.py: bad tracking results are errors naming the file."""

from posenet_hybrid.cli import main


def test_evaluate_rejects_a_foreign_npz(tmp_path, capsys):
    import numpy as np

    from posenet_hybrid.data.procedural import procedural_motion
    from posenet_hybrid.data.synth import make_sequence

    seq_dir = make_sequence(procedural_motion("walking", 0.2), "indoor", seed=0).save(tmp_path / "seq")
    res = tmp_path / "res"
    res.mkdir()
    assert main(["evaluate", "--sequence", str(seq_dir), "--result", str(res),
                 "--out", str(tmp_path / "e")]) == 2
    assert "missing poses.npz" in capsys.readouterr().err
    np.savez(res / "poses.npz", other=np.zeros(3))
    assert main(["evaluate", "--sequence", str(seq_dir), "--result", str(res),
                 "--out", str(tmp_path / "e")]) == 2
    assert "poses" in capsys.readouterr().err
    np.savez(res / "poses.npz", poses=np.full((3, 31), np.nan))
    assert main(["evaluate", "--sequence", str(seq_dir), "--result", str(res),
                 "--out", str(tmp_path / "e")]) == 2


def test_evaluate_a_recording_against_its_validation_imus(tmp_path, capsys):
    import json

    from posenet_hybrid.data.procedural import procedural_motion
    from posenet_hybrid.data.real import export_real
    from posenet_hybrid.data.synth import make_sequence

    seq = make_sequence(procedural_motion("walking", 0.3), "outdoor", seed=0, frames=3)
    rec = export_real(seq, tmp_path / "rec")
    assert main(["track", "--tracker", "ikst", "--sequence", str(rec), "--out", str(tmp_path / "res"),
                 "--set", "n_particles=20", "n_layers=2"]) == 0
    assert "3 frames at" in capsys.readouterr().out
    assert main(["evaluate", "--sequence", str(rec), "--result", str(tmp_path / "res"),
                 "--out", str(tmp_path / "e")]) == 0
    m = json.loads((tmp_path / "e" / "metrics.json").read_text())
    assert m["against"] == "measured IMUs" and m["tracker"] == "ikst" and "mpjpe_mm" not in m
    assert 0.0 < m["validation_mean_deg"] < 90.0
    assert (tmp_path / "e" / f"error_curves_{rec.name}.png").is_file()
