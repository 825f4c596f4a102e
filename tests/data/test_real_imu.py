"""IMU files of a user's recording (posenet_hybrid.data.real_imu): ``imu.json`` and ``imu.csv`` on the
video clock against scipy (slerp, rotation composition) and numpy (linear interpolation), round trips
through ``write_imu_files``, and every malformed field as a FormatError naming the file."""

import json
import math
import warnings

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation, Slerp

from posenet_hybrid.body.presets import thesis31
from posenet_hybrid.data.real_imu import IMUTable, read_imu_csv, read_imu_table, write_imu_files
from posenet_hybrid.errors import ConfigError, FormatError, PosenetWarning
from posenet_hybrid.sensors.imu import IMUData, IMURig

SKEL = thesis31()
HEADER = "frame,sensor,qw,qx,qy,qz"


def num(v) -> str:
    """Shortest text that reads back as the same float64."""
    return repr(float(v))


def wxyz(rot: Rotation) -> np.ndarray:
    return rot.as_quat()[..., [3, 0, 1, 2]]  # scipy is (x, y, z, w)


def same_rotation(a, b, atol=1e-12) -> bool:
    """Rows of (w, x, y, z) quaternions equal up to sign; NaN rows in the same places."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    na, nb = np.isnan(a).any(-1), np.isnan(b).any(-1)
    if not np.array_equal(na, nb):
        return False
    return bool((np.abs(np.abs((a[~na] * b[~na]).sum(-1)) - 1) < atol).all())


def write_table(d, **fields):
    table = {"fps": 40.0, "sensors": {"neck": "neck"}, **fields}
    (d / "imu.json").write_text(json.dumps(table))
    return d / "imu.json"


def write_csv(d, rows, header=HEADER):
    (d / "imu.csv").write_text(header + "\n" + "\n".join(",".join(map(str, r)) for r in rows) + "\n")
    return d / "imu.csv"


def random_stream(T, names, seed, drop=()):
    g = np.random.default_rng(seed)
    q = wxyz(Rotation.random(T * len(names), random_state=seed)).reshape(T, len(names), 4)
    a = g.normal(size=(T, len(names), 3)) * 3
    for t, s in drop:
        q[t, s] = np.nan
        a[t, s] = np.nan
    return IMUData(torch.from_numpy(q), torch.from_numpy(a), 40.0, names)


# --------------------------------------------------------------------------- imu.json
def test_table_fields_and_defaults(tmp_path):
    p = write_table(tmp_path, sensors={"neck": "neck",
                                       "l": {"bone": "left_shin", "role": "tracking"},
                                       "c": {"bone": "chest", "role": "validation"}})
    t = read_imu_table(p, SKEL)
    assert isinstance(t, IMUTable) and t.fps == 40.0
    assert t.rig.sensors == {"neck": "neck", "l": "left_shin"} and t.rig.validation == {"c": "chest"}
    assert list(t.rig.sensors) == ["neck", "l"]  # file order
    assert torch.equal(t.q_TI, torch.tensor([1.0, 0, 0, 0], dtype=torch.float64))
    assert (t.time_offset_s, t.max_gap_s, t.camera_imu_offset_frames) == (0.0, 0.1, 0)
    p = write_table(tmp_path, time_offset_s=-0.25, max_gap_s=0.05, camera_imu_offset_frames=2,
                    inertial_to_world=[0.0, 0.0, 0.0, 2.0])
    with pytest.warns(PosenetWarning):  # (0, 0, 0, 2) is renormalised
        t = read_imu_table(p, SKEL)
    assert (t.time_offset_s, t.max_gap_s, t.camera_imu_offset_frames) == (-0.25, 0.05, 2)
    assert torch.allclose(t.q_TI, torch.tensor([0.0, 0, 0, 1], dtype=torch.float64))
    assert t.q_TI.dtype == torch.float64


TABLE_CASES = {
    "not an object": ([1, 2], "JSON object"),
    "unknown field": ({"fps": 40, "sensors": {"neck": "neck"}, "rate": 3}, "unknown field(s) ['rate']"),
    "no fps": ({"sensors": {"neck": "neck"}}, "missing field 'fps'"),
    "no sensors": ({"fps": 40}, "missing field 'sensors'"),
    "fps zero": ({"fps": 0, "sensors": {"neck": "neck"}}, "'fps' must be a positive"),
    "fps bool": ({"fps": True, "sensors": {"neck": "neck"}}, "'fps' must be a positive"),
    "fps text": ({"fps": "40", "sensors": {"neck": "neck"}}, "'fps' must be a positive"),
    "sensors empty": ({"fps": 40, "sensors": {}}, "'sensors' must be a non-empty object"),
    "sensors list": ({"fps": 40, "sensors": ["neck"]}, "'sensors' must be a non-empty object"),
    "sensor spec": ({"fps": 40, "sensors": {"neck": {"bone": "neck", "side": 1}}}, "sensor 'neck' must be"),
    "sensor no bone": ({"fps": 40, "sensors": {"neck": {"role": "tracking"}}}, "sensor 'neck' must be"),
    "role": ({"fps": 40, "sensors": {"neck": {"bone": "neck", "role": "spare"}}}, "field 'role'"),
    "bone": ({"fps": 40, "sensors": {"neck": "tail"}}, "unknown bone 'tail'"),
    "no tracking": ({"fps": 40, "sensors": {"neck": {"bone": "neck", "role": "validation"}}},
                    "role 'tracking'"),
    "q_TI shape": ({"fps": 40, "sensors": {"neck": "neck"}, "inertial_to_world": [1, 0, 0]},
                   "'inertial_to_world' must be a (w, x, y, z) quaternion"),
    "q_TI text": ({"fps": 40, "sensors": {"neck": "neck"}, "inertial_to_world": "identity"},
                  "'inertial_to_world' must be"),
    "q_TI zero": ({"fps": 40, "sensors": {"neck": "neck"}, "inertial_to_world": [0, 0, 0, 0]},
                  "inertial_to_world"),
    "offset nan": ({"fps": 40, "sensors": {"neck": "neck"}, "time_offset_s": float("nan")},
                   "'time_offset_s' must be a finite number"),
    "gap zero": ({"fps": 40, "sensors": {"neck": "neck"}, "max_gap_s": 0}, "'max_gap_s' must be a positive"),
    "cam offset float": ({"fps": 40, "sensors": {"neck": "neck"}, "camera_imu_offset_frames": 1.5},
                         "'camera_imu_offset_frames' must be an integer"),
    "cam offset bool": ({"fps": 40, "sensors": {"neck": "neck"}, "camera_imu_offset_frames": True},
                        "'camera_imu_offset_frames' must be an integer"),
}


@pytest.mark.parametrize("case", sorted(TABLE_CASES))
def test_malformed_table_is_a_format_error_naming_file_and_field(tmp_path, case):
    data, fragment = TABLE_CASES[case]
    p = tmp_path / "imu.json"
    p.write_text(json.dumps(data))
    with pytest.raises(FormatError) as e:
        read_imu_table(p, SKEL)
    assert e.value.path == p and str(p) in str(e.value) and fragment in str(e.value)


def test_missing_and_invalid_json_table(tmp_path):
    with pytest.raises(FormatError, match="missing file"):
        read_imu_table(tmp_path / "imu.json", SKEL)
    (tmp_path / "imu.json").write_text("{")
    with pytest.raises(FormatError, match="not valid JSON"):
        read_imu_table(tmp_path / "imu.json", SKEL)


# --------------------------------------------------------------------------- imu.csv, frame column
def test_frame_column_round_trip_with_dropouts_and_validation(tmp_path):
    rig = IMURig({"back": "pelvis", "l": "left_shin"}, {"c": "chest"})
    T = 6
    track = random_stream(T, ("back", "l"), 1, drop=[(2, 1), (3, 0), (3, 1)])
    val = random_stream(T, ("c",), 2, drop=[(0, 0), (5, 0)])
    j, c = write_imu_files(tmp_path, track, val, rig, 40.0, camera_imu_offset_frames=1)
    assert j == tmp_path / "imu.json" and c == tmp_path / "imu.csv"
    table = read_imu_table(j, SKEL)
    assert table.rig == rig and table.camera_imu_offset_frames == 1
    got_t, got_v = read_imu_csv(c, table, T)
    assert got_t.names == ("back", "l") and got_v.names == ("c",) and got_t.fps == 40.0
    assert got_t.quats.shape == (T, 2, 4) and got_t.accel.shape == (T, 2, 3)
    assert got_t.quats.dtype == got_t.accel.dtype == torch.float64
    for got, ref in ((got_t, track), (got_v, val)):
        assert same_rotation(got.quats.numpy(), ref.quats.numpy())
        np.testing.assert_array_equal(got.accel.numpy(), ref.accel.numpy())  # repr: exact
        assert (got.quats[..., 0][got.valid] >= 0).all()  # w >= 0, like the synthetic streams
    # a dropout is a frame without a row
    rows = (tmp_path / "imu.csv").read_text().splitlines()[1:]
    assert len(rows) == 3 * T - 5


def test_no_validation_sensors_gives_none(tmp_path):
    rig = IMURig({"neck": "neck"})
    s = random_stream(3, ("neck",), 3)
    write_imu_files(tmp_path, s, None, rig, 40.0)
    track, val = read_imu_csv(tmp_path / "imu.csv", read_imu_table(tmp_path / "imu.json", SKEL), 3)
    assert val is None and same_rotation(track.quats.numpy(), s.quats.numpy())


def test_inertial_to_world_is_composed_like_scipy(tmp_path):
    R_TI = Rotation.from_rotvec([0.1, -0.4, 1.2])
    R_IS = Rotation.random(4, random_state=7)
    write_table(tmp_path, inertial_to_world=wxyz(R_TI).tolist())
    write_csv(tmp_path, [(t, "neck", *map(num, wxyz(R_IS[t]))) for t in range(4)])
    track, _ = read_imu_csv(tmp_path / "imu.csv", read_imu_table(tmp_path / "imu.json", SKEL), 4)
    assert same_rotation(track.quats[:, 0].numpy(), wxyz(R_TI * R_IS))
    assert torch.isnan(track.accel).all()  # no ax, ay, az columns


def test_non_unit_rows_are_renormalised_with_a_warning(tmp_path):
    R = Rotation.random(3, random_state=2)
    write_table(tmp_path)
    write_csv(tmp_path, [(t, "neck", *map(num, 2.5 * wxyz(R[t]))) for t in range(3)])
    table = read_imu_table(tmp_path / "imu.json", SKEL)
    with pytest.warns(PosenetWarning):
        track, _ = read_imu_csv(tmp_path / "imu.csv", table, 3)
    assert same_rotation(track.quats[:, 0].numpy(), wxyz(R))
    torch.testing.assert_close(track.quats.norm(dim=-1), torch.ones(3, 1, dtype=torch.float64))


# --------------------------------------------------------------------------- imu.csv, time column
def test_time_column_is_slerped_like_scipy_and_accel_interpolated_like_numpy(tmp_path):
    g = np.random.default_rng(5)
    fps, T = 40.0, 14
    # irregular, ~130 Hz, from before frame 0 to before the last frames; one sample exactly at frame 2
    ts = np.sort(np.r_[g.uniform(-0.01, 0.29, 39), 2 / fps])
    hit = int(np.nonzero(ts == 2 / fps)[0][0])
    R = Rotation.from_rotvec(np.cumsum(g.normal(size=(40, 3)) * 0.2, 0))
    acc = g.normal(size=(40, 3))
    q = wxyz(R)
    q[::3] *= -1  # the sign of a quaternion must not matter (q and -q are one rotation)
    write_table(tmp_path, max_gap_s=1.0)
    write_csv(tmp_path, [(num(t), "neck", *map(num, qq), *map(num, a))
                         for t, qq, a in zip(ts, q, acc, strict=True)],
              header="time_s,sensor,qw,qx,qy,qz,ax,ay,az")
    track, _ = read_imu_csv(tmp_path / "imu.csv", read_imu_table(tmp_path / "imu.json", SKEL), T)
    vt = np.arange(T) / fps
    inside = vt <= ts[-1]
    assert 10 <= inside.sum() < T
    ref = wxyz(Slerp(ts, R)(vt[inside]))
    assert same_rotation(track.quats[inside, 0].numpy(), ref, atol=1e-12)
    ref_a = np.stack([np.interp(vt[inside], ts, acc[:, k]) for k in range(3)], 1)
    np.testing.assert_allclose(track.accel[inside, 0].numpy(), ref_a, atol=1e-12, rtol=0)
    assert torch.isnan(track.quats[~inside]).all()  # after the last sample: dropout
    assert same_rotation(track.quats[2, 0].numpy()[None], q[hit][None], atol=1e-15)  # the exact hit


def test_time_offset_and_gaps(tmp_path):
    fps = 40.0
    R = Rotation.random(8, random_state=9)
    # samples at video times 0, 1, 2, 5, 6, 7 frames (a gap of 3 frames = 75 ms), clock 0.5 s ahead
    frames = np.array([0, 1, 2, 5, 6, 7])
    ts = frames / fps + 0.5
    write_table(tmp_path, time_offset_s=-0.5, max_gap_s=0.06)
    write_csv(tmp_path, [(num(t), "neck", *map(num, wxyz(R[k]))) for k, t in enumerate(ts)],
              header="time_s,sensor,qw,qx,qy,qz")
    table = read_imu_table(tmp_path / "imu.json", SKEL)
    track, _ = read_imu_csv(tmp_path / "imu.csv", table, 9)
    valid = track.valid[:, 0].numpy()
    assert valid.tolist() == [True, True, True, False, False, True, True, True, False]
    assert same_rotation(track.quats[frames, 0].numpy(), wxyz(R[:6]), atol=1e-12)
    # with a larger max_gap_s the gap is slerped
    write_table(tmp_path, time_offset_s=-0.5, max_gap_s=0.1)
    track, _ = read_imu_csv(tmp_path / "imu.csv", read_imu_table(tmp_path / "imu.json", SKEL), 9)
    ref = wxyz(Slerp(frames / fps, R[:6])(np.array([3, 4]) / fps))
    assert same_rotation(track.quats[3:5, 0].numpy(), ref, atol=1e-12)


def test_several_sensors_on_the_time_clock_keep_their_order(tmp_path):
    fps = 40.0
    R = {n: Rotation.random(5, random_state=k) for k, n in enumerate(("b", "a"))}
    write_table(tmp_path, sensors={"b": "neck", "a": {"bone": "chest", "role": "validation"}})
    rows = [(num(t / fps), n, *map(num, wxyz(R[n][t]))) for t in range(5) for n in ("a", "b")]
    write_csv(tmp_path, rows, header="time_s,sensor,qw,qx,qy,qz")
    track, val = read_imu_csv(tmp_path / "imu.csv", read_imu_table(tmp_path / "imu.json", SKEL), 5)
    assert track.names == ("b",) and val.names == ("a",)
    assert same_rotation(track.quats[:, 0].numpy(), wxyz(R["b"]))
    assert same_rotation(val.quats[:, 0].numpy(), wxyz(R["a"]))


def test_write_with_time_column_round_trips(tmp_path):
    rig = IMURig({"neck": "neck"})
    s = random_stream(5, ("neck",), 4, drop=[(3, 0)])
    write_imu_files(tmp_path, s, None, rig, 40.0, column="time_s", time_offset_s=0.125)
    assert (tmp_path / "imu.csv").read_text().startswith("time_s,")
    table = read_imu_table(tmp_path / "imu.json", SKEL)
    assert table.time_offset_s == 0.125
    track, _ = read_imu_csv(tmp_path / "imu.csv", table, 5)
    ok = s.valid[:, 0].numpy()
    # frame 3 was lost; 2 and 4 are 50 ms apart (< max_gap_s 0.1): slerped there
    assert track.valid[:, 0].all()
    assert same_rotation(track.quats[ok, 0].numpy(), s.quats[ok, 0].numpy(), atol=1e-12)
    q = s.quats[:, 0].numpy()
    ref = wxyz(Slerp([2, 4], Rotation.from_quat(q[[2, 4]][:, [1, 2, 3, 0]]))([3]))
    assert same_rotation(track.quats[3:4, 0].numpy(), ref, atol=1e-12)
    with pytest.raises(ConfigError, match="column"):
        write_imu_files(tmp_path, s, None, rig, 40.0, column="seconds")


# --------------------------------------------------------------------------- malformed csv
GOOD = [(0, "neck", 1, 0, 0, 0), (1, "neck", 1, 0, 0, 0), (2, "neck", 1, 0, 0, 0)]


def rows_with(k, col, value, rows=GOOD):
    out = [list(r) for r in rows]
    out[k][col] = value
    return out


CSV_CASES = {
    "no time column": (HEADER.replace("frame", "t"), GOOD, None, "exactly one of the columns"),
    "both clocks": (HEADER + ",time_s", [r + (0.0,) for r in GOOD], None, "exactly one of the columns"),
    "missing qz": (HEADER.replace("qz", "q4"), GOOD, 1, "missing column(s) ['qz']"),
    "partial accel": (HEADER + ",ax,ay", [r + (0, 0) for r in GOOD], 1, "ax, ay, az"),
    "field count": (HEADER, GOOD + [(3, "neck", 1, 0)], 5, "expected 6 fields"),
    "unknown sensor": (HEADER, rows_with(1, 1, "spleen"), 3, "unknown sensor 'spleen'"),
    "not a number": (HEADER, rows_with(2, 3, "x"), 4, "column 'qx': expected a number, got 'x'"),
    "frame not a number": (HEADER, rows_with(0, 0, "one"), 2, "column 'frame'"),
    "zero quaternion": (HEADER, rows_with(1, 2, 0), 3, "is zero, NaN or infinite"),
    "nan quaternion": (HEADER, rows_with(1, 4, "nan"), 3, "is zero, NaN or infinite"),
    "inf quaternion": (HEADER, rows_with(1, 4, "inf"), 3, "is zero, NaN or infinite"),
    "nan accel": (HEADER + ",ax,ay,az", [r + (0, 0, 0) for r in GOOD[:2]] + [GOOD[2] + (0, "nan", 0)], 4,
                  "ax, ay, az must be finite"),
    "fractional frame": (HEADER, rows_with(2, 0, 1.5), 4, "video frame index"),
    "negative frame": (HEADER, rows_with(2, 0, -1), 4, ">= 0"),
    "frame past end": (HEADER, rows_with(2, 0, 3), 4, "past the video's last frame 2"),
    "second sample": (HEADER, rows_with(2, 0, 1), 4, "second sample for frame 1 (first on line 3)"),
    "no samples": (HEADER, [], None, "holds no samples"),
    "frame 0 lost": (HEADER, GOOD[1:], None, "no sample at video frame 0"),
}


@pytest.mark.parametrize("case", sorted(CSV_CASES))
def test_malformed_csv_is_a_format_error_naming_file_and_line(tmp_path, case):
    header, rows, line, fragment = CSV_CASES[case]
    write_table(tmp_path)
    p = write_csv(tmp_path, rows, header)
    with pytest.raises(FormatError) as e:
        read_imu_csv(p, read_imu_table(tmp_path / "imu.json", SKEL), 3)
    assert e.value.path == p and fragment in str(e.value)
    if line is not None:
        assert e.value.line == line and f"line {line}" in str(e.value)


def test_csv_file_level_errors(tmp_path):
    table = read_imu_table(write_table(tmp_path), SKEL)
    with pytest.raises(FormatError, match="missing file"):
        read_imu_csv(tmp_path / "imu.csv", table, 3)
    (tmp_path / "imu.csv").write_text("")
    with pytest.raises(FormatError, match="empty file") as e:
        read_imu_csv(tmp_path / "imu.csv", table, 3)
    assert e.value.line == 1
    (tmp_path / "imu.csv").write_bytes(b"frame,sensor,qw,qx,qy,qz\n0,neck,\xff\xfe,0,0,0\n")
    with pytest.raises(FormatError, match="not a CSV file"):
        read_imu_csv(tmp_path / "imu.csv", table, 3)


def test_time_column_errors(tmp_path):
    write_table(tmp_path, sensors={"neck": "neck", "chest": {"bone": "chest", "role": "validation"}})
    table = read_imu_table(tmp_path / "imu.json", SKEL)
    h = "time_s,sensor,qw,qx,qy,qz"
    write_csv(tmp_path, [(0.0, "neck", 1, 0, 0, 0), (0.025, "neck", 1, 0, 0, 0),
                         (0.025, "neck", 1, 0, 0, 0), (0.0, "chest", 1, 0, 0, 0)], h)
    with pytest.raises(FormatError, match="two samples at time_s 0.025") as e:
        read_imu_csv(tmp_path / "imu.csv", table, 2)
    assert e.value.line == 4
    write_csv(tmp_path, [(0.0, "neck", 1, 0, 0, 0), (0.025, "neck", 1, 0, 0, 0)], h)
    with pytest.raises(FormatError, match=r"no samples .* for sensor\(s\) \['chest'\]"):
        read_imu_csv(tmp_path / "imu.csv", table, 2)
    write_csv(tmp_path, [(0.01, "neck", 1, 0, 0, 0), (0.025, "neck", 1, 0, 0, 0),
                         (0.0, "chest", 1, 0, 0, 0)], h)
    with pytest.raises(FormatError, match="no sample at video frame 0"):
        read_imu_csv(tmp_path / "imu.csv", table, 2)
    # a validation sensor may start late: its missing frame 0 is only a dropout
    write_csv(tmp_path, [(0.0, "neck", 1, 0, 0, 0), (0.025, "neck", 1, 0, 0, 0),
                         (0.025, "chest", 1, 0, 0, 0)], h)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        track, val = read_imu_csv(tmp_path / "imu.csv", table, 2)
    assert val.valid[:, 0].tolist() == [False, True] and track.valid.all()
    assert math.isnan(float(val.quats[0, 0, 0]))
