"""``posenet-hybrid retrieve``: images whose posebytes match a query image's top two
(:meth:`posenet_hybrid.posebits.model.PosebitModel.retrieve`); writes ``matches.json`` and a
contact sheet ``retrieval.png``."""

from __future__ import annotations

from pathlib import Path

from .common import add_common

NAME = "retrieve"
CPU_ONLY = True
OWN_CONFIG = False


def register(subparsers):
    p = subparsers.add_parser(NAME, help="images whose posebytes match a query image's top two")
    p.add_argument("--model", type=Path, required=True, metavar="DIR", help="from posebit-model")
    p.add_argument("--image", type=Path, required=True, metavar="PNG", help="query person crop")
    p.add_argument("--images", type=Path, required=True, metavar="DIR",
                   help="image set (labels.csv) or any folder of PNG/JPEG person crops")
    p.add_argument("--k", type=int, default=8, help="images to return")
    p.add_argument("--out", type=Path, default=Path("runs/retrieve"), help="matches.json, retrieval.png")
    add_common(p)
    return p


def run(args) -> int:
    import json

    import cv2

    from ..posebits.database import unpack_bits
    from ..posebits.files import contact_sheet, read_person_image
    from ..posebits.model import PosebitModel
    from .estimate import read_query

    model = PosebitModel.load(args.model)
    img = read_query(args.image, model)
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
