"""A motion: a skeleton and a sequence of pose vectors."""

from __future__ import annotations

from dataclasses import dataclass

import torch

from ..errors import ShapeError
from ..geometry import se3
from .skeleton import Skeleton


@dataclass
class Motion:
    """Poses of one skeleton over time.

    Attributes:
        skeleton: the :class:`Skeleton`.
        poses: ``(T, D)`` pose vectors (root twist ``(v, ω)`` then joint angles,
            radians; translations in metres), float64 by default.
        fps: frames per second.
        name: a label (usually the source file's stem).
    """

    skeleton: Skeleton
    poses: torch.Tensor
    fps: float
    name: str = "motion"

    def __post_init__(self):
        self.poses = torch.as_tensor(self.poses)
        if self.poses.dim() != 2 or self.poses.shape[1] != self.skeleton.pose_dim:
            raise ShapeError(
                f"poses must have shape (T, {self.skeleton.pose_dim}), got {tuple(self.poses.shape)}"
            )
        if not self.fps > 0:
            raise ShapeError(f"fps must be positive, got {self.fps}")

    def __len__(self) -> int:
        return self.poses.shape[0]

    @property
    def duration(self) -> float:
        """Seconds from the first to the last frame."""
        return (len(self) - 1) / self.fps

    def joint_positions(self) -> torch.Tensor:
        """``(T, J, 3)`` world joint positions in metres (forward kinematics)."""
        from .kinematics import KinematicChain

        chain = KinematicChain(self.skeleton).to(self.poses.dtype)
        return chain.joint_positions(self.poses)

    def slice(self, start: int = 0, stop: int | None = None, step: int = 1) -> Motion:
        return Motion(self.skeleton, self.poses[start:stop:step], self.fps / step, self.name)

    def resample(self, fps: float) -> Motion:
        """Resample to ``fps`` frames per second.

        Joint angles are interpolated linearly; the root motion is interpolated
        on SE(3) (``G_a exp(s·log(G_a⁻¹ G_b))``) so that root rotations near π
        are not torn apart.
        """
        if not fps > 0:
            raise ShapeError(f"fps must be positive, got {fps}")
        T = len(self)
        n_out = int(round(self.duration * fps)) + 1 if T > 1 else 1
        t = torch.arange(n_out, dtype=torch.float64) * (self.fps / fps)
        t = t.clamp(max=T - 1)
        i0 = t.floor().long().clamp(max=max(T - 2, 0))
        i1 = (i0 + 1).clamp(max=T - 1)
        s = (t - i0).to(self.poses.dtype)
        a, b = self.poses[i0], self.poses[i1]
        angles = a[:, 6:] + s[:, None] * (b[:, 6:] - a[:, 6:])
        Ga, Gb = se3.exp(a[:, :6]), se3.exp(b[:, :6])
        rel = se3.log(se3.inverse(Ga) @ Gb)
        root = se3.log(Ga @ se3.exp(s[:, None] * rel))
        return Motion(self.skeleton, torch.cat([root, angles], dim=1), fps, self.name)
