"""posenet_hybrid/cli/annotate.py: the command checks its arguments before serving (the server:
tests/annotate/)."""

from posenet_hybrid.cli import main


def test_annotate_needs_images_and_db(tmp_path, capsys):
    assert main(["annotate", "--images", str(tmp_path)]) == 2
    assert "annotate needs --images DIR and --db FILE" in capsys.readouterr().err
    assert main(["annotate", "export", "--db", str(tmp_path / "x.sqlite")]) == 2
    assert "annotate export needs --db FILE and --out FILE.csv" in capsys.readouterr().err


def test_bad_posebit_set_fails_before_binding(tmp_path, capsys):
    assert main(["annotate", "--images", str(tmp_path), "--db", str(tmp_path / "a.sqlite"),
                 "--posebits", "nonsense:3"]) == 2
    assert "nonsense" in capsys.readouterr().err
    assert not (tmp_path / "a.sqlite").exists()
