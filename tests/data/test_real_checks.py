"""Recordings as users have them: cameras.json units, the checks that need several files
(posenet_hybrid.data.real_checks: empty or all-foreground masks, a start pose off the silhouettes,
a camera inside the person) and one-frame recordings (a still image)."""

import json
import math

import numpy as np
import pytest
import torch

from posenet_hybrid.body.kinematics import KinematicChain
from posenet_hybrid.body.presets import thesis31
from posenet_hybrid.cli.track import frames_note
from posenet_hybrid.data.real import load_real_sequence
from posenet_hybrid.data.real_cameras import read_cameras_json
from posenet_hybrid.data.real_checks import frame_ranges, root_tolerance_px
from posenet_hybrid.data.rigs import look_at
from posenet_hybrid.errors import FormatError
from posenet_hybrid.geometry.camera import CameraRig, PinholeCamera
from posenet_hybrid.tracking.registry import make_tracker

CENTRE = (1.5, -1.0)  # the person away from the world origin (a scale error of t then moves it)


# --------------------------------------------------------------------------- units
@pytest.mark.parametrize("units, scale", [("mm", 1000.0), ("cm", 100.0), ("m", 1.0)])
def test_cameras_json_units(tmp_path, stick, units, scale):
    rig, x, _ = stick.write(tmp_path / "m", frames=1)
    ref = load_real_sequence(tmp_path / "m", fps=25)
    stick.write(tmp_path / units, frames=1, units=units)
    doc = json.loads((tmp_path / units / "cameras.json").read_text())
    assert doc["units"] == units and len(doc["cameras"]) == len(rig)
    np.testing.assert_allclose(doc["cameras"][0]["t"], rig.t[0].double().numpy() * scale, rtol=1e-6)
    seq = load_real_sequence(tmp_path / units, fps=25)
    torch.testing.assert_close(seq.cameras.t, ref.cameras.t, rtol=1e-6, atol=1e-6)
    assert torch.equal(seq.cameras.R, ref.cameras.R) and torch.equal(seq.cameras.K, ref.cameras.K)


def test_cameras_json_object_form_errors(tmp_path, stick):
    stick.write(tmp_path, frames=1, units="mm")
    p = tmp_path / "cameras.json"
    doc = json.loads(p.read_text())
    cases = {"'units' must be one of 'm', 'cm', 'mm'": {**doc, "units": "inch"},
             "unknown field(s) ['unit']": {"unit": "mm", "cameras": doc["cameras"]},
             "missing field 'cameras'": {"units": "mm"},
             "non-empty JSON list": {"units": "mm", "cameras": []}}
    for fragment, bad in cases.items():
        p.write_text(json.dumps(bad))
        with pytest.raises(FormatError) as e:
            read_cameras_json(p)
        assert e.value.path == p and fragment in str(e.value), str(e.value)
    bad = json.loads(json.dumps(doc))
    bad["cameras"][1]["t"] = [1.0, 2.0]
    p.write_text(json.dumps(bad))
    with pytest.raises(FormatError, match=r"camera 1 field 't' must be 3 numbers"):
        read_cameras_json(p)


def test_millimetres_read_as_metres_is_caught_by_the_start_pose(tmp_path, stick):
    rig = stick.rig(4, centre=CENTRE)
    x = stick.pose(shift=(*CENTRE, 0.0))
    stick.write(tmp_path, frames=1, rig=rig, pose=x, units="mm")
    assert load_real_sequence(tmp_path, fps=25).n_frames == 1  # right as written
    p = tmp_path / "cameras.json"
    doc = json.loads(p.read_text())
    p.write_text(json.dumps(doc["cameras"]))  # the plain list: metres, but the numbers are mm
    with pytest.raises(FormatError) as e:
        load_real_sequence(tmp_path, fps=25)
    msg = str(e.value)
    assert e.value.path == tmp_path / "start_pose.json"
    assert "root joint" in msg and "4 of the 4 cameras" in msg
    assert all(f"cam{i} (" in msg for i in range(4)) and "units" in msg
    # metres read as millimetres: every camera a few mm from the world origin
    doc["units"] = "mm"
    for c in doc["cameras"]:
        c["t"] = [v / 1000.0 for v in c["t"]]
    p.write_text(json.dumps(doc))
    with pytest.raises(FormatError, match="start pose's root joint") as e:
        load_real_sequence(tmp_path, fps=25)


def test_millimetres_read_as_metres_with_the_person_at_the_world_origin(tmp_path, stick):
    # cameras aimed at the person at the origin: scaling every t keeps the directions, so the root
    # still projects onto the silhouettes; the size of the projected body does not
    stick.write(tmp_path, frames=1, units="mm")
    p = tmp_path / "cameras.json"
    p.write_text(json.dumps(json.loads(p.read_text())["cameras"]))
    with pytest.raises(FormatError, match=r"cam0 \(the body projects 0\.0\d+ px across, its silhouette "
                                          r"is \d+ px: far too small\)") as e:
        load_real_sequence(tmp_path, fps=25)
    assert e.value.path == tmp_path / "start_pose.json" and "4 of the 4 cameras" in str(e.value)


def test_start_pose_checks_the_root_against_most_cameras(tmp_path, stick):
    rig = stick.rig(4, centre=CENTRE)
    x = stick.pose(shift=(*CENTRE, 0.0))
    masks = stick.masks(rig, x)
    # two cameras of four see the body elsewhere (a wrong mask, an occlusion): still accepted
    moved = torch.roll(masks, 50, dims=-1)  # the body 50 px to the right
    half = masks.clone()
    half[[1, 3]] = moved[[1, 3]]
    stick.write(tmp_path / "half", frames=1, rig=rig, pose=x, masks=half[None])
    load_real_sequence(tmp_path / "half", fps=25)
    # three of four: an error that names the cameras where the root is off
    most = masks.clone()
    most[[0, 1, 3]] = moved[[0, 1, 3]]
    stick.write(tmp_path / "most", frames=1, rig=rig, pose=x, masks=most[None])
    with pytest.raises(FormatError) as e:
        load_real_sequence(tmp_path / "most", fps=25)
    msg = str(e.value)
    assert "3 of the 4 cameras" in msg and "cam0 (" in msg and "cam2 (" not in msg
    # a start pose of another world frame (y up instead of z up) is off everywhere
    G = torch.eye(4, dtype=torch.float64)
    G[:3, :3] = torch.tensor([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]], dtype=torch.float64)
    from posenet_hybrid.geometry import se3

    x_y_up = x.clone()
    x_y_up[:6] = se3.log(G @ se3.exp(x[:6]))
    stick.write(tmp_path / "frame", frames=1, rig=rig, pose=x_y_up, mask_pose=x)
    with pytest.raises(FormatError, match="does not match the frame-0 silhouettes of 4 of the 4"):
        load_real_sequence(tmp_path / "frame", fps=25)


def test_root_may_lie_a_few_pixels_off_the_foreground(tmp_path, stick):
    rig = stick.rig(4, centre=CENTRE)
    x = stick.pose(shift=(*CENTRE, 0.0))
    tol = root_tolerance_px(stick.W, stick.H)
    assert tol == 3.0 and root_tolerance_px(1920, 1080) == pytest.approx(22.03, abs=0.01)
    root = KinematicChain(thesis31(), torch.float64).joint_positions(x[None])[0, 0]
    uv = rig.double().project_with_depth(root[None])[0][:, 0].numpy()  # (C, 2)
    for gap, ok in ((2, True), (6, False)):
        m = torch.zeros(4, stick.H, stick.W, dtype=torch.bool)
        for c in range(4):  # a block whose left edge lies `gap` pixels right of the root
            u0 = int(math.floor(uv[c, 0])) + gap
            m[c, 20:100, u0:u0 + 20] = True
        d = tmp_path / f"gap{gap}"
        stick.write(d, frames=1, rig=rig, pose=x, masks=m[None])
        if ok:
            load_real_sequence(d, fps=25)
        else:
            with pytest.raises(FormatError, match="px from the foreground"):
                load_real_sequence(d, fps=25)


# --------------------------------------------------------------------------- masks
def test_a_camera_without_foreground_in_any_frame(tmp_path, stick):
    rig, x, masks = stick.write(tmp_path / "ok", frames=3)
    m = masks.clone()
    m[1, 2] = False  # empty in one frame only: the person may leave a view
    stick.write(tmp_path / "one", frames=3, masks=m)
    load_real_sequence(tmp_path / "one", fps=25)
    m[:, 2] = False
    stick.write(tmp_path / "all", frames=3, masks=m)
    with pytest.raises(FormatError) as e:
        load_real_sequence(tmp_path / "all", fps=25)
    assert e.value.path == tmp_path / "all" / "silhouettes" / "cam2"
    assert "camera 'cam2'" in str(e.value) and "every frame (frames 0-2)" in str(e.value)


def test_an_all_foreground_mask(tmp_path, stick):
    rig, x, masks = stick.write(tmp_path / "ok", frames=4)
    m = masks.clone()
    m[1:3, 3] = True
    stick.write(tmp_path / "full", frames=4, masks=m)
    with pytest.raises(FormatError) as e:
        load_real_sequence(tmp_path / "full", fps=25)
    assert e.value.path == tmp_path / "full" / "silhouettes" / "cam3"
    assert "camera 'cam3'" in str(e.value) and "frame(s) 1-2" in str(e.value)


def test_frame_ranges():
    assert frame_ranges([0, 1, 2, 5, 7, 8]) == "0-2, 5, 7-8"
    assert frame_ranges([3]) == "3" and frame_ranges([]) == ""


# --------------------------------------------------------------------------- camera placement
def _with_camera(rig: CameraRig, c: int, eye, target) -> CameraRig:
    """``rig`` with camera ``c`` moved to ``eye``, looking at ``target``."""
    r = rig.double()
    Rs, ts = list(r.R), list(r.t)
    R, t = look_at(eye, target)
    Rs[c], ts[c] = R.double(), t.double()
    return CameraRig.from_cameras([PinholeCamera(r.K[i], Rs[i], ts[i], rig.widths[i], rig.heights[i])
                                   for i in range(len(rig))])


def test_a_camera_at_the_root_is_an_error(tmp_path, stick):
    rig = stick.rig(5)
    x = stick.pose()
    masks = stick.masks(rig, x)
    bad = _with_camera(rig, 4, (0.1, 0.15, 0.95), (3.0, 0.0, 0.95))  # 0.18 m from the root
    masks[4] = False
    masks[4, 50:70, 70:90] = True
    stick.write(tmp_path, frames=1, rig=bad, pose=x, masks=masks[None])
    with pytest.raises(FormatError) as e:
        load_real_sequence(tmp_path, fps=25)
    assert e.value.path == tmp_path / "cameras.json"
    assert "camera 'cam4'" in str(e.value) and "0.180 m from the start pose's root" in str(e.value)


def test_a_camera_inside_the_visual_hull_is_an_error(tmp_path, stick):
    rig = stick.rig(5)
    x = stick.pose()
    masks = stick.masks(rig, x)
    head = KinematicChain(thesis31(), torch.float64).joint_positions(x[None])[0, 4]  # 0.6 m above the root
    bad = _with_camera(rig, 4, tuple(head.tolist()), (3.0, 0.0, 0.95))
    masks[4] = False
    masks[4, 50:70, 70:90] = True
    stick.write(tmp_path, frames=1, rig=bad, pose=x, masks=masks[None])
    with pytest.raises(FormatError) as e:
        load_real_sequence(tmp_path, fps=25)
    msg = str(e.value)
    assert "camera 'cam4'" in msg and "visual hull" in msg and "cam0, cam1, cam2, cam3" in msg
    # without a start pose the visual hull is still checked
    (tmp_path / "start_pose.json").unlink()
    from posenet_hybrid.data.real_checks import check_camera_placement

    seq_masks = masks.clone()
    with pytest.raises(FormatError, match="visual hull"):
        check_camera_placement(bad, [f"cam{i}" for i in range(5)], seq_masks, None, tmp_path)
    check_camera_placement(rig, [f"cam{i}" for i in range(5)], stick.masks(rig, x), None, tmp_path)


# --------------------------------------------------------------------------- one frame
def test_a_one_frame_recording_is_a_still_image(tmp_path, stick):
    rig, x, masks = stick.write(tmp_path, frames=1)
    seq = load_real_sequence(tmp_path, fps=25)
    assert seq.n_frames == 1 and seq.silhouettes.shape == (1, 4, stick.H, stick.W)
    assert seq.meta["frames"] == 1 and seq.fps == 25.0
    res = make_tracker("lht", seq, {"per_camera": 20, "samples": 300}).track(seq, progress=False)
    assert res.poses.shape == (1, 31) and torch.equal(res.poses[0], seq.start_pose)
    assert math.isnan(res.fps)  # nothing was tracked: no speed
    # what `posenet-hybrid track` prints after "1 frame"
    assert frames_note(res.poses.shape[0], res.fps) == "(the start pose only)"
    assert frames_note(1, math.nan, {"body": "given", "start": "given"}) == "(the start pose only)"
    assert frames_note(1, math.nan, {"body": "given", "start": "search"}) == \
        "(a still image: frame 0 fitted)"
    assert frames_note(1, math.nan, {"body": "fit", "start": "refine"}) == \
        "(a still image: frame 0 fitted)"
    assert frames_note(1, math.nan, {"body": "fit", "start": "given"}) == \
        "(a still image: the body fitted, the start pose as given)"
    assert frames_note(12, 3.14159) == "at 3.14 fps"
