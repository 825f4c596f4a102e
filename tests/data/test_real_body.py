"""Body and start pose of a user's recording (posenet_hybrid.data.real_body): body.json variants
against hand-computed rest positions, start poses from .npy / .json / .bvh against scipy rotations
and the kinematic chain, and every malformed field as a FormatError naming the file."""

import json
import math
import warnings

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from posenet_hybrid.body.formats import read_bvh, write_bvh
from posenet_hybrid.body.kinematics import KinematicChain
from posenet_hybrid.body.motion import Motion
from posenet_hybrid.body.presets import thesis31
from posenet_hybrid.data.real_body import START_POSE_FILES, read_body, read_start_pose, write_body_json
from posenet_hybrid.errors import FormatError, PosenetWarning

F64 = torch.float64
BASE = thesis31()


def random_poses(skel, n, seed):
    """``(n, D)`` poses with joint angles inside the limits and a random root twist."""
    g = torch.Generator().manual_seed(seed)
    lo, hi = skel.limits()
    x = torch.empty(n, skel.pose_dim, dtype=F64)
    x[:, :6] = torch.randn(n, 6, generator=g, dtype=F64) * 0.5
    x[:, 6:] = lo[6:] + (hi[6:] - lo[6:]) * torch.rand(n, skel.n_dofs, generator=g, dtype=F64)
    return x


# --------------------------------------------------------------------------- the body
def test_height_scales_thesis31(tmp_path):
    (tmp_path / "body.json").write_text('{"height": 1.62}')
    sk = read_body(tmp_path)
    assert sk.name == "thesis31_subject" and sk.joint_names == BASE.joint_names
    assert sk.dof_names == BASE.dof_names and sk.parents == BASE.parents
    torch.testing.assert_close(sk.rest_positions, BASE.rest_positions * (1.62 / 1.75), atol=1e-12,
                               rtol=0)
    assert sk.rest_positions.dtype == F64
    assert abs(float(sk.rest_positions[:, 2].max()) - 1.62) < 1e-12  # top of the head


def test_bone_lengths_keep_directions_and_other_offsets(tmp_path):
    lengths = {"left_knee": 0.47, "spine": 0.2, "right_elbow": 0.31}
    (tmp_path / "body.json").write_text(json.dumps({"height": 1.9, "bone_lengths": lengths}))
    sk = read_body(tmp_path)
    ref = thesis31(1.9)
    got_len, ref_len = sk.bone_lengths(), ref.bone_lengths()
    for j, name in enumerate(sk.joint_names[1:], start=1):
        p = sk.parents[j]
        off = sk.rest_positions[j] - sk.rest_positions[p]
        ref_off = ref.rest_positions[j] - ref.rest_positions[p]
        want = lengths.get(name, float(ref_len[j]))
        assert abs(float(got_len[j]) - want) < 1e-12, name
        # the segment keeps thesis31's direction
        torch.testing.assert_close(off / off.norm(), ref_off / ref_off.norm(), atol=1e-12, rtol=0)
    torch.testing.assert_close(sk.rest_positions[0], ref.rest_positions[0], atol=0, rtol=0)
    # a longer lower spine lifts everything above it by the difference
    dz = 0.2 - float(ref_len[sk.joint_index("spine")])
    head = sk.joint_index("head")
    assert abs(float(sk.rest_positions[head, 2] - ref.rest_positions[head, 2]) - dz) < 1e-12


@pytest.mark.parametrize("layout", ["dict", "list"])
def test_rest_positions_are_taken_as_given_and_round_trip(tmp_path, layout):
    g = np.random.default_rng(2)
    rest = BASE.rest_positions.numpy() * 1.1 + g.normal(size=BASE.rest_positions.shape) * 0.01
    rp = {n: rest[j].tolist() for j, n in enumerate(BASE.joint_names)} if layout == "dict" else rest.tolist()
    (tmp_path / "body.json").write_text(json.dumps({"rest_positions": rp}))
    sk = read_body(tmp_path)
    np.testing.assert_array_equal(sk.rest_positions.numpy(), rest)
    out = tmp_path / "again"
    out.mkdir()
    assert write_body_json(out / "body.json", sk) == out / "body.json"
    back = read_body(out)
    assert torch.equal(back.rest_positions, sk.rest_positions)  # JSON keeps float64 exactly
    assert set(json.loads((out / "body.json").read_text())["rest_positions"]) == set(BASE.joint_names)


def test_body_from_a_thesis31_bvh_start_pose(tmp_path):
    sk = thesis31(1.68)
    write_bvh(Motion(sk, random_poses(sk, 2, 0), 40.0), tmp_path / "start_pose.bvh")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no "no body.json" warning: the BVH gives the body
        got = read_body(tmp_path)
    torch.testing.assert_close(got.rest_positions, sk.rest_positions, atol=1e-7, rtol=0)


def test_no_body_file_warns_and_gives_thesis31(tmp_path):
    with pytest.warns(PosenetWarning, match="no body.json"):
        sk = read_body(tmp_path)
    assert torch.equal(sk.rest_positions, BASE.rest_positions) and sk.name == "thesis31_subject"


BODY_CASES = {
    "not an object": ([1.8], "must hold a JSON object"),
    "unknown field": ({"height": 1.8, "weight": 70}, "unknown field(s) ['weight']"),
    "both": ({"bone_lengths": {}, "rest_positions": []}, "not both"),
    "height cm": ({"height": 180}, "field 'height' must be a standing height in metres"),
    "height text": ({"height": "1.8"}, "field 'height'"),
    "height bool": ({"height": True}, "field 'height'"),
    "lengths list": ({"bone_lengths": [0.4]}, "field 'bone_lengths' must map joint names"),
    "length root": ({"bone_lengths": {"root": 0.1}}, "'root' is not a non-root thesis31 joint"),
    "length unknown": ({"bone_lengths": {"tail": 0.1}}, "'tail' is not a non-root thesis31 joint"),
    "length zero": ({"bone_lengths": {"left_knee": 0}}, "'left_knee' must be a length in metres"),
    "length text": ({"bone_lengths": {"left_knee": "long"}}, "'left_knee' must be a length"),
    "rest shape": ({"rest_positions": [[0, 0, 0]] * 29}, "field 'rest_positions' must be (30, 3)"),
    "rest nan": ({"rest_positions": [[0, 0, float("nan")]] * 30}, "field 'rest_positions' has NaN"),
    "rest text": ({"rest_positions": "tall"}, "field 'rest_positions'"),
    "rest names": ({"rest_positions": {"root": [0, 0, 1]}}, "must name every thesis31 joint"),
}


@pytest.mark.parametrize("case", sorted(BODY_CASES))
def test_malformed_body_json_names_file_and_field(tmp_path, case):
    data, fragment = BODY_CASES[case]
    p = tmp_path / "body.json"
    p.write_text(json.dumps(data))
    with pytest.raises(FormatError) as e:
        read_body(tmp_path)
    assert e.value.path == p and str(p) in str(e.value) and fragment in str(e.value)


def test_invalid_json_body(tmp_path):
    (tmp_path / "body.json").write_text("{height: 1.8}")
    with pytest.raises(FormatError, match="not valid JSON"):
        read_body(tmp_path)


# --------------------------------------------------------------------------- the start pose
def test_npy_start_pose_flat_or_one_row(tmp_path):
    x = random_poses(BASE, 1, 3)[0]
    np.save(tmp_path / "start_pose.npy", x.numpy())
    got = read_start_pose(tmp_path, BASE)
    assert got.shape == (31,) and got.dtype == F64 and torch.equal(got, x)
    np.save(tmp_path / "start_pose.npy", x.numpy()[None].astype(np.float32))
    assert torch.equal(read_start_pose(tmp_path, BASE), x.float().double())


def test_json_pose_vector(tmp_path):
    x = random_poses(BASE, 1, 4)[0]
    (tmp_path / "start_pose.json").write_text(json.dumps({"pose": x.tolist()}))
    assert torch.equal(read_start_pose(tmp_path, BASE), x)


@pytest.mark.parametrize("orientation", ["quaternion", "matrix"])
@pytest.mark.parametrize("units", ["radians", "degrees"])
def test_json_root_and_angles_against_scipy(tmp_path, orientation, units):
    sk = thesis31(1.7)
    R = Rotation.from_rotvec([0.3, -0.5, 2.0])
    ro = R.as_quat()[[3, 0, 1, 2]].tolist() if orientation == "quaternion" else R.as_matrix().tolist()
    angles = {"left_knee_flexion": 0.7, "right_shoulder_abduction": -0.2, "neck_lateral": 0.1}
    given = {k: math.degrees(v) if units == "degrees" else v for k, v in angles.items()}
    (tmp_path / "start_pose.json").write_text(json.dumps({
        "root_position": [0.4, -1.2, 0.9], "root_orientation": ro, "angles": given, "units": units}))
    x = read_start_pose(tmp_path, sk)
    chain = KinematicChain(sk, F64)
    # the root joint sits at root_position, the pelvis has the root orientation
    torch.testing.assert_close(chain.joint_positions(x[None])[0, 0],
                               torch.tensor([0.4, -1.2, 0.9], dtype=F64), atol=1e-12, rtol=0)
    torch.testing.assert_close(chain.bone_rotations(x[None])[0, 0], torch.from_numpy(R.as_matrix()),
                               atol=1e-12, rtol=0)
    for i, n in enumerate(sk.dof_names):
        assert float(x[6 + i]) == pytest.approx(angles.get(n, 0.0), abs=1e-12), n
    # a child bone's rotation is the root's times its own DoFs (scipy, about the world axes)
    d = sk.dofs[sk.dof_index("left_knee_flexion")]
    shin = sk.bone_index("left_shin")
    lo = [sk.dofs[sk.dof_index(n)] for n in ("left_hip_flexion", "left_hip_abduction", "left_hip_twist")]
    assert all(float(x[6 + sk.dof_index(e.name)]) == 0 for e in lo)
    ref = R * Rotation.from_rotvec(np.asarray(d.axis) * 0.7)
    torch.testing.assert_close(chain.bone_rotations(x[None])[0, shin], torch.from_numpy(ref.as_matrix()),
                               atol=1e-12, rtol=0)


def test_bvh_start_pose_thesis31_is_exact_at_any_frame(tmp_path):
    sk = thesis31(1.8)
    x = random_poses(sk, 4, 5)
    write_bvh(Motion(sk, x, 40.0), tmp_path / "start_pose.bvh")
    chain = KinematicChain(sk, F64)
    for frame in (0, 2, -1):
        got = read_start_pose(tmp_path, sk, bvh_frame=frame)
        ref = x[frame]
        err = (chain.joint_positions(got[None]) - chain.joint_positions(ref[None])).norm(dim=-1).max()
        assert err < 1e-6, frame  # the BVH keeps 8 decimals (metres, degrees)
        assert (got[6:] - ref[6:]).abs().max() < 1e-6


def test_bvh_in_centimetres_with_scale(tmp_path):
    sk = thesis31()
    x = random_poses(sk, 1, 6)
    write_bvh(Motion(sk, x, 40.0), tmp_path / "start_pose.bvh", scale=0.01)
    body = read_body(tmp_path, bvh_scale=0.01)
    torch.testing.assert_close(body.rest_positions, sk.rest_positions, atol=1e-7, rtol=0)
    got = read_start_pose(tmp_path, body, bvh_scale=0.01)
    chain = KinematicChain(sk, F64)
    err = (chain.joint_positions(got[None]) - chain.joint_positions(x)).norm(dim=-1).max()
    assert err < 1e-6


def test_cmu_bvh_start_pose_is_retargeted(mocap, tmp_path):
    from posenet_hybrid.body.retarget import retarget

    src = sorted((mocap / "cmu_bvh" / "walk").glob("*.bvh"))[0]
    (tmp_path / "start_pose.bvh").write_bytes(src.read_bytes())
    sk = thesis31()
    x = read_start_pose(tmp_path, sk, bvh_frame=30, bvh_scale=0.056444)
    lo, hi = sk.limits()
    assert x.shape == (31,) and torch.isfinite(x).all()
    assert (x[6:] >= lo[6:]).all() and (x[6:] <= hi[6:]).all()
    m = read_bvh(src, 0.056444)
    res = retarget(m.slice(30, 31))
    ref_chain = KinematicChain(res.motion.skeleton, F64)
    chain = KinematicChain(sk, F64)
    # the same root joint position and body orientation as the retargeted motion
    torch.testing.assert_close(chain.joint_positions(x[None])[0, 0],
                               ref_chain.joint_positions(res.motion.poses[:1].double())[0, 0],
                               atol=1e-9, rtol=0)
    torch.testing.assert_close(chain.bone_rotations(x[None])[0],
                               ref_chain.bone_rotations(res.motion.poses[:1].double())[0],
                               atol=1e-9, rtol=0)
    root = float(chain.joint_positions(x[None])[0, 0, 2])
    assert 0.6 < root < 1.3  # a standing walker's hips, in metres


def test_limits_have_a_small_slack_and_are_clipped(tmp_path):
    x = torch.zeros(31, dtype=F64)
    k = 6 + BASE.dof_index("left_knee_flexion")
    x[k] = -5e-7  # below the lower limit 0 by less than the 1e-6 rad slack
    np.save(tmp_path / "start_pose.npy", x.numpy())
    assert float(read_start_pose(tmp_path, BASE)[k]) == 0.0
    x[k] = -2e-6
    np.save(tmp_path / "start_pose.npy", x.numpy())
    with pytest.raises(FormatError, match="'left_knee_flexion' = -2e-06 rad is outside its limits"):
        read_start_pose(tmp_path, BASE)


def _npy(arr):
    return lambda d: np.save(d / "start_pose.npy", arr)


def _text(name, text):
    return lambda d: (d / name).write_text(text)


def _pose_json(**fields):
    base = {"root_position": [0, 0, 1], "root_orientation": [1, 0, 0, 0]}
    base.update(fields)
    for k in [k for k, v in base.items() if v is None]:
        base.pop(k)
    return _text("start_pose.json", json.dumps(base))


POSE_CASES = {
    "npy length": (_npy(np.zeros(30)), "start_pose.npy", "the start pose must be the (31,) pose vector"),
    "npy 2 rows": (_npy(np.zeros((2, 31))), "start_pose.npy", "(31,) pose vector"),
    "npy ints": (_npy(np.zeros(31, dtype=np.int64)), "start_pose.npy", "floating-point numbers"),
    "npy nan": (_npy(np.full(31, np.nan)), "start_pose.npy", "NaN or infinite"),
    "npy garbage": (lambda d: (d / "start_pose.npy").write_bytes(b"\x93NUMPY garbage"),
                    "start_pose.npy", "not a readable .npy file"),
    "npy pickle": (lambda d: np.save(d / "start_pose.npy", np.array([{}], dtype=object),
                                     allow_pickle=True), "start_pose.npy", "not a readable .npy file"),
    "json list": (_text("start_pose.json", "[0, 1]"), "start_pose.json", "must hold a JSON object"),
    "json pose and more": (_text("start_pose.json", json.dumps({"pose": [0] * 31, "units": "degrees"})),
                           "start_pose.json", "give 'pose' alone"),
    "json pose short": (_text("start_pose.json", json.dumps({"pose": [0] * 7})), "start_pose.json",
                        "field 'pose' must be 31 numbers"),
    "json unknown": (_pose_json(speed=1), "start_pose.json", "unknown field(s) ['speed']"),
    "json no position": (_pose_json(root_position=None), "start_pose.json", "missing field 'root_position'"),
    "json no orientation": (_pose_json(root_orientation=None), "start_pose.json",
                            "missing field 'root_orientation'"),
    "json units": (_pose_json(units="gradians"), "start_pose.json", "field 'units' must be 'radians' or"),
    "json position 2": (_pose_json(root_position=[0, 1]), "start_pose.json",
                        "field 'root_position' must be 3 numbers"),
    "json orientation 3": (_pose_json(root_orientation=[1, 0, 0]), "start_pose.json",
                           "field 'root_orientation' must be a (w, x, y, z) quaternion or a 3x3"),
    "json orientation zero": (_pose_json(root_orientation=[0, 0, 0, 0]), "start_pose.json",
                              "root_orientation"),
    "json orientation skew": (_pose_json(root_orientation=[[1, 0.2, 0], [0, 1, 0], [0, 0, 1]]),
                              "start_pose.json", "'root_orientation' must be a rotation matrix"),
    "json orientation mirror": (_pose_json(root_orientation=[[1, 0, 0], [0, 1, 0], [0, 0, -1]]),
                                "start_pose.json", "'root_orientation' must be a rotation matrix"),
    "json angles list": (_pose_json(angles=[0.1]), "start_pose.json", "field 'angles' must map DoF names"),
    "json angle dof": (_pose_json(angles={"tail_wag": 0.1}), "start_pose.json", "unknown DoF 'tail_wag'"),
    "json angle text": (_pose_json(angles={"left_knee_flexion": "bent"}), "start_pose.json",
                        "'left_knee_flexion' must be a finite number"),
    "json angle nan": (_text("start_pose.json", '{"root_position": [0, 0, 1], "root_orientation": '
                                                '[1, 0, 0, 0], "angles": {"left_knee_flexion": NaN}}'),
                       "start_pose.json", "'left_knee_flexion' must be a finite number"),
    "json angle limits": (_pose_json(angles={"left_elbow_flexion": 200}, units="degrees"),
                          "start_pose.json", "'left_elbow_flexion' = 3.49066 rad is outside its limits"),
    "json bad": (_text("start_pose.json", "{"), "start_pose.json", "not valid JSON"),
    "bvh truncated": (_text("start_pose.bvh", "HIERARCHY\nROOT hips\n{\n"), "start_pose.bvh",
                      "missing MOTION section"),
}


@pytest.mark.parametrize("case", sorted(POSE_CASES))
def test_malformed_start_pose_names_the_file(tmp_path, case):
    edit, name, fragment = POSE_CASES[case]
    edit(tmp_path)
    with pytest.raises(FormatError) as e:
        read_start_pose(tmp_path, BASE)
    assert e.value.path == tmp_path / name and fragment in str(e.value)


def test_start_pose_file_choice(tmp_path):
    assert START_POSE_FILES == ("start_pose.npy", "start_pose.json", "start_pose.bvh")
    with pytest.raises(FormatError, match="missing start pose: give one of start_pose.npy"):
        read_start_pose(tmp_path, BASE)
    np.save(tmp_path / "start_pose.npy", np.zeros(31))
    (tmp_path / "start_pose.json").write_text(json.dumps({"pose": [0] * 31}))
    with pytest.raises(FormatError, match="more than one start pose"):
        read_start_pose(tmp_path, BASE)


def test_bvh_frame_out_of_range(tmp_path):
    write_bvh(Motion(BASE, random_poses(BASE, 3, 7), 40.0), tmp_path / "start_pose.bvh")
    for frame in (3, -4):
        with pytest.raises(FormatError, match=f"frame {frame} out of range: the file has 3 frames"):
            read_start_pose(tmp_path, BASE, bvh_frame=frame)
