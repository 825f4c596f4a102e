"""Many sequences: track_many equals tracking each sequence alone, in one process or several."""

import numpy as np
import pytest

from posenet_hybrid.cli import main
from posenet_hybrid.data.procedural import procedural_motion
from posenet_hybrid.data.real import export_real
from posenet_hybrid.data.synth import make_sequence
from posenet_hybrid.errors import ConfigError
from posenet_hybrid.evaluation.batch import output_dirs, track_many
from posenet_hybrid.tracking.registry import make_tracker

TINY = {"n_particles": 16, "n_layers": 2, "samples": 100}


@pytest.fixture(scope="module")
def folders(tmp_path_factory):
    """Two tiny outdoor sequences on disk, one as a benchmark sequence, one as a recording."""
    root = tmp_path_factory.mktemp("many")
    a = make_sequence(procedural_motion("walking", 0.2, 40), "outdoor", seed=1, frames=3)
    b = make_sequence(procedural_motion("kicks", 0.2, 40), "outdoor", seed=2, frames=3)
    return root, {"syn_a": (a.save(root / "syn_a"), a), "rec_b": (export_real(b, root / "rec_b"), b)}


def test_output_dirs(tmp_path):
    assert output_dirs(["x/s1"], tmp_path) == [tmp_path]
    assert output_dirs(["x/s1", "y/s1", "z/s2"], tmp_path) == [
        tmp_path / "s1", tmp_path / "s1_2", tmp_path / "s2"]


def test_single_process_equals_each_sequence_alone(folders, tmp_path):
    root, seqs = folders
    items = track_many([d for d, _ in seqs.values()], "ikst", tmp_path, config=TINY, frames=2)
    assert [it.out.name for it in items] == list(seqs)
    for it, (_, seq) in zip(items, seqs.values(), strict=True):
        x0 = None if it.out.name.startswith("syn") else seq.ground_truth.poses[0]
        ref = make_tracker("ikst", seq, TINY).track(seq, x0=x0, frames=2, progress=False)
        got = np.load(it.out / "poses.npz")["poses"]
        np.testing.assert_array_equal(got, ref.poses.numpy())
        assert it.frames == 2 and (it.out / "motion.bvh").is_file()


def test_cli_takes_a_folder_of_sequences(folders, tmp_path):
    root, seqs = folders
    cfg = tmp_path / "ikst.yaml"
    cfg.write_text("".join(f"{k}: {v}\n" for k, v in TINY.items()))
    assert main(["track", "--tracker", "video-global", "--sequence", str(root), "--out",
                 str(tmp_path / "res"), "--frames", "2", "--config", str(cfg)]) == 0
    assert sorted(p.name for p in (tmp_path / "res").iterdir()) == sorted(seqs)
    for name in seqs:
        assert np.load(tmp_path / "res" / name / "poses.npz")["poses"].shape == (2, 31)


def test_bad_arguments(folders, tmp_path):
    d = next(iter(folders[1].values()))[0]
    with pytest.raises(ConfigError, match="unknown tracker"):
        track_many([d], "magic", tmp_path)
    with pytest.raises(ConfigError, match="workers"):
        track_many([d], "ikst", tmp_path, workers=0)


@pytest.mark.slow
def test_lightning_workers_equal_the_single_process_run(folders, tmp_path):
    root, seqs = folders
    dirs = [d for d, _ in seqs.values()]
    one = track_many(dirs, "ikst", tmp_path / "one", config=TINY, frames=3, threads=1)
    two = track_many(dirs, "ikst", tmp_path / "two", config=TINY, frames=3, workers=2, threads=1)
    for a, b in zip(one, two, strict=True):
        assert a.out.name == b.out.name and a.frames == b.frames == 3
        za, zb = np.load(a.out / "poses.npz"), np.load(b.out / "poses.npz")
        for k in ("poses", "energy", "flagged"):
            np.testing.assert_array_equal(za[k], zb[k])
