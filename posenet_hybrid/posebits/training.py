"""Lightning training of the posebit classifier (structural SVM over spatial-pyramid HOG, §6.3.2).

:class:`PosebitDataModule` reads :mod:`.imageset` directories, computes the
HOG features once and caches them on disk (keyed by the file list, sizes and
settings). :class:`PosebitModule` holds a :class:`~.ssvm.StructuredSVM`; the SVM
is not trained by gradient steps, so the module uses manual optimisation and
solves the QP in its first training step (all ranks gather the full training
set and solve the same deterministic problem, so multi-device strategies run
unchanged and give the same model). The solved weights are buffers: a
checkpoint resumes to the same model, and per-posebit accuracies are logged in
validation (``val/acc/<posebit>``, ``val/bit_accuracy``, ``val/exact_match``).
Entry points: ``python -m trainers.posebits fit --config configs/posebits/train.yaml``
and ``posenet-hybrid train-posebits`` (the same LightningCLI).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import lightning as L
import torch
from torch.utils.data import DataLoader, TensorDataset

from ..errors import ConfigError
from .hog import SpatialPyramidHOG
from .imageset import load_image_set
from .ssvm import StructuredSVM


def _cache_key(root: Path, files: list[str], settings: dict) -> str:
    h = hashlib.sha1(json.dumps(settings, sort_keys=True).encode())
    for f in files:
        st = (root / f).stat()
        h.update(f"{f}:{st.st_size}:{st.st_mtime_ns}".encode())
    return h.hexdigest()[:16]


def image_features(root: str | Path, image_size=(128, 64), cells=(8, 16, 32), posebits=None,
                   cache_dir: str | Path | None = None, batch: int = 256):
    """HOG features ``(N, d)``, labels ``(N, m)`` and posebit names of an image set.

    Rows with unknown labels (for the chosen posebits) are dropped.

    Args:
        root: :mod:`.imageset` directory.
        image_size: ``(H, W)`` the images are resized to.
        cells: HOG cell sizes in pixels (the spatial pyramid).
        posebits: optional list of posebit names (default: all columns).
        cache_dir: where features are cached (``None``: no cache).
    """
    ds = load_image_set(root)
    names = list(posebits) if posebits else ds.names
    missing = [n for n in names if n not in ds.names]
    if missing:
        raise ConfigError(f"{root}: posebits {missing} are not in labels.csv ({ds.names})")
    cols = torch.tensor([ds.names.index(n) for n in names], dtype=torch.long)
    settings = {"size": list(image_size), "cells": list(cells), "v": 1}
    cache = None
    if cache_dir is not None:
        cache = Path(cache_dir) / f"hog_{_cache_key(ds.root, ds.files, settings)}.pt"
    if cache is not None and cache.exists():
        F = torch.load(cache, weights_only=True)
    else:
        hog = SpatialPyramidHOG(cells=tuple(cells))
        images = ds.read_images(size=tuple(image_size))
        F = torch.cat([hog(images[i:i + batch]) for i in range(0, len(images), batch)])
        if cache is not None:
            cache.parent.mkdir(parents=True, exist_ok=True)
            torch.save(F, cache)
    labels, known = ds.labels[:, cols], ds.known[:, cols]
    keep = known.all(1)
    return F[keep], labels[keep], names


class PosebitDataModule(L.LightningDataModule):
    """Cached HOG features of a training and a validation image set.

    Args:
        train_dir: training :mod:`.imageset` directory.
        val_dir: validation directory (optional).
        image_height, image_width: size the images are resized to.
        cells: HOG cell sizes.
        posebits: posebit names to train (default: all columns of the training set).
        cache_dir: feature cache directory.
        val_batch_size: validation batch size.
    """

    def __init__(self, train_dir: str, val_dir: str | None = None, image_height: int = 128,
                 image_width: int = 64, cells: tuple[int, ...] = (8, 16, 32),
                 posebits: list[str] | None = None, cache_dir: str | None = ".cache/posebits",
                 val_batch_size: int = 1024):
        super().__init__()
        self.save_hyperparameters()
        self.train_set = self.val_set = None
        self.names: list[str] = []

    def _features(self, root):
        hp = self.hparams
        return image_features(root, (hp.image_height, hp.image_width), hp.cells,
                              hp.posebits or (self.names or None), hp.cache_dir)

    def setup(self, stage: str | None = None) -> None:
        if self.train_set is None:
            F, y, self.names = self._features(self.hparams.train_dir)
            self.train_set = TensorDataset(F, y)
        if self.val_set is None and self.hparams.val_dir:
            F, y, _ = self._features(self.hparams.val_dir)
            self.val_set = TensorDataset(F, y)

    @property
    def feature_dim(self) -> int:
        self.setup()
        return self.train_set.tensors[0].shape[1]

    @property
    def n_bits(self) -> int:
        self.setup()
        return self.train_set.tensors[1].shape[1]

    @property
    def posebit_names(self) -> list[str]:
        self.setup()
        return list(self.names)

    def train_dataloader(self):
        # the whole set in one batch: the QP solver needs all examples at once
        return DataLoader(self.train_set, batch_size=len(self.train_set), shuffle=False)

    def val_dataloader(self):
        if self.val_set is None:
            return []
        return DataLoader(self.val_set, batch_size=self.hparams.val_batch_size)


class PosebitModule(L.LightningModule):
    """A :class:`StructuredSVM` trained inside Lightning.

    Args:
        n_bits, feature_dim: sizes (``feature_dim`` 0 = take it from the data module).
        names: posebit names (for the logged metric names).
        C, rescaling, pairwise, max_iter, tol: passed to the SVM (see :class:`StructuredSVM`).
        seed: seed of the solver's example order.
    """

    def __init__(self, n_bits: int = 1, feature_dim: int = 1, names: list[str] | None = None,
                 C: float = 10.0, rescaling: str = "slack", pairwise: bool = True,
                 max_iter: int = 1000, tol: float = 1e-2, seed: int = 0):
        super().__init__()
        self.save_hyperparameters()
        self.automatic_optimization = False
        self.svm = StructuredSVM(n_bits, feature_dim, C=C, rescaling=rescaling, pairwise=pairwise)
        self.register_buffer("fitted", torch.zeros((), dtype=torch.bool))
        self.names = list(names) if names else [f"bit{i}" for i in range(n_bits)]
        # The SVM is solved, not gradient-trained; this parameter only carries a no-op
        # optimizer step so that Lightning's global step (and with it checkpointing) advances.
        self._step_marker = torch.nn.Parameter(torch.zeros(()))

    def configure_optimizers(self):
        return torch.optim.SGD([self._step_marker], lr=0.0)

    def training_step(self, batch, batch_idx):
        F, y = batch
        if self.trainer.world_size > 1:  # every rank solves the same problem on all examples
            F = self.all_gather(F).flatten(0, 1)
            y = self.all_gather(y).flatten(0, 1)
        if not bool(self.fitted):
            gen = torch.Generator().manual_seed(self.hparams.seed)
            self.svm.fit(F, y.bool(), max_iter=self.hparams.max_iter, tol=self.hparams.tol,
                         generator=gen, progress=False)
            self.fitted.fill_(True)
        opt = self.optimizers()
        opt.zero_grad()
        opt.step()
        acc, exact = self.svm.score(F, y.bool())
        self.log("train/bit_accuracy", float(acc), prog_bar=True)
        self.log("train/exact_match", float(exact))

    def validation_step(self, batch, batch_idx):
        F, y = batch
        pred = self.svm.predict(F)
        correct = (pred == y.bool()).float()
        for i, name in enumerate(self.names):
            self.log(f"val/acc/{name}", correct[:, i].mean(), batch_size=len(F))
        self.log("val/bit_accuracy", correct.mean(), prog_bar=True, batch_size=len(F))
        self.log("val/exact_match", correct.all(1).float().mean(), batch_size=len(F))

    def predict_step(self, batch, batch_idx):
        return self.svm.predict(batch[0])


class PosebitCLI:
    """Builds the LightningCLI with the data module's sizes linked into the model."""

    @staticmethod
    def create(args=None, run: bool = True):
        from lightning.pytorch.cli import LightningCLI

        class _CLI(LightningCLI):
            def add_arguments_to_parser(self, parser):
                parser.link_arguments("data.feature_dim", "model.feature_dim",
                                      apply_on="instantiate")
                parser.link_arguments("data.n_bits", "model.n_bits", apply_on="instantiate")
                parser.link_arguments("data.posebit_names", "model.names", apply_on="instantiate")

        return _CLI(PosebitModule, PosebitDataModule, args=args, run=run,
                    trainer_defaults={"accelerator": "cpu", "max_epochs": 1, "logger": False,
                                      "default_root_dir": "runs/posebits",
                                      "enable_model_summary": False},
                    save_config_kwargs={"overwrite": True})


def main(args=None):
    """Run the posebit LightningCLI (``fit``, ``validate``, ``predict``)."""
    return PosebitCLI.create(args)
