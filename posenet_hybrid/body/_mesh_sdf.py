"""Signed-distance primitives of the implicit body surface (thesis §2.3.1).

All take points ``p (N, 3)`` (float64, metres) and return signed distances
``(N,)``, negative inside. Used by :mod:`posenet_hybrid.body.mesh`.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

# ----------------------------------------------------------- SDF primitives
# All take points ``p (N, 3)`` (float64, metres) and return signed distances
# ``(N,)``, negative inside. Elliptic cross-sections scale the radial
# coordinates by ``(s1, s2)`` along ``(e1, e2)``; the distance is then a
# bound, multiplied by ``min(1, s1, s2)``.


def _axial_radial(p, a, b, s1, s2, lateral):
    """Axial coordinate from ``a`` towards ``b``, scaled radial distance, and ``|b − a|``.

    The cross-section axes are ``e1`` (``lateral`` made normal to the axis) and
    ``e2 = u × e1``.
    """
    u = b - a
    L = float(np.linalg.norm(u))
    u = u / L
    e1 = lateral - lateral.dot(u) * u
    if np.linalg.norm(e1) < 1e-6:
        alt = np.array([1.0, 0.0, 0.0]) if abs(u[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        e1 = alt - alt.dot(u) * u
    e1 = e1 / np.linalg.norm(e1)
    q = p - a
    return q @ u, np.hypot((q @ e1) / s1, (q @ np.cross(u, e1)) / s2), L


def _round_cone(p, a, b, r1, r2, s1, s2, lateral):
    """Two spheres (radius ``r1`` at ``a``, ``r2`` at ``b``) and their tangent cone."""
    if np.linalg.norm(b - a) <= abs(r1 - r2) + 1e-9:  # one sphere holds the other
        c, r = (a, r1) if r1 >= r2 else (b, r2)
        return np.linalg.norm(p - c, axis=-1) - r
    t, rho, L = _axial_radial(p, a, b, s1, s2, lateral)
    sb = (r1 - r2) / L
    cb = math.sqrt(1.0 - sb * sb)
    k = t * cb - rho * sb  # position along the cone's side line
    d = np.where(k < 0, np.hypot(rho, t) - r1,
                 np.where(k > cb * L, np.hypot(rho, t - L) - r2, rho * cb + t * sb - r1))
    return d * min(1.0, s1, s2)


def _rounded_cylinder(p, a, b, r1, r2, rr, s1, s2, lateral):
    """Capped cone from ``a`` (radius ``r1``) to ``b`` (``r2``) with edges rounded by ``rr``."""
    t, rho, L = _axial_radial(p, a, b, s1, s2, lateral)
    rr = min(rr, 0.45 * L, 0.95 * r1, 0.95 * r2)
    t, L, ra, rb = t - rr, L - 2 * rr, r1 - rr, r2 - rr
    cax = np.maximum(0.0, rho - np.where(t < 0.5 * L, ra, rb))
    cay = np.abs(t - 0.5 * L) - 0.5 * L
    f = np.clip(((rb - ra) * (rho - ra) + t * L) / ((rb - ra) ** 2 + L * L), 0.0, 1.0)
    cbx, cby = rho - ra - f * (rb - ra), t - f * L
    s = np.where((cbx < 0) & (cay < 0), -1.0, 1.0)
    d = s * np.sqrt(np.minimum(cax**2 + cay**2, cbx**2 + cby**2)) - rr
    return d * min(1.0, s1, s2)


def _ellipsoid(p, c, R, semi):
    """Ellipsoid with centre ``c``, axes the columns of ``R``, semi-axes ``semi`` (bound)."""
    q = (p - c) @ R
    k0 = np.linalg.norm(q / semi, axis=-1)
    k1 = np.linalg.norm(q / semi**2, axis=-1)
    return k0 * (k0 - 1.0) / np.maximum(k1, 1e-12)




def smooth_min(a, b, k):
    """Polynomial smooth minimum of two distance fields, blending width ``k`` (metres).

    Equals ``min(a, b)`` where ``|a − b| ≥ k`` and lies at most ``k/4`` below it.
    """
    h = np.maximum(k - np.abs(a - b), 0.0) / k
    return np.minimum(a, b) - h * h * k * 0.25


class _Part(NamedTuple):
    bone: int
    kind: str  # "cone", "cyl", "ell"
    a: np.ndarray  # start (cone, cyl) or centre (ell)
    b: np.ndarray  # end (cone, cyl); unused for ell
    radii: tuple  # (r1, r2) | (r1, r2, rounding) | semi-axes (3,)
    scale: tuple  # cross-section (s1, s2)
    lateral: np.ndarray  # cross-section axis hint | ellipsoid axes (3, 3)

    def sdf(self, p: np.ndarray) -> np.ndarray:
        if self.kind == "ell":
            return _ellipsoid(p, self.a, self.lateral, np.asarray(self.radii))
        if self.kind == "cyl":
            return _rounded_cylinder(p, self.a, self.b, *self.radii, *self.scale, self.lateral)
        return _round_cone(p, self.a, self.b, *self.radii, *self.scale, self.lateral)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        r = float(np.max(self.radii)) * max(1.0, *self.scale)
        pts = np.stack([self.a] if self.kind == "ell" else [self.a, self.b])
        return pts.min(0) - r, pts.max(0) + r
