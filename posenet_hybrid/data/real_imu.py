"""IMU streams of a user's own recording: ``imu.json`` (the sensor table) and ``imu.csv`` (samples).

Part of the real-recording layout of :mod:`posenet_hybrid.data.real`.

``imu.json``::

    {"fps": 40.0,                      # the video frame rate (Hz); IMU samples are put on it
     "sensors": {                      # in order; each sensor's bone and role
        "left_shin": {"bone": "left_shin", "role": "tracking"},
        "chest":     {"bone": "chest", "role": "validation"},
        "neck": "neck"},               # a plain bone name: a tracking sensor
     "inertial_to_world": [1, 0, 0, 0],   # optional (w, x, y, z) R_TI (Eq. 3.12), default identity
     "time_offset_s": 0.0,             # optional: a time_s sample is at video time time_s + offset
     "max_gap_s": 0.1,                 # optional: time_s samples further apart leave a dropout
     "camera_imu_offset_frames": 0}    # optional, recorded in meta (imu[t] measured at frame t - k)

Bones are those of ``thesis31`` (``posenet_hybrid.body.presets``); roles are
``tracking`` (used by the trackers) and ``validation`` (evaluation only, Eq. 5.40).

``imu.csv``: a header, then one row per sample, columns ``frame`` (video frame, an
integer from 0) **or** ``time_s`` (seconds), ``sensor``, ``qw, qx, qy, qz`` — the
sensor orientation ``R_IS`` as a (w, x, y, z) quaternion — and optionally ``ax, ay,
az`` (specific force in the sensor frame, m/s²; NaN when absent). With ``frame`` a
frame without a row for a sensor is a dropout (NaN row of :class:`IMUData`); with
``time_s`` every video frame ``t`` (at time ``t / fps``) gets the slerp of the
sensor's two neighbouring samples (linear for accelerations), a dropout when it is
outside the samples or they are more than ``max_gap_s`` apart. The stream the
trackers get is ``q_TS = q_TI ∘ q_IS``.

Quaternions: zero-length, NaN or infinite ones are a FormatError naming the line;
non-unit ones are renormalised with a :class:`~posenet_hybrid.errors.PosenetWarning`
(:func:`~posenet_hybrid.geometry.quaternion.validate_unit`). Every tracking sensor
needs a sample at video frame 0: the trackers estimate the sensor-to-bone offsets
there (Eq. 4.9).
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import torch

from ..body.skeleton import Skeleton
from ..errors import ConfigError, FormatError
from ..geometry import quaternion
from ..sensors.imu import IMUData, IMURig
from .sequence import read_json

__all__ = ["IMUTable", "read_imu_table", "read_imu_csv", "write_imu_files"]

ROLES = ("tracking", "validation")
_QCOLS = ("qw", "qx", "qy", "qz")
_ACOLS = ("ax", "ay", "az")
_TABLE_KEYS = {"fps", "sensors", "inertial_to_world", "time_offset_s", "max_gap_s",
               "camera_imu_offset_frames"}


class IMUTable:
    """The content of ``imu.json``.

    Attributes:
        rig: :class:`IMURig` (tracking and validation sensors, in file order).
        fps: video frame rate (Hz).
        q_TI: ``(4,)`` float64 (w, x, y, z) inertial-to-world rotation.
        time_offset_s, max_gap_s: see the module docstring.
        camera_imu_offset_frames: recorded in the sequence's ``meta``.
    """

    def __init__(self, rig: IMURig, fps: float, q_TI: torch.Tensor, time_offset_s: float = 0.0,
                 max_gap_s: float = 0.1, camera_imu_offset_frames: int = 0):
        self.rig, self.fps, self.q_TI = rig, float(fps), q_TI
        self.time_offset_s, self.max_gap_s = float(time_offset_s), float(max_gap_s)
        self.camera_imu_offset_frames = int(camera_imu_offset_frames)


def _number(path: Path, name: str, v, positive: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or (
            positive and v <= 0):
        raise FormatError(path, f"field {name!r} must be a {'positive ' if positive else ''}"
                                f"finite number, got {v!r}")
    return float(v)


def read_imu_table(path: str | Path, skeleton: Skeleton) -> IMUTable:
    """Read and validate ``imu.json`` against ``skeleton``'s bones (see the module docstring)."""
    path = Path(path)
    d = read_json(path)
    if not isinstance(d, dict):
        raise FormatError(path, "must hold a JSON object {fps, sensors, ...}")
    unknown = sorted(set(d) - _TABLE_KEYS)
    if unknown:
        raise FormatError(path, f"unknown field(s) {unknown}; known: {sorted(_TABLE_KEYS)}")
    for k in ("fps", "sensors"):
        if k not in d:
            raise FormatError(path, f"missing field {k!r}")
    fps = _number(path, "fps", d["fps"], positive=True)
    sensors = d["sensors"]
    if not isinstance(sensors, dict) or not sensors:
        raise FormatError(path, "field 'sensors' must be a non-empty object {name: {bone, role}}")
    groups: dict[str, dict[str, str]] = {r: {} for r in ROLES}
    for name, v in sensors.items():
        if isinstance(v, str):
            v = {"bone": v}
        if not isinstance(v, dict) or not isinstance(v.get("bone"), str) or set(v) - {"bone", "role"}:
            raise FormatError(path, f"sensor {name!r} must be a bone name or {{'bone': str, "
                                    f"'role': 'tracking'|'validation'}}, got {v!r}")
        role = v.get("role", "tracking")
        if role not in ROLES:
            raise FormatError(path, f"sensor {name!r}: field 'role' must be one of {ROLES}, got "
                                    f"{role!r}")
        if v["bone"] not in skeleton.bone_names:
            raise FormatError(path, f"sensor {name!r}: unknown bone {v['bone']!r}; bones: "
                                    f"{', '.join(skeleton.bone_names)}")
        groups[role][name] = v["bone"]
    if not groups["tracking"]:
        raise FormatError(path, "needs at least one sensor with role 'tracking'")
    try:
        rig = IMURig(groups["tracking"], groups["validation"])
    except ConfigError as e:
        raise FormatError(path, str(e)) from None
    q = d.get("inertial_to_world", [1.0, 0.0, 0.0, 0.0])
    try:
        qa = np.asarray(q, dtype=np.float64)
    except (TypeError, ValueError):
        qa = np.zeros(0)
    if qa.shape != (4,):
        raise FormatError(path, f"field 'inertial_to_world' must be a (w, x, y, z) quaternion, "
                                f"got {q!r}")
    q_TI = quaternion.validate_unit(torch.from_numpy(qa), name="field 'inertial_to_world'",
                                    path=path)
    off = _number(path, "time_offset_s", d.get("time_offset_s", 0.0))
    gap = _number(path, "max_gap_s", d.get("max_gap_s", 0.1), positive=True)
    k = d.get("camera_imu_offset_frames", 0)
    if isinstance(k, bool) or not isinstance(k, int):
        raise FormatError(path, f"field 'camera_imu_offset_frames' must be an integer, got {k!r}")
    return IMUTable(rig, fps, q_TI, off, gap, k)


def _float(path: Path, line: int, col: str, text: str) -> float:
    try:
        return float(text)
    except (TypeError, ValueError):
        raise FormatError(path, f"column {col!r}: expected a number, got {text!r}", line) from None


def _rows(path: Path, names: tuple[str, ...]):
    """Parsed rows ``(line, key, sensor index, q (4,), a (3,))`` and the time column's name."""
    if not path.is_file():
        raise FormatError(path, "missing file")
    try:
        f = open(path, newline="", encoding="utf-8")
    except OSError as e:
        raise FormatError(path, f"cannot read: {e}") from None
    with f:
        reader = csv.reader(f)
        try:
            header = [h.strip() for h in next(reader)]
        except StopIteration:
            raise FormatError(path, "empty file; expected a header frame|time_s, sensor, qw, qx, "
                                    "qy, qz[, ax, ay, az]", 1) from None
        except (csv.Error, UnicodeDecodeError) as e:
            raise FormatError(path, f"not a CSV file: {e}", 1) from None
        time_cols = [c for c in ("frame", "time_s") if c in header]
        if len(time_cols) != 1:
            raise FormatError(path, f"the header needs exactly one of the columns 'frame' or "
                                    f"'time_s', got {header}", 1)
        need = [time_cols[0], "sensor", *_QCOLS]
        missing = [c for c in need if c not in header]
        if missing:
            raise FormatError(path, f"missing column(s) {missing}; the header is {header}", 1)
        accel = [c in header for c in _ACOLS]
        if any(accel) and not all(accel):
            raise FormatError(path, "give all of the columns ax, ay, az or none", 1)
        col = {c: header.index(c) for c in header}
        rows = []
        try:
            for fields in reader:
                line = reader.line_num
                if not fields or all(not s.strip() for s in fields):
                    continue
                if len(fields) != len(header):
                    raise FormatError(path, f"expected {len(header)} fields like the header, got "
                                            f"{len(fields)}", line)
                s = fields[col["sensor"]].strip()
                if s not in names:
                    raise FormatError(path, f"unknown sensor {s!r}; imu.json lists {list(names)}",
                                      line)
                key = _float(path, line, time_cols[0], fields[col[time_cols[0]]])
                q = np.array([_float(path, line, c, fields[col[c]]) for c in _QCOLS])
                if not np.isfinite(q).all() or np.linalg.norm(q) <= 1e-6:
                    raise FormatError(path, f"sensor {s!r}: quaternion (qw, qx, qy, qz) = "
                                            f"{q.tolist()} is zero, NaN or infinite; expected a "
                                            f"(w, x, y, z) unit quaternion", line)
                a = (np.array([_float(path, line, c, fields[col[c]]) for c in _ACOLS])
                     if all(accel) else np.full(3, np.nan))
                if all(accel) and not np.isfinite(a).all():
                    raise FormatError(path, f"sensor {s!r}: ax, ay, az must be finite (m/s²)", line)
                rows.append((line, key, names.index(s), q, a))
        except (csv.Error, UnicodeDecodeError) as e:
            raise FormatError(path, f"not a CSV file: {e}", reader.line_num) from None
    if not rows:
        raise FormatError(path, "holds no samples")
    return rows, time_cols[0]


def read_imu_csv(path: str | Path, table: IMUTable, n_frames: int
                 ) -> tuple[IMUData, IMUData | None]:
    """The tracking and validation streams of ``imu.csv`` on the video clock (``n_frames``).

    Returns:
        ``(tracking, validation or None)`` :class:`IMUData` with ``quats (T, S, 4)``
        (w, x, y, z) float64 ``R_TS = R_TI R_IS``, NaN rows for dropouts, and ``accel``
        ``(T, S, 3)`` (NaN where not given).
    """
    path = Path(path)
    names = table.rig.names("all")
    rows, kind = _rows(path, names)
    T, S = n_frames, len(names)
    Q = np.full((T, S, 4), np.nan)
    A = np.full((T, S, 3), np.nan)
    raw = quaternion.validate_unit(torch.from_numpy(np.stack([r[3] for r in rows])),
                                   name="columns qw, qx, qy, qz", path=path).numpy()
    if kind == "frame":
        seen: dict[tuple[int, int], int] = {}
        for (line, key, s, _, a), q in zip(rows, raw, strict=True):
            if key != int(key) or key < 0:
                raise FormatError(path, f"column 'frame' must be a video frame index >= 0, got "
                                        f"{key}", line)
            t = int(key)
            if t >= T:
                raise FormatError(path, f"frame {t} is past the video's last frame {T - 1}", line)
            if (t, s) in seen:
                raise FormatError(path, f"sensor {names[s]!r} has a second sample for frame {t} "
                                        f"(first on line {seen[t, s]})", line)
            seen[t, s] = line
            Q[t, s], A[t, s] = q, a
    else:
        video_t = np.arange(T) / table.fps
        for s in range(S):
            mine = [(r[1] + table.time_offset_s, q, r[4], r[0]) for r, q in zip(rows, raw, strict=True)
                    if r[2] == s]
            if not mine:
                continue
            mine.sort(key=lambda m: m[0])
            ts = np.array([m[0] for m in mine])
            dup = np.nonzero(np.diff(ts) <= 0)[0]
            if len(dup):
                raise FormatError(path, f"sensor {names[s]!r} has two samples at time_s "
                                        f"{ts[dup[0]] - table.time_offset_s}", mine[dup[0] + 1][3])
            qs = np.stack([m[1] for m in mine])
            acc = np.stack([m[2] for m in mine])
            Q[:, s], A[:, s] = _resample(ts, qs, acc, video_t, table.max_gap_s)
    absent = [names[s] for s in range(S) if np.isnan(Q[:, s]).all()]
    if absent:
        raise FormatError(path, f"no samples in the video's {T} frames for sensor(s) {absent}")
    q = torch.from_numpy(Q)
    ok = ~torch.isnan(q).any(-1)
    q = torch.where(ok[..., None], quaternion.multiply(table.q_TI.expand_as(q), q), q)
    q = torch.where(q[..., :1] < 0, -q, q)  # w ≥ 0 like the synthetic streams (q ≡ −q)
    track = table.rig.names("tracking")
    lost0 = [n for n in track if not bool(ok[0, names.index(n)])]
    if lost0:
        raise FormatError(path, f"tracking sensor(s) {lost0} have no sample at video frame 0; "
                                f"the trackers estimate the sensor-to-bone offsets there (Eq. 4.9)")
    full = IMUData(q, torch.from_numpy(A), table.fps, names)
    val = table.rig.names("validation")
    return full.select(track), (full.select(val) if val else None)


def _resample(ts: np.ndarray, qs: np.ndarray, acc: np.ndarray, video_t: np.ndarray, max_gap: float):
    """One sensor's samples at times ``ts`` → video times (slerp; NaN outside or across gaps)."""
    T = len(video_t)
    Q, A = np.full((T, 4), np.nan), np.full((T, 3), np.nan)
    eps = 1e-9
    j = np.searchsorted(ts, video_t - eps, side="left")  # first sample at or after t (± eps)
    jc = np.minimum(j, len(ts) - 1)
    exact = (j < len(ts)) & (np.abs(ts[jc] - video_t) <= eps)
    Q[exact], A[exact] = qs[jc[exact]], acc[jc[exact]]
    jp = np.maximum(j - 1, 0)
    inner = ~exact & (j > 0) & (j < len(ts)) & (ts[jc] - ts[jp] <= max_gap)
    if inner.any():
        lo, hi = jp[inner], jc[inner]
        u = (video_t[inner] - ts[lo]) / (ts[hi] - ts[lo])
        Q[inner] = quaternion.slerp(torch.from_numpy(qs[lo]), torch.from_numpy(qs[hi]),
                                    torch.from_numpy(u)).numpy()
        A[inner] = (1 - u)[:, None] * acc[lo] + u[:, None] * acc[hi]
    return Q, A


def write_imu_files(directory: str | Path, imu: IMUData, validation: IMUData | None, rig: IMURig,
                    fps: float, column: str = "frame", time_offset_s: float = 0.0,
                    camera_imu_offset_frames: int = 0) -> tuple[Path, Path]:
    """Write ``imu.json`` and ``imu.csv`` of streams on the video clock (dropouts: no row).

    Args:
        imu, validation: :class:`IMUData` of the tracking / validation sensors (rig order).
        rig: where the sensors sit.
        fps: video frame rate.
        column: ``"frame"`` (video frame indices) or ``"time_s"`` (seconds,
            ``t / fps − time_offset_s``).
    """
    if column not in ("frame", "time_s"):
        raise ConfigError(f"column must be 'frame' or 'time_s', got {column!r}")
    d = Path(directory)
    sensors = {n: {"bone": b, "role": "tracking"} for n, b in rig.sensors.items()}
    sensors.update({n: {"bone": b, "role": "validation"} for n, b in rig.validation.items()})
    table = {"fps": float(fps), "sensors": sensors, "inertial_to_world": [1.0, 0.0, 0.0, 0.0],
             "camera_imu_offset_frames": int(camera_imu_offset_frames)}
    if column == "time_s":
        table["time_offset_s"] = float(time_offset_s)
    (d / "imu.json").write_text(json.dumps(table, indent=1) + "\n")
    streams = [imu] + ([validation] if validation is not None else [])
    with open(d / "imu.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow([column, "sensor", *_QCOLS, *_ACOLS])
        T = imu.quats.shape[0]
        for t in range(T):
            key = t if column == "frame" else repr(t / fps - time_offset_s)
            for st in streams:
                q, a = st.quats[t].double().numpy(), st.accel[t].double().numpy()
                for s, name in enumerate(st.names):
                    if np.isnan(q[s]).any():
                        continue
                    w.writerow([key, name, *map(repr, q[s].tolist()), *map(repr, a[s].tolist())])
    return d / "imu.json", d / "imu.csv"
