"""``posenet-hybrid track``: track synthetic benchmark sequences or recordings
(:func:`posenet_hybrid.tracking.batch.track_many`).

``--config FILE`` is the tracker's settings YAML (section ``lht:`` or ``ikst:``,
``configs/lht.yaml``, ``configs/ikst.yaml``) and ``--set key=value`` overrides single fields
of the chosen tracker's settings (``LHTConfig`` for lht/video-local, ``IKSTConfig`` for the
others): :func:`posenet_hybrid.settings.resolve`, defaults < file < ``--set``.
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
    add_set(p, "the chosen tracker's settings (LHTConfig or IKSTConfig), e.g. --set seed=1")
    add_common(p, config_help="the tracker's settings YAML (section lht: or ikst:, e.g. "
                              "configs/lht.yaml); it overrides the defaults, --set overrides it")
    return p


def tracker_settings(tracker: str, config=None, overrides=()) -> dict:
    """The settings of ``tracker`` (a registry name) from the defaults, the YAML file
    ``config`` and ``key=value`` ``overrides``, as the dict ``make_tracker`` reads."""
    from ..settings import resolve
    from ..tracking.local import LHTConfig
    from ..tracking.sampling import METHODS, IKSTConfig

    cls = IKSTConfig if tracker in METHODS else LHTConfig
    return resolve(cls, config, overrides).to_dict()


def run(args) -> int:
    from ..data.real import find_sequences
    from ..tracking.batch import track_many

    seqs = find_sequences(args.sequence)
    config = tracker_settings(args.tracker, args.config, args.set)
    load_kwargs = {"fps": args.fps} if args.fps is not None else None
    items = track_many(seqs, args.tracker, args.out, config=config, frames=args.frames,
                       workers=args.workers, threads=args.threads, load_kwargs=load_kwargs,
                       progress=True)
    for k, it in enumerate(items):
        speed = f"at {it.fps:.2f} fps" if it.frames > 1 else "(the start pose only)"
        print(f"[{k + 1}/{len(items)}] {it.sequence}: {it.frames} frame{'s' * (it.frames != 1)} {speed} "
              f"-> {it.out}")
    return 0
