"""``posenet-hybrid track`` options for recordings: --clean-masks reaches load_real_sequence, and the
summary line of a one-frame recording."""

import json

import numpy as np
import pytest

import posenet_hybrid.evaluation.batch as batch
from posenet_hybrid.cli import main


@pytest.fixture
def recording(tmp_path):
    """A folder that find_sequences takes for a recording (the loader is not reached here)."""
    d = tmp_path / "rec"
    d.mkdir()
    (d / "cameras.json").write_text(json.dumps([{"K": np.eye(3).tolist(), "R": np.eye(3).tolist(),
                                                 "t": [0, 0, 1], "width": 4, "height": 4}]))
    return d


@pytest.mark.parametrize("flags, want", [([], None), (["--clean-masks"], {"clean_masks": True}),
                                         (["--clean-masks", "--fps", "30"],
                                          {"clean_masks": True, "fps": 30.0})])
def test_clean_masks_is_passed_to_the_loader(recording, tmp_path, monkeypatch, flags, want):
    seen = {}

    def fake_track_many(seqs, tracker, out, **kw):
        seen.update(kw)
        return [batch.BatchItem(recording, out, 1, float("nan"))]

    monkeypatch.setattr(batch, "track_many", fake_track_many)
    assert main(["track", "--sequence", str(recording), "--out", str(tmp_path / "o"), *flags]) == 0
    assert seen["load_kwargs"] == want


def test_one_frame_summary_line(recording, tmp_path, monkeypatch, capsys):
    item = batch.BatchItem(recording, tmp_path / "o", 1, float("nan"))
    monkeypatch.setattr(batch, "track_many", lambda *a, **k: [item])
    assert main(["track", "--sequence", str(recording), "--out", str(tmp_path / "o")]) == 0
    out = capsys.readouterr().out
    assert "1 frame (the start pose only)" in out and "nan" not in out
