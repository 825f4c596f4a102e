"""posenet_hybrid/cli/render_posebits.py: the train/test split by source file."""

from pathlib import Path

from posenet_hybrid.cli.render_posebits import split_files


def test_split_by_file():
    files = [Path(f"m{i}.bvh") for i in range(8)]
    assert split_files(files, []) == (files[:6], files[6:])  # the last quarter is the test set
    assert split_files(files[:1], []) == (files[:1], [])
    assert split_files(files[:2], []) == (files[:1], files[1:2])
    assert split_files(files, [Path("t.bvh")]) == (files, [Path("t.bvh")])
