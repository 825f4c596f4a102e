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


# ----------------------------------------------------------------- thesis31 BVH files
def _written(tmp_path, skeleton=None, name="walking"):
    from posenet_hybrid.body.formats import write_bvh
    from posenet_hybrid.data.procedural import procedural_motion

    m = procedural_motion("walking", seconds=0.5)
    m = Motion(skeleton or m.skeleton, m.poses.to(torch.float64), m.fps, name)
    path = tmp_path / f"{name}.bvh"
    write_bvh(m, path)
    return m, path


def test_thesis31_bvh_reads_back_as_thesis31(tmp_path):
    from posenet_hybrid.body.formats import is_thesis31_bvh

    m, path = _written(tmp_path)
    assert is_thesis31_bvh(path)
    r = read_motion(path)
    assert is_thesis31(r.skeleton) and r.skeleton.name == "thesis31"
    assert to_thesis31(r) is r                            # no retargeting: it already is one
    assert r.fps == m.fps and len(r) == len(m) and r.name == "walking"
    torch.testing.assert_close(r.poses, m.poses, atol=1e-7, rtol=0)
    torch.testing.assert_close(r.joint_positions(), m.joint_positions(), atol=1e-7, rtol=0)


def test_thesis31_bvh_keeps_the_subjects_proportions(tmp_path):
    small = thesis31(1.6)
    m, path = _written(tmp_path, small, "tracked_indoor_lht")
    r = read_motion(path)
    assert is_thesis31(r.skeleton) and r.skeleton.name == "thesis31_subject"
    torch.testing.assert_close(r.skeleton.rest_positions, small.rest_positions.to(
        r.skeleton.rest_positions.dtype), atol=1e-7, rtol=0)
    torch.testing.assert_close(r.joint_positions(), m.joint_positions(), atol=1e-7, rtol=0)


def test_hand_edited_thesis31_bvh_is_a_clear_error(tmp_path):
    _, path = _written(tmp_path)
    text = path.read_text().replace("CHANNELS 1 Yrotation", "CHANNELS 1 Zrotation", 1)
    path.write_text(text)
    with pytest.raises(FormatError, match="not about the axis of thesis31 DoF"):
        read_motion(path)


def test_other_bvh_is_read_at_cmu_scale(tmp_path):
    from posenet_hybrid.body.formats import is_thesis31_bvh

    _, path = _written(tmp_path)
    text = path.read_text().replace("JOINT left_knee", "JOINT LeftKnee")
    path.write_text(text)
    assert not is_thesis31_bvh(path)
    a, b = read_motion(path, trim_glitches=False), read_bvh(path, CMU_SCALE)
    assert torch.equal(a.skeleton.rest_positions, b.skeleton.rest_positions)
