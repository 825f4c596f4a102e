"""Masks as users have them (posenet_hybrid.data.real_frames): every format OpenCV reads, one format
per camera folder, and the optional clean-up (speckles, holes) against a hand-made mask."""

import json

import cv2
import numpy as np
import pytest
import torch

from posenet_hybrid.data.real import load_real_sequence
from posenet_hybrid.data.real_cameras import read_cameras_json, write_opencv_calibration
from posenet_hybrid.data.real_frames import (
    MASK_FORMATS,
    MaskCleanup,
    clean_supplied_mask,
    read_masks,
)
from posenet_hybrid.errors import ConfigError, FormatError

K = np.array([[60.0, 0.0, 31.5], [0.0, 60.0, 23.5], [0.0, 0.0, 1.0]])


def one_camera(d, w=64, h=48):
    (d / "cameras.json").write_text(json.dumps([{"name": "a", "K": K.tolist(), "R": np.eye(3).tolist(),
                                                 "t": [0.0, 0.0, 3.0], "width": w, "height": h}]))
    return read_cameras_json(d / "cameras.json")


def blob_mask(h=48, w=64):
    """A filled ellipse with a diagonal bar: curved and straight edges at every angle."""
    m = np.zeros((h, w), np.uint8)
    cv2.ellipse(m, (30, 24), (18, 12), 20, 0, 360, 255, -1)
    cv2.line(m, (5, 40), (55, 8), 255, 5)
    return m


@pytest.mark.parametrize("ext", [".png", ".bmp", ".tif", ".tiff", ".PNG", ".BMP"])
def test_lossless_formats_read_exactly(tmp_path, ext):
    calib = one_camera(tmp_path)
    m = blob_mask()
    (tmp_path / "sil" / "a").mkdir(parents=True)
    for t in range(2):
        assert cv2.imwrite(str(tmp_path / "sil" / "a" / f"{t}{ext}"), m if t == 0 else 255 - m)
    got = read_masks(tmp_path / "sil", calib).numpy()
    assert got.shape == (2, 1, 48, 64)
    np.testing.assert_array_equal(got[0, 0], m >= 128)
    np.testing.assert_array_equal(got[1, 0], m < 128)


@pytest.mark.parametrize("ext", [".jpg", ".jpeg"])
@pytest.mark.parametrize("quality", [95, 60])
def test_jpeg_masks_are_thresholded_at_128_and_differ_only_at_edges(tmp_path, ext, quality):
    calib = one_camera(tmp_path)
    m = blob_mask()
    (tmp_path / "sil" / "a").mkdir(parents=True)
    cv2.imwrite(str(tmp_path / "sil" / "a" / f"0{ext}"), m, [cv2.IMWRITE_JPEG_QUALITY, quality])
    got = read_masks(tmp_path / "sil", calib)[0, 0].numpy()
    decoded = cv2.imread(str(tmp_path / "sil" / "a" / f"0{ext}"), cv2.IMREAD_GRAYSCALE)
    np.testing.assert_array_equal(got, decoded >= 128)  # the threshold of the other formats
    wrong = got != (m >= 128)
    # lossy: a few pixels flip, all of them next to an edge of the true mask
    edge = cv2.dilate(cv2.morphologyEx(m, cv2.MORPH_GRADIENT, np.ones((3, 3), np.uint8)),
                      np.ones((3, 3), np.uint8)) > 0
    assert wrong.sum() <= 0.02 * m.size and not (wrong & ~edge).any()


def test_sixteen_bit_float_and_colour_tiff(tmp_path):
    calib = one_camera(tmp_path)
    m = blob_mask() >= 128
    folders = {"u16": (m * 65535).astype(np.uint16), "f32": m.astype(np.float32),
               "rgb": np.repeat((m * 255).astype(np.uint8)[..., None], 3, -1)}
    for name, img in folders.items():
        d = tmp_path / name / "a"
        d.mkdir(parents=True)
        assert cv2.imwrite(str(d / "0.tif"), img)
        np.testing.assert_array_equal(read_masks(tmp_path / name, calib)[0, 0].numpy(), m)
    # a float mask outside [0, 1] is no mask
    d = tmp_path / "f255" / "a"
    d.mkdir(parents=True)
    cv2.imwrite(str(d / "0.tif"), m.astype(np.float32) * 255)
    with pytest.raises(FormatError, match=r"floating-point mask must hold values in \[0, 1\]") as e:
        read_masks(tmp_path / "f255", calib)
    assert e.value.path == d / "0.tif"


def test_mixed_extensions_are_an_error_naming_the_folder(tmp_path):
    calib = one_camera(tmp_path)
    d = tmp_path / "sil" / "a"
    d.mkdir(parents=True)
    cv2.imwrite(str(d / "0.png"), blob_mask())
    cv2.imwrite(str(d / "1.jpg"), blob_mask())
    with pytest.raises(FormatError, match=r"several formats: \.jpg \(1\.jpg\), \.png \(0\.png\)") as e:
        read_masks(tmp_path / "sil", calib)
    assert e.value.path == d
    # .jpg/.jpeg and .tif/.tiff (and upper case) are one format each
    (d / "0.png").unlink()
    cv2.imwrite(str(d / "2.JPEG"), blob_mask())
    assert read_masks(tmp_path / "sil", calib).shape[0] == 2
    assert set(MASK_FORMATS) == {".png", ".bmp", ".jpg", ".jpeg", ".tif", ".tiff"}


def test_recording_with_bmp_masks_and_opencv_files_without_image_size(tmp_path, stick):
    rig, x, masks = stick.write(tmp_path / "rec", frames=2)
    ref = load_real_sequence(tmp_path / "rec", fps=25)
    # the same recording with BMP masks and a calibration/ folder whose files lack the size
    d = tmp_path / "bmp"
    stick.write(d, frames=2)
    (d / "cameras.json").unlink()
    write_opencv_calibration(d / "calibration", rig, [f"cam{i}" for i in range(len(rig))])
    for f in (d / "calibration").iterdir():
        text = f.read_text()
        f.write_text("\n".join(line for line in text.splitlines()
                               if not line.startswith(("image_width", "image_height"))) + "\n")
    for p in sorted((d / "silhouettes").rglob("*.png")):
        cv2.imwrite(str(p.with_suffix(".bmp")), cv2.imread(str(p), cv2.IMREAD_UNCHANGED))
        p.unlink()
    seq = load_real_sequence(d, fps=25)
    assert torch.equal(seq.silhouettes, ref.silhouettes)
    assert seq.cameras.widths == ref.cameras.widths and seq.cameras.heights == ref.cameras.heights


# --------------------------------------------------------------------------- clean-up
def hand_made():
    """``(dirty, clean)`` 60x80 masks: a body with speckles and holes of known sizes."""
    clean = np.zeros((60, 80), bool)
    clean[10:50, 20:45] = True                  # the body, 40x25
    clean[30:32, 45:60] = True                  # an arm: part of the body
    clean[50, 45] = True                        # a pixel touching the body diagonally: body
    clean[20:30, 25:35] = False                 # a 10x10 = 100 px hole: kept (too large)
    clean[0:8, 55:75] = True                    # a part touching the image border ...
    clean[0:3, 63:66] = False                   # ... with a 9 px notch at the border: kept
    clean[52:57, 5:10] = True                   # a 5x5 = 25 px blob: kept (not a speckle)
    dirty = clean.copy()
    dirty[2, 3] = True                          # speckles: 1 px,
    dirty[40:42, 60:62] = True                  # 4 px,
    dirty[52:55, 70:73] = True                  # 9 px
    dirty[12:14, 22:24] = False                 # holes: 4 px,
    dirty[40:43, 30:33] = False                 # 9 px,
    dirty[45, 40] = False                       # 1 px
    return dirty, clean


def test_clean_up_of_a_hand_made_mask():
    dirty, clean = hand_made()
    got = clean_supplied_mask(dirty, speckle_px=10, hole_px=10)
    np.testing.assert_array_equal(got, clean)
    # each part alone
    only_speckles = clean_supplied_mask(dirty, speckle_px=10, hole_px=0)
    assert not only_speckles[2, 3] and not only_speckles[40:42, 60:62].any()
    assert not only_speckles[12:14, 22:24].any()  # holes untouched
    only_holes = clean_supplied_mask(dirty, speckle_px=0, hole_px=10)
    assert only_holes[2, 3] and only_holes[12:14, 22:24].all() and not only_holes[20:30, 25:35].any()
    # thresholds are strict: a component of exactly the area stays
    assert clean_supplied_mask(dirty, speckle_px=9, hole_px=0)[52:55, 70:73].all()
    assert not clean_supplied_mask(dirty, speckle_px=0, hole_px=9)[40:43, 30:33].any()


def test_cleanup_settings_scale_with_the_image():
    assert MaskCleanup().pixels(320, 240) == (15, 15)
    assert MaskCleanup().pixels(1920, 1080) == (415, 415)
    assert MaskCleanup(speckle_area=0.0, hole_area=1e-3).pixels(100, 100) == (0, 10)
    for bad in ({"speckle_area": -0.1}, {"hole_area": 1.0}, {"speckle_area": True}):
        with pytest.raises(ConfigError, match="fraction of the image area"):
            MaskCleanup(**bad)


def test_load_real_sequence_clean_masks_is_off_by_default(tmp_path, stick):
    rig, x, masks = stick.write(tmp_path, frames=2)
    # speckles and holes of 2x2 px in camera 0, frame 1
    f = tmp_path / "silhouettes" / "cam0" / "000001.png"
    m = cv2.imread(str(f), cv2.IMREAD_GRAYSCALE)
    ys, xs = np.nonzero(m)
    m[2:4, 2:4] = 255                                              # a speckle
    cy, cx = int(np.median(ys)), int(np.median(xs))
    assert m[cy - 3:cy + 3, cx - 3:cx + 3].all()
    m[cy:cy + 2, cx:cx + 2] = 0                                    # a hole in the torso
    cv2.imwrite(str(f), m)
    raw = load_real_sequence(tmp_path, fps=25)
    assert raw.meta["clean_masks"] is False
    assert raw.silhouettes[1, 0, 2:4, 2:4].all() and not raw.silhouettes[1, 0, cy:cy + 2, cx:cx + 2].any()
    cleaned = load_real_sequence(tmp_path, fps=25, clean_masks=True)
    assert cleaned.meta["clean_masks"] is True
    # 2e-4 of 160x120 = 4 px: the 4 px speckle and hole are not below it; the defaults keep them
    assert torch.equal(cleaned.silhouettes, raw.silhouettes)
    five = 5 / (stick.W * stick.H)
    custom = load_real_sequence(tmp_path, fps=25, clean_masks=MaskCleanup(five, five)).silhouettes
    # frames 0 and 1 were the same mask before the speckle and hole: cleaned, they are again
    assert not torch.equal(raw.silhouettes[1], raw.silhouettes[0])
    assert torch.equal(custom[1], custom[0])
    assert torch.equal(custom[0], masks[0]) or (custom[0] ^ masks[0]).sum() < 10  # little else
    with pytest.raises(ConfigError, match="clean_masks must be a bool or a MaskCleanup"):
        load_real_sequence(tmp_path, fps=25, clean_masks="yes")
