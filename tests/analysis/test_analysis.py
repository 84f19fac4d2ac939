"""Image analysis on images whose answer is known by construction (analytic geometry)."""

import numpy as np
import pytest

from mitsuspray import analysis as A

PX = 1.0e-4  # m per pixel


def cone_image(shape=(160, 128), injector=(10.0, 64.0), length_px=100.0, half_angle_deg=10.0,
               axis=(1.0, 0.0), level=1.0):
    """A filled cone (isosceles triangle) of uniform intensity: tip penetration ``length_px``,
    included angle ``2*half_angle_deg``, area length^2*tan(half) -- exact by construction."""
    rr, cc = np.mgrid[0:shape[0], 0:shape[1]] + 0.5
    ax = np.array(axis) / np.hypot(*axis)
    lat = np.array([-ax[1], ax[0]])
    d = np.stack([rr - injector[0], cc - injector[1]], axis=-1)
    s = d @ ax
    w = d @ lat
    inside = (s >= 0) & (s <= length_px) & (np.abs(w) <= s * np.tan(np.radians(half_angle_deg)))
    return np.where(inside, level, 0.0)


def frame(injector=(10.0, 64.0), axis=(1.0, 0.0), shape=(160, 128)):
    return A.ImageFrame(injector, axis, PX, shape)


def test_cone_penetration_angle_area():
    img = cone_image()
    m = A.analyse_image(img, frame(), cone_distance=0.005)
    assert m.found and m.flag == ""
    # Exact: 100 px; the sub-pixel contour sits within half a pixel of the edge.
    assert m.penetration_m == pytest.approx(100 * PX, abs=0.6 * PX)
    # Exact 20 deg; at L = 50 px the pixelised width is +-0.5 px per side -> +-1.2 deg.
    assert m.cone_angle_deg == pytest.approx(20.0, abs=1.2)
    exact_area = 100.0**2 * np.tan(np.radians(10.0)) * PX**2
    assert m.area_m2 == pytest.approx(exact_area, rel=0.05)


def test_tilted_axis_and_half_penetration_default():
    axis = (np.cos(np.radians(30)), np.sin(np.radians(30)))
    img = cone_image(shape=(200, 200), injector=(20.0, 40.0), length_px=120, half_angle_deg=12.0, axis=axis)
    m = A.analyse_image(img, A.ImageFrame((20.0, 40.0), axis, PX))
    assert m.penetration_m == pytest.approx(120 * PX, abs=1.0 * PX)
    assert m.cone_distance_m == pytest.approx(0.5 * m.penetration_m)
    assert m.cone_angle_deg == pytest.approx(24.0, abs=1.5)


def test_frame_tuple_and_geometry_like():
    img = cone_image()
    m1 = A.analyse_image(img, ((10.0, 64.0), (1.0, 0.0), PX))

    class Geo:  # duck-typed SceneGeometry
        injector_px = (10.0, 64.0)
        axis_px = (1.0, 0.0)
        pixel_size_m = PX
        image_shape = (160, 128)

    m2 = A.analyse_image(img, Geo())
    assert m1.penetration_m == m2.penetration_m


def test_threshold_rules_on_ramp():
    # Intensity falls linearly along the axis inside the cone: I = 1 - s/100 (s in px).
    img = cone_image()
    rr = (np.mgrid[0:160, 0:128][0] + 0.5) - 10.0
    ramp = img * np.clip(1.0 - rr / 100.0, 0, 1)
    f = frame()
    m5 = A.analyse_image(ramp, f, "fraction_of_max", fraction=0.05)
    m50 = A.analyse_image(ramp, f, "fraction_of_max", fraction=0.5)
    # I >= f*max  <=>  s <= (1 - f*max)*100 px (max < 1: the first lit pixel is a few px down).
    peak = ramp.max()
    assert m5.penetration_m == pytest.approx(100 * (1 - 0.05 * peak) * PX, abs=1.0 * PX)
    assert m50.penetration_m == pytest.approx(100 * (1 - 0.5 * peak) * PX, abs=1.0 * PX)
    # Cumulative 100 % keeps every lit pixel; 95 % cuts the dim tail short of the tip.
    t_all = A.threshold_value(ramp, "cumulative", 1.0)
    assert t_all == pytest.approx(ramp[ramp > 0].min())
    assert A.threshold_value(ramp, "cumulative", 0.95) > t_all
    # Otsu on a two-level image lands between the levels.
    two = cone_image(level=3.0) + 1.0
    t = A.threshold_value(two, "otsu")
    assert 1.0 <= t < 4.0
    m_abs = A.analyse_image(ramp, f, 0.25)
    assert m_abs.rule == "absolute" and m_abs.penetration_m == pytest.approx(75 * PX, abs=1.0 * PX)
    # Otsu below zero (a background at -5, a spray at 1) used to reach the frame edge, unflagged
    neg = np.full((20, 20), -5.0)
    neg[2:12, 8:12] = 1.0
    with pytest.raises(A.ImageAnalysisError, match="Otsu's threshold .* <= 0"):
        A.analyse_image(neg, ((0.0, 10.0), (1, 0), 1e-3), threshold="otsu")


def test_largest_region_ignores_specks_all_keeps_them():
    img = cone_image()
    img[150, 64] = 1.0  # an isolated bright speck beyond the tip
    f = frame()
    largest = A.analyse_image(img, f)
    every = A.analyse_image(img, f, region="all")
    assert largest.penetration_m == pytest.approx(100 * PX, abs=0.6 * PX)
    assert every.penetration_m == pytest.approx(141 * PX, abs=0.6 * PX)


def test_no_boundary_found_is_explicit():
    f = frame()
    dark = np.zeros((160, 128))
    m = A.analyse_image(dark, f)
    assert not m.found and np.isnan(m.penetration_m) and np.isnan(m.cone_angle_deg)
    assert "all-dark" in m.flag
    m2 = A.analyse_image(cone_image(), f, 5.0)  # threshold above every pixel
    assert not m2.found and np.isnan(m2.penetration_m) and "above every pixel" in m2.flag


def test_bad_input_errors():
    f = frame()
    with pytest.raises(A.ImageAnalysisError, match="does not match the scene"):
        A.analyse_image(np.ones((10, 10)), f)
    bad = cone_image()
    bad[3, 4] = np.nan
    with pytest.raises(A.ImageAnalysisError, match="non-finite"):
        A.analyse_image(bad, f)
    with pytest.raises(A.ImageAnalysisError, match="unknown threshold rule"):
        A.analyse_image(cone_image(), f, "median")
    with pytest.raises(A.ImageAnalysisError, match="empty"):
        A.analyse_image(np.zeros((0, 5)), ((0, 0), (1, 0), PX))
    with pytest.raises(A.ImageAnalysisError, match="axis_px"):
        A.ImageFrame((0, 0), (0, 0), PX)
    with pytest.raises(A.ImageAnalysisError, match="no images"):
        A.ensemble_average([])


def test_tip_at_edge_flagged():
    img = cone_image(length_px=200)  # cone runs off the bottom of a 160-row image
    m = A.analyse_image(img, frame())
    assert m.found and "image edge" in m.flag
    assert m.penetration_m == pytest.approx(150 * PX, abs=0.6 * PX)


def test_tip_at_edge_flagged_with_the_default_blur():
    # A band leaving the frame at 6 % of its maximum: the 2-px blur used to pad with zeros, so
    # the blurred band fell to 4.4 % at the last row, under the 5 % threshold, and the region
    # stopped short of the border: flagged without blur, not with it.
    rr, cc = np.mgrid[0:160, 0:128] + 0.5
    band = np.where(np.abs(cc - 64.0) <= 6.0, 1.0 - 0.94 * (rr - 10.0) / 150.0, 0.0)
    band[rr < 10.0] = 0.0
    for smooth in (0.0, A.DEFAULT_SMOOTH_PX):
        m = A.analyse_image(band, frame(), smooth_px=smooth)
        assert m.found and "tip at image edge" in m.flag, (smooth, m.flag)
        assert m.penetration_m == pytest.approx(150 * PX, abs=0.6 * PX)


def test_background_and_average():
    rng = np.random.default_rng(1)
    truth = cone_image()
    bg = 0.2 + 0.01 * rng.random(truth.shape)
    shots = [truth + bg + 0.05 * rng.standard_normal(truth.shape) for _ in range(20)]
    mean = A.ensemble_average(shots)
    # The mean of 20 shots has noise 0.05/sqrt(20) ~ 0.011 about truth + bg.
    assert np.std(mean - truth - bg) == pytest.approx(0.05 / np.sqrt(20), rel=0.1)
    clean = A.subtract_background(mean, bg)
    assert clean.min() >= 0.0
    m = A.analyse_image(clean, frame(), "fraction_of_max", fraction=0.3)
    assert m.penetration_m == pytest.approx(100 * PX, abs=1.0 * PX)
    flat = A.subtract_background(np.full((4, 4), 3.0), percentile=50)
    assert np.all(flat == 0.0)
    with pytest.raises(A.ImageAnalysisError, match="background shape"):
        A.subtract_background(mean, np.zeros((3, 3)))


def test_read_image_png_tiff_npy(tmp_path):
    import skimage.io

    img = cone_image()
    u16 = (img * 40000).astype(np.uint16)
    skimage.io.imsave(tmp_path / "shot.tif", u16, check_contrast=False)
    skimage.io.imsave(tmp_path / "shot.png", u16, check_contrast=False)
    rgb = np.stack([(img * 200).astype(np.uint8)] * 3, axis=-1)
    skimage.io.imsave(tmp_path / "rgb.png", rgb, check_contrast=False)
    np.save(tmp_path / "shot.npy", img)
    for name in ("shot.tif", "shot.png"):
        back = A.read_image(tmp_path / name)
        assert back.shape == img.shape and back.max() == 40000.0
    assert A.read_image(tmp_path / "rgb.png").max() == 200.0
    m = A.analyse_image(A.read_image(tmp_path / "shot.npy"), frame())
    assert m.penetration_m == pytest.approx(100 * PX, abs=0.6 * PX)
    with pytest.raises(FileNotFoundError):
        A.read_image(tmp_path / "missing.png")
    (tmp_path / "junk.png").write_bytes(b"not a png")
    with pytest.raises(A.ImageAnalysisError, match="junk.png"):
        A.read_image(tmp_path / "junk.png")


def _ssim_reference(a, b, data_range, win):
    """Mean structural similarity written for the test (Wang et al. 2004, IEEE TIP 13, 600,
    eq. 13): win x win uniform windows, K1 = 0.01, K2 = 0.03, unbiased (N - 1) window
    variances, averaged over the windows that lie wholly inside the image."""
    from scipy.ndimage import uniform_filter

    c1, c2 = (0.01 * data_range) ** 2, (0.03 * data_range) ** 2
    n = win * win
    mean = lambda z: uniform_filter(z, win, mode="reflect")  # noqa: E731
    ua, ub = mean(a), mean(b)
    vaa = (mean(a * a) - ua * ua) * n / (n - 1)
    vbb = (mean(b * b) - ub * ub) * n / (n - 1)
    vab = (mean(a * b) - ua * ub) * n / (n - 1)
    s = ((2 * ua * ub + c1) * (2 * vab + c2)) / ((ua**2 + ub**2 + c1) * (vaa + vbb + c2))
    p = (win - 1) // 2
    return float(s[p:-p, p:-p].mean())


def test_image_errors():
    ref = cone_image()
    e0 = A.image_errors(ref, ref)
    assert e0["nrmse"] == 0.0 and e0["ssim"] == pytest.approx(1.0)
    e_scaled = A.image_errors(3.0 * ref, ref)  # normalised to max: scale does not matter
    assert e_scaled["nrmse"] == pytest.approx(0.0, abs=1e-12)
    shifted = np.roll(ref, 10, axis=0)
    e1 = A.image_errors(shifted, ref)
    a, b = shifted / shifted.max(), ref / ref.max()
    assert e1["nrmse"] == pytest.approx(np.linalg.norm(a - b) / np.linalg.norm(b), rel=1e-12)
    assert e1["ssim"] == pytest.approx(_ssim_reference(a, b, data_range=1.0, win=7), rel=1e-9)
    assert e1["ssim"] < 0.95
    # absolute comparison (normalise=None): no scaling, data range of the reference
    e2 = A.image_errors(0.5 * ref, ref, normalise=None)
    assert e2["nrmse"] == pytest.approx(0.5, rel=1e-12)
    rng = float(ref.max() - ref.min())
    assert e2["ssim"] == pytest.approx(_ssim_reference(0.5 * ref, ref, data_range=rng, win=7), rel=1e-9)
    with pytest.raises(A.ImageAnalysisError, match="reference shape"):
        A.image_errors(ref[:10], ref)


def test_pixel_noise_recovers_a_known_relative_noise_over_the_spray_only():
    # two "renders" of one smooth spray with independent 5 % Gaussian relative noise per pixel;
    # the background below 5 % of the maximum carries 100 % noise, which must not count
    rng = np.random.default_rng(3)
    rr, cc = np.mgrid[0:200, 0:200]
    clean = np.exp(-((rr - 100) ** 2 + (cc - 100) ** 2) / (2 * 30.0 ** 2))
    spray = clean > 0.2  # well inside the 5 % contour of the 2-px blurred mean
    background = clean < 0.01

    def one():
        noisy = clean * (1 + 0.05 * rng.standard_normal(clean.shape))
        return np.where(background, clean * rng.uniform(0, 2, clean.shape), noisy)
    a, b = one(), one()
    got = A.pixel_noise(a, b)
    assert got == pytest.approx(0.05, rel=0.03)  # ~17000 spray pixels: sampling error ~0.6 %
    # the definition over the spray, written out: sqrt(mean(((a - b) / m)^2) / 2)
    m = 0.5 * (a[spray] + b[spray])
    assert np.sqrt(np.mean(((a[spray] - b[spray]) / m) ** 2) / 2) == pytest.approx(0.05, rel=0.03)
    assert A.pixel_noise(a, a) == 0.0
    assert A.pixel_noise(2 * a, 2 * b) == pytest.approx(got, rel=1e-12)  # relative: no unit
    with pytest.raises(A.ImageAnalysisError, match="shape"):
        A.pixel_noise(a, b[:10])
    with pytest.raises(A.ImageAnalysisError, match="fraction"):
        A.pixel_noise(a, b, fraction=1.5)
    with pytest.raises(A.ImageAnalysisError, match="smooth_px"):
        A.pixel_noise(a, b, smooth_px="wide")
    with pytest.raises(A.ImageAnalysisError, match="dark"):
        A.pixel_noise(np.zeros((8, 8)), np.zeros((8, 8)))
    with pytest.raises(A.ImageAnalysisError, match="b: .*non-finite"):
        A.pixel_noise(a, np.where(spray, np.nan, b))


def test_read_exr_through_render_module(tmp_path):
    from mitsuspray import engine as render
    img = cone_image() * 3.5e-4  # radiance-like float values
    res = render.RenderResult(image=img, seconds=0.0, spp=1, seed=0, metadata={})
    paths = render.save_render(res, tmp_path / "shot.exr")
    back = A.read_image(paths["exr"])
    np.testing.assert_allclose(back, img.astype(np.float32), rtol=0, atol=0)  # EXR stores float32
    m = A.analyse_image(back, frame())
    assert m.penetration_m == pytest.approx(100 * PX, abs=0.6 * PX)


def test_read_image_reports_a_missing_scikit_image_as_such(tmp_path, monkeypatch):
    # A good PNG: without scikit-image the error is the missing module, not an unreadable file.
    import sys

    import imageio.v3 as iio

    from mitsuspray.analysis.reading import read_image

    img = np.zeros((8, 6), dtype=np.uint8)
    img[2, 3] = 200
    iio.imwrite(tmp_path / "a.png", img)
    assert read_image(tmp_path / "a.png")[2, 3] == 200
    monkeypatch.setitem(sys.modules, "skimage.io", None)
    with pytest.raises(ModuleNotFoundError, match="skimage"):
        read_image(tmp_path / "a.png")


def test_a_spray_detached_from_the_injector_is_flagged():
    # after the end of injection the cone angle at half penetration is the detached cloud's;
    # it used to be reported without a word (the sample's 1 ms raw/eq12 rows: 1.6-1.7 deg)
    attached = cone_image()
    assert "detached" not in A.analyse_image(attached, frame()).flag
    detached = attached.copy()
    rows = np.arange(detached.shape[0])[:, None]
    detached[rows[:, 0] < 60] = 0.0  # nothing within 50 px of the injector (row 10)
    m = A.analyse_image(detached, frame())
    assert "spray detached from the injector" in m.flag
    assert m.penetration_m == pytest.approx(A.analyse_image(attached, frame()).penetration_m)


def test_a_blur_wider_than_the_image_is_refused():
    # sigma 1e9 allocated a 60 GiB kernel; a quarter of the larger side is the bound
    img = cone_image()
    with pytest.raises(A.ImageAnalysisError, match=r"smooth_px = 1e\+09 px is a blur wider than the image "
                                                   r"\(128x160 px\): at most 40 px"):
        A.analyse_image(img, frame(), smooth_px=1e9)
    assert A.analyse_image(img, frame(), smooth_px=40.0).found


@pytest.mark.parametrize("shape, win", [((600, 300), 7), ((1024, 257), 7), ((263, 97), 7), ((2000, 9), 5),
                                        ((300, 3), 3)])
def test_ssim_in_strips_is_scikit_images_ssim(shape, win):
    """image_errors computes SSIM over strips of rows (bounded memory); its value is
    scikit-image's on the whole image (the peer library, one call) to rounding."""
    from skimage.metrics import structural_similarity

    from mitsuspray.analysis import metrics

    rng = np.random.default_rng(sum(shape))
    a = rng.random(shape)
    b = np.clip(a + 0.1 * rng.standard_normal(shape), 0, None)
    a, b = a / a.max(), b / b.max()
    want = structural_similarity(a, b, data_range=1.0, win_size=win)
    assert metrics._ssim(a, b, 1.0, win) == pytest.approx(want, rel=1e-13, abs=1e-15)
    if shape[0] > metrics.SSIM_STRIP_ROWS + 7 and min(shape) >= 7:  # the strips were used, 7x7 window
        assert metrics.image_errors(a, b, normalise=None)["ssim"] == pytest.approx(
            structural_similarity(a, b, data_range=float(b.max() - b.min()), win_size=7), rel=1e-13)
