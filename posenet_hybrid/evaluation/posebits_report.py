"""Plots (Fig. 6.9–6.12) and the markdown report of the posebits evaluation (``scripts/eval_posebits.py``).

:func:`plots` ``(summary, out)`` writes ``fig6_9.png`` … ``fig6_12.png``; :func:`markdown`
``(summary, argv, cpu)`` returns the ``summary.md`` / RESULTS.md section. ``summary`` is the
dict that the evaluation writes to ``summary.json`` (errors in mm, accuracies in [0, 1]).
"""

from __future__ import annotations

from pathlib import Path

from .report import pyplot, save_figure

__all__ = ["markdown", "plots"]


def _ranked(summary) -> list[str]:
    """Pool posebits: the selection's ranking first, then the others in pool order."""
    sel = summary["selected"]
    return sel + [n for n in summary["accuracy_per_posebit"] if n not in sel]


def plots(summary: dict, out: Path) -> None:
    """fig6_9.png … fig6_12.png (matplotlib, Agg)."""
    plt = pyplot()
    cat = summary["error_mm_by_category"]
    groups = list(cat["selected10"])
    series = [("selected10", f"10 selected (default: {summary.get('default_proposals', 'soft')} proposals)",
               "tab:red"),
              ("selected10_one_bit", "10 selected (one-bit SVMs)", "salmon"),
              ("random10_mean", f"random 10 (one-bit SVMs, mean of {len(summary['random_subsets'])})",
               "tab:green"),
              ("gt10", "true posebits of the 10 selected", "tab:blue"),
              ("no_posebits", f"no posebits ({summary['settings']['k_codes']} code poses)", "0.75"),
              ("same_budget", "no posebits (same budget of k-medoids)", "0.45")]
    series = [x for x in series if x[0] in cat]
    fig, ax = plt.subplots(figsize=(1.5 + 1.2 * len(groups), 4.0))
    w = 0.8 / len(series)
    for k, (key, label, colour) in enumerate(series):
        ax.bar([i - 0.4 + w * (k + 0.5) for i in range(len(groups))], [cat[key][g] for g in groups],
               width=w, label=label, color=colour)
    top = max(cat[key][g] for key, _, _ in series for g in groups)
    ax.set_ylim(0, 1.3 * top)
    ax.set_xticks(range(len(groups)), groups, rotation=20, fontsize=8)
    ax.set_ylabel("3D error (mm)")
    ax.set_title("Fig. 6.9: posebit selection", fontsize=9)
    ax.legend(fontsize=7, ncol=3, loc="upper center")
    save_figure(fig, out / "fig6_9.png")

    acc = summary["accuracy_by_category_selected10_per_posebit"]
    cats = list(acc)
    bits = summary["selected"][:summary["settings"]["n_selected"]]
    fig, ax = plt.subplots(figsize=(1.5 + 1.3 * len(cats), 3.6))
    w = 0.8 / len(bits)
    for k, b in enumerate(bits):
        ax.bar([i - 0.4 + w * (k + 0.5) for i in range(len(cats))], [100 * acc[c][b] for c in cats],
               width=w, label=f"{k + 1} {b}")
    for i, c in enumerate(cats):
        ax.hlines(100 * summary["accuracy_selected10_by_category"][c], i - 0.4, i + 0.4, colors="k")
    ax.set_xticks(range(len(cats)), cats, rotation=20, fontsize=8)
    ax.set_ylim(40, 100)
    ax.set_ylabel("accuracy (%)")
    ax.set_title("Fig. 6.10: top 10 posebits on the test images (black: mean)", fontsize=9)
    ax.legend(fontsize=5, ncol=2)
    save_figure(fig, out / "fig6_10.png")

    ranked = _ranked(summary)
    fig, ax = plt.subplots(figsize=(7, 0.22 * len(ranked) + 1))
    y = list(range(len(ranked)))[::-1]
    ax.barh(y, [100 * summary["accuracy_per_posebit"][n] for n in ranked],
            color=["tab:red" if n in bits else "tab:gray" for n in ranked])
    ax.scatter([100 * summary["accuracy_constant_baseline"][n] for n in ranked], y, marker="|", c="k",
               s=80, label="constant (training majority)")
    ax.set_yticks(y, [f"{i + 1} {n}" for i, n in enumerate(ranked)], fontsize=6)
    ax.set_xlim(40, 100)
    ax.set_xlabel("test accuracy (%)")
    ax.set_title("Fig. 6.11: posebit accuracies (red: 10 selected)", fontsize=9)
    ax.legend(fontsize=7, loc="lower right")
    fig.subplots_adjust(left=0.42, right=0.97, top=0.95, bottom=0.08)
    save_figure(fig, out / "fig6_11.png", tight_layout=False)

    fig, ax = plt.subplots(figsize=(5, 3.4))
    curve, gt = summary["error_mm_by_num_posebits"], summary["error_mm_gt_by_num_posebits"]
    ax.plot(range(len(curve)), curve, "o-", label="inferred posebits", color="tab:red")
    ax.plot(range(len(gt)), gt, "s--", label="true posebits", color="tab:blue")
    ax.axhline(summary["error_mm_uniform40"], color="0.5", ls=":",
               label=f"0 posebits, {summary['settings']['n_mix'] * summary['settings']['k_codes']} "
               "uniform database poses")
    ax.set_xlabel("number of posebits")
    ax.set_ylabel("mean 3D error (mm)")
    ax.set_title("Fig. 6.12: error vs number of posebits", fontsize=9)
    ax.legend(fontsize=8)
    save_figure(fig, out / "fig6_12.png")


#: diagnostics names of the two proposal kinds of the default pipeline (``default_proposals``)
ARM_NAMES = {"soft": "10 selected by 3D error: soft prior + camera posebits",
             "gated": "10 selected by 3D error: gated K-medoids + camera posebits"}


def _verdict(ok: bool) -> str:
    return "**met**" if ok else "**not met**"


def _reading(s: dict) -> list[str]:
    """A paragraph that reads the diagnostics table (empty if a row is missing)."""
    d = dict(s["diagnostics"])
    whole = [k for k in d if k.startswith("no posebits, whole database")]
    if whole:
        d["no posebits, whole database"] = d[whole[0]]
    keys = (ARM_NAMES[s.get("default_proposals", "soft")],
            "true posebits of the 10 selected (soft prior, p = 0/1)", "no posebits, whole database",
            f"no posebits, {s['settings']['k_codes']} code poses of the whole database",
            "ideal orthographic 2D joints: 10 selected",
            "ideal orthographic 2D joints: true posebits of the 10 selected")
    if any(k not in d for k in keys):
        return []
    sel, gt, db, zero, osel, ogt = (d[k] for k in keys)
    return [
        f"Reading: the classifiers' mistakes cost {sel['error_mm'] - gt['error_mm']:.0f} mm (10 selected "
        f"{sel['error_mm']:.0f} mm vs their true posebits {gt['error_mm']:.0f} mm). Yaw flips (estimated "
        f"yaw > 90° off; an unlabelled orthographic view cannot tell a pose from its left–right mirror "
        f"turned by 180°): {100 * zero['yaw_flip_rate']:.0f} % of the frames with 0 posebits, "
        f"{100 * sel['yaw_flip_rate']:.0f} % with the 10 selected, {100 * gt['yaw_flip_rate']:.0f} % with "
        f"their true values. The best candidate at the true yaw is {sel['oracle_error_mm']:.0f} mm off "
        f"(nearest database pose {db['oracle_error_mm']:.0f} mm). With ideal orthographic 2D joints of "
        f"the template body: 10 selected {osel['error_mm']:.0f} mm, true posebits {ogt['error_mm']:.0f} mm; "
        "the difference to the rows above comes from the renderer's perspective camera (pitch −10…15°, "
        "3.5–5 m) and the subjects' own proportions.",
        "",
    ]


def _features(st: dict) -> str:
    lam = st.get("joint_weight", 0)
    if not lam:
        return "spatial-pyramid HOG 8/16/32 px + constant"
    return (f"spatial-pyramid HOG 8/16/32 px, {lam:g} × the unlabelled 2D-joint features (pairwise "
            "offsets and distances of the 15 joints in torso lengths, arms and legs in image order) "
            "+ constant")


def _steps(fs: dict) -> str:
    names = {"features": "features", "classifiers": "classifiers", "proposals_and_fit":
             "proposals + 2D-joint fit", "hog": "HOG", "proposals": "proposals", "estimate": "2D-joint fit"}
    return ", ".join(f"{names.get(k, k)} {v:.0f}" for k, v in fs.items() if k != "total")


def _hog_only(s: dict) -> list[str]:
    """The HOG-only peer of the accuracy table and the model check (empty when absent)."""
    if "accuracy_hog_only_by_kind" not in s:
        return []
    kinds = lambda d: ", ".join(f"{k} {100 * v:.1f} %" for k, v in d.items())
    out = [f"HOG alone (the same one-bit SVMs, C and training images): mean "
           f"{100 * s['accuracy_hog_only_mean']:.1f} % ({kinds(s['accuracy_hog_only_by_kind'])}; "
           "the 10 selected "
           f"{100 * s['accuracy_hog_only_selected10_mean']:.1f} %) against {100 * s['accuracy_mean']:.1f} % "
           f"({kinds(s['accuracy_by_kind'])}; the 10 selected "
           f"{100 * s['accuracy_selected10_mean']:.1f} %) "
           f"with the 2D-joint features; the 10 selected through the default pipeline with the HOG-only "
           f"classifiers: {s['error_mm_selected10_hog_only']:.0f} mm against "
           f"{s['error_mm_selected10']:.0f} mm."]
    mc = s.get("model_check")
    if mc:
        out.append(f"The saved model (`PosebitModel.estimate`, what `posenet-hybrid estimate` runs) on "
                   f"the {mc['images']} test images: the default arm's database pose in "
                   f"{mc['same_database_pose']}, "
                   f"its posebits in {mc['same_posebits']}, largest pose difference "
                   f"{mc['max_pose_difference']:.1e}.")
    return out + [""]


def markdown(s: dict, argv: list[str], cpu: str) -> str:
    """The summary.md / RESULTS.md section."""
    c, st = s["counts"], s["settings"]
    n_sel, n_mix, k_codes = st["n_selected"], st["n_mix"], st["k_codes"]
    budget = st.get("budget", n_mix * k_codes)
    n_rand = len(s["random_subsets"])
    cat = s["error_mm_by_category"]
    f0 = lambda v: f"{v:.0f}"
    dflt = s.get("default_proposals", "soft")
    mark = {k: " (default)" if k == dflt else "" for k in ("soft", "gated")}
    cols = ("selected10_soft" if "selected10_soft" in cat else "selected10", "selected10_gated",
            "selected10_thesis", "selected10_thesis_soft", "random10_mean", "gt10", "no_posebits",
            "same_budget")
    head = (f"10 selected by 3D error, soft prior{mark['soft']}",
            f"10 selected by 3D error, gated K-medoids{mark['gated']}",
            "thesis: Eq. 6.7 selection, SSVM, gated",
            "Eq. 6.7 selection, soft prior", f"random 10 of the pool (mean of {n_rand})",
            "true posebits of the 10 selected", f"no posebits ({k_codes} code poses)",
            f"no posebits ({budget} k-medoids, same budget)")
    rows = [f"| {'**average**' if g == 'average' else g} | "
            f"{s['images_by_category'].get(g, c['test_images'])} | "
            + " | ".join(f0(cat[k][g]) for k in cols) + " |" for g in cat["selected10"]]
    mt = s["metrics"]
    metric_rows = [f"| {k} | {f0(v['camera'])} | {f0(v['yaw_free'])} | {f0(v['procrustes'])} |"
                   for k, v in mt.items()]
    curve, gt = s["error_mm_by_num_posebits"], s["error_mm_gt_by_num_posebits"]
    acc_rows = [f"| {i + 1} | {b} | {100 * s['accuracy_per_posebit'][b]:.1f} | "
                f"{100 * s['accuracy_constant_baseline'][b]:.1f} | "
                f"{100 * s['accuracy_validation_per_posebit'][b]:.1f} | "
                + (f"{100 * s['accuracy_selected10_ssvm'][b]:.1f}" if b in s["accuracy_selected10_ssvm"]
                   else "") + " |"
                for i, b in enumerate(_ranked(s))]
    diag = [f"| {k} | {v['error_mm']:.0f} | {v['error_mm_yaw_free']:.0f} | {v['error_mm_procrustes']:.0f} | "
            f"{100 * v['yaw_flip_rate']:.0f} % | {v['error_mm_without_flips']:.0f} | "
            f"{v['oracle_error_mm']:.0f} |" for k, v in s["diagnostics"].items()]
    e0, e10, er = s["error_mm_no_posebits"], s["error_mm_selected10"], s["error_mm_random10_mean"]
    eb, ew = s["error_mm_same_budget"], s["error_mm_whole_database"]
    files = lambda fs: ", ".join(f"`{Path(f).name}`" for f in fs)
    view = "; ".join(f"{k} ({v['images']} images): " + ", ".join(
        f"{kd} {100 * a:.1f} %" for kd, a in v.items() if kd != "images")
        for k, v in s["accuracy_by_view"].items())
    kinds = ", ".join(f"{k} {100 * v:.1f} %" for k, v in s["accuracy_by_kind"].items())
    const_mean = sum(s["accuracy_constant_baseline"].values()) / len(s["accuracy_constant_baseline"])
    learn = ", ".join(f"{k} images {100 * v:.1f} %" for k, v in s["accuracy_learning_curve"].items())
    fs = s["fps_by_step"]
    cmd = "python scripts/eval_posebits.py " + " ".join(str(a) for a in argv)
    sv = s["selection_validation_error_mm"]
    sig = ", ".join(f"σ = {k} → {v:.0f} mm" for k, v in s["sigma_validation_error_mm"].items())
    pe = s.get("proposals_validation_error_mm")
    if pe:
        sig = "; ".join(f"{k}: " + ", ".join(f"σ = {sg} → {v:.0f} mm" for sg, v in e.items())
                        for k, e in pe.items())
    dflt_text = (f"soft prior Q(x|r) ∝ Π p(a_i(x)|r) over the whole database ({budget} poses drawn from Q, "
                 "weights Q)" if dflt == "soft" else
                 f"the one-bit SVMs' margins gate the database (top {n_mix} posebytes of the additive "
                 f"margins × K = {k_codes} class k-medoids, τ = {st['tau']}; Eq. 6.4–6.6)")
    n_pool = len(s["accuracy_per_posebit"])
    return "\n".join([
        f"Command: `{cmd}`",
        "",
        f"Training mocap ({len(s['train_files'])} files; database and training images): "
        f"{files(s['train_files'])}. Test mocap ({len(s['test_files'])} files, unseen motions): "
        f"{files(s['test_files'])}. Category = folder name.",
        "",
        f"Images rendered by `render_posebit_images` (128×64, random view over 360°, part colours, "
        f"texture, background): {c['train_images']} training (≤ {st['train_per_file']} per file at "
        f"{st['render_fps']:g} fps; {c['validation_images']} of them, the last training file of each "
        "category with ≥ 3 files, are held out for the selections and the Platt scaling, then the "
        f"final classifiers use all), {c['test_images']} test (≤ {st['test_per_file']} per file). Pool: "
        f"{n_pool} posebits (the thesis' 30 + 9 camera-relative: facing the camera; left/right wrist, "
        "elbow, ankle, knee closer to the camera than the pelvis). MoCap database: "
        f"{c['database_poses']} poses ({st['db_fps']:g} fps, min-distance subsampling "
        f"{st['db_min_distance']:g} m{', no mirrors' if st['no_mirrors'] else ', with mirrored copies'}"
        + (f", plus every motion of `{st['db_mocap_dir']}` except the test files" if st.get("db_mocap_dir")
           else "") + f"; {c['database_poses_selection']} without the validation motions for the "
        f"selection). Features of the one-bit SVMs: {_features(st)}; the thesis arms' SSVM: "
        f"spatial-pyramid HOG 8/16/32 px + constant; one-bit SVMs C = {st['C']:g} "
        f"(Platt-scaled on the validation images), 10-bit SSVM C = {st['C_ssvm']:g}. Every arm has "
        f"{budget} candidates per image and {st['n_yaw']} yaws. Default pipeline: {dflt_text}, "
        "camera posebits weighing every (candidate, yaw) hypothesis, likelihood "
        f"exp(−Σe² / 2(σh)²) with σ = {s['sigma']} of the person's height h (the proposals and σ "
        f"chosen together on the validation frames: {sig}). Thesis arms: N = {n_mix} posebytes × "
        f"K = {k_codes} k-medoids, τ = {st['tau']}. 15 "
        "unlabelled 2D joints from the renderer (perspective camera; the estimator is orthographic). "
        f"Total run time {s['timings_s']['total']:.0f} s on {st['threads']} thread(s).",
        "",
        "Metrics (mm, the 15 joints, template body): **camera** — root-centred in the camera frame, "
        "estimated yaw against the true one (a yaw flip counts; the headline and every table below); "
        "**yaw-free** — the chosen yaw-free code pose against the true pose without its yaw (the thesis' "
        "x*, blind to flips); **Procrustes** — after a similarity alignment (PA-MPJPE).",
        "",
        f"Selected by the pipeline's 3D error on {c['selection_frames']} validation frames (greedy, the "
        f"classifiers' real predictions): {', '.join(f'{i + 1}. {b}' for i, b in enumerate(s['selected']))} "
        f"(validation error {sv[0]:.0f} → {sv[min(n_sel, len(sv) - 1)]:.0f} mm with {n_sel}; the thesis' "
        f"criterion's {n_sel} through the same pipeline: "
        f"{s['selection_validation_error_mm_thesis_criterion']:.0f} mm). Selected by the thesis' "
        f"criterion (Eq. 6.7–6.11, the 30 thesis posebits): "
        f"{', '.join(f'{i + 1}. {b}' for i, b in enumerate(s['selected_thesis_criterion']))}.",
        "",
        "### Three metrics per arm (mean over the test images, mm)",
        "",
        "| arm | camera | yaw-free | Procrustes |",
        "|---|---:|---:|---:|",
        *metric_rows,
        "",
        "### Fig. 6.9: 3D error (mm, camera frame) per motion category",
        "",
        "| category | test images | " + " | ".join(head) + " |",
        "|---|---:|" + "---:|" * len(head),
        *rows,
        "",
        f"With the true posebits instead of the classifiers': 10 selected {s['error_mm_gt10']:.0f} mm, "
        f"random 10 (mean of {n_rand}) {s['error_mm_random10_gt_mean']:.0f} mm.",
        "",
        "### Fig. 6.12: mean 3D error (mm, camera frame) vs number of selected posebits",
        "",
        "| posebits | " + " | ".join(str(k) for k in range(len(curve))) + " |",
        "|---|" + "---:|" * len(curve),
        "| inferred (one-bit SVMs, Platt) | " + " | ".join(f0(v) for v in curve) + " |",
        "| true posebits | " + " | ".join(f0(v) for v in gt) + " |",
        "",
        f"0 posebits as in the thesis (one class, its {k_codes} k-medoids): {e0:.0f} mm; the same budget "
        f"as the posebit arms ({budget} k-medoids of the whole database): {eb:.0f} mm; {budget} database "
        f"poses drawn uniformly: {s['error_mm_uniform40']:.0f} mm; every database pose a candidate "
        f"{ew:.0f} mm (on {s.get('error_mm_whole_database_frames', c['test_images'])} of the test "
        "frames: slow). Thesis (Fig. 6.12): about 110 mm with 0 posebits, almost 70 mm with 12 (its "
        "error is yaw-free).",
        "",
        "Where the error comes from (all test images):",
        "",
        "| proposals | camera (mm) | yaw-free (mm) | Procrustes (mm) | estimated yaw > 90° off | camera "
        "error of the other frames (mm) | best candidate at the true yaw (mm) |",
        "|---|---:|---:|---:|---:|---:|---:|",
        *diag,
        "",
        *_reading(s),
        "### Fig. 6.10/6.11: test accuracy (%) per posebit",
        "",
        "| rank | posebit | one-bit SVM, test | constant (training majority), test | one-bit SVM, "
        "validation | 10-bit SSVM (thesis selection), test |",
        "|---:|---|---:|---:|---:|---:|",
        *acc_rows,
        f"| | **mean** | {100 * s['accuracy_mean']:.1f} | {100 * const_mean:.1f} | | "
        f"{100 * s['accuracy_selected10_ssvm_mean']:.1f} |",
        "",
        *_hog_only(s),
        f"Ranks 1–15 are the 3D-error selection's order, the rest pool order. By kind: {kinds}. 10 "
        "selected, mean accuracy per category: " + ", ".join(
            f"{k} {100 * v:.1f} %" for k, v in s["accuracy_selected10_by_category"].items()) + ".",
        f"One-bit SVMs by view (angle between body heading and camera): {view}.",
        f"Mean test accuracy of the one-bit SVMs vs training images: {learn}.",
        "Thesis: 70–90 % per posebit and dataset (Fig. 6.10, real images); Fig. 6.11 shows the 30 "
        "accuracies on a 40–100 % axis, no numbers in the text.",
        "",
        "### Speed",
        "",
        f"`PosebitModel.estimate`'s default pipeline: features + {n_sel} one-bit SVMs with Platt scaling + "
        + ("soft proposals over the whole database" if dflt == "soft" else "gated k-medoid proposals")
        + f" + 2D-joint fit with the camera posebits ({budget} "
        f"candidates, {st['n_yaw']} yaws; decoded images and 2D joints given): **{s['fps']:.0f} "
        f"frames/s** with 64 frames per call (steps alone: {_steps(fs)} frames/s), "
        f"{s['fps_single_frame']:.0f} frames/s one frame "
        f"per call ({cpu}, {st['threads']} thread(s), shared 2-core machine). Thesis: "
        "22 frames/s (Matlab)." + (
            f" Peer in the same run, interleaved: the thesis pipeline (HOG + 10-bit SSVM top-{n_mix} + "
            f"gated proposals + 2D-joint fit) {s['fps_thesis_pipeline']:.0f} frames/s; ratio default / "
            f"thesis = {s['fps'] / s['fps_thesis_pipeline']:.2f}." if s.get("fps_thesis_pipeline") else ""),
        "",
        "### Targets",
        "",
        f"- mean posebit accuracy ≥ 85 % on unseen images: {100 * s['accuracy_mean']:.1f} % ({n_pool} "
        f"one-bit SVMs), {100 * s['accuracy_selected10_mean']:.1f} % (the 10 selected) — "
        f"{_verdict(s['accuracy_mean'] >= 0.85)}; constant predictor {100 * const_mean:.1f} %.",
        f"- 10 selected ≤ 0.65 × 0 posebits ({k_codes} code poses), camera frame: {e10:.0f} / {e0:.0f} mm "
        f"= {e10 / e0:.2f} — {_verdict(e10 <= 0.65 * e0)}.",
        f"- 10 selected below the random-subset mean: {e10:.0f} vs {er:.0f} mm — {_verdict(e10 < er)}.",
        f"- 10 selected below the same-budget baseline: {e10:.0f} vs {eb:.0f} mm — {_verdict(e10 < eb)}.",
        f"- ≥ 200 frames/s: {s['fps']:.0f} — {_verdict(s['fps'] >= 200)}.",
        "",
        "Figures: `fig6_9.png`, `fig6_10.png`, `fig6_11.png`, `fig6_12.png`, numbers in "
        "`summary.json`, in the output folder.",
    ]) + "\n"
