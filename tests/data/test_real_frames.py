"""Frames of a user's recording (posenet_hybrid.data.real_frames): mask and image folders, the mask
threshold at every PNG depth, undistortion against cv2.projectPoints, RGB order, background
subtraction against a numpy per-pixel Gaussian, the clean-up, and bad folders/files."""

import json

import cv2
import numpy as np
import pytest
import torch

from posenet_hybrid.data.real_cameras import CameraCalibration, read_cameras_json
from posenet_hybrid.data.real_frames import (
    IMAGE_EXT,
    MASK_EXT,
    BackgroundSettings,
    frame_size,
    image_stack,
    list_frames,
    read_masks,
    read_silhouettes,
    subtract_background,
    write_masks,
)
from posenet_hybrid.errors import FormatError

W, H = 64, 48
K = np.array([[60.0, 0.0, 31.5], [0.0, 60.0, 23.5], [0.0, 0.0, 1.0]])


def calibration(d, names=("a", "b"), dist=None, sizes=None) -> CameraCalibration:
    """cameras.json in ``d`` for cameras ``names`` (all W x H unless ``sizes``), read back."""
    cams = []
    for i, n in enumerate(names):
        w, h = (sizes or {}).get(n, (W, H))
        e = {"name": n, "K": K.tolist(), "R": np.eye(3).tolist(), "t": [0.0, 0.0, 3.0 + i],
             "width": w, "height": h}
        if dist is not None and dist[i] is not None:
            e["dist"] = list(dist[i])
        cams.append(e)
    (d / "cameras.json").write_text(json.dumps(cams))
    return read_cameras_json(d / "cameras.json")


def random_masks(T, C, seed):
    g = np.random.default_rng(seed)
    return torch.from_numpy(g.random((T, C, H, W)) < 0.4)


# --------------------------------------------------------------------------- listing frames
def test_list_frames_natural_order_and_extensions(tmp_path):
    d = tmp_path / "cam"
    d.mkdir()
    for n in ("10.png", "2.png", "1.PNG", "frame_3.jpg", "notes.txt", "0.bmp"):
        (d / n).write_bytes(b"x")
    (d / "9.png").mkdir()  # a folder named like a frame is not a frame
    assert [p.name for p in list_frames(d, MASK_EXT)] == ["1.PNG", "2.png", "10.png"]
    assert [p.name for p in list_frames(d, IMAGE_EXT)] == ["1.PNG", "2.png", "10.png", "frame_3.jpg"]
    with pytest.raises(FormatError, match="missing frame folder") as e:
        list_frames(tmp_path / "nope", MASK_EXT)
    assert e.value.path == tmp_path / "nope"
    (tmp_path / "empty").mkdir()
    with pytest.raises(FormatError, match=r"holds no frames \(\*\.png\)"):
        list_frames(tmp_path / "empty", MASK_EXT)


def test_frame_size(tmp_path):
    cv2.imwrite(str(tmp_path / "f.png"), np.zeros((17, 29, 3), np.uint8))
    assert frame_size(tmp_path / "f.png") == (29, 17)
    (tmp_path / "bad.png").write_bytes(b"not a png")
    with pytest.raises(FormatError, match="unreadable image file") as e:
        frame_size(tmp_path / "bad.png")
    assert e.value.path == tmp_path / "bad.png"


# --------------------------------------------------------------------------- masks
def test_write_masks_then_read_masks_round_trip(tmp_path):
    calib = calibration(tmp_path)
    m = random_masks(3, 2, 0)
    write_masks(tmp_path / "sil", m, calib.names)
    files = sorted(p.name for p in (tmp_path / "sil" / "b").iterdir())
    assert files == ["000000.png", "000001.png", "000002.png"]
    raw = cv2.imread(str(tmp_path / "sil" / "a" / "000001.png"), cv2.IMREAD_UNCHANGED)
    assert raw.dtype == np.uint8 and raw.ndim == 2 and set(np.unique(raw)) <= {0, 255}
    np.testing.assert_array_equal(raw == 255, m[1, 0].numpy())
    got = read_masks(tmp_path / "sil", calib)
    assert got.dtype == torch.bool and got.shape == (3, 2, H, W) and torch.equal(got, m)


@pytest.mark.parametrize("depth", ["8", "16", "rgb"])
def test_mask_threshold_is_grey_128_at_any_depth(tmp_path, depth):
    calib = calibration(tmp_path, names=("a",))
    grey = np.zeros((H, W), np.float64)
    grey[:, :16] = 127 / 255
    grey[:, 16:32] = 128.5 / 255  # clearly at or above 128 of 255 at every depth
    grey[:, 32:48] = 1.0
    (tmp_path / "sil" / "a").mkdir(parents=True)
    if depth == "8":
        img = np.round(grey * 255).astype(np.uint8)
    elif depth == "16":
        img = np.round(grey * 65535).astype(np.uint16)
    else:
        img = np.repeat(np.round(grey * 255).astype(np.uint8)[..., None], 3, -1)
    cv2.imwrite(str(tmp_path / "sil" / "a" / "0.png"), img)
    got = read_masks(tmp_path / "sil", calib)[0, 0].numpy()
    want = np.zeros((H, W), bool)
    want[:, 16:48] = True
    np.testing.assert_array_equal(got, want)


def test_distorted_masks_are_resampled_where_opencv_distorts_each_ray(tmp_path):
    dist = [-0.3, 0.08, 0.002, -0.001, 0.0]
    calib = calibration(tmp_path, names=("a",), dist=[dist])
    assert calib.distorted
    # a raw mask of 8x8-pixel checker blocks
    v, u = np.mgrid[0:H, 0:W]
    raw = ((u // 8 + v // 8) % 2).astype(bool)
    write_masks(tmp_path / "sil", torch.from_numpy(raw)[None, None], ["a"])
    got = read_masks(tmp_path / "sil", calib)[0, 0].numpy()
    # reference: where OpenCV's distortion model puts the ray of each undistorted pixel
    uv = np.stack([u.ravel(), v.ravel()], 1).astype(np.float64)
    rays = np.c_[(uv - K[:2, 2]) / [K[0, 0], K[1, 1]], np.ones(len(uv))]
    src, _ = cv2.projectPoints(rays, np.zeros(3), np.zeros(3), K, np.asarray(dist))
    su, sv = src[:, 0, 0].reshape(H, W), src[:, 0, 1].reshape(H, W)
    inside = (su > -0.5) & (su < W - 0.5) & (sv > -0.5) & (sv < H - 0.5)
    # away from the block edges, nearest-neighbour sampling is unambiguous
    clear = inside & (np.abs((su + 0.5) % 8 - 4) < 3.4) & (np.abs((sv + 0.5) % 8 - 4) < 3.4)
    ru, rv = np.clip(np.round(su).astype(int), 0, W - 1), np.clip(np.round(sv).astype(int), 0, H - 1)
    assert clear.sum() > 0.5 * H * W
    np.testing.assert_array_equal(got[clear], raw[rv, ru][clear])
    assert not got[~inside].any()  # outside the raw frame: background
    assert (got != raw).mean() > 0.05  # the distortion changed the mask


MASK_CASES = {
    "missing camera": (lambda d: __import__("shutil").rmtree(d / "sil" / "b"), "b", "missing frame folder"),
    "count": (lambda d: (d / "sil" / "a" / "000001.png").unlink(), "sil",
              "cameras have different numbers of frames (a: 1, b: 2)"),
    "size": (lambda d: cv2.imwrite(str(d / "sil" / "b" / "000001.png"), np.zeros((10, 12), np.uint8)),
             "000001.png", f"mask must be {W}x{H} pixels like its camera's calibration, got 12x10"),
    "garbage": (lambda d: (d / "sil" / "a" / "000000.png").write_bytes(b"\x89PNG broken"), "000000.png",
                "unreadable image file"),
}


@pytest.mark.parametrize("case", sorted(MASK_CASES))
def test_bad_mask_folders_name_the_file(tmp_path, case):
    calib = calibration(tmp_path)
    write_masks(tmp_path / "sil", random_masks(2, 2, 1), calib.names)
    edit, name, fragment = MASK_CASES[case]
    edit(tmp_path)
    with pytest.raises(FormatError) as e:
        read_masks(tmp_path / "sil", calib)
    assert e.value.path.name == name and fragment in str(e.value)


def test_cameras_of_different_sizes_are_refused(tmp_path):
    calib = calibration(tmp_path, sizes={"b": (W * 2, H * 2)})
    with pytest.raises(FormatError, match="all cameras must have the same image size") as e:
        read_masks(tmp_path / "sil", calib)
    assert e.value.path == tmp_path / "cameras.json"


def test_camera_names_cannot_leave_the_folder(tmp_path):
    calib = calibration(tmp_path, names=("a",))
    calib = CameraCalibration(("..",), calib.rig, calib.dist, calib.source)  # bypassing the reader
    (tmp_path / "sil").mkdir()
    with pytest.raises(FormatError):
        read_masks(tmp_path / "sil", calib)


# --------------------------------------------------------------------------- images
def test_image_stack_is_lazy_rgb_and_checks_on_read(tmp_path):
    calib = calibration(tmp_path)
    g = np.random.default_rng(2)
    rgb = g.integers(0, 256, (2, 2, H, W, 3), dtype=np.uint8)  # (T, C, H, W, 3)
    for c, n in enumerate(calib.names):
        (tmp_path / "img" / n).mkdir(parents=True)
        for t in range(2):
            cv2.imwrite(str(tmp_path / "img" / n / f"{t}.png"), rgb[t, c][..., ::-1])  # OpenCV: BGR
    st = image_stack(tmp_path / "img", calib)
    assert st.shape == (2, 2, H, W) and len(st) == 2
    f = st[1]
    assert f.dtype == np.uint8 and f.shape == (2, H, W, 3)
    np.testing.assert_array_equal(f, rgb[1])
    cv2.imwrite(str(tmp_path / "img" / "b" / "0.png"), np.zeros((5, 5, 3), np.uint8))
    np.testing.assert_array_equal(st[1], rgb[1])  # frame 1 still fine
    with pytest.raises(FormatError, match="image must be 64x48") as e:
        st[0]
    assert e.value.path == tmp_path / "img" / "b" / "0.png"
    (tmp_path / "img" / "a" / "1.png").unlink()
    with pytest.raises(FormatError, match="unreadable image file"):
        st[1]


def test_distorted_images_are_undistorted_bilinearly(tmp_path):
    dist = [0.2, 0.0, 0.0, 0.0, 0.0]
    calib = calibration(tmp_path, names=("a",), dist=[dist])
    v, u = np.mgrid[0:H, 0:W]
    ramp = np.stack([u * 3, v * 4, np.full_like(u, 100)], -1).astype(np.uint8)  # linear in u and v
    (tmp_path / "img" / "a").mkdir(parents=True)
    cv2.imwrite(str(tmp_path / "img" / "a" / "0.png"), ramp[..., ::-1])
    got = image_stack(tmp_path / "img", calib)[0][0].astype(np.float64)
    uv = np.stack([u.ravel(), v.ravel()], 1).astype(np.float64)
    rays = np.c_[(uv - K[:2, 2]) / [K[0, 0], K[1, 1]], np.ones(len(uv))]
    src, _ = cv2.projectPoints(rays, np.zeros(3), np.zeros(3), K, np.asarray(dist))
    su, sv = src[:, 0, 0].reshape(H, W), src[:, 0, 1].reshape(H, W)
    inside = (su >= 0) & (su <= W - 1) & (sv >= 0) & (sv <= H - 1)
    assert inside.mean() > 0.6
    # bilinear sampling of a linear ramp gives the ramp at the source position (uint8 rounding, float32 maps)
    np.testing.assert_allclose(got[..., 0][inside], 3 * su[inside], atol=1.0)
    np.testing.assert_allclose(got[..., 1][inside], 4 * sv[inside], atol=1.0)
    assert np.abs(got[..., 0][inside] - 3 * u[inside]).max() > 3  # it was resampled


# --------------------------------------------------------------------------- background subtraction
def test_several_background_frames_give_each_pixel_its_own_gaussian():
    g = np.random.default_rng(4)
    N, T = 6, 3
    mean = g.uniform(40, 200, (H, W, 3))
    noise = g.uniform(0.5, 12.0, (H, W, 1))  # per-pixel noise level
    bg = np.clip(mean + noise * g.standard_normal((N, H, W, 3)), 0, 255).round().astype(np.uint8)
    frames = np.clip(mean + 3 * noise * g.standard_normal((T, H, W, 3)), 0, 255).round().astype(np.uint8)
    s = BackgroundSettings(threshold_sigma=3.0, std=0.01, kernel_size=1, min_area=0)
    got = subtract_background(frames, bg, s).numpy()
    assert got.shape == (T, H, W) and got.dtype == bool
    b = bg / 255.0
    mu, var = b.mean(0), np.maximum(b.var(0, ddof=1), 0.01 ** 2)
    d = np.sqrt((((frames / 255.0 - mu) ** 2) / var).sum(-1))
    clear = np.abs(d - 3.0) > 1e-4
    np.testing.assert_array_equal(got[clear], (d > 3.0)[clear])
    assert 0.05 < got.mean() < 0.95  # both outcomes occur


def test_single_background_is_the_colour_distance_and_shadows_can_be_dropped():
    bg = np.full((1, H, W, 3), 160, np.uint8)
    f = bg.copy()
    f[0, 10:30, 10:30] = (200, 40, 40)  # a red patch: foreground
    f[0, 30:45, 40:60] = 96  # the background colour at 60 % brightness: a shadow
    s = BackgroundSettings(threshold_sigma=3.0, std=0.04, kernel_size=1, min_area=0)
    plain = subtract_background(f, bg, s).numpy()[0]
    assert plain[10:30, 10:30].all() and plain[30:45, 40:60].all() and plain.sum() == 400 + 300
    s.suppress_shadows = True
    noshadow = subtract_background(f, bg, s).numpy()[0]
    assert noshadow[10:30, 10:30].all() and not noshadow[30:45, 40:60].any()


def test_clean_up_drops_small_components_and_specks():
    bg = np.zeros((1, H, W, 3), np.uint8)
    f = bg.copy()
    f[0, 5:25, 5:25] = 255  # 400 pixels
    f[0, 35:40, 40:46] = 255  # 30 pixels: below min_area
    f[0, 2, 60] = 255  # an isolated speck: removed by the opening
    s = BackgroundSettings(kernel_size=1, min_area=50)
    m = subtract_background(f, bg, s).numpy()[0]
    assert m[5:25, 5:25].all() and not m[35:40, 40:46].any() and not m[2, 60] and m.sum() == 400
    s = BackgroundSettings(kernel_size=3, min_area=0)
    m = subtract_background(f, bg, s).numpy()[0]
    assert not m[2, 60] and m[35:40, 40:46].any() and m[10:20, 10:20].all()


# --------------------------------------------------------------------------- read_silhouettes
def _write_images(d, calib, frames):
    for c, n in enumerate(calib.names):
        (d / "images" / n).mkdir(parents=True, exist_ok=True)
        for t in range(frames.shape[0]):
            cv2.imwrite(str(d / "images" / n / f"{t:06d}.png"), frames[t, c][..., ::-1])


def _scene(T=2, C=2):
    bg = np.full((C, H, W, 3), 90, np.uint8)
    frames = np.repeat(bg[None], T, 0).copy()
    truth = np.zeros((T, C, H, W), bool)
    for t in range(T):
        for c in range(C):
            r = slice(8 + 4 * t, 30 + 4 * t)
            frames[t, c, r, 10 + 5 * c:40 + 5 * c] = (230, 200, 20)
            truth[t, c, r, 10 + 5 * c:40 + 5 * c] = True
    return bg, frames, truth


def test_read_silhouettes_by_background_subtraction_and_by_masks(tmp_path):
    calib = calibration(tmp_path)
    bg, frames, truth = _scene()
    _write_images(tmp_path, calib, frames)
    (tmp_path / "background").mkdir()
    cv2.imwrite(str(tmp_path / "background" / "a.png"), bg[0][..., ::-1])
    (tmp_path / "background" / "b").mkdir()  # several empty-scene frames in a folder
    for k in range(3):
        cv2.imwrite(str(tmp_path / "background" / "b" / f"{k}.jpg"), bg[1][..., ::-1])
    exact = BackgroundSettings(kernel_size=1, min_area=0)
    sil, images, how = read_silhouettes(tmp_path, calib, exact)
    assert how == "background subtraction" and images is not None and images.shape == (2, 2, H, W)
    assert sil.shape == (2, 2, H, W) and sil.dtype == torch.bool
    np.testing.assert_array_equal(sil.numpy(), truth)
    # the default clean-up (3-pixel elliptic opening) only rounds the patches' corners
    sil = read_silhouettes(tmp_path, calib)[0].numpy()
    assert not (sil & ~truth).any() and (truth & ~sil).sum() <= 4 * 4
    # given masks win; the images are kept
    masks = torch.from_numpy(~truth)
    write_masks(tmp_path / "silhouettes", masks, calib.names)
    sil, images, how = read_silhouettes(tmp_path, calib)
    assert how == "masks" and torch.equal(sil, masks) and images is not None
    np.testing.assert_array_equal(images[0], frames[0])
    # masks alone
    __import__("shutil").rmtree(tmp_path / "images")
    sil, images, how = read_silhouettes(tmp_path, calib)
    assert how == "masks" and images is None and torch.equal(sil, masks)


def test_read_silhouettes_errors(tmp_path):
    calib = calibration(tmp_path)
    with pytest.raises(FormatError, match="no silhouettes: expected silhouettes/") as e:
        read_silhouettes(tmp_path, calib)
    assert e.value.path == tmp_path
    bg, frames, truth = _scene(T=3)
    _write_images(tmp_path, calib, frames)
    with pytest.raises(FormatError, match="missing folder: background subtraction") as e:
        read_silhouettes(tmp_path, calib)
    assert e.value.path == tmp_path / "background"
    (tmp_path / "background").mkdir()
    cv2.imwrite(str(tmp_path / "background" / "a.png"), bg[0])
    with pytest.raises(FormatError, match="missing background image of camera 'b'") as e:
        read_silhouettes(tmp_path, calib)
    assert e.value.path == tmp_path / "background" / "b.png"
    cv2.imwrite(str(tmp_path / "background" / "b.png"), np.zeros((4, 4, 3), np.uint8))
    with pytest.raises(FormatError, match="background image must be 64x48"):
        read_silhouettes(tmp_path, calib)
    cv2.imwrite(str(tmp_path / "background" / "b.png"), bg[1])
    write_masks(tmp_path / "silhouettes", torch.from_numpy(truth[:2]), calib.names)
    with pytest.raises(FormatError, match="has 3 frames per camera, silhouettes/ has 2") as e:
        read_silhouettes(tmp_path, calib)
    assert e.value.path == tmp_path / "images"
