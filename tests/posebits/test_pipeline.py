"""The default pipeline (posebits/pipeline.py) as PosebitModel / ``posenet-hybrid estimate`` run it,
against the evaluation's arm (eval_arms.Evaluator.soft) and brute-force references."""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from posenet_hybrid.cli import main
from posenet_hybrid.data.procedural import procedural_motion
from posenet_hybrid.errors import ConfigError, FormatError
from posenet_hybrid.posebits.definitions import FULL_POOL
from posenet_hybrid.posebits.estimate import DETECTOR_JOINTS, estimate_pose
from posenet_hybrid.posebits.eval_arms import Evaluator
from posenet_hybrid.posebits.evaluation import platt_prob
from posenet_hybrid.posebits.files import read_joints2d, write_joints2d
from posenet_hybrid.posebits.fitting import train_posebit_model
from posenet_hybrid.posebits.hog import SpatialPyramidHOG
from posenet_hybrid.posebits.imageset import load_image_set
from posenet_hybrid.posebits.joint_features import joint_features
from posenet_hybrid.posebits.model import PosebitModel, posebit_features
from posenet_hybrid.posebits.pipeline import margins_of


@pytest.fixture(scope="module")
def soft(tmp_path_factory):
    """A model with both pipelines (4 posebits) from 10 images each of 3 procedural motions, its
    training images and 2D joints, and its folder."""
    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("soft_model")
    motions = [procedural_motion(k, seconds=2.0, fps=10.0) for k in ("walking", "jumping", "arm_circles")]
    trained, report = train_posebit_model(motions, n_select=4, per_motion=10, seed=0, progress=False,
                                          out_images=root / "images", selection_frames=6)
    # the soft-prior tests below need the soft proposals whichever the validation chose here
    model = _with_proposals(trained, "soft")
    ds = load_image_set(root / "images" / "train")
    jn = ds.meta["joint_names"]
    j2d = ds.joints2d[:, [jn.index(j) for j in DETECTOR_JOINTS]].float()
    model.save(root / "model")
    return {"model": model, "trained": trained, "report": report, "images": ds.read_images(), "j2d": j2d,
            "dir": root / "model"}


def test_model_runs_the_soft_pipeline_by_default(soft):
    m, rep = soft["model"], soft["report"]
    assert m.pipeline == "soft" and [p.name for p in m.soft.posebits] == rep["selected"]
    assert len(m.soft.posebits) == 4 and set(rep["selected"]) <= {p.name for p in FULL_POOL}
    assert m.soft.sigma == rep["sigma"] and m.soft.joint_weight > 0
    est = m.estimate(soft["images"][:3], soft["j2d"][:3])
    assert est.pipeline == "soft" and est.posebit_defs == m.soft.posebits
    assert est.probabilities.shape == (3, 4) and ((est.probabilities >= 0) & (est.probabilities <= 1)).all()
    gated = m.estimate(soft["images"][:3], soft["j2d"][:3], pipeline="gated")
    assert gated.pipeline == "gated" and gated.posebit_defs == m.posebits


def test_features_are_hog_joint_features_and_a_constant(soft):
    m, imgs, j = soft["model"], soft["images"][:5], soft["j2d"][:5]
    F = m.features(imgs, joints2d=j)
    H = SpatialPyramidHOG(cells=m.cells, image_size=m.image_size)(imgs)
    d = H.shape[1]
    assert torch.equal(F[:, :d], H) and torch.equal(F[:, -1], torch.ones(5))
    torch.testing.assert_close(F[:, d:-1], m.soft.joint_weight * joint_features(j))
    assert F.shape[1] == m.soft.feature_dim
    assert torch.equal(posebit_features(m.hog, imgs), m.features(imgs))  # the SSVM's: HOG + 1


def test_model_estimate_equals_the_evaluations_arm(soft):
    """PosebitModel.estimate and eval_posebits' default arm (Evaluator.soft with the same database,
    classifiers, σ and seed) choose the same database pose, yaw and pose on the same frames."""
    m, imgs, j = soft["model"], soft["images"], soft["j2d"]
    s = m.soft
    cols = [FULL_POOL.index(p) for p in s.posebits]
    prob = platt_prob(margins_of(m.features(imgs, joints2d=j), s.weights), s.platt)
    dummy = torch.zeros(len(j), m.database.poses.shape[1], dtype=torch.float64)
    ev = Evaluator(m.database, j, dummy, torch.zeros(len(j)), m._det, sigma=s.sigma, seed=s.seed)
    ev.soft(cols, prob)
    est = m.estimate(imgs, j)
    assert torch.equal(est.index, ev.last_index)
    torch.testing.assert_close(est.pose, ev.last_pose, rtol=0, atol=0)


def test_an_images_estimate_does_not_depend_on_its_batch(soft):
    m, imgs, j = soft["model"], soft["images"], soft["j2d"]
    full = m.estimate(imgs, j)
    for b in (0, 7, len(j) - 1):
        one = m.estimate(imgs[b:b + 1], j[b:b + 1])
        assert int(one.index[0]) == int(full.index[b]) and float(one.yaw[0]) == float(full.yaw[b])
        torch.testing.assert_close(one.pose[0], full.pose[b], rtol=0, atol=1e-6)


def test_cli_estimate_is_the_evaluation_pipelines_estimate(soft, tmp_path, capsys):
    m, b = soft["model"], 4
    img = tmp_path / "q.png"
    cv2.imwrite(str(img), cv2.cvtColor(soft["images"][b].numpy(), cv2.COLOR_RGB2BGR))
    joints = write_joints2d(tmp_path / "j.json", soft["j2d"][b])
    out = tmp_path / "est"
    assert main(["estimate", "--model", str(soft["dir"]), "--image", str(img), "--joints", str(joints),
                 "--out", str(out)]) == 0
    assert "soft pipeline" in capsys.readouterr().out
    got = json.loads((out / "pose.json").read_text())
    s = m.soft
    cols = [FULL_POOL.index(p) for p in s.posebits]
    j = read_joints2d(joints)[None]  # the same numbers the CLI reads (the file rounds to 0.001 px)
    prob = platt_prob(margins_of(m.features(soft["images"][b:b + 1], joints2d=j), s.weights), s.platt)
    ev = Evaluator(m.database, j, torch.zeros(1, m.database.poses.shape[1], dtype=torch.float64),
                   torch.zeros(1), m._det, sigma=s.sigma, seed=s.seed)
    ev.soft(cols, prob)
    assert got["pipeline"] == "soft" and got["database_index"] == int(ev.last_index[0])
    torch.testing.assert_close(torch.tensor(got["pose"], dtype=torch.float64), ev.last_pose[0].double(),
                               rtol=0, atol=1e-6)
    assert set(got["posebit_probabilities"]) == {p.name for p in s.posebits}
    # the thesis' pipeline stays an option
    assert main(["estimate", "--model", str(soft["dir"]), "--image", str(img), "--joints", str(joints),
                 "--out", str(tmp_path / "g"), "--pipeline", "gated"]) == 0
    g = json.loads((tmp_path / "g" / "pose.json").read_text())
    ref = m.estimate(soft["images"][b:b + 1], j, pipeline="gated")
    assert g["pipeline"] == "gated" and g["database_index"] == int(ref.index[0])


def test_save_load_keeps_the_soft_classifiers(soft, tmp_path):
    m2 = PosebitModel.load(soft["dir"])
    assert m2.soft.posebits == soft["model"].soft.posebits
    assert m2.soft.settings() == soft["model"].soft.settings()
    assert torch.equal(m2.soft.weights, soft["model"].soft.weights)
    e1 = soft["model"].estimate(soft["images"], soft["j2d"])
    e2 = m2.estimate(soft["images"], soft["j2d"])
    for k in ("pose", "yaw", "posebits", "index", "probabilities"):
        assert torch.equal(getattr(e1, k), getattr(e2, k)), k


def test_bad_input_and_broken_folders(soft, tmp_path, capsys):
    m = soft["model"]
    with pytest.raises(ConfigError, match="pipeline"):
        m.estimate(soft["images"][:1], soft["j2d"][:1], pipeline="fast")
    old = PosebitModel(m.svm, m.posebits, m.database, m.image_size, m.cells)  # no soft part: version 1
    assert old.pipeline == "gated"
    with pytest.raises(ConfigError, match="no soft classifiers"):
        old.estimate(soft["images"][:1], soft["j2d"][:1], pipeline="soft")
    v1 = old.save(tmp_path / "v1")
    meta = json.loads((v1 / "model.json").read_text())
    meta.pop("soft")
    meta["version"] = 1
    (v1 / "model.json").write_text(json.dumps(meta))
    assert PosebitModel.load(v1).pipeline == "gated"
    img = tmp_path / "q.png"
    cv2.imwrite(str(img), cv2.cvtColor(soft["images"][0].numpy(), cv2.COLOR_RGB2BGR))
    joints = write_joints2d(tmp_path / "j.json", soft["j2d"][0])
    assert main(["estimate", "--model", str(v1), "--image", str(img), "--joints", str(joints), "--out",
                 str(tmp_path / "o"), "--pipeline", "soft"]) == 2
    assert "no soft classifiers" in capsys.readouterr().err
    broken = soft["model"].save(tmp_path / "broken")
    (broken / "soft.pt").write_bytes(b"not a tensor file")
    with pytest.raises(FormatError, match="soft.pt"):
        PosebitModel.load(broken)
    (broken / "soft.pt").unlink()
    with pytest.raises(FormatError, match="missing"):
        PosebitModel.load(broken)
    bad = soft["j2d"][:1].clone()
    bad[0, 3] = float("nan")
    with pytest.raises(ValueError, match="NaN"):
        m.estimate(soft["images"][:1], bad)


def test_labelled_fit_is_the_brute_force_joint_by_joint_optimum():
    """estimate_pose(labelled=True): −β Σ_i ‖m_i − Proj(Rz(θ) P_i)‖² + log w by loops."""
    g = torch.Generator().manual_seed(0)
    B, K, J, Y = 2, 5, 15, 16
    P = torch.randn(B, K, J, 3, generator=g, dtype=torch.float64) * 0.3
    w = torch.rand(B, K, generator=g, dtype=torch.float64) + 0.1
    m2d = torch.rand(B, J, 2, generator=g, dtype=torch.float64) * 100
    est = estimate_pose(m2d, torch.zeros(B, K, 31, dtype=torch.float64), w, n_yaw=Y, candidate_joints=P,
                        beta=0.01, labelled=True)
    for b in range(B):
        m = m2d[b].numpy()
        h, c = m[:, 1].max() - m[:, 1].min(), 0.5 * (m.max(0) + m.min(0))
        best, arg = -np.inf, None
        for k in range(K):
            for y in range(Y):
                Q = Rotation.from_euler("z", 2 * math.pi * y / Y).apply(P[b, k].numpy())
                uv = np.stack([Q[:, 1], -Q[:, 2]], 1) * h / (Q[:, 2].max() - Q[:, 2].min())
                uv += c - 0.5 * (uv.max(0) + uv.min(0))
                sc = -0.01 * ((m - uv) ** 2).sum() + math.log(w[b, k])
                if sc > best:
                    best, arg = sc, (k, y)
        assert (int(est.candidate[b]), int(est.yaw_index[b])) == arg
        assert float(est.log_posterior[b]) == pytest.approx(best, rel=1e-9, abs=1e-9)
    with pytest.raises(ValueError, match="one model joint per detection"):
        estimate_pose(m2d, torch.zeros(B, K, 31, dtype=torch.float64), w, n_yaw=Y,
                      candidate_joints=P[:, :, :14], labelled=True)


def _with_proposals(m: PosebitModel, proposals: str) -> PosebitModel:
    import dataclasses

    return PosebitModel(m.svm, m.posebits, m.database, m.image_size, m.cells, m.n_mix, m.k_codes, m.tau,
                        m.n_yaw, m.medoid_max_points, soft=dataclasses.replace(m.soft, proposals=proposals))


def test_gated_proposals_equal_the_evaluations_gated_arm_and_survive_save_load(soft, tmp_path):
    """proposals="gated" (the thesis' gate from the one-bit classifiers): PosebitModel.estimate and
    the evaluation's arm (Evaluator.gated_independent) choose the same database pose and pose; the
    candidates are class k-medoids of the N best posebytes; save/load keeps the choice."""
    from posenet_hybrid.posebits.evaluation import independent_top_k
    from posenet_hybrid.posebits.pipeline import split_kinds

    m = _with_proposals(soft["model"], "gated")
    imgs, j = soft["images"], soft["j2d"]
    s = m.soft
    cols = [FULL_POOL.index(p) for p in s.posebits]
    margins = margins_of(m.features(imgs, joints2d=j), s.weights)
    full_m = torch.zeros(len(j), len(FULL_POOL), dtype=torch.float64)
    full_m[:, cols] = margins
    full_p = torch.full_like(full_m, 0.5)
    full_p[:, cols] = platt_prob(margins, s.platt)
    dummy = torch.zeros(len(j), m.database.poses.shape[1], dtype=torch.float64)
    ev = Evaluator(m.database, j, dummy, torch.zeros(len(j)), m._det, sigma=s.sigma, seed=s.seed)
    ev.gated_independent(cols, full_m, full_p)
    est = m.estimate(imgs, j)
    assert torch.equal(est.index, ev.last_index)
    torch.testing.assert_close(est.pose, ev.last_pose, rtol=0, atol=0)
    # every chosen pose is a k-medoid of one of the top-N posebyte classes (brute force over classes)
    body, _ = split_kinds(s.posebits)
    lab, _ = independent_top_k(margins[:, body], min(m.n_mix, 2 ** len(body)))
    med = m.one_bit_medoids
    for b in range(len(j)):
        allowed = set()
        for a in lab[b]:
            code = int(sum(int(v) << i for i, v in enumerate(a.tolist())))
            rows = (med.classes == code).nonzero().flatten()
            if len(rows) == 0:  # an empty class falls back to the nearest present one
                allowed = None
                break
            allowed |= {int(i) for i in med.medoids[rows[0]] if i >= 0}
        assert allowed is None or int(est.index[b]) in allowed
    m.save(tmp_path / "gated")
    assert (tmp_path / "gated" / "medoids_one_bit.pt").is_file()
    m2 = PosebitModel.load(tmp_path / "gated")
    assert m2.soft.proposals == "gated"
    assert torch.equal(m2.one_bit_medoids.medoids, med.medoids)
    e2 = m2.estimate(imgs, j)
    assert torch.equal(e2.index, est.index) and torch.equal(e2.pose, est.pose)
    with pytest.raises(ConfigError, match="proposals"):
        _with_proposals(soft["model"], "hard")


def test_training_chooses_the_proposals_with_the_lower_validation_error(soft):
    rep = soft["report"]
    err = rep["proposals_validation_error_mm"]
    best = min(((k, sg) for k in err for sg in err[k]), key=lambda t: err[t[0]][t[1]])
    assert (rep["proposals"], rep["sigma"]) == best
    assert soft["trained"].soft.proposals == rep["proposals"]
