"""Camera calibration files (posenet_hybrid.data.real_cameras): cameras.json and OpenCV FileStorage
round trips checked with cv2.FileStorage itself, projection against cv2.projectPoints, the
undistortion maps against cv2.projectPoints / cv2.undistortPoints, and malformed fields."""

import json

import cv2
import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from posenet_hybrid.data.real_cameras import (
    CALIBRATION_DIR,
    DIST_LENGTHS,
    CameraCalibration,
    read_calibration,
    read_cameras_json,
    read_opencv_calibration,
    undistort_maps,
    write_cameras_json,
    write_opencv_calibration,
)
from posenet_hybrid.errors import FormatError
from posenet_hybrid.geometry.camera import CameraRig, PinholeCamera

W, H = 320, 240


def random_cameras(n=3, seed=0, skew=0.0):
    """``n`` (K, R, t) float64 numpy triples of cameras ~4 m from the origin (OpenCV's camera
    model has no skew: ``skew`` only where no OpenCV projection is compared)."""
    g = np.random.default_rng(seed)
    out = []
    for i in range(n):
        K = np.array([[g.uniform(250, 400), skew * g.uniform(-1, 1), g.uniform(150, 170)],
                      [0, g.uniform(250, 400), g.uniform(110, 130)], [0, 0, 1]])
        R = Rotation.random(random_state=seed * 10 + i).as_matrix()
        t = np.array([g.normal() * 0.2, g.normal() * 0.2, 4.0 + g.uniform()])
        out.append((K, R, t))
    return out


def rig_of(cams):
    return CameraRig.from_cameras([PinholeCamera(torch.from_numpy(K), torch.from_numpy(R),
                                                 torch.from_numpy(t), W, H) for K, R, t in cams])


def f32(a):
    return np.asarray(a, np.float32).astype(np.float64)


def cam_entry(K, R, t, **kw):
    return {"K": np.asarray(K).tolist(), "R": np.asarray(R).tolist(), "t": np.asarray(t).tolist(),
            "width": W, "height": H, **kw}


# --------------------------------------------------------------------------- cameras.json
def test_cameras_json_round_trip_and_projection_like_opencv(tmp_path):
    cams = random_cameras(3)
    dist = [None, np.array([-0.2, 0.05, 0.001, -0.002, 0.01]), np.zeros(5)]
    p = write_cameras_json(tmp_path / "cameras.json", rig_of(cams), ["front", "left", "top"], dist)
    raw = json.loads(p.read_text())
    assert [e["name"] for e in raw] == ["front", "left", "top"]
    assert "dist" not in raw[0] and raw[1]["dist"] == dist[1].tolist()
    c = read_cameras_json(p)
    assert isinstance(c, CameraCalibration) and c.source == p
    assert c.names == ("front", "left", "top")
    assert c.rig.K.dtype == torch.float32 and c.rig.K.shape == (3, 3, 3) and c.rig.t.shape == (3, 3)
    assert list(c.rig.widths) == [W] * 3 and list(c.rig.heights) == [H] * 3
    for i, (K, R, t) in enumerate(cams):
        np.testing.assert_array_equal(c.rig.K[i].double().numpy(), f32(K))
        np.testing.assert_array_equal(c.rig.R[i].double().numpy(), f32(R))
        np.testing.assert_array_equal(c.rig.t[i].double().numpy(), f32(t))
    assert c.dist[0] is None and c.dist[2] is None  # all zeros: no distortion
    assert c.dist[1].dtype == np.float64 and np.array_equal(c.dist[1], dist[1])
    assert c.distorted
    # projection of the loaded cameras is OpenCV's (no distortion)
    pts = np.random.default_rng(1).uniform(-0.6, 0.6, (40, 3))
    uv = c.rig.double().project(torch.from_numpy(pts)).numpy()
    for i in range(3):
        K, R, t = (c.rig.K[i].double().numpy(), c.rig.R[i].double().numpy(), c.rig.t[i].double().numpy())
        ref, _ = cv2.projectPoints(pts, cv2.Rodrigues(R)[0], t, K, np.zeros(5))
        np.testing.assert_allclose(uv[i], ref[:, 0], atol=1e-6)


def test_cameras_json_defaults_and_dist_layouts(tmp_path):
    K, R, t = random_cameras(1, seed=3)[0]
    entries = [cam_entry(K, R, t)]
    for n in DIST_LENGTHS:  # every OpenCV length, flat, as a row and as a column
        d = np.linspace(0.01, 0.02, n)
        entries += [cam_entry(K, R, t, dist=d.tolist()), cam_entry(K, R, t, dist=[d.tolist()]),
                    cam_entry(K, R, t, dist=d[:, None].tolist())]
    entries.append(cam_entry(K, R, [[t[0]], [t[1]], [t[2]]]))  # t as a column
    p = tmp_path / "cameras.json"
    p.write_text(json.dumps(entries))
    c = read_cameras_json(p)
    assert c.names == tuple(f"cam{i:02d}" for i in range(len(entries)))
    assert c.dist[0] is None and c.dist[-1] is None
    for k, n in enumerate(DIST_LENGTHS):
        for j in range(3):
            d = c.dist[1 + 3 * k + j]
            assert d.shape == (n,) and np.allclose(d, np.linspace(0.01, 0.02, n))
    np.testing.assert_array_equal(c.rig.t[-1].double().numpy(), f32(t))
    assert not read_cameras_json(write_cameras_json(tmp_path / "b.json", rig_of([(K, R, t)]))).distorted


def _edit(i, **kw):
    K, R, t = random_cameras(1, seed=5)[0]

    def make():
        e = [cam_entry(K, R, t), cam_entry(K, R, t, name="b")]
        for k, v in kw.items():
            if v is _DROP:
                e[i].pop(k)
            else:
                e[i][k] = v
        return e
    return make


_DROP = object()
JSON_CASES = {
    "not a list": (lambda: {"K": 1}, "non-empty JSON list"),
    "empty": (lambda: [], "non-empty JSON list"),
    "entry not object": (lambda: [3], "camera 0 must be an object"),
    "missing K": (_edit(1, K=_DROP), "camera 1 is missing field(s) 'K'"),
    "missing size": (_edit(0, width=_DROP, height=_DROP), "'width', 'height'"),
    "unknown": (_edit(0, fov=60), "camera 0 has unknown field(s) ['fov']"),
    "K 2x2": (_edit(1, K=[[1, 0], [0, 1]]), "camera 1 field 'K' must be 3x3 (pixels), got 2x2"),
    "K text": (_edit(0, K="eye"), "camera 0 field 'K' must be 3x3"),
    "K ragged": (_edit(0, K=[[1, 0, 0], [0, 1], [0, 0, 1]]), "camera 0 field 'K'"),
    "K nan": (_edit(0, K=[[300, 0, 160], [0, float("nan"), 120], [0, 0, 1]]), "'K' has NaN"),
    "K lower": (_edit(0, K=[[300, 0, 160], [9, 300, 120], [0, 0, 1]]),
                "camera 0: K must be upper triangular"),
    "R shape": (_edit(1, R=[1, 0, 0]), "camera 1 field 'R' must be a 3x3 rotation, got 3"),
    "R scaled": (_edit(0, R=(2 * np.eye(3)).tolist()), "camera 0: R must be a rotation matrix"),
    "R reflection": (_edit(0, R=np.diag([1.0, 1.0, -1.0]).tolist()),
                     "camera 0: R must be a rotation matrix"),
    "t 4": (_edit(0, t=[0, 0, 4, 1]), "field 't' must be 3 numbers (metres)"),
    "t inf": (_edit(1, t=[0, float("inf"), 4]), "camera 1 field 't' has NaN or infinite"),
    "width text": (_edit(0, width="320"), "camera 0 field 'width' must be a positive integer"),
    "width bool": (_edit(0, width=True), "field 'width' must be a positive integer"),
    "height zero": (_edit(1, height=0), "camera 1 field 'height' must be a positive integer"),
    "height fraction": (_edit(1, height=240.5), "field 'height' must be a positive integer"),
    "dist 6": (_edit(0, dist=[0.1] * 6), "camera 0 field 'dist' must be a list of 4, 5, 8, 12, 14"),
    "dist nan": (_edit(0, dist=[0.1, float("nan"), 0, 0]), "field 'dist' has NaN"),
    "name slash": (_edit(0, name="a/b"), "camera 0 field 'name' must be a plain folder name"),
    "name dots": (_edit(1, name=".."), "camera 1 field 'name'"),
    "name empty": (_edit(1, name=""), "camera 1 field 'name'"),
    "name number": (_edit(1, name=7), "camera 1 field 'name'"),
    "name repeated": (_edit(0, name="b"), "camera names must be unique, repeated: ['b']"),
}


@pytest.mark.parametrize("case", sorted(JSON_CASES))
def test_malformed_cameras_json_names_file_camera_and_field(tmp_path, case):
    make, fragment = JSON_CASES[case]
    p = tmp_path / "cameras.json"
    p.write_text(json.dumps(make()))
    with pytest.raises(FormatError) as e:
        read_cameras_json(p)
    assert e.value.path == p and str(p) in str(e.value) and fragment in str(e.value)


def test_unreadable_cameras_json(tmp_path):
    with pytest.raises(FormatError, match="missing file"):
        read_cameras_json(tmp_path / "cameras.json")
    (tmp_path / "cameras.json").write_text("[{")
    with pytest.raises(FormatError, match="not valid JSON"):
        read_cameras_json(tmp_path / "cameras.json")


# --------------------------------------------------------------------------- OpenCV files
def test_opencv_files_written_are_read_by_cv2_filestorage(tmp_path):
    cams = random_cameras(2, seed=1, skew=1.0)
    rig = rig_of(cams)
    dist = [np.array([0.1, -0.02, 0.0, 0.001]), None]
    folder = write_opencv_calibration(tmp_path / "calib", rig, ["a", "b"], dist)
    assert sorted(p.name for p in folder.iterdir()) == ["a.yml", "b.yml"]
    for i, name in enumerate("ab"):
        fs = cv2.FileStorage(str(folder / f"{name}.yml"), cv2.FILE_STORAGE_READ)
        assert fs.isOpened()
        np.testing.assert_array_equal(fs.getNode("camera_matrix").mat(), rig.K[i].double().numpy())
        np.testing.assert_array_equal(fs.getNode("R").mat(), rig.R[i].double().numpy())
        np.testing.assert_array_equal(fs.getNode("T").mat(), rig.t[i].double().numpy().reshape(3, 1))
        d = fs.getNode("distortion_coefficients").mat()
        assert d.shape == (1, 4 if i == 0 else 5)
        np.testing.assert_array_equal(d[0], dist[0] if i == 0 else np.zeros(5))
        assert fs.getNode("image_width").real() == W and fs.getNode("image_height").real() == H
        assert fs.getNode("units").string() == "m"
        fs.release()
    c = read_opencv_calibration(folder)
    assert c.names == ("a", "b") and c.source == folder
    for k in ("K", "R", "t"):  # the loaded rig is float32, like the synthetic loader's
        assert torch.equal(getattr(c.rig, k), getattr(rig, k).float())
    assert np.array_equal(c.dist[0], dist[0]) and c.dist[1] is None


def _cv_write(path, **nodes):
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    for k, v in nodes.items():
        fs.write(k, v)
    fs.release()
    return path


@pytest.mark.parametrize("suffix", [".yml", ".yaml", ".xml"])
def test_files_written_by_opencv_aliases_rodrigues_and_units(tmp_path, suffix):
    (K, R, t), (K2, R2, t2) = random_cameras(2, seed=2)
    folder = tmp_path / CALIBRATION_DIR
    folder.mkdir()
    # camera "c1": Rodrigues rvec, tvec in millimetres, OpenCV's cameraMatrix/distCoeffs names
    _cv_write(folder / f"c1{suffix}", cameraMatrix=K, distCoeffs=np.array([[0.1], [0.0], [0.0], [0.0],
                                                                           [0.02]]),
              rvec=cv2.Rodrigues(R)[0], tvec=(t * 1000).reshape(3, 1), units="mm")
    # camera "c0": R as 3x3, T in cm, no image size (taken from ``sizes``)
    _cv_write(folder / f"c0{suffix}", camera_matrix=K2, R=R2, T=(t2 * 100).reshape(1, 3), units="cm")
    (folder / "notes.txt").write_text("ignored")
    c = read_opencv_calibration(folder, sizes={"c0": (W, H), "c1": (W, H)})
    assert c.names == ("c0", "c1")  # sorted by name
    np.testing.assert_allclose(c.rig.t[1].double().numpy(), t, atol=1e-6)
    np.testing.assert_allclose(c.rig.t[0].double().numpy(), t2, atol=1e-6)
    np.testing.assert_allclose(c.rig.R[1].double().numpy(), R, atol=1e-6)
    np.testing.assert_allclose(c.rig.K[0].double().numpy(), K2, atol=1e-4)
    np.testing.assert_allclose(c.dist[1], [0.1, 0, 0, 0, 0.02])
    assert c.dist[0] is None and c.rig.widths[0] == W and c.rig.heights[0] == H
    # read_calibration takes the folder when there is no cameras.json, else cameras.json
    assert read_calibration(tmp_path, {"c0": (W, H), "c1": (W, H)}).names == ("c0", "c1")
    write_cameras_json(tmp_path / "cameras.json", rig_of([(K, R, t)]), ["only"])
    assert read_calibration(tmp_path).names == ("only",)


OPENCV_CASES = {
    "no K": (lambda K, R, t: {"R": R, "T": t}, "missing field 'camera_matrix'"),
    "no R": (lambda K, R, t: {"camera_matrix": K, "T": t}, "missing field 'R'"),
    "no T": (lambda K, R, t: {"camera_matrix": K, "R": R}, "missing field 'T'"),
    "K text": (lambda K, R, t: {"camera_matrix": "K", "R": R, "T": t},
               "'camera_matrix' must be an OpenCV matrix"),
    "R 2x2": (lambda K, R, t: {"camera_matrix": K, "R": np.eye(2), "T": t}, "field 'R'"),
    "T 4": (lambda K, R, t: {"camera_matrix": K, "R": R, "T": np.zeros((4, 1))}, "field 'T' must be 3x1"),
    "T nan": (lambda K, R, t: {"camera_matrix": K, "R": R, "T": np.array([[0.0], [np.nan], [4]])},
              "field 'T' has NaN"),
    "units": (lambda K, R, t: {"camera_matrix": K, "R": R, "T": t, "units": "inch"},
              "field 'units' must be one of ['cm', 'm', 'mm'], got 'inch'"),
    "width text": (lambda K, R, t: {"camera_matrix": K, "R": R, "T": t, "image_width": "wide",
                                    "image_height": H}, "field 'image_width' must be an integer"),
    "width negative": (lambda K, R, t: {"camera_matrix": K, "R": R, "T": t, "image_width": -W,
                                        "image_height": H}, "field 'image_width' must be a positive"),
    "height fraction": (lambda K, R, t: {"camera_matrix": K, "R": R, "T": t, "image_width": W,
                                         "image_height": 240.5}, "field 'image_height' must be a positive"),
    "one size": (lambda K, R, t: {"camera_matrix": K, "R": R, "T": t, "image_width": W},
                 "give both 'image_width' and 'image_height'"),
    "no size": (lambda K, R, t: {"camera_matrix": K, "R": R, "T": t}, "no frames to take the size"),
    "dist 7": (lambda K, R, t: {"camera_matrix": K, "R": R, "T": t, "image_width": W,
                                "image_height": H, "distortion_coefficients": np.zeros((1, 7))},
               "'dist' must be a list of 4, 5, 8, 12, 14"),
    "R not rotation": (lambda K, R, t: {"camera_matrix": K, "R": 2 * R, "T": t, "image_width": W,
                                        "image_height": H}, "calibration: R must be a rotation matrix"),
}


@pytest.mark.parametrize("case", sorted(OPENCV_CASES))
def test_malformed_opencv_file_names_the_file_and_field(tmp_path, case):
    make, fragment = OPENCV_CASES[case]
    K, R, t = random_cameras(1, seed=4)[0]
    folder = tmp_path / "calibration"
    folder.mkdir()
    nodes = make(K, R, t.reshape(3, 1))
    if "size" not in case and "width" not in case and "height" not in case:
        nodes = {**nodes, "image_width": W, "image_height": H}  # so that the field itself is checked
    f = _cv_write(folder / "cam00.yml", **nodes)
    with pytest.raises(FormatError) as e:
        read_opencv_calibration(folder)
    assert e.value.path == f and fragment in str(e.value)


def test_opencv_folder_errors(tmp_path):
    with pytest.raises(FormatError, match="missing calibration folder"):
        read_opencv_calibration(tmp_path / "calibration")
    (tmp_path / "calibration").mkdir()
    (tmp_path / "calibration" / "readme.txt").write_text("x")
    with pytest.raises(FormatError, match="holds no OpenCV calibration file"):
        read_opencv_calibration(tmp_path / "calibration")
    f = tmp_path / "calibration" / "cam0.yml"
    f.write_text("%YAML:1.0\n---\nR: [1, 2\n")
    with pytest.raises(FormatError) as e:
        read_opencv_calibration(tmp_path / "calibration")
    assert e.value.path == f and "not a readable OpenCV FileStorage file" in str(e.value)
    with pytest.raises(FormatError, match="no camera calibration: expected cameras.json"):
        read_calibration(tmp_path / "nothing_here")


# --------------------------------------------------------------------------- undistortion
@pytest.mark.parametrize("dist", [[-0.35, 0.12, 0.001, -0.002, -0.02],
                                  [0.1, -0.05, 0.0, 0.0, 0.0, 0.01, 0.0, 0.002]])
def test_undistort_maps_sample_where_opencv_distorts_the_pinhole_ray(dist):
    K = np.array([[310.0, 0.0, 158.0], [0.0, 305.0, 123.0], [0.0, 0.0, 1.0]])
    dist = np.asarray(dist)
    mx, my = undistort_maps(K, dist, (W, H))
    assert mx.shape == my.shape == (H, W) and mx.dtype == my.dtype == np.float32
    v, u = np.mgrid[0:H:17, 0:W:23]
    uv = np.stack([u.ravel(), v.ravel()], 1).astype(np.float64)
    # the ray of undistorted pixel (u, v) through the pinhole K, then OpenCV's distortion model
    rays = np.c_[(uv - K[:2, 2]) / [K[0, 0], K[1, 1]], np.ones(len(uv))]
    ref, _ = cv2.projectPoints(rays, np.zeros(3), np.zeros(3), K, dist)
    got = np.stack([mx[v.ravel(), u.ravel()], my[v.ravel(), u.ravel()]], 1)
    np.testing.assert_allclose(got, ref[:, 0], atol=2e-3)  # float32 maps
    # and undistorting the sampled raw positions returns the pixels
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-12)
    back = cv2.undistortPointsIter(got.reshape(-1, 1, 2).astype(np.float64), K, dist, None, K,
                                   crit)[:, 0]
    np.testing.assert_allclose(back, uv, atol=5e-3)
    assert np.abs(got - uv).max() > 2  # the distortion is large enough to matter


def test_undistort_maps_without_distortion_are_the_identity():
    K = np.array([[300.0, 0.0, 160.0], [0.0, 300.0, 120.0], [0.0, 0.0, 1.0]])
    mx, my = undistort_maps(K, np.zeros(5), (W, H))
    v, u = np.mgrid[0:H, 0:W]
    np.testing.assert_allclose(mx, u, atol=1e-3)
    np.testing.assert_allclose(my, v, atol=1e-3)
