"""Recordings in the user layout: round trip against the source arrays, OpenCV references, bad input."""

import json
import shutil
import warnings

import cv2
import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation, Slerp

from posenet_hybrid.body.kinematics import KinematicChain
from posenet_hybrid.body.presets import thesis31
from posenet_hybrid.cli import main
from posenet_hybrid.data.procedural import procedural_motion
from posenet_hybrid.data.real import (
    export_real,
    find_sequences,
    load_real_sequence,
    load_sequence,
    sequence_kind,
    write_real_example,
)
from posenet_hybrid.data.real_frames import BackgroundSettings, subtract_background
from posenet_hybrid.data.synth import make_sequence
from posenet_hybrid.errors import ConfigError, FormatError, PosenetWarning
from posenet_hybrid.tracking.registry import make_tracker

TINY_IKST = {"n_particles": 16, "n_layers": 2, "samples": 100}


@pytest.fixture(scope="module")
def example(tmp_path_factory):
    """(folder, source sequence): the default worked example, 3 indoor frames, with images."""
    d = tmp_path_factory.mktemp("real") / "walk"
    seq = write_real_example(d, frames=3, images=False)
    return d, seq


@pytest.fixture(scope="module")
def outdoor():
    return make_sequence(procedural_motion("jogging", 0.2, 40), "outdoor", seed=4, frames=3)


@pytest.fixture
def copy(example, tmp_path):
    d = tmp_path / "copy"
    shutil.copytree(example[0], d)
    return d


def nan_close(a, b, atol=1e-12):
    return torch.equal(torch.isnan(a), torch.isnan(b)) and torch.allclose(
        torch.nan_to_num(a.double()), torch.nan_to_num(b.double()), atol=atol)


def same_rotation(qa, qb, atol=1e-9):
    """Quaternion rows equal up to sign (q ≡ −q), NaN rows alike."""
    ok = ~torch.isnan(qa).any(-1)
    if not torch.equal(ok, ~torch.isnan(qb).any(-1)):
        return False
    dot = (qa[ok] * qb[ok]).sum(-1).abs()
    return bool(((dot - 1).abs() < atol).all())


# --------------------------------------------------------------------------- round trip
def test_layout_written(example):
    d, seq = example
    names = {p.name for p in d.iterdir()}
    assert {"cameras.json", "silhouettes", "imu.json", "imu.csv", "start_pose.json",
            "body.json"} == names
    assert sorted(p.name for p in (d / "silhouettes").iterdir()) == [f"cam{i:02d}" for i in range(8)]
    assert sequence_kind(d) == "real"


def test_round_trip_equals_source_arrays(example):
    d, seq = example
    r = load_real_sequence(d)
    assert r.n_frames == 3 and r.n_cameras == 8 and r.fps == seq.fps
    assert not hasattr(r, "ground_truth")  # a recording has no truth
    for k in ("K", "R", "t"):
        assert torch.allclose(getattr(r.cameras, k).double(), getattr(seq.cameras, k).double(),
                              atol=1e-6)
    assert r.cameras.widths == seq.cameras.widths and r.cameras.heights == seq.cameras.heights
    assert torch.equal(r.silhouettes, seq.silhouettes)
    assert r.imu.names == seq.imu.names and r.rig == seq.rig and r.validation_imu is None
    assert nan_close(r.imu.quats, seq.imu.quats) and nan_close(r.imu.accel, seq.imu.accel)
    assert torch.allclose(r.start_pose, seq.ground_truth.poses[0].double(), atol=1e-12)
    assert torch.allclose(r.skeleton.rest_positions, seq.skeleton.rest_positions, atol=1e-12)


def test_projection_equals_cv2_project_points(example):
    r = load_real_sequence(example[0])
    rng = np.random.default_rng(0)
    pts = rng.uniform([-0.5, -0.5, 0.0], [0.5, 0.5, 1.8], (50, 3))
    uv = r.cameras.double().project(torch.from_numpy(pts)).numpy()  # (C, N, 2)
    for c in range(len(r.cameras)):
        K = r.cameras.K[c].double().numpy()
        rvec = cv2.Rodrigues(r.cameras.R[c].double().numpy())[0]
        ref, _ = cv2.projectPoints(pts, rvec, r.cameras.t[c].double().numpy(), K, np.zeros(5))
        np.testing.assert_allclose(uv[c], ref[:, 0], atol=1e-6)


def test_opencv_calibration_time_column_validation_sensors(outdoor, tmp_path):
    d = export_real(outdoor, tmp_path / "o", calibration="opencv", imu_column="time_s",
                    start_pose="npy")
    assert (d / "calibration" / "cam03.yml").is_file() and not (d / "cameras.json").exists()
    r = load_real_sequence(d)
    for k in ("K", "R", "t"):
        assert torch.allclose(getattr(r.cameras, k).double(), getattr(outdoor.cameras, k).double(),
                              atol=1e-6)
    assert r.camera_imu_offset == outdoor.camera_imu_offset == 1
    assert same_rotation(r.imu.quats, outdoor.imu.quats)
    assert r.validation_imu.names == outdoor.validation_imu.names
    assert same_rotation(r.validation_imu.quats, outdoor.validation_imu.quats)
    assert nan_close(r.validation_imu.accel, outdoor.validation_imu.accel, atol=1e-9)
    assert torch.allclose(r.start_pose, outdoor.ground_truth.poses[0].double(), atol=1e-12)


def test_bvh_start_pose_gives_the_pose_and_body(outdoor, tmp_path):
    d = export_real(outdoor, tmp_path / "b", start_pose="bvh")
    (d / "body.json").unlink()  # the body then comes from the BVH offsets
    r = load_real_sequence(d)
    assert torch.allclose(r.skeleton.rest_positions, outdoor.skeleton.rest_positions, atol=1e-7)
    chain = KinematicChain(r.skeleton, torch.float64)
    err = (chain.joint_positions(r.start_pose[None]) -
           chain.joint_positions(outdoor.ground_truth.poses[:1].double())).norm(dim=-1).max()
    assert err < 1e-6  # BVH files keep 8 decimals (degrees, metres)


def test_cli_tracks_the_example_like_the_source(outdoor, tmp_path):
    d = export_real(outdoor, tmp_path / "rec")
    cfg = tmp_path / "ikst.yaml"
    cfg.write_text("ikst:\n" + "".join(f"  {k}: {v}\n" for k, v in TINY_IKST.items()))
    assert main(["track", "--tracker", "ikst", "--sequence", str(d), "--out", str(tmp_path / "res"),
                 "--frames", "2", "--config", str(cfg)]) == 0
    z = np.load(tmp_path / "res" / "poses.npz")
    assert z["poses"].shape == (2, 31) and (tmp_path / "res" / "motion.bvh").is_file()
    ref = make_tracker("ikst", outdoor, TINY_IKST).track(outdoor, frames=2, progress=False)
    np.testing.assert_array_equal(z["poses"], ref.poses.numpy())  # same data, same result


# --------------------------------------------------------------------------- silhouettes
def test_background_subtraction_of_rendered_images(example, tmp_path):
    seq = example[1]  # renders its colour images when read
    d = export_real(seq, tmp_path / "img", images=True)
    assert not (d / "silhouettes").exists() and (d / "background" / "cam00.png").is_file()
    r = load_real_sequence(d)
    assert r.meta["silhouettes"] == "background subtraction" and r.images is not None
    inter = (r.silhouettes & seq.silhouettes).sum((0, 2, 3)).double()
    union = (r.silhouettes | seq.silhouettes).sum((0, 2, 3)).double()
    assert (inter / union).min() > 0.95  # against the exact rendered masks


def test_subtract_background_is_the_colour_distance(tmp_path):
    rng = np.random.default_rng(1)
    bg = rng.integers(0, 256, (1, 20, 30, 3), dtype=np.uint8)
    frames = np.clip(bg.astype(int) + rng.integers(-60, 61, (4, 20, 30, 3)), 0, 255).astype(np.uint8)
    s = BackgroundSettings(threshold_sigma=3.0, std=0.05, kernel_size=1, min_area=0)
    got = subtract_background(frames, bg, s).numpy()
    dist = np.linalg.norm(frames / 255.0 - bg / 255.0, axis=-1)
    clear = np.abs(dist - 0.15) > 1e-5
    assert np.array_equal(got[clear], (dist > 0.15)[clear])


def test_distorted_camera_masks_are_undistorted(tmp_path):
    K = np.array([[300.0, 0, 160], [0, 300, 120], [0, 0, 1]])
    dist = np.array([-0.4, 0.1, 0.001, -0.002, 0.0])
    R, t = np.eye(3), np.array([0.0, 0.0, 4.0])
    pts = np.array([[x, y, 0.0] for x in (-1.4, 0.0, 1.4) for y in (-1.0, 0.0, 1.0)])
    raw, _ = cv2.projectPoints(pts, np.zeros(3), t, K, dist)
    mask = np.zeros((240, 320), np.uint8)
    for u, v in raw[:, 0]:
        cv2.circle(mask, (int(round(u * 16)), int(round(v * 16))), 3 * 16, 255, -1, shift=4)
    d = tmp_path / "dist"
    (d / "silhouettes" / "cam00").mkdir(parents=True)
    cv2.imwrite(str(d / "silhouettes" / "cam00" / "000000.png"), mask)
    (d / "cameras.json").write_text(json.dumps([{"K": K.tolist(), "R": R.tolist(), "t": t.tolist(),
                                                 "width": 320, "height": 240,
                                                 "dist": dist.tolist()}]))
    (d / "body.json").write_text('{"height": 1.75}')
    np.save(d / "start_pose.npy", np.zeros(31))
    r = load_real_sequence(d, fps=25.0)
    ideal = r.cameras.double().project(torch.from_numpy(pts))[0].numpy()
    n, labels, _, centroids = cv2.connectedComponentsWithStats(r.silhouettes[0, 0].numpy().astype(np.uint8))
    assert n - 1 == len(pts)
    for p in ideal:  # every blob sits where the pinhole camera projects its point
        assert np.linalg.norm(centroids[1:] - p, axis=1).min() < 0.6
    shift = np.linalg.norm(raw[:, 0] - ideal, axis=1).max()
    assert shift > 5  # the distortion was large enough to matter


# --------------------------------------------------------------------------- IMU, body, start pose
def _write_imu(d, rows, header="time_s,sensor,qw,qx,qy,qz", table=None):
    (d / "imu.csv").write_text(header + "\n" + "\n".join(",".join(map(str, r)) for r in rows) + "\n")
    if table is not None:
        (d / "imu.json").write_text(json.dumps(table))


def test_time_column_is_slerped_like_scipy(copy):
    rng = np.random.default_rng(3)
    ts = np.arange(0.0, 0.051, 0.01) + 0.003  # 100 Hz, starting 3 ms before frame 0's time
    rot = Rotation.from_rotvec(rng.normal(size=(len(ts), 3)) * 0.3)
    q = rot.as_quat()[:, [3, 0, 1, 2]]  # scipy is (x, y, z, w)
    rows = [(t, "neck", *qq) for t, qq in zip(ts, q, strict=True)]
    table = {"fps": 40.0, "sensors": {"neck": {"bone": "neck"}}, "time_offset_s": -0.003}
    _write_imu(copy, rows, table=table)
    r = load_real_sequence(copy)
    video_t = np.arange(3) / 40.0
    ref = Slerp(ts - 0.003, rot)(video_t[video_t <= ts[-1] - 0.003]).as_quat()[:, [3, 0, 1, 2]]
    got = r.imu.quats[: len(ref), 0]
    assert same_rotation(got, torch.from_numpy(ref), atol=1e-12)
    assert torch.isnan(r.imu.quats[len(ref):]).all()  # after the last sample: dropout
    assert torch.isnan(r.imu.accel).all()  # no ax, ay, az columns


def test_inertial_to_world_and_renormalisation(copy):
    q_TI = Rotation.from_euler("z", 30, degrees=True)
    q_IS = Rotation.from_rotvec([0.2, -0.1, 0.4])
    raw = 1.5 * q_IS.as_quat()[[3, 0, 1, 2]]  # not unit: renormalised with a warning
    table = {"fps": 40.0, "sensors": {"neck": "neck"},
             "inertial_to_world": q_TI.as_quat()[[3, 0, 1, 2]].tolist()}
    _write_imu(copy, [(t, "neck", *raw) for t in range(3)], header="frame,sensor,qw,qx,qy,qz",
               table=table)
    with pytest.warns(PosenetWarning, match="renormalised"):
        r = load_real_sequence(copy)
    ref = (q_TI * q_IS).as_quat()[[3, 0, 1, 2]]
    assert same_rotation(r.imu.quats[:, 0], torch.from_numpy(np.tile(ref, (3, 1))), atol=1e-12)


def test_body_json_bone_lengths(copy):
    (copy / "body.json").write_text(json.dumps({"height": 1.6, "bone_lengths": {
        "left_knee": 0.45, "right_ankle": 0.43}}))
    r = load_real_sequence(copy)
    got = r.skeleton.bone_lengths()
    base = thesis31(1.6).bone_lengths()
    names = r.skeleton.joint_names
    for j, n in enumerate(names):
        want = {"left_knee": 0.45, "right_ankle": 0.43}.get(n, float(base[j]))
        assert abs(float(got[j]) - want) < 1e-12, n


def test_start_pose_json_root_and_angles(copy):
    (copy / "start_pose.json").write_text(json.dumps({
        "root_position": [0.3, -0.2, 0.97], "root_orientation": [0.9238795325, 0, 0, 0.3826834324],
        "angles": {"left_knee_flexion": 30, "right_elbow_flexion": 45}, "units": "degrees"}))
    r = load_real_sequence(copy)
    chain = KinematicChain(r.skeleton, torch.float64)
    x = r.start_pose[None]
    assert torch.allclose(chain.joint_positions(x)[0, 0], torch.tensor([0.3, -0.2, 0.97],
                                                                      dtype=torch.float64))
    Rz = torch.from_numpy(Rotation.from_euler("z", 45, degrees=True).as_matrix())
    assert torch.allclose(chain.bone_rotations(x)[0, 0], Rz, atol=1e-9)
    dofs = r.skeleton.dof_names
    assert abs(float(x[0, 6 + dofs.index("left_knee_flexion")]) - np.radians(30)) < 1e-12
    assert abs(float(x[0, 6 + dofs.index("right_elbow_flexion")]) - np.radians(45)) < 1e-12


def test_kinds_and_sequence_folders(example, tmp_path):
    d, seq = example
    syn = seq.save(tmp_path / "all" / "syn")
    shutil.copytree(d, tmp_path / "all" / "rec")
    assert sequence_kind(syn) == "synthetic" and sequence_kind(tmp_path) is None
    assert find_sequences([tmp_path / "all"]) == [tmp_path / "all" / "rec", syn]
    assert type(load_sequence(syn)).__name__ == "SyntheticSequence"
    with pytest.raises(FormatError, match="neither a sequence"):
        find_sequences([tmp_path])


# --------------------------------------------------------------------------- malformed input
def _json(path, fn):
    """Edit a JSON file in place: ``fn`` mutates the parsed data."""
    data = json.loads(path.read_text())
    fn(data)
    path.write_text(json.dumps(data))


def _set_cam(i, **kw):
    return lambda d: _json(d / "cameras.json", lambda cams: cams[i].update(kw))


def _csv(fn):
    def edit(d):
        lines = (d / "imu.csv").read_text().splitlines()
        (d / "imu.csv").write_text("\n".join(fn(lines)) + "\n")
    return edit


def _row(k, col, value):
    """Replace column ``col`` (index) of data row ``k`` (0-based, after the header)."""
    def fn(lines):
        f = lines[k + 1].split(",")
        f[col] = value
        lines[k + 1] = ",".join(f)
        return lines
    return fn


def _rm(*names):
    def edit(d):
        for n in names:
            p = d / n
            shutil.rmtree(p) if p.is_dir() else p.unlink()
    return edit


def _write(name, text):
    return lambda d: (d / name).write_bytes(text if isinstance(text, bytes) else text.encode())


BAD_CASES = {
    "K 3x4": (_set_cam(2, K=[[300, 0, 160, 0], [0, 300, 120, 0], [0, 0, 1, 0]]), "cameras.json",
              "camera 2 field 'K' must be 3x3 (pixels), got 3x4"),
    "K lower": (_set_cam(0, K=[[300, 0, 160], [5, 300, 120], [0, 0, 1]]), "cameras.json",
                "upper triangular"),
    "R not rotation": (_set_cam(1, R=[[1, 0, 0], [0, 2, 0], [0, 0, 1]]), "cameras.json", "rotation"),
    "t 2": (_set_cam(0, t=[0, 1]), "cameras.json", "field 't' must be 3 numbers (metres)"),
    "t nan": (_set_cam(0, t=[0, float("nan"), 1]), "cameras.json", "NaN"),
    "width": (_set_cam(3, width=-320), "cameras.json", "camera 3 field 'width' must be a positive"),
    "missing R": (lambda d: _json(d / "cameras.json", lambda c: c[0].pop("R")), "cameras.json",
                  "missing field(s) 'R'"),
    "unknown field": (_set_cam(0, focal=3), "cameras.json", "unknown field"),
    "dist 3": (_set_cam(0, dist=[0.1, 0, 0]), "cameras.json", "distortion coefficients"),
    "names": (_set_cam(0, name="../x"), "cameras.json", "plain folder name"),
    "not a list": (_write("cameras.json", '{"K": 1}'), "cameras.json", "non-empty JSON list"),
    "bad json": (_write("cameras.json", "[{"), "cameras.json", "not valid JSON"),
    "size differs": (_set_cam(1, width=640, height=480), "cameras.json", "same image size"),
    "mask folder": (_rm("silhouettes/cam05"), "cam05", "missing frame folder"),
    "mask count": (_rm("silhouettes/cam02/000001.png"), "silhouettes", "different numbers of frames"),
    "mask size": (lambda d: cv2.imwrite(str(d / "silhouettes/cam01/000000.png"),
                                        np.zeros((10, 10), np.uint8)), "000000.png", "320x240"),
    "mask garbage": (_write("silhouettes/cam00/000002.png", b"not a png"), "000002.png", "unreadable"),
    "no frames": (_rm("silhouettes"), "copy", "no silhouettes"),
    "imu bone": (lambda d: _json(d / "imu.json", lambda t: t["sensors"].update(
        neck={"bone": "tail"})), "imu.json", "unknown bone 'tail'"),
    "imu role": (lambda d: _json(d / "imu.json", lambda t: t["sensors"].update(
        neck={"bone": "neck", "role": "spare"})), "imu.json", "'role' must be one of"),
    "imu fps": (lambda d: _json(d / "imu.json", lambda t: t.pop("fps")), "imu.json",
                "missing field 'fps'"),
    "imu no tracking": (lambda d: _json(d / "imu.json", lambda t: [
        s.update(role="validation") for s in t["sensors"].values()]), "imu.json", "role 'tracking'"),
    "imu q_TI": (lambda d: _json(d / "imu.json", lambda t: t.update(inertial_to_world=[0, 0, 0, 0])),
                 "imu.json", "zero-length"),
    "imu.json missing": (_rm("imu.json"), "imu.json", "missing file"),
    "csv column": (_csv(lambda ls: [ls[0].replace("qz", "q4")] + ls[1:]), "imu.csv",
                   "missing column(s) ['qz']"),
    "csv number": (_csv(_row(3, 2, "abc")), "imu.csv", "line 5: column 'qw': expected a number"),
    "csv zero q": (_csv(lambda ls: _row(2, 5, "0")(_row(2, 4, "0")(_row(2, 3, "0")(
        _row(2, 2, "0")(ls))))), "imu.csv", "line 4: sensor"),
    "csv nan q": (_csv(_row(1, 3, "nan")), "imu.csv", "line 3: sensor"),
    "csv sensor": (_csv(_row(0, 1, "spleen")), "imu.csv", "line 2: unknown sensor 'spleen'"),
    "csv duplicate": (_csv(lambda ls: ls + [ls[1]]), "imu.csv", "second sample for frame 0"),
    "csv frame past": (_csv(_row(6, 0, "3")), "imu.csv", "past the video's last frame 2"),
    "csv frame negative": (_csv(_row(6, 0, "-1")), "imu.csv", ">= 0"),
    "csv fields": (_csv(lambda ls: ls + ["1,neck,1,0,0"]), "imu.csv", "expected 9 fields"),
    "csv both clocks": (_csv(lambda ls: [ls[0].replace("ax", "time_s")] + ls[1:]), "imu.csv",
                        "exactly one of the columns"),
    "csv frame 0 lost": (_csv(lambda ls: [ls[0]] + ls[2:]), "imu.csv", "no sample at video frame 0"),
    "csv empty": (_write("imu.csv", ""), "imu.csv", "empty file"),
    "two start poses": (lambda d: np.save(d / "start_pose.npy", np.zeros(31)), "start_pose.npy",
                        "more than one start pose"),
    "pose length": (_write("start_pose.json", '{"pose": [0, 0, 0]}'), "start_pose.json",
                    "31 numbers"),
    "pose limits": (lambda d: _json(d / "start_pose.json", lambda p: p["pose"].__setitem__(
        6 + thesis31().dof_names.index("left_knee_flexion"), -1.0)), "start_pose.json",
        "'left_knee_flexion' = -1 rad is outside its limits"),
    "pose dof": (_write("start_pose.json", '{"root_position": [0, 0, 1], "root_orientation": '
                                           '[1, 0, 0, 0], "angles": {"tail_wag": 1}}'),
                 "start_pose.json", "unknown DoF 'tail_wag'"),
    "pose npy shape": (lambda d: (d / "start_pose.json").unlink() or np.save(
        d / "start_pose.npy", np.zeros(30)), "start_pose.npy", "(31,) pose vector"),
    "pose bvh": (lambda d: (d / "start_pose.json").unlink() or (d / "start_pose.bvh").write_text(
        "HIERARCHY\nROOT"), "start_pose.bvh", ""),
    "body joint": (_write("body.json", '{"bone_lengths": {"tail": 0.3}}'), "body.json",
                   "'tail' is not a non-root thesis31 joint"),
    "body rest": (_write("body.json", '{"rest_positions": [[0, 0, 0]]}'), "body.json", "(30, 3)"),
    "body height": (_write("body.json", '{"height": 175}'), "body.json", "metres"),
}


@pytest.mark.parametrize("case", sorted(BAD_CASES))
def test_malformed_input_names_the_file(copy, case):
    edit, name, fragment = BAD_CASES[case]
    edit(copy)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", PosenetWarning)
        with pytest.raises(FormatError) as e:
            load_real_sequence(copy)
    assert name in str(e.value) and fragment in str(e.value)


def test_opencv_file_options_and_errors(outdoor, tmp_path):
    d = export_real(outdoor, tmp_path / "cv", calibration="opencv")
    f = d / "calibration" / "cam01.yml"
    fs = cv2.FileStorage(str(f), cv2.FILE_STORAGE_WRITE)  # no image size, Rodrigues R, T in mm
    fs.write("camera_matrix", outdoor.cameras.K[1].double().numpy())
    fs.write("R", cv2.Rodrigues(outdoor.cameras.R[1].double().numpy())[0])
    fs.write("T", outdoor.cameras.t[1].double().numpy().reshape(3, 1) * 1000)
    fs.write("units", "mm")
    fs.release()
    r = load_real_sequence(d)
    assert r.cameras.widths[1] == 320 and r.cameras.heights[1] == 240  # from the frames
    for k in ("K", "R", "t"):
        assert torch.allclose(getattr(r.cameras, k)[1].double(), getattr(outdoor.cameras, k)[1].double(),
                              atol=1e-6)
    assert r.distortion[1] is None
    f.write_text(f.read_text().replace("camera_matrix", "camera_matrx"))
    with pytest.raises(FormatError, match=r"cam01\.yml: missing field 'camera_matrix'"):
        load_real_sequence(d)
    f.write_text("%YAML:1.0\n---\nR: [1, 2\n")
    with pytest.raises(FormatError, match=r"cam01\.yml"):
        load_real_sequence(d)


def test_no_imu_needs_fps(copy):
    _rm("imu.json", "imu.csv")(copy)
    with pytest.raises(ConfigError, match="fps"):
        load_real_sequence(copy)
    r = load_real_sequence(copy, fps=25.0)
    assert r.imu is None and r.rig is None and r.fps == 25.0


def test_start_pose_is_optional(example, tmp_path):
    """Without start_pose.* the recording loads with no start pose (track then searches for one)."""
    import shutil

    d, seq = example
    rec = tmp_path / "no_start"
    shutil.copytree(d, rec)
    (rec / "start_pose.json").unlink()
    r = load_real_sequence(rec)
    assert r.start_pose is None and r.meta["start_pose"] == "none"
    assert load_real_sequence(d).meta["start_pose"] == "exact"  # export_real marks the v1 truth

