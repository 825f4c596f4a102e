"""Fuzzing of every file reader with mutated REAL files (issue #9).

The token-level fuzz tests of the BVH and ASF/AMC readers (tests/body/) insert
and delete words; here every reader gets byte-level and line-level damage:
bit flips, truncation, line deletion and duplication, and numbers replaced by
NaN, ±inf, huge, tiny and overlong values (for ``.npz`` files also array-level
damage: wrong dtype, shape, missing field, non-finite entries). The contract:
a reader either returns a valid result (finite poses) or raises
:class:`FormatError` naming the file (:class:`ConfigError` for YAML settings);
never another exception, never a hang (each case runs under a generous
SIGALRM guard that only fires on a real hang, not a timing assertion).
"""

from __future__ import annotations

import json
import re
import shutil
import signal
import zipfile
import zlib
from pathlib import Path

import numpy as np
import pytest
import torch

from posenet_hybrid.body.formats import read_asf_amc, read_bvh, read_cmu_expmap, read_deepmimic
from posenet_hybrid.errors import ConfigError, FormatError
from posenet_hybrid.sensors.imu import IMUData

pytestmark = pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning",
                                        "ignore::posenet_hybrid.errors.PosenetWarning")
HANG_S = 20  # a case taking this long is a hang (typical cases take milliseconds)
NUMBER = re.compile(rb"-?\d+(?:\.\d*)?(?:[eE][-+]?\d+)?")
BAD_NUMBERS = [b"nan", b"NaN", b"inf", b"-inf", b"Infinity", b"-Infinity", b"1e308", b"-1e308",
               b"1e999", b"1e-320", b"0", b"-0", b"123456789012345678901234567890", b"1e400",
               b"0x1F", b"1_000", b""]


class Hang(Exception):
    """Raised by the alarm guard when a case runs for HANG_S seconds."""


def _alarm(signum, frame):
    raise Hang(f"reader did not return within {HANG_S} s")


def call_guarded(fn):
    """``fn()`` under a SIGALRM hang guard."""
    old = signal.signal(signal.SIGALRM, _alarm)
    signal.alarm(HANG_S)
    try:
        return fn()
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


# --------------------------------------------------------------------------- mutations
def flip_bytes(b: bytes, rng) -> bytes:
    a = bytearray(b)
    for _ in range(int(rng.integers(1, 6))):
        k = int(rng.integers(len(a)))
        a[k] ^= int(rng.integers(1, 256))
    return bytes(a)


def truncate(b: bytes, rng) -> bytes:
    return b[: int(rng.integers(0, len(b)))]


def delete_line(b: bytes, rng) -> bytes:
    lines = b.split(b"\n")
    k = int(rng.integers(len(lines)))
    return b"\n".join(lines[:k] + lines[k + 1:])


def duplicate_line(b: bytes, rng) -> bytes:
    lines = b.split(b"\n")
    k = int(rng.integers(len(lines)))
    return b"\n".join(lines[: k + 1] + lines[k:])


def replace_number(b: bytes, rng) -> bytes:
    spans = [m.span() for m in NUMBER.finditer(b)]
    if not spans:
        return flip_bytes(b, rng)
    out = b
    for _ in range(int(rng.integers(1, 4))):
        i, j = spans[int(rng.integers(len(spans)))]
        out = out[:i] + BAD_NUMBERS[int(rng.integers(len(BAD_NUMBERS)))] + out[j:]
        spans = [m.span() for m in NUMBER.finditer(out)] or [(0, 0)]
    return out


TEXT_MUTATIONS = (flip_bytes, truncate, delete_line, duplicate_line, replace_number,
                  replace_number)


def mutate_text(b: bytes, rng) -> tuple[str, bytes]:
    op = TEXT_MUTATIONS[int(rng.integers(len(TEXT_MUTATIONS)))]
    return op.__name__, op(b, rng)


def fuzz_files(originals: dict[Path, bytes], read, cases: int, seed: int, check=None,
               mutate=mutate_text, allowed=FormatError) -> dict[str, int]:
    """Mutate one of ``originals`` per case (others restored), call ``read()``.

    Returns counts of ``ok`` and ``error`` cases. Fails on any exception other than
    ``allowed``, on an error message that does not name a file of the case, on a
    hang, or when ``check(result)`` fails.
    """
    rng = np.random.default_rng(seed)
    files = list(originals)
    counts = {"ok": 0, "error": 0}
    for case in range(cases):
        for p, data in originals.items():
            p.write_bytes(data)
        target = files[case % len(files)]
        op, data = mutate(originals[target], rng)
        target.write_bytes(data)
        try:
            out = call_guarded(read)
        except allowed as e:
            msg = str(e)
            assert any(p.name in msg for p in files) or str(target.parent) in msg, (
                f"case {case} ({op} of {target.name}): message names no file: {msg}")
            counts["error"] += 1
            continue
        except Hang:
            pytest.fail(f"case {case} ({op} of {target.name}): reader hung")
        except Exception as e:  # noqa: BLE001 - the point of the test
            raise AssertionError(f"case {case} ({op} of {target.name}) raised "
                                 f"{type(e).__name__}: {e}") from e
        if check is not None:
            check(out)
        counts["ok"] += 1
    for p, data in originals.items():
        p.write_bytes(data)
    return counts


def finite_motion(m) -> None:
    assert torch.isfinite(m.poses).all(), "a parsed motion has non-finite poses"
    assert torch.isfinite(m.skeleton.rest_positions).all()
    assert m.fps > 0 and np.isfinite(m.fps)


# --------------------------------------------------------------------------- motion formats
def _bvh_head(path: Path, n_frames: int) -> bytes:
    lines = path.read_text().splitlines()
    k = next(i for i, ln in enumerate(lines) if ln.strip() == "MOTION")
    head = lines[: k + 1] + [f"Frames: {n_frames}", lines[k + 2]] + lines[k + 3: k + 3 + n_frames]
    return ("\n".join(head) + "\n").encode()


def test_bvh_mutations(mocap, tmp_path):
    p = tmp_path / "walk.bvh"
    orig = {p: _bvh_head(sorted((mocap / "cmu_bvh" / "walk").glob("*.bvh"))[0], 4)}
    n = fuzz_files(orig, lambda: read_bvh(p, scale=0.056444), 240, seed=1, check=finite_motion)
    assert n["error"] > 60 and n["ok"] > 20, n


def test_asf_amc_mutations(mocap, tmp_path):
    d = mocap / "cmu_asfamc"
    lines = (d / "test.amc").read_text().splitlines()
    stop = next(i for i, ln in enumerate(lines) if ln.strip() == "4")
    asf, amc = tmp_path / "s.asf", tmp_path / "s.amc"
    orig = {asf: (d / "test.asf").read_bytes(), amc: ("\n".join(lines[:stop]) + "\n").encode()}
    n = fuzz_files(orig, lambda: read_asf_amc(asf, amc), 240, seed=2, check=finite_motion)
    assert n["error"] > 60 and n["ok"] > 20, n


def test_cmu_expmap_mutations(mocap, tmp_path):
    d = mocap / "cmu38_expmap"
    src = sorted((d / "train" / "walking").glob("*.txt"))[0]
    clip, skel = tmp_path / "walking_1.txt", tmp_path / "cmu38_skeleton.json"
    head = b"\n".join(src.read_bytes().split(b"\n")[:4]) + b"\n"
    orig = {clip: head, skel: (d / "cmu38_skeleton.json").read_bytes()}
    n = fuzz_files(orig, lambda: read_cmu_expmap(clip, skel, scale=0.056444), 240, seed=3,
                   check=finite_motion)
    assert n["error"] > 60 and n["ok"] > 20, n


def test_deepmimic_mutations(mocap, tmp_path):
    d = mocap / "deepmimic"
    data = json.loads((d / "humanoid3d_walk.txt").read_text())
    data["Frames"] = data["Frames"][:4]
    clip, char = tmp_path / "humanoid3d_walk.txt", tmp_path / "humanoid3d_character.json"
    orig = {clip: json.dumps(data, indent=1).encode(),
            char: (d / "humanoid3d_character.json").read_bytes()}
    n = fuzz_files(orig, lambda: read_deepmimic(clip, char), 240, seed=4, check=finite_motion)
    assert n["error"] > 60 and n["ok"] > 20, n


# --------------------------------------------------------------------------- npz files
def _npz_bytes(arrays: dict, compressed: bool) -> bytes:
    import io

    buf = io.BytesIO()
    (np.savez_compressed if compressed else np.savez)(buf, **arrays)
    return buf.getvalue()


def _read_npz_bytes(b: bytes) -> dict:
    import io

    with np.load(io.BytesIO(b), allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def mutate_npz(b: bytes, rng) -> tuple[str, bytes]:
    """Byte-level damage of the archive, or array-level damage of one field."""
    kind = int(rng.integers(7))
    if kind == 0:
        return "flip_bytes", flip_bytes(b, rng)
    if kind == 6:  # damage an .npy header (readable in uncompressed archives)
        heads = [m.start() for m in re.finditer(rb"\{'descr'", b)]
        if not heads:
            return "flip_bytes", flip_bytes(b, rng)
        a = bytearray(b)
        h = heads[int(rng.integers(len(heads)))]
        for _ in range(int(rng.integers(1, 4))):
            a[h + int(rng.integers(70))] = int(rng.choice(list(b"(){}[],:'\" 0123456789x")))
        return "npy_header", bytes(a)
    if kind == 1:
        return "truncate", truncate(b, rng)
    arrays = _read_npz_bytes(b)
    compressed = zipfile.ZipFile(__import__("io").BytesIO(b)).infolist()[0].compress_type != 0
    k = sorted(arrays)[int(rng.integers(len(arrays)))]
    a = arrays[k]
    if kind == 2:
        arrays.pop(k)
        op = f"drop {k}"
    elif kind == 3 and a.dtype.kind == "f" and a.size:
        a = a.copy()
        flat = a.reshape(-1)
        for _ in range(int(rng.integers(1, 4))):
            flat[int(rng.integers(flat.size))] = rng.choice([np.nan, np.inf, -np.inf, 1e308, 0.0])
        arrays[k] = a
        op = f"bad values in {k}"
    elif kind == 4:
        choices = [a.astype(np.float32) if a.dtype.kind in "fiu" else a,
                   np.array(["x"] * max(a.size, 1)), a.astype(object).astype(str)
                   if a.dtype.kind != "U" else np.zeros(a.shape), np.zeros(a.shape, np.int8)]
        arrays[k] = choices[int(rng.integers(len(choices)))]
        op = f"dtype of {k}"
    else:
        if a.ndim:
            sl = [slice(None)] * a.ndim
            ax = int(rng.integers(a.ndim))
            sl[ax] = slice(0, max(a.shape[ax] - 1, 0))
            arrays[k] = a[tuple(sl)] if rng.integers(2) else a[None]
        else:
            arrays[k] = np.array([a, a])
        op = f"shape of {k}"
    return op, _npz_bytes(arrays, compressed)


@pytest.fixture(scope="module")
def sequence_dir(mocap, tmp_path_factory):
    """An outdoor sequence made from a real CMU BVH walk (4 frames, no images), saved."""
    from posenet_hybrid.data.synth import make_sequence, read_mocap

    src = sorted((mocap / "cmu_bvh" / "walk").glob("*.bvh"))[0]
    seq = make_sequence(read_mocap(src), "outdoor", seed=5, frames=4, images=False)
    return seq.save(tmp_path_factory.mktemp("fuzzseq") / "outdoor_walk")


def test_imu_npz_mutations(sequence_dir, tmp_path):
    p = tmp_path / "imu.npz"
    orig = {p: (sequence_dir / "imu.npz").read_bytes()}

    def check(imu):
        v = imu.valid
        assert torch.allclose(imu.quats[v].norm(dim=-1), torch.ones((), dtype=imu.quats.dtype))
        assert torch.isfinite(imu.accel[v]).all()

    n = fuzz_files(orig, lambda: IMUData.load(p), 200, seed=6, check=check, mutate=mutate_npz)
    assert n["error"] > 60, n


def _mutate_sequence_file(b: bytes, rng) -> tuple[str, bytes]:
    return mutate_npz(b, rng) if b[:2] == b"PK" else mutate_text(b, rng)


@pytest.mark.parametrize("name", ["meta.json", "cameras.json", "cameras_true.json",
                                  "silhouettes.npz", "imu.npz", "validation_imu.npz",
                                  "ground_truth.npz"])
def test_sequence_loader_mutations(sequence_dir, tmp_path, name):
    from posenet_hybrid.data import SyntheticSequence

    d = tmp_path / "seq"
    shutil.copytree(sequence_dir, d)
    p = d / name
    n = fuzz_files({p: p.read_bytes()}, lambda: SyntheticSequence.load(d), 40,
                   seed=zlib.crc32(name.encode()) % 1000, mutate=_mutate_sequence_file)
    assert n["error"] > 10, n


# --------------------------------------------------------------------------- YAML settings
@pytest.mark.parametrize("which", ["lht", "ikst"])
def test_settings_yaml_mutations(tmp_path, which):
    from posenet_hybrid.tracking.local import LHTConfig
    from posenet_hybrid.tracking.sampling import IKSTConfig

    cls = {"lht": LHTConfig, "ikst": IKSTConfig}[which]
    src = Path(__file__).resolve().parents[1] / "configs" / f"{which}.yaml"
    p = tmp_path / f"{which}.yaml"
    n = fuzz_files({p: src.read_bytes()}, lambda: cls.from_yaml(p), 200, seed=7,
                   allowed=ConfigError)
    assert n["error"] > 30 and n["ok"] > 30, n


# --------------------------------------------------------------------------- regressions
# Cases the fuzzing found; each raised another exception type or returned non-finite
# values before the fix.
def _expect(exc, fn, *words):
    with pytest.raises(exc) as e:
        fn()
    for w in words:
        assert w in str(e.value), str(e.value)


def test_bvh_tiny_frame_time_and_overflowing_offsets(mocap, tmp_path):
    text = _bvh_head(sorted((mocap / "cmu_bvh" / "walk").glob("*.bvh"))[0], 2).decode()
    lines = text.splitlines()
    k = next(i for i, ln in enumerate(lines) if ln.startswith("Frame Time"))
    p = tmp_path / "tiny.bvh"
    p.write_text("\n".join(lines[:k] + ["Frame Time: 1e-320"] + lines[k + 1:]))
    _expect(FormatError, lambda: read_bvh(p), "tiny.bvh", f"line {k + 1}", "Frame Time")
    j = [i for i, ln in enumerate(lines) if ln.strip().startswith("OFFSET")][:3]
    for i in j:  # three chained offsets of 1e308 overflow the rest positions
        lines[i] = lines[i].split("OFFSET")[0] + "OFFSET 1e308 0 0"
    p.write_text("\n".join(lines))
    _expect(FormatError, lambda: read_bvh(p), "tiny.bvh", "joint", "not finite")


def test_asf_huge_bone_length(mocap, tmp_path):
    d = mocap / "cmu_asfamc"
    asf = re.sub(r"length\s+[0-9.]+", "length 1e308", (d / "test.asf").read_text())
    assert asf.count("1e308") > 20  # chained bones of 1e308 overflow the rest positions
    lines = (d / "test.amc").read_text().splitlines()
    stop = next(i for i, ln in enumerate(lines) if ln.strip() == "3")
    (tmp_path / "h.asf").write_text(asf)
    (tmp_path / "h.amc").write_text("\n".join(lines[:stop]))
    _expect(FormatError, lambda: read_asf_amc(tmp_path / "h.asf", tmp_path / "h.amc"),
            "h.asf", "joint", "not finite")


def test_cmu_expmap_overflowing_angle(mocap, tmp_path):
    d = mocap / "cmu38_expmap"
    src = sorted((d / "train" / "walking").glob("*.txt"))[0]
    rows = src.read_text().splitlines()[:3]
    vals = rows[2].split(",")
    vals[6] = "-1e308"  # x of joint 1 (lhipjoint): theta² overflows in Rodrigues' formula
    rows[2] = ",".join(vals)
    p = tmp_path / "walking_9.txt"
    p.write_text("\n".join(rows) + "\n")
    _expect(FormatError, lambda: read_cmu_expmap(p, d / "cmu38_skeleton.json"),
            "walking_9.txt", "line 3", "frame")


def test_deepmimic_tiny_duration_and_huge_offsets(mocap, tmp_path):
    d = mocap / "deepmimic"
    data = json.loads((d / "humanoid3d_walk.txt").read_text())
    data["Frames"] = [data["Frames"][0], data["Frames"][1]]
    data["Frames"][0][0] = 1e-320
    clip = tmp_path / "humanoid3d_x.txt"
    clip.write_text(json.dumps(data))
    char = d / "humanoid3d_character.json"
    _expect(FormatError, lambda: read_deepmimic(clip, char), "humanoid3d_x.txt", "frame rate")
    c = json.loads(char.read_text())
    for j in c["Skeleton"]["Joints"][1:4]:
        j["AttachY"] = 1e308
    char2 = tmp_path / "humanoid3d_character.json"
    char2.write_text(json.dumps(c))
    _expect(FormatError, lambda: read_deepmimic(d / "humanoid3d_walk.txt", char2),
            "humanoid3d_character.json", "joint", "not finite")


def test_damaged_deflate_stream_is_a_format_error(sequence_dir, tmp_path):
    """A compressed member whose data (not its headers) is damaged made zlib raise."""
    from posenet_hybrid.data.sequence import read_npz

    b = bytearray((sequence_dir / "ground_truth.npz").read_bytes())
    zf = zipfile.ZipFile(sequence_dir / "ground_truth.npz")
    info = max(zf.infolist(), key=lambda i: i.compress_size)
    start = info.header_offset + 30 + len(info.filename.encode()) + len(info.extra)
    for k in range(start + 10, start + info.compress_size - 10, 97):
        b[k] ^= 0x5A
    p = tmp_path / "ground_truth.npz"
    p.write_bytes(bytes(b))
    _expect(FormatError, lambda: read_npz(p), "ground_truth.npz", "not a readable .npz")
    buf = _npz_bytes({"a": np.zeros(3)}, compressed=False)
    k = buf.index(b"'shape': (3,)")
    (tmp_path / "header.npz").write_bytes(buf[:k] + b"'shape': (3,(" + buf[k + 13:])
    _expect(FormatError, lambda: read_npz(tmp_path / "header.npz"), "header.npz")
    np.save(tmp_path / "single.npy", np.zeros(3))
    (tmp_path / "single.npy").rename(tmp_path / "single.npz")
    _expect(FormatError, lambda: read_npz(tmp_path / "single.npz"), "single.npz", ".npy")


@pytest.mark.parametrize("text, words", [
    ("lht: [1, 2\n", ["not valid YAML"]),
    ("- 1\n- 2\n", ["must be a mapping"]),
    ("lht:\n  lambda_sensor: abc\n", ["lht.lambda_sensor", "float"]),
    ("lht:\n  damping: 1e-3\n", ["lht.damping", "1.0e-3"]),
    ("lht:\n  icp_rounds: 2.5\n", ["lht.icp_rounds", "int"]),
    ("lht:\n  use_sensors: 1\n", ["lht.use_sensors", "bool"]),
    ("lht:\n  kernel_scale_m: .nan\n", ["kernel_scale_m"]),
    ("lht:\n  1: 2\n", ["unknown"]),
    ("lht:\n  jacobian: numeric\n", ["jacobian"]),
])
def test_settings_errors_are_config_errors_naming_the_file(tmp_path, text, words):
    from posenet_hybrid.tracking.local import LHTConfig

    p = tmp_path / "bad_settings.yaml"
    p.write_text(text)
    _expect(ConfigError, lambda: LHTConfig.from_yaml(p), "bad_settings.yaml", *words)


def test_settings_file_not_utf8(tmp_path):
    from posenet_hybrid.tracking.local import LHTConfig

    p = tmp_path / "latin.yaml"
    p.write_bytes(b"lht:\n  jacobian: \xe9\n")
    _expect(ConfigError, lambda: LHTConfig.from_yaml(p), "latin.yaml")
    _expect(ConfigError, lambda: LHTConfig.from_yaml(tmp_path / "missing.yaml"), "missing.yaml")
