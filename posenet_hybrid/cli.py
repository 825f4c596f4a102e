"""The ``posenet-hybrid`` command.

Subcommands:
    demo    run the built-in demo on procedural motion (no external data needed)
    synth   generate indoor/outdoor synthetic multi-view + IMU sequences from mocap files
    track   run a tracker (lht, video-local) on sequence directories
    evaluate  metrics.json and error plots of a tracking result
    render-posebits  render labelled person images (posebit training/test sets)
    annotate  label images with posebits in a local web app (annotate export: labels CSV)
    train-posebits   train the posebit classifier (the LightningCLI of trainers/posebits.py)
    posebit-model    train a complete posebit model (classifier + MoCap database) for estimate/retrieve
    estimate  posebits and 3D pose of one person image with its 2D joints
    retrieve  images whose posebytes match a query image's top two
    bench   run every ``scripts/bench_*.py`` and rewrite ``BENCHMARKS.md``

Run ``posenet-hybrid <command> --help`` for the options of each.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

#: commands whose --config is a settings file of their own (tracker, demo, LightningCLI)
_OWN_CONFIG = ("demo", "track", "train-posebits")
#: commands that compute on the CPU whatever --device says (they say so; the trackers are not yet
#: wired to move their modules to another device)
_CPU_ONLY = ("synth", "annotate", "render-posebits", "evaluate", "bench", "estimate", "retrieve",
             "posebit-model", "track")


def _add_common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--device", default="cpu", help="torch device, e.g. cpu or cuda (default cpu)")
    p.add_argument("--config", type=Path, default=None,
                   help="YAML configuration file (for most commands: defaults of the options "
                        "above, keys as the option names, optionally under a section named "
                        "after the command)")


def _prescan(argv: list[str]) -> tuple[str | None, str | None]:
    """The subcommand and the ``--config`` value of ``argv``, before argparse checks anything."""
    command = next((a for a in argv if not a.startswith("-")), None)
    config = None
    for i, a in enumerate(argv):
        if a == "--config" and i + 1 < len(argv):
            config = argv[i + 1]
        elif a.startswith("--config="):
            config = a.split("=", 1)[1]
    return command, config


def _option_config(sub: argparse.ArgumentParser, command: str, path: Path) -> None:
    """Set ``sub``'s option defaults from the YAML file ``path`` (see ``_add_common``)."""
    import yaml

    from .errors import ConfigError, FormatError

    if not Path(path).is_file():
        raise ConfigError(f"--config {path}: no such file")
    try:
        data = yaml.safe_load(Path(path).read_text()) or {}
    except yaml.YAMLError as e:
        raise FormatError(path, f"not valid YAML: {e}") from None
    if isinstance(data, dict) and isinstance(data.get(command), dict):
        data = data[command]
    if not isinstance(data, dict):
        raise FormatError(path, f"expected a mapping of option names to values, got {type(data).__name__}")
    actions = {a.dest: a for a in sub._actions if a.dest not in ("help", "config")}
    defaults = {}
    for key, value in data.items():
        dest = str(key).replace("-", "_")
        if dest not in actions:
            raise ConfigError(f"{path}: unknown option {key!r} for '{command}'; known: "
                              + ", ".join(sorted(d for d in actions if not d.startswith("func"))))
        a = actions[dest]
        if callable(a.type) and value is not None:
            value = [a.type(str(v)) for v in value] if isinstance(value, list) else a.type(str(value))
        a.required = False
        defaults[dest] = value
    sub.set_defaults(**defaults)


def _cmd_demo(args) -> int:
    from .demo import run_demo

    report = run_demo(out=args.out, quick=args.quick, device=args.device, config=args.config)
    print(f"report: {report}")
    return 0


def _load_thesis31_motions(paths):
    from .body.retarget import retarget
    from .data.synth import read_mocap

    out = []
    for p in paths:
        m = read_mocap(p)
        out.append(m if m.skeleton.name.startswith("thesis31") else retarget(m).motion)
    return out


def _cmd_render_posebits(args) -> int:
    from .posebits.render import render_posebit_images

    files = [Path(p) for p in args.mocap]
    tests = [Path(p) for p in args.test_mocap] if args.test_mocap else []
    if not tests:  # split by source file so that test motions are unseen
        n_test = max(1, len(files) // 4) if len(files) > 1 else 0
        files, tests = files[: len(files) - n_test], files[len(files) - n_test:]
    size = tuple(args.size)
    render_posebit_images(_load_thesis31_motions(files), args.out / "train",
                          per_motion=args.per_file, out_size=size, seed=args.seed)
    if tests:
        render_posebit_images(_load_thesis31_motions(tests), args.out / "test",
                              per_motion=args.per_file, out_size=size, seed=args.seed + 1)
    print(f"wrote {args.out / 'train'}" + (f" and {args.out / 'test'}" if tests else ""))
    return 0


def _cmd_train_posebits(args) -> int:
    from .posebits.training import main as train_main

    lightning_args = list(args.lightning_args)
    if args.config is not None:
        lightning_args = ["--config", str(args.config)] + lightning_args
    train_main([args.subcommand, *lightning_args,
                "--trainer.accelerator", "cpu" if args.device == "cpu" else "auto"])
    return 0


def _cmd_posebit_model(args) -> int:
    from .posebits.model import train_posebit_model

    if args.procedural is not None:
        from .data.procedural import MOTIONS, procedural_motion

        kinds = args.procedural or list(MOTIONS)
        motions = [procedural_motion(k, seconds=4.0, fps=args.fps) for k in kinds]
        cats = list(kinds)
    else:
        motions, cats = [], []
        for path, m in zip(args.mocap, _load_thesis31_motions(args.mocap), strict=True):
            m = m.slice(0, None, max(1, int(round(m.fps / args.fps))))
            m.name = f"{Path(path).parent.name}/{Path(path).stem}"
            motions.append(m)
            cats.append(Path(path).parent.name)
    model, report = train_posebit_model(motions, cats, n_select=args.n_select, per_motion=args.per_file,
                                        seed=args.seed, out_images=args.images)
    model.save(args.out)
    print(f"{model!r}: posebits {', '.join(report['selected'])}; training accuracy "
          f"{100 * report['train_bit_accuracy']:.1f} %; saved to {args.out}")
    return 0


def _read_query(args, model):
    from .errors import FormatError
    from .posebits.files import read_person_image

    img = read_person_image(args.image)
    if tuple(img.shape[:2]) != model.image_size:
        H, W = model.image_size
        raise FormatError(args.image, f"image is {img.shape[0]}×{img.shape[1]} pixels; the model reads "
                                      f"{H}×{W} (height × width) person crops: crop the person and resize")
    return img


def _cmd_estimate(args) -> int:
    import math

    from .errors import FormatError, ShapeError
    from .posebits.files import read_joints2d, write_estimate
    from .posebits.model import PosebitModel

    model = PosebitModel.load(args.model)
    img = _read_query(args, model)
    joints = read_joints2d(args.joints)
    try:
        est = model.estimate(img[None], joints[None])
    except ShapeError as e:
        raise FormatError(args.joints, str(e)) from None
    print(f"posebits of {args.image}:")
    for p, v in zip(model.posebits, est.posebits[0].tolist(), strict=True):
        print(f"  {'yes' if v else 'no ':4s} {p.question}")
    paths = write_estimate(args.out, model, est)
    print(f"3D pose (yaw {math.degrees(float(est.yaw[0])):.0f} deg): " + ", ".join(map(str, paths.values())))
    return 0


def _cmd_retrieve(args) -> int:
    import json

    import cv2

    from .posebits.database import unpack_bits
    from .posebits.files import contact_sheet, read_person_image
    from .posebits.model import PosebitModel

    model = PosebitModel.load(args.model)
    img = _read_query(args, model)
    res = model.retrieve(img[None], args.images, k=args.k)
    top = [dict(zip(model.names, row, strict=True))
           for row in unpack_bits(res.retrieval.posebytes[0], len(model.names)).tolist()]
    files = res.files[0]
    print(f"{int(res.retrieval.n_matches[0])} images of {args.images} ({res.labels} posebits) have one of "
          f"the top {len(top)} posebytes of {args.image}; the first {len(files)}:")
    for f in files:
        print(f"  {f}")
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "matches.json").write_text(json.dumps(
        {"query": str(args.image), "images": str(args.images), "labels": res.labels, "top_posebytes": top,
         "n_matches": int(res.retrieval.n_matches[0]), "matches": files}, indent=1))
    H, W = model.image_size
    tiles = [cv2.resize(read_person_image(res.root / f).numpy(), (W, H), interpolation=cv2.INTER_AREA)
             for f in files]
    sheet = contact_sheet(img.numpy(), tiles)
    cv2.imwrite(str(args.out / "retrieval.png"), cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR))
    print(f"wrote {args.out / 'matches.json'} and {args.out / 'retrieval.png'}")
    return 0


def _cmd_track(args) -> int:
    from .data.real import find_sequences
    from .tracking.batch import track_many

    seqs = find_sequences(args.sequence)
    load_kwargs = {"fps": args.fps} if args.fps is not None else None
    items = track_many(seqs, args.tracker, args.out, config=args.config, frames=args.frames,
                       workers=args.workers, threads=args.threads, load_kwargs=load_kwargs,
                       progress=True)
    for k, it in enumerate(items):
        print(f"[{k + 1}/{len(items)}] {it.sequence}: {it.frames} frames at {it.fps:.2f} fps -> {it.out}")
    return 0


def _cmd_evaluate(args) -> int:
    import json

    import numpy as np
    import torch

    from ._npz import load_npz
    from .data import SyntheticSequence
    from .errors import FormatError
    from .evaluation.report import (
        evaluate_sequence,
        plot_error_curves,
        plot_error_histogram,
        sensor_errors,
        write_metrics,
    )

    seq = SyntheticSequence.load(args.sequence)
    path = args.result / "poses.npz"
    if not path.is_file():
        raise FormatError(path, "missing poses.npz (run posenet-hybrid track first)")
    data = load_npz(path)
    if "poses" not in data:
        raise FormatError(path, "missing field 'poses' (T, D) — not a posenet-hybrid track result")
    poses = torch.from_numpy(np.asarray(data["poses"], dtype=np.float64))
    if poses.ndim != 2 or poses.shape[1] != seq.skeleton.pose_dim:
        raise FormatError(path, f"poses must be (T, {seq.skeleton.pose_dim}), got {tuple(poses.shape)}")
    if not bool(torch.isfinite(poses).all()):
        raise FormatError(path, "poses hold NaN or inf")
    m = evaluate_sequence(seq, poses, float(data["fps"]) if "fps" in data else None)
    name = str(data["tracker"]) if "tracker" in data else "tracker"
    m["tracker"] = name
    write_metrics(m, args.out)
    e = sensor_errors(seq, poses)
    plot_error_curves({name: e}, seq.rig.names("tracking"), args.out / "error_curves.png", seq.fps)
    plot_error_histogram({name: e[1:]}, args.out / "error_histogram.png")
    print(json.dumps({k: v for k, v in m.items() if not isinstance(v, dict)}, indent=1))
    return 0


def _cmd_bench(args) -> int:
    import subprocess

    root = Path(__file__).resolve().parent.parent
    scripts = sorted((root / "scripts").glob("bench_*.py"))
    if not scripts:
        print("no scripts/bench_*.py found (bench needs a source checkout)", file=sys.stderr)
        return 2
    out = root / "BENCHMARKS.md"
    rc = 0
    for s in scripts:
        cmd = [sys.executable, str(s), "--write", str(out)] + (["--quick"] if args.quick else [])
        print("$", " ".join(cmd), flush=True)
        rc = max(rc, subprocess.call(cmd, cwd=root))
    return rc


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="posenet-hybrid", description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="command", required=True)
    p = sub.add_parser("demo", help="run the demo on built-in procedural motion")
    p.add_argument("--out", type=Path, default=Path("runs/demo"), help="output directory")
    p.add_argument("--quick", action="store_true", help="a shorter version (about a minute)")
    _add_common(p)
    p.set_defaults(func=_cmd_demo)
    from .data.synth import register_cli as register_synth

    register_synth(sub)
    from .annotate.server import register_cli as register_annotate
    from .tracking.registry import TRACKERS

    register_annotate(sub)
    for name in ("synth", "annotate"):
        _add_common(sub.choices[name])

    p = sub.add_parser("track", help="track synthetic/real sequences (poses.npz, motion.bvh)",
                       description="Track synthetic benchmark sequences (meta.json) or your own "
                       "recordings (cameras.json or calibration/; see README 'Tracking your own "
                       "recordings'). Several sequences go to OUT/<name>/, spread over --workers "
                       "CPU processes by lightning.Trainer.predict (same results as one process).")
    p.add_argument("--tracker", choices=TRACKERS, default="lht",
                   help="lht (LS), video-local (L), ikst (P), video-global (G), "
                        "global-sensor-cost (GS), rejection (RS); settings: --config configs/*.yaml")
    p.add_argument("--sequence", nargs="+", required=True, type=Path, metavar="DIR",
                   help="sequence folders, or folders whose sub-folders are sequences")
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--frames", type=int, default=None, help="track only the first N frames")
    p.add_argument("--workers", type=int, default=1, metavar="N",
                   help="processes for several sequences (Lightning ddp_spawn on the CPU; default 1)")
    p.add_argument("--threads", type=int, default=None, metavar="N",
                   help="torch threads per process (default: CPU cores / workers)")
    p.add_argument("--fps", type=float, default=None,
                   help="video frame rate of recordings without imu.json (which holds it)")
    _add_common(p)
    p.set_defaults(func=_cmd_track)
    p = sub.add_parser("evaluate", help="errors of a tracking result against the ground truth")
    p.add_argument("--sequence", type=Path, required=True, metavar="DIR")
    p.add_argument("--result", type=Path, required=True, metavar="DIR", help="output of track")
    p.add_argument("--out", type=Path, required=True)
    _add_common(p)
    p.set_defaults(func=_cmd_evaluate)
    p = sub.add_parser("render-posebits", help="render labelled person images for posebit training")
    p.add_argument("--mocap", nargs="+", required=True, metavar="FILE", help="training mocap files")
    p.add_argument("--test-mocap", nargs="+", metavar="FILE",
                   help="test mocap files (default: the last quarter of --mocap)")
    p.add_argument("--out", type=Path, required=True, help="output directory (train/, test/)")
    p.add_argument("--per-file", type=int, default=100, help="images per mocap file")
    p.add_argument("--size", type=int, nargs=2, default=(128, 64), metavar=("H", "W"))
    p.add_argument("--seed", type=int, default=0)
    _add_common(p)
    p.set_defaults(func=_cmd_render_posebits)
    p = sub.add_parser("train-posebits", help="train the posebit classifier (LightningCLI)",
                       description="Runs python -m trainers.posebits: e.g. "
                       "posenet-hybrid train-posebits --config configs/posebits/train.yaml")
    p.add_argument("subcommand", nargs="?", default="fit", choices=["fit", "validate", "predict"])
    _add_common(p)
    p.add_argument("lightning_args", nargs=argparse.REMAINDER,
                   help="further LightningCLI arguments, e.g. --data.train_dir DIR")
    p.set_defaults(func=_cmd_train_posebits)
    p = sub.add_parser("posebit-model", help="train a posebit model for estimate and retrieve",
                       description="Renders labelled images of the motions, builds the MoCap database, "
                       "selects posebits and trains the pairwise structural SVM (posebits/model.py).")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--mocap", nargs="+", metavar="FILE", help="mocap files (category: folder name)")
    from .data.procedural import MOTIONS

    src.add_argument("--procedural", nargs="*", metavar="KIND", choices=MOTIONS,
                     help=f"built-in procedural motions ({', '.join(MOTIONS)}; none named: all)")
    p.add_argument("--out", type=Path, required=True, help="model folder")
    p.add_argument("--per-file", type=int, default=40, help="training images per motion")
    p.add_argument("--n-select", type=int, default=10, help="posebits to select (at most 14)")
    p.add_argument("--fps", type=float, default=15.0, help="motions are subsampled to about this rate")
    p.add_argument("--images", type=Path, default=None, help="keep the rendered training images here")
    p.add_argument("--seed", type=int, default=0)
    _add_common(p)
    p.set_defaults(func=_cmd_posebit_model)
    p = sub.add_parser("estimate", help="posebits and 3D pose of a person image and its 2D joints")
    p.add_argument("--model", type=Path, required=True, metavar="DIR", help="from posebit-model")
    p.add_argument("--image", type=Path, required=True, metavar="PNG", help="person crop (model size)")
    p.add_argument("--joints", type=Path, required=True, metavar="JSON|NPY",
                   help="the 15 detector joints in pixels of the image (posebits/files.py)")
    p.add_argument("--out", type=Path, default=Path("runs/estimate"), help="pose.json, pose.bvh, joints.json")
    _add_common(p)
    p.set_defaults(func=_cmd_estimate)
    p = sub.add_parser("retrieve", help="images whose posebytes match a query image's top two")
    p.add_argument("--model", type=Path, required=True, metavar="DIR", help="from posebit-model")
    p.add_argument("--image", type=Path, required=True, metavar="PNG", help="query person crop")
    p.add_argument("--images", type=Path, required=True, metavar="DIR",
                   help="image set (labels.csv) or any folder of PNG/JPEG person crops")
    p.add_argument("--k", type=int, default=8, help="images to return")
    p.add_argument("--out", type=Path, default=Path("runs/retrieve"), help="matches.json, retrieval.png")
    _add_common(p)
    p.set_defaults(func=_cmd_retrieve)
    p = sub.add_parser("bench", help="run scripts/bench_*.py and rewrite BENCHMARKS.md")
    p.add_argument("--quick", action="store_true", help="fewer sizes")
    _add_common(p)
    p.set_defaults(func=_cmd_bench)
    return ap


def main(argv: list[str] | None = None) -> int:
    """Run ``posenet-hybrid``; returns the exit code (2 with a message for bad input)."""
    from .errors import PosenetError

    parser = build_parser()
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        command, config = _prescan(argv)
        choices = parser._subparsers._group_actions[0].choices
        if config is not None and command in choices and command not in _OWN_CONFIG:
            _option_config(choices[command], command, Path(config))
        args = parser.parse_args(argv)
        if args.command in _CPU_ONLY and getattr(args, "device", "cpu") != "cpu":
            print(f"posenet-hybrid: note: '{args.command}' computes on the CPU; --device "
                  f"{args.device} has no effect", file=sys.stderr)
        return args.func(args)
    except PosenetError as e:
        print(f"posenet-hybrid: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
