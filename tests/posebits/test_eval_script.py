"""The posebits evaluation (scripts/eval_posebits.py) and its helpers (posebits.evaluation)."""

import importlib.util
import itertools
import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from posenet_hybrid.body.kinematics import KinematicChain
from posenet_hybrid.body.mesh import BodyMesh
from posenet_hybrid.body.presets import thesis31
from posenet_hybrid.data.procedural import procedural_motion
from posenet_hybrid.errors import ShapeError
from posenet_hybrid.posebits.database import normalise_poses
from posenet_hybrid.posebits.estimate import DETECTOR_JOINTS, estimate_pose, rotate_yaw
from posenet_hybrid.posebits.evaluation import (
    camera_frame_poses,
    independent_top_k,
    joint_errors_mm,
    stacked_margins,
    wrap_angle,
)
from posenet_hybrid.posebits.render import render_sample
from posenet_hybrid.posebits.ssvm import StructuredSVM

SCRIPT = Path(__file__).resolve().parents[2] / "scripts" / "eval_posebits.py"
KEYS = ("accuracy_mean", "accuracy_per_posebit", "error_mm_by_num_posebits", "error_mm_selected10",
        "error_mm_random10_mean", "error_mm_gt10", "error_mm_by_category", "fps")
PNGS = ("fig6_9.png", "fig6_10.png", "fig6_11.png", "fig6_12.png")


def _script():
    spec = importlib.util.spec_from_file_location("eval_posebits", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _numbers(v):
    if isinstance(v, dict):
        return [x for w in v.values() for x in _numbers(w)]
    if isinstance(v, list):
        return [x for w in v for x in _numbers(w)]
    return [v]


def _check_outputs(out: Path, summary: dict, n_curve: int = 16):
    on_disk = json.loads((out / "summary.json").read_text())
    for k in KEYS:
        assert k in on_disk, k
        vals = _numbers(on_disk[k])
        assert vals and all(isinstance(x, (int, float)) and math.isfinite(x) for x in vals), k
    assert len(on_disk["accuracy_per_posebit"]) == 39  # the thesis' 30 + 9 camera posebits
    for arm, m in on_disk["metrics"].items():  # three finite metrics for every arm
        assert set(m) == {"camera", "yaw_free", "procrustes"}, arm
        assert all(math.isfinite(v) and v >= 0 for v in m.values()), arm
    assert len(on_disk["selected"]) == len(on_disk["selection_validation_error_mm"]) - 1
    assert "error_mm_same_budget" in on_disk
    assert all(0.0 <= a <= 1.0 for a in on_disk["accuracy_per_posebit"].values())
    assert len(on_disk["error_mm_by_num_posebits"]) == n_curve
    assert on_disk["train_files"] and on_disk["test_files"]
    assert not set(on_disk["train_files"]) & set(on_disk["test_files"])
    assert on_disk["fps"] > 0
    for p in PNGS:
        assert (out / p).stat().st_size > 1000, p
    assert "Fig. 6.9" in (out / "summary.md").read_text()
    assert summary["error_mm_selected10"] == on_disk["error_mm_selected10"]


# ------------------------------------------------------------------------------- helpers
def _brute_top_k(s: torch.Tensor, n: int):
    """Every posebyte scored by Σ a_i s_i (a = ±1), sorted: the reference for independent_top_k."""
    m = s.shape[1]
    table = torch.tensor(list(itertools.product([0, 1], repeat=m)), dtype=torch.bool)
    scores = (table.double() * 2 - 1) @ s.double().T  # (2^m, B)
    order = scores.argsort(0, descending=True)[:n].T  # (B, n)
    return table[order], torch.gather(scores.T, 1, order)


@pytest.mark.parametrize("m,n", [(1, 1), (1, 2), (3, 4), (6, 4), (6, 64), (9, 7)])
def test_independent_top_k_matches_enumeration(m, n):
    s = torch.randn(20, m, generator=torch.Generator().manual_seed(m * 31 + n), dtype=torch.float64)
    lab, sc = independent_top_k(s, n)
    ref_lab, ref_sc = _brute_top_k(s, n)
    assert lab.shape == (20, n, m) and sc.shape == (20, n)
    torch.testing.assert_close(sc, ref_sc)
    assert torch.equal(lab, ref_lab)


def test_independent_top_k_of_one_bit_svms_equals_ssvm_without_pairwise_term():
    # per-bit SVM weights stacked into an m-bit SSVM without co-occurrence term: same ranking
    g = torch.Generator().manual_seed(3)
    F = torch.randn(15, 8, generator=g)
    W = torch.randn(5, 8, generator=g)
    ones = []
    for w in W:
        svm = StructuredSVM(1, 8, pairwise=False)
        svm.unary_weight.copy_(w[None])
        ones.append(svm)
    big = StructuredSVM(5, 8, pairwise=False)
    big.unary_weight.copy_(W)
    lab, sc = independent_top_k(stacked_margins(ones, F), 4)
    ref_lab, ref_sc = big.top_k(F, 4)
    assert torch.equal(lab, ref_lab)
    torch.testing.assert_close(sc, ref_sc, rtol=1e-5, atol=1e-5)


def test_independent_top_k_rejects_bad_n():
    with pytest.raises(ShapeError):
        independent_top_k(torch.zeros(2, 2), 5)
    with pytest.raises(ShapeError):
        independent_top_k(torch.zeros(2, 2), 0)


def test_joint_errors_closed_form():
    tpl = thesis31()
    chain = KinematicChain(tpl, torch.float64)
    x = normalise_poses(procedural_motion("kicks", 1.0, fps=10).poses, tpl)
    moved = x.clone()
    moved[:, :3] += 0.7  # another root translation: root-centred error stays 0
    assert float(joint_errors_mm(chain, moved, x).abs().max()) < 1e-6
    # turned by π about the vertical through the root: each joint moves by 2 × its horizontal radius
    P = chain.joint_positions(x)
    P = P - P[:, :1]
    want = 1000 * (2 * P[..., :2].norm(dim=-1)).mean(-1)
    got = joint_errors_mm(chain, rotate_yaw(x, torch.full((len(x),), math.pi, dtype=x.dtype)), x)
    torch.testing.assert_close(got, want, rtol=1e-6, atol=1e-4)


def test_camera_frame_pose_explains_the_rendered_joints():
    """The pose of camera_frame_poses, fitted to the renderer's 2D joints over 360 yaws, is found
    at yaw ≈ 0: the renderer's camera and the estimator's frame agree (no mirror, no offset)."""
    tpl = thesis31()
    motion = procedural_motion("turning", 3.0, fps=10)
    mesh, chain = BodyMesh(motion.skeleton), KinematicChain(motion.skeleton, torch.float64)
    rng = np.random.default_rng(5)
    det = [tpl.joint_index(j) for j in DETECTOR_JOINTS]
    diffs = []
    for f in (3, 11, 19, 27):
        pose = motion.poses[f]
        _, j2d, phi = render_sample(mesh, chain, pose, rng)
        gt = camera_frame_poses(pose[None], torch.tensor([phi]), tpl)
        est = estimate_pose(torch.from_numpy(j2d)[det][None].float(), gt[None].float(), torch.ones(1, 1),
                            n_yaw=360, model_joints=DETECTOR_JOINTS)
        diffs.append(abs(math.degrees(float(wrap_angle(est.yaw.double())))))
    assert max(diffs) < 20.0 and sorted(diffs)[1] < 8.0, diffs


# --------------------------------------------------------------------------------- script
def test_split_files_holds_out_last_file_per_category(tmp_path):
    mod = _script()
    files = [tmp_path / c / f"{c}_{i}.txt" for c in ("walking", "soccer") for i in (1, 2, 3)]
    files.append(tmp_path / "single" / "single_1.txt")
    train, test = mod.split_files(files, None)
    assert sorted(p.name for p in test) == ["soccer_3.txt", "walking_3.txt"]
    assert len(train) == 5 and not set(train) & set(test)
    assert mod.category_of(files[0]) == "walking"


@pytest.mark.slow
def test_eval_script_quick_procedural(tmp_path):
    mod = _script()
    summary = mod.main(["--quick", "--procedural", "--out", str(tmp_path)])
    _check_outputs(tmp_path, summary)


@pytest.mark.slow
def test_eval_script_quick_real_mocap(tmp_path, mocap):
    mod = _script()
    root = mocap / "cmu38_expmap" / "train"
    files = [root / "walking" / f"walking_{i}.txt" for i in (1, 4, 5)] + [
        root / "jumping" / f"jumping_{i}.txt" for i in (3, 4)]
    out = tmp_path / "out"
    summary = mod.main(["--quick", "--mocap", *map(str, files), "--out", str(out)])
    _check_outputs(out, summary)
    assert sorted(Path(f).name for f in summary["test_files"]) == ["jumping_4.txt", "walking_5.txt"]
