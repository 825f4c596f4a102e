"""Mean joint position error left by retargeting the shared real mocap onto thesis31.

    python scripts/eval_retarget.py --mocap-dir ../shared/data/mocap [--max-files N] [--write RESULTS.md]

For every CMU BVH, CMU expmap, the ASF/AMC pair and every DeepMimic clip:
read (CMU units → metres), retarget, and measure the mean distance between the
source joints and their thesis31 counterparts over all frames.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch
from tqdm import tqdm

from posenet_hybrid.body.formats import (
    read_asf_amc,
    read_bvh,
    read_cmu_expmap,
    read_deepmimic,
)
from posenet_hybrid.body.retarget import retarget
from posenet_hybrid.evaluation.benchmarks import update_benchmarks_section

CMU = 0.056444


def sources(root: Path, max_files: int | None):
    groups = {
        "CMU BVH (cmu_bvh/**/*.bvh)": [
            (p, lambda p=p: read_bvh(p, scale=CMU)) for p in sorted(root.glob("cmu_bvh/**/*.bvh"))],
        "CMU expmap (cmu38_expmap/train/*/*.txt)": [
            (p, lambda p=p: read_cmu_expmap(p, root / "cmu38_expmap/cmu38_skeleton.json", scale=CMU))
            for p in sorted(root.glob("cmu38_expmap/train/*/*.txt"))],
        "CMU ASF/AMC (cmu_asfamc/test.asf + test.amc)": [
            (root / "cmu_asfamc/test.amc",
             lambda: read_asf_amc(root / "cmu_asfamc/test.asf", root / "cmu_asfamc/test.amc",
                                  scale=CMU))],
        "DeepMimic (deepmimic/humanoid3d_*.txt)": [
            (p, lambda p=p: read_deepmimic(p, root / "deepmimic/humanoid3d_character.json"))
            for p in sorted(root.glob("deepmimic/humanoid3d_*.txt"))],
    }
    for name, items in groups.items():
        yield name, items[:max_files] if max_files else items


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mocap-dir", type=Path, required=True)
    ap.add_argument("--max-files", type=int, default=None, help="per group (default: all)")
    ap.add_argument("--write", type=Path, help="update the section in this markdown file")
    ap.add_argument("--json", type=Path, help="also write per-file results as JSON")
    args = ap.parse_args(argv)
    rows, per_file = [], {}
    for group, items in sources(args.mocap_dir, args.max_files):
        errs, frames, worst, t0 = [], 0, ("", 0.0), time.perf_counter()
        for path, load in tqdm(items, desc=group.split(" (")[0], unit="file"):
            res = retarget(load())
            e = 1000 * res.per_frame_error
            errs.append(e)
            frames += len(e)
            per_file[str(path.relative_to(args.mocap_dir))] = round(float(e.mean()), 2)
            if float(e.mean()) > worst[1]:
                worst = (path.name, float(e.mean()))
        allerr = torch.cat(errs)
        rows.append(f"| {group} | {len(items)} | {frames} | {allerr.mean():.1f} | "
                    f"{allerr.quantile(0.95):.1f} | {worst[0]} ({worst[1]:.1f}) | "
                    f"{time.perf_counter() - t0:.0f} |")
    cmd = "python scripts/eval_retarget.py --mocap-dir ../shared/data/mocap" + (
        f" --max-files {args.max_files}" if args.max_files else "")
    md = (f"Command: `{cmd}`\n\nMean distance (mm) between each source joint and its thesis31 "
          "counterpart after retargeting (joints with a counterpart only: pelvis, hips, knees, "
          "ankles, toes, spine, chest, neck, head, collars, shoulders, elbows, wrists, hands). "
          "Goal: ≤ 25 mm.\n\n"
          "| source | files | frames | mean (mm) | 95th pct frame (mm) | worst file (mean mm) | "
          "time (s) |\n|---|---:|---:|---:|---:|---|---:|\n" + "\n".join(rows) + "\n")
    print(md)
    if args.write:
        update_benchmarks_section(args.write, "Retargeting real mocap onto thesis31", md,
                                  record_machine=False)
    if args.json:
        args.json.write_text(json.dumps(per_file, indent=1))


if __name__ == "__main__":
    main()
