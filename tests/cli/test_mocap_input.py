"""Every command that takes mocap files reads the thesis31 BVH files the package writes
(the demo's motions and tracked motions, ``track``'s ``motion.bvh``): they are read back as
thesis31 motions (body.formats.thesis31_from_bvh), never sent to the CMU retargeting."""

from __future__ import annotations

import json

import pytest
import torch

from posenet_hybrid.body.formats import read_motion, write_bvh
from posenet_hybrid.body.motion import Motion
from posenet_hybrid.body.presets import thesis31
from posenet_hybrid.cli import main as cli_main
from posenet_hybrid.data.procedural import procedural_motion


@pytest.fixture
def bvh_files(tmp_path):
    """A demo motion (thesis31 as is) and a tracked motion on a subject's body (1.6 m)."""
    walk = procedural_motion("walking", seconds=0.6)
    write_bvh(walk, tmp_path / "walking.bvh")
    jog = procedural_motion("jogging", seconds=0.6)
    tracked = Motion(thesis31(1.6), jog.poses, jog.fps, "tracked_indoor_lht")
    write_bvh(tracked, tmp_path / "tracked_indoor_lht.bvh")
    return [tmp_path / "walking.bvh", tmp_path / "tracked_indoor_lht.bvh"]


def test_render_posebits_reads_thesis31_bvh(bvh_files, tmp_path):
    out = tmp_path / "images"
    assert cli_main(["render-posebits", "--mocap", *map(str, bvh_files), "--out", str(out),
                     "--per-file", "2", "--size", "64", "32"]) == 0
    for split in ("train", "test"):
        pngs = sorted((out / split).rglob("*.png"))
        assert len(pngs) == 2, split


def test_synth_reads_thesis31_bvh(bvh_files, tmp_path):
    out = tmp_path / "seq"
    assert cli_main(["synth", "--suite", "indoor", "--mocap", str(bvh_files[1]), "--out",
                     str(out), "--frames", "3"]) == 0
    meta = json.loads(next(out.glob("*/meta.json")).read_text())
    assert meta["retarget_error_m"] is None  # already thesis31: not retargeted


@pytest.mark.slow
def test_posebit_model_reads_thesis31_bvh(bvh_files, tmp_path):
    out = tmp_path / "model"
    assert cli_main(["posebit-model", "--mocap", *map(str, bvh_files), "--out", str(out),
                     "--per-file", "6", "--n-select", "2"]) == 0
    assert (out / "model.json").is_file()


def test_read_motion_of_the_written_files_is_exact(bvh_files):
    for p in bvh_files:
        m = read_motion(p)
        assert m.skeleton.joint_names == thesis31().joint_names
        assert torch.isfinite(m.poses).all()
