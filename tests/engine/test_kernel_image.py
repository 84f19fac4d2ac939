"""The camera image of one isolated parcel: round for the isotropic ("gaussian") deposition
kernel, a square for the box ("cic"), once pixels are finer than the kernel.

Reference: a parcel's droplets spread by an isotropic Gaussian of sigma = w / sqrt(12) (the
box's variance), lit uniformly (a top-hat sheet thicker than the kernel) and seen in the thin
limit by single scattering, image as the Gaussian projected along the line of sight: a
round 2-D Gaussian of variance sigma^2 per axis, broadened by the voxels it is deposited on
(+ h^2 / 12 per axis for voxel edge h, the variance of a uniform offset within a voxel).
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

from mitsuspray import engine as render
from mitsuspray.medium.deposit import auto_kernel
from mitsuspray.medium.size import voxel_size_for
from mitsuspray.scene import scene_from_dict

from test_render_physics import _cloud

WIDTH_MM = 1.2  # kernel width (box edge); sigma = 0.346 mm
PIXEL_MM = 0.1


def _image(kernel):
    sc = scene_from_dict({
        "name": "kernel_test",
        "sheet": {"thickness_mm": 6.0, "profile": "tophat", "height_mm": 200.0},
        "camera": {"resolution": [64, 64], "field_of_view_mm": 64 * PIXEL_MM,
                   "injector_in_frame": [0.5, 0.5], "lens": "pinhole"},
        "grid": {"n_size_bins": 1, "kernel": kernel, "smoothing_length_mm": WIDTH_MM},
        "optics": {"n_mu": 2001, "sub_diameters": 1},
        "integrator": {"spp": 16, "seed": 3, "max_scattering_order": 1}}, "kernel_test.toml")
    # one droplet in the view; a second 40 mm away (outside it) sets the parcel spacing, so
    # the voxel size is the automatic one
    cloud = _cloud(np.array([[0.0, 0.0, 0.0], [40e-3, 0.0, 0.0]]), 20e-6, 1.0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the far droplet lies outside the view on purpose
        inp = render.prepare(cloud, sc)
    img = render.render_snapshot(cloud, sc, inputs=inp).image
    return img / img.sum(), float(inp.medium.voxel[0])


def _moments(img):
    n = img.shape[0]
    y, x = (np.mgrid[0:n, 0:n] + 0.5) * PIXEL_MM
    yy, xx = y - (img * y).sum(), x - (img * x).sum()
    r, phi = np.hypot(xx, yy), np.arctan2(yy, xx)
    var = float((img * (xx**2 + yy**2)).sum() / 2)
    # four-fold anisotropy: 0 for a round blob, ~0.25 for a square
    a4 = float(abs((img * r**4 * np.cos(4 * phi)).sum()) / (img * r**4).sum())
    return var, a4


def test_gaussian_kernel_images_a_parcel_round():
    img, h = _image("gaussian")
    sigma = WIDTH_MM / math.sqrt(12.0)
    assert h == pytest.approx(sigma, rel=1e-9)  # the automatic voxel resolves the kernel
    var, a4 = _moments(img)
    assert var == pytest.approx(sigma**2 + h**2 / 12 + PIXEL_MM**2 / 12, rel=0.1)
    assert a4 < 0.08


def test_box_kernel_images_a_parcel_as_a_square():
    img, _ = _image("cic")
    _, a4 = _moments(img)
    assert a4 > 0.15


@pytest.mark.parametrize("pixel_mm, expect_mm", [(0.3, 0.387), (0.1125, 0.225), (0.08, 0.203),
                                                 (0.04, 0.16)])
def test_automatic_voxel_follows_fine_pixels_for_the_smooth_kernel(pixel_mm, expect_mm):
    # the bundled 1 ms sample's spacing (median 0.387 mm, kernel sigma 1.82 s / sqrt(12)):
    # the scene's 0.3-mm pixels keep the spacing voxel; 512 x 512 (0.1125 mm) takes 2 pixels;
    # finer pixels stop at the kernel's sigma (nothing finer to resolve), or at 4 pixels
    s = 0.387e-3
    sig = 1.82 * s / math.sqrt(12.0)
    ext = np.array([10e-3, 70e-3, 10e-3])
    h, _ = voxel_size_for(ext, s, pixel_mm * 1e-3, 8, max_voxels=10**9, memory_limit_bytes=2**40,
                          resolve_m=sig)
    assert h * 1e3 == pytest.approx(expect_mm, abs=1e-3)
    h_box, _ = voxel_size_for(ext, s, pixel_mm * 1e-3, 8, max_voxels=10**9, memory_limit_bytes=2**40)
    assert h_box * 1e3 == pytest.approx(max(min(0.387, 4 * pixel_mm), pixel_mm), abs=1e-3)


def test_auto_kernel_is_the_gaussian_where_pixels_resolve_the_box():
    # the box's faces show as a square once it spans more than two pixels; below that the box
    # costs ~4.6x fewer voxel weights per parcel and looks the same
    assert auto_kernel(np.array([0.7e-3]), 0.3e-3) == "gaussian"  # the sample at the scene's 0.3 mm
    assert auto_kernel(np.array([0.5e-3]), 0.3e-3) == "cic"
    assert auto_kernel(np.array([0.5e-3]), 0.1125e-3) == "gaussian"  # the same at 512 x 512
    assert auto_kernel(None, 0.3e-3) == "cic"
    img, h = _image("auto")
    assert h == pytest.approx(WIDTH_MM / math.sqrt(12.0), rel=1e-9)  # it took the gaussian
    assert _moments(img)[1] < 0.08
