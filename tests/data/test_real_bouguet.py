"""Calibration files of the Caltech/Bouguet camera calibration toolbox (posenet_hybrid.data.real_bouguet):
the Matlab syntax, K/R/t/dist of a known camera, projections against cv2.projectPoints and the
toolbox's own model (skew alpha_c), units, and errors naming file, camera and field."""

import cv2
import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from posenet_hybrid.data.real import load_real_sequence
from posenet_hybrid.data.real_bouguet import parse_matlab, write_bouguet_file
from posenet_hybrid.data.real_cameras import (
    read_opencv_calibration,
    undistort_maps,
    write_opencv_calibration,
)
from posenet_hybrid.errors import FormatError

W, H = 640, 480
HEADER = """% Intrinsic and Extrinsic Camera Parameters
%
% This script file can be directly executed under Matlab to recover the camera intrinsic and
% extrinsic parameters.
% IMPORTANT: This file contains neither the structure of the calibration objects nor the image
% coordinates of the calibration points.
% For more information regarding the calibration model visit http://www.vision.caltech.edu/bouguetj/calib_doc/

"""


def known_camera(seed=0, alpha=0.0):
    g = np.random.default_rng(seed)
    fx, fy = g.uniform(500, 700), g.uniform(500, 700)
    K = np.array([[fx, alpha * fx, g.uniform(300, 340)], [0, fy, g.uniform(220, 260)], [0, 0, 1]])
    R = Rotation.random(random_state=seed).as_matrix()
    t_mm = np.array([g.normal() * 200, g.normal() * 200, 3000 + g.uniform() * 1000])
    kc = np.array([-0.25, 0.12, 0.0008, -0.0005, -0.02]) * g.uniform(0.5, 1.5)
    return K, R, t_mm, kc


def num(v):
    return f"{v:.17g}"


def toolbox_text(K, R, t_mm, kc, layout="rows", size=True, extra=""):
    """A Calib_Results.m as the toolbox writes it, plus the Comp. Extrinsic result pasted in."""
    fx, fy, cx, cy, alpha = K[0, 0], K[1, 1], K[0, 2], K[1, 2], K[0, 1] / K[0, 0]
    if layout == "rows":
        Rt = "Rc_ext = [ " + " ;\n           ".join(" ".join(num(v) for v in r) for r in R) + " ];"
    elif layout == "newlines":
        Rt = "Rc_ext = [ " + "\n           ".join(" ".join(num(v) for v in r) for r in R) + " ];"
    elif layout == "commas":
        Rt = "Rc_ext = [" + "; ".join(", ".join(num(v) for v in r) for r in R) + "];"
    elif layout == "continuation":
        Rt = "Rc_ext = [ " + " ; ...  next row\n    ".join(" ".join(num(v) for v in r) for r in R) + " ];"
    elif layout == "transposed":
        Rt = "Rc_ext = [ " + " ; ".join(" ".join(num(v) for v in r) for r in R.T) + " ]';"
    else:
        raise ValueError(layout)
    size_lines = f"%-- Image size:\nnx = {W};\nny = {H};\n\n" if size else ""
    return (HEADER + f"""
%-- Focal length:
fc = [ {num(fx)} ; {num(fy)} ];

%-- Principal point:
cc = [ {num(cx)} ; {num(cy)} ];

%-- Skew coefficient:
alpha_c = {num(alpha)};

%-- Distortion coefficients:
kc = [ {' ; '.join(num(v) for v in kc)} ];

%-- Focal length uncertainty:
fc_error = [ 0.3412 ; 0.3571 ];

%-- Principal point uncertainty:
cc_error = [ 0.6214 ; 0.5839 ];

%-- Skew coefficient uncertainty:
alpha_c_error = 0.000000000000000;

%-- Distortion coefficients uncertainty:
kc_error = [ 0.0022 ; 0.0087 ; 0.0003 ; 0.0003 ; 0.0000 ];

{size_lines}%-- Various other variables (may be ignored if you do not use the Matlab Calibration Toolbox):
%-- Those variables are used to control which intrinsic parameters should be optimized

n_ima = 2;\t\t\t\t\t\t% Number of calibration images
est_fc = [ 1 ; 1 ];\t\t\t\t\t% Estimation indicator of the two focal variables
est_aspect_ratio = 1;\t\t\t\t% Estimation indicator of the aspect ratio fc(2)/fc(1)
center_optim = 1;\t\t\t\t\t% Estimation indicator of the principal point
est_alpha = 0;\t\t\t\t\t\t% Estimation indicator of the skew coefficient
est_dist = [ 1 ; 1 ; 1 ; 1 ; 0 ];\t% Estimation indicator of the distortion coefficients


%-- Extrinsic parameters:
%-- The rotation (omc_kk) and the translation (Tc_kk) vectors for every calibration image

%-- Image #1:
omc_1 = [ 2.123849e+00 ; 2.160530e+00 ; -1.218240e-01 ];
Tc_1  = [ -1.012430e+02 ; -7.923121e+01 ; 4.783241e+02 ];
omc_error_1 = [ 3.091e-03 ; 3.216e-03 ; 6.387e-03 ];
Tc_error_1  = [ 2.1e-01 ; 1.9e-01 ; 2.2e-01 ];

%-- Image #2:
omc_2 = [ NaN ; NaN ; NaN ];
Tc_2  = [ NaN ; NaN ; NaN ];
KK = [fc(1) alpha_c*fc(1) cc(1);0 fc(2) cc(2) ; 0 0 1];

%-- Comp. Extrinsic on the image of the world frame (grid in mm):
Tc_ext = [ {' ; '.join(num(v) for v in t_mm)} ];
{Rt}
""" + extra)


def toolbox_project(K, R, t, kc, P):
    """The toolbox's project_points2 model, written out: pixels of world points ``P (N, 3)``."""
    pc = P @ R.T + t
    x, y = pc[:, 0] / pc[:, 2], pc[:, 1] / pc[:, 2]
    k1, k2, p1, p2, k3 = kc
    r2 = x * x + y * y
    radial = 1 + k1 * r2 + k2 * r2 ** 2 + k3 * r2 ** 3
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    alpha = K[0, 1] / K[0, 0]
    return np.stack([K[0, 0] * (xd + alpha * yd) + K[0, 2], K[1, 1] * yd + K[1, 2]], 1)


def points_in_view(K, R, t, n=200, seed=1):
    """World points that project inside the image (with a margin), 2-6 m in front of the camera."""
    g = np.random.default_rng(seed)
    uv = np.c_[g.uniform(60, W - 60, n), g.uniform(60, H - 60, n)]
    z = g.uniform(2.0, 6.0, n)
    pc = np.c_[(uv - K[:2, 2]) / [K[0, 0], K[1, 1]] * z[:, None], z]
    return (pc - t) @ R  # R^T (p_c - t)


@pytest.mark.parametrize("layout", ["rows", "newlines", "commas", "continuation", "transposed"])
@pytest.mark.parametrize("prefix", ["", "Calib_Results_"])
def test_known_camera_is_read_exactly_and_projects_like_opencv(tmp_path, layout, prefix):
    K, R, t_mm, kc = known_camera(seed=3)
    (tmp_path / "calibration").mkdir()
    (tmp_path / "calibration" / f"{prefix}camA.m").write_text(toolbox_text(K, R, t_mm, kc, layout))
    calib = read_opencv_calibration(tmp_path / "calibration")
    assert calib.names == ("camA",)
    rig = calib.rig.double()
    np.testing.assert_allclose(rig.K[0].numpy(), K, rtol=1e-6)          # float32 rig
    np.testing.assert_allclose(rig.R[0].numpy(), R, atol=1e-6)
    np.testing.assert_allclose(rig.t[0].numpy(), t_mm / 1000.0, rtol=1e-6)  # mm -> m
    np.testing.assert_allclose(calib.dist[0], kc, rtol=1e-15)           # OpenCV order: the same
    assert rig.widths[0] == W and rig.heights[0] == H                   # nx, ny
    # the raw pixel of a world point: cv2.projectPoints with the same parameters ...
    P = points_in_view(K, R, t_mm / 1000.0)
    ref = cv2.projectPoints(P, cv2.Rodrigues(R)[0], t_mm / 1000.0, K, kc)[0][:, 0]
    np.testing.assert_allclose(toolbox_project(K, R, t_mm / 1000.0, kc, P), ref, atol=1e-6)
    # ... is where the undistorted frame (the pinhole camera read) samples the raw frame
    uv = rig.project_with_depth(torch.from_numpy(P))[0][0].numpy()
    no_dist = cv2.projectPoints(P, cv2.Rodrigues(R)[0], t_mm / 1000.0, K, np.zeros(5))[0][:, 0]
    np.testing.assert_allclose(uv, no_dist, atol=2e-3)
    m1, m2 = undistort_maps(rig.K[0].numpy(), calib.dist[0], (W, H))
    ui, vi = np.round(uv).astype(int).T
    # sample the maps at the nearest pixel; move the reference there with the distortion Jacobian
    d = np.c_[ui, vi] - uv
    eps = 1e-3
    ray = lambda q: np.c_[(q - K[:2, 2]) / [K[0, 0], K[1, 1]], np.ones(len(q))]
    base = cv2.projectPoints(ray(uv), np.zeros(3), np.zeros(3), K, kc)[0][:, 0]
    du = cv2.projectPoints(ray(uv + [eps, 0]), np.zeros(3), np.zeros(3), K, kc)[0][:, 0] - base
    dv = cv2.projectPoints(ray(uv + [0, eps]), np.zeros(3), np.zeros(3), K, kc)[0][:, 0] - base
    want = ref + (du * d[:, :1] + dv * d[:, 1:]) / eps
    got = np.c_[m1[vi, ui], m2[vi, ui]]
    np.testing.assert_allclose(got, want, atol=5e-3)


def test_skew_alpha_c_is_k01_and_undistortion_follows_the_toolbox_model(tmp_path):
    K, R, t_mm, kc = known_camera(seed=5, alpha=0.004)
    (tmp_path / "calibration").mkdir()
    (tmp_path / "calibration" / "cam.m").write_text(toolbox_text(K, R, t_mm, kc))
    calib = read_opencv_calibration(tmp_path / "calibration")
    Kr = calib.rig.K[0].double().numpy()
    assert Kr[0, 1] == pytest.approx(0.004 * K[0, 0], rel=1e-6)
    # OpenCV drops the skew of a distorting camera; the toolbox keeps it: u = fx (x_d + a y_d) + cx
    P = points_in_view(K, R, t_mm / 1000.0, seed=2)
    want = toolbox_project(K, R, t_mm / 1000.0, kc, P)
    K0 = K.copy()
    K0[0, 1] = 0
    cv = cv2.projectPoints(P, cv2.Rodrigues(R)[0], t_mm / 1000.0, K0, kc)[0][:, 0]
    cv[:, 0] += K[0, 1] * (cv[:, 1] - K[1, 2]) / K[1, 1]  # the skew term, added to OpenCV's
    np.testing.assert_allclose(want, cv, atol=1e-6)
    # the undistorted frame is the pinhole image of K (with skew): its map samples the raw frame
    # where the toolbox's model puts the ray of each pixel
    m1, m2 = undistort_maps(Kr, calib.dist[0], (W, H))
    v, u = np.mgrid[40:H - 40:37, 40:W - 40:41]
    uv = np.stack([u.ravel(), v.ravel()], 1).astype(np.float64)
    rays = np.linalg.solve(Kr, np.c_[uv, np.ones(len(uv))].T).T  # pinhole rays, z = 1
    raw = toolbox_project(Kr, np.eye(3), np.zeros(3), calib.dist[0], rays)
    np.testing.assert_allclose(np.c_[m1[v.ravel(), u.ravel()], m2[v.ravel(), u.ravel()]], raw,
                               atol=2e-3)


def test_units_field_units_file_rodrigues_and_opencv_files_beside(tmp_path):
    K, R, t_mm, kc = known_camera(seed=7)
    cal = tmp_path / "calibration"
    cal.mkdir()
    # metres in the file; the extrinsic rotation as the Rodrigues vector omc_ext
    text = toolbox_text(K, R, t_mm / 1000.0, kc, size=False).replace("Rc_ext", "Rc_unused")
    om = cv2.Rodrigues(R)[0].ravel()
    (cal / "b.m").write_text(text + f"omc_ext = [ {' ; '.join(num(v) for v in om)} ];\n"
                                    "units = 'm';  % Tc_ext in metres\n")
    write_bouguet_file(cal / "c.m", K, R, t_mm / 1000.0, kc, (W, H), unit="cm")
    sizes = {"b": (W, H)}  # b.m has no nx/ny: the size of its frames
    import posenet_hybrid.data.real_cameras as rc

    rig_a = rc.CameraRig.from_cameras([rc.PinholeCamera(torch.from_numpy(K), torch.from_numpy(R),
                                                        torch.from_numpy(t_mm / 1000.0), W, H)])
    write_opencv_calibration(tmp_path / "cv", rig_a, ["a"])
    (tmp_path / "cv" / "a.yml").rename(cal / "a.yml")
    (cal / "units.txt").write_text("cm\n")  # c.m has no units field: cm; a.yml says m: error
    with pytest.raises(FormatError, match=r"field 'units' is 'm' but units.txt says 'cm'") as e:
        read_opencv_calibration(cal, sizes)
    assert e.value.path == cal / "a.yml"
    (cal / "units.txt").unlink()
    # without units.txt c.m is read as mm, though written in cm: 10x too near
    calib = read_opencv_calibration(cal, sizes)
    assert calib.names == ("a", "b", "c")
    t = calib.rig.t.double().numpy()
    np.testing.assert_allclose(t[0], t_mm / 1000.0, rtol=1e-6)
    np.testing.assert_allclose(t[1], t_mm / 1000.0, rtol=1e-6)
    np.testing.assert_allclose(t[2], t_mm / 10000.0, rtol=1e-6)
    np.testing.assert_allclose(calib.rig.R[1].double().numpy(), R, atol=1e-6)
    (cal / "c.m").unlink()
    write_bouguet_file(cal / "c.m", K, R, t_mm / 1000.0, kc, (W, H), unit="cm", write_units=True)
    np.testing.assert_allclose(read_opencv_calibration(cal, sizes).rig.t[2].double().numpy(),
                               t_mm / 1000.0, rtol=1e-6)
    (cal / "units.txt").write_text("inches")
    with pytest.raises(FormatError, match="must hold one word") as e:
        read_opencv_calibration(cal, sizes)
    assert e.value.path == cal / "units.txt"


def test_a_recording_calibrated_with_the_toolbox_loads_like_cameras_json(tmp_path, stick):
    rig, x, masks = stick.write(tmp_path / "json", frames=2)
    ref = load_real_sequence(tmp_path / "json", fps=25)
    d = tmp_path / "toolbox"
    stick.write(d, frames=2)
    (d / "cameras.json").unlink()
    r = rig.double()
    (d / "calibration").mkdir()
    for i in range(len(rig)):  # both file names of the toolbox
        name = f"Calib_Results_cam{i}.m" if i % 2 else f"cam{i}.m"
        write_bouguet_file(d / "calibration" / name, r.K[i].numpy(), r.R[i].numpy(),
                           r.t[i].numpy(), None, None)
    seq = load_real_sequence(d, fps=25)  # no nx/ny: the frames' size
    assert seq.camera_names == ref.camera_names and seq.meta["calibration"] == "calibration"
    torch.testing.assert_close(seq.cameras.K, ref.cameras.K)
    torch.testing.assert_close(seq.cameras.R, ref.cameras.R)
    torch.testing.assert_close(seq.cameras.t, ref.cameras.t, rtol=1e-6, atol=1e-6)
    assert torch.equal(seq.silhouettes, ref.silhouettes)
    assert all(dd is None for dd in seq.distortion)  # kc all zero: nothing to undistort


# --------------------------------------------------------------------------- syntax and errors
def test_matlab_syntax(tmp_path):
    p = tmp_path / "x.m"
    p.write_text("a = 1.5e-3; b = -2D+1, c = [1,2 3];  % c is a row\n"
                 "d = [ 1 2\n      3 4 ]';\n"
                 "s = 'it''s % not a comment';\n"
                 "e = [ 1 ; ...  the rest is a comment\n   2 ];\n"
                 "expr = fc(1) * 2;\n"
                 "a = 7;  % later assignments win\n")
    f = parse_matlab(p)
    assert f["a"] == (8, 7.0) and f["b"] == (1, -20.0)  # (line, value): the last a = ...
    np.testing.assert_array_equal(f["c"][1], [[1, 2, 3]])
    np.testing.assert_array_equal(f["d"][1], [[1, 3], [2, 4]])
    assert f["s"][1] == "it's % not a comment"
    assert f["e"][0] == 5 and f["e"][1].shape == (2, 1)
    assert f["expr"][1] is None


def _case(replace=None, drop=None, extra=""):
    def make(K, R, t, kc):
        text = toolbox_text(K, R, t, kc, extra=extra)
        if drop:
            text = "\n".join(line for line in text.splitlines() if not line.startswith(drop))
        for a, b in (replace or {}).items():
            assert a in text
            text = text.replace(a, b)
        return text
    return make


BAD = {
    "no fc": (_case(drop="fc ="), "missing field 'fc' (2 focal lengths"),
    "fc one number": (_case(replace={"fc = [": "fc = [ 600 ; 601 ; "}), "field 'fc' must be 2 focal"),
    "fc negative": (_case(extra="fc = [ -600 ; 600 ];\n"), "field 'fc' must be positive"),
    "kc 3 numbers": (_case(extra="kc = [ 0.1 ; 0.2 ; 0.3 ];\n"), "field 'kc' must be 5 distortion"),
    "kc ragged": (_case(extra="kc = [ 0.1 0.2 ; 0.3 ];\n"), "field 'kc': malformed matrix: rows of"),
    "kc text": (_case(extra="kc = 'none';\n"), "field 'kc' must be 5 distortion"),
    "cc nan": (_case(extra="cc = [ NaN ; 240 ];\n"), "field 'cc' has NaN or infinite values"),
    "no extrinsics": (_case(drop="Rc_ext"), "missing field 'Rc_ext'"),
    "not a rotation": (_case(extra="Rc_ext = [ 1 0 0 ; 0 1 0 ; 0 0 2 ];\n"), "must be a rotation"),
    "no Tc_ext": (_case(drop="Tc_ext"), "missing field 'Tc_ext'"),
    "bad units": (_case(extra="units = 'inch';\n"), "field 'units' must be one of 'm', 'cm', 'mm'"),
    "nx only": (_case(drop="ny ="), "give both 'nx' and 'ny'"),
    "nx fraction": (_case(replace={f"nx = {W};": "nx = 640.5;"}), "field 'nx' must be a positive"),
    "string open": (_case(extra="name = 'cam\n"), "unterminated string"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_malformed_toolbox_file_names_the_file_camera_and_field(tmp_path, case):
    make, fragment = BAD[case]
    cal = tmp_path / "calibration"
    cal.mkdir()
    p = cal / "Calib_Results_cam7.m"
    p.write_text(make(*known_camera()))
    with pytest.raises(FormatError) as e:
        read_opencv_calibration(cal)
    assert e.value.path == p and fragment in str(e.value), str(e.value)
    if case != "string open":
        assert "camera 'cam7'" in str(e.value)
    if case in ("kc ragged", "not a rotation", "nx fraction", "string open"):
        assert e.value.line is not None and f"line {e.value.line}" in str(e.value)


def test_one_camera_twice_and_no_files(tmp_path):
    cal = tmp_path / "calibration"
    cal.mkdir()
    K, R, t, kc = known_camera()
    (cal / "cam0.m").write_text(toolbox_text(K, R, t, kc))
    (cal / "Calib_Results_cam0.m").write_text(toolbox_text(K, R, t, kc))
    with pytest.raises(FormatError, match=r"camera names must be unique, repeated: \['cam0'\]"):
        read_opencv_calibration(cal)
    for f in cal.iterdir():
        f.unlink()
    (cal / "notes.txt").write_text("calibrated on Monday")
    with pytest.raises(FormatError, match=r"nor calibration toolbox file \(\*\.m\)"):
        read_opencv_calibration(cal)


def _mutations(text: str, seed: int, n: int = 60):
    """Damaged copies of ``text``: truncation, deleted/duplicated lines, bad numbers, byte flips."""
    import re

    g = np.random.default_rng(seed)
    lines = text.splitlines(keepends=True)
    nums = list(re.finditer(r"-?\d+(?:\.\d*)?(?:[eE][-+]?\d+)?", text))
    bad = ["NaN", "Inf", "-Inf", "1e308", "-1e308", "1e999", "1e-320", "0", "0x1F", "1_000", "", "[",
           "]", "'", ";", "...", "%"]
    for k in range(n):
        kind = k % 5
        if kind == 0:
            yield text[:int(g.integers(0, len(text)))]
        elif kind == 1:
            i = int(g.integers(0, len(lines)))
            yield "".join(lines[:i] + lines[i + 1:])
        elif kind == 2:
            i = int(g.integers(0, len(lines)))
            yield "".join(lines[:i] + [lines[i]] * 2 + lines[i + 1:])
        elif kind == 3:
            m = nums[int(g.integers(0, len(nums)))]
            yield text[:m.start()] + str(g.choice(bad)) + text[m.end():]
        else:
            b = bytearray(text.encode())
            for _ in range(3):
                b[int(g.integers(0, len(b)))] ^= 1 << int(g.integers(0, 8))
            yield b.decode("utf-8", errors="replace")


def test_damaged_toolbox_files_raise_format_error_or_read_a_valid_camera(tmp_path):
    cal = tmp_path / "calibration"
    cal.mkdir()
    p = cal / "cam.m"
    text = toolbox_text(*known_camera(seed=11))
    ok = 0
    for k, bad in enumerate(_mutations(text, seed=0, n=150)):
        p.write_text(bad)
        try:
            calib = read_opencv_calibration(cal, {"cam": (W, H)})
        except FormatError as e:
            assert e.path == p, (k, str(e))
            continue
        ok += 1
        for a in (calib.rig.K, calib.rig.R, calib.rig.t):
            assert torch.isfinite(a).all(), k
        assert calib.dist[0] is None or np.isfinite(calib.dist[0]).all()
    assert 0 < ok < 150  # some damage is harmless (a comment), most is not
