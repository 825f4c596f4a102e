"""Time posenet_hybrid's spatial-pyramid HOG against OpenCV's and skimage's one-level HOG.

For each image size (default 128×64 and 128×128) it draws ``--n`` random uint8
images and times, interleaved, the median of ``--repeats`` runs of

* ours: ``SpatialPyramidHOG`` over the whole batch in one call, float32, with every
  level of 8, 16, 32, 64 px cells that fits the image (64-px cells with 2×2
  blocks need 128×128 pixels, so a 128×64 box gets 3 levels), once from a
  float32 tensor in [0, 1] and once from the uint8 tensor (conversion included);
* ``cv2.HOGDescriptor`` for ONE level (8-px cells, 16-px blocks, 8-px block
  stride, 9 bins, window = image), called per image as OpenCV is used;
* ``skimage.feature.hog`` for ONE level (8-px cells, 2×2 blocks, L2-Hys), per image.

The issue's goal: ours (all levels) ≤ 1.5 × cv2 (one level), at torch's
default thread count; the script also times 1 torch thread. It sets
``OMP_WAIT_POLICY=PASSIVE`` before importing torch (``--omp-wait-policy``):
with libgomp's default spinning, torch's parallel ops slow down several times
whenever other processes load the CPU. ``--write BENCHMARKS.md`` puts the table into the section
"## Spatial-pyramid HOG" of that file (other sections are kept).

    python scripts/bench_hog.py [--n 1000] [--sizes 128x64 128x128] [--repeats 9]
                                [--skimage-repeats 3] [--threads 2 1]
                                [--omp-wait-policy passive|active|env] [--write BENCHMARKS.md]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

from posenet_hybrid.evaluation.benchmarks import command_line, update_benchmarks_section

# torch, cv2, numpy and skimage are imported in main(), after OMP_WAIT_POLICY is set:
# libgomp reads it once, when torch loads it.

TITLE = "Spatial-pyramid HOG"
GOAL = 1.5
HEADER = ("| images | torch threads | ours: levels | ours, float32 in | ours, uint8 in "
          "| cv2.HOGDescriptor, 1 level | skimage, 1 level | ours / cv2 (median) "
          "| ours / cv2 (best) | skimage / ours |\n"
          "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")


def _fits(cell: int, height: int, width: int, block: int = 2) -> bool:
    return height // cell >= block and width // cell >= block


def _time(fn) -> float:
    start = time.perf_counter()
    fn()
    return time.perf_counter() - start


def bench(height: int, width: int, n: int, repeats: int, sk_repeats: int, threads: list[int],
          seed: int = 0) -> dict:
    """Times (lists of seconds) of each method on ``n`` random ``height × width`` uint8 images.

    Ours and cv2 run interleaved, ``repeats`` times per torch thread count;
    skimage ``sk_repeats`` times (it does not use torch).
    """
    import cv2
    import numpy as np
    import torch
    from skimage.feature import hog as sk_hog

    from posenet_hybrid.posebits.hog import SpatialPyramidHOG

    rng = np.random.default_rng(seed)
    images = rng.integers(0, 256, size=(n, height, width), dtype=np.uint8)
    as_u8 = torch.from_numpy(images)
    as_float = as_u8.float() / 255
    cells = tuple(c for c in (8, 16, 32, 64) if _fits(c, height, width))
    pyramid = SpatialPyramidHOG(cells=cells)
    descriptor = cv2.HOGDescriptor((width, height), (16, 16), (8, 8), (8, 8), 9)

    def ours_float():
        with torch.no_grad():
            return pyramid(as_float)

    def ours_u8():
        with torch.no_grad():
            return pyramid(as_u8)

    def opencv():
        return [descriptor.compute(im) for im in images]

    def skimage():
        return [sk_hog(im, orientations=9, pixels_per_cell=(8, 8), cells_per_block=(2, 2),
                       block_norm="L2-Hys", feature_vector=True) for im in images]

    # all three give the 8-px level (cv2 orders and normalises a little differently: sizes only)
    assert ours_float().shape == (n, pyramid.feature_dim(height, width))
    assert opencv()[0].size == skimage()[0].size == pyramid.level_dims(height, width)[0]
    result = {"cells": cells, "skimage": [_time(skimage) for _ in range(sk_repeats)], "runs": {}}
    default = torch.get_num_threads()
    try:
        for count in threads:
            torch.set_num_threads(count)
            ours_float(), ours_u8()                          # warm-up at this thread count
            times = {"ours_float": [], "ours_u8": [], "cv2": []}
            for _ in range(repeats):
                for name, fn in (("ours_float", ours_float), ("cv2", opencv), ("ours_u8", ours_u8)):
                    times[name].append(_time(fn))
            result["runs"][count] = times
    finally:
        torch.set_num_threads(default)
    return result


def _fmt(times: list[float]) -> str:
    return f"{statistics.median(times) * 1e3:.0f} ms (best {min(times) * 1e3:.0f})"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=1000, help="images per batch")
    ap.add_argument("--sizes", nargs="+", default=["128x64", "128x128"],
                    help="image sizes HEIGHTxWIDTH")
    ap.add_argument("--repeats", type=int, default=9, help="timed runs of ours and cv2")
    ap.add_argument("--skimage-repeats", type=int, default=3, help="timed runs of skimage")
    ap.add_argument("--threads", type=int, nargs="+", default=None,
                    help="torch thread counts to time (default: torch's default, then 1)")
    ap.add_argument("--omp-wait-policy", choices=["passive", "active", "env"], default="passive",
                    help="OMP_WAIT_POLICY for torch's OpenMP threads (default passive: threads "
                         "that wait at a barrier sleep instead of spinning, which keeps "
                         "multi-threaded torch usable on a shared CPU; env: leave the "
                         "environment as it is)")
    ap.add_argument("--write", metavar="PATH", help="update the section in this markdown file")
    args = ap.parse_args(argv)
    if "torch" in sys.modules and args.omp_wait_policy != "env":
        raise SystemExit("--omp-wait-policy needs a fresh process (torch is already imported)")
    if args.omp_wait_policy != "env":
        os.environ["OMP_WAIT_POLICY"] = args.omp_wait_policy.upper()
    policy = os.environ.get("OMP_WAIT_POLICY", "unset (libgomp default: spin, then sleep)")
    import cv2
    import torch

    threads = args.threads or list(dict.fromkeys([torch.get_num_threads(), 1]))

    command = command_line("bench_hog.py", argv if argv is not None else sys.argv[1:])
    rows, verdicts = [], []
    for size in args.sizes:
        height, width = (int(v) for v in size.lower().split("x"))
        r = bench(height, width, args.n, args.repeats, args.skimage_repeats, threads)
        levels = ", ".join(f"{c}" for c in r["cells"]) + " px"
        sk = statistics.median(r["skimage"])
        for count, t in r["runs"].items():
            ours, ocv = statistics.median(t["ours_float"]), statistics.median(t["cv2"])
            best = min(t["ours_float"]) / min(t["cv2"])
            verdicts.append((size, count, ours / ocv, best))
            rows.append(f"| {args.n:,} × {height}×{width} | {count} | {levels} "
                        f"| {_fmt(t['ours_float'])} | {_fmt(t['ours_u8'])} | {_fmt(t['cv2'])} "
                        f"| {sk * 1e3:.0f} ms | {ours / ocv:.2f}× | {best:.2f}× | {sk / ours:.0f}× |")
    load = ", ".join(f"{v:.1f}" for v in os.getloadavg())
    summary = "; ".join(f"{size}, {count} thread(s): {'met' if med <= GOAL else 'NOT met'} "
                        f"({med:.2f}× median, {best:.2f}× best)" for size, count, med, best in verdicts)
    note = (f"Medians (and best) of {args.repeats} interleaved runs of ours and cv2 per torch "
            f"thread count, {args.skimage_repeats} runs of skimage; OMP_WAIT_POLICY {policy}; cv2 on "
            f"{cv2.getNumThreads()} thread(s), used per image. Ours computes every level of "
            f"8, 16, 32, 64 px cells that fits (64-px cells with 2×2 blocks need 128×128 "
            f"pixels, so 128×64 boxes get 3 levels) over the whole batch; cv2 and skimage one "
            f"level (8-px cells). Goal ours ≤ {GOAL}× cv2: {summary}. Load average at the end: "
            f"{load}. On a shared, oversubscribed CPU torch's multi-threaded ops wait for "
            f"descheduled threads (with libgomp's default spinning, `--omp-wait-policy env`, "
            f"several times slower), so medians there lie well above the best runs.\n\n"
            f"Command: `{command}`")
    table = HEADER + "\n" + "\n".join(rows)
    print(table)
    print()
    print(note)
    if args.write:
        update_benchmarks_section(args.write, TITLE, table + "\n\n" + note)
        print(f"wrote section '{TITLE}' of {args.write}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
