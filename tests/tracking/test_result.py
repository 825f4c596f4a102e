"""TrackResult files: save/load round trip, older results without info.json, malformed fields."""

import json

import numpy as np
import pytest
import torch

from posenet_hybrid.body.formats import read_bvh
from posenet_hybrid.body.presets import thesis31
from posenet_hybrid.errors import FormatError
from posenet_hybrid.tracking.result import Step, TrackResult


def _result(T=5, B=2, D=31):
    g = torch.Generator().manual_seed(0)
    pa = 0.1 * torch.randn(T, B, D, generator=g, dtype=torch.float64)
    return TrackResult(pa[:, 0].clone(), pa, torch.rand(T, B, dtype=torch.float64),
                       torch.randint(0, 5, (T, B)), torch.rand(T, B) > 0.5,
                       torch.tensor([False, True, False, False, False]), torch.rand(T, dtype=torch.float64),
                       12.5, {"config": {"a": 1}, "R_BS": np.eye(3)[None].tolist(),
                              "events": {"1": {"flag": "no silhouettes"}}, "x": float("nan")}, "lht")


def test_round_trip(tmp_path):
    r = _result()
    d = r.save(tmp_path / "res", thesis31(), 40.0)
    back = TrackResult.load(d, pose_dim=31)
    for k in ("poses", "poses_all", "energy", "iterations", "converged", "flagged", "seconds"):
        assert torch.equal(getattr(back, k), getattr(r, k)), k
    assert back.fps == 12.5 and back.tracker == "lht"
    assert back.events == {1: {"flag": "no silhouettes"}}
    assert back.info["x"] is None  # strict JSON: NaN is written as null
    json.loads((d / "info.json").read_text())  # valid JSON
    m = read_bvh(d / "motion.bvh")
    assert len(m) == 5 and m.fps == pytest.approx(40.0)


def test_old_result_without_info(tmp_path):
    np.savez_compressed(tmp_path / "poses.npz", poses=np.zeros((3, 31)), fps=np.float64(2.0),
                        tracker="ikst")
    r = TrackResult.load(tmp_path)
    assert r.poses_all.shape == (3, 1, 31) and r.info == {} and r.tracker == "ikst"


@pytest.mark.parametrize("arrays, match", [
    ({"energy": np.zeros((3, 1))}, "poses"),
    ({"poses": np.zeros((3, 30))}, r"\(T, 31\)"),
    ({"poses": np.full((3, 31), np.nan)}, "NaN"),
    ({"poses": np.zeros((3, 31)), "flagged": np.zeros(4, bool)}, "flagged"),
    ({"poses": np.zeros((3, 31)), "poses_all": np.zeros((3, 2, 30))}, "poses_all"),
])
def test_malformed(tmp_path, arrays, match):
    np.savez_compressed(tmp_path / "poses.npz", **arrays)
    with pytest.raises(FormatError, match=match):
        TrackResult.load(tmp_path, pose_dim=31)


def test_missing_and_bad_info(tmp_path):
    with pytest.raises(FormatError, match="missing poses.npz"):
        TrackResult.load(tmp_path)
    _result().save(tmp_path)
    (tmp_path / "info.json").write_text("{not json")
    with pytest.raises(FormatError, match="info.json"):
        TrackResult.load(tmp_path)


def test_held_step():
    x = torch.ones(2, 31, dtype=torch.float64)
    s = Step.held(x, "no silhouettes")
    assert s.flagged and s.events == {"flag": "no silhouettes"} and torch.equal(s.poses, x)
    assert s.energy.shape == (2,) and not s.converged.any()
