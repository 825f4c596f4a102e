"""``posenet-hybrid render-posebits``: labelled person images for posebit training and testing
(:func:`posenet_hybrid.posebits.render.render_posebit_images`)."""

from __future__ import annotations

from pathlib import Path

from .common import add_common, load_thesis31_motions

NAME = "render-posebits"
CPU_ONLY = True
OWN_CONFIG = False


def register(subparsers):
    p = subparsers.add_parser(NAME, help="render labelled person images for posebit training")
    p.add_argument("--mocap", nargs="+", required=True, metavar="FILE", help="training mocap files")
    p.add_argument("--test-mocap", nargs="+", metavar="FILE",
                   help="test mocap files (default: the last quarter of --mocap)")
    p.add_argument("--out", type=Path, required=True, help="output directory (train/, test/)")
    p.add_argument("--per-file", type=int, default=100, help="images per mocap file")
    p.add_argument("--size", type=int, nargs=2, default=(128, 64), metavar=("H", "W"))
    p.add_argument("--seed", type=int, default=0)
    add_common(p)
    return p


def split_files(files: list[Path], tests: list[Path]) -> tuple[list[Path], list[Path]]:
    """Training and test files: without ``tests``, the last quarter of ``files`` (by source
    file, so that test motions are unseen; one file: no test set)."""
    if tests:
        return files, tests
    n_test = max(1, len(files) // 4) if len(files) > 1 else 0
    return files[: len(files) - n_test], files[len(files) - n_test:]


def run(args) -> int:
    from ..posebits.render import render_posebit_images

    files, tests = split_files([Path(p) for p in args.mocap],
                               [Path(p) for p in args.test_mocap] if args.test_mocap else [])
    size = tuple(args.size)
    render_posebit_images(load_thesis31_motions(files), args.out / "train",
                          per_motion=args.per_file, out_size=size, seed=args.seed)
    if tests:
        render_posebit_images(load_thesis31_motions(tests), args.out / "test",
                              per_motion=args.per_file, out_size=size, seed=args.seed + 1)
    print(f"wrote {args.out / 'train'}" + (f" and {args.out / 'test'}" if tests else ""))
    return 0
