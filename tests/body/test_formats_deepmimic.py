"""Tests of posenet_hybrid.body.formats.deepmimic against the real DeepMimic clips.

The reference forward kinematics below is written independently with numpy and
scipy from the clip layout (local quaternion / revolute stacks along the tree).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from posenet_hybrid.body.formats.deepmimic import read_deepmimic
from posenet_hybrid.body.kinematics import KinematicChain
from posenet_hybrid.errors import FormatError


@pytest.fixture(scope="module")
def character(mocap) -> Path:
    return mocap / "deepmimic" / "humanoid3d_character.json"


def _clips(mocap: Path) -> list[Path]:
    return sorted((mocap / "deepmimic").glob("humanoid3d_*.txt"))


def _quat_matrix(q_wxyz: np.ndarray) -> np.ndarray:
    return Rotation.from_quat(q_wxyz[..., [1, 2, 3, 0]]).as_matrix()


def _reference_fk(frames: np.ndarray, character: Path):
    """World positions ``(T, J, 3)`` and orientations ``(T, J, 3, 3)`` of the file's joints."""
    joints = json.loads(character.read_text())["Skeleton"]["Joints"]
    T, J = frames.shape[0], len(joints)
    A = np.zeros((T, J, 3, 3))
    p = np.zeros((T, J, 3))
    col = 8
    for j, jt in enumerate(joints):
        attach = np.array([jt["AttachX"], jt["AttachY"], jt["AttachZ"]])
        if jt["Parent"] == -1:
            A[:, j] = _quat_matrix(frames[:, 4:8])
            p[:, j] = frames[:, 1:4] + attach
            continue
        k = jt["Parent"]
        if jt["Type"] == "spherical":
            L = _quat_matrix(frames[:, col:col + 4])
            col += 4
        elif jt["Type"] == "revolute":
            L = Rotation.from_euler("z", frames[:, col:col + 1]).as_matrix()
            col += 1
        else:
            L = np.broadcast_to(np.eye(3), (T, 3, 3))
        A[:, j] = A[:, k] @ L
        p[:, j] = p[:, k] + np.einsum("tij,j->ti", A[:, k], attach)
    assert col == frames.shape[1]
    return p, A


def _check_clip(clip: Path, character: Path):
    m = read_deepmimic(clip, character)
    frames = np.asarray(json.loads(clip.read_text())["Frames"], dtype=np.float64)
    assert len(m) == frames.shape[0]
    assert m.name == clip.stem and m.poses.dtype == torch.float64
    assert math.isclose(m.fps, 1.0 / frames[:-1, 0].mean(), rel_tol=1e-12)
    chain = KinematicChain(m.skeleton).to(torch.float64)
    pos = chain.joint_positions(m.poses).numpy()
    rot = chain.bone_rotations(m.poses).numpy()
    p_ref, A_ref = _reference_fk(frames, character)
    J = p_ref.shape[1]
    np.testing.assert_allclose(pos[:, :J], p_ref, rtol=0, atol=1e-5)
    bones = [b for b, j in enumerate(m.skeleton.bone_joints) if j < J]
    joints = [m.skeleton.bone_joints[b] for b in bones]
    np.testing.assert_allclose(rot[:, bones], A_ref[:, joints], rtol=0, atol=1e-9)
    # bone lengths (incl. end sites) constant over time
    par = [max(k, 0) for k in m.skeleton.parents]
    lengths = np.linalg.norm(pos - pos[:, par], axis=-1)
    np.testing.assert_allclose(lengths, np.broadcast_to(m.skeleton.bone_lengths().numpy(),
                                                        lengths.shape), atol=1e-9)
    return m, pos


def test_skeleton_structure(mocap, character):
    m = read_deepmimic(mocap / "deepmimic" / "humanoid3d_walk.txt", character)
    sk = m.skeleton
    joints = json.loads(character.read_text())["Skeleton"]["Joints"]
    assert list(sk.joint_names[: len(joints)]) == [j["Name"] for j in joints]
    assert list(sk.parents[: len(joints)]) == [j["Parent"] for j in joints]
    n_sph = sum(j["Type"] == "spherical" for j in joints)
    n_rev = sum(j["Type"] == "revolute" for j in joints)
    assert sk.pose_dim == 6 + 3 * n_sph + n_rev == m.poses.shape[1]
    for j, jt in enumerate(joints):
        dofs = [d for d in sk.dofs if d.joint == j]
        parent = sk.rest_positions[jt["Parent"]].numpy() if jt["Parent"] >= 0 else 0
        np.testing.assert_allclose(sk.rest_positions[j].numpy() - parent,
                                   [jt["AttachX"], jt["AttachY"], jt["AttachZ"]], atol=1e-12)
        if jt["Type"] == "spherical":
            assert [d.axis for d in dofs] == [(1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)]
            assert [(d.lower, d.upper) for d in dofs] == [
                (jt[f"LimLow{k}"], jt[f"LimHigh{k}"]) for k in range(3)]
        elif jt["Type"] == "revolute":
            assert [d.axis for d in dofs] == [(0.0, 0.0, 1.0)]
            assert (dofs[0].lower, dofs[0].upper) == (jt["LimLow0"], jt["LimHigh0"])
        else:
            assert dofs == []
    # wrists are fixed leaves: end sites; head and feet get end sites from their bodies
    assert sk.is_end_site[sk.joint_index("right_wrist")]
    bodies = {b["Name"]: b for b in json.loads(character.read_text())["BodyDefs"]}
    head = bodies["neck"]
    np.testing.assert_allclose(
        sk.rest_positions[sk.joint_index("neck_end")] - sk.rest_positions[sk.joint_index("neck")],
        [0.0, head["AttachY"] + head["Param0"] / 2, 0.0], atol=1e-12)
    for side in ("left", "right"):
        foot = bodies[f"{side}_ankle"]
        e = sk.joint_index(f"{side}_ankle_end")
        assert sk.is_end_site[e] and sk.parents[e] == sk.joint_index(f"{side}_ankle")
        np.testing.assert_allclose(
            sk.rest_positions[e] - sk.rest_positions[sk.joint_index(f"{side}_ankle")],
            [foot["AttachX"] + foot["Param0"] / 2, foot["AttachY"], foot["AttachZ"]],
            atol=1e-12)


@pytest.mark.parametrize("name", ["walk", "roll", "dance_spin", "getup_facedown"])
def test_fk_matches_file_convention(mocap, character, name):
    m, pos = _check_clip(mocap / "deepmimic" / f"humanoid3d_{name}.txt", character)
    assert np.isfinite(pos).all()


def test_walk_is_human_sized(mocap, character):
    m, pos = _check_clip(mocap / "deepmimic" / "humanoid3d_walk.txt", character)
    assert math.isclose(m.fps, 30.0, rel_tol=1e-3)
    head_top = pos[:, m.skeleton.joint_index("neck_end"), 1]
    feet = [m.skeleton.joint_index(n) for n in ("left_ankle_end", "right_ankle_end",
                                                 "left_ankle", "right_ankle")]
    low = pos[:, feet, 1].min(axis=1)
    assert abs(float(np.median(low))) < 0.1  # metres, Y up
    assert 1.4 < float(np.median(head_top - low)) < 1.8


def test_all_clips_parse_and_match(mocap, character):
    clips = _clips(mocap)
    assert len(clips) == 14  # README: 14 clips
    for clip in clips:
        _check_clip(clip, character)


# ------------------------------------------- synthetic files (no data needed)
def _joint(i, name, kind, parent, attach, lims=()):
    j = {"ID": i, "Name": name, "Type": kind, "Parent": parent,
         "AttachX": attach[0], "AttachY": attach[1], "AttachZ": attach[2],
         "AttachThetaX": 0.0, "AttachThetaY": 0.0, "AttachThetaZ": 0.0}
    for k, (lo, hi) in enumerate(lims):
        j[f"LimLow{k}"], j[f"LimHigh{k}"] = lo, hi
    return j


TINY = {
    "Skeleton": {"Joints": [
        _joint(0, "root", "none", -1, (0.0, 0.0, 0.0), [(1.0, 0.0)] * 3),
        _joint(1, "chest", "spherical", 0, (0.0, 0.3, 0.0), [(-1.0, 1.0)] * 3),
        _joint(2, "hip", "spherical", 0, (0.0, 0.0, 0.1), [(-1.0, 1.0), (1.0, 0.0), (-2, 2)]),
        _joint(3, "knee", "revolute", 2, (0.05, -0.4, 0.0), [(-3.0, 0.0)]),
        _joint(4, "ankle", "spherical", 3, (0.0, -0.4, 0.02)),
        _joint(5, "wrist", "fixed", 1, (0.2, 0.1, 0.0)),
    ]},
    "BodyDefs": [
        {"Name": "ankle", "Shape": "box", "AttachX": 0.05, "AttachY": -0.02, "AttachZ": 0.0,
         "Param0": 0.2, "Param1": 0.05, "Param2": 0.1},
        {"Name": "chest", "Shape": "sphere", "AttachX": 0.0, "AttachY": 0.1, "AttachZ": 0.0,
         "Param0": 0.2, "Param1": 0.2, "Param2": 0.2},
    ],
}
WIDTH = 1 + 7 + 4 + 4 + 1 + 4


@pytest.fixture
def tiny_char(tmp_path) -> Path:
    return _write(tmp_path, "tiny_character.json", TINY)


def _random_frames(T: int, dt: float = 1 / 60, seed: int = 0) -> list[list[float]]:
    rng = np.random.default_rng(seed)
    out = []
    for t in range(T):
        q = rng.normal(size=(4, 4)) * rng.uniform(0.5, 2.0)  # not unit: the reader normalises
        q[0] = [0.0, 0.0, 1.0, 0.0] if t == 0 else q[0]  # root rotated by π
        out.append([dt if t < T - 1 else 0.0, *rng.normal(size=3), *q[0], *q[1], *q[2],
                    rng.uniform(-3, 0), *q[3]])
    return out


def test_synthetic_fk_and_skeleton(tiny_char, tmp_path):
    frames = _random_frames(40)
    clip = _write(tmp_path, "random.txt", {"Loop": "none", "Frames": frames})
    m = read_deepmimic(clip, tiny_char)
    sk = m.skeleton
    assert m.name == "random" and len(m) == 40 and math.isclose(m.fps, 60.0)
    # end sites only for leaves with DoFs (the ankle), not for chest (it has a child) nor for
    # the fixed wrist (itself an end site)
    assert sk.joint_names == ("root", "chest", "hip", "knee", "ankle", "wrist", "ankle_end")
    assert sk.is_end_site[5] and sk.is_end_site[6]
    assert sk.pose_dim == 6 + 3 + 3 + 1 + 3
    hip = [d for d in sk.dofs if d.joint == 2]
    assert [(d.lower, d.upper) for d in hip] == [(-1.0, 1.0), (-math.inf, math.inf), (-2, 2)]
    ankle = [d for d in sk.dofs if d.joint == 4]
    assert all(d.lower == -math.inf and d.upper == math.inf for d in ankle)
    np.testing.assert_allclose(sk.rest_positions[sk.joint_index("ankle_end")]
                               - sk.rest_positions[4], [0.15, -0.02, 0.0], atol=1e-12)
    p_ref, A_ref = _reference_fk(np.asarray(frames), tiny_char)
    chain = KinematicChain(sk).to(torch.float64)
    pos = chain.joint_positions(m.poses).numpy()
    np.testing.assert_allclose(pos[:, :6], p_ref, rtol=0, atol=1e-9)
    rot = chain.bone_rotations(m.poses).numpy()
    joints = list(sk.bone_joints)
    np.testing.assert_allclose(rot, A_ref[:, joints], rtol=0, atol=1e-9)


def _raises(clip, character, match, line=None, culprit=None):
    with pytest.raises(FormatError, match=match) as e:
        read_deepmimic(clip, character)
    culprit = clip if culprit is None else culprit
    assert e.value.path == Path(culprit)
    assert str(culprit) in str(e.value)
    assert e.value.line == line
    return e.value


def _write(tmp_path, name, data) -> Path:
    f = tmp_path / name
    f.write_text(data if isinstance(data, str) else json.dumps(data, indent=1))
    return f


def test_malformed_clips(tiny_char, tmp_path):
    good = {"Loop": "wrap", "Frames": _random_frames(10)}

    def frames_with(i, k, v):
        d = json.loads(json.dumps(good))
        d["Frames"][i][k] = v
        return d

    short = json.loads(json.dumps(good))
    short["Frames"][3] = short["Frames"][3][:-1]
    zero_q = json.loads(json.dumps(good))
    zero_q["Frames"][5][12:16] = [0.0] * 4
    cases = [
        ("empty.txt", "", "empty"),
        ("blank.txt", "  \n\n", "empty"),
        ("nokey.txt", {"Loop": "wrap"}, "missing key 'Frames'"),
        ("noframes.txt", {"Frames": []}, "non-empty"),
        ("notlist.txt", {"Frames": {"0": [1]}}, "non-empty list"),
        ("short.txt", short, f"frame 3: expected a list of {WIDTH} numbers, got {WIDTH - 1}"),
        ("scalar.txt", {"Frames": [1.0] * 3}, "frame 0: expected a list"),
        ("string.txt", frames_with(2, 10, "0.5"), "frame 2: '0.5' is not a finite number"),
        ("null.txt", frames_with(2, 10, None), "frame 2: None is not a finite number"),
        ("bool.txt", frames_with(2, 10, True), "frame 2: True is not a finite number"),
        ("nan.txt", frames_with(2, 10, float("nan")), "frame 2: nan is not a finite number"),
        ("zero_dt.txt", frames_with(4, 0, 0.0), "frame 4: duration must be positive"),
        ("neg_dt.txt", frames_with(1, 0, -0.03), "frame 1: duration must be positive"),
        ("neg_last.txt", frames_with(-1, 0, -0.03), "frame 9: duration must be positive"),
        ("zero_quat.txt", zero_q, "frame 5: zero quaternion"),
        ("list.txt", [1, 2], "missing key 'Frames'"),
    ]
    for name, data, match in cases:
        _raises(_write(tmp_path, name, data), tiny_char, match)
    # truncated JSON: the line of the parse error is reported
    text = json.dumps(good, indent=1)
    cut = text[: len(text) // 2]
    _raises(_write(tmp_path, "truncated.txt", cut), tiny_char, "invalid JSON",
            line=cut.count("\n") + 1)
    bad = tmp_path / "binary.txt"
    bad.write_bytes(b"\xff\xfe\x00\x81" * 50)
    _raises(bad, tiny_char, "UTF-8")


def test_single_frame_clip(tiny_char, tmp_path):
    frame = _random_frames(2, dt=0.04)[0]
    m = read_deepmimic(_write(tmp_path, "one.txt", {"Frames": [frame]}), tiny_char)
    assert len(m) == 1 and math.isclose(m.fps, 25.0)
    zero = _write(tmp_path, "zero.txt", {"Frames": [[0.0] + frame[1:]]})
    _raises(zero, tiny_char, "frame 0: duration must be positive")


def test_uneven_durations_use_the_mean(tiny_char, tmp_path):
    frames = _random_frames(5, dt=0.02)
    frames[2][0] = 0.04
    m = read_deepmimic(_write(tmp_path, "uneven.txt", {"Frames": frames}), tiny_char)
    assert math.isclose(m.fps, 1.0 / np.mean([0.02, 0.02, 0.04, 0.02]))


def test_malformed_character(tiny_char, tmp_path):
    clip = _write(tmp_path, "ok.txt", {"Frames": _random_frames(4)})

    def with_joint(j, key, value):
        d = json.loads(json.dumps(TINY))
        if value is None:
            del d["Skeleton"]["Joints"][j][key]
        else:
            d["Skeleton"]["Joints"][j][key] = value
        return d

    bodies = json.loads(json.dumps(TINY))
    bodies["BodyDefs"][0]["AttachX"] = "far"
    cases = [
        ("noskel.json", {"BodyDefs": []}, "missing 'Skeleton'"),
        ("nojoints.json", {"Skeleton": {"Joints": []}}, "non-empty list"),
        ("skellist.json", {"Skeleton": [1]}, "missing 'Skeleton'"),
        ("type.json", with_joint(3, "Type", "prismatic"), "unsupported joint Type 'prismatic'"),
        ("notype.json", with_joint(3, "Type", None), "unsupported joint Type None"),
        ("root.json", with_joint(0, "Parent", 0), "joint 0 must be the root"),
        ("none.json", with_joint(2, "Type", "none"), "only the root"),
        ("attach.json", with_joint(4, "AttachY", None), "missing key 'AttachY'"),
        ("attachstr.json", with_joint(4, "AttachY", "x"), "AttachY must be a finite number"),
        ("lim.json", with_joint(2, "LimLow0", [0]), "LimLow0 must be a finite number"),
        ("parent.json", with_joint(2, "Parent", 4), "parent 4"),
        ("parentstr.json", with_joint(2, "Parent", "0"), "'Parent'"),
        ("id.json", with_joint(2, "ID", 7), "ID 7"),
        ("theta.json", with_joint(2, "AttachThetaX", 0.3), "AttachThetaX"),
        ("name.json", with_joint(2, "Name", None), "'Name'"),
        ("dupname.json", with_joint(2, "Name", "chest"), "unique"),
        ("body.json", bodies, "AttachX must be a finite number"),
        ("empty.json", "", "empty"),
    ]
    for name, data, match in cases:
        bad = _write(tmp_path, name, data)
        _raises(clip, bad, match, culprit=bad)
    text = json.dumps(TINY, indent=1)
    bad = _write(tmp_path, "bad.json", text[:300])
    with pytest.raises(FormatError, match="invalid JSON") as e:
        read_deepmimic(clip, bad)
    assert e.value.path == bad and 1 <= e.value.line <= text[:300].count("\n") + 1
    # one fewer spherical joint: the clip's frames no longer fit the skeleton
    fewer = _write(tmp_path, "fixed.json", with_joint(4, "Type", "fixed"))
    _raises(clip, fewer, f"expected a list of {WIDTH - 4} numbers, got {WIDTH}")
