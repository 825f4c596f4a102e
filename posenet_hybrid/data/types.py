"""What a tracker is given: the :class:`Sequence` of one recording or synthetic scene, frame by frame.

One type for synthetic benchmark sequences (:class:`~.sequence.SyntheticSequence`)
and users' recordings (:class:`~.real.RealSequence`), both subclasses that add
what only they have. The ground truth is *not* part of it: a synthetic sequence
carries a :class:`~.sequence.GroundTruth` beside it (``SyntheticSequence.ground_truth``)
for the evaluation, and :meth:`Sequence.observed` strips every subclass down to the
plain inputs, which is what the trackers read (``tracking.driver.run``).

Per frame the tracker gets an :class:`Observation`: the masks of every camera,
the tracking IMUs' measured orientations and, where present, the colour images.

Conventions: quaternions (w, x, y, z); rotations act on column vectors; metres,
radians; pose vectors ``x = (θξ, θ_1 … θ_n)`` (root twist, joint angles; Eq. 2.54).
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np
import torch

from ..body.skeleton import Skeleton
from ..errors import ShapeError
from ..geometry.camera import CameraRig
from ..sensors.imu import IMUData, IMURig

__all__ = ["Observation", "Sequence"]


@dataclass(frozen=True)
class Observation:
    """The measurements of one video frame.

    Attributes:
        t: frame index (video clock).
        masks: ``(C, H, W)`` bool silhouettes of the ``C`` cameras.
        imu_quats: ``(S, 4)`` (w, x, y, z) measured tracking-sensor orientations ``R_TS``
            (a whole-NaN row is a lost sample), float64; None without IMUs.
        images: ``(C, H, W, 3)`` uint8 RGB frames, or None (not recorded or not asked for).
    """

    t: int
    masks: torch.Tensor
    imu_quats: torch.Tensor | None = None
    images: np.ndarray | None = None

    @property
    def has_silhouettes(self) -> bool:
        """Whether any camera sees any foreground (a frame without is kept as predicted)."""
        return bool(self.masks.any())


@dataclass(kw_only=True)
class Sequence:
    """The inputs of a tracker: calibrated cameras, silhouettes (and images), IMUs, fps, start, body.

    Attributes:
        cameras: the calibration given to the tracker (:class:`CameraRig`), ``C`` cameras.
        silhouettes: ``(T, C, H, W)`` bool masks.
        images: :class:`~.sequence.ImageStack` of ``(C, H, W, 3)`` uint8 RGB frames, or None.
        imu: tracking sensors (:class:`IMUData`: ``quats (T, S, 4)`` (w, x, y, z), NaN rows
            for dropouts), or None for video only.
        validation_imu: sensors not given to the trackers, only to the evaluation, or None.
        rig: :class:`IMURig` (bone and role of every sensor), or None without IMUs.
        skeleton: the body the tracker uses (thesis31 with the subject's rest positions
            where known, else the template).
        fps: video frame rate (Hz); the IMU streams are resampled to it.
        start_pose: ``(D,)`` float64 pose of frame 0 given to the tracker, or None when the
            sequence has none (the tracker must then find the person).
        radius_scale: bone name → factor of that part's radii (the thickness of the body;
            :class:`~posenet_hybrid.body.mesh.BodyMesh`'s ``shape``), or None for the template's.
        sensor_offsets: ``(S, 3, 3)`` float64 sensor-to-bone offsets ``R_BS`` (Eq. 4.9) of the
            tracking sensors known before tracking (a NaN block: not known), or None: the
            trackers estimate them from the start pose (Eq. 4.9 at frame 0).
        meta: provenance (suite, benchmark version, IMU offset, where each part came from).
        path: the folder it was read from, or None.
        name: a short name for reports (the folder name by default).
    """

    cameras: CameraRig
    silhouettes: torch.Tensor
    images: object | None = None
    imu: IMUData | None = None
    validation_imu: IMUData | None = None
    rig: IMURig | None = None
    skeleton: Skeleton
    fps: float
    start_pose: torch.Tensor | None = None
    radius_scale: dict[str, float] | None = None
    sensor_offsets: torch.Tensor | None = None
    meta: dict = field(default_factory=dict)
    path: Path | None = None
    name: str = ""

    def __post_init__(self):
        if self.silhouettes.dim() != 4:
            raise ShapeError(f"silhouettes must be (T, C, H, W), got {tuple(self.silhouettes.shape)}")
        if self.silhouettes.shape[1] != len(self.cameras):
            raise ShapeError(f"{self.silhouettes.shape[1]} silhouette cameras, {len(self.cameras)} "
                             f"calibrated cameras")
        if self.start_pose is not None:
            x0 = torch.as_tensor(self.start_pose, dtype=torch.float64).reshape(-1)
            if x0.shape[0] != self.skeleton.pose_dim:
                raise ShapeError(f"start_pose must have {self.skeleton.pose_dim} numbers, got "
                                 f"{x0.shape[0]}")
            self.start_pose = x0
        if self.sensor_offsets is not None:
            R = torch.as_tensor(self.sensor_offsets, dtype=torch.float64)
            S = None if self.imu is None else self.imu.quats.shape[1]
            if S is None or R.shape != (S, 3, 3):
                raise ShapeError(f"sensor_offsets must be (S, 3, 3) for the S = {S} tracking sensors, "
                                 f"got {tuple(R.shape)}")
            self.sensor_offsets = R
        if not self.name and self.path is not None:
            self.name = Path(self.path).name

    @property
    def n_frames(self) -> int:
        return self.silhouettes.shape[0]

    @property
    def n_cameras(self) -> int:
        return self.silhouettes.shape[1]

    @property
    def camera_imu_offset(self) -> int:
        """``imu[t]`` was measured at video frame ``t − offset`` (``meta``; default 0)."""
        return int(self.meta.get("camera_imu_offset_frames", 0))

    def __len__(self) -> int:
        return self.n_frames

    def body(self):
        """The tracker's body: :class:`~posenet_hybrid.body.mesh.BodyMesh` of ``skeleton`` with
        ``radius_scale``."""
        from ..body.mesh import BodyMesh

        return BodyMesh(self.skeleton, shape=self.radius_scale)

    def observation(self, t: int, images: bool = False) -> Observation:
        """The measurements of frame ``t`` (``images``: also read the colour frames, if any)."""
        quats = None if self.imu is None else self.imu.quats[t].to(torch.float64)
        img = self.images[t] if images and self.images is not None else None
        return Observation(int(t), self.silhouettes[t], quats, img)

    def observed(self) -> Sequence:
        """This sequence as a tracker sees it: a plain :class:`Sequence` without the truth or
        anything else a subclass adds (rendering cameras, distortion coefficients)."""
        return Sequence(**{f.name: getattr(self, f.name) for f in fields(Sequence)})
