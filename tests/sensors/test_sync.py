"""Clap synchronisation (posenet_hybrid.sensors.sync, thesis §3.3): the lag of a constructed clap
with a known (sub-sample) shift, at either clock being the faster one, through gravity, slow drift
and noise; the search window; bad input."""

import numpy as np
import pytest

from posenet_hybrid.errors import ShapeError
from posenet_hybrid.sensors.sync import GRAVITY, synchronize

WIDTH = 0.04  # s, standard deviation of the clap pulse


def pulse(t, centre, width=WIDTH):
    return np.exp(-0.5 * ((t - centre) / width) ** 2)


def signals(tau, fps_imu, fps_video, t_clap=2.3, dur=6.0, noise=0.0, drift=0.0, seed=0,
            vector=False):
    """An IMU clap at ``t_clap`` (IMU clock) and the same clap at ``t_clap + tau`` on the video clock."""
    rng = np.random.default_rng(seed)
    ti = np.arange(int(dur * fps_imu)) / fps_imu
    tv = np.arange(int(dur * fps_video)) / fps_video
    mag = GRAVITY + 30.0 * pulse(ti, t_clap) + noise * rng.standard_normal(len(ti))
    video = 4.0 * pulse(tv, t_clap + tau) + drift * tv + 0.5 * noise * rng.standard_normal(len(tv))
    if not vector:
        return mag, video
    # the sensor turns (gravity and clap along a moving direction): only |a| carries the clap
    ang = 0.3 * ti
    u = np.stack([np.sin(ang), 0.2 * np.ones_like(ang), np.cos(ang)], 1)
    a = mag[:, None] * u / np.linalg.norm(u, axis=1, keepdims=True)
    return a, video


@pytest.mark.parametrize("tau", [0.0, 0.1, -0.2375, 0.4133, -0.61])
@pytest.mark.parametrize("fps_imu, fps_video", [(100.0, 25.0), (40.0, 30.0), (50.0, 120.0)])
def test_recovers_a_known_lag_to_sub_sample_precision(tau, fps_imu, fps_video):
    a, v = signals(tau, fps_imu, fps_video)
    lag = synchronize(a, v, fps_imu, fps_video, max_lag_s=1.0)
    rate = max(fps_imu, fps_video)
    # the parabola through the correlation peak: well below one sample of the common rate
    assert abs(lag - tau) < 0.35 / rate, (lag, tau)


def test_sign_convention_video_later_is_positive():
    a, v = signals(0.25, 100.0, 25.0)
    assert synchronize(a, v, 100.0, 25.0, 1.0) > 0.2
    a, v = signals(-0.25, 100.0, 25.0)
    assert synchronize(a, v, 100.0, 25.0, 1.0) < -0.2


def test_vector_accelerations_equal_their_magnitude():
    a3, v = signals(0.173, 100.0, 30.0, vector=True)
    mag = np.linalg.norm(a3, axis=1)
    ref, _ = signals(0.173, 100.0, 30.0)
    np.testing.assert_allclose(mag, ref, rtol=0, atol=1e-9)  # the construction above
    assert synchronize(a3, v, 100.0, 30.0, 1.0) == synchronize(mag, v, 100.0, 30.0, 1.0)
    assert abs(synchronize(a3, v, 100.0, 30.0, 1.0) - 0.173) < 0.35 / 100.0


def test_slow_drift_is_removed_by_the_high_pass():
    tau = 0.312
    a, v0 = signals(tau, 100.0, 25.0)
    _, v = signals(tau, 100.0, 25.0, drift=3.0)
    # a ramp of 3 units/s dwarfs the 4-unit clap over 6 s: the high-pass must remove it
    assert v.max() - v.min() > 15
    for window in (0.5, 0.3):
        clean = synchronize(a, v0, 100.0, 25.0, 1.0, highpass_s=window)
        assert abs(synchronize(a, v, 100.0, 25.0, 1.0, highpass_s=window) - clean) < 1e-4
        assert abs(clean - tau) < 0.35 / 100.0


@pytest.mark.parametrize("seed", range(4))
def test_noisy_signals_are_synchronised_within_half_a_video_frame(seed):
    tau = -0.137
    a, v = signals(tau, 100.0, 25.0, noise=0.8, drift=1.0, seed=seed)
    assert abs(synchronize(a, v, 100.0, 25.0, 1.0) - tau) < 0.5 / 25.0


def test_lag_stays_inside_the_search_window():
    a, v = signals(0.8, 100.0, 25.0)
    for max_lag in (0.2, 0.5):
        lag = synchronize(a, v, 100.0, 25.0, max_lag_s=max_lag)
        assert abs(lag) <= max_lag + 0.5 / 100.0
    assert abs(synchronize(a, v, 100.0, 25.0, max_lag_s=1.2) - 0.8) < 0.35 / 100.0


def test_returns_a_python_float():
    a, v = signals(0.05, 40.0, 40.0)
    lag = synchronize(list(a), list(v), 40, 40, 0.5)
    assert type(lag) is float and abs(lag - 0.05) < 0.35 / 40.0


@pytest.mark.parametrize("accel, video, kw, match", [
    (np.zeros((10, 3, 1)), np.zeros(10), {}, "accel must be"),
    (np.zeros(10), np.zeros((10, 2)), {}, "video_signal"),
    (np.zeros(2), np.zeros(10), {}, "T >= 3"),
    (np.zeros(10), np.zeros(2), {}, "T >= 3"),
    (np.zeros(10), np.zeros(10), {"fps_imu": 0.0}, "positive"),
    (np.zeros(10), np.zeros(10), {"fps_video": -25.0}, "positive"),
    (np.zeros(10), np.zeros(10), {"max_lag_s": 0.0}, "positive"),
    (np.r_[np.zeros(9), np.nan], np.zeros(10), {}, "finite"),
    (np.zeros(10), np.r_[np.inf, np.zeros(9)], {}, "finite"),
])
def test_bad_input_is_a_shape_error(accel, video, kw, match):
    args = {"fps_imu": 40.0, "fps_video": 30.0, "max_lag_s": 0.5, **kw}
    with pytest.raises(ShapeError, match=match):
        synchronize(accel, video, **args)


@pytest.mark.parametrize("cols", [2, 4])
def test_accelerations_with_other_than_three_columns_are_refused(cols):
    # the docstring and the message say (T,) or (T, 3); e.g. (T, 4) quaternions passed by mistake
    with pytest.raises(ShapeError, match="accel must be"):
        synchronize(np.ones((50, cols)), np.ones(50), 40.0, 30.0, 0.5)
