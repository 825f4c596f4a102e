"""The photo path of ``posenet-hybrid estimate`` (detector → crop → posebits → 3D) on rendered photos.

    python scripts/eval_detector.py --model DIR --mocap FILE... --out DIR [--per-file N] [--seed S]

No annotated real photos are at hand, so the photos are *rendered*
(:func:`posenet_hybrid.posebits.photo.render_photo`: the body mesh in clothes-like colours with a
painted face and hair, on a textured background, 480 × 360 pixels, the person filling 80 % of
the height) from frames of held-out mocap files (``--mocap``: files the model was not trained
on; their joint angles on the thesis31 template body, 1.75 m, whose head is large enough for a
face: the retargeted CMU bodies have a 9 cm head), seen from a uniformly random yaw about the
person (full circle) and a pitch in [−5°, 10°]. For each photo,
:func:`~posenet_hybrid.posebits.photo.estimate_photo` runs MediaPipe Pose (BlazePose full),
crops the person and estimates its 3D pose with the posebit model ``--model`` (from
``posenet-hybrid posebit-model``).

Reported (``summary.json`` and ``summary.md`` in ``--out``), over the 12 limb joints (shoulders,
elbows, wrists, hips, knees, ankles):

* PCK at 0.2 torso diameters (2D left shoulder → right hip of the truth) of the detector's joints
  and of the estimate's projection (the fitted orthographic camera) — the estimate fitted to the
  labelled detections (``estimate``'s default) and, on the same detections and crop, by the
  thesis' unlabelled Eq. 6.14 (``--unlabelled``) — as labelled (a left/right
  swap counts as a miss), overall and by view (front: within 45° of the person's facing, back:
  within 45° of its back, side: the rest);
* 3D error (mm) of both estimates and of MediaPipe's own world landmarks (the peer), both in the
  true camera's axes (the estimate's frame: x towards the camera, y image right, z up; MediaPipe's:
  x image right, y down, z away), centred on the hip midpoint, and after a similarity
  Procrustes alignment; the share of frames whose facing direction is more than 90° off.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path


def parse(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    ap.add_argument("--model", type=Path, required=True, help="posebit model folder (posebit-model)")
    ap.add_argument("--mocap", type=Path, nargs="+", required=True, help="held-out mocap files")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--per-file", type=int, default=20, help="photos per mocap file")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--save-images", type=int, default=6, help="overlays of the first N photos")
    return ap.parse_args(argv)


def _facing_error_deg(left_hip, right_hip, est_left, est_right) -> float:
    """Angle (deg) between the true and estimated facing directions in the camera's x–z plane
    (OpenCV axes, up = −y): facing = (left hip − right hip) × up."""
    import numpy as np

    up = np.array([0.0, -1.0, 0.0])
    f = [np.cross(a - b, up)[[0, 2]] for a, b in ((left_hip, right_hip), (est_left, est_right))]
    c = float(np.dot(f[0], f[1]) / max(np.linalg.norm(f[0]) * np.linalg.norm(f[1]), 1e-12))
    return math.degrees(math.acos(max(-1.0, min(1.0, c))))


def main(argv=None) -> dict:
    args = parse(argv)
    import cv2
    import numpy as np
    import torch

    from posenet_hybrid.body.formats import read_motion
    from posenet_hybrid.body.kinematics import KinematicChain
    from posenet_hybrid.body.mesh import BodyMesh
    from posenet_hybrid.body.presets import thesis31
    from posenet_hybrid.body.retarget import to_thesis31
    from posenet_hybrid.evaluation.photo_metrics import (
        centred_errors_mm,
        pck,
        procrustes_errors_mm,
        torso_diameter,
    )
    from posenet_hybrid.posebits.detector import LIMB_JOINTS, NoPersonFound, PoseDetector
    from posenet_hybrid.posebits.estimate import DETECTOR_JOINTS
    from posenet_hybrid.posebits.model import PosebitModel
    from posenet_hybrid.posebits.photo import estimate_photo, project_estimate, render_photo

    torch.set_num_threads(1)
    args.out.mkdir(parents=True, exist_ok=True)
    model = PosebitModel.load(args.model)
    rng = np.random.default_rng(args.seed)
    tskel = model.database.skeleton
    tchain = KinematicChain(tskel, torch.float64)
    # the motions' joint angles on the thesis31 template body (1.75 m): the retargeted CMU bodies
    # have a 9 cm head, too small for a face, and the detector then mixes up front and back
    body = thesis31()
    mesh, chain = BodyMesh(body), KinematicChain(body, torch.float64)
    rows = []
    t0 = time.perf_counter()
    with PoseDetector() as detector:
        for path in args.mocap:
            m = read_motion(path)
            m = to_thesis31(m.slice(0, None, max(1, int(round(m.fps / 30)))))
            names = list(body.joint_names)
            li = [names.index(n) for n in LIMB_JOINTS]
            frames = rng.choice(len(m), size=min(args.per_file, len(m)), replace=False)
            for f in frames:
                view = float(rng.uniform(0, 2 * math.pi))
                pitch = math.radians(float(rng.uniform(-5, 10)))
                img, gt_uv, gt_cam = render_photo(mesh, chain, m.poses[int(f)], view, pitch=pitch,
                                                  seed=int(rng.integers(1 << 31)))
                row = {"file": path.name, "frame": int(f), "view_deg": math.degrees(view)}
                try:
                    res = estimate_photo(model, img, detector)
                except NoPersonFound:
                    row["found"] = False
                    rows.append(row)
                    continue
                det = res.detection
                dn = list(det.joints)
                di = [dn.index(n) for n in LIMB_JOINTS]
                td = torso_diameter(gt_uv, names)
                uv_det = np.where(det.inside[di, None], det.uv[di], np.nan)
                row.update(found=True, others=len(det.others),
                           pck_detected=pck(uv_det, gt_uv[li], td).tolist())
                # the unlabelled arm on the same detection and crop (thesis Eq. 6.14)
                j15c = res.crop_map.to_crop(det.select(DETECTOR_JOINTS)[0])
                est_u = model.estimate(torch.from_numpy(res.crop)[None], torch.from_numpy(j15c).float()[None])
                proj_u = project_estimate(model, est_u, j15c, res.crop_map, det.joints)
                gt = gt_cam[li]
                hips = [LIMB_JOINTS.index("left_hip"), LIMB_JOINTS.index("right_hip")]
                lh, rh = hips
                arms = {"mediapipe": det.world[di]}
                for key, est, proj in (("ours", res.estimate, res.projected), ("unlabelled", est_u, proj_u)):
                    row[f"pck_projected_{key}"] = pck(proj[di], gt_uv[li], td).tolist()
                    # 3D, camera axes (OpenCV): the estimate (x to camera, y right, z up) → (y, −z, −x)
                    P = tchain.joint_positions(est.pose[:1].double())[0].numpy()
                    P = np.stack([P[:, 1], -P[:, 2], -P[:, 0]], -1)
                    arms[key] = P[[tskel.joint_index(n) for n in LIMB_JOINTS]]
                for key, est in arms.items():
                    row[f"mpjpe_{key}"] = float(centred_errors_mm(est, gt, hips).mean())
                    row[f"pa_mpjpe_{key}"] = float(procrustes_errors_mm(est, gt).mean())
                    row[f"facing_err_{key}"] = _facing_error_deg(gt[lh], gt[rh], est[lh], est[rh])
                rows.append(row)
                if len(rows) <= args.save_images:
                    out = img.copy()
                    for k, n in enumerate(LIMB_JOINTS):
                        c = (255, 60, 60) if n.startswith("left") else (60, 60, 255)
                        g = gt_uv[li[k]]
                        cv2.drawMarker(out, (int(g[0]), int(g[1])), (255, 255, 255), cv2.MARKER_CROSS, 9, 1)
                        if det.inside[di[k]]:
                            cv2.circle(out, (int(det.uv[di[k], 0]), int(det.uv[di[k], 1])), 4, c, -1)
                        p = res.projected[di[k]]
                        cv2.circle(out, (int(p[0]), int(p[1])), 6, c, 1)
                    cv2.imwrite(str(args.out / f"photo_{len(rows):02d}.png"),
                                cv2.cvtColor(out, cv2.COLOR_RGB2BGR))
                print(f"{path.name} frame {int(f)} view {row['view_deg']:.0f}: PCK det "
                      f"{np.mean(row['pck_detected']):.2f} proj {np.mean(row['pck_projected_ours']):.2f} "
                      f"unlabelled {np.mean(row['pck_projected_unlabelled']):.2f}",
                      file=sys.stderr)
    summary = summarise(rows, [str(p) for p in args.mocap], args, time.perf_counter() - t0)
    (args.out / "rows.json").write_text(json.dumps(rows, indent=1))
    (args.out / "summary.json").write_text(json.dumps(summary, indent=1))
    (args.out / "summary.md").write_text(markdown(summary))
    print(markdown(summary))
    return summary


def _view(deg: float) -> str:
    d = deg % 360
    return "front" if d <= 45 or d >= 315 else "back" if 135 <= d <= 225 else "side"


def summarise(rows, files, args, seconds) -> dict:
    import numpy as np

    found = [r for r in rows if r.get("found")]
    out = {"photos": len(rows), "found": len(found), "files": files, "per_file": args.per_file,
           "seed": args.seed, "model": str(args.model), "seconds": round(seconds, 1),
           "rendered_not_real": True}
    groups = {"all": found}
    for v in ("front", "side", "back"):
        groups[v] = [r for r in found if _view(r["view_deg"]) == v]
    for g, rs in groups.items():
        if not rs:
            continue
        d = {"photos": len(rs)}
        for k in ("pck_detected", "pck_projected_ours", "pck_projected_unlabelled"):
            d[k] = round(100 * float(np.mean([r[k] for r in rs])), 1)
        for a in ("ours", "unlabelled", "mediapipe"):
            for k in (f"mpjpe_{a}", f"pa_mpjpe_{a}"):
                d[k] = round(float(np.mean([r[k] for r in rs])), 1)
            d[f"facing_flips_{a}"] = round(100 * float(np.mean([r[f"facing_err_{a}"] > 90 for r in rs])), 1)
        out[g] = d
    # PCK per limb joint (all views)
    from posenet_hybrid.posebits.detector import LIMB_JOINTS

    if found:
        share = lambda k, i: round(100 * float(np.mean([r[k][i] for r in found])), 1)
        out["pck_by_joint"] = {n: {"detected": share("pck_detected", i),
                                   "projected": share("pck_projected_ours", i),
                                   "projected_unlabelled": share("pck_projected_unlabelled", i)}
                               for i, n in enumerate(LIMB_JOINTS)}
    out["with_other_people"] = sum(r.get("others", 0) > 0 for r in found)
    return out


def markdown(s: dict) -> str:
    lines = [f"Rendered photos (not real): {s['photos']} photos, person found in {s['found']}; "
             f"a second person reported in {s.get('with_other_people', 0)} (there is none). "
             "PCK: 12 limb joints within 0.2 torso diameters, as labelled. 3D: the 12 limb joints, "
             "mm, hip-midpoint-centred in the camera's axes, and after similarity Procrustes. "
             "ours = the posebit estimate fitted to the labelled detections, unlabelled = the same "
             "proposals fitted by Eq. 6.14, MediaPipe = its own world landmarks.", "",
             "| views | photos | PCK detector (%) | PCK projection, ours (%) | unlabelled (%) | "
             "MPJPE ours | unlabelled | MediaPipe | PA-MPJPE ours | unlabelled | MediaPipe | "
             "facing > 90° off: ours (%) | unlabelled (%) | MediaPipe (%) |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for g in ("all", "front", "side", "back"):
        if g in s:
            d = s[g]
            cells = [g, d["photos"], d["pck_detected"], d["pck_projected_ours"],
                     d["pck_projected_unlabelled"]]
            cells += [d[f"mpjpe_{a}"] for a in ("ours", "unlabelled", "mediapipe")]
            cells += [d[f"pa_mpjpe_{a}"] for a in ("ours", "unlabelled", "mediapipe")]
            cells += [d[f"facing_flips_{a}"] for a in ("ours", "unlabelled", "mediapipe")]
            lines.append("| " + " | ".join(map(str, cells)) + " |")
    if "pck_by_joint" in s:
        lines += ["", "| joint | PCK detector (%) | PCK projection, ours (%) | unlabelled (%) |",
                  "|---|---|---|---|"]
        lines += [f"| {n} | {v['detected']} | {v['projected']} | {v['projected_unlabelled']} |"
                  for n, v in s["pck_by_joint"].items()]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main()
