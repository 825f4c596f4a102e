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


def test_track_reports_the_tracked_mask_iou(tmp_path, capsys):
    """A worked-example recording tracked end to end: info.json holds the tracked body's mask IoU
    every --iou-every frames (checked against mask_iou of the saved poses), the summary prints it
    and mask_iou.png is written; --iou-every 0 leaves it out."""
    import torch

    from posenet_hybrid.data.real import load_real_sequence, write_real_example
    from posenet_hybrid.evaluation.metrics import mask_iou
    from posenet_hybrid.tracking.result import TrackResult

    rec = tmp_path / "rec"
    write_real_example(rec, frames=6)
    out = tmp_path / "o"
    assert main(["track", "--sequence", str(rec), "--out", str(out), "--tracker", "video-local",
                 "--iou-every", "2"]) == 0
    printed = capsys.readouterr().out
    info = json.loads((out / "info.json").read_text())["mask_iou"]
    assert info["frames"] == [0, 2, 4] and (out / "mask_iou.png").is_file()
    seq, res = load_real_sequence(rec), TrackResult.load(out)
    ref = mask_iou(seq.body(), seq.cameras, res.poses[4], seq.silhouettes[4])
    assert np.allclose(info["per_frame"][2], ref.numpy(), atol=1e-12)
    per_frame = torch.tensor(info["per_frame"], dtype=torch.float64)
    assert info["mean"] == pytest.approx(float(per_frame.mean()), abs=1e-12)
    assert f"mean {info['mean']:.2f}" in printed and "tracked mask IoU (3 frames, every 2)" in printed
    assert main(["track", "--sequence", str(rec), "--out", str(tmp_path / "o2"), "--tracker",
                 "video-local", "--iou-every", "0"]) == 0
    assert "mask_iou" not in json.loads((tmp_path / "o2" / "info.json").read_text())
    assert main(["track", "--sequence", str(rec), "--out", str(tmp_path / "o3"), "--iou-every", "-1"]) == 2


def test_uncertain_sensor_offsets_are_printed(recording, tmp_path, monkeypatch, capsys):
    """A sensor whose kept offset few fitted frames support is named in the summary, with its count
    and how far step 7 moved it."""
    rep = {"body": "fit", "start": "search",
           "sensor_offsets": {"agreement": {"left_hand": [1, 6], "neck": [6, 6]}, "uncertain": ["left_hand"],
                              "tracking_moved_deg": {"left_hand": 147.2}}}
    item = batch.BatchItem(recording, tmp_path / "o", 5, 10.0, rep)
    monkeypatch.setattr(batch, "track_many", lambda *a, **k: [item])
    assert main(["track", "--sequence", str(recording), "--out", str(tmp_path / "o")]) == 0
    out = capsys.readouterr().out
    assert "sensor offsets uncertain" in out and "left_hand (1/6)" in out and "neck" not in out
    assert "re-estimated by tracking the first frames (moved left_hand 147°)" in out
    item.prepare["sensor_offsets"]["uncertain"] = []
    assert main(["track", "--sequence", str(recording), "--out", str(tmp_path / "o")]) == 0
    assert "sensor offsets uncertain" not in capsys.readouterr().out
