"""posenet_hybrid.body.formats.mocap (read any mocap file by its kind) and the thesis31 checks
(body.presets.is_thesis31, body.retarget.to_thesis31)."""

from __future__ import annotations

import pytest
import torch

from posenet_hybrid.body.formats import CMU_SCALE, motion_source, read_bvh, read_motion
from posenet_hybrid.body.motion import Motion
from posenet_hybrid.body.presets import is_thesis31, thesis31
from posenet_hybrid.body.retarget import retarget, to_thesis31
from posenet_hybrid.errors import FormatError


def test_is_thesis31_by_joints_and_dofs_not_by_name():
    base = thesis31()
    assert is_thesis31(base)
    assert is_thesis31(base.with_rest_positions(base.rest_positions * 1.1, name="subject"))
    from posenet_hybrid.body.skeleton import Skeleton

    other = Skeleton(base.joint_names, base.parents, base.rest_positions, base.dofs[:-1],
                     name="thesis31")                                # same name, one DoF fewer
    assert not is_thesis31(other)


def test_to_thesis31_keeps_a_thesis31_motion():
    m = Motion(thesis31(), torch.zeros(3, 31, dtype=torch.float64), 30.0)
    assert to_thesis31(m) is m


def test_motion_source_errors(tmp_path):
    with pytest.raises(FormatError, match="no such mocap file"):
        motion_source(tmp_path / "missing.bvh")
    (tmp_path / "x.c3d").write_text("")
    with pytest.raises(FormatError, match="unknown mocap format"):
        read_motion(tmp_path / "x.c3d")


def test_read_motion_bvh_is_the_reader_at_cmu_scale(mocap):
    p = mocap / "cmu_bvh" / "walk" / "07_01.bvh"
    if not p.is_file():
        pytest.skip(f"{p} is missing")
    assert motion_source(p) == ("bvh", None)
    a, b = read_motion(p, trim_glitches=False), read_bvh(p, CMU_SCALE)
    assert torch.equal(a.poses, b.poses) and torch.equal(a.skeleton.rest_positions,
                                                         b.skeleton.rest_positions)
    assert not is_thesis31(a.skeleton)
    r = to_thesis31(a.slice(0, 5))
    assert is_thesis31(r.skeleton)
    torch.testing.assert_close(r.poses, retarget(a.slice(0, 5)).motion.poses)


def test_read_motion_trims_the_expmap_glitch_frame(mocap):
    files = sorted((mocap / "cmu38_expmap" / "train").glob("*/*.txt"))
    if not files:
        pytest.skip("no CMU expmap files")
    kind, skel = motion_source(files[0])
    assert kind == "cmu_expmap" and skel.name == "cmu38_skeleton.json"
    raw, trimmed = read_motion(files[0], trim_glitches=False), read_motion(files[0])
    assert len(trimmed) == len(raw) - 1                  # the one glitch frame of that export
    assert torch.equal(trimmed.poses, raw.poses[1:])
