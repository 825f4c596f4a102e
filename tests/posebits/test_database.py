"""Posebit MoCap database (§6.3.3, §6.5): normalisation, posebytes, k-medoids, queries, storage."""

import itertools
import math
import os
from pathlib import Path

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from posenet_hybrid.body.kinematics import KinematicChain
from posenet_hybrid.body.motion import Motion
from posenet_hybrid.body.presets import thesis31
from posenet_hybrid.data.procedural import MOTIONS, procedural_motion
from posenet_hybrid.errors import FormatError
from posenet_hybrid.posebits.database import MoCapDatabase, kmedoids, pack_bits, unpack_bits
from posenet_hybrid.posebits.definitions import THESIS_POOL, by_name, evaluate

SKEL = thesis31()
J = {n: i for i, n in enumerate(SKEL.joint_names)}


def random_motion(T: int, seed: int, name: str = "random") -> Motion:
    """Random joint angles within the limits and an arbitrary root rotation and position."""
    g = torch.Generator().manual_seed(seed)
    lo, hi = SKEL.limits(torch.float64)
    x = torch.zeros(T, SKEL.pose_dim, dtype=torch.float64)
    x[:, 6:] = lo[6:] + (hi[6:] - lo[6:]) * torch.rand(T, SKEL.n_dofs, generator=g,
                                                       dtype=torch.float64)
    x[:, :3] = torch.randn(T, 3, generator=g, dtype=torch.float64)
    x[:, 3:6] = 1.2 * torch.randn(T, 3, generator=g, dtype=torch.float64)
    return Motion(SKEL, x, fps=30.0, name=name)


def heading_from_joints(P: torch.Tensor) -> torch.Tensor:
    """Pelvis forward axis from joints alone: hips line × pelvis up (thesis31 rest: e_y × e_z)."""
    left = P[:, J["left_hip"]] - P[:, J["right_hip"]]
    up = P[:, J["spine"]] - P[:, J["root"]]
    f = torch.cross(left, up, dim=-1)
    return f / f.norm(dim=-1, keepdim=True)


@pytest.fixture(scope="module")
def synthetic_db():
    motions = [procedural_motion(k, seconds=3.0, fps=20.0) for k in MOTIONS]
    motions.append(random_motion(120, seed=0))
    return MoCapDatabase.from_motions(motions, [*MOTIONS, "random"])


@pytest.fixture(scope="module")
def mocap_db():
    d = os.environ.get("POSENET_MOCAP_DIR")
    if not d or not Path(d).is_dir():
        pytest.skip("POSENET_MOCAP_DIR is not set to the shared mocap directory")
    return MoCapDatabase.from_mocap_dir(
        d, files=["cmu38_expmap/train/jumping/jumping_1.txt", "cmu_bvh/walk/02_01.bvh",
                  "deepmimic/humanoid3d_roll.txt"], fps=15, progress=False)


def test_normalisation_removes_translation_and_yaw_only():
    m = random_motion(200, seed=4)
    db = MoCapDatabase.from_motions([m])
    P = KinematicChain(SKEL, torch.float64).joint_positions(m.poses)
    f = heading_from_joints(P)
    ok = f[:, :2].norm(dim=-1) > 0.1  # pelvis not pointing straight up or down
    assert ok.sum() > 150
    psi = torch.atan2(f[:, 1], f[:, 0]).numpy()
    R = Rotation.from_euler("z", -psi[:, None]).as_matrix()  # (T, 3, 3)
    expected = np.einsum("tij,tkj->tki", R, (P - P[:, :1]).numpy())
    got = db.joints.double().numpy()
    assert np.allclose(got[ok.numpy()], expected[ok.numpy()], atol=1e-5)


def _check_normalised(db):
    P = db.joints.double()
    assert torch.allclose(P[:, 0], torch.zeros_like(P[:, 0]), atol=1e-6)  # root at the origin
    parents = torch.tensor([max(p, 0) for p in SKEL.parents])
    lengths = (P - P[:, parents]).norm(dim=-1)
    assert torch.allclose(lengths, SKEL.bone_lengths().expand_as(lengths), atol=1e-5)
    f = heading_from_joints(P)
    ok = f[:, :2].norm(dim=-1) > 0.1
    assert torch.allclose(f[ok, 1], torch.zeros_like(f[ok, 1]), atol=1e-5)  # yaw zero
    assert (f[ok, 0] > 0).all()  # facing +x


def test_synthetic_database_is_normalised(synthetic_db):
    _check_normalised(synthetic_db)
    assert synthetic_db.poses.shape == (len(synthetic_db), SKEL.pose_dim)
    assert synthetic_db.categories == sorted([*MOTIONS, "random"])


def test_real_mocap_database_is_normalised(mocap_db):
    _check_normalised(mocap_db)
    assert set(mocap_db.categories) == {"jumping", "walk", "roll"}
    assert mocap_db.sources[0].endswith("jumping_1.txt")
    # frames are every 8th of the 120 fps files
    first = mocap_db.frame[mocap_db.source == 0]
    assert torch.equal(first[:4], torch.tensor([0, 8, 16, 24]))


def test_min_distance_subsampling_against_a_loop():
    m = procedural_motion("walking", seconds=4.0, fps=40.0)
    full = MoCapDatabase.from_motions([m])
    sub = MoCapDatabase.from_motions([m], min_distance=0.05)
    X = full.joints.double().reshape(len(full), -1).numpy()
    keep, last = [0], X[0]
    for i in range(1, len(X)):
        if np.sqrt(((X[i] - last) ** 2).sum() / SKEL.n_joints) >= 0.05:
            keep.append(i)
            last = X[i]
    assert sub.frame.tolist() == keep
    assert 1 < len(keep) < len(full)


def test_posebytes_packing_against_a_loop(synthetic_db):
    pb = list(THESIS_POOL[:10])
    codes = synthetic_db.posebytes(pb)
    bits = evaluate(pb, synthetic_db.joints, SKEL)
    for i in range(len(synthetic_db)):
        v = 0
        for k in range(10):
            if bits[i, k]:
                v += 2 ** k
        assert int(codes[i]) == v
    assert torch.equal(unpack_bits(codes, 10), bits)
    assert torch.equal(pack_bits(bits), codes)


def _cost(D, med):
    return float(D[:, list(med)].min(1).values.sum())


@pytest.mark.parametrize("K", [2, 3])
def test_kmedoids_reaches_the_brute_force_optimum(K):
    for seed in range(25):
        g = torch.Generator().manual_seed(seed)
        X = torch.randn(8, 4, 3, generator=g, dtype=torch.float64)
        X[:4] += 1.0 * torch.randn(1, 1, 3, generator=g, dtype=torch.float64)
        D = torch.cdist(X.reshape(8, -1), X.reshape(8, -1)) / 2.0  # RMS over 4 joints
        best = min(_cost(D, c) for c in itertools.combinations(range(8), K))
        res = kmedoids(D, K)
        assert len(set(res.medoids.tolist())) == K
        assert res.cost == pytest.approx(best, rel=1e-12)
        assert res.cost == pytest.approx(_cost(D, res.medoids.tolist()), rel=1e-12)
        assert torch.equal(res.labels, D[:, res.medoids].argmin(1))


def test_class_medoids(synthetic_db):
    pb = list(THESIS_POOL[:6])
    K = 4
    cm = synthetic_db.class_medoids(pb, K=K)
    codes = synthetic_db.posebytes(pb)
    assert torch.equal(cm.classes, torch.unique(codes))
    assert cm.counts.sum() > 0
    small = 0
    for c, cls in enumerate(cm.classes.tolist()):
        members = [i for i in range(len(synthetic_db)) if int(codes[i]) == cls]
        assert int(cm.sizes[c]) == len(members)
        n = min(K, len(members))
        assert int(cm.counts[c]) == n
        med = cm.medoids[c, :n].tolist()
        assert (cm.medoids[c, n:] == -1).all()
        assert len(set(med)) == n and set(med) <= set(members)
        if len(members) < K:
            small += 1
            assert sorted(med) == members  # small classes keep all their poses
        else:  # the medoids are the k-medoids of the class' RMS joint distances
            X = synthetic_db.joints[members].double().reshape(len(members), -1)
            D = torch.cdist(X, X) / math.sqrt(SKEL.n_joints)
            ref = kmedoids(D, K, seed=0)
            assert sorted(med) == sorted(members[i] for i in ref.medoids.tolist())
    assert small > 0
    assert synthetic_db.class_medoids(pb, K=K) is cm  # cached


def test_query_matches_brute_force(synthetic_db):
    names = [p.name for p in THESIS_POOL]
    all_bits = evaluate(THESIS_POOL, synthetic_db.joints, SKEL).numpy()
    g = torch.Generator().manual_seed(2)
    for _ in range(10):
        pick = torch.randperm(30, generator=g)[:3].tolist()
        cond = {names[i]: bool(torch.rand(1, generator=g) < 0.5) for i in pick}
        got = synthetic_db.query(cond).tolist()
        want = [i for i in range(len(synthetic_db))
                if all(bool(all_bits[i, names.index(n)]) == v for n, v in cond.items())]
        assert got == want
    # Fig. 6.13's query
    q = {"left_ankle_left_of_left_hip": True, "right_ankle_right_of_right_hip": True,
         "left_ankle_far_from_right_ankle": True}
    idx = synthetic_db.query(q)
    bits = synthetic_db.posebits(by_name(list(q)))
    assert bits[idx].all() and (~bits.all(1)).sum() == len(synthetic_db) - len(idx)
    with pytest.raises(KeyError):
        synthetic_db.query({"no_such_bit": True})


def test_save_load_round_trip(synthetic_db, tmp_path):
    synthetic_db.save(tmp_path / "db")
    db = MoCapDatabase.load(tmp_path / "db")
    for k in ("poses", "joints", "source", "frame", "category"):
        assert torch.equal(getattr(db, k), getattr(synthetic_db, k))
    assert db.sources == synthetic_db.sources and db.categories == synthetic_db.categories
    assert torch.equal(db.skeleton.rest_positions, synthetic_db.skeleton.rest_positions)
    assert torch.equal(db.posebytes(THESIS_POOL[:8]), synthetic_db.posebytes(THESIS_POOL[:8]))
    with pytest.raises(FormatError):
        MoCapDatabase.load(tmp_path / "missing")
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "meta.json").write_text("{not json")
    torch.save({}, tmp_path / "bad" / "tensors.pt")
    with pytest.raises(FormatError):
        MoCapDatabase.load(tmp_path / "bad")
