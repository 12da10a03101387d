"""Pre-processing and crop geometry pinned against values worked out by hand for small images."""

from __future__ import annotations

import numpy as np
import pytest

from runtime.errors import ConfigError, FrameError
from runtime.geometry.crop import CropGeometry
from runtime.perception.preprocess import clip_pixel_values, fastsam_input, resize_and_crop

MEAN = (0.48145466, 0.4578275, 0.40821073)
STD = (0.26862954, 0.26130258, 0.27577711)


def test_clip_normalisation_by_hand() -> None:
    """Pixel (R,G,B) = (255, 0, 51): (1 - .48145466)/.26862954 = 1.93034, (0 - .4578275)/.26130258 = -1.75209,
    (0.2 - .40821073)/.27577711 = -0.75500; channel order stays R, G, B."""
    img = np.zeros((2, 2, 3), np.uint8)
    img[0, 1] = (255, 0, 51)
    x = clip_pixel_values(img)
    assert x.shape == (1, 3, 2, 2) and x.dtype == np.float32
    np.testing.assert_allclose(x[0, :, 0, 1], [1.93034, -1.75209, -0.75500], atol=1e-5)
    np.testing.assert_allclose(x[0, :, 0, 0], [-m / s for m, s in zip(MEAN, STD)], atol=1e-6)


def test_centre_crop_of_a_wide_image() -> None:
    """2x4 image, crop 2: no resize (short side already 2), left = (4-2)//2 = 1, so columns 1 and 2 remain."""
    img = np.zeros((2, 4, 3), np.uint8)
    img[:, :, 0] = [[10, 20, 30, 40], [50, 60, 70, 80]]
    crop = resize_and_crop(img, crop_size=2)
    np.testing.assert_array_equal(crop[:, :, 0], [[20, 30], [60, 70]])


def test_resize_keeps_a_constant_image_and_crops_the_centre() -> None:
    """640x480 -> 448x336 -> crop columns 56..391; a constant image stays constant under bicubic resizing, and a
    stripe at full columns 0..79 (resized 0..56) is cut off entirely."""
    img = np.full((480, 640, 3), 90, np.uint8)
    img[:, :80] = 250
    crop = resize_and_crop(img)
    assert crop.shape == (336, 336, 3)
    assert (crop[:, 8:-8] == 90).all()


def test_geometry_640x480() -> None:
    g = CropGeometry.for_image(640, 480)
    assert g.resized_size == (448, 336) and g.offset_xy == (56, 0) and g.cell_px == 14
    # full pixel centre (80.5, 0.5) -> resized (56.35, 0.35) -> crop (0.35, 0.35): cell (0, 0)
    r, c = g.full_pixel_to_cell(np.array([80, 79, 559, 560]), np.array([0, 0, 479, 479]))
    np.testing.assert_array_equal(r, [0, -1, 23, -1])
    np.testing.assert_array_equal(c, [0, -1, 23, -1])
    # cell (0,0) centre: crop (7,7) -> resized (63,7) -> full (90, 10)
    np.testing.assert_allclose(g.cell_centres_full()[0, 0], [90.0, 10.0])
    np.testing.assert_allclose(g.cell_centres_full()[23, 23], [(329 + 56) / 0.7, 329 / 0.7])
    u, v = g.crop_to_full(*g.full_to_crop(np.array(123.4), np.array(321.0)))
    np.testing.assert_allclose([u, v], [123.4, 321.0])


def test_intrinsics_of_crop_and_grid() -> None:
    """K fx=fy=600, cx=319.5, cy=239.5 (centred). Crop: f 420, centre (319.5+.5)*.7-.5-56 = 167.5 (= 336/2 - .5).
    Grid: f 30, centre (167.5+.5)/14-.5 = 11.5 (= 24/2 - .5)."""
    K = np.array([[600.0, 0, 319.5], [0, 600.0, 239.5], [0, 0, 1]])
    g = CropGeometry.for_image(640, 480)
    np.testing.assert_allclose(g.crop_K(K), [[420, 0, 167.5], [0, 420, 167.5], [0, 0, 1]])
    np.testing.assert_allclose(g.grid_K(K), [[30, 0, 11.5], [0, 30, 11.5], [0, 0, 1]])


def test_fastsam_letterbox_pads_and_swaps_channels() -> None:
    """2x4 RGB into S=4: gain 1, no resize, one row of 114 above and below; reference (bgr) swaps to B,G,R."""
    img = np.zeros((2, 4, 3), np.uint8)
    img[..., 0], img[..., 1], img[..., 2] = 255, 51, 0
    x_bgr, lb = fastsam_input(img, size=4, bgr=True)
    assert (lb.gain, lb.pad_x, lb.pad_y) == (1.0, 0, 1)
    np.testing.assert_allclose(x_bgr[0, :, 0, 0], [114 / 255] * 3, atol=1e-7)
    np.testing.assert_allclose(x_bgr[0, :, 3, 2], [114 / 255] * 3, atol=1e-7)
    np.testing.assert_allclose(x_bgr[0, :, 1, 0], [0.0, 0.2, 1.0], atol=1e-7)
    x_rgb, _ = fastsam_input(img, size=4, bgr=False)
    np.testing.assert_allclose(x_rgb[0, :, 2, 3], [1.0, 0.2, 0.0], atol=1e-7)


def test_fastsam_upscale_is_bilinear() -> None:
    """1x2 row (0, 200) into S=4: gain 2 -> 4x2 image, bilinear gives 0, 50, 150, 200; 1 pad row each side."""
    img = np.zeros((1, 2, 3), np.uint8)
    img[0, 1] = 200
    x, lb = fastsam_input(img, size=4, bgr=False)
    assert (lb.gain, lb.pad_x, lb.pad_y) == (2.0, 0, 1)
    np.testing.assert_allclose(x[0, 0, 1] * 255, [0, 50, 150, 200], atol=1e-4)
    np.testing.assert_allclose(x[0, 0, 0] * 255, [114] * 4, atol=1e-4)


def test_bad_input_is_refused() -> None:
    with pytest.raises(FrameError, match="uint8 HxWx3"):
        clip_pixel_values(np.zeros((4, 4, 3), np.float32))
    with pytest.raises(FrameError, match="uint8 HxWx3"):
        resize_and_crop(np.zeros((4, 4), np.uint8))
    with pytest.raises(ConfigError, match="multiple of grid"):
        CropGeometry.for_image(640, 480, crop_size=330)
    with pytest.raises(FrameError, match="was made for 640x480"):
        resize_and_crop(np.zeros((10, 10, 3), np.uint8), CropGeometry.for_image(640, 480))


def test_clip_lookup_is_bit_identical_to_the_formula() -> None:
    """Every uint8 level in every channel normalises to exactly the float32 of (v/255 - mean)/std, as the model's
    own pre-processing computes it per pixel."""
    levels = np.arange(256, dtype=np.uint8)
    img = np.stack(np.meshgrid(levels, levels[::-1], indexing="ij"), axis=-1)  # 256x256x2: every level, twice
    img = np.concatenate([img, img[..., :1][:, ::-1]], axis=-1)
    want = (img.astype(np.float32) / np.float32(255.0) - np.float32(MEAN)) / np.float32(STD)
    got = clip_pixel_values(np.ascontiguousarray(img))
    np.testing.assert_array_equal(got[0], want.transpose(2, 0, 1))
