"""Export of posebit annotations: majority merge, CSV for the posebit trainer, agreement.

CSV format (what a posebit trainer reads, :func:`read_labels`)
----------------------------------------------------------------
UTF-8, comma separated, one header line then one line per image::

    image,annotators,right_wrist_above_hips,right_ankle_front_of_torso,...
    people/0001.jpg,3,1,0,
    people/0002.jpg,1,0,,1

* ``image``: the image's path relative to the annotated image folder, ``/`` separated.
* ``annotators``: how many annotators answered at least one question of the image (yes, no
  or skip), so a label of one person can be told from a majority of three. Readers
  (:func:`read_labels`, :func:`posenet_hybrid.posebits.imageset.load_image_set`) skip it;
  files without it read as before.
* one column per posebit, named as the posebit, in the order the posebits were first
  registered in the database (the page order of the annotation tool);
* values: ``1`` (yes), ``0`` (no) or empty (unknown: nobody answered yes or no, or as
  many annotators said yes as no).

Rows are the images with at least one stored answer, sorted by name. Each value is the
majority of the annotators' yes/no answers to that question; skipped questions do not
vote.
Written into the image folder itself (``--out DIR/labels.csv``) the folder is an image
set of :func:`posenet_hybrid.posebits.imageset.load_image_set` (paths relative to it).

Agreement statistics, printed and written next to the CSV as ``<stem>.agreement.json``
(``labels.csv`` → ``labels.agreement.json``): per posebit the number of annotators who
answered it, the number of images with at least two answers, the percent agreement
``100 · mean_i P_i`` and Fleiss' kappa (:func:`fleiss_kappa`) over those images, the
merged yes/no/unknown counts and the ties; overall means, and the time each annotator
took per fully answered image (§6.6 reports 20–40 s).
"""

from __future__ import annotations

import csv
import json
import math
from collections import defaultdict
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import FormatError
from ..posebits.imageset import ANNOTATORS_COLUMN
from .store import AnnotationStore, Answer


@dataclass
class MergedLabels:
    """Majority labels of several annotators.

    Attributes:
        images: ``N`` image names.
        posebits: ``m`` posebit names.
        yes: ``(N, m)`` int number of yes answers.
        no: ``(N, m)`` int number of no answers.
        skipped: ``(N, m)`` int number of skipped questions.
        label: ``(N, m)`` int8 majority: 1 yes, 0 no, −1 unknown (no votes or a tie).
        annotators: ``(N,)`` int number of annotators who answered (or skipped) at least
            one of the posebits on the image.
    """

    images: list[str]
    posebits: list[str]
    yes: np.ndarray
    no: np.ndarray
    skipped: np.ndarray
    label: np.ndarray
    annotators: np.ndarray | None = None


def merge_answers(answers: Iterable[Answer], images: Sequence[str] | None = None,
                  posebits: Sequence[str] | None = None) -> MergedLabels:
    """Merge answers by majority vote per (image, posebit); ties and no votes → unknown.

    Args:
        answers: stored answers (any annotators).
        images: rows (default: the images answered, sorted); answers of other images are
            ignored.
        posebits: columns (default: the posebits answered, sorted).
    """
    answers = list(answers)
    images = sorted({a.image for a in answers}) if images is None else list(images)
    posebits = sorted({a.posebit for a in answers}) if posebits is None else list(posebits)
    row = {n: i for i, n in enumerate(images)}
    col = {n: j for j, n in enumerate(posebits)}
    shape = (len(images), len(posebits))
    yes, no, skipped = (np.zeros(shape, dtype=np.int64) for _ in range(3))
    who = [set() for _ in images]
    for a in answers:
        i, j = row.get(a.image), col.get(a.posebit)
        if i is None or j is None:
            continue
        who[i].add(a.annotator)
        target = skipped if a.answer is None else yes if a.answer else no
        target[i, j] += 1
    label = np.where(yes > no, 1, np.where(no > yes, 0, -1)).astype(np.int8)
    return MergedLabels(images, posebits, yes, no, skipped, label,
                        np.array([len(w) for w in who], dtype=np.int64))


def fleiss_kappa(counts) -> float:
    """Fleiss' kappa of a rating table ``counts`` ``(N items, k categories)`` (Fleiss 1971).

    ``counts[i, j]`` is the number of raters who put item ``i`` into category ``j``.
    With ``n_i = Σ_j counts[i, j]``: ``P_i = (Σ_j counts[i, j]² − n_i) / (n_i (n_i − 1))``,
    ``P̄ = mean_i P_i``, ``p_j = Σ_i counts[i, j] / Σ_i n_i``, ``P̄_e = Σ_j p_j²`` and
    ``κ = (P̄ − P̄_e) / (1 − P̄_e)``. Fleiss' formula has the same number of raters for
    every item; for varying ``n_i`` this is its usual generalisation (each item's
    agreement over its own raters, category shares over all ratings). Items with fewer
    than two ratings are left out.

    Returns:
        κ, or NaN when it is undefined (no item with two ratings, or every rating in one
        category: ``P̄_e = 1``).
    """
    c = np.asarray(counts, dtype=np.float64)
    if c.ndim != 2:
        raise ValueError(f"counts must be an (N, k) table, got shape {c.shape}")
    n = c.sum(1)
    c, n = c[n >= 2], n[n >= 2]
    if len(n) == 0:
        return math.nan
    P_i = ((c ** 2).sum(1) - n) / (n * (n - 1))
    p = c.sum(0) / n.sum()
    P_e = float((p ** 2).sum())
    if P_e >= 1 - 1e-12:
        return math.nan
    return (float(P_i.mean()) - P_e) / (1 - P_e)


def percent_agreement(counts) -> float:
    """``100 · mean_i P_i`` (the share of agreeing rater pairs per item, see
    :func:`fleiss_kappa`) over items with at least two ratings; NaN if there are none."""
    c = np.asarray(counts, dtype=np.float64)
    n = c.sum(1)
    c, n = c[n >= 2], n[n >= 2]
    if len(n) == 0:
        return math.nan
    return 100.0 * float((((c ** 2).sum(1) - n) / (n * (n - 1))).mean())


def _num(x: float) -> float | None:
    return None if x is None or not math.isfinite(x) else round(float(x), 6)


def agreement(merged: MergedLabels, answers: Iterable[Answer]) -> dict:
    """Agreement statistics of ``merged`` (see the module docstring) as a JSON-ready dict."""
    answers = list(answers)
    raters = defaultdict(set)
    for a in answers:
        if a.answer is not None:
            raters[a.posebit].add(a.annotator)
    per = {}
    for j, name in enumerate(merged.posebits):
        table = np.stack([merged.yes[:, j], merged.no[:, j]], 1)
        votes = table.sum(1)
        lab = merged.label[:, j]
        per[name] = {
            "annotators": len(raters[name]),
            "images_answered": int((votes >= 1).sum()),
            "images_with_2_or_more": int((votes >= 2).sum()),
            "percent_agreement": _num(percent_agreement(table)),
            "fleiss_kappa": _num(fleiss_kappa(table)),
            "yes": int((lab == 1).sum()), "no": int((lab == 0).sum()),
            "unknown": int((lab == -1).sum()),
            "ties": int(((merged.yes[:, j] == merged.no[:, j]) & (votes > 0)).sum()),
            "skipped": int(merged.skipped[:, j].sum()),
        }
    pa = [v["percent_agreement"] for v in per.values() if v["percent_agreement"] is not None]
    ka = [v["fleiss_kappa"] for v in per.values() if v["fleiss_kappa"] is not None]
    # time per fully answered image, per annotator (§6.6: 20–40 s)
    cols = set(merged.posebits)
    per_image = defaultdict(lambda: [0, 0.0])
    for a in answers:
        if a.posebit in cols:
            s = per_image[(a.annotator, a.image)]
            s[0] += 1
            s[1] += a.seconds
    times = defaultdict(list)
    for (annotator, _), (count, secs) in per_image.items():
        if count == len(cols):
            times[annotator].append(secs)
    return {
        "images": len(merged.images),
        "posebits": len(merged.posebits),
        "annotators": sorted({a.annotator for a in answers}),
        "mean_percent_agreement": _num(float(np.mean(pa))) if pa else None,
        "mean_fleiss_kappa": _num(float(np.mean(ka))) if ka else None,
        "per_posebit": per,
        "seconds_per_image": {k: {"images": len(v), "median": _num(float(np.median(v))),
                                  "mean": _num(float(np.mean(v)))}
                              for k, v in sorted(times.items())},
    }


def format_agreement(stats: dict) -> str:
    """A plain-text table of :func:`agreement`'s statistics."""
    def f(x, fmt):
        if x is None:
            return "-"
        text = format(x, fmt)
        return text.lstrip("-") if float(text) == 0 else text  # no "-0.000"

    heads = ("annotators", "images with 2+ answers", "agreement %", "Fleiss' kappa", "yes", "no",
             "unknown")
    width = max([len("posebit"), *map(len, stats["per_posebit"])])
    lines = [f"{plural(stats['images'], 'image')}, {plural(stats['posebits'], 'posebit')}, "
             f"{plural(len(stats['annotators']), 'annotator')} ({', '.join(stats['annotators'])})",
             f"{'posebit':<{width}}  " + "  ".join(heads),
             "(yes / no / unknown: merged labels, by majority; agreement over the images with "
             "2+ answers)"]
    for name, v in stats["per_posebit"].items():
        cells = (v["annotators"], v["images_with_2_or_more"], f(v["percent_agreement"], ".1f"),
                 f(v["fleiss_kappa"], ".3f"), v["yes"], v["no"], v["unknown"])
        lines.append(f"{name:<{width}}  " + "  ".join(f"{c!s:>{len(h)}}"
                                                   for c, h in zip(cells, heads, strict=True)))
    lines.append(f"mean percent agreement {f(stats['mean_percent_agreement'], '.1f')}, "
                 f"mean Fleiss' kappa {f(stats['mean_fleiss_kappa'], '.3f')}")
    for who, t in stats["seconds_per_image"].items():
        lines.append(f"{who}: {plural(t['images'], 'complete image')}, median {t['median']:.1f} s "
                     "per image")
    return "\n".join(lines)


def plural(n: int, word: str) -> str:
    """``plural(1, "image")`` → ``"1 image"``, ``plural(3, "image")`` → ``"3 images"``."""
    return f"{n} {word}" if n == 1 else f"{n} {word}s"


def write_csv(merged: MergedLabels, path: str | Path) -> Path:
    """Write ``merged`` in the CSV format of the module docstring."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(["image", ANNOTATORS_COLUMN, *merged.posebits])
        counts = (merged.annotators if merged.annotators is not None
                  else ((merged.yes + merged.no + merged.skipped) > 0).any(1).astype(np.int64))
        for name, n, row in zip(merged.images, counts, merged.label, strict=True):
            w.writerow([name, int(n), *("" if v < 0 else str(int(v)) for v in row)])
    return path


def agreement_path(csv_path: str | Path) -> Path:
    """``labels.csv`` → ``labels.agreement.json`` (same folder)."""
    p = Path(csv_path)
    return p.with_name(p.stem + ".agreement.json")


def export_labels(db: str | Path, out: str | Path, echo: bool = True) -> tuple[Path, Path, dict]:
    """Merge the answers in ``db`` by majority, write the CSV ``out`` and its agreement JSON.

    Args:
        db: the annotation database (:class:`~.store.AnnotationStore`).
        out: the CSV to write.
        echo: print the agreement table.

    Returns:
        ``(csv path, json path, statistics)``.

    Raises:
        FormatError: ``db`` is missing or not an annotation database.
    """
    db = Path(db)
    if not db.is_file():
        raise FormatError(db, "annotation database not found")
    store = AnnotationStore(db)
    answers = store.answers()
    merged = merge_answers(answers, sorted({a.image for a in answers}), store.posebit_names())
    stats = agreement(merged, answers)
    csv_path = write_csv(merged, out)
    json_path = agreement_path(csv_path)
    json_path.write_text(json.dumps(stats, indent=1, ensure_ascii=False) + "\n", encoding="utf-8")
    if echo:
        print(format_agreement(stats))
        print(f"labels: {csv_path}\nagreement: {json_path}")
    return csv_path, json_path, stats


def top_completions(query, database, n_top: int = 2) -> list[tuple[np.ndarray, int]]:
    """The posebytes a (partly answered) image is matched by in the retrieval view (Fig. 6.15).

    A complete query has one posebyte, its own. With unknown bits the candidates are the
    completions of the unknown bits, ranked by how many database images have them (ties:
    smaller posebyte index ``Σ_i a_i 2^i`` first; completions no database image has follow
    in index order), and the best ``n_top`` are kept ("any of the top 2 ranked posebytes").

    Args:
        query: ``(m,)`` int labels 1/0/−1 (unknown).
        database: ``(N, m)`` int labels 1/0 of complete database images.
        n_top: completions kept when the query is incomplete.

    Returns:
        ``[(bits (m,) bool, count), ...]``, best first.
    """
    q = np.asarray(query)
    D = np.asarray(database).reshape(-1, q.shape[0])
    known = q >= 0
    weights = 2 ** np.arange(q.shape[0], dtype=np.int64)
    fits = D[(D[:, known] == q[known]).all(1)] if len(D) else D
    codes, counts = np.unique((fits == 1).astype(np.int64) @ weights, return_counts=True)
    order = np.lexsort((codes, -counts))
    want = 1 if known.all() else n_top
    out = [(((codes[j] & weights) != 0), int(counts[j])) for j in order[:want]]
    free = np.nonzero(~known)[0]
    c = 0
    while len(out) < want and c < 2 ** len(free):  # completions no database image has
        bits = q == 1
        bits[free] = (c >> np.arange(len(free))) & 1 == 1
        if not any((bits == b).all() for b, _ in out):
            out.append((bits, 0))
        c += 1
    return out


def read_labels(path: str | Path):
    """Read a label CSV (module docstring format) for training.

    Returns:
        ``(images, posebits, labels, known)``: ``N`` image names, ``m`` posebit names,
        ``(N, m)`` bool tensors of the values (false where unknown) and of which are known.

    Raises:
        FormatError: bad header, wrong column count or a value other than 1, 0 or empty.
    """
    import torch

    path = Path(path)
    try:
        with path.open(newline="", encoding="utf-8") as fh:
            rows = list(csv.reader(fh))
    except (OSError, UnicodeDecodeError) as e:
        raise FormatError(path, f"cannot read: {e}") from None
    if not rows or not rows[0] or rows[0][0] != "image":
        raise FormatError(path, "header must start with 'image'", 1)
    skip = 2 if rows[0][1:2] == [ANNOTATORS_COLUMN] else 1
    names = rows[0][skip:]
    images, values, known = [], [], []
    for k, row in enumerate(rows[1:], start=2):
        if len(row) != len(names) + skip:
            raise FormatError(path, f"expected {len(names) + skip} columns, got {len(row)}", k)
        if skip == 2 and not row[1].isdigit():
            raise FormatError(path, f"the annotators column must be a count, got {row[1]!r}", k)
        bad = [v for v in row[skip:] if v not in ("0", "1", "")]
        if bad:
            raise FormatError(path, f"values must be 1, 0 or empty, got {bad[0]!r}", k)
        images.append(row[0])
        values.append([v == "1" for v in row[skip:]])
        known.append([v != "" for v in row[skip:]])
    shape = (len(images), len(names))
    return (images, names, torch.tensor(values, dtype=torch.bool).reshape(shape),
            torch.tensor(known, dtype=torch.bool).reshape(shape))
