"""The built-in 2D joint detector (posebits/detector.py), the photo path (posebits/photo.py), the
photo metrics (evaluation/photo_metrics.py) and ``estimate`` without ``--joints``.

Tests that run MediaPipe skip with a reason when it is not installed (``bash scripts/setup_env.sh
dev`` installs it, so CI runs them)."""

import importlib.util
import json
import math
import sys

import cv2
import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from posenet_hybrid.body.kinematics import KinematicChain
from posenet_hybrid.body.mesh import BodyMesh
from posenet_hybrid.body.presets import thesis31
from posenet_hybrid.errors import ConfigError
from posenet_hybrid.evaluation.photo_metrics import (
    centred_errors_mm,
    pck,
    procrustes_errors_mm,
    similarity_align,
    torso_diameter,
)
from posenet_hybrid.posebits.detector import (
    BLAZEPOSE_LANDMARKS,
    LIMB_JOINTS,
    THESIS31_FROM_LANDMARKS,
    JointDetection,
    landmarks_to_joints,
    mapping_matrix,
)
from posenet_hybrid.posebits.estimate import DETECTOR_JOINTS, estimate_pose
from posenet_hybrid.posebits.photo import CropMap, fitted_projection, joints2d_dict, person_crop, render_photo


def _have_mediapipe() -> bool:
    try:
        return importlib.util.find_spec("mediapipe") is not None
    except (ImportError, ValueError):  # ValueError: sys.modules["mediapipe"] is None (blocked)
        return False


HAVE_MP = _have_mediapipe()
needs_mp = pytest.mark.skipif(not HAVE_MP, reason="mediapipe is not installed (bash scripts/setup_env.sh dev "
                                                   "installs mediapipe 0.10.14)")

# Hand-checked against MediaPipe's PoseLandmark documentation (indices 0…32).
INDEX_TABLE = {
    "left_shoulder": [11], "right_shoulder": [12], "left_elbow": [13], "right_elbow": [14],
    "left_wrist": [15], "right_wrist": [16], "left_hip": [23], "right_hip": [24],
    "left_knee": [25], "right_knee": [26], "left_ankle": [27], "right_ankle": [28],
    "root": [23, 24], "head": [7, 8], "neck": [7, 8, 11, 12],
    "left_knuckles": [17, 19], "right_knuckles": [18, 20],
    "left_toes_end": [31], "right_toes_end": [32],
}


# --------------------------------------------------------------------------- mapping, no mediapipe
def test_mapping_matches_the_hand_checked_index_table():
    names = list(thesis31().joint_names)
    assert list(THESIS31_FROM_LANDMARKS) == names
    W = mapping_matrix()
    assert W.shape == (len(names), 33)
    for i, n in enumerate(names):
        cols = sorted(np.flatnonzero(W[i]).tolist())
        assert cols == INDEX_TABLE.get(n, []), n
        if cols:
            assert W[i].sum() == pytest.approx(1.0)
    # every landmark name says the side of the joint it feeds
    for n, cols in INDEX_TABLE.items():
        for c in cols:
            side = BLAZEPOSE_LANDMARKS[c].split("_")[0]
            assert not n.startswith(("left", "right")) or n.startswith(side), (n, BLAZEPOSE_LANDMARKS[c])


@needs_mp
def test_landmark_names_are_mediapipes_order():
    import mediapipe as mp

    assert [lm.name.lower() for lm in mp.solutions.pose.PoseLandmark] == list(BLAZEPOSE_LANDMARKS)
    assert [lm.value for lm in mp.solutions.pose.PoseLandmark] == list(range(33))


def test_landmarks_to_joints_interpolates_and_takes_the_smallest_visibility():
    rng = np.random.default_rng(0)
    L, vis = rng.normal(size=(33, 3)), rng.uniform(size=33)
    P, v = landmarks_to_joints(L, vis)
    names = list(THESIS31_FROM_LANDMARKS)
    lm = BLAZEPOSE_LANDMARKS.index
    np.testing.assert_allclose(P[names.index("root")], (L[lm("left_hip")] + L[lm("right_hip")]) / 2)
    np.testing.assert_allclose(P[names.index("right_wrist")], L[lm("right_wrist")])
    assert v[names.index("root")] == min(vis[lm("left_hip")], vis[lm("right_hip")])
    assert np.isnan(P[names.index("chest")]).all() and v[names.index("chest")] == 0
    with pytest.raises(Exception, match="33"):
        landmarks_to_joints(L[:32])


# --------------------------------------------------------------------------- geometry, no mediapipe
def test_fitted_projection_is_the_estimators_camera():
    """Reference: estimate_pose's own projection of the fitted joints."""
    torch.manual_seed(0)
    skel = thesis31()
    chain = KinematicChain(skel, torch.float64)
    cand = torch.zeros(1, 6, 6 + skel.n_dofs, dtype=torch.float64)
    cand[..., 6:] = 0.4 * torch.randn(1, 6, skel.n_dofs, dtype=torch.float64)
    det = [skel.joint_index(j) for j in DETECTOR_JOINTS]
    j2d = 100 * torch.randn(1, len(det), 2, dtype=torch.float64) + 300
    est = estimate_pose(j2d, cand, torch.full((1, 6), 1 / 6, dtype=torch.float64), n_yaw=16, chain=chain,
                        model_joints=DETECTOR_JOINTS)
    P = chain.joint_positions(est.pose)[0]
    proj = fitted_projection(P, j2d[0], det)
    torch.testing.assert_close(proj[det], est.projection[0], atol=1e-8, rtol=0)
    assert proj.shape == (len(skel.joint_names), 2)


def _fake_detection(lm_uv, H, W):
    names = tuple(THESIS31_FROM_LANDMARKS)
    uv, vis = landmarks_to_joints(lm_uv, np.ones(33), names)
    inside = np.isfinite(uv).all(1) & (uv[:, 0] >= -0.5) & (uv[:, 0] <= W - 0.5) & (uv[:, 1] >= -0.5) \
        & (uv[:, 1] <= H - 0.5)
    return JointDetection(names, uv, vis, inside, np.zeros((len(names), 3)), lm_uv, np.ones(33),
                          np.zeros((33, 3)), (H, W), (0, 0, 1, 1))


def test_person_crop_maps_pixels_both_ways():
    rng = np.random.default_rng(1)
    H, W = 300, 400
    img = np.full((H, W, 3), 90, np.uint8)
    lm = np.stack([rng.uniform(150, 250, 33), rng.uniform(40, 280, 33)], -1)
    det = _fake_detection(lm, H, W)
    dot = np.array([200.0, 150.0])
    cv2.circle(img, (200, 150), 4, (255, 255, 255), -1)
    crop, cm = person_crop(img, det, (128, 64))
    assert crop.shape == (128, 64, 3)
    x = rng.uniform(-50, 450, (10, 2))
    np.testing.assert_allclose(cm.to_photo(cm.to_crop(x)), x, atol=1e-9)
    ys, xs = np.nonzero(crop[..., 0] > 150)
    np.testing.assert_allclose([xs.mean(), ys.mean()], cm.to_crop(dot), atol=1.0)
    # a box past the image border is padded, not shifted
    lm2 = lm.copy()
    lm2[:, 1] += 120  # the feet leave the image
    crop2, cm2 = person_crop(img, _fake_detection(lm2, H, W), (128, 64))
    ys, xs = np.nonzero(crop2[..., 0] > 150)
    np.testing.assert_allclose([xs.mean(), ys.mean()], cm2.to_crop(dot), atol=1.0)
    assert CropMap((0.0, 0.0), (1.0, 1.0)).to_crop([3.0, 4.0]).tolist() == [3.0, 4.0]


def test_joints2d_dict_nulls_joints_outside_the_image():
    H, W = 200, 100
    rng = np.random.default_rng(2)
    lm = np.stack([rng.uniform(10, 90, 33), rng.uniform(10, 190, 33)], -1)
    lm[BLAZEPOSE_LANDMARKS.index("left_ankle")] = [50, 260]
    det = _fake_detection(lm, H, W)
    d = joints2d_dict(det, np.zeros((len(det.joints), 2)))
    assert d["joints"] == list(thesis31().joint_names)
    assert len(d["detected"]) == len(d["visibility"]) == len(d["projected"]) == len(d["joints"])
    i = d["joints"].index("left_ankle")
    assert d["detected"][i] is None and d["visibility"][i] == 0
    assert d["detected"][d["joints"].index("chest")] is None  # no landmark
    j = d["joints"].index("right_ankle")
    assert d["detected"][j] == pytest.approx(list(det.uv[j]), abs=0.01) and d["visibility"][j] == 1


# --------------------------------------------------------------------------- metrics
def test_similarity_align_recovers_a_similarity_and_matches_scipy():
    rng = np.random.default_rng(3)
    g = rng.normal(size=(12, 3))
    R = Rotation.random(random_state=4)
    e = 0.7 * R.apply(g) + [0.3, -1.0, 2.0]
    np.testing.assert_allclose(similarity_align(e, g), g, atol=1e-10)
    assert procrustes_errors_mm(e, g).max() < 1e-7
    noisy = e + 0.05 * rng.normal(size=e.shape)
    a = similarity_align(noisy, g)
    # reference rotation: scipy's Kabsch on the centred sets; scale = Σ⟨g, R e⟩ / Σ‖e‖²
    E, G = noisy - noisy.mean(0), g - g.mean(0)
    Rs, _ = Rotation.align_vectors(G, E)
    s = (G * Rs.apply(E)).sum() / (E ** 2).sum()
    np.testing.assert_allclose(a, s * Rs.apply(E) + g.mean(0), atol=1e-9)


def test_pck_and_centred_errors():
    gt = np.array([[0.0, 0.0], [10.0, 0.0], [0.0, 10.0]])
    pred = gt + [[1.0, 0.0], [0.0, 3.0], [np.nan, 0.0]]
    np.testing.assert_array_equal(pck(pred, gt, 10.0, 0.2), [True, False, False])
    names = ["left_shoulder", "right_hip", "x"]
    assert torso_diameter(gt, names) == pytest.approx(10.0)
    a = np.random.default_rng(5).normal(size=(4, 3))
    np.testing.assert_allclose(centred_errors_mm(a + 5.0, a, [0, 1]), 0, atol=1e-9)
    b = a.copy()
    b[2] += [0.1, 0, 0]
    err = centred_errors_mm(b, a, [0, 1])
    np.testing.assert_allclose(err, [0, 0, 100, 0], atol=1e-9)


# --------------------------------------------------------------------------- mediapipe
def _arm_up_pose(skel):
    x = torch.zeros(6 + skel.n_dofs, dtype=torch.float64)
    d = list(skel.dof_names)
    x[6 + d.index("right_shoulder_abduction")] = math.radians(160)
    x[6 + d.index("left_shoulder_abduction")] = math.radians(15)
    return x


@pytest.fixture(scope="module")
def scene():
    skel = thesis31()
    mesh, chain = BodyMesh(skel), KinematicChain(skel, torch.float64)
    pose = _arm_up_pose(skel)
    photos = {v: render_photo(mesh, chain, pose, math.radians(v), seed=1) for v in (0, 180)}
    return {"skel": skel, "photos": photos}


@pytest.fixture(scope="module")
def detector():
    if not HAVE_MP:
        pytest.skip("mediapipe is not installed (bash scripts/setup_env.sh dev installs mediapipe 0.10.14)")
    from posenet_hybrid.posebits.detector import PoseDetector

    with PoseDetector() as d:
        yield d


@needs_mp
@pytest.mark.parametrize("view", [0, 180])
def test_left_right_labels_on_a_raised_right_arm(scene, detector, view):
    """Front and back view of a person raising the right arm: the detected right wrist is above
    the right shoulder, nearer the true right wrist than the true left one, the left wrist below
    the left shoulder and within 0.2 torso diameters of the true left wrist; from the front the
    right wrist is on the image's left. (The raised arm's elbow and wrist come out 0.2–0.3 torso
    diameters low on this mesh, so PCK is asserted over all 12 limb joints.)"""
    img, uv, _ = scene["photos"][view]
    names = list(scene["skel"].joint_names)
    det = detector.detect(img)
    p = dict(zip(det.joints, det.uv, strict=True))
    assert p["right_wrist"][1] < p["right_shoulder"][1] - 50
    assert p["left_wrist"][1] > p["left_shoulder"][1] + 50
    td = torso_diameter(uv, names)
    truth = uv[[names.index(n) for n in LIMB_JOINTS]]
    hits = pck(det.select(LIMB_JOINTS)[0], truth, td)
    rw = p["right_wrist"]
    true_r, true_l = uv[names.index("right_wrist")], uv[names.index("left_wrist")]
    assert np.linalg.norm(rw - true_r) < np.linalg.norm(rw - true_l)
    assert hits[LIMB_JOINTS.index("left_wrist")]
    assert hits.mean() >= 0.8
    assert (p["right_wrist"][0] < p["left_wrist"][0]) == (view == 0)
    assert det.others == [] and det.inside[[det.joints.index(n) for n in LIMB_JOINTS]].all()


@needs_mp
def test_blank_image_is_no_person(detector):
    from posenet_hybrid.posebits.detector import NoPersonFound

    with pytest.raises(NoPersonFound, match="no person found"):
        detector.detect(np.full((240, 320, 3), 128, np.uint8), "blank.png")
    with pytest.raises(Exception, match="uint8"):
        detector.detect(np.zeros((10, 10), np.float32))


@needs_mp
def test_a_second_person_is_reported(scene, detector):
    a = scene["photos"][0][0]
    b = scene["photos"][180][0]
    two = np.concatenate([a, b], axis=1)
    det = detector.detect(two)
    assert len(det.others) == 1
    first, other = det.box, det.others[0]
    assert (first[2] < two.shape[1] / 2) != (other[2] < two.shape[1] / 2)  # one in each half


@needs_mp
def test_cut_off_feet_are_outside_the_image(scene, detector):
    img, uv, _ = scene["photos"][0]
    names = list(scene["skel"].joint_names)
    cut = int(uv[names.index("left_knee")][1]) + 20  # below the knees, above the ankles
    det = detector.detect(np.ascontiguousarray(img[:cut]))
    d = joints2d_dict(det)
    for n in ("left_ankle", "right_ankle"):
        assert d["detected"][d["joints"].index(n)] is None and d["visibility"][d["joints"].index(n)] == 0
    assert d["detected"][d["joints"].index("right_wrist")] is not None


def test_missing_mediapipe_says_how_to_install(monkeypatch):
    from posenet_hybrid.posebits.detector import PoseDetector

    monkeypatch.setitem(sys.modules, "mediapipe", None)
    with pytest.raises(ConfigError, match="setup_env.sh dev"):
        PoseDetector()


# --------------------------------------------------------------------------- command line
@pytest.fixture(scope="module")
def tiny_model(tmp_path_factory):
    from posenet_hybrid.data.procedural import procedural_motion
    from posenet_hybrid.posebits.fitting import train_posebit_model

    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("photo_model")
    motions = [procedural_motion(k, seconds=2.0, fps=10.0) for k in ("walking", "arm_circles")]
    model, _ = train_posebit_model(motions, n_select=2, per_motion=6, seed=0, progress=False)
    model.save(root / "model")
    return model, root / "model"


def _brute_force_labelled(model, crop, j15):
    """Reference of the labelled fit: every (candidate, yaw) turned by rotate_yaw, its joints by
    forward kinematics, projected by the estimator's camera, scored −Σ‖m_i − P_i‖² + log w."""
    from posenet_hybrid.posebits.estimate import rotate_yaw, yaw_angles

    lab, sc = model.top_k(torch.from_numpy(crop)[None])
    pr = model.proposals(lab, sc)
    skel = model.database.skeleton
    chain = KinematicChain(skel, torch.float64)
    fit = [skel.joint_index(j) for j in DETECTOR_JOINTS]
    best, arg = -np.inf, None
    yaws = yaw_angles(model.n_yaw, torch.float64)
    for k in range(pr.poses.shape[1]):
        if float(pr.weights[0, k]) == 0:
            continue  # log 0: never chosen
        poses = rotate_yaw(pr.poses[0, k].double().expand(len(yaws), -1), yaws)
        joints = chain.joint_positions(poses)
        for y in range(len(yaws)):
            proj = fitted_projection(joints[y], j15, fit)[fit].numpy()
            score = -((proj - j15) ** 2).sum() + math.log(float(pr.weights[0, k]))
            if score > best:
                best, arg = score, poses[y]
    return arg


@needs_mp
def test_cli_estimate_from_a_photo(scene, tiny_model, tmp_path, capsys):
    from posenet_hybrid.cli import main
    from posenet_hybrid.posebits.detector import PoseDetector

    model, mdir = tiny_model
    img = scene["photos"][0][0]
    path = tmp_path / "photo.png"
    cv2.imwrite(str(path), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
    out = tmp_path / "est"
    assert main(["estimate", "--model", str(mdir), "--image", str(path), "--out", str(out),
                 "--pipeline", "gated"]) == 0
    assert "joints2d.json" in capsys.readouterr().out
    J = json.loads((out / "joints2d.json").read_text())
    pose = json.loads((out / "pose.json").read_text())["pose"]
    names = list(thesis31().joint_names)
    assert J["joints"] == names and J["image_size"] == [480, 360]
    assert len(J["detected"]) == len(J["visibility"]) == len(J["projected"]) == len(names)
    with PoseDetector() as d:
        det = d.detect(img)
    crop, cm = person_crop(img, det, model.image_size)
    j15 = cm.to_crop(det.select(DETECTOR_JOINTS)[0]).astype(np.float32).astype(np.float64)
    # the labelled fit: against a brute-force loop over candidates and yaws; its projection
    ref = _brute_force_labelled(model, crop, j15)
    np.testing.assert_allclose(pose, ref.numpy(), atol=1e-5)
    P = KinematicChain(model.database.skeleton, torch.float64).joint_positions(ref[None])[0]
    fit = [model.database.skeleton.joint_index(j) for j in DETECTOR_JOINTS]
    proj = cm.to_photo(fitted_projection(P, j15, fit).numpy())
    np.testing.assert_allclose(J["projected"], proj[[model.database.skeleton.joint_index(n) for n in names]],
                               atol=0.02)
    for n in LIMB_JOINTS:
        i = names.index(n)
        assert J["detected"][i] == pytest.approx(list(det.uv[i]), abs=0.01) and J["visibility"][i] > 0.5
    # the default (soft) pipeline: the model's labelled estimate of the same crop and joints
    assert main(["estimate", "--model", str(mdir), "--image", str(path), "--out", str(tmp_path / "s")]) == 0
    soft = json.loads((tmp_path / "s" / "pose.json").read_text())
    est = model.estimate(torch.from_numpy(crop)[None], torch.from_numpy(j15).float()[None], labelled=True)
    assert soft["pipeline"] == "soft" and soft["database_index"] == int(est.index[0])
    np.testing.assert_allclose(soft["pose"], est.pose[0].double().numpy(), atol=1e-5)


@needs_mp
def test_unlabelled_photo_fit_is_the_models_estimate(scene, tiny_model, detector):
    """``labelled=False`` (``--unlabelled``): PosebitModel.estimate on the same crop and joints; the
    projection of the 15 fitted joints is estimate_pose's own, mapped to photo pixels."""
    from posenet_hybrid.posebits.photo import estimate_photo

    model, _ = tiny_model
    img = scene["photos"][0][0]
    res = estimate_photo(model, img, detector, labelled=False, pipeline="gated")
    j15 = res.crop_map.to_crop(res.detection.select(DETECTOR_JOINTS)[0])
    j15 = torch.from_numpy(j15).float()[None]
    est = model.estimate(torch.from_numpy(res.crop)[None], j15, pipeline="gated")
    torch.testing.assert_close(res.estimate.pose, est.pose)
    lab, sc = model.top_k(torch.from_numpy(res.crop)[None])
    pr = model.proposals(lab, sc)
    fit = [model.database.skeleton.joint_index(j) for j in DETECTOR_JOINTS]
    ref = estimate_pose(j15, pr.poses, pr.weights, n_yaw=model.n_yaw, candidate_joints=pr.joints[:, :, fit])
    got = res.projected[[res.detection.joints.index(n) for n in DETECTOR_JOINTS]]
    np.testing.assert_allclose(got, res.crop_map.to_photo(ref.projection[0].double().numpy()), atol=1e-3)


@needs_mp
@pytest.mark.slow
def test_cli_unlabelled_flag(scene, tiny_model, tmp_path):
    from posenet_hybrid.cli import main
    from posenet_hybrid.posebits.detector import PoseDetector
    from posenet_hybrid.posebits.photo import estimate_photo

    model, mdir = tiny_model
    path = tmp_path / "photo.png"
    cv2.imwrite(str(path), cv2.cvtColor(scene["photos"][0][0], cv2.COLOR_RGB2BGR))
    assert main(["estimate", "--model", str(mdir), "--image", str(path), "--out", str(tmp_path / "u"),
                 "--unlabelled"]) == 0
    with PoseDetector() as d:
        ref = estimate_photo(model, scene["photos"][0][0], d, labelled=False)
    pose = json.loads((tmp_path / "u" / "pose.json").read_text())["pose"]
    np.testing.assert_allclose(pose, ref.estimate.pose[0].double().numpy(), atol=1e-5)


@needs_mp
def test_cli_estimate_bad_photos(tiny_model, tmp_path, capsys):
    from posenet_hybrid.cli import main

    _, mdir = tiny_model
    blank = tmp_path / "blank.png"
    cv2.imwrite(str(blank), np.full((240, 320, 3), 200, np.uint8))
    assert main(["estimate", "--model", str(mdir), "--image", str(blank), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "no person found" in err and "blank.png" in err and "Traceback" not in err
    assert not (tmp_path / "o" / "pose.json").exists()
