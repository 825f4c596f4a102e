"""Camera–IMU synchronisation by a clap (thesis §3.3).

The actor claps once; the accelerometer magnitude shows a spike and so does a
video signal (e.g. the silhouette area change of the hands). The lag is the
peak of their normalised cross-correlation, refined to sub-sample precision.
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import ShapeError

GRAVITY = 9.81


def _highpass(y: np.ndarray, rate: float, window_s: float) -> np.ndarray:
    """Subtract a centred moving average of ``window_s`` seconds."""
    n = max(1, int(round(window_s * rate)) | 1)
    pad = np.pad(y, n // 2, mode="edge")
    return y - np.convolve(pad, np.ones(n) / n, mode="valid")


def synchronize(accel, video_signal, fps_imu: float, fps_video: float, max_lag_s: float,
                highpass_s: float = 0.5) -> float:
    """Clap synchronisation (§3.3, §5.3.1): lag τ in seconds with ``t_video = t_imu + τ``.

    The IMU signal is the specific-force magnitude minus gravity (``accel``
    ``(T, 3)`` m/s², or its magnitude ``(T,)``); both signals are high-passed
    (moving average of ``highpass_s`` removed), resampled linearly to the higher
    of the two rates, standardised, and cross-correlated over lags
    ``|τ| ≤ max_lag_s``, each lag normalised by the energy of the overlap. The
    peak is refined to sub-sample precision by a parabola through its neighbours.

    Args:
        accel: ``(T,)`` or ``(T, 3)`` IMU accelerations (one sensor, e.g. a hand).
        video_signal: ``(T2,)`` a clap signal on the video clock (audio envelope, hand speed).
        fps_imu, fps_video: sample rates in Hz.
        max_lag_s: largest |τ| searched.
    """
    a = np.asarray(accel, dtype=np.float64)
    if a.ndim == 2 and a.shape[1] != 3:
        raise ShapeError(f"accel must be (T,) or (T, 3), got {a.shape}")
    a = np.linalg.norm(a, axis=-1) if a.ndim == 2 else a
    v = np.asarray(video_signal, dtype=np.float64)
    if a.ndim != 1 or v.ndim != 1 or len(a) < 3 or len(v) < 3:
        raise ShapeError(f"accel must be (T,) or (T, 3) and video_signal (T2,), T >= 3; got "
                         f"{np.shape(accel)} and {np.shape(video_signal)}")
    if not (fps_imu > 0 and fps_video > 0 and max_lag_s > 0):
        raise ShapeError("fps_imu, fps_video and max_lag_s must be positive")
    if not (np.isfinite(a).all() and np.isfinite(v).all()):
        raise ShapeError("synchronize needs finite signals (fill dropouts first)")
    rate = max(fps_imu, fps_video)
    a, v = _highpass(a - GRAVITY, fps_imu, highpass_s), _highpass(v, fps_video, highpass_s)
    ta, tv = np.arange(len(a)) / fps_imu, np.arange(len(v)) / fps_video
    a = np.interp(np.arange(int(ta[-1] * rate) + 1) / rate, ta, a)
    v = np.interp(np.arange(int(tv[-1] * rate) + 1) / rate, tv, v)
    a, v = (a - a.mean()) / (a.std() + 1e-12), (v - v.mean()) / (v.std() + 1e-12)
    K = int(math.ceil(max_lag_s * rate))
    lags = np.arange(-K, K + 1)
    corr = np.full(len(lags), -np.inf)
    for i, k in enumerate(lags):  # overlap of a(t) and v(t + k)
        lo, hi = max(0, -k), min(len(a), len(v) - k)
        if hi - lo < 3:
            continue
        x, y = a[lo:hi], v[lo + k:hi + k]
        corr[i] = (x @ y) / (np.linalg.norm(x) * np.linalg.norm(y) + 1e-12)
    i = int(np.argmax(corr))
    delta = 0.0
    if 0 < i < len(lags) - 1 and np.isfinite(corr[i - 1]) and np.isfinite(corr[i + 1]):
        den = corr[i - 1] - 2 * corr[i] + corr[i + 1]
        if den < 0:
            delta = float(np.clip(0.5 * (corr[i - 1] - corr[i + 1]) / den, -0.5, 0.5))
    return float((lags[i] + delta) / rate)
