"""posenet_hybrid/cli/fit_body.py and track --body/--start: a fitted body.json that a recording loads."""

import json

from posenet_hybrid.cli import main


def test_fit_body_writes_a_body_the_recording_loads(tmp_path, capsys):
    from posenet_hybrid.data.procedural import procedural_motion
    from posenet_hybrid.data.real import export_real, load_real_sequence
    from posenet_hybrid.data.synth import make_sequence

    seq = make_sequence(procedural_motion("walking", 0.3), "indoor", seed=1, frames=2, version=2)
    rec = export_real(seq, tmp_path / "rec")
    (rec / "body.json").unlink()  # a user's recording without the body
    assert main(["fit-body", "--sequence", str(rec), "--out", str(tmp_path / "fit" / "body.json")]) == 0
    out = capsys.readouterr().out
    assert "mask IoU of frame 0 per camera" in out
    shape = json.loads((tmp_path / "fit" / "body.json").read_text())["shape"]
    assert 0.8 < shape["height_scale"] < 1.2
    # a recording holding that file loads the fitted body (skeleton and part radii)
    (rec / "body.json").write_text((tmp_path / "fit" / "body.json").read_text())
    r = load_real_sequence(rec)
    assert r.meta["body"]["given"] is True and r.radius_scale is not None
    assert abs(float(r.skeleton.rest_positions[:, 2].max()) - 1.75 * shape["height_scale"]) < 0.05
    # track --body FILE uses it without fitting
    assert main(["track", "--tracker", "lht", "--sequence", str(rec), "--out", str(tmp_path / "res"),
                 "--body", str(rec / "body.json"), "--start", "given",
                 "--set", "per_camera=20", "samples=500", "icp_rounds=1", "lm_iterations=1"]) == 0
    assert "body given, start given" in capsys.readouterr().out
    assert not (tmp_path / "res" / "body.json").exists()
