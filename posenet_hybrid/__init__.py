"""posenet_hybrid: human pose estimation from multi-view video and inertial sensors.

After G. Pons-Moll, "Human Pose Estimation from Video and Inertial Sensors".
Conventions (see ``docs/conventions.md``): quaternions are ``(w, x, y, z)``,
rotation matrices act on column vectors, metres and radians inside, every
numeric function is batched over leading dimensions.
"""

__version__ = "0.1.0"
