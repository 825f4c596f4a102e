"""Posebit training through Lightning: learns planted patterns, caches features, resumes identically."""

import numpy as np
import pytest
import torch

pytest.importorskip("lightning")
import cv2  # noqa: E402

from posenet_hybrid.posebits.imageset import load_image_set, save_image_set  # noqa: E402
from posenet_hybrid.posebits.training import PosebitModule, image_features, main  # noqa: E402

NAMES = ["left_bar", "top_bar", "blob"]


def make_set(root, n, seed):
    """Images whose bits each add a distinct pattern at a distinct place, on noise."""
    rng = np.random.default_rng(seed)
    (root / "images").mkdir(parents=True)
    labels = rng.random((n, 3)) < 0.5
    files = []
    for i in range(n):
        img = (rng.random((64, 32, 3)) * 60).astype(np.uint8)
        if labels[i, 0]:
            img[8:56, 4:8] = 230
        if labels[i, 1]:
            img[4:8, 4:28] = 230
        if labels[i, 2]:
            cv2.circle(img, (20, 44), 6, (230, 230, 230), -1)
        f = f"images/{i:04d}.png"
        cv2.imwrite(str(root / f), img)
        files.append(f)
    save_image_set(root, files, NAMES, torch.tensor(labels))
    return labels


def test_image_set_round_trip(tmp_path):
    labels = make_set(tmp_path / "a", 5, 0)
    ds = load_image_set(tmp_path / "a")
    assert ds.names == NAMES and (ds.labels.numpy() == labels).all() and ds.complete().all()
    assert ds.read_images().shape == (5, 64, 32, 3)


def test_features_are_cached(tmp_path):
    make_set(tmp_path / "a", 6, 1)
    F1, y1, _ = image_features(tmp_path / "a", (64, 32), (8, 16), cache_dir=tmp_path / "cache")
    assert len(list((tmp_path / "cache").glob("*.pt"))) == 1
    F2, _, _ = image_features(tmp_path / "a", (64, 32), (8, 16), cache_dir=tmp_path / "cache")
    assert torch.equal(F1, F2) and F1.shape[0] == 6


def test_fit_validate_and_resume(tmp_path):
    make_set(tmp_path / "train", 120, 2)
    make_set(tmp_path / "val", 60, 3)
    common = ["--data.train_dir", str(tmp_path / "train"), "--data.val_dir", str(tmp_path / "val"),
              "--data.image_height", "64", "--data.image_width", "32", "--data.cells", "[8, 16]",
              "--data.cache_dir", str(tmp_path / "cache"), "--trainer.default_root_dir",
              str(tmp_path / "run"), "--model.C", "10", "--model.max_iter", "300"]
    cli = main(["fit", *common])
    metrics = {k: float(v) for k, v in cli.trainer.callback_metrics.items()}
    assert metrics["val/bit_accuracy"] > 0.9, metrics
    for name in NAMES:
        assert f"val/acc/{name}" in metrics
    ckpt = next((tmp_path / "run").rglob("*.ckpt"))
    restored = PosebitModule.load_from_checkpoint(ckpt)
    solved = cli.model.state_dict()
    assert solved["svm.pairwise_weight"].abs().sum() > 0  # a real solution, not the zero init

    def same_weights(model):
        state = model.state_dict()
        return state.keys() == solved.keys() and all(torch.equal(state[k], solved[k]) for k in solved)

    assert same_weights(restored) and bool(restored.fitted)
    # resuming a finished fit for one more epoch keeps the solved model and its metrics
    cli2 = main(["fit", *common, "--trainer.max_epochs", "2", "--ckpt_path", str(ckpt)])
    assert cli2.trainer.current_epoch == 2  # it did run the extra epoch
    assert same_weights(cli2.model)
    resumed = {k: float(v) for k, v in cli2.trainer.callback_metrics.items()}
    val = {k: v for k, v in metrics.items() if k.startswith("val/")}
    assert {k: resumed[k] for k in val} == val
