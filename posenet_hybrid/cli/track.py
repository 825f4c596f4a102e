"""``posenet-hybrid track``: track synthetic benchmark sequences or recordings
(:func:`posenet_hybrid.evaluation.batch.track_many`).

``--config FILE`` is the tracker's settings YAML (section ``lht:`` or ``ikst:``,
``configs/lht.yaml``, ``configs/ikst.yaml``) and ``--set key=value`` overrides single fields
of the chosen tracker's settings (``LHTConfig`` for lht/video-local, ``HybridConfig`` for
hybrid — ``configs/hybrid.yaml`` with sections ``hybrid:``, ``lht:``, ``ikst:``, and
``--set lht.KEY=V`` for the trackers inside —, ``IKSTConfig`` for the others):
:func:`posenet_hybrid.settings.resolve`, defaults < file < ``--set``.
"""

from __future__ import annotations

from pathlib import Path

from .common import add_common, add_set

NAME = "track"
CPU_ONLY = True  # the trackers are not yet wired to move their modules to another device
OWN_CONFIG = True  # --config is the tracker's settings


def register(subparsers):
    from ..tracking.registry import TRACKERS

    p = subparsers.add_parser(NAME, help="track synthetic/real sequences (poses.npz, motion.bvh)",
                              description="Track synthetic benchmark sequences (meta.json) or your own "
                              "recordings (cameras.json or calibration/; see README 'Tracking your own "
                              "recordings'). Several sequences go to OUT/<name>/, spread over --workers "
                              "CPU processes by lightning.Trainer.predict (same results as one process).")
    p.add_argument("--tracker", choices=TRACKERS, default="lht",
                   help="lht (LS), video-local (L), ikst (P), video-global (G), "
                        "global-sensor-cost (GS), rejection (RS), hybrid (LS+P: lht with IK-sampling "
                        "recovery when it loses the body); settings: --config configs/*.yaml")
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
    p.add_argument("--clean-masks", action="store_true",
                   help="recordings: remove speckles and fill small holes of the silhouette masks "
                        "(posenet_hybrid.data.real_frames.MaskCleanup; off by default)")
    p.add_argument("--body", default="auto", metavar="auto|fit|given|template|FILE",
                   help="the subject's body: fit it to the first frames' silhouettes (fit), use the "
                        "sequence's (given: body.json, or the benchmark's), the unfitted template, a "
                        "body.json written by a fit (FILE), or auto (default): fit when the sequence "
                        "does not state its body. A fitted body goes to OUT/body.json")
    p.add_argument("--start", default="auto", choices=("auto", "given", "refine", "search"),
                   help="the pose of frame 0: as given, refined on frame 0, searched (around the given "
                        "one, or everywhere without one), or auto (default): given when exact "
                        "(\"exact\": true in start_pose.json; benchmark v1), else searched")
    p.add_argument("--iou-every", type=int, default=10, metavar="K",
                   help="score the tracked body's mask IoU with the silhouettes every K-th frame "
                        "(info.json 'mask_iou', OUT/mask_iou.png; rendering takes ~15 ms a camera "
                        "and frame at 320x240); 0: off. Default 10")
    add_set(p, "the chosen tracker's settings (LHTConfig or IKSTConfig; HybridConfig for hybrid, "
               "with lht.KEY=V / ikst.KEY=V for the trackers inside), e.g. --set seed=1")
    add_common(p, config_help="the tracker's settings YAML (section lht: or ikst:, e.g. "
                              "configs/lht.yaml; hybrid: configs/hybrid.yaml with sections hybrid:, "
                              "lht:, ikst:); it overrides the defaults, --set overrides it")
    return p


def tracker_settings(tracker: str, config=None, overrides=()) -> dict:
    """The settings of ``tracker`` (a registry name) from the defaults, the YAML file
    ``config`` and ``key=value`` ``overrides``, as the dict ``make_tracker`` reads."""
    from ..settings import resolve
    from ..tracking.hybrid import hybrid_settings
    from ..tracking.local import LHTConfig
    from ..tracking.sampling import METHODS, IKSTConfig

    if tracker == "hybrid":
        return hybrid_settings(config, overrides)
    cls = IKSTConfig if tracker in METHODS else LHTConfig
    return resolve(cls, config, overrides).to_dict()


def body_option(value: str):
    """``--body``: a mode of :data:`~posenet_hybrid.tracking.init.BODY_MODES`, or a body.json file
    holding ``{"shape": ...}`` (as a fit writes it) read as a BodyShape."""
    from ..data.real_body import read_body_shape
    from ..tracking.init import BODY_MODES

    return value if value in BODY_MODES else read_body_shape(Path(value))


def frames_note(frames: int, fps: float, prepare: dict | None = None) -> str:
    """What the summary line says after ``N frame(s)``: the tracking speed, or for one frame
    (a still image: nothing is tracked) what was done with frame 0 (``prepare``: the report of
    the body and start-pose fit, ``{"body": "fit" | "given", "start": ...}``, or None)."""
    if frames > 1:
        return f"at {fps:.2f} fps"
    rep = prepare or {}
    if rep.get("start") in ("refine", "search"):
        return "(a still image: frame 0 fitted)"
    if rep.get("body") == "fit":
        return "(a still image: the body fitted, the start pose as given)"
    return "(the start pose only)"


def run(args) -> int:
    from ..data.real import find_sequences
    from ..errors import ConfigError
    from ..evaluation.batch import track_many
    from ..tracking.offsets import uncertain_message

    if args.iou_every < 0:
        raise ConfigError(f"--iou-every must be ≥ 0, got {args.iou_every}")
    seqs = find_sequences(args.sequence)
    config = tracker_settings(args.tracker, args.config, args.set)
    load_kwargs = {**({"fps": args.fps} if args.fps is not None else {}),
                   **({"clean_masks": True} if args.clean_masks else {})} or None
    items = track_many(seqs, args.tracker, args.out, config=config, frames=args.frames,
                       workers=args.workers, threads=args.threads, load_kwargs=load_kwargs,
                       progress=True, prepare={"body": body_option(args.body), "start": args.start},
                       iou_every=args.iou_every)
    for k, it in enumerate(items):
        rep = it.prepare or {}
        speed = frames_note(it.frames, it.fps, rep)
        if "iou_after" in rep:
            iou = lambda v: " ".join("–" if x is None else f"{x:.2f}" for x in v)
            before = f"{iou(rep['iou_before'])} -> " if "iou_before" in rep else ""
            print(f"    body {rep.get('body')}, start {rep.get('start')} ({rep.get('seconds', 0):.1f} s); "
                  f"mask IoU of frame 0 per camera: {before}{iou(rep['iou_after'])}")
        if rep.get("sensor_offsets", {}).get("uncertain"):
            print(f"    {uncertain_message(rep['sensor_offsets'])} (info.json: prepare.sensor_offsets)")
        print(f"[{k + 1}/{len(items)}] {it.sequence}: {it.frames} frame{'s' * (it.frames != 1)} {speed} "
              f"-> {it.out}")
        if it.mask_iou is not None and it.mask_iou["mean"] is not None:
            m = it.mask_iou
            cams = " ".join("–" if v is None else f"{v:.2f}" for v in m["per_camera"])
            print(f"    tracked mask IoU ({len(m['frames'])} frames, every {m['every']}) per camera: "
                  f"{cams}; mean "
                  f"{m['mean']:.2f}, worst frame {m['worst_frame']}: {m['worst']:.2f} "
                  f"({it.out / 'mask_iou.png'})")
    return 0
