"""Tracking many sequences: one sequence per worker through ``lightning.Trainer.predict``.

``posenet-hybrid track --sequence A B C --workers N`` spreads the sequences over
``N`` CPU processes (Lightning's ``ddp_spawn`` strategy on the CPU accelerator): a
:class:`SequenceFolders` dataset of sequence folders, Lightning's unrepeated
distributed sampler gives each process its share (every sequence exactly once), and
:meth:`TrackingModule.predict_step` loads one sequence, runs the tracker and writes
its result (``poses.npz``, ``motion.bvh``) itself, so nothing has to travel back to
the main process. One worker (or one sequence) runs the same per-sequence code in
the calling process, without Lightning.

Every sequence is tracked by :func:`track_sequence` with its own freshly built
tracker (the trackers seed their own generators), so the results do not depend on
how the sequences are spread: they are identical to the single-process run as long
as each process uses the same number of torch threads (``threads``; a different
thread count may change float rounding in parallel reductions).
"""

from __future__ import annotations

import logging
import warnings
from dataclasses import dataclass
from pathlib import Path

import torch
from torch.utils.data import DataLoader, Dataset

from ..errors import ConfigError, FormatError
from .registry import TRACKERS, make_tracker
from .result import TrackResult

__all__ = ["SequenceFolders", "TrackingModule", "track_sequence", "write_result",  # noqa: F822
           "output_dirs", "track_many", "BatchItem"]


@dataclass
class BatchItem:
    """What :func:`track_many` did for one sequence.

    Attributes:
        sequence: the sequence folder.
        out: the folder with ``poses.npz`` and ``motion.bvh``.
        frames: number of tracked frames.
        fps: tracking speed (frames per second of wall-clock time, mean over frames 1..T-1).
    """

    sequence: Path
    out: Path
    frames: int
    fps: float


def track_sequence(path: str | Path, tracker: str, config=None, frames: int | None = None,
                   load_kwargs: dict | None = None, progress: bool = False):
    """Load one sequence (synthetic or recording) and track it; returns ``(sequence, TrackResult)``.

    Every sequence starts from its own ``start_pose`` (a recording's ``start_pose.*``; for a
    synthetic sequence of benchmark version 1 the truth of frame 0, as the thesis initialised
    by hand); the tracker never sees the ground truth (:func:`~.driver.run`).

    Args:
        path: the sequence folder.
        tracker: a name of :data:`~.registry.TRACKERS`.
        config: YAML path or dict of tracker settings.
        frames: track only the first ``frames`` frames.
        load_kwargs: passed to :func:`~posenet_hybrid.data.real.load_real_sequence`.
        progress: show the tracker's tqdm progress bar.
    """
    from ..data.real import load_sequence

    seq = load_sequence(path, **(load_kwargs or {}))
    return seq, make_tracker(tracker, seq, config).track(seq, frames=frames, progress=progress)


def write_result(out: str | Path, result, sequence) -> Path:
    """:meth:`~.result.TrackResult.save` into ``out`` with the sequence's skeleton and fps
    (``poses.npz``, ``info.json``, ``motion.bvh``); returns ``out``."""
    return result.save(out, sequence.skeleton, sequence.fps)


def output_dirs(sequences, out: str | Path) -> list[Path]:
    """Result folder of each sequence: ``out`` for one, ``out/<folder name>`` for several
    (a repeated name gets ``_2``, ``_3``, ...)."""
    out = Path(out)
    seqs = [Path(s) for s in sequences]
    if len(seqs) == 1:
        return [out]
    used: set[str] = set()
    dirs = []
    for s in seqs:
        name, k = s.name, 1
        while name in used:
            k += 1
            name = f"{s.name}_{k}"
        used.add(name)
        dirs.append(out / name)
    return dirs


class SequenceFolders(Dataset):
    """Dataset of sequence folders: item ``i`` is ``(i, folder)`` (the work of one predict step)."""

    def __init__(self, sequences):
        self.sequences = [str(s) for s in sequences]

    def __len__(self) -> int:
        return len(self.sequences)

    def __getitem__(self, i: int) -> tuple[int, str]:
        return i, self.sequences[i]


def _first(batch):
    """Collate function of batches of one: the item itself (picklable, for spawned workers)."""
    return batch[0]


def _run_one(path: str, out: Path, tracker: str, config, frames, load_kwargs,
             progress: bool = False) -> BatchItem:
    seq, res = track_sequence(path, tracker, config, frames, load_kwargs, progress)
    write_result(out, res, seq)
    return BatchItem(Path(path), out, len(res.poses), res.fps)


def _tracking_module_class():
    """Build :class:`TrackingModule` (imports lightning, which is slow, only when needed)."""
    import lightning

    class TrackingModule(lightning.LightningModule):
        """A LightningModule whose ``predict_step`` tracks one sequence folder and writes its result.

        Args:
            tracker: a name of :data:`~.registry.TRACKERS`.
            outs: result folder of every dataset index.
            config, frames, load_kwargs: see :func:`track_sequence`.
            threads: torch threads of each worker process (None: leave torch's default).
        """

        def __init__(self, tracker: str, outs, config=None, frames: int | None = None,
                     load_kwargs: dict | None = None, threads: int | None = None):
            super().__init__()
            self.tracker, self.outs, self.config = tracker, [Path(o) for o in outs], config
            self.frames, self.load_kwargs, self.threads = frames, load_kwargs, threads

        def on_predict_start(self) -> None:
            if self.threads is not None:
                torch.set_num_threads(int(self.threads))

        def predict_step(self, batch, batch_idx: int = 0) -> dict:
            i, path = batch
            i = int(i)
            item = _run_one(path, self.outs[i], self.tracker, self.config, self.frames,
                            self.load_kwargs)
            return {"index": i, "frames": item.frames, "fps": item.fps}

    TrackingModule.__module__, TrackingModule.__qualname__ = __name__, "TrackingModule"
    return TrackingModule


def __getattr__(name: str):
    # ``TrackingModule`` is created on first use, so that importing this module (the CLI's
    # single-process path) does not import lightning; spawned workers unpickle it by name.
    if name == "TrackingModule":
        cls = _tracking_module_class()
        globals()["TrackingModule"] = cls
        return cls
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def track_many(sequences, tracker: str, out: str | Path, *, config=None, frames: int | None = None,
               workers: int = 1, threads: int | None = None, load_kwargs: dict | None = None,
               progress: bool = False) -> list[BatchItem]:
    """Track every sequence folder and write its result under ``out`` (see :func:`output_dirs`).

    Args:
        sequences: sequence folders (synthetic or recordings; see
            :func:`~posenet_hybrid.data.real.find_sequences` to expand folders of them).
        tracker: a name of :data:`~.registry.TRACKERS`.
        out: output folder.
        config: YAML path or dict of tracker settings.
        frames: track only the first ``frames`` frames of each sequence.
        workers: processes; more than one (and more than one sequence) runs
            ``lightning.Trainer(accelerator="cpu", devices=min(workers, n), strategy="ddp_spawn")
            .predict`` over a :class:`SequenceFolders` dataset, one sequence per step.
        threads: torch threads per process (None: ``max(1, cpu_count // workers)`` with
            several workers, unchanged with one). Give the same value to compare runs bit for bit.
        load_kwargs: passed to :func:`~posenet_hybrid.data.real.load_real_sequence`.
        progress: tqdm progress bars of the trackers (single process only).

    Returns:
        One :class:`BatchItem` per sequence, in input order.
    """
    if tracker not in TRACKERS:
        raise ConfigError(f"unknown tracker {tracker!r}; available: {', '.join(TRACKERS)}")
    if not (isinstance(workers, int) and workers >= 1):
        raise ConfigError(f"workers must be a positive integer, got {workers!r}")
    seqs = [Path(s) for s in sequences]
    if not seqs:
        raise ConfigError("track_many needs at least one sequence")
    outs = output_dirs(seqs, out)
    n = min(workers, len(seqs))
    if n == 1:
        old = torch.get_num_threads()
        if threads is not None:
            torch.set_num_threads(int(threads))
        try:
            return [_run_one(str(s), o, tracker, config, frames, load_kwargs, progress)
                    for s, o in zip(seqs, outs, strict=True)]
        finally:
            torch.set_num_threads(old)
    import os

    import lightning

    if threads is None:
        threads = max(1, (os.cpu_count() or 1) // n)
    module = __getattr__("TrackingModule")(tracker, outs, config, frames, load_kwargs, threads)
    loader = DataLoader(SequenceFolders(seqs), batch_size=1, shuffle=False, collate_fn=_first)
    log = logging.getLogger("lightning.pytorch")
    level = log.level
    log.setLevel(logging.WARNING)
    try:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=".*(does not have many workers|ddp_spawn|"
                                                      "num_workers).*")
            trainer = lightning.Trainer(accelerator="cpu", devices=n, strategy="ddp_spawn",
                                        logger=False, enable_checkpointing=False,
                                        enable_progress_bar=False, enable_model_summary=False,
                                        use_distributed_sampler=True)
            trainer.predict(module, loader, return_predictions=False)
    finally:
        log.setLevel(level)
    items = []
    for s, o in zip(seqs, outs, strict=True):
        if not (o / "poses.npz").is_file():
            raise FormatError(o / "poses.npz", "a worker did not write its result")
        r = TrackResult.load(o)
        items.append(BatchItem(s, o, len(r), r.fps))
    return items
