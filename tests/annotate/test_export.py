"""Export: majority merge, ties, Fleiss' kappa, the trainer's CSV and agreement JSON."""

import csv
import itertools
import json
import math

import numpy as np
import pytest

from posenet_hybrid.annotate.export import (
    export_labels,
    fleiss_kappa,
    merge_answers,
    percent_agreement,
    read_labels,
    top_completions,
)
from posenet_hybrid.annotate.store import AnnotationStore, Answer
from posenet_hybrid.cli import main as cli_main
from posenet_hybrid.errors import FormatError
from posenet_hybrid.posebits.definitions import THESIS_POOL

# Fleiss' kappa worked example (10 subjects, 14 raters, 5 categories) as printed in the
# Wikipedia article "Fleiss' kappa": P̄ = 0.378, P̄_e = 0.213, κ = 0.210.
WIKI = np.array([[0, 0, 0, 0, 14], [0, 2, 6, 4, 2], [0, 0, 3, 5, 6], [0, 3, 9, 2, 0],
                 [2, 2, 8, 1, 1], [7, 7, 0, 0, 0], [3, 2, 6, 3, 0], [2, 5, 3, 2, 2],
                 [6, 5, 2, 1, 0], [0, 2, 2, 3, 7]])


def brute_force_kappa(table):
    """κ from its definition: agreeing ordered rater pairs per item, chance from the shares."""
    agree = []
    ratings = []
    for row in table:
        labels = [j for j, c in enumerate(row) for _ in range(int(c))]
        if len(labels) < 2:
            continue
        pairs = list(itertools.permutations(range(len(labels)), 2))
        agree.append(sum(labels[a] == labels[b] for a, b in pairs) / len(pairs))
        ratings += labels
    share = np.bincount(ratings, minlength=len(table[0])) / len(ratings)
    Pe = float((share ** 2).sum())
    return (np.mean(agree) - Pe) / (1 - Pe), 100 * np.mean(agree)


def test_fleiss_kappa_wikipedia_example():
    assert fleiss_kappa(WIKI) == pytest.approx(0.210, abs=5e-4)
    assert percent_agreement(WIKI) == pytest.approx(37.8, abs=0.05)
    k, pa = brute_force_kappa(WIKI)
    assert fleiss_kappa(WIKI) == pytest.approx(k, rel=1e-12)
    assert percent_agreement(WIKI) == pytest.approx(pa, rel=1e-12)


def test_fleiss_kappa_binary_by_hand():
    # (yes, no) of 3 annotators on 4 images: P_i = 1, 1/3, 1, 1/3 → P̄ = 2/3; p_yes = 1/2 →
    # P̄_e = 1/2; κ = (2/3 − 1/2) / (1/2) = 1/3.
    table = [[3, 0], [2, 1], [0, 3], [1, 2]]
    assert fleiss_kappa(table) == pytest.approx(1 / 3, rel=1e-12)
    assert percent_agreement(table) == pytest.approx(200 / 3, rel=1e-12)


def test_fleiss_kappa_varying_raters_and_undefined():
    table = [[2, 0], [1, 2], [0, 1], [3, 1], [1, 1]]  # the item with one rating is left out
    assert fleiss_kappa(table) == pytest.approx(brute_force_kappa(table)[0], rel=1e-12)
    assert math.isnan(fleiss_kappa([[3, 0], [2, 0]]))  # every rating in one category
    assert math.isnan(fleiss_kappa([[1, 0], [0, 1]]))  # no item with two ratings


def A(image, posebit, who, answer):
    return Answer(image, posebit, who, answer, 1.0, "")


def test_majority_ties_and_skips():
    answers = [
        A("a", "p", "x", True), A("a", "p", "y", True), A("a", "p", "z", False),   # 2:1 → 1
        A("b", "p", "x", True), A("b", "p", "y", False),                           # tie → ?
        A("c", "p", "x", True), A("c", "p", "y", None),                            # skip → 1
        A("d", "p", "x", None), A("d", "p", "y", None),                            # none → ?
        A("a", "q", "x", False), A("b", "q", "y", False), A("c", "q", "z", False),
    ]
    m = merge_answers(answers, ["a", "b", "c", "d"], ["p", "q"])
    assert m.label[:, 0].tolist() == [1, -1, 1, -1]
    assert m.label[:, 1].tolist() == [0, 0, 0, -1]
    assert m.yes[:, 0].tolist() == [2, 1, 1, 0] and m.skipped[:, 0].tolist() == [0, 0, 1, 2]


@pytest.fixture
def db(tmp_path):
    s = AnnotationStore(tmp_path / "labels.sqlite")
    bits = list(THESIS_POOL[:3])
    s.register_posebits(bits)
    s.register_images([f"im{i}.jpg" for i in range(5)])
    names = [p.name for p in bits]
    votes = {  # image → per posebit the answers of alice, bob, carol (None: skipped, -: none)
        "im0.jpg": [(1, 1, 1), (0, 0, 1), (1, 0, "-")],
        "im1.jpg": [(0, 0, 0), (1, 1, 0), (None, None, "-")],
        "im2.jpg": [(1, 0, "-"), (0, 0, 0), (1, 1, 1)],
        "im3.jpg": [(1, "-", "-"), ("-", "-", "-"), ("-", "-", "-")],
    }
    for who in ("alice", "bob", "carol"):
        s.add_annotator(who)
    for img, per_bit in votes.items():
        for name, trio in zip(names, per_bit, strict=True):
            for who, v in zip(("alice", "bob", "carol"), trio, strict=True):
                if v != "-":
                    s.record(img, name, who, None if v is None else bool(v), 10.0)
    return s, names


def test_export_csv_json_and_read_back(db, tmp_path, capsys):
    store, names = db
    out = tmp_path / "out" / "labels.csv"
    csv_path, json_path, stats = export_labels(store.path, out)
    assert json_path == tmp_path / "out" / "labels.agreement.json"
    with open(csv_path, newline="") as fh:
        rows = list(csv.reader(fh))
    assert rows[0] == ["image", "annotators", *names]
    assert rows[1:] == [["im0.jpg", "3", "1", "0", ""],       # 1:1 tie → empty
                        ["im1.jpg", "3", "0", "1", ""],       # only skips → empty
                        ["im2.jpg", "3", "", "0", "1"],
                        ["im3.jpg", "1", "1", "", ""]]        # im4 has no answer: no row
    saved = json.loads(json_path.read_text())
    assert saved == stats
    p0 = saved["per_posebit"][names[0]]
    # posebit 0: images with ≥ 2 votes (yes, no) = (3,0), (0,3), (1,1): P_i = 1, 1, 0 →
    # P̄ = 2/3; p_yes = 4/8 → P̄_e = 1/2; κ = (2/3 − 1/2) / (1/2) = 1/3
    assert p0["images_with_2_or_more"] == 3 and p0["annotators"] == 3
    assert p0["percent_agreement"] == pytest.approx(200 / 3, abs=1e-4)
    assert p0["fleiss_kappa"] == pytest.approx(1 / 3, abs=1e-6)
    assert (p0["yes"], p0["no"], p0["unknown"], p0["ties"]) == (2, 1, 1, 1)
    assert saved["per_posebit"][names[2]]["skipped"] == 2
    assert saved["seconds_per_image"]["alice"] == {"images": 3, "median": 30.0, "mean": 30.0}
    printed = capsys.readouterr().out
    assert "Fleiss" in printed and names[0] in printed
    # words, not abbreviations, and singular for one
    assert "images with 2+ answers" in printed and "imgs" not in printed
    assert "alice: 3 complete images" in printed
    assert "-0.000" not in printed
    images, cols, values, known = read_labels(csv_path)
    assert images == ["im0.jpg", "im1.jpg", "im2.jpg", "im3.jpg"] and cols == names
    assert known.tolist() == [[True, True, False], [True, True, False], [False, True, True],
                              [True, False, False]]
    assert values.tolist() == [[True, False, False], [False, True, False], [False, False, True],
                               [True, False, False]]


def test_export_loads_as_the_trainers_image_set(db, tmp_path):
    """Exported into the image folder, the CSV is an ImageSet for the posebit trainer."""
    from posenet_hybrid.posebits.imageset import load_image_set

    store, names = db
    folder = tmp_path / "photos"
    folder.mkdir()
    export_labels(store.path, folder / "labels.csv", echo=False)
    ds = load_image_set(folder)
    images, cols, values, known = read_labels(folder / "labels.csv")
    assert ds.files == images and ds.names == cols == names
    assert ds.labels.equal(values) and ds.known.equal(known)


def test_export_cli(db, tmp_path, capsys):
    store, names = db
    out = tmp_path / "cli.csv"
    assert cli_main(["annotate", "export", "--db", str(store.path), "--out", str(out)]) == 0
    assert out.read_text().splitlines()[0] == ",".join(["image", "annotators", *names])
    assert (tmp_path / "cli.agreement.json").is_file()
    assert cli_main(["annotate", "export", "--db", str(tmp_path / "missing.sqlite"),
                     "--out", str(out)]) == 2
    assert "not found" in capsys.readouterr().err


def test_format_agreement_plurals_and_no_negative_zero():
    from posenet_hybrid.annotate.export import format_agreement, plural

    assert plural(1, "complete image") == "1 complete image" and plural(0, "image") == "0 images"
    stats = {"images": 1, "posebits": 1, "annotators": ["ann"], "mean_percent_agreement": None,
             "mean_fleiss_kappa": -1e-9, "per_posebit": {"b": {
                 "annotators": 1, "images_with_2_or_more": 0, "percent_agreement": None,
                 "fleiss_kappa": -1e-9, "yes": 1, "no": 0, "unknown": 0}},
             "seconds_per_image": {"ann": {"images": 1, "median": 12.0, "mean": 12.0}}}
    text = format_agreement(stats)
    assert text.startswith("1 image, 1 posebit, 1 annotator (ann)")
    assert "ann: 1 complete image, median 12.0 s" in text
    assert "-0.000" not in text and "0.000" in text


def test_read_labels_without_the_annotators_column(tmp_path):
    p = tmp_path / "old.csv"
    p.write_text("image,a,b\nx.jpg,1,\n")
    images, cols, values, known = read_labels(p)
    assert images == ["x.jpg"] and cols == ["a", "b"] and known.tolist() == [[True, False]]
    p.write_text("image,annotators,a\nx.jpg,two,1\n")
    with pytest.raises(FormatError, match="annotators column"):
        read_labels(p)


def test_read_labels_rejects_bad_files(tmp_path):
    p = tmp_path / "bad.csv"
    p.write_text("image,a,b\nx.jpg,1,yes\n")
    with pytest.raises(FormatError, match="line 2"):
        read_labels(p)
    p.write_text("name,a\n")
    with pytest.raises(FormatError, match="header"):
        read_labels(p)
    p.write_text("image,a,b\nx.jpg,1\n")
    with pytest.raises(FormatError, match="columns"):
        read_labels(p)


def test_top_completions():
    db = np.array([[1, 0, 1], [1, 1, 1], [1, 1, 1], [0, 1, 1], [1, 1, 0]])
    # complete query: only its own posebyte, counted
    (bits, n), = top_completions(np.array([1, 1, 1]), db)
    assert bits.tolist() == [True, True, True] and n == 2
    # bit 1 unknown: completions 1?1 → 111 (2 images) before 101 (1 image)
    got = top_completions(np.array([1, -1, 1]), db)
    assert [(b.tolist(), c) for b, c in got] == [([True, True, True], 2), ([True, False, True], 1)]
    # nothing in the database fits: completions in posebyte index order with count 0
    got = top_completions(np.array([0, -1, 0]), db)
    assert [(b.tolist(), c) for b, c in got] == [([False, False, False], 0),
                                                 ([False, True, False], 0)]
