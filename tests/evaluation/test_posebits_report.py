"""posenet_hybrid/evaluation/posebits_report.py: the posebits evaluation's figures (Fig. 6.9–6.12)
and its summary.md / RESULTS.md section, from a summary dict as scripts/eval_posebits.py writes it."""

import pytest

from posenet_hybrid.evaluation.posebits_report import markdown, plots

POOL = [f"bit{i}" for i in range(12)]
CATS = ["walking", "boxing"]
COLS = ("selected10", "selected10_gated", "selected10_thesis", "selected10_thesis_soft", "random10_mean",
        "gt10", "no_posebits", "same_budget", "whole_database", "selected10_one_bit", "uniform40")
DIAG = ("10 selected by 3D error: soft prior + camera posebits",
        "true posebits of the 10 selected (soft prior, p = 0/1)", "no posebits, whole database",
        "no posebits, 5 code poses of the whole database")
ORTHO = ("10 selected", "true posebits of the 10 selected", "no posebits, whole database")


def _summary(accuracy=0.9, e10=100.0, e0=200.0, ortho=True) -> dict:
    sel = POOL[:4]
    row = lambda i: {"error_mm": 150.0 + i, "error_mm_yaw_free": 100.0, "error_mm_procrustes": 90.0,
                     "yaw_flip_rate": 0.1, "error_mm_without_flips": 120.0, "oracle_error_mm": 90.0}
    diag = {k: row(i) for i, k in enumerate(DIAG)}
    if ortho:
        diag.update({f"ideal orthographic 2D joints: {k}": row(i - 50) for i, k in enumerate(ORTHO)})
    return {
        "counts": {"test_images": 40, "train_images": 200, "validation_images": 20, "database_poses": 500,
                   "classes_selected10": 9, "selection_frames": 20, "database_poses_selection": 400},
        "settings": {"n_selected": 3, "n_mix": 2, "k_codes": 5, "train_per_file": 50, "render_fps": 10.0,
                     "test_per_file": 20, "db_fps": 5.0, "medoid_max_points": 300, "C": 1.0, "C_ssvm": 0.5,
                     "mu": 0.1, "tau": 0.5, "n_yaw": 8, "threads": 1, "budget": 10,
                     "db_min_distance": 0.03, "no_mirrors": False, "db_mocap_dir": None},
        "metrics": {k: {"camera": 100.0 + i, "yaw_free": 50.0 + i, "procrustes": 40.0 + i}
                    for i, k in enumerate(COLS)},
        "selected_thesis_criterion": POOL[4:8],
        "selection_validation_error_mm": [200.0, 150.0, 120.0, 110.0, 105.0],
        "selection_validation_error_mm_thesis_criterion": 130.0,
        "sigma_validation_error_mm": {"0.02": 120.0, "0.03": 110.0}, "sigma": 0.03,
        "error_mm_same_budget": 170.0, "accuracy_selected10_mean": 0.82,
        "accuracy_by_kind": {"camera": 0.7, "relative": 0.8},
        "random_subsets": [[0, 1, 2]] * 4,
        "error_mm_by_category": {c: {g: 100.0 + k for g in [*CATS, "average"]} for k, c in enumerate(COLS)},
        "images_by_category": {"walking": 20, "boxing": 20},
        "error_mm_by_num_posebits": [200.0, 150.0, 120.0, 110.0],
        "error_mm_gt_by_num_posebits": [200.0, 140.0, 100.0, 90.0],
        "selected": sel,
        "accuracy_per_posebit": {b: 0.8 for b in POOL},
        "accuracy_constant_baseline": {b: 0.6 for b in POOL},
        "accuracy_validation_per_posebit": {b: 0.75 for b in POOL},
        "accuracy_selected10_ssvm": {b: 0.85 for b in POOL[4:8]},
        "diagnostics": diag,
        "error_mm_no_posebits": e0, "error_mm_selected10": e10, "error_mm_random10_mean": 130.0,
        "error_mm_selected10_one_bit": 120.0, "error_mm_uniform40": 140.0, "error_mm_whole_database": 160.0,
        "error_mm_gt10": 80.0, "error_mm_random10_gt_mean": 95.0,
        "train_files": ["a/walking_1.txt", "a/boxing_1.txt"], "test_files": ["b/walking_2.txt"],
        "accuracy_by_view": {"front": {"images": 20, "relative": 0.7, "camera": 0.8}},
        "accuracy_learning_curve": {"100": 0.7, "200": 0.8},
        "fps_by_step": {"hog": 1000.0, "classifiers": 5000.0, "proposals": 800.0, "estimate": 600.0},
        "timings_s": {"total": 12.0},
        "accuracy_mean": accuracy, "accuracy_selected10_ssvm_mean": 0.85,
        "accuracy_selected10_by_category": {c: 0.8 for c in CATS},
        "accuracy_by_category_selected10_per_posebit": {c: {b: 0.8 for b in sel} for c in CATS},
        "fps": 250.0, "fps_single_frame": 40.0,
    }


def test_markdown_tables_and_verdicts():
    md = markdown(_summary(), ["--quick", "--out", "x"], "Some CPU")
    assert md.startswith("Command: `python scripts/eval_posebits.py --quick --out x`")
    for head in ("### Fig. 6.9", "### Fig. 6.12", "### Fig. 6.10/6.11", "### Speed", "### Targets"):
        assert head in md
    # one row per category and the average, one column per proposal kind
    starts = ("| walking |", "| boxing |", "| **average** |")
    rows = [line for line in md.splitlines() if line.startswith(starts)]
    assert len(rows) == 3 and rows[0] == "| walking | 20 | 100 | 101 | 102 | 103 | 104 | 105 | 106 | 107 |"
    assert rows[2].startswith("| **average** | 40 |")  # images of the average: all test images
    assert "| inferred (one-bit SVMs, Platt) | 200 | 150 | 120 | 110 |" in md
    # three metrics for every arm
    assert "| selected10 | 100 | 50 | 40 |" in md and "| same_budget | 107 | 57 | 47 |" in md
    # the accuracy table ranks the selection first, then the pool; SSVM column only for its selection
    acc = [line for line in md.splitlines() if line.startswith("| ") and "| bit" in line]
    assert [a.split(" | ")[1] for a in acc] == POOL
    assert acc[0].endswith("|  |") and acc[4].endswith("| 85.0 |")
    assert "mean posebit accuracy ≥ 85 % on unseen images: 90.0 %" in md and md.count("**met**") == 5
    assert "100 / 200 mm = 0.50" in md and "Some CPU" in md and "`walking_1.txt`" in md
    assert "100 vs 170 mm" in md  # the same-budget baseline
    assert md.count("Reading:") == 1
    low = markdown(_summary(accuracy=0.5, e10=190.0), [], "cpu")
    assert "— **not met**; constant predictor" in low and low.count("**not met**") == 4
    assert "Reading:" not in markdown(_summary(ortho=False), [], "cpu")  # a diagnostics row missing


def test_plots_write_the_four_figures(tmp_path):
    plots(_summary(), tmp_path)
    for k in (9, 10, 11, 12):
        assert (tmp_path / f"fig6_{k}.png").stat().st_size > 5000


@pytest.mark.parametrize("missing", ["error_mm_by_category", "selected"])
def test_missing_key_is_a_key_error(tmp_path, missing):
    s = _summary()
    del s[missing]
    with pytest.raises(KeyError, match=missing):
        markdown(s, [], "cpu")
