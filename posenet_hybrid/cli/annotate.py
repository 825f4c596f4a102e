"""``posenet-hybrid annotate``: label images with posebits in a local web app
(:func:`posenet_hybrid.annotate.server.serve`); ``annotate export``: merge the annotators into a
label CSV (:func:`posenet_hybrid.annotate.export.export_labels`)."""

from __future__ import annotations

from pathlib import Path

from .common import add_common

NAME = "annotate"
CPU_ONLY = True
OWN_CONFIG = False


def register(subparsers):
    """``annotate`` (and ``annotate export``)."""
    from ..annotate.server import PAGE_SIZE

    p = subparsers.add_parser(NAME, help="label images with posebits in a local web app",
                              description="The posebit annotation web app (thesis §6.6, Fig. 6.8).")
    p.add_argument("--images", type=Path, help="folder of the images to label")
    p.add_argument("--posebits", default="thesis",
                   help="posebit set: thesis, thesis:N, generated:N[:SEED] or a JSON file")
    p.add_argument("--db", type=Path, help="SQLite file of the answers (created if missing)")
    p.add_argument("--port", type=int, default=8765, help="TCP port (default 8765)")
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1)")
    p.add_argument("--helpers-dir", type=Path, default=None,
                   help="cache of the helper pictures (default: .posebit_helpers next to --db)")
    p.add_argument("--no-helpers", action="store_true", help="show no helper pictures")
    p.add_argument("--helper-poses", type=int, default=1500,
                   help="random candidate poses searched for helper pictures (default 1500)")
    p.add_argument("--mocap-db", type=Path, default=None,
                   help="saved MoCapDatabase folder: show MoCap poses in the retrieval view")
    p.add_argument("--page-size", type=int, default=PAGE_SIZE, help="questions per page (≤ 10)")
    p.add_argument("--verbose", action="store_true", help="log every request")
    add_common(p)
    p.set_defaults(func=run)
    sub = p.add_subparsers(dest="annotate_command", metavar="{export}")
    e = sub.add_parser("export", help="merge annotators by majority into a label CSV")
    e.add_argument("--db", type=Path, help="the annotation database")
    e.add_argument("--out", type=Path, help="CSV to write (agreement JSON goes next to it)")
    e.add_argument("--quiet", action="store_true", help="do not print the agreement table")
    e.set_defaults(func=run_export)
    return p


def run(args) -> int:
    import logging
    import sys

    from ..annotate.server import serve
    from ..errors import ConfigError

    if args.images is None or args.db is None:
        raise ConfigError("annotate needs --images DIR and --db FILE (or: annotate export ...)")
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO,
                        format="%(levelname)s: %(message)s", stream=sys.stderr)
    serve(args.images, args.db, posebits=args.posebits, host=args.host, port=args.port,
          helpers_dir=args.helpers_dir, helpers=not args.no_helpers, helper_poses=args.helper_poses,
          mocap_db=args.mocap_db, page_size=args.page_size)
    return 0


def run_export(args) -> int:
    from ..annotate.export import export_labels
    from ..errors import ConfigError

    if args.db is None or args.out is None:
        raise ConfigError("annotate export needs --db FILE and --out FILE.csv")
    export_labels(args.db, args.out, echo=not args.quiet)
    return 0
