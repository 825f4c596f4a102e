"""Inertial sensors and their noise (thesis ch. 3–5).

Submodules: :mod:`imu` (sensor rig, bone offsets, synthetic IMUs), :mod:`sync`
(clap synchronisation), :mod:`vmf` (von Mises-Fisher distribution on S^(p−1)
and quaternion orientation noise, §5.4.3, Eq. 5.33–5.35).
"""
