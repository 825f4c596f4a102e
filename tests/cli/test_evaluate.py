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
