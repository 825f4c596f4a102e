"""Labelled person images on disk: the format the posebit renderer writes and the trainer reads.

A directory holds::

    labels.csv      header ``image,<posebit 1>,...,<posebit m>``; values 1, 0 or empty (unknown)
    images/...      the image files named in the first column (PNG/JPEG, any size)
    joints2d.npy    optional (N, J, 2) float pixel coordinates of the joints, rows in CSV order
    meta.json       optional: {"posebits": [...definitions...], "sources": [...], ...}

``labels.csv`` is also what ``posenet-hybrid annotate export`` writes, so a
model can be trained on a user's own labelled photographs (its second column,
``annotators``, the number of people who labelled the image, is skipped).
"""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from .._paths import safe_join
from ..errors import FormatError

ANNOTATORS_COLUMN = "annotators"
"""The CSV column after ``image`` that ``annotate export`` writes: how many people labelled the
image (not a posebit; skipped by the readers)."""


@dataclass
class ImageSet:
    """Images with posebit labels.

    Attributes:
        root: the directory.
        files: ``N`` image paths relative to ``root``.
        names: ``m`` posebit names (CSV header order).
        labels: ``(N, m)`` bool.
        known: ``(N, m)`` bool, False where the CSV cell was empty.
        joints2d: optional ``(N, J, 2)`` float pixel coordinates.
        meta: contents of ``meta.json`` (or ``{}``).
    """

    root: Path
    files: list[str]
    names: list[str]
    labels: torch.Tensor
    known: torch.Tensor
    joints2d: torch.Tensor | None = None
    meta: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.files)

    def complete(self) -> torch.Tensor:
        """``(N,)`` bool: rows with every label known."""
        return self.known.all(dim=1)

    def read_images(self, size: tuple[int, int] | None = None, gray: bool = False) -> torch.Tensor:
        """All images as ``uint8`` ``(N, H, W, 3)`` (or ``(N, H, W)`` with ``gray``).

        Args:
            size: ``(height, width)`` to resize to (needed when the files differ in size).
        """
        import cv2

        out = []
        for f in self.files:
            path = self.root / f
            img = cv2.imread(str(path), cv2.IMREAD_COLOR)
            if img is None:
                raise FormatError(path, "unreadable image")
            img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
            if size is not None and img.shape[:2] != tuple(size):
                img = cv2.resize(img, (size[1], size[0]), interpolation=cv2.INTER_AREA)
            if gray:
                img = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
            out.append(img)
        shapes = {a.shape for a in out}
        if len(shapes) > 1:
            raise FormatError(self.root, f"images differ in size {sorted(shapes)}; pass size=(H, W)")
        return torch.from_numpy(np.stack(out)) if out else torch.zeros(0, 1, 1, 3, dtype=torch.uint8)


def load_image_set(root: str | Path) -> ImageSet:
    """Read an :class:`ImageSet` directory (see the module docstring); FormatError on bad files."""
    root = Path(root)
    path = root / "labels.csv"
    if not path.is_file():
        raise FormatError(path, "missing labels.csv")
    with path.open(newline="") as fh:
        rows = list(csv.reader(fh))
    if not rows or len(rows[0]) < 2 or rows[0][0] != "image":
        raise FormatError(path, "header must be 'image,<posebit names...>'", line=1)
    skip = 2 if rows[0][1:2] == [ANNOTATORS_COLUMN] else 1
    names = rows[0][skip:]
    files, labels, known = [], [], []
    for i, row in enumerate(rows[1:], start=2):
        if not row:
            continue
        if len(row) != len(names) + skip:
            raise FormatError(path, f"expected {len(names) + skip} columns, got {len(row)}", line=i)
        vals = [c.strip() for c in row[skip:]]
        bad = [c for c in vals if c not in ("0", "1", "")]
        if bad:
            raise FormatError(path, f"labels must be 1, 0 or empty, got {bad[0]!r}", line=i)
        safe_join(root, row[0], source=path, line=i, field="image")  # names stay inside root
        files.append(row[0])
        labels.append([c == "1" for c in vals])
        known.append([c != "" for c in vals])
    joints = None
    jpath = root / "joints2d.npy"
    if jpath.exists():
        arr = np.load(jpath, allow_pickle=False)
        if arr.ndim != 3 or arr.shape[0] != len(files) or arr.shape[2] != 2:
            raise FormatError(jpath, f"expected shape ({len(files)}, J, 2), got {arr.shape}")
        joints = torch.from_numpy(arr.astype(np.float32))
    meta = {}
    mpath = root / "meta.json"
    if mpath.exists():
        try:
            meta = json.loads(mpath.read_text())
        except json.JSONDecodeError as e:
            raise FormatError(mpath, f"bad JSON: {e.msg}", line=e.lineno) from e
    m = len(names)
    return ImageSet(root, files, names,
                    torch.tensor(labels, dtype=torch.bool).reshape(-1, m),
                    torch.tensor(known, dtype=torch.bool).reshape(-1, m), joints, meta)


def save_image_set(root: str | Path, files: list[str], names: list[str], labels: torch.Tensor,
                   joints2d: torch.Tensor | None = None, meta: dict | None = None) -> Path:
    """Write ``labels.csv`` (+ ``joints2d.npy``, ``meta.json``); the images must already be in ``root``.

    Args:
        labels: ``(N, m)`` bool (all known).
    """
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    with (root / "labels.csv").open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["image", *names])
        for f, row in zip(files, labels.tolist(), strict=True):
            w.writerow([f, *("1" if v else "0" for v in row)])
    if joints2d is not None:
        np.save(root / "joints2d.npy", joints2d.detach().cpu().numpy().astype(np.float32))
    if meta is not None:
        (root / "meta.json").write_text(json.dumps(meta, indent=1))
    return root
