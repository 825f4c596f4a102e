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

import json
import logging
import warnings
from dataclasses import dataclass
from pathlib import Path

import torch
from torch.utils.data import DataLoader, Dataset

from ..errors import ConfigError, FormatError
from ..tracking.registry import TRACKERS, make_tracker
from ..tracking.result import TrackResult
from .metrics import mask_iou

__all__ = ["SequenceFolders", "TrackingModule", "track_sequence", "write_result",  # noqa: F822
           "output_dirs", "track_many", "BatchItem", "tracked_mask_iou", "plot_mask_iou"]


@dataclass
class BatchItem:
    """What :func:`track_many` did for one sequence.

    Attributes:
        sequence: the sequence folder.
        out: the folder with ``poses.npz`` and ``motion.bvh``.
        frames: number of tracked frames.
        fps: tracking speed (frames per second of wall-clock time, mean over frames 1..T-1).
        prepare: what the body and start-pose fit did (:func:`prepare_and_track`), or None.
        mask_iou: the tracked body's mask IoU (:func:`tracked_mask_iou`), or None.
    """

    sequence: Path
    out: Path
    frames: int
    fps: float
    prepare: dict | None = None
    mask_iou: dict | None = None


def tracked_mask_iou(sequence, result, every: int = 10) -> dict:
    """The mask IoU of the tracked body at the tracked poses, every ``every``-th frame: the one
    measure of a track that a recording without ground truth has.

    Returns ``{"every", "frames", "per_frame" (F × C), "per_camera" (C,), "mean", "worst_frame",
    "worst"}`` (IoU in [0, 1]; ``None`` for a camera or frame where body and mask are empty),
    the JSON form of :func:`~.runner.tracked_iou_frames`.
    """
    import math

    from .runner import tracked_iou_frames

    frames, per = tracked_iou_frames(sequence, result, every)
    nanmean = lambda *d: torch.nanmean(per, *d) if per.numel() else torch.tensor(math.nan)  # noqa: E731
    frame_mean = nanmean(1) if per.numel() else per.new_empty(0)
    ok = torch.isfinite(frame_mean)
    worst = int(torch.where(ok, frame_mean, torch.inf).argmin()) if bool(ok.any()) else None
    clean = lambda v: None if isinstance(v, float) and math.isnan(v) else v  # noqa: E731
    return {"every": int(every), "frames": frames,
            "per_frame": [[clean(v) for v in row] for row in per.tolist()],
            "per_camera": [clean(v) for v in nanmean(0).tolist()], "mean": clean(float(nanmean())),
            "worst_frame": None if worst is None else frames[worst],
            "worst": None if worst is None else float(frame_mean[worst])}


def plot_mask_iou(iou: dict, path: str | Path, names=None,
                  title: str = "mask IoU of the tracked body") -> Path:
    """Per camera the IoU of :func:`tracked_mask_iou` over the frames (one line per camera, the
    mean dashed); returns ``path`` (PNG)."""
    from .report import pyplot, save_figure

    plt = pyplot()
    per = torch.tensor([[_nan(v) for v in row] for row in iou["per_frame"]], dtype=torch.float64)
    fig, ax = plt.subplots(figsize=(7, 3.2))
    for c in range(per.shape[1] if per.dim() == 2 else 0):
        ax.plot(iou["frames"], per[:, c].numpy(), lw=1, label=names[c] if names else f"camera {c}")
    if per.numel():
        ax.plot(iou["frames"], torch.nanmean(per, 1).numpy(), "k--", lw=1.5, label="mean")
    ax.set_xlabel("frame")
    ax.set_ylabel("IoU")
    ax.set_ylim(0, 1)
    ax.set_title(title)
    ax.legend(fontsize=7, ncol=4, loc="lower left")
    return save_figure(fig, path)


def _nan(v):
    """``None`` → NaN (the JSON form of :func:`tracked_mask_iou` back to numbers)."""
    return float("nan") if v is None else float(v)


def track_sequence(path: str | Path, tracker: str, config=None, frames: int | None = None,
                   load_kwargs: dict | None = None, progress: bool = False, prepare: dict | None = None):
    """Load one sequence (synthetic or recording) and track it; returns ``(sequence, TrackResult)``.

    Every sequence starts from its own ``start_pose`` (a recording's ``start_pose.*``; for a
    synthetic sequence of benchmark version 1 the truth of frame 0, as the thesis initialised
    by hand); the tracker never sees the ground truth (:func:`~posenet_hybrid.tracking.driver.run`).
    With ``prepare`` the body and the start pose are fitted first (:func:`prepare_and_track`).

    Args:
        path: the sequence folder.
        tracker: a name of :data:`~posenet_hybrid.tracking.registry.TRACKERS`.
        config: YAML path or dict of tracker settings.
        frames: track only the first ``frames`` frames.
        load_kwargs: passed to :func:`~posenet_hybrid.data.real.load_real_sequence`.
        progress: show the tracker's tqdm progress bar.
        prepare: keyword arguments of :func:`~posenet_hybrid.tracking.init.prepare`.
    """
    from ..data.real import load_sequence

    seq = load_sequence(path, **(load_kwargs or {}))
    if prepare is not None:
        return prepare_and_track(seq, tracker, config, frames, progress, **prepare)
    return seq, make_tracker(tracker, seq, config).track(seq, frames=frames, progress=progress)


def prepare_and_track(seq, tracker: str, config=None, frames: int | None = None, progress: bool = False,
                      **prepare_kwargs):
    """Fit body and start pose (:func:`~posenet_hybrid.tracking.init.prepare`), report the mask IoU
    of frame 0 per camera before and after (:func:`~.metrics.mask_iou`), then track.

    Returns ``(the prepared sequence, TrackResult)``; ``result.info["prepare"]`` holds the report
    (``iou_before``, ``iou_after`` per camera, what was fitted, seconds, the fitted shape).
    """
    import math

    from ..tracking.init import prepare

    p = prepare(seq, **prepare_kwargs)
    rep = dict(p.report)
    if seq.start_pose is not None:
        rep["iou_before"] = mask_iou(seq.body(), seq.cameras, seq.start_pose, seq.silhouettes[0]).tolist()
    rep["iou_after"] = mask_iou(p.sequence.body(), p.sequence.cameras, p.start_pose,
                                seq.silhouettes[0]).tolist()
    rep = {k: ([None if isinstance(x, float) and math.isnan(x) else x for x in v] if k.startswith("iou")
               else v) for k, v in rep.items()}
    res = make_tracker(tracker, p.sequence, config).track(p.sequence, frames=frames, progress=progress)
    res.info["prepare"] = rep
    return p.sequence, res


def write_result(out: str | Path, result, sequence) -> Path:
    """:meth:`~posenet_hybrid.tracking.result.TrackResult.save` into ``out`` with the sequence's
    skeleton and fps (``poses.npz``, ``info.json``, ``motion.bvh``), and ``body.json`` (the
    recording format's ``{"shape": ...}``) when the body was fitted; returns ``out``."""
    out = Path(out)
    result.save(out, sequence.skeleton, sequence.fps)
    shape = result.info.get("prepare", {}).get("shape")
    if shape is not None:
        (out / "body.json").write_text(json.dumps({"shape": shape}, indent=1) + "\n")
    return out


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
             progress: bool = False, prepare: dict | None = None, iou_every: int = 0) -> BatchItem:
    seq, res = track_sequence(path, tracker, config, frames, load_kwargs, progress, prepare)
    if iou_every:
        res.info["mask_iou"] = tracked_mask_iou(seq, res, iou_every)
    write_result(out, res, seq)
    if iou_every:
        plot_mask_iou(res.info["mask_iou"], out / "mask_iou.png", getattr(seq, "camera_names", None),
                      f"{Path(path).name}: mask IoU of the tracked body ({tracker})")
    return BatchItem(Path(path), out, len(res.poses), res.fps, res.info.get("prepare"),
                     res.info.get("mask_iou"))


def _tracking_module_class():
    """Build :class:`TrackingModule` (imports lightning, which is slow, only when needed)."""
    import lightning

    class TrackingModule(lightning.LightningModule):
        """A LightningModule whose ``predict_step`` tracks one sequence folder and writes its result.

        Args:
            tracker: a name of :data:`~posenet_hybrid.tracking.registry.TRACKERS`.
            outs: result folder of every dataset index.
            config, frames, load_kwargs: see :func:`track_sequence`.
            threads: torch threads of each worker process (None: leave torch's default).
        """

        def __init__(self, tracker: str, outs, config=None, frames: int | None = None,
                     load_kwargs: dict | None = None, threads: int | None = None,
                     prepare: dict | None = None, iou_every: int = 0):
            super().__init__()
            self.tracker, self.outs, self.config = tracker, [Path(o) for o in outs], config
            self.frames, self.load_kwargs, self.threads = frames, load_kwargs, threads
            self.prepare, self.iou_every = prepare, iou_every

        def on_predict_start(self) -> None:
            if self.threads is not None:
                torch.set_num_threads(int(self.threads))

        def predict_step(self, batch, batch_idx: int = 0) -> dict:
            i, path = batch
            i = int(i)
            item = _run_one(path, self.outs[i], self.tracker, self.config, self.frames,
                            self.load_kwargs, prepare=self.prepare, iou_every=self.iou_every)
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
               progress: bool = False, prepare: dict | None = None, iou_every: int = 0) -> list[BatchItem]:
    """Track every sequence folder and write its result under ``out`` (see :func:`output_dirs`).

    Args:
        sequences: sequence folders (synthetic or recordings; see
            :func:`~posenet_hybrid.data.real.find_sequences` to expand folders of them).
        tracker: a name of :data:`~posenet_hybrid.tracking.registry.TRACKERS`.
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
        prepare: keyword arguments of :func:`~posenet_hybrid.tracking.init.prepare` (body and
            start-pose fit before tracking), or None.
        iou_every: ≥ 1: score the tracked body's mask IoU every ``iou_every``-th frame
            (:func:`tracked_mask_iou`: ``info.json``'s ``mask_iou``, ``OUT/mask_iou.png``); 0: not.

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
            return [_run_one(str(s), o, tracker, config, frames, load_kwargs, progress, prepare, iou_every)
                    for s, o in zip(seqs, outs, strict=True)]
        finally:
            torch.set_num_threads(old)
    import os

    import lightning

    if threads is None:
        threads = max(1, (os.cpu_count() or 1) // n)
    module = __getattr__("TrackingModule")(tracker, outs, config, frames, load_kwargs, threads, prepare,
                                           iou_every)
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
        items.append(BatchItem(s, o, len(r), r.fps, r.info.get("prepare"), r.info.get("mask_iou")))
    return items
