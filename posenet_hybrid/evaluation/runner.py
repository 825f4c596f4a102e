"""The one evaluation runner: sequences × trackers × settings → results, metrics, tables and plots.

The CLI (``posenet-hybrid track`` / ``evaluate``), the demo and every evaluation script
run their experiments through :func:`run_experiment`::

    exp = run_experiment([seq_a, seq_b], ["video-local", "lht"], out="runs/eval",
                         configs={"lht": {"per_camera": 80}})
    print(exp.table())          # markdown, one row per (sequence, tracker)
    exp.plot_curves()           # error_curves_<sequence>.png, error_histogram.png

Each (sequence, tracker) pair is tracked by a freshly built tracker through
:func:`~posenet_hybrid.tracking.driver.run` (which hands the tracker only the observed
inputs), scored by :func:`~.report.evaluate_sequence` (against the ground truth where the
sequence has one, else against its recorded IMUs) and, with ``out``, saved to
``out/<sequence>/<tracker>/`` (``poses.npz``, ``info.json``, ``motion.bvh``,
``metrics.json``). :func:`evaluate_result` scores a saved result folder.

Errors in degrees and millimetres; what "error" means per suite: :func:`headline_error`.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import torch

from ..errors import ConfigError
from ..tracking.registry import make_tracker
from ..tracking.result import TrackResult
from .report import (
    evaluate_sequence,
    plot_error_curves,
    plot_error_histogram,
    sensor_errors,
    tracker_label,
    write_metrics,
)

__all__ = ["Experiment", "Run", "evaluate_result", "headline_error", "mask_iou_metrics", "run_experiment",
           "tracked_body", "tracked_iou_frames", "truth_mask_iou"]


def headline_error(metrics: dict) -> tuple[str, float]:
    """The error a table shows first: d_quat of the validation sensors (Eq. 5.40) where the
    sequence has them (outdoor suite), else the mean d_ang of the tracking sensors (Eq. 4.29)."""
    if "validation_mean_deg" in metrics:
        return "validation d_quat (deg)", metrics["validation_mean_deg"]
    return "tracking d_ang (deg)", metrics.get("mean_deg", math.nan)


def tracked_skeleton(result: TrackResult):
    """The skeleton the result was tracked with (``info["body"]``, e.g. a fitted body), or None."""
    rest = result.info.get("body", {}).get("rest_positions")
    if rest is None:
        return None
    from ..body.presets import thesis31

    return thesis31().with_rest_positions(torch.tensor(rest, dtype=torch.float64), name="thesis31_tracked")


def tracked_body(sequence, result: TrackResult):
    """The :class:`~posenet_hybrid.body.mesh.BodyMesh` the result was tracked with
    (``info["body"]``: rest positions and part radii ``{bone: factor}``, e.g. a fitted body),
    else the sequence's."""
    from ..body.mesh import BodyMesh

    skel, radii = tracked_skeleton(result), result.info.get("body", {}).get("radius_scale")
    if skel is None:
        return sequence.body()
    return BodyMesh(skel, shape=radii)


def tracked_iou_frames(sequence, result: TrackResult, every: int) -> tuple[list[int], torch.Tensor]:
    """Frames ``0, every, 2·every, …`` of ``result`` and the IoU ``(F, C)`` of the tracked body
    (:func:`tracked_body`) at them with the sequence's silhouettes (:func:`~.metrics.mask_iou_frames`)."""
    from .metrics import mask_iou_frames

    if every < 1:
        raise ConfigError(f"every must be ≥ 1, got {every}")
    frames = list(range(0, result.poses.shape[0], every))
    return frames, mask_iou_frames(tracked_body(sequence, result), sequence.cameras, result.poses,
                                   sequence.silhouettes, frames)


def mask_iou_metrics(sequence, result: TrackResult, every: int = 5) -> dict:
    """Mask IoU of the tracked body with the sequence's silhouettes (:func:`~.metrics.mask_iou_frames`).

    Frames ``0, every, 2·every, …`` of the result. Keys: ``mask_iou`` (mean over those frames
    and the cameras), ``mask_iou_per_camera``, ``mask_iou_min_frame`` (the worst frame's mean),
    ``mask_iou_frames``, ``mask_iou_per_frame`` (``F × C``, NaN where body and mask are empty);
    ``start_mask_iou`` (frame 0 of the sequence's own start pose and body,
    what the tracker is given before any fit) where the sequence has a start pose; and on a
    synthetic sequence ``truth_mask_iou`` (the subject's body at the true poses, the same
    frames: what the noise of the masks leaves).
    """
    from .metrics import mask_iou

    frames, per = tracked_iou_frames(sequence, result, every)
    nanmean = lambda t, *d: (torch.nanmean(t, *d) if t.numel() else torch.tensor(math.nan))  # noqa: E731
    out = {"mask_iou": float(nanmean(per)), "mask_iou_per_camera": nanmean(per, 0).tolist(),
           "mask_iou_min_frame": float(nanmean(per, 1).min()) if frames else math.nan,
           "mask_iou_frames": frames, "mask_iou_per_frame": per.tolist()}
    if getattr(sequence, "start_pose", None) is not None:
        out["start_mask_iou"] = float(nanmean(mask_iou(sequence.body(), sequence.cameras,
                                                       sequence.start_pose, sequence.silhouettes[0])))
    if getattr(sequence, "ground_truth", None) is not None:
        out["truth_mask_iou"] = truth_mask_iou(sequence, frames)
    return out


def truth_mask_iou(sequence, frames) -> float:
    """Mean mask IoU of a synthetic sequence's subject body at its true poses on ``frames``
    (:func:`~.metrics.mask_iou_frames`): what the noise of its masks leaves of a perfect track."""
    from ..body.mesh import BodyMesh
    from ..body.presets import thesis31
    from .metrics import mask_iou_frames

    gt = sequence.ground_truth
    sk = thesis31().with_rest_positions(gt.rest_positions.double(), name="subject")
    subject = BodyMesh(sk, shape=dict(zip(sk.bone_names, gt.radius_scale.double().tolist(), strict=True)))
    per = mask_iou_frames(subject, sequence.cameras, gt.poses.double(), sequence.silhouettes, frames)
    return float(torch.nanmean(per)) if per.numel() else math.nan


def evaluate_result(sequence, result: TrackResult, iou_every: int = 0) -> dict:
    """Metrics of ``result`` on ``sequence`` (:func:`~.report.evaluate_sequence`) plus the
    tracker's name, the sequence's, the flagged frames and the events; with ``iou_every`` ≥ 1
    also the mask IoU of every ``iou_every``-th frame (:func:`mask_iou_metrics`; rendering
    costs ~15 ms a camera and frame at 320×240)."""
    if result.poses.shape[0] > sequence.n_frames:
        raise ConfigError(f"the result has {result.poses.shape[0]} frames, the sequence "
                          f"{sequence.n_frames}")
    if result.poses.shape[1] != sequence.skeleton.pose_dim:
        raise ConfigError(f"the result's poses have {result.poses.shape[1]} numbers, the sequence's "
                          f"body {sequence.skeleton.pose_dim}")
    m = evaluate_sequence(sequence, result.poses, result.fps, tracked_skeleton(result))
    m["tracker"] = result.tracker or "tracker"
    m["sequence"] = sequence.name
    m["flagged_frames"] = [int(t) for t in result.flagged.nonzero().flatten().tolist()]
    m["events"] = {str(k): v for k, v in result.events.items()}
    # the hybrid tracker's losses and recoveries (tracking.hybrid): counts print, frames listed
    m["loss_frames"] = sorted(int(k) for k, e in result.events.items() if "loss" in e)
    m["losses"] = len(m["loss_frames"])
    m["recoveries"] = sum(e.get("recovery") == "particles" for e in result.events.values())
    if iou_every:
        m.update(mask_iou_metrics(sequence, result, iou_every))
    return m


@dataclass
class Run:
    """One tracked (sequence, tracker) pair: the sequence, the result, its metrics, wall time."""

    sequence: object
    tracker: str
    result: TrackResult
    metrics: dict
    wall_s: float

    @property
    def error(self) -> float:
        return headline_error(self.metrics)[1]


@dataclass
class Experiment:
    """What :func:`run_experiment` did: every :class:`Run`, in sequence-major order."""

    runs: list[Run] = field(default_factory=list)
    out: Path | None = None

    def get(self, sequence: str, tracker: str) -> Run:
        for r in self.runs:
            if r.sequence.name == sequence and r.tracker == tracker:
                return r
        raise KeyError((sequence, tracker))

    @property
    def trackers(self) -> list[str]:
        return list(dict.fromkeys(r.tracker for r in self.runs))

    @property
    def sequences(self) -> list:
        seen: dict[str, object] = {}
        for r in self.runs:
            seen.setdefault(r.sequence.name, r.sequence)
        return list(seen.values())

    def average(self, tracker: str, key: str) -> float:
        """Mean of ``metrics[key]`` over the sequences tracked by ``tracker``."""
        vals = [r.metrics[key] for r in self.runs if r.tracker == tracker and r.metrics.get(key) is not None]
        return sum(vals) / len(vals) if vals else math.nan

    def table(self, average: bool = True) -> str:
        """Markdown table: sequence, tracker (thesis label), frames, error, MPJPE, τ45, fps."""
        kind = headline_error(self.runs[0].metrics)[0] if self.runs else "error (deg)"
        lines = [f"| sequence | tracker | frames | {kind} | MPJPE (mm) | τ(45°) % | frames/s |",
                 "|---|---|---:|---:|---:|---:|---:|"]
        fmt = lambda v, p=1: "–" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.{p}f}"
        iou = any("mask_iou" in r.metrics for r in self.runs)
        if iou:
            lines[0] += " mask IoU start → tracked (truth) |"
            lines[1] += "---:|"
        for r in self.runs:
            m = r.metrics
            lines.append(f"| {r.sequence.name} | {tracker_label(r.tracker)} | {m['frames']} | "
                         f"{fmt(r.error)} | {fmt(m.get('mpjpe_mm'))} | {fmt(m.get('tau45_percent'))} | "
                         f"{fmt(m.get('fps'), 2)} |"
                         + (f" {fmt(m.get('start_mask_iou'), 2)} → {fmt(m.get('mask_iou'), 2)} "
                            f"({fmt(m.get('truth_mask_iou'), 2)}) |" if iou else ""))
        if average and len(self.sequences) > 1:
            for t in self.trackers:
                err = [r.error for r in self.runs if r.tracker == t]
                avg = lambda k, p=1, t=t: fmt(self.average(t, k), p)
                lines.append(f"| **average** | {tracker_label(t)} | | {fmt(sum(err) / len(err))} | "
                             f"{avg('mpjpe_mm')} | {avg('tau45_percent')} | {avg('fps', 2)} |"
                             + (f" {avg('start_mask_iou', 2)} → {avg('mask_iou', 2)} "
                                f"({avg('truth_mask_iou', 2)}) |" if iou else ""))
        return "\n".join(lines)

    def curves(self, sequence, which: str | None = None) -> dict[str, torch.Tensor]:
        """Tracker → ``(T, S)`` per-frame sensor errors (degrees) on ``sequence``: the validation
        sensors where it has them, else the tracking sensors (``which`` to choose)."""
        which = which or ("validation" if sequence.rig is not None and sequence.rig.validation
                          else "tracking")
        return {r.tracker: sensor_errors(sequence, r.result.poses, which)
                for r in self.runs if r.sequence is sequence}

    def plot_curves(self, out: str | Path | None = None, curves: str = "error_curves_{sequence}.png",
                    histogram: str | None = "error_histogram.png", title: str | None = None) -> list[Path]:
        """Per sequence a figure of the error curves (one panel per sensor, one line per tracker,
        loss/recovery events marked) and the histogram of all errors; returns the paths.

        Args:
            out: the folder (default: the experiment's ``out``, else the current one).
            curves: file name of a sequence's curves, ``{sequence}`` its name.
            histogram: file name of the histogram over every sequence (frames from the first
                scored one), or None for none.
            title: title of the curves, ``{sequence}`` and ``{which}`` ("tracking" or
                "validation" sensors) filled in (default: "<sequence>: <which> sensor error per frame").
        """
        out = Path(out or self.out or ".")
        out.mkdir(parents=True, exist_ok=True)
        paths, hist = [], {}
        for seq in self.sequences:
            per = self.curves(seq)
            which = "validation" if seq.rig.validation else "tracking"
            f0 = 1 if int(seq.meta.get("benchmark_version", 1)) == 1 else 0
            marks = {r.tracker: sorted(r.result.events) for r in self.runs if r.sequence is seq}
            name = (title or "{sequence}: {which} sensor error per frame").format(sequence=seq.name,
                                                                                 which=which)
            paths.append(plot_error_curves(per, seq.rig.names(which), out / curves.format(sequence=seq.name),
                                           seq.fps, title=name, marks=marks))
            for k, e in per.items():
                hist.setdefault(k, []).append(e[f0:])
        if histogram is not None:
            paths.append(plot_error_histogram({k: torch.cat(v) for k, v in hist.items()}, out / histogram))
        return paths

    def summary(self) -> dict:
        """JSON-ready: per sequence and tracker the metrics, and the per-tracker averages."""
        keys = ("mean_deg", "std_deg", "tau45_percent", "mpjpe_mm", "validation_mean_deg", "fps",
                "mask_iou", "start_mask_iou", "truth_mask_iou")
        return {"sequences": {s.name: {r.tracker: {**r.metrics, "wall_s": r.wall_s}
                                       for r in self.runs if r.sequence is s} for s in self.sequences},
                "average": {t: {k: self.average(t, k) for k in keys} for t in self.trackers}}

    def write_summary(self, out: str | Path | None = None) -> Path:
        out = Path(out or self.out or ".")
        out.mkdir(parents=True, exist_ok=True)
        p = out / "summary.json"
        p.write_text(json.dumps(_finite(self.summary()), indent=1) + "\n")
        return p


def _finite(x):
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_finite(v) for v in x]
    return None if isinstance(x, float) and not math.isfinite(x) else x


def run_experiment(sequences, trackers, out: str | Path | None = None, configs: dict | None = None,
                   frames: int | None = None, progress: bool = True, save: bool = True,
                   prepare: dict | None = None, iou_every: int = 0) -> Experiment:
    """Track every sequence with every tracker and score each result.

    Args:
        sequences: :class:`~posenet_hybrid.data.types.Sequence` objects (synthetic with their
            ground truth, or recordings).
        trackers: names of :data:`~posenet_hybrid.tracking.registry.TRACKERS`.
        out: where to write each result (``out/<sequence>/<tracker>/``) and ``metrics.json``;
            None keeps everything in memory.
        configs: tracker name → settings (dict or YAML path); a name not given uses the
            dataclass defaults.
        frames: track only the first ``frames`` frames of each sequence.
        progress: the trackers' progress bars.
        save: with ``out``, write the result folders.
        prepare: keyword arguments of :func:`~posenet_hybrid.tracking.init.prepare` (``body``,
            ``start``, ``fit``, ``search``): body and start pose fitted once per sequence before
            its trackers run (``info["prepare"]`` of each result says what was done); None: the
            sequence's own body and start pose.
        iou_every: ≥ 1: also score the mask IoU of every ``iou_every``-th frame
            (:func:`mask_iou_metrics`; the table gains its columns); 0: none.

    Returns:
        :class:`Experiment`.
    """
    trackers = list(trackers)
    if not trackers:
        raise ConfigError("run_experiment needs at least one tracker")
    configs = dict(configs or {})
    exp = Experiment(out=None if out is None else Path(out))
    for seq in sequences:
        tracked, report = seq, None
        if prepare is not None:
            from ..tracking.init import prepare as prepare_sequence

            p = prepare_sequence(seq, **prepare)
            tracked, report = p.sequence, _finite(p.report)
        for name in trackers:
            trk = make_tracker(name, tracked, configs.get(name))
            t0 = time.perf_counter()
            res = trk.track(tracked, frames=frames, progress=progress)
            wall = time.perf_counter() - t0
            if report is not None:
                res.info["prepare"] = report
            m = evaluate_result(seq, res, iou_every)
            m["wall_s"] = wall
            if exp.out is not None and save:
                d = exp.out / seq.name / name
                res.save(d, tracked.skeleton, seq.fps)
                write_metrics(_finite(m), d)
            exp.runs.append(Run(seq, name, res, m, wall))
    return exp
