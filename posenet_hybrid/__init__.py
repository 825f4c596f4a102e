"""posenet_hybrid: human pose estimation from multi-view video and inertial sensors.

After G. Pons-Moll, "Human Pose Estimation from Video and Inertial Sensors".
Conventions (see ``docs/conventions.md``): quaternions are ``(w, x, y, z)``,
rotation matrices act on column vectors, metres and radians inside, every
numeric function is batched over leading dimensions.
"""

import os as _os

# OpenMP threads that spin while waiting slow small batched torch ops several-fold on a
# shared CPU (measured for the HOG benchmark); only effective if torch is imported after us.
_os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

__version__ = "0.1.0"
