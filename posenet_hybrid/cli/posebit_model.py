"""``posenet-hybrid posebit-model``: a complete posebit model (classifier + MoCap database) for
``estimate`` and ``retrieve`` (:func:`posenet_hybrid.posebits.fitting.train_posebit_model`)."""

from __future__ import annotations

from pathlib import Path

from .common import add_common, load_thesis31_motions

NAME = "posebit-model"
CPU_ONLY = True
OWN_CONFIG = False


def register(subparsers):
    from ..data.procedural import MOTIONS

    p = subparsers.add_parser(NAME, help="train a posebit model for estimate and retrieve",
                              description="Renders labelled images of the motions, builds the MoCap "
                              "database, selects posebits and trains the pairwise structural SVM "
                              "(posebits/model.py).")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--mocap", nargs="+", metavar="FILE", help="mocap files (category: folder name)")
    src.add_argument("--procedural", nargs="*", metavar="KIND", choices=MOTIONS,
                     help=f"built-in procedural motions ({', '.join(MOTIONS)}; none named: all)")
    p.add_argument("--out", type=Path, required=True, help="model folder")
    p.add_argument("--per-file", type=int, default=40, help="training images per motion")
    p.add_argument("--n-select", type=int, default=10, help="posebits to select (at most 14)")
    p.add_argument("--fps", type=float, default=15.0, help="motions are subsampled to about this rate")
    p.add_argument("--images", type=Path, default=None, help="keep the rendered training images here")
    p.add_argument("--seed", type=int, default=0)
    add_common(p)
    return p


def motions_of(args) -> tuple[list, list[str]]:
    """The training motions and their categories: procedural kinds (all without names) or
    mocap files (category: the folder name), subsampled to about ``--fps``."""
    if args.procedural is not None:
        from ..data.procedural import MOTIONS, procedural_motion

        kinds = args.procedural or list(MOTIONS)
        return [procedural_motion(k, seconds=4.0, fps=args.fps) for k in kinds], list(kinds)
    motions, cats = [], []
    for path, m in zip(args.mocap, load_thesis31_motions(args.mocap), strict=True):
        m = m.slice(0, None, max(1, int(round(m.fps / args.fps))))
        m.name = f"{Path(path).parent.name}/{Path(path).stem}"
        motions.append(m)
        cats.append(Path(path).parent.name)
    return motions, cats


def run(args) -> int:
    from ..posebits.fitting import train_posebit_model

    motions, cats = motions_of(args)
    model, report = train_posebit_model(motions, cats, n_select=args.n_select, per_motion=args.per_file,
                                        seed=args.seed, out_images=args.images)
    model.save(args.out)
    print(f"{model!r}: posebits {', '.join(report['selected'])}; training accuracy "
          f"{100 * report['train_bit_accuracy']:.1f} %; saved to {args.out}")
    return 0
