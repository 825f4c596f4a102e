"""ASF/AMC reader: the real CMU file against an independent implementation of the CMU viewer's
forward kinematics (W_j = W_parent C_parent⁻¹ C_j M_j), synthetic files with other axis and dof
orders, limits, scale, and malformed files."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from posenet_hybrid.body.formats import CMU_SCALE
from posenet_hybrid.body.formats.asf_amc import read_asf_amc
from posenet_hybrid.body.kinematics import KinematicChain
from posenet_hybrid.errors import FormatError


@pytest.fixture(scope="module")
def cmu(mocap):
    d = mocap / "cmu_asfamc"
    return d / "test.asf", d / "test.amc", read_asf_amc(d / "test.asf", d / "test.amc")


# ---------------------------------------------------------------- independent reference
def ref_asf(text: str):
    """Bones {name: dict}, bone order, parent map and root settings of an ASF text."""
    bones, order, parent, root = {}, [], {}, {"order": [], "axis": "XYZ", "orient": [0, 0, 0]}
    section, cur = None, None
    for raw in text.splitlines():
        t = raw.split("#")[0].split()
        if not t:
            continue
        if t[0].startswith(":"):
            section = t[0]
            continue
        if section == ":root":
            if t[0] == "order":
                root["order"] = [x.lower() for x in t[1:]]
            elif t[0] == "axis":
                root["axis"] = t[1]
            elif t[0] == "orientation":
                root["orient"] = [float(v) for v in t[1:4]]
        elif section == ":bonedata":
            if t[0] == "begin":
                cur = {"dof": [], "axis": [0, 0, 0], "order": "XYZ", "limits": []}
            elif t[0] == "end":
                bones[cur["name"]] = cur
                order.append(cur["name"])
            elif t[0] == "name":
                cur["name"] = t[1]
            elif t[0] == "direction":
                cur["dir"] = np.array([float(v) for v in t[1:4]])
            elif t[0] == "length":
                cur["len"] = float(t[1])
            elif t[0] == "axis":
                cur["axis"] = [float(v) for v in t[1:4]]
                cur["order"] = t[4]
            elif t[0] == "dof":
                cur["dof"] = t[1:]
            elif t[0] == "limits" or t[0].startswith("("):
                nums = " ".join(t[1:] if t[0] == "limits" else t)
                nums = nums.replace("(", " ").replace(")", " ")
                cur["limits"].append(tuple(float(v) for v in nums.split()))
        elif section == ":hierarchy" and t[0] not in ("begin", "end"):
            for c in t[1:]:
                parent[c] = t[0]
    return bones, order, parent, root


def ref_amc(text: str) -> list[dict[str, list[float]]]:
    frames = []
    for raw in text.splitlines():
        t = raw.split()
        if not t or t[0].startswith((":", "#")):
            continue
        if len(t) == 1 and t[0].isdigit():
            frames.append({})
        else:
            frames[-1][t[0]] = [float(v) for v in t[1:]]
    return frames


def euler(angles_by_axis, order: str, degrees=True) -> np.ndarray:
    """Rotations applied in ``order`` about fixed axes (scipy extrinsic lower-case sequence)."""
    seq = order.lower()
    vals = np.stack([np.asarray(angles_by_axis)[..., "xyz".index(a)] for a in seq], -1)
    return Rotation.from_euler(seq, vals.reshape(-1, len(seq)), degrees=degrees).as_matrix()


def ref_positions(asf_text: str, amc_text: str) -> dict[str, np.ndarray]:
    """CMU viewer FK: W_root = C_root M_root, W_j = W_p C_p⁻¹ C_j M_j, end = start + W_j C_j⁻¹ d l.

    Returns ``{joint name: (T, 3)}`` with joints at bone starts and ``<bone>_end`` at leaf ends.
    """
    bones, order, parent, root = ref_asf(asf_text)
    frames = ref_amc(amc_text)
    T = len(frames)
    rv = np.array([f["root"] for f in frames])
    tr = np.zeros((T, 3))
    rot = np.zeros((T, 3))
    rseq = ""
    for k, tok in enumerate(root["order"]):
        (tr if tok[0] == "t" else rot)[:, "xyz".index(tok[1])] = rv[:, k]
        rseq += tok[1] if tok[0] == "r" else ""
    C = {"root": euler(root["orient"], root["axis"])[0]}
    W = {"root": C["root"] @ euler(rot, rseq or "xyz")}
    end = {"root": tr}
    out = {"root": tr}
    done = {"root"}
    todo = list(order)
    while todo:  # parents first
        name = next(n for n in todo if parent[n] in done)
        todo.remove(name)
        b = bones[name]
        C[name] = euler(b["axis"], b["order"])[0]
        vals = np.zeros((T, 3))
        for k, d in enumerate(b["dof"]):
            vals[:, "xyz".index(d[1])] = [f[name][k] for f in frames]
        dseq = "".join(d[1] for d in b["dof"]) or "xyz"
        M = euler(vals, dseq)
        p = parent[name]
        W[name] = W[p] @ C[p].T @ C[name] @ M
        out[name] = end[p]
        local = C[name].T @ (b["dir"] * b["len"])
        end[name] = end[p] + W[name] @ local
        if name not in parent.values():
            out[name + "_end"] = end[name]
        done.add(name)
    return out


def fk(motion) -> np.ndarray:
    chain = KinematicChain(motion.skeleton, dtype=torch.float64)
    return chain.joint_positions(motion.poses.to(torch.float64)).numpy()


# ---------------------------------------------------------------- the real CMU file
def test_cmu_file_layout(cmu, mocap):
    asf, amc, m = cmu
    assert len(m) == 2751
    assert m.fps == 120.0
    assert m.name == "test"
    names = json.loads((mocap / "cmu38_expmap" / "cmu38_skeleton.json").read_text())["names"]
    assert list(m.skeleton.joint_names) == names  # the cmu38 joint layout
    bones, order, parent, _ = ref_asf(asf.read_text())
    n_dof = sum(len(bones[b]["dof"]) for b in order)
    assert m.skeleton.n_dofs == n_dof
    assert m.skeleton.pose_dim == 6 + n_dof
    for b in order:
        assert m.skeleton.parents[m.skeleton.joint_index(b)] == m.skeleton.joint_index(parent[b])


def test_cmu_fk_matches_cmu_viewer_convention(cmu):
    asf, amc, m = cmu
    ref = ref_positions(asf.read_text(), amc.read_text())
    P = fk(m)
    assert set(ref) == set(m.skeleton.joint_names)
    for name, pos in ref.items():
        np.testing.assert_allclose(P[:, m.skeleton.joint_index(name)], pos, atol=1e-5, rtol=0,
                                   err_msg=name)


def test_cmu_bone_lengths_constant_and_feet_on_floor(cmu):
    _, _, m = cmu
    P = fk(m)
    par = np.array([max(p, 0) for p in m.skeleton.parents])
    lengths = np.linalg.norm(P - P[:, par], axis=-1)
    np.testing.assert_allclose(lengths, np.broadcast_to(m.skeleton.bone_lengths().numpy(),
                                                        lengths.shape), atol=1e-9)
    y = P[..., 1]  # Y is up
    lowest = np.array(m.skeleton.joint_names)[y.argmin(axis=1)]
    feet = {"lfoot", "ltoes", "ltoes_end", "rfoot", "rtoes", "rtoes_end"}
    assert all(n in feet for n in lowest)
    assert abs(y.min()) < 1.0  # the floor is y = 0 (within 1 unit = 5.6 cm)
    height = y[:, m.skeleton.joint_index("head_end")] - y.min(axis=1)
    assert 20 < np.median(height) < 35  # about 1.4-1.9 m in CMU units


def test_cmu_limits_in_radians(cmu):
    asf, _, m = cmu
    bones, order, _, _ = ref_asf(asf.read_text())
    checked = 0
    for b in order:
        for d, (lo, hi) in zip(bones[b]["dof"], bones[b]["limits"], strict=True):
            dof = m.skeleton.dofs[m.skeleton.dof_index(f"{b}_{d}")]
            assert dof.lower == pytest.approx(math.radians(lo))
            assert dof.upper == pytest.approx(math.radians(hi))
            checked += 1
    assert checked == m.skeleton.n_dofs


def test_cmu_scale(cmu):
    asf, amc, m = cmu
    s = read_asf_amc(asf, amc, scale=CMU_SCALE)
    np.testing.assert_allclose(fk(s), fk(m) * CMU_SCALE, atol=1e-9)
    assert s.poses.shape == m.poses.shape


# ---------------------------------------------------------------- synthetic: other orders
SYN_ASF = """# synthetic
:version 1.10
:name test
:units
  length 1.0
  angle deg
:root
   order RY TX TY TZ RZ RX
   axis ZXY
   position 0 0 0
   orientation 10 -20 30
:bonedata
  begin
     id 1
     name hip
     direction 0.6 -0.8 0
     length 2.0
     axis 15 -40 70 ZYX
    dof rz rx ry
    limits (-30 30)
           (-45.0 90.0) (-10 10)
  end
  begin
     id 2
     name knee
     direction 0 -1 0
     length 3.0
     axis 5 25 -60 YZX
    dof ry rx
    limits (-170 0)
           (-5 5)
  end
  begin
     id 3
     name spine
     direction 0 1 0
     length 1.5
     axis 0 0 0 XYZ
  end
  begin
     id 4
     name head
     direction 0.1 0.9949874 0
     length 1.0
     axis 30 0 -30 XZY
    dof rx
  end
:hierarchy
  begin
    root hip spine
    hip knee
    spine head
  end
"""


def _syn_amc(rng: np.random.Generator, T: int = 6) -> str:
    out = [":FULLY-SPECIFIED", ":DEGREES"]
    for f in range(1, T + 1):
        out.append(str(f))
        r = rng.uniform(-170, 170, size=6)
        r[1:4] = rng.normal(size=3) * 5
        out.append("root " + " ".join(f"{v:.5f}" for v in r))
        for name, n in (("hip", 3), ("knee", 2), ("head", 1)):
            out.append(name + " " + " ".join(f"{v:.5f}" for v in rng.uniform(-170, 170, n)))
    return "\n".join(out) + "\n"


def test_synthetic_orders_match_reference(tmp_path):
    amc_text = _syn_amc(np.random.default_rng(5))
    (tmp_path / "s.asf").write_text(SYN_ASF)
    (tmp_path / "s.amc").write_text(amc_text)
    m = read_asf_amc(tmp_path / "s.asf", tmp_path / "s.amc", fps=30)
    assert m.fps == 30
    assert m.skeleton.joint_names == ("root", "hip", "knee", "knee_end", "spine", "head",
                                      "head_end")
    ref = ref_positions(SYN_ASF, amc_text)
    P = fk(m)
    for name, pos in ref.items():
        np.testing.assert_allclose(P[:, m.skeleton.joint_index(name)], pos, atol=1e-9, rtol=0,
                                   err_msg=name)
    knee = m.skeleton.dofs[m.skeleton.dof_index("knee_ry")]
    assert (knee.lower, knee.upper) == (pytest.approx(math.radians(-170)), 0.0)


def test_synthetic_fps_header_and_radians(tmp_path):
    rng = np.random.default_rng(1)
    deg = _syn_amc(rng)
    lines = deg.splitlines()
    rad = [":FULLY-SPECIFIED", ":RADIANS", ":samples-per-second 60"]
    for ln in lines[2:]:
        t = ln.split()
        if len(t) == 1:
            rad.append(ln)
        else:
            v = [float(x) for x in t[1:]]
            if t[0] == "root":
                v = [v[0] * math.pi / 180] + v[1:4] + [x * math.pi / 180 for x in v[4:]]
            else:
                v = [x * math.pi / 180 for x in v]
            rad.append(t[0] + " " + " ".join(repr(x) for x in v))
    (tmp_path / "s.asf").write_text(SYN_ASF)
    (tmp_path / "d.amc").write_text(deg)
    (tmp_path / "r.amc").write_text("\n".join(rad) + "\n")
    a = read_asf_amc(tmp_path / "s.asf", tmp_path / "d.amc")
    b = read_asf_amc(tmp_path / "s.asf", tmp_path / "r.amc")
    assert a.fps == 120.0 and b.fps == 60.0
    np.testing.assert_allclose(fk(b), fk(a), atol=1e-4)


# ---------------------------------------------------------------- malformed inputs
def _amc_head(amc: Path, n_frames: int) -> list[str]:
    """The header and the first ``n_frames`` complete frames of an AMC file."""
    lines = amc.read_text().splitlines()
    stop = next(i for i, ln in enumerate(lines) if ln.strip() == str(n_frames + 1))
    return lines[:stop]


def _err(tmp_path, asf_text, amc_text, bad: str, line: int | None = None):
    (tmp_path / "x.asf").write_text(asf_text)
    (tmp_path / "x.amc").write_text(amc_text)
    with pytest.raises(FormatError) as e:
        read_asf_amc(tmp_path / "x.asf", tmp_path / "x.amc")
    assert f"x.{bad}" in str(e.value), str(e.value)
    if line is not None:
        assert e.value.line == line, str(e.value)
    return e.value


def test_malformed_asf(cmu, tmp_path):
    asf, amc, _ = cmu
    A = asf.read_text().splitlines()
    M = "\n".join(_amc_head(amc, 5)) + "\n"
    read_asf_amc(asf, amc)  # the unmodified pair is valid
    bd = A.index(":bonedata")
    hi = A.index(":hierarchy")
    for cut in [3, bd + 3, bd + 40, hi + 3]:  # truncated: no bonedata / open bone / open hierarchy
        _err(tmp_path, "\n".join(A[:cut]) + "\n", M, "asf")
    _err(tmp_path, "", M, "asf")
    k = next(i for i, ln in enumerate(A) if "length" in ln and i > bd)
    bad = list(A)
    bad[k] = "     length abc"
    _err(tmp_path, "\n".join(bad), M, "asf", line=k + 1)
    k = next(i for i, ln in enumerate(A) if ln.strip().startswith("dof rx ry rz"))
    bad = list(A)
    bad[k] = bad[k].replace("rz", "tz")
    e = _err(tmp_path, "\n".join(bad), M, "asf", line=k + 1)
    assert "unsupported" in str(e)
    bad = list(A)
    bad[k] = bad[k].replace("rz", "qq")
    _err(tmp_path, "\n".join(bad), M, "asf", line=k + 1)
    k = next(i for i, ln in enumerate(A) if ln.strip() == "end" and i > bd)
    _err(tmp_path, "\n".join(A[:k] + A[k + 1:]), M, "asf")  # a bone block never closed
    k = next(i for i, ln in enumerate(A) if ln.strip().startswith("lhumerus lradius"))
    bad = list(A)
    bad[k] = "    lhumerus lradiusX"
    _err(tmp_path, "\n".join(bad), M, "asf", line=k + 1)


def test_malformed_amc(cmu, tmp_path):
    asf, amc, _ = cmu
    A = asf.read_text()
    lines = _amc_head(amc, 10)
    first = next(i for i, ln in enumerate(lines) if ln.strip() == "1")
    # truncated in the middle of a bone line: wrong number of values
    k = next(i for i in range(first + 1, len(lines)) if len(lines[i].split()) >= 4)
    bad = lines[:k] + [" ".join(lines[k].split()[:2])]
    _err(tmp_path, A, "\n".join(bad), "amc", line=k + 1)
    # truncated before a frame is complete: missing bones
    _err(tmp_path, A, "\n".join(lines[:first + 40]), "amc")
    # a token replaced by 'abc'
    bad = list(lines)
    bad[first + 5] = bad[first + 5].split()[0] + " abc" + " 0" * (len(bad[first + 5].split()) - 2)
    e = _err(tmp_path, A, "\n".join(bad), "amc", line=first + 6)
    assert "abc" in str(e)
    # an unknown bone
    bad = list(lines)
    bad[first + 3] = "tail " + " ".join(bad[first + 3].split()[1:])
    e = _err(tmp_path, A, "\n".join(bad), "amc", line=first + 4)
    assert "unknown bone" in str(e)
    # a frame number skipped
    k = next(i for i, ln in enumerate(lines) if ln.strip() == "3")
    bad = list(lines)
    bad[k] = "4"
    _err(tmp_path, A, "\n".join(bad), "amc", line=k + 1)
    # empty file, header only, values before any frame number
    _err(tmp_path, A, "", "amc")
    _err(tmp_path, A, "\n".join(lines[:first]), "amc")
    _err(tmp_path, A, "\n".join(lines[:first] + lines[first + 1:]), "amc", line=first + 1)


def test_random_mutations_raise_only_format_error(cmu, tmp_path):
    """Seeded fuzzing of ASF and AMC: a mutation either parses or raises FormatError."""
    asf, amc, _ = cmu
    A = asf.read_text().split(" ")
    M = "\n".join(_amc_head(amc, 3)).split(" ")
    rng = np.random.default_rng(11)
    junk = ["abc", "(", ")", "begin", "end", ":root", "nan", "inf", "1", "", "\n", "rx", "root"]
    n_err = 0
    for trial in range(120):
        parts = [list(A), list(M)]
        which = trial % 2
        t = parts[which]
        for _ in range(int(rng.integers(1, 3))):
            k = int(rng.integers(len(t)))
            op = rng.integers(3)
            if op == 0:
                t[k] = str(rng.choice(junk))
            elif op == 1:
                del t[k]
            else:
                t.insert(k, str(rng.choice(junk)))
        (tmp_path / "f.asf").write_text(" ".join(parts[0]))
        (tmp_path / "f.amc").write_text(" ".join(parts[1]))
        try:
            m = read_asf_amc(tmp_path / "f.asf", tmp_path / "f.amc")
            assert torch.isfinite(m.poses).all()
        except FormatError as e:
            assert ("f.asf" if which == 0 else "f.amc") in str(e), str(e)
            n_err += 1
    assert n_err > 20
