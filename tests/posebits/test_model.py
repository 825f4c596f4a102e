"""The posebit model (posebits/model.py), its files and the estimate / retrieve / posebit-model commands."""

import json
import math

import cv2
import numpy as np
import pytest
import torch
from scipy.spatial.distance import cdist
from scipy.spatial.transform import Rotation

from posenet_hybrid.body.formats import read_bvh
from posenet_hybrid.body.kinematics import KinematicChain
from posenet_hybrid.cli import build_parser, main
from posenet_hybrid.data.procedural import MOTIONS, procedural_motion
from posenet_hybrid.errors import FormatError, ShapeError
from posenet_hybrid.posebits.database import MoCapDatabase, pack_bits
from posenet_hybrid.posebits.definitions import FULL_POOL
from posenet_hybrid.posebits.estimate import DETECTOR_JOINTS, estimate_pose, rotate_yaw
from posenet_hybrid.posebits.evaluation import camera_frame_poses, joint_errors_mm
from posenet_hybrid.posebits.files import read_joints2d, write_joints2d
from posenet_hybrid.posebits.fitting import train_posebit_model
from posenet_hybrid.posebits.imageset import load_image_set
from posenet_hybrid.posebits.model import PosebitModel
from posenet_hybrid.posebits.render import render_posebit_images


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """A 3-posebit model from 8 images each of 3 procedural motions, its training image set and
    2D detector joints, and the saved model folder."""
    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("posebit_model")
    motions = [procedural_motion(k, seconds=2.0, fps=10.0) for k in ("walking", "jumping", "arm_circles")]
    model, report = train_posebit_model(motions, n_select=3, per_motion=8, seed=0, progress=False,
                                        out_images=root / "images")
    ds = load_image_set(root / "images" / "train")
    jn = ds.meta["joint_names"]
    j2d = ds.joints2d[:, [jn.index(j) for j in DETECTOR_JOINTS]]
    model.save(root / "model")
    return {"model": model, "report": report, "set": ds, "images": ds.read_images(), "j2d": j2d,
            "dir": root / "model", "root": root}


def test_report_and_selection(tiny):
    m, rep = tiny["model"], tiny["report"]
    assert m.names == rep["selected_gated"] and len(m.names) == 3 == len(set(m.names))
    assert [p.name for p in m.soft.posebits] == rep["selected"] and len(set(rep["selected"])) == 3
    assert all(p.kind != "camera" for p in m.posebits)  # the thesis' SSVM: body posebits
    assert rep["counts"]["train_images"] == 24 == len(tiny["set"])
    assert 0 < rep["counts"]["validation_images"] < 24
    assert all(0.0 <= a <= 1.0 for a in rep["validation_accuracy"].values())
    # the database: 3 motions × 20 frames, min-distance subsampled (0.03 m), with mirrored copies
    raw = MoCapDatabase.from_motions([procedural_motion(k, seconds=2.0, fps=10.0)
                                      for k in ("walking", "jumping", "arm_circles")])
    assert len(raw) == 60 and len(m.database) == 2 * len(raw.subsample(0.03))


def test_save_load_round_trip_gives_identical_predictions(tiny, tmp_path):
    m, imgs, j2d = tiny["model"], tiny["images"], tiny["j2d"]
    meta = json.loads((tiny["dir"] / "model.json").read_text())
    assert meta["format"] == "posenet_hybrid.PosebitModel" and len(meta["posebits"]) == 3
    m2 = PosebitModel.load(tiny["dir"])
    assert m2.posebits == m.posebits and m2.settings() == m.settings()
    assert torch.equal(m2.predict(imgs), m.predict(imgs))
    for a, b in zip(m2.top_k(imgs), m.top_k(imgs), strict=True):
        assert torch.equal(a, b)
    e1, e2 = m.estimate(imgs, j2d, pipeline="gated"), m2.estimate(imgs, j2d, pipeline="gated")
    for k in ("pose", "yaw", "posebits", "index"):
        assert torch.equal(getattr(e1, k), getattr(e2, k)), k
    # without the stored medoids they are recomputed: the same code poses, the same estimates
    (tiny["dir"] / "medoids.pt").rename(tmp_path / "medoids.pt")
    try:
        m3 = PosebitModel.load(tiny["dir"])
        assert torch.equal(m3.medoids.medoids, m.medoids.medoids)
        assert torch.equal(m3.estimate(imgs, j2d, pipeline="gated").pose, e1.pose)
    finally:
        (tmp_path / "medoids.pt").rename(tiny["dir"] / "medoids.pt")


def _brute_force_scores(m2d, P, logw, n_yaw=32):
    """(K, n_yaw) −Σ_i min_j ‖m_i − Proj(Rz(θ) P_kj)‖² + log w_k by loops (Eq. 6.13–6.14, §6.7.3):
    orthographic u = y, v = −z, scaled to the detections' height, bounding boxes centred."""
    h = m2d[:, 1].max() - m2d[:, 1].min()
    c = 0.5 * (m2d.max(0) + m2d.min(0))
    out = np.full((len(P), n_yaw), -np.inf)
    for k in range(len(P)):
        for y in range(n_yaw):
            Q = Rotation.from_euler("z", 2 * math.pi * y / n_yaw).apply(P[k])
            uv = np.stack([Q[:, 1], -Q[:, 2]], 1) * h / (Q[:, 2].max() - Q[:, 2].min())
            uv += c - 0.5 * (uv.max(0) + uv.min(0))
            out[k, y] = -(cdist(m2d, uv) ** 2).min(1).sum() + logw[k]
    return out


def test_estimate_is_the_best_hypothesis_of_the_top_posebytes(tiny):
    m, imgs, j2d = tiny["model"], tiny["images"][:4], tiny["j2d"][:4]
    est = m.estimate(imgs, j2d, pipeline="gated")
    S = m.svm.decision_scores(m.features(imgs))  # (4, 2^m) score of every posebyte, brute force
    top = S.argsort(1, descending=True)[:, :m.n_mix]
    assert torch.equal(pack_bits(est.labelings), top)
    assert torch.equal(est.posebits, est.labelings[:, 0])
    pr = m.proposals(est.labelings, est.scores)
    det = [m.database.skeleton.joint_index(j) for j in DETECTOR_JOINTS]
    lo, hi = m.database.skeleton.limits(torch.float64)
    for b in range(len(imgs)):
        ok = pr.weights[b] > 0
        P = pr.joints[b][ok][:, det].double().numpy()
        bf = _brute_force_scores(j2d[b].double().numpy(), P, np.log(pr.weights[b][ok].double().numpy()))
        k = (pr.index[b][ok] == est.index[b]).nonzero().flatten().tolist()
        y = int(round(float(est.yaw[b]) / (2 * math.pi / 32)))
        assert k, "the chosen pose is not among the weighted proposals"
        assert max(bf[i, y] for i in k) == pytest.approx(bf.max(), rel=1e-4, abs=1e-3)
        ref = rotate_yaw(m.database.poses[est.index[b]][None].double(), est.yaw[b:b + 1].double())[0]
        assert torch.allclose(est.pose[b].double(), ref, atol=1e-5)
        x = est.pose[b].double()
        assert torch.isfinite(x).all() and (x[6:] >= lo[6:] - 1e-6).all() and (x[6:] <= hi[6:] + 1e-6).all()


def test_input_errors(tiny):
    m, imgs, j2d = tiny["model"], tiny["images"][:2], tiny["j2d"][:2]
    with pytest.raises(ShapeError, match="128×64"):
        m.predict(torch.zeros(2, 64, 64, 3, dtype=torch.uint8))
    with pytest.raises(ShapeError, match="uint8"):
        m.predict(imgs.float())
    with pytest.raises(ShapeError, match="15, 2"):
        m.estimate(imgs, j2d[:, :14])
    with pytest.raises(ShapeError, match="2, 15, 2"):
        m.estimate(imgs, j2d[:1])
    bad = j2d.clone()
    bad[0, 3, 0] = float("nan")
    with pytest.raises(ShapeError, match="NaN"):
        m.estimate(imgs, bad)


def _break(d, how):
    mj = d / "model.json"
    meta = json.loads(mj.read_text())
    if how == "bad_json":
        mj.write_text(mj.read_text()[:-20])
    elif how == "foreign_tag":
        mj.write_text(json.dumps({**meta, "format": "something.else"}))
    elif how == "no_model_json":
        mj.unlink()
    elif how == "unknown_joint":
        meta["posebits"][0]["joints"][0] = "left_tail"
        mj.write_text(json.dumps(meta))
    elif how == "wrong_cells":
        meta["settings"]["cells"] = [16, 32]
        mj.write_text(json.dumps(meta))
    elif how == "zero_mixtures":
        meta["settings"]["n_mix"] = 0
        mj.write_text(json.dumps(meta))
    elif how == "truncated_ssvm":
        p = d / "ssvm.pt"
        p.write_bytes(p.read_bytes()[:200])
    elif how == "medoid_out_of_range":
        t = torch.load(d / "medoids.pt", weights_only=True)
        t["medoids"][0, 0] = 10_000
        torch.save(t, d / "medoids.pt")
    elif how == "no_database":
        (d / "database" / "tensors.pt").unlink()


@pytest.mark.parametrize("how", ["bad_json", "foreign_tag", "no_model_json", "unknown_joint", "wrong_cells",
                                 "zero_mixtures", "truncated_ssvm", "medoid_out_of_range", "no_database"])
def test_broken_model_folder_is_a_format_error(tiny, tmp_path, how):
    d = tiny["model"].save(tmp_path / "m")
    _break(d, how)
    with pytest.raises(FormatError) as e:
        PosebitModel.load(d)
    assert str(d) in str(e.value)


def test_foreign_folders_are_format_errors(tiny, tmp_path):
    with pytest.raises(FormatError, match="model.json"):
        PosebitModel.load(tmp_path / "nothing")
    with pytest.raises(FormatError, match="model.json"):  # a MoCapDatabase folder is no model
        PosebitModel.load(tiny["dir"] / "database")


def test_retrieve_matches_the_top_two_posebytes(tiny, tmp_path):
    m, ds = tiny["model"], tiny["set"]
    q = tiny["images"][[0, 9, 20]]
    res = m.retrieve(q, ds, k=5)
    assert res.labels == "annotated"
    codes = pack_bits(ds.labels[:, [ds.names.index(n) for n in m.names]])  # (N,) annotated posebytes
    top2 = m.svm.decision_scores(m.features(q)).argsort(1, descending=True)[:, :2]
    for b in range(3):
        want = [i for i in range(len(ds)) if int(codes[i]) in top2[b].tolist()]
        assert int(res.retrieval.n_matches[b]) == len(want)
        first = [i for i in want if int(codes[i]) == int(top2[b, 0])]
        order = (first + [i for i in want if i not in first])[:5]
        assert res.files[b] == [ds.files[i] for i in order]
    # a plain folder of PNGs: the model's own predictions are the labels
    res = m.retrieve(q[:1], ds.root / "images", k=50)
    pred = pack_bits(m.predict(tiny["images"]))
    assert res.labels == "predicted"
    assert len(res.files[0]) == int(sum(int(c) in top2[0].tolist() for c in pred))


def test_joints_files(tmp_path):
    j = torch.arange(30, dtype=torch.float32).reshape(15, 2)
    assert torch.equal(read_joints2d(write_joints2d(tmp_path / "j.json", j)), j)
    np.save(tmp_path / "j.npy", j[None].numpy())
    assert torch.equal(read_joints2d(tmp_path / "j.npy"), j)
    (tmp_path / "bare.json").write_text(json.dumps(j.tolist()))
    assert torch.equal(read_joints2d(tmp_path / "bare.json"), j)
    np.save(tmp_path / "short.npy", j[:14].numpy())
    with pytest.raises(FormatError, match="15 joints"):
        read_joints2d(tmp_path / "short.npy")
    (tmp_path / "names.json").write_text(json.dumps({"joint_names": ["a"] * 15, "joints2d": j.tolist()}))
    with pytest.raises(FormatError, match="joint_names"):
        read_joints2d(tmp_path / "names.json")


# --------------------------------------------------------------------------- command line
@pytest.mark.parametrize("command", ["estimate", "retrieve", "posebit-model"])
def test_new_commands_take_config_and_device(command):
    sub = build_parser()._subparsers._group_actions[0].choices[command]
    assert {"config", "device"} <= {a.dest for a in sub._actions}


def _query(tiny, tmp_path, b=5):
    img = tmp_path / "query.png"
    cv2.imwrite(str(img), cv2.cvtColor(tiny["images"][b].numpy(), cv2.COLOR_RGB2BGR))
    return img, write_joints2d(tmp_path / "joints.json", tiny["j2d"][b])


def test_cli_estimate(tiny, tmp_path, capsys):
    img, joints = _query(tiny, tmp_path)
    out = tmp_path / "est"
    assert main(["estimate", "--model", str(tiny["dir"]), "--image", str(img), "--joints", str(joints),
                 "--out", str(out)]) == 0
    answers = {line.split(maxsplit=1)[1]: line.split()[0] for line in capsys.readouterr().out.splitlines()
               if line.startswith("  ")}
    m = tiny["model"]
    est = m.estimate(tiny["images"][5:6], tiny["j2d"][5:6])
    assert answers == {p.question: "yes" if v else "no"
                       for p, v in zip(est.posebit_defs, est.posebits[0].tolist(), strict=True)}
    assert est.posebit_defs == m.soft.posebits  # the default pipeline
    pose = torch.tensor(json.loads((out / "pose.json").read_text())["pose"], dtype=torch.float64)
    assert pose.shape == (31,) and torch.allclose(pose, est.pose[0].double(), atol=1e-6)
    chain = KinematicChain(m.database.skeleton, torch.float64)
    P = chain.joint_positions(pose[None])[0]
    bvh = read_bvh(out / "pose.bvh")
    assert len(bvh) == 1
    P_bvh = KinematicChain(bvh.skeleton, torch.float64).joint_positions(bvh.poses)[0]
    names = [n for n in m.database.skeleton.joint_names if not n.endswith("_end")]  # end sites: renamed
    sk, bk = m.database.skeleton.joint_index, bvh.skeleton.joint_index
    assert torch.allclose(P_bvh[[bk(n) for n in names]], P[[sk(n) for n in names]], atol=1e-4)
    J = json.loads((out / "joints.json").read_text())
    assert torch.allclose(torch.tensor(J["positions"], dtype=torch.float64), P, atol=1e-4)


def test_cli_estimate_errors(tiny, tmp_path, capsys):
    img, joints = _query(tiny, tmp_path)
    base = ["estimate", "--model", str(tiny["dir"]), "--image", str(img), "--joints", str(joints),
            "--out", str(tmp_path / "o")]
    assert main([*base[:2], str(tmp_path / "none"), *base[3:]]) == 2
    assert "model.json" in capsys.readouterr().err
    small = tmp_path / "small.png"
    cv2.imwrite(str(small), np.zeros((64, 32, 3), np.uint8))
    assert main([*base[:4], str(small), *base[5:]]) == 2
    assert "128×64" in capsys.readouterr().err
    np.save(tmp_path / "j14.npy", np.zeros((14, 2)))
    assert main([*base[:6], str(tmp_path / "j14.npy"), *base[7:]]) == 2
    assert "15 joints" in capsys.readouterr().err
    np.save(tmp_path / "flat.npy", np.zeros((15, 2)))
    assert main([*base[:6], str(tmp_path / "flat.npy"), *base[7:]]) == 2
    assert "flat.npy" in capsys.readouterr().err  # zero height: the error names the joints file
    assert main([*base[:6], str(tmp_path / "missing.json"), *base[7:]]) == 2


def test_cli_retrieve(tiny, tmp_path, capsys):
    img, _ = _query(tiny, tmp_path)
    out = tmp_path / "ret"
    assert main(["retrieve", "--model", str(tiny["dir"]), "--image", str(img), "--images",
                 str(tiny["set"].root), "--k", "3", "--out", str(out)]) == 0
    got = json.loads((out / "matches.json").read_text())
    ref = tiny["model"].retrieve(tiny["images"][5:6], tiny["set"], k=3)
    assert got["matches"] == ref.files[0] and got["labels"] == "annotated"
    printed = capsys.readouterr().out.split()
    assert all(f in printed for f in got["matches"])
    sheet = cv2.imread(str(out / "retrieval.png"))
    assert sheet.shape[:2] == (128, 64 + 8 + len(got["matches"]) * 68)


def test_cli_posebit_model(tmp_path, capsys):
    out = tmp_path / "m"
    assert main(["posebit-model", "--procedural", "walking", "jumping", "--per-file", "6", "--n-select", "2",
                 "--fps", "10", "--out", str(out)]) == 0
    m = PosebitModel.load(out)
    assert len(m.posebits) == 2 == len(m.soft.posebits)
    raw = MoCapDatabase.from_motions([procedural_motion(k, seconds=4.0, fps=10.0)
                                      for k in ("walking", "jumping")])
    assert len(raw) == 80 and len(m.database) == 2 * len(raw.subsample(0.03))
    with pytest.raises(SystemExit):  # argparse: not a procedural motion
        main(["posebit-model", "--procedural", "flying", "--out", str(out)])


# --------------------------------------------------------------------------- slow: accuracy
@pytest.mark.slow
def test_posebits_help_on_held_out_images():
    """7 procedural motions (60 images each at 20 fps); test images at 0.77 × that rate with other
    views: the posebits beat the majority answer, and their proposals beat 40 uniformly drawn
    database poses (the same budget, Fig. 6.12's 0-posebit baseline)."""
    torch.set_num_threads(1)
    train = [procedural_motion(k, seconds=4.0, fps=20.0) for k in MOTIONS]
    model, rep = train_posebit_model(train, list(MOTIONS), per_motion=60, seed=0, progress=False)
    test = [procedural_motion(k, seconds=4.0, fps=15.4) for k in MOTIONS]
    for m in test:
        m.name += "_test"
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        ds = load_image_set(render_posebit_images(test, tmp, posebits=FULL_POOL, per_motion=20, seed=1))
        imgs = ds.read_images()
    jn = ds.meta["joint_names"]
    j2d = ds.joints2d[:, [jn.index(j) for j in DETECTOR_JOINTS]]
    est = model.estimate(imgs, j2d)
    names = [p.name for p in est.posebit_defs]
    y = ds.labels[:, [ds.names.index(n) for n in names]]
    rate = torch.tensor([rep["train_label_rate"][n] for n in names])
    const = torch.where(rate >= 0.5, y.double().mean(0), 1 - y.double().mean(0))
    assert (est.posebits == y).double().mean() > const.mean() + 0.05
    by = {m.name: m for m in test}
    truth = torch.stack([by[s].poses[f] for s, f in zip(ds.meta["sources"], ds.meta["frames"], strict=True)])
    skel = model.database.skeleton
    gt = camera_frame_poses(truth, torch.tensor(ds.meta["yaw"], dtype=torch.float64), skel)
    chain = KinematicChain(skel, torch.float64)
    det = [skel.joint_index(j) for j in DETECTOR_JOINTS]
    g = torch.Generator().manual_seed(0)
    idx = torch.stack([torch.randperm(len(model.database), generator=g)[:40] for _ in range(len(imgs))])
    uni = estimate_pose(j2d, model.database.poses[idx], torch.full(idx.shape, 1 / 40),
                        candidate_joints=model.database.joints[idx][:, :, det])
    e_bits = joint_errors_mm(chain, est.pose.double(), gt, det).mean()
    e_uni = joint_errors_mm(chain, uni.pose.double(), gt, det).mean()
    assert e_bits < e_uni


# ------------------------------------------------------------------------------- pipeline steps
def test_validation_split_holds_out_the_last_motion_of_large_categories():
    from posenet_hybrid.errors import ConfigError
    from posenet_hybrid.posebits.fitting import validation_split

    names, cats = ["w1", "w2", "w3", "j1", "j2"], ["walk", "walk", "walk", "jump", "jump"]
    sources = ["w1", "w3", "w3", "j2", "w2", "j1"]
    val = validation_split(names, cats, sources, seed=0)
    assert val.tolist() == [False, True, True, False, False, False]      # only walk has ≥ 3
    # no category with 3 motions: a seeded random quarter of the images
    few = validation_split(names[3:], cats[3:], ["j1"] * 40 + ["j2"] * 40, seed=5)
    assert torch.equal(few, torch.rand(80, generator=torch.Generator().manual_seed(5)) < 0.25)
    with pytest.raises(ConfigError, match="too few"):
        validation_split(["a"], ["c"], ["a"], seed=0)


def test_posebit_features_are_hog_plus_a_constant(tiny):
    from posenet_hybrid.posebits.model import posebit_features

    model, images = tiny["model"], tiny["images"][:5]
    F = posebit_features(model.hog, images, batch=2)
    assert F.shape == (5, model.hog.feature_dim() + 1) and bool((F[:, -1] == 1).all())
    torch.testing.assert_close(F[:, :-1], model.hog(images), rtol=0, atol=0)
    torch.testing.assert_close(F, model.features(images), rtol=0, atol=0)
    assert posebit_features(model.hog, images[:0]).shape == (0, model.hog.feature_dim() + 1)
