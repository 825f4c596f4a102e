"""Trackers of the thesis (ch. 4–5).

Submodules: :mod:`ik` (Paden-Kahan subproblems and the ball-joint solver,
Eq. 5.15–5.32) and :mod:`manifold` (the manifold map ``g`` / ``g⁻¹`` of
§5.4.1 and the sensor-noise model of §5.4.3).
"""
