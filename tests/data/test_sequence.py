"""The on-disk sequence format: save/load round trip and FormatError on corrupted files."""

import dataclasses
import json
import shutil

import cv2
import numpy as np
import pytest
import torch

from posenet_hybrid.data import SyntheticSequence
from posenet_hybrid.data.procedural import procedural_motion
from posenet_hybrid.data.sequence import GroundTruth, ImageStack
from posenet_hybrid.data.synth import make_sequence
from posenet_hybrid.errors import FormatError


@pytest.fixture(scope="module")
def seq():
    return make_sequence(procedural_motion("jogging", 0.5, 40), "outdoor", seed=2, frames=6,
                         images=True)


@pytest.fixture(scope="module")
def saved(seq, tmp_path_factory):
    return seq.save(tmp_path_factory.mktemp("seq") / "outdoor_jog")


@pytest.fixture
def copy(saved, tmp_path):
    d = tmp_path / "copy"
    shutil.copytree(saved, d)
    return d


def nan_close(a, b):
    """Same NaN pattern (dropouts) and equal values elsewhere (the loader renormalises)."""
    return torch.equal(torch.isnan(a), torch.isnan(b)) and torch.allclose(
        torch.nan_to_num(a), torch.nan_to_num(b), atol=1e-12)


def rewrite_npz(path, **changes):
    with np.load(path) as z:
        d = {k: z[k] for k in z.files}
    for k, v in changes.items():
        if v is None:
            d.pop(k)
        else:
            d[k] = v
    np.savez(path, **d)


def edit_meta(d, **changes):
    meta = json.loads((d / "meta.json").read_text())
    meta.update(changes)
    (d / "meta.json").write_text(json.dumps(meta))


# --------------------------------------------------------------------------- round trip
def test_files_written(saved):
    names = {p.name for p in saved.iterdir()}
    assert {"meta.json", "cameras.json", "cameras_true.json", "silhouettes.npz", "imu.npz",
            "validation_imu.npz", "ground_truth.npz", "images"} <= names
    assert len(list((saved / "images" / "cam03").glob("*.png"))) == 6
    with np.load(saved / "imu.npz") as z:  # the tracker's stream holds no truth
        assert {"quats", "accel", "names", "fps"} == set(z.files)
    meta = json.loads((saved / "meta.json").read_text())
    assert meta["benchmark_version"] == 1 and meta["suite"] == "outdoor"
    assert meta["camera_imu_offset_frames"] == 1 and meta["image_size"] == [320, 240]
    # silhouettes are stored packed: at most one bit per pixel
    assert (saved / "silhouettes.npz").stat().st_size < 6 * 4 * 240 * 320 / 8


def test_round_trip(seq, saved):
    back = SyntheticSequence.load(saved)
    assert back.fps == seq.fps == 40.0 and len(back) == 6 and back.n_cameras == 4
    for a, b in ((back.cameras, seq.cameras), (back.cameras_true, seq.cameras_true)):
        for k in ("K", "R", "t"):
            assert torch.allclose(getattr(a, k), getattr(b, k), atol=1e-6)
    assert torch.equal(back.silhouettes, seq.silhouettes)
    for a, b in ((back.imu, seq.imu), (back.validation_imu, seq.validation_imu)):
        assert a.names == b.names and nan_close(a.quats, b.quats.to(a.quats.dtype))
        assert torch.allclose(a.accel, b.accel.to(a.accel.dtype))
    gt, g0 = back.ground_truth, seq.ground_truth
    for k in ("poses", "joints", "bone_rotations", "sensor_quats", "R_BS", "rest_positions"):
        assert torch.allclose(getattr(gt, k), getattr(g0, k).double(), atol=1e-12), k
    assert gt.sensor_names == g0.sensor_names
    assert back.rig == seq.rig
    assert torch.equal(back.skeleton.rest_positions, seq.skeleton.rest_positions)
    assert back.meta == json.loads(json.dumps({**seq.meta, "images": True}))
    for t in (0, 5):
        assert np.array_equal(back.images[t], seq.images[t])
    assert back.camera_imu_offset == 1


def test_save_again_without_images(seq, tmp_path):
    plain = dataclasses.replace(seq, images=None)
    d = plain.save(tmp_path / "plain")
    back = SyntheticSequence.load(d)
    assert back.images is None and not (d / "images").exists()


def test_image_stack_from_array():
    a = np.random.default_rng(0).integers(0, 255, (2, 1, 4, 5, 3), dtype=np.uint8)
    s = ImageStack.from_array(a)
    assert len(s) == 2 and np.array_equal(s[-1], a[1]) and np.array_equal(s.array(), a)
    with pytest.raises(IndexError):
        s[2]


# --------------------------------------------------------------------------- errors
def check(d, file, *words):
    with pytest.raises(FormatError) as e:
        SyntheticSequence.load(d)
    msg = str(e.value)
    assert file in msg, msg
    for w in words:
        assert w in msg, msg


def test_missing_files(copy):
    for name in ("meta.json", "cameras.json", "silhouettes.npz", "imu.npz",
                 "validation_imu.npz", "ground_truth.npz"):
        d = copy.parent / f"missing_{name}"
        shutil.copytree(copy, d)
        (d / name).unlink()
        check(d, name, "missing")


def test_bad_meta(copy):
    (copy / "meta.json").write_text("{not json")
    check(copy, "meta.json", "JSON")
    (copy / "meta.json").write_text("[]")
    check(copy, "meta.json")


@pytest.mark.parametrize("change,word", [
    ({"benchmark_version": 3}, "benchmark_version"),
    ({"fps": -1.0}, "fps"),
    ({"suite": "moon"}, "suite"),
    ({"frames": "6"}, "frames"),
    ({"image_size": [320]}, "image_size"),
    ({"frames": 7}, "frames"),
])
def test_meta_fields(copy, change, word):
    edit_meta(copy, **change)
    with pytest.raises(FormatError) as e:
        SyntheticSequence.load(copy)
    assert word in str(e.value) or "shape" in str(e.value)


def test_meta_missing_field(copy):
    meta = json.loads((copy / "meta.json").read_text())
    del meta["camera_imu_offset_frames"]
    (copy / "meta.json").write_text(json.dumps(meta))
    check(copy, "meta.json", "camera_imu_offset_frames")


def test_cameras_mismatch(copy):
    cams = json.loads((copy / "cameras.json").read_text())
    (copy / "cameras.json").write_text(json.dumps(cams[:3]))
    check(copy, "cameras.json", "3 cameras")
    cams[0]["R"] = [[1, 0, 0], [0, 1, 0], [0, 0, 2]]
    (copy / "cameras.json").write_text(json.dumps(cams))
    check(copy, "cameras.json", "rotation")


def test_silhouettes_fields(copy):
    p = copy / "silhouettes.npz"
    rewrite_npz(p, packed=np.zeros((6, 4, 240, 40), np.float32))
    check(copy, "silhouettes.npz", "'packed'", "uint8")
    rewrite_npz(p, packed=np.zeros((6, 4, 240, 39), np.uint8))
    check(copy, "silhouettes.npz", "'packed'", "shape")
    rewrite_npz(p, shape=np.array([6, 4, 240, 321]))
    check(copy, "silhouettes.npz", "'shape'")
    rewrite_npz(p, shape=np.array([6, 4, 240, 320]), packed=None)
    check(copy, "silhouettes.npz", "missing field 'packed'")


def test_ground_truth_fields(copy):
    p = copy / "ground_truth.npz"
    with np.load(p) as z:
        joints, poses, bones = z["joints"], z["poses"], z["bone_rotations"]
    bad = joints.copy()
    bad[2, 3, 1] = np.nan
    rewrite_npz(p, joints=bad)
    check(copy, "ground_truth.npz", "'joints'", "NaN")
    rewrite_npz(p, joints=joints, bone_rotations=bones[:, :3])
    check(copy, "ground_truth.npz", "'bone_rotations'", "shape")
    rewrite_npz(p, bone_rotations=bones, poses=poses.astype(np.int64))
    check(copy, "ground_truth.npz", "'poses'", "floating")
    rewrite_npz(p, poses=None)
    check(copy, "ground_truth.npz", "missing field 'poses'")


def test_ground_truth_unit_quaternions(copy):
    p = copy / "ground_truth.npz"
    with np.load(p) as z:
        q = z["sensor_quats"] * 1.1
    rewrite_npz(p, sensor_quats=q)
    with pytest.raises(FormatError, match="sensor_quats"):
        GroundTruth.load(p)


def test_imu_fields(copy):
    p = copy / "imu.npz"
    with np.load(p) as z:
        names, quats, accel = z["names"], z["quats"], z["accel"]
    rewrite_npz(p, names=names[::-1].copy())
    check(copy, "imu.npz", "'names'")
    rewrite_npz(p, names=names, quats=quats[:5], accel=accel[:5])
    check(copy, "imu.npz", "'quats'", "5 frames")
    rewrite_npz(p, quats=quats, accel=accel[:, :, :2])
    check(copy, "imu.npz", "'accel'")
    rewrite_npz(p, accel=accel)
    bad = quats.copy()
    bad[1, 0, 2] = np.nan  # a partial NaN is not a dropout
    rewrite_npz(p, quats=bad)
    check(copy, "imu.npz", "quats")


def test_corrupted_npz_bytes(copy):
    (copy / "ground_truth.npz").write_bytes(b"PK\x03\x04 definitely not a zip")
    check(copy, "ground_truth.npz", "npz")


def test_images_checked(copy):
    (copy / "images" / "cam01" / "000004.png").unlink()
    check(copy, "cam01", "PNG")
    cv2.imwrite(str(copy / "images" / "cam01" / "000004.png"), np.zeros((10, 10, 3), np.uint8))
    seq = SyntheticSequence.load(copy)  # folder and count are fine; the frame is read lazily
    with pytest.raises(FormatError, match="000004.png"):
        seq.images[4]
    assert seq.images[3].shape == (4, 240, 320, 3)
