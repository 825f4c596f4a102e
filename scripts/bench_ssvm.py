"""Time the posebit structural SVM: training (fit) and exact inference (predict, top_k).

Training data (§6.3.2 setting): ``--n`` examples (default 2,000) with ``--bits``
posebits (10) and ``--d`` features (4,000 ≈ a spatial-pyramid HOG of a 128×64
window). The features are random, correlated like HOG (64 latent factors mixed
into d dimensions plus isotropic noise, each row scaled to unit L2 norm); the
labels come from a planted linear teacher ``y = [F Wᵀ + noise > 0]`` whose rows lie
in the latent span, with Gaussian noise of ``--noise`` × the teacher's std. Each
solver is timed once on one fit (training stops at duality gap ≤ tol·C) and
reports its iterations, final gap and per-bit accuracy on the training set and on
as many held-out examples. Inference throughput (examples/s) is the median of
``--repeats`` runs of ``predict`` (and ``top_k(·, 10)``) over ``--batch`` examples
for ``m`` = ``--predict-bits`` (10 and 14: 1,024 and 16,384 posebytes enumerated).

    python scripts/bench_ssvm.py [--n 2000] [--d 4000] [--bits 10] [--C 10] [--C-margin 100] [--tol 1e-2]
                                 [--solvers slack margin] [--predict-bits 10 14]
                                 [--threads N] [--write BENCHMARKS.md]
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import torch

from posenet_hybrid.evaluation.benchmarks import command_line, median_time, update_benchmarks_section
from posenet_hybrid.posebits.ssvm import StructuredSVM

TITLE = "Structural SVM"
FIT_HEADER = ("| rescaling (solver) | N | m | d | C | fit wall time | fit CPU time | iterations "
              "| final gap / C | train bit acc. | held-out bit acc. | held-out exact |\n"
              "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
INFER_HEADER = ("| m | posebytes 2^m | d | batch | predict (examples/s) | top_k(10) (examples/s) |\n"
                "| --- | --- | --- | --- | --- | --- |")


def make_data(n: int, d: int, m: int, noise: float, seed: int = 0, latent: int = 64):
    """``2n`` unit-norm features ``(2n, d)`` and teacher labels ``(2n, m)`` (first half trains)."""
    g = torch.Generator().manual_seed(seed)
    z = torch.randn(2 * n, latent, generator=g)
    mix = torch.randn(latent, d, generator=g) / latent ** 0.5
    F = z @ mix + torch.randn(2 * n, d, generator=g)
    F = F / F.norm(dim=1, keepdim=True)
    W = torch.randn(m, latent, generator=g) @ mix                 # teacher in the signal span
    S = F @ W.T
    Y = (S + noise * S.std(0) * torch.randn(S.shape, generator=g)) > 0
    return F, Y


def bench_fit(F, Y, n, m, C, tol, rescaling, max_iter):
    """One timed fit; returns a markdown row and the seconds it took."""
    model = StructuredSVM(m, F.shape[1], C=C, rescaling=rescaling)
    start, cpu = time.perf_counter(), time.process_time()
    model.fit(F[:n], Y[:n], max_iter=max_iter, tol=tol, generator=torch.Generator().manual_seed(0),
              progress=False)
    seconds, cpu = time.perf_counter() - start, time.process_time() - cpu
    last = model.history[-1]
    train, test = model.score(F[:n], Y[:n]), model.score(F[n:], Y[n:])
    solver = "BCFW" if rescaling == "margin" else "1-slack cutting plane"
    row = (f"| {rescaling} ({solver}) | {n:,} | {m} | {F.shape[1]:,} | {C:g} | {seconds:.1f} s | {cpu:.1f} s "
           f"| {last['iteration']} | {last['gap'] / C:.2g} | {train.bit_accuracy:.3f} "
           f"| {test.bit_accuracy:.3f} | {test.exact_match:.3f} |")
    return row, seconds


def bench_predict(m, d, batch, repeats, seed=1):
    """Median examples/s of predict and top_k(10) for a model with random weights and prior."""
    g = torch.Generator().manual_seed(seed)
    model = StructuredSVM(m, d, prior=torch.rand(500, m, generator=g) < 0.4)
    model.unary_weight.copy_(torch.randn(m, d, generator=g))
    model.pairwise_weight.copy_(torch.randn(model.pairwise_weight.shape, generator=g))
    F = torch.randn(batch, d, generator=g)
    t_pred = median_time(lambda: model.predict(F), repeats=repeats)
    t_top = median_time(lambda: model.top_k(F, 10), repeats=repeats)
    return (f"| {m} | {1 << m:,} | {d:,} | {batch:,} | {batch / t_pred:,.0f} "
            f"| {batch / t_top:,.0f} |")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=2000, help="training examples (as many held out)")
    ap.add_argument("--d", type=int, default=4000, help="feature dimension")
    ap.add_argument("--bits", type=int, default=10, help="posebits m for training")
    ap.add_argument("--C", type=float, default=10.0, help="C of slack rescaling (the thesis)")
    ap.add_argument("--C-margin", type=float, default=100.0,
                    help="C of margin rescaling (needs ~m× larger C: margins must reach Δ, not 1)")
    ap.add_argument("--tol", type=float, default=1e-2, help="stop at duality gap <= tol * C")
    ap.add_argument("--noise", type=float, default=0.3, help="label noise / teacher std")
    ap.add_argument("--max-iter", type=int, default=2000, help="iteration cap of each solver")
    ap.add_argument("--solvers", nargs="+", default=["slack", "margin"], choices=["slack", "margin"],
                    help="rescalings to train (slack: cutting plane, margin: BCFW)")
    ap.add_argument("--predict-bits", type=int, nargs="+", default=[10, 14], help="m for inference")
    ap.add_argument("--batch", type=int, default=2000, help="examples per predict call")
    ap.add_argument("--repeats", type=int, default=7, help="timed runs of each inference call")
    ap.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's)")
    ap.add_argument("--write", metavar="PATH", help="update the section in this markdown file")
    args = ap.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)

    command = command_line("bench_ssvm.py", argv if argv is not None else sys.argv[1:])
    load = os.getloadavg()[0]
    F, Y = make_data(args.n, args.d, args.bits, args.noise)
    fit_rows = [bench_fit(F, Y, args.n, args.bits, args.C if r == "slack" else args.C_margin, args.tol,
                          r, args.max_iter)[0] for r in args.solvers]
    infer_rows = [bench_predict(m, args.d, args.batch, args.repeats) for m in args.predict_bits]
    markdown = "\n".join([
        f"Command: `{command}` (torch threads: {torch.get_num_threads()}; 1-min load average "
        f"{load:.1f} at the start).",
        "",
        "Training (one fit each, from w = 0 until duality gap ≤ tol·C; issue goal: ≤ 60 s for "
        "2,000 examples with 10 posebits on the 2-core CPU). CPU time is the process time of "
        "the fit (all threads); on a busy machine it is the better measure. Features: unit-norm "
        f"random HOG-like vectors, labels from a planted linear teacher with noise {args.noise:g} "
        "× its std.",
        "",
        FIT_HEADER, *fit_rows,
        "",
        "Exact inference by enumerating all 2^m posebytes (random weights and prior; median of "
        f"{args.repeats} runs).",
        "",
        INFER_HEADER, *infer_rows,
    ])
    print(markdown)
    if args.write:
        update_benchmarks_section(args.write, TITLE, markdown)
        print(f"\nwrote section '{TITLE}' of {args.write}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
