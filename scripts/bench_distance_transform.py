"""Time the exact Euclidean distance transform of silhouettes: ours vs OpenCV vs scipy.

Batches of 320×240 silhouette masks (cameras × frames, default 8 and 64; each
mask a union of random ellipses, seeded), distance to the nearest foreground
pixel. Compared, on the same masks and interleaved:

- ours, ``distance_transform(backend="torch")``: the vectorised exact
  Felzenszwalb–Huttenlocher transform, one call for the whole batch;
- ours with nearest-pixel coordinates, ``distance_transform_with_indices``;
- ours, ``backend="auto"`` (OpenCV per image on the CPU, incl. conversions);
- ``cv2.distanceTransform(DIST_L2, DIST_MASK_PRECISE)`` looped over the images;
- ``scipy.ndimage.distance_transform_edt(~mask)`` looped over the images.

The results are checked against scipy before timing. Prints a markdown table;
``--write BENCHMARKS.md`` puts it into the section "## Distance transform".

    python scripts/bench_distance_transform.py [--batch 8 64] [--size 320 240]
                                               [--repeats 5] [--threads 1]
                                               [--device cpu] [--write BENCHMARKS.md]
"""

from __future__ import annotations

import argparse
import os
import sys

import cv2
import numpy as np
import scipy.ndimage as ndi
import torch

from posenet_hybrid.evaluation.benchmarks import command_line, interleaved_medians, update_benchmarks_section
from posenet_hybrid.observations.silhouettes import (
    distance_transform,
    distance_transform_with_indices,
)

TITLE = "Distance transform"
HEADER = ("| masks (W×H) | device | ours torch | ours torch + nearest | ours auto | cv2 loop "
          "| scipy loop | torch / cv2 | torch / scipy |\n"
          "| --- | --- | --- | --- | --- | --- | --- | --- | --- |")


def silhouette_masks(batch: int, width: int, height: int, seed: int = 0) -> np.ndarray:
    """``(batch, height, width)`` bool: unions of 4–7 random ellipses (a person-sized blob)."""
    rng = np.random.default_rng(seed)
    out = np.zeros((batch, height, width), np.uint8)
    for b in range(batch):
        cx, cy = rng.uniform(0.3, 0.7) * width, rng.uniform(0.3, 0.7) * height
        for _ in range(int(rng.integers(4, 8))):
            center = (int(cx + rng.normal(0, width / 12)), int(cy + rng.normal(0, height / 8)))
            axes = (int(rng.integers(4, width // 10)), int(rng.integers(8, height // 4)))
            cv2.ellipse(out[b], center, axes, float(rng.uniform(0, 180)), 0, 360, 1, -1)
    return out.astype(bool)


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize()


def bench(masks: np.ndarray, repeats: int, device: torch.device) -> dict[str, float]:
    """Median seconds of each method on ``masks``, runs interleaved."""
    mt = torch.from_numpy(masks).to(device)
    bg = [np.ascontiguousarray(~m).astype(np.uint8) for m in masks]
    inv = [np.ascontiguousarray(~m) for m in masks]

    def timed(fn):
        def run():
            out = fn()
            _sync(device)
            return out
        return run

    methods = {
        "torch": timed(lambda: distance_transform(mt, backend="torch")),
        "torch_nearest": timed(lambda: distance_transform_with_indices(mt)),
        "auto": timed(lambda: distance_transform(mt, backend="auto")),
        "cv2": lambda: [cv2.distanceTransform(b, cv2.DIST_L2, cv2.DIST_MASK_PRECISE) for b in bg],
        "scipy": lambda: [ndi.distance_transform_edt(m) for m in inv],
    }
    ref = np.stack(methods["scipy"]())
    for name in ("torch", "auto"):
        err = np.abs(methods[name]().cpu().numpy() - ref).max()
        assert err < 1e-3, f"{name} differs from scipy by {err}"
    return interleaved_medians(methods, repeats)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--batch", type=int, nargs="+", default=[8, 64], help="masks per batch")
    ap.add_argument("--size", type=int, nargs=2, default=[320, 240], metavar=("W", "H"))
    ap.add_argument("--repeats", type=int, default=5, help="timed runs of each method")
    ap.add_argument("--threads", type=int, default=1, help="torch and OpenCV threads")
    ap.add_argument("--device", default="cpu", help="device of our torch runs (cpu, cuda)")
    ap.add_argument("--write", metavar="PATH", help="update the section in this markdown file")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    cv2.setNumThreads(args.threads)
    device = torch.device(args.device)
    width, height = args.size

    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    rows = []
    for batch in args.batch:
        t = bench(silhouette_masks(batch, width, height, seed=batch), args.repeats, device)
        ms = {k: f"{v * 1e3:.1f} ms" for k, v in t.items()}
        rows.append(f"| {batch} × {width}×{height} | {device.type} | {ms['torch']} "
                    f"| {ms['torch_nearest']} | {ms['auto']} | {ms['cv2']} | {ms['scipy']} "
                    f"| {t['torch'] / t['cv2']:.1f}× | {t['torch'] / t['scipy']:.2f}× |")
    table = HEADER + "\n" + "\n".join(rows)
    print(table)
    if args.write:
        command = command_line("bench_distance_transform.py", argv if argv is not None else sys.argv[1:])
        note = (f"Median of {args.repeats} interleaved runs (`{command}`), torch and OpenCV on "
                f"{args.threads} thread(s), 1-min load average {load:.1f} at the start. "
                "Ratios are time / time (> 1: ours slower). "
                "All methods are exact; `auto` is what `distance_transform` runs by default "
                "(OpenCV per image for CPU float32 results, the torch algorithm otherwise). "
                "The torch algorithm's Python loop has ≤ 2·min(W, H) steps of ~30 small "
                "tensor ops whatever the batch, so it is bound by per-op cost on the CPU.")
        update_benchmarks_section(args.write, TITLE, table + "\n\n" + note)
        print(f"updated section '{TITLE}' of {args.write}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
