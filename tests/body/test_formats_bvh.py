"""BVH reader/writer: real CMU files against an independent numpy/scipy BVH forward kinematics and
the reference joint positions of the data set, round trips, and malformed files."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from posenet_hybrid.body.formats import CMU_SCALE
from posenet_hybrid.body.formats.bvh import read_bvh, write_bvh
from posenet_hybrid.body.kinematics import KinematicChain
from posenet_hybrid.body.motion import Motion
from posenet_hybrid.body.presets import thesis31
from posenet_hybrid.body.skeleton import Dof, Skeleton
from posenet_hybrid.errors import FormatError


# ---------------------------------------------------------------- independent reference
def ref_parse(text: str):
    """Minimal BVH parser for the tests: joints (name, parent, offset, channels) and frames."""
    toks = text.split()
    i, joints, stack = 0, [], []
    while toks[i] != "MOTION":
        t = toks[i]
        if t in ("ROOT", "JOINT"):
            joints.append([toks[i + 1], stack[-1] if stack else -1, None, []])
            i += 2
        elif t == "End":
            joints.append([joints[stack[-1]][0] + "_end", stack[-1], None, []])
            i += 2
        elif t == "{":
            stack.append(len(joints) - 1)
            i += 1
        elif t == "}":
            stack.pop()
            i += 1
        elif t == "OFFSET":
            joints[-1][2] = np.array([float(v) for v in toks[i + 1:i + 4]])
            i += 4
        elif t == "CHANNELS":
            n = int(toks[i + 1])
            joints[-1][3] = toks[i + 2:i + 2 + n]
            i += 2 + n
        else:
            i += 1
    n_frames = int(toks[i + 2])
    dt = float(toks[i + 5])
    data = np.array(toks[i + 6:], dtype=float).reshape(n_frames, -1)
    return joints, data, dt


def ref_fk(joints, data) -> np.ndarray:
    """``(T, J, 3)`` world joint positions: G_j = G_parent · T(offset) · Π_channels (in order)."""
    T = data.shape[0]
    G = []
    col = 0
    for name, parent, off, chans in joints:
        L = np.tile(np.eye(4), (T, 1, 1))
        L[:, :3, 3] = off
        for c in chans:
            v = data[:, col]
            col += 1
            M = np.tile(np.eye(4), (T, 1, 1))
            if c.endswith("position"):
                M[:, "XYZ".index(c[0]), 3] = v
            else:
                rot = Rotation.from_euler(c[0].lower(), v[:, None], degrees=True)
                M[:, :3, :3] = rot.as_matrix()
            L = L @ M
        G.append(L if parent < 0 else G[parent] @ L)
        del name
    return np.stack([g[:, :3, 3] for g in G], axis=1)


def fk(motion: Motion) -> np.ndarray:
    chain = KinematicChain(motion.skeleton, dtype=torch.float64)
    return chain.joint_positions(motion.poses.to(torch.float64)).numpy()


def header_frames(path: Path) -> int:
    m = re.search(r"Frames:\s*(\d+)", path.read_text())
    return int(m.group(1))


def assert_constant_bones(motion: Motion, P: np.ndarray, atol: float) -> None:
    par = np.array([max(p, 0) for p in motion.skeleton.parents])
    lengths = np.linalg.norm(P - P[:, par], axis=-1)  # (T, J)
    rest = motion.skeleton.bone_lengths().numpy()
    np.testing.assert_allclose(lengths, np.broadcast_to(rest, lengths.shape), atol=atol)


# ---------------------------------------------------------------- real files
FAST_FILES = ["s131/131_01.bvh", "walk/02_01.bvh"]


@pytest.mark.parametrize("rel", FAST_FILES)
def test_real_file_matches_independent_fk(mocap, rel):
    path = mocap / "cmu_bvh" / rel
    m = read_bvh(path)
    joints, data, dt = ref_parse(path.read_text())
    assert len(m) == header_frames(path) == data.shape[0]
    assert m.skeleton.joint_names == tuple(j[0] for j in joints)
    assert m.skeleton.parents == tuple(j[1] for j in joints)
    assert m.fps == pytest.approx(1.0 / dt)
    assert m.name == path.stem
    assert m.skeleton.n_dofs == sum(len(j[3]) for j in joints[1:])
    assert "LeftHip_Zrotation" in m.skeleton.dof_names
    P = fk(m)
    np.testing.assert_allclose(P, ref_fk(joints, data), atol=1e-5, rtol=0)
    assert_constant_bones(m, P, atol=1e-9)


def test_reference_joint_positions(mocap):
    ref = json.loads((mocap / "reference_joint_positions.json").read_text())["bvh"]
    m = read_bvh(mocap / ref["file"])
    P = fk(m)
    assert ref["frames"]
    for frame, joints in ref["frames"].items():
        assert set(joints) == set(m.skeleton.joint_names)
        for name, pos in joints.items():
            np.testing.assert_allclose(P[int(frame), m.skeleton.joint_index(name)], pos,
                                       atol=1e-5, rtol=0, err_msg=f"{name} frame {frame}")


def test_scale_gives_metres(mocap):
    path = mocap / "cmu_bvh" / FAST_FILES[1]
    a, b = read_bvh(path), read_bvh(path, scale=CMU_SCALE)
    np.testing.assert_allclose(b.skeleton.rest_positions, a.skeleton.rest_positions * CMU_SCALE)
    np.testing.assert_allclose(fk(b), fk(a) * CMU_SCALE, atol=1e-9)
    height = fk(b)[0, :, 1].max() - fk(b)[0, :, 1].min()
    assert 1.3 < height < 2.1  # a person, in metres


@pytest.mark.slow
def test_all_real_files(mocap):
    files = sorted((mocap / "cmu_bvh").rglob("*.bvh"))
    assert len(files) > 20
    for path in files:
        m = read_bvh(path)
        assert len(m) == header_frames(path), path
        P = fk(m)
        assert np.isfinite(P).all()
        assert_constant_bones(m, P, atol=1e-8)
        joints, data, _ = ref_parse(path.read_text())
        idx = np.linspace(0, len(m) - 1, 7).astype(int)
        np.testing.assert_allclose(P[idx], ref_fk(joints, data[idx]), atol=1e-5, rtol=0)


# ---------------------------------------------------------------- synthetic: any channel order
def _synthetic_bvh(gen: np.random.Generator, n_frames: int = 9) -> str:
    orders = ["".join(p) for p in (("Z", "Y", "X"), ("X", "Z", "Y"), ("Y", "X", "Z"),
                                   ("X", "Y", "Z"), ("Z", "X", "Y"), ("Y", "Z", "X"))]
    rot = [f"{a}rotation" for a in gen.choice(orders)]
    root = ["Zrotation", "Xposition", "Yrotation", "Yposition", "Zposition", "Xrotation"]
    lines = ["HIERARCHY", "ROOT pelvis", "{", "OFFSET 0.5 1.0 -0.25",
             "CHANNELS 6 " + " ".join(root)]
    n_ch = 6
    depth = 0
    for k in range(4):
        o = gen.choice(orders)
        chans = [f"{a}rotation" for a in o][: 3 - (k % 2)]  # 3 or 2 channels
        off = " ".join(f"{v:.4f}" for v in gen.normal(size=3))
        lines += [f"JOINT j{k}", "{", f"OFFSET {off}",
                  f"CHANNELS {len(chans)} " + " ".join(chans)]
        n_ch += len(chans)
        depth += 1
    lines += ["End Site", "{", "OFFSET 0 -1 0.5", "}"] + ["}"] * depth
    lines += ["JOINT side {", "OFFSET 1 0 0", "CHANNELS 3 " + " ".join(rot),
              "End Site", "{", "OFFSET 0.3 0 0", "}", "}", "}"]
    n_ch += 3
    lines += ["MOTION", f"Frames: {n_frames}", "Frame Time: 0.04"]
    vals = gen.uniform(-180, 180, size=(n_frames, n_ch))
    lines += [" ".join(f"{v:.6f}" for v in row) for row in vals]
    return "\n".join(lines) + "\n"


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_any_channel_order_matches_independent_fk(tmp_path, seed):
    text = _synthetic_bvh(np.random.default_rng(seed))
    path = tmp_path / "synthetic.bvh"
    path.write_text(text)
    m = read_bvh(path)
    joints, data, dt = ref_parse(text)
    assert m.fps == pytest.approx(25.0)
    assert m.skeleton.joint_names[-1] == "side_end"
    np.testing.assert_allclose(fk(m), ref_fk(joints, data), atol=1e-9, rtol=0)
    # and it survives a round trip
    write_bvh(m, tmp_path / "again.bvh")
    np.testing.assert_allclose(fk(read_bvh(tmp_path / "again.bvh")), fk(m), atol=1e-6, rtol=0)


def test_translation_channel_on_joint_is_unsupported(tmp_path):
    text = "\n".join([
        "HIERARCHY", "ROOT hips", "{", "OFFSET 0 0 0",
        "CHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation",
        "JOINT knee", "{", "OFFSET 0 -1 0", "CHANNELS 3 Xposition Zrotation Yrotation",
        "End Site", "{", "OFFSET 0 -1 0", "}", "}", "}",
        "MOTION", "Frames: 1", "Frame Time: 0.01", " ".join(["0"] * 9),
    ])
    path = tmp_path / "trans.bvh"
    path.write_text(text)
    with pytest.raises(FormatError, match="unsupported") as e:
        read_bvh(path)
    assert "trans.bvh" in str(e.value) and e.value.line == 6


# ---------------------------------------------------------------- round trips
def test_round_trip_real_file(mocap, tmp_path):
    src = mocap / "cmu_bvh" / FAST_FILES[0]
    a = read_bvh(src, scale=CMU_SCALE)
    out = tmp_path / "copy.bvh"
    write_bvh(a, out, scale=CMU_SCALE)
    b = read_bvh(out)  # file units again
    orig = read_bvh(src)
    assert b.skeleton.joint_names == orig.skeleton.joint_names
    assert b.skeleton.dof_names == orig.skeleton.dof_names
    np.testing.assert_allclose(b.skeleton.rest_positions, orig.skeleton.rest_positions, atol=1e-7)
    np.testing.assert_allclose(fk(b), fk(orig), atol=1e-6, rtol=0)
    assert b.fps == pytest.approx(orig.fps, rel=1e-9)


def test_round_trip_thesis31_random_angles(tmp_path):
    sk = thesis31()
    g = torch.Generator().manual_seed(7)
    T = 40
    x = torch.empty(T, sk.pose_dim, dtype=torch.float64)
    x[:, :6] = torch.randn(T, 6, generator=g, dtype=torch.float64) * 1.5
    x[:, 6:] = (torch.rand(T, sk.n_dofs, generator=g, dtype=torch.float64) * 2 - 1) * math.pi
    m = Motion(sk, x, 60.0, "random")
    path = tmp_path / "thesis31.bvh"
    write_bvh(m, path)
    r = read_bvh(path)
    # end site names are not stored in BVH: they come back as <parent>_end
    names = [sk.joint_names[sk.parents[j]] + "_end" if sk.is_end_site[j] else n
             for j, n in enumerate(sk.joint_names)]
    idx = [r.skeleton.joint_index(n) for n in names]
    Pa, Pb = fk(m), fk(r)[:, idx]
    np.testing.assert_allclose(Pb, Pa, atol=1e-6, rtol=0)
    assert r.fps == pytest.approx(60.0)
    assert r.skeleton.n_dofs == sk.n_dofs


def test_write_rejects_non_axis_dof(tmp_path):
    sk = Skeleton(["a", "b", "c"], [-1, 0, 1], [[0, 0, 0], [0, 0, 1], [0, 0, 2]],
                  [Dof("b_tilt", 1, (0.6, 0.8, 0.0))])
    with pytest.raises(FormatError, match="coordinate axis"):
        write_bvh(Motion(sk, torch.zeros(2, 7), 30.0), tmp_path / "x.bvh")


# ---------------------------------------------------------------- malformed inputs
def _lines(mocap) -> list[str]:
    return (mocap / "cmu_bvh" / FAST_FILES[0]).read_text().splitlines()


def _expect_error(tmp_path, text: str, name: str = "bad.bvh", line: int | None = None):
    path = tmp_path / name
    path.write_text(text)
    with pytest.raises(FormatError) as e:
        read_bvh(path)
    assert name in str(e.value)
    if line is not None:
        assert e.value.line == line, str(e.value)
    return e.value


def test_truncated_files(mocap, tmp_path):
    lines = _lines(mocap)
    motion = lines.index("MOTION")
    for cut in [1, 5, 60, motion - 3, motion, motion + 1, motion + 2, motion + 40]:
        _expect_error(tmp_path, "\n".join(lines[:cut]) + "\n", f"cut{cut}.bvh")
    # cut in the middle of the last frame line: wrong number of values on that line
    text = "\n".join(lines)
    e = _expect_error(tmp_path, text[: len(text) - 200], "midline.bvh", line=len(lines))
    assert "values" in str(e)


def test_mutated_files(mocap, tmp_path):
    lines = _lines(mocap)
    motion = lines.index("MOTION")
    off = next(k for k, ln in enumerate(lines) if "OFFSET" in ln and k > 10)
    # a token replaced by 'abc' in an OFFSET and in a frame line
    bad = list(lines)
    bad[off] = bad[off].replace("OFFSET", "OFFSET abc", 1).rsplit(" ", 1)[0]
    _expect_error(tmp_path, "\n".join(bad), "abc_offset.bvh", line=off + 1)
    bad = list(lines)
    toks = bad[motion + 10].split()
    toks[7] = "abc"
    bad[motion + 10] = " ".join(toks)
    e = _expect_error(tmp_path, "\n".join(bad), "abc_frame.bvh", line=motion + 11)
    assert "abc" in str(e)
    # a frame line with too few values
    bad = list(lines)
    bad[motion + 20] = " ".join(bad[motion + 20].split()[:-1])
    _expect_error(tmp_path, "\n".join(bad), "short.bvh", line=motion + 21)
    # a missing closing brace / opening brace
    for which, name in (("}", "no_close.bvh"), ("{", "no_open.bvh")):
        k = max(i for i, ln in enumerate(lines[:motion]) if ln.strip() == which and i < motion - 5)
        _expect_error(tmp_path, "\n".join(lines[:k] + lines[k + 1:]), name)
    # unknown channel, missing HIERARCHY, frame count mismatch, empty file
    k = next(i for i, ln in enumerate(lines) if "CHANNELS 3" in ln)
    bad = list(lines)
    bad[k] = bad[k].replace("Yrotation", "Wrotation")
    _expect_error(tmp_path, "\n".join(bad), "chan.bvh", line=k + 1)
    _expect_error(tmp_path, "\n".join(lines[1:]), "nohier.bvh")
    _expect_error(tmp_path, "\n".join(lines + [lines[-1]]), "extra.bvh", line=motion + 2)
    _expect_error(tmp_path, "", "empty.bvh")
    _expect_error(tmp_path, "\n".join(lines[:motion]), "nomotion.bvh")


def test_random_mutations_raise_only_format_error(mocap, tmp_path):
    """Seeded fuzzing: any mutation either parses or raises FormatError (never another error)."""
    lines = _lines(mocap)
    motion = lines.index("MOTION")
    lines = lines[: motion + 1] + ["Frames: 6", lines[motion + 2]] + lines[motion + 3: motion + 9]
    toks = "\n".join(lines).split(" ")
    rng = np.random.default_rng(3)
    junk = ["abc", "{", "}", "nan", "-", "1e999", "", "End", "JOINT", "CHANNELS", "7", "MOTION"]
    path = tmp_path / "fuzz.bvh"
    n_error = 0
    for _ in range(150):
        t = list(toks)
        for _ in range(int(rng.integers(1, 3))):
            k = int(rng.integers(len(t)))
            op = rng.integers(3)
            if op == 0:
                t[k] = str(rng.choice(junk))
            elif op == 1:
                del t[k]
            else:
                t.insert(k, str(rng.choice(junk)))
        path.write_text(" ".join(t))
        try:
            m = read_bvh(path)
            assert torch.isfinite(m.poses).all()
        except FormatError as e:
            assert "fuzz.bvh" in str(e)
            n_error += 1
    assert n_error > 50


def test_large_file_parses(tmp_path, mocap):
    """A 5,000-frame file (real frames repeated) parses with the right shape."""
    lines = _lines(mocap)
    motion = lines.index("MOTION")
    frames = lines[motion + 3:]
    reps = -(-5000 // len(frames))
    body = (frames * reps)[:5000]
    text = "\n".join(lines[: motion + 1] + ["Frames: 5000", lines[motion + 2]] + body) + "\n"
    path = tmp_path / "big.bvh"
    path.write_text(text)
    m = read_bvh(path)
    assert m.poses.shape == (5000, 96)
    np.testing.assert_allclose(m.poses[len(frames)], m.poses[0])
