"""Fault injection on a synthetic sequence: sensor and camera failures for a window of frames.

Every function takes a :class:`~.sequence.SyntheticSequence` and returns a
faulty copy; the input is never modified (unchanged parts are shared, changed
tensors are new). Each fault acts on the frames ``start <= t < stop`` only
(``stop=None``: to the end), so a fault can end and a tracker's recovery be
measured. Faults compose: apply one to the output of another. The copy's
``meta["faults"]`` lists what was applied (JSON-ready dicts), in order.

* :func:`imu_dropout` — a fraction of the window's frames has NaN quaternions
  (and NaN accelerations: whole NaN samples, the dropout convention of
  :class:`~posenet_hybrid.sensors.imu.IMUData`), lost in bursts;
* :func:`imu_latency` — the orientation stream lags by ``ms`` milliseconds
  (slerp between neighbouring samples, :func:`~posenet_hybrid.sensors.imu.delay`);
* :func:`heading_misalignment` — every tracking sensor's orientation is rotated
  by ``deg`` about the world vertical (z): ``q' = Rz(deg) ∘ q`` (w, x, y, z);
* :func:`camera_loss` — one camera's silhouettes are empty (and its colour
  frames black);
* :func:`silhouette_corruption` — silhouettes partly erased (the body's pixels
  on one side of a random line) and cluttered with random discs.

Frames are on the video clock of the sequence (``imu[t]`` is the sample the
tracker gets at video frame ``t``). Validation sensors (outdoor) are never
touched: they are the reference of the error measure.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import torch

from ..errors import ConfigError
from ..geometry import quaternion
from ..sensors.imu import IMUData, delay
from .sequence import ImageStack, SyntheticSequence

__all__ = ["camera_loss", "heading_misalignment", "imu_dropout", "imu_latency", "recovery_frames",
           "silhouette_corruption", "window"]


def window(sequence: SyntheticSequence, start: int = 0, stop: int | None = None) -> tuple[int, int]:
    """The checked frame window ``(start, stop)`` of a fault (``stop`` excluded).

    Raises:
        ConfigError: unless ``0 <= start < stop <= T`` (``stop=None`` means ``T``).
    """
    T = sequence.n_frames
    stop = T if stop is None else stop
    if not (isinstance(start, int) and isinstance(stop, int) and 0 <= start < stop <= T):
        raise ConfigError(f"fault window must satisfy 0 <= start < stop <= {T}, got "
                          f"start={start!r}, stop={stop!r}")
    return start, stop


def recovery_frames(error, reference, stop: int, margin: float, hold: int = 5) -> int | None:
    """Frames after a fault ends until the error is back within ``reference + margin``.

    The smallest ``k >= 0`` such that ``error[t] <= reference[t] + margin`` for
    every ``t`` in ``[stop + k, stop + k + hold)``; ``None`` when no such run of
    ``hold`` frames starts before the end of the sequence.

    Args:
        error: ``(T,)`` per-frame error of the faulty run (e.g. degrees).
        reference: ``(T,)`` per-frame error of the fault-free run, same units.
        stop: first frame after the fault (the window's ``stop``).
        margin: allowed excess over the reference, same units.
        hold: consecutive frames that must be within the margin (>= 1).
    """
    e = np.asarray(error, dtype=np.float64)
    r = np.asarray(reference, dtype=np.float64)
    if e.shape != r.shape or e.ndim != 1:
        raise ConfigError(f"error and reference must be equal (T,) arrays, got {e.shape}, {r.shape}")
    if not (isinstance(hold, int) and hold >= 1):
        raise ConfigError(f"hold must be an int >= 1, got {hold!r}")
    ok = e[stop:] <= r[stop:] + margin  # NaN errors are never within
    for k in range(len(ok) - hold + 1):
        if ok[k:k + hold].all():
            return k
    return None


def _with(sequence: SyntheticSequence, record: dict, **changes) -> SyntheticSequence:
    meta = dict(sequence.meta)
    meta["faults"] = [*sequence.meta.get("faults", []), record]
    return replace(sequence, meta=meta, **changes)


def _with_imu(sequence, quats, accel, record) -> SyntheticSequence:
    imu = sequence.imu
    new = IMUData(quats, accel, imu.fps, imu.names, imu.R_BS_true, imu.truth)
    return _with(sequence, record, imu=new)


def _bursts(n: int, lost: int, burst: int, rng: np.random.Generator) -> np.ndarray:
    """``(n,)`` bool with exactly ``lost`` True entries in runs of ``burst`` (the last run may be
    shorter; adjacent runs may touch). Runs are placed uniformly among the kept frames."""
    if lost == 0:
        return np.zeros(n, dtype=bool)
    k = math.ceil(lost / burst)
    lengths = [burst] * (k - 1) + [lost - burst * (k - 1)]
    items = n - lost + k  # kept frames and runs, in a random order
    is_run = np.zeros(items, dtype=bool)
    is_run[rng.choice(items, size=k, replace=False)] = True
    out, runs = [], iter(lengths)
    for r in is_run:
        out.extend([True] * next(runs) if r else [False])
    return np.asarray(out, dtype=bool)


def imu_dropout(sequence: SyntheticSequence, fraction: float, start: int = 0,
                stop: int | None = None, burst: int = 5, independent: bool = False,
                sensors=None, seed: int = 0) -> SyntheticSequence:
    """Lose ``round(fraction · (stop − start))`` frames of the window, in bursts.

    Lost samples are NaN in ``imu.quats`` and ``imu.accel`` (whole samples).

    Args:
        fraction: share of the window's frames lost, in ``[0, 1]``.
        start, stop: the frame window (see :func:`window`).
        burst: frames per burst (the last burst may be shorter; bursts may touch).
        independent: each sensor loses its own frames (same count); default: all the chosen
            sensors lose the same frames (the whole network drops out).
        sensors: names of the tracking sensors affected (default: all).
        seed: seed of the burst placement.

    Raises:
        ConfigError: bad fraction, burst, window or sensor name.
    """
    a, b = window(sequence, start, stop)
    if not (isinstance(fraction, (int, float)) and 0 <= fraction <= 1):
        raise ConfigError(f"dropout fraction must be in [0, 1], got {fraction!r}")
    if not (isinstance(burst, int) and burst >= 1):
        raise ConfigError(f"burst must be an int >= 1, got {burst!r}")
    names = sequence.imu.names
    chosen = list(names) if sensors is None else list(sensors)
    unknown = [s for s in chosen if s not in names]
    if unknown:
        raise ConfigError(f"unknown sensors {unknown}; the tracking sensors are {list(names)}")
    rng = np.random.default_rng(seed)
    n = b - a
    lost_n = int(round(fraction * n))
    lost = np.zeros((sequence.n_frames, len(names)), dtype=bool)
    shared = _bursts(n, lost_n, burst, rng)
    for s in chosen:
        lost[a:b, names.index(s)] = _bursts(n, lost_n, burst, rng) if independent else shared
    m = torch.from_numpy(lost)[..., None]
    q = sequence.imu.quats.masked_fill(m, float("nan"))
    acc = sequence.imu.accel.masked_fill(m, float("nan"))
    rec = {"fault": "imu_dropout", "fraction": float(fraction), "start": a, "stop": b,
           "burst": burst, "independent": bool(independent), "sensors": chosen, "seed": seed,
           "lost_frames": lost_n}
    return _with_imu(sequence, q, acc, rec)


def imu_latency(sequence: SyntheticSequence, ms: float, start: int = 0,
                stop: int | None = None) -> SyntheticSequence:
    """The tracking sensors' orientations lag by ``ms`` milliseconds inside the window.

    ``quats'[t] = slerp`` of the original stream at ``t − ms·fps/1000`` for
    ``start <= t < stop`` (samples before the window are used; times before
    frame 0 hold frame 0; a whole number of frames is an exact shift). A delayed
    sample is lost (NaN) when a sample it interpolates is lost. Accelerations are
    left as they are (the latency is that of the orientation filter, §3.2.2).

    Raises:
        ConfigError: negative or non-finite ``ms``, bad window.
    """
    a, b = window(sequence, start, stop)
    if not (isinstance(ms, (int, float)) and math.isfinite(ms) and ms >= 0):
        raise ConfigError(f"latency must be a finite number of ms >= 0, got {ms!r}")
    frames = ms * 1e-3 * sequence.imu.fps
    frames = float(round(frames)) if abs(frames - round(frames)) < 1e-9 else frames
    src = sequence.imu.quats
    T = src.shape[0]
    lost = torch.isnan(src).any(-1)  # (T, S)
    clean = torch.where(lost[..., None], quaternion.identity(dtype=src.dtype).expand_as(src), src)
    delayed = delay(clean, frames)
    if frames == 0 or T == 1:
        dep = lost
    else:  # the samples each output interpolates (the index logic of sensors.imu.delay)
        u = (torch.arange(T, dtype=torch.float64) - frames).clamp(0, T - 1)
        i0 = u.floor().long().clamp(max=T - 2)
        dep = lost[i0] | (lost[i0 + 1] & (u - i0 > 0)[:, None])
    q = src.clone()
    q[a:b] = delayed[a:b].masked_fill(dep[a:b, :, None], float("nan"))
    rec = {"fault": "imu_latency", "ms": float(ms), "frames": frames, "start": a, "stop": b}
    return _with_imu(sequence, q, sequence.imu.accel, rec)


def heading_misalignment(sequence: SyntheticSequence, deg: float, start: int = 0,
                         stop: int | None = None) -> SyntheticSequence:
    """Rotate every tracking sensor's orientation by ``deg`` degrees about the world z axis.

    ``q'[t] = Rz(deg) ∘ q[t]`` (w, x, y, z; Hamilton product, the rotation acts
    in the tracking/inertial frame, as a wrong ``R_TI`` of Eq. 3.12 would) for
    ``start <= t < stop``. Accelerations (sensor frame) are unchanged; dropouts stay NaN.

    Raises:
        ConfigError: non-finite ``deg``, bad window.
    """
    a, b = window(sequence, start, stop)
    if not (isinstance(deg, (int, float)) and math.isfinite(deg)):
        raise ConfigError(f"heading misalignment must be a finite number of degrees, got {deg!r}")
    q = sequence.imu.quats.clone()
    half = math.radians(deg) / 2
    rz = torch.tensor([math.cos(half), 0.0, 0.0, math.sin(half)], dtype=q.dtype)
    q[a:b] = quaternion.multiply(rz.expand_as(q[a:b]), q[a:b])
    rec = {"fault": "heading_misalignment", "deg": float(deg), "start": a, "stop": b}
    return _with_imu(sequence, q, sequence.imu.accel, rec)


def _images_with(stack: ImageStack | None, edit) -> ImageStack | None:
    """``stack`` whose frame ``t`` is ``edit(t, frame)`` (lazy, like the original)."""
    if stack is None:
        return None
    return ImageStack(lambda t: edit(t, stack[t]), stack.shape, stack.root)


def camera_loss(sequence: SyntheticSequence, camera: int, start: int = 0,
                stop: int | None = None) -> SyntheticSequence:
    """Camera ``camera`` delivers nothing for ``start <= t < stop``: empty silhouettes, black frames.

    Raises:
        ConfigError: camera index out of range, bad window.
    """
    a, b = window(sequence, start, stop)
    C = sequence.n_cameras
    if not (isinstance(camera, int) and 0 <= camera < C):
        raise ConfigError(f"camera must be an index in [0, {C}), got {camera!r}")
    sil = sequence.silhouettes.clone()
    sil[a:b, camera] = False

    def black(t, frame):
        if a <= t < b:
            frame = frame.copy()
            frame[camera] = 0
        return frame

    rec = {"fault": "camera_loss", "camera": camera, "start": a, "stop": b}
    return _with(sequence, rec, silhouettes=sil, images=_images_with(sequence.images, black))


def _erase_side(mask: np.ndarray, share: float, angle: float) -> np.ndarray:
    """``mask`` without the ``round(share · area)`` foreground pixels lowest along direction
    ``(cos angle, sin angle)`` (x right, y down): the body cut by a straight line."""
    ys, xs = np.nonzero(mask)
    k = int(round(share * len(ys)))
    out = mask.copy()
    if k:
        proj = xs * math.cos(angle) + ys * math.sin(angle)
        drop = np.argsort(proj, kind="stable")[:k]
        out[ys[drop], xs[drop]] = False
    return out


def silhouette_corruption(sequence: SyntheticSequence, start: int = 0, stop: int | None = None,
                          cameras=None, erase: float = 0.5, blobs: int = 3,
                          blob_radius_px: float = 15.0, seed: int = 0) -> SyntheticSequence:
    """Corrupt the silhouettes of the window: part of the body erased, clutter discs added.

    Per frame ``t`` in the window and camera ``c`` in ``cameras``: the
    ``round(erase · area)`` body pixels lowest along a random direction are
    removed (the body cut by a line), then ``blobs`` discs of radius
    ``blob_radius_px`` (pixels with ``(x − cx)² + (y − cy)² <= r²``) with
    centres uniform in the image are set. Colour images are unchanged.

    Args:
        start, stop: the frame window.
        cameras: camera indices (default: all).
        erase: share of each mask's foreground removed, in ``[0, 1]``.
        blobs: discs added per mask (>= 0).
        blob_radius_px: their radius in pixels (>= 0).
        seed: frame ``t``, camera ``c`` draws from ``default_rng([seed, t, c])``.

    Raises:
        ConfigError: bad window, camera, share, count or radius.
    """
    a, b = window(sequence, start, stop)
    C = sequence.n_cameras
    cams = list(range(C)) if cameras is None else list(cameras)
    if any(not (isinstance(c, int) and 0 <= c < C) for c in cams):
        raise ConfigError(f"cameras must be indices in [0, {C}), got {cams}")
    if not (isinstance(erase, (int, float)) and 0 <= erase <= 1):
        raise ConfigError(f"erase must be in [0, 1], got {erase!r}")
    if not (isinstance(blobs, int) and blobs >= 0):
        raise ConfigError(f"blobs must be an int >= 0, got {blobs!r}")
    if not (isinstance(blob_radius_px, (int, float)) and blob_radius_px >= 0):
        raise ConfigError(f"blob_radius_px must be >= 0, got {blob_radius_px!r}")
    sil = sequence.silhouettes.clone()
    H, W = sil.shape[-2:]
    yy, xx = np.mgrid[0:H, 0:W]
    for t in range(a, b):
        for c in cams:
            rng = np.random.default_rng([seed, t, c])
            m = _erase_side(sil[t, c].numpy(), erase, rng.uniform(0, 2 * math.pi))
            for cx, cy in zip(rng.uniform(0, W, blobs), rng.uniform(0, H, blobs), strict=True):
                m |= (xx - cx) ** 2 + (yy - cy) ** 2 <= blob_radius_px ** 2
            sil[t, c] = torch.from_numpy(m)
    rec = {"fault": "silhouette_corruption", "start": a, "stop": b, "cameras": cams,
           "erase": float(erase), "blobs": blobs, "blob_radius_px": float(blob_radius_px),
           "seed": seed}
    return _with(sequence, rec, silhouettes=sil)
