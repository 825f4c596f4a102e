"""Tests of posenet_hybrid.body.formats.cmu_expmap against the real CMU expmap files.

The reference forward kinematics below is written independently with numpy and
scipy from the README's row-vector convention of the format.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from posenet_hybrid.body.formats.cmu_expmap import read_cmu_expmap
from posenet_hybrid.body.kinematics import KinematicChain
from posenet_hybrid.errors import ConfigError, FormatError

CMU_UNIT_M = 0.056444  # metres per CMU length unit (README)




@pytest.fixture(scope="module")
def skel_json(mocap) -> Path:
    return mocap / "cmu38_expmap" / "cmu38_skeleton.json"


def _files(mocap: Path) -> list[Path]:
    return sorted((mocap / "cmu38_expmap" / "train").glob("*/*.txt"))


def _reference_fk(values: np.ndarray, skel_json: Path) -> tuple[np.ndarray, np.ndarray]:
    """Joint positions ``(T, J, 3)`` and row-vector orientations ``G (T, J, 3, 3)`` (README)."""
    sk = json.loads(skel_json.read_text())
    parents, off = sk["parent"], np.asarray(sk["offsets"], dtype=np.float64)
    T, J = values.shape[0], len(parents)
    R = Rotation.from_rotvec(values[:, 3:].reshape(-1, 3)).as_matrix().reshape(T, J, 3, 3)
    G = np.zeros((T, J, 3, 3))
    p = np.zeros((T, J, 3))
    for j, k in enumerate(parents):
        if k == -1:
            G[:, j] = R[:, j]
            p[:, j] = off[j] + values[:, :3]
        else:
            p[:, j] = np.einsum("i,tik->tk", off[j], G[:, k]) + p[:, k]  # o_j · G_k
            G[:, j] = R[:, j] @ G[:, k]
    return p, G


def _fk(motion, rotations: bool = True):
    """Joint positions ``(T, J, 3)`` (and bone rotations) of a motion by KinematicChain, float64."""
    chain = KinematicChain(motion.skeleton).to(torch.float64)
    x = motion.poses.to(torch.float64)
    return chain.joint_positions(x), (chain.bone_rotations(x) if rotations else None)


def _check_against_reference(path: Path, skel_json: Path) -> None:
    m = read_cmu_expmap(path, skel_json)
    values = np.loadtxt(path, delimiter=",", ndmin=2)
    assert len(m) == values.shape[0]
    p_ref, G_ref = _reference_fk(values, skel_json)
    pos, rot = _fk(m)
    np.testing.assert_allclose(pos.numpy(), p_ref, rtol=0, atol=1e-5)
    # bone orientations: column-vector A_j = G_jᵀ
    bj = list(m.skeleton.bone_joints)
    np.testing.assert_allclose(rot.numpy(), np.swapaxes(G_ref[:, bj], -1, -2), rtol=0, atol=1e-9)


def test_skeleton_structure(skel_json):
    m = read_cmu_expmap(skel_json.parent / "train" / "walking" / "walking_1.txt", skel_json)
    sk = m.skeleton
    ref = json.loads(skel_json.read_text())
    assert list(sk.joint_names) == ref["names"]
    assert list(sk.parents) == ref["parent"]
    assert m.name == "walking_1" and m.fps == 120.0
    assert m.poses.dtype == torch.float64
    ends = [n for n in ref["names"] if n.endswith("_end")]
    assert len(ends) == 7 and all(sk.is_end_site[sk.joint_index(n)] for n in ends)
    # a ball joint (x, y, z axes) at every joint but the root and the end sites
    expected = [j for j, n in enumerate(ref["names"]) if j > 0 and not n.endswith("_end")]
    assert list(sk.dof_joints) == [j for j in expected for _ in range(3)]
    assert np.array_equal(sk.axes().numpy(), np.tile(np.eye(3), (len(expected), 1)))
    assert sk.pose_dim == m.poses.shape[1] == 6 + 3 * 30
    # rest positions: accumulated offsets
    off = np.asarray(ref["offsets"])
    for j, k in enumerate(ref["parent"]):
        acc = off[j] + (sk.rest_positions[k].numpy() if k >= 0 else 0)
        np.testing.assert_allclose(sk.rest_positions[j].numpy(), acc, atol=1e-12)


@pytest.mark.parametrize("rel", ["walking/walking_1.txt", "jumping/jumping_1.txt",
                                 "basketball/basketball_1.txt", "soccer/soccer_1.txt"])
def test_fk_matches_file_convention(mocap, skel_json, rel):
    path = mocap / "cmu38_expmap" / "train" / rel
    if not path.is_file():
        pytest.skip(f"{rel} not in the data folder")
    _check_against_reference(path, skel_json)


def test_reference_joint_positions(mocap, skel_json):
    ref = json.loads((mocap / "reference_joint_positions.json").read_text())["cmu38_expmap"]
    m = read_cmu_expmap(mocap / ref["file"], skel_json)
    pos, _ = _fk(m)
    assert ref["frames"]
    for frame, joints in ref["frames"].items():
        assert set(joints) == set(m.skeleton.joint_names)
        expected = np.array([joints[n] for n in m.skeleton.joint_names])
        np.testing.assert_allclose(pos[int(frame)].numpy(), expected, rtol=0, atol=1e-5)


def test_scale_to_metres(mocap, skel_json):
    path = mocap / "cmu38_expmap" / "train" / "walking" / "walking_1.txt"
    m1 = read_cmu_expmap(path, skel_json)
    mm = read_cmu_expmap(path, skel_json, scale=CMU_UNIT_M, fps=60.0)
    assert mm.fps == 60.0
    np.testing.assert_allclose(_fk(mm, False)[0].numpy(), CMU_UNIT_M * _fk(m1, False)[0].numpy(),
                               atol=1e-9)


def test_bad_scale_or_fps(tiny_json, tmp_path):
    path = _write_csv(tmp_path / "ok.txt", _random_values(3))
    for kwargs in ({"scale": 0.0}, {"scale": -1.0}, {"scale": float("nan")}, {"fps": 0.0},
                   {"fps": "120"}):
        with pytest.raises(ConfigError):
            read_cmu_expmap(path, skel_json, **kwargs)


def test_bone_lengths_constant_and_readme_facts(mocap, skel_json):
    sk_bones = None
    for path in sorted((mocap / "cmu38_expmap" / "train" / "walking").glob("*.txt")):
        m = read_cmu_expmap(path, skel_json)
        pos, _ = _fk(m, rotations=False)
        par = torch.tensor([max(k, 0) for k in m.skeleton.parents])
        lengths = (pos - pos[:, par]).norm(dim=-1)  # (T, J)
        sk_bones = m.skeleton.bone_lengths()
        np.testing.assert_allclose(lengths.numpy(), sk_bones.expand_as(lengths).numpy(),
                                   atol=1e-9)
        # feet touch the ground y = 0 (README): lowest foot point per frame
        feet = [m.skeleton.joint_index(n) for n in
                ("lfoot", "ltoes", "ltoes_end", "rfoot", "rtoes", "rtoes_end")]
        low = pos[:, feet, 1].min(dim=1).values
        assert abs(float(low.median())) < 1.5, path.name  # 1.5 units = 8.5 cm
        assert float(low.abs().max()) < 2.5, path.name
        # standing height about 25 units to the head end site
        height = pos[:, m.skeleton.joint_index("head_end"), 1] - low
        assert 24.0 < float(height.median()) < 27.0, path.name
    assert sk_bones is not None, "no walking files found"


def _parse_files(files, skel_json) -> int:
    assert len(files) > 0
    total = 0
    for path in files:
        m = read_cmu_expmap(path, skel_json)
        n_lines = sum(1 for line in path.read_text().splitlines() if line.strip())
        assert len(m) == n_lines, path.name
        assert torch.isfinite(m.poses).all(), path.name
        total += len(m)
    return total


def test_one_file_per_action_parses(mocap, skel_json):
    actions = sorted((mocap / "cmu38_expmap" / "train").iterdir())
    files = [min(a.glob("*.txt"), key=lambda f: f.stat().st_size) for a in actions if a.is_dir()]
    assert len(files) == 8  # README: 8 actions
    _parse_files(files, skel_json)


@pytest.mark.slow
def test_all_files_parse(mocap, skel_json):
    assert _parse_files(_files(mocap), skel_json) == 53_775  # README: 53,775 frames


@pytest.mark.slow
def test_all_files_fk_matches_file_convention(mocap, skel_json):
    for path in _files(mocap):
        _check_against_reference(path, skel_json)


# ------------------------------------------- synthetic files (no data needed)
TINY = {
    "names": ["root", "lhip", "lknee", "lfoot_end", "spine", "neck", "head_end"],
    "parent": [-1, 0, 1, 2, 0, 4, 5],
    "offsets": [[0.1, 0.2, -0.3], [1.0, -0.5, 0.2], [0.3, -4.0, 0.1], [0.0, -3.5, 0.8],
                [0.0, 2.0, -0.1], [0.2, 3.0, 0.0], [0.0, 1.0, 0.3]],
}
N_COLS = 3 + 3 * len(TINY["names"])


@pytest.fixture
def tiny_json(tmp_path) -> Path:
    f = tmp_path / "tiny_skeleton.json"
    f.write_text(json.dumps(TINY))
    return f


def _random_values(T: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    axis = rng.normal(size=(T, len(TINY["names"]), 3))
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    angle = rng.uniform(0, np.pi, size=(T, len(TINY["names"]), 1))  # up to π
    angle[0] = np.pi - 1e-9  # rotations at π
    angle[1] = 0.0  # and at 0
    trans = rng.normal(scale=10.0, size=(T, 3))
    return np.concatenate([trans, (axis * angle).reshape(T, -1)], axis=1)


def _write_csv(path: Path, values: np.ndarray) -> Path:
    path.write_text("\n".join(",".join(repr(float(v)) for v in row) for row in values) + "\n")
    return path


def test_synthetic_fk_matches_file_convention(tiny_json, tmp_path):
    values = _random_values(64)
    f = _write_csv(tmp_path / "random.txt", values)
    m = read_cmu_expmap(f, tiny_json, fps=30.0)
    assert len(m) == 64 and m.fps == 30.0 and m.name == "random"
    assert m.skeleton.pose_dim == 6 + 3 * 4
    p_ref, G_ref = _reference_fk(values, tiny_json)
    pos, rot = _fk(m)
    np.testing.assert_allclose(pos.numpy(), p_ref, rtol=0, atol=1e-9)
    bj = list(m.skeleton.bone_joints)
    np.testing.assert_allclose(rot.numpy(), np.swapaxes(G_ref[:, bj], -1, -2), rtol=0, atol=1e-9)


def test_synthetic_gimbal_lock(tiny_json, tmp_path):
    """Local rotations R_jᵀ = Rx(a) Ry(±π/2) Rz(b) (middle angle at the lock) still reproduce."""
    rng = np.random.default_rng(1)
    T = 8
    values = _random_values(T, seed=2)
    for t in range(T):
        for j in (1, 2, 4):
            a, b = rng.uniform(-np.pi, np.pi, size=2)
            local = Rotation.from_euler("XYZ", [a, (-1) ** t * np.pi / 2, b])  # intrinsic x-y-z
            values[t, 3 + 3 * j: 6 + 3 * j] = local.inv().as_rotvec()  # file stores R_j = localᵀ
    f = _write_csv(tmp_path / "lock.txt", values)
    m = read_cmu_expmap(f, tiny_json)
    assert torch.isfinite(m.poses).all()
    p_ref, G_ref = _reference_fk(values, tiny_json)
    pos, rot = _fk(m)
    np.testing.assert_allclose(pos.numpy(), p_ref, rtol=0, atol=1e-7)
    bj = list(m.skeleton.bone_joints)
    np.testing.assert_allclose(rot.numpy(), np.swapaxes(G_ref[:, bj], -1, -2), rtol=0, atol=1e-7)


def _lines(n=5) -> list[str]:
    return [",".join(repr(float(v)) for v in row) for row in _random_values(n, seed=3)]


def _raises(path, skel_json, line=None, match=None):
    with pytest.raises(FormatError, match=match) as e:
        read_cmu_expmap(path, skel_json)
    assert e.value.path == Path(path)
    assert str(path) in str(e.value)
    assert e.value.line == line
    return e.value


def test_wrong_column_count(tiny_json, tmp_path):
    lines = _lines()
    lines[2] = lines[2] + ",0.5"
    bad = tmp_path / "extra.txt"
    bad.write_text("\n".join(lines) + "\n")
    _raises(bad, tiny_json, line=3, match=f"expected {N_COLS} .* found {N_COLS + 1}")
    lines = _lines()
    lines[1] = ",".join(lines[1].split(",")[:-2])
    bad.write_text("\n".join(lines) + "\n")
    _raises(bad, tiny_json, line=2, match=f"expected {N_COLS} .* found {N_COLS - 2}")


def test_truncated_file(tiny_json, tmp_path):
    text = "\n".join(_lines())
    bad = tmp_path / "truncated.txt"
    bad.write_text(text[: text.rindex(",") - 1])
    _raises(bad, tiny_json, line=5, match=f"expected {N_COLS}")


def test_non_numeric_value(tiny_json, tmp_path):
    lines = _lines()
    for token in ("abc", "", "1.2.3"):
        cols = lines[1].split(",")
        cols[7] = token
        bad = tmp_path / "text.txt"
        bad.write_text("\n".join([lines[0], ",".join(cols)] + lines[2:]) + "\n")
        _raises(bad, tiny_json, line=2, match=f"column 8: {token!r} is not a number")


def test_non_finite_value(tiny_json, tmp_path):
    lines = _lines()
    for token in ("nan", "inf", "-inf"):
        cols = lines[3].split(",")
        cols[0] = token
        bad = tmp_path / "nan.txt"
        bad.write_text("\n".join(lines[:3] + [",".join(cols)] + lines[4:]) + "\n")
        _raises(bad, tiny_json, line=4, match="column 1: non-finite")


def test_empty_and_blank_files(tiny_json, tmp_path):
    for name, text in (("empty.txt", ""), ("blank.txt", "\n  \n\n")):
        bad = tmp_path / name
        bad.write_text(text)
        _raises(bad, tiny_json, match="empty")


def test_binary_file(tiny_json, tmp_path):
    bad = tmp_path / "binary.txt"
    bad.write_bytes(b"\xff\xfe\x00\x81" * 50)
    _raises(bad, tiny_json, match="UTF-8")


def test_crlf_and_blank_lines_accepted(tiny_json, tmp_path):
    lines = _lines()
    f = tmp_path / "crlf.txt"
    f.write_bytes(("\r\n".join(lines[:2] + ["  "] + lines[2:]) + "\r\n\r\n").encode())
    m = read_cmu_expmap(f, tiny_json)
    assert len(m) == len(lines)
    values = np.array([[float(v) for v in line.split(",")] for line in lines])
    np.testing.assert_allclose(_fk(m)[0].numpy(), _reference_fk(values, tiny_json)[0],
                               atol=1e-9)


def test_malformed_skeleton_json(tiny_json, tmp_path):
    motion = _write_csv(tmp_path / "ok.txt", _random_values(3))
    text = tiny_json.read_text()
    J = len(TINY["names"])
    cases = {
        "bad.json": (text[: len(text) // 2], "invalid JSON"),
        "nokey.json": (json.dumps({k: v for k, v in TINY.items() if k != "offsets"}),
                       "missing key 'offsets'"),
        "short.json": (json.dumps({**TINY, "offsets": TINY["offsets"][:-1]}), "'offsets'"),
        "strs.json": (json.dumps({**TINY, "offsets": [["a", 0, 0]] * J}), "'offsets'"),
        "parent.json": (json.dumps({**TINY, "parent": [-1] + [5] * (J - 1)}), "parent 5"),
        "root.json": (json.dumps({**TINY, "parent": [0] * J}), "root"),
        "dup.json": (json.dumps({**TINY, "names": ["root"] + ["x"] * (J - 1)}), "unique"),
        "list.json": ("[1, 2, 3]", "JSON object"),
    }
    for name, (content, match) in cases.items():
        bad = tmp_path / name
        bad.write_text(content)
        with pytest.raises(FormatError, match=match) as e:
            read_cmu_expmap(motion, bad)
        assert e.value.path == bad
