"""The README's main command: the quick demo runs end to end and writes finite numbers."""

import json
import math

import trimesh

from posenet_hybrid.body.formats import read_bvh
from posenet_hybrid.cli import main


def test_quick_demo(tmp_path):
    out = tmp_path / "demo"
    assert main(["demo", "--quick", "--out", str(out)]) == 0
    report = (out / "report.md").read_text()
    assert "walking" in report and "motions.png" in report
    rows = json.loads((out / "summary.json").read_text())
    assert len(rows) >= 3
    for r in rows:
        for k, v in r.items():
            if isinstance(v, float):
                assert math.isfinite(v), (k, v)
        assert r["bone_length_drift_m"] < 1e-9
        assert r["jacobian_analytic_vs_autograd"] < 1e-9
    assert (out / "motions.png").stat().st_size > 10_000
    mesh = trimesh.load(out / "posed_mesh.ply")
    assert len(mesh.vertices) > 1000
    motion = read_bvh(out / "walking.bvh")
    assert len(motion) == rows[0]["frames"]
    tracking = json.loads((out / "tracking.json").read_text())
    assert set(tracking) == {"indoor/video-local", "indoor/lht", "outdoor/video-global",
                             "outdoor/ikst"}
    for m in tracking.values():
        assert math.isfinite(m["mpjpe_mm"]) and math.isfinite(m["mean_deg"])
        assert m["mpjpe_mm"] < 1000  # a tracker that ran away would be far off
    for suite in ("indoor", "outdoor"):  # both suites' error curves
        assert (out / f"error_curves_{suite}_walking.png").stat().st_size > 10_000
        assert f"](error_curves_{suite}_walking.png)" in report
    assert "## Tracking" in report
    # the preamble: the command, the trackers with the thesis' names, the numbers in words
    assert f"`posenet-hybrid demo --out {out} --quick`" in report
    for words in ("`video-local` (L)", "`lht` (LS)", "`video-global` (G)", "`ikst` (P)",
                  "*MPJPE* (mm): mean per-joint position error", "*pass checks*",
                  "*What is good*"):
        assert words in report, words
    assert "-0.000" not in report and "](BENCHMARK.md" not in report
    assert "| pass |" in report and "**fail**" not in report
    html = (out / "report.html").read_text()
    assert "data:image/png;base64," in html and "<table>" in html
    assert "<title>posenet_hybrid demo</title>" in html
    import cv2

    for stem in ("tracked_indoor_lht", "tracked_outdoor_ikst"):
        tracked = read_bvh(out / f"{stem}.bvh")
        assert len(tracked) == tracking[stem.replace("tracked_", "").replace("_", "/")]["frames"]
        cap = cv2.VideoCapture(str(out / f"{stem}.mp4"))
        assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == len(tracked)  # every tracked frame
        assert (out / f"{stem}.webm").stat().st_size > 1000
        assert f'<source src="{stem}.mp4" type="video/mp4">' in html
        # the tracked BVH is read back as thesis31 by every command that takes mocap
        from posenet_hybrid.body.formats import read_motion
        from posenet_hybrid.body.presets import is_thesis31

        assert is_thesis31(read_motion(out / f"{stem}.bvh").skeleton)
    bits = json.loads((out / "posebits.json").read_text())
    for k in ("accuracy_mean", "accuracy_constant_mean", "error_mm_selected", "error_mm_no_posebits", "fps"):
        assert isinstance(bits[k], float) and math.isfinite(bits[k]), (k, bits[k])
    assert 0.0 <= bits["accuracy_mean"] <= 1.0 and len(bits["accuracy_per_posebit"]) == len(bits["selected"])
    assert all(math.isfinite(a) for a in bits["accuracy_per_posebit"].values())
    assert 0 < bits["error_mm_selected"] < 1000 and 0 < bits["error_mm_no_posebits"] < 1000
    assert "## Posebits" in report and (out / "posebits_accuracy.png").stat().st_size > 5_000
    est = out / "estimate"
    assert main(["estimate", "--model", str(out / "posebits_model"), "--image",
                 str(out / "posebits_example.png"), "--joints", str(out / "posebits_example_joints.json"),
                 "--out", str(est)]) == 0
    assert len(json.loads((est / "pose.json").read_text())["pose"]) == 31


def test_the_indoor_comment_says_when_the_joints_disagree():
    """The demo's indoor sentence reads the sensor error and the MPJPE separately: fewer degrees
    with more millimetres is said as such, not as 'closer' alone."""
    from posenet_hybrid.demo import _comment

    base = {"mean_deg": 8.4, "mpjpe_mm": 15.4}
    rows = {"indoor/video-local": base, "indoor/lht": {"mean_deg": 3.0, "mpjpe_mm": 12.0}}
    better = _comment("indoor", rows, "video-local", "lht")
    assert "2.8× closer" in better and "MPJPE 12 vs 15 mm" in better and "further" not in better
    rows["indoor/lht"] = {"mean_deg": 3.0, "mpjpe_mm": 24.0}
    mixed = _comment("indoor", rows, "video-local", "lht")
    assert "2.8× closer" in mixed and "its joints are further off: MPJPE 24 vs 15 mm" in mixed
