"""Per-snapshot pipeline: every model through the same analysis, rows, errors vs the render."""

import json

import numpy as np
import pytest

from mitsuspray import pipeline
from mitsuspray.synthetic import synthetic_spray



@pytest.fixture(scope="module")
def small_scene():
    from mitsuspray import scene

    return scene.load_scene(scene.scenes_dir() / "small_test.toml")


@pytest.fixture(scope="module")
def cloud():
    return synthetic_spray(3000, penetration_m=0.04, seed=3)


def _tip_estimate(image, geometry, sigma_px=2.0, fraction=0.05):
    """Tip penetration (m) of ``image``, written for the tests: blur, threshold at ``fraction``
    of the blurred maximum, the 8-connected region holding the most intensity, and the farthest
    crossing of the threshold along the axis (here the +row direction), linear between the
    centres of the last pixel above and the next one below."""
    from scipy import ndimage

    ax = np.asarray(geometry.axis_px, float)
    assert np.allclose(ax, (1.0, 0.0)), ax  # the estimator handles an axis along +rows only
    img = ndimage.gaussian_filter(np.asarray(image, float), sigma_px, mode="constant")
    thr = fraction * img.max()
    labels, n = ndimage.label(img >= thr, structure=np.ones((3, 3), bool))
    keep = labels == 1 + int(np.argmax(ndimage.sum_labels(img, labels, np.arange(1, n + 1))))
    best = -np.inf
    for col in np.nonzero(keep.any(axis=0))[0]:
        r = int(np.nonzero(keep[:, col])[0].max())
        below = img[r + 1, col] if r + 1 < img.shape[0] else 0.0
        best = max(best, r + 0.5 + (img[r, col] - thr) / (img[r, col] - below))
    return (best - geometry.injector_px[0]) * geometry.pixel_size_m


def test_shortcut_models_rows_and_files(small_scene, cloud, tmp_path):
    models = ("raw_mass99", "raw", "eq12", "eq12_n", "incoherent")
    res = pipeline.run_snapshot(cloud, small_scene, models, out_dir=tmp_path)
    assert [r["model"] for r in res.rows] == list(models)
    for r in res.rows:
        assert set(pipeline.ROW_COLUMNS) <= set(r)
        assert r["time_s"] == cloud.time and r["seconds"] >= 0
    assert set(res.images) == {"raw", "eq12", "eq12_n", "incoherent"}
    for name, img in res.images.items():
        assert img.shape == small_scene.camera.image_shape
    # Each image model's tip penetration is the one a separate estimator written here reads
    # off the returned image (2 px Gaussian blur, 5 % of max, farthest threshold crossing along
    # the axis, linear between pixel centres), and cannot lie beyond the farthest parcel by more
    # than the bilinear splat (1 px), a lone parcel's blur down to 5 % of the maximum
    # (sigma sqrt(2 ln 20) = 4.9 px) and the half pixel of the crossing.
    reach = float(((cloud.position - cloud.origin) @ cloud.axis).max())
    px = small_scene.camera.pixel_size_m
    for m in ("raw", "eq12", "incoherent"):
        r = res.row(m)
        assert r["boundary_found"], m
        assert r["penetration_m"] == pytest.approx(_tip_estimate(res.images[m], res.geometry), abs=0.02 * px), m
        assert r["penetration_m"] <= reach + (1 + 4.9 + 0.5) * px, m
    # `raw` is liquid mass per pixel: the image holds the cloud's mass (all parcels in view;
    # parcel mass = N pi/6 d^3 rho computed here; the synthetic cloud has one liquid density).
    assert cloud.density is None
    mass = float(np.sum(cloud.count * np.pi / 6 * cloud.diameter**3) * cloud.liquid_density)
    assert res.images["raw"].sum() == pytest.approx(mass, rel=1e-9)
    # No render -> no reference -> deviations and image errors are NaN, not zero.
    assert all(np.isnan(r["penetration_dev"]) and np.isnan(r["nrmse"]) for r in res.rows)
    d = pipeline.snapshot_dir(tmp_path, cloud.time)
    def refuse(name):  # a strict parser's view: NaN / Infinity are not JSON
        raise ValueError(f"rows.json holds {name}")

    saved = json.loads((d / "rows.json").read_text(), parse_constant=refuse)
    assert [r["model"] for r in saved["rows"]] == list(models)
    assert all(r["penetration_dev"] is None and r["nrmse"] is None for r in saved["rows"])  # NaN -> null
    np.testing.assert_array_equal(np.load(d / "eq12.npy"), res.images["eq12"])
    assert not list(d.glob("*.tmp"))


def test_raw_mass99_is_the_mass_quantile(small_scene, cloud):
    # Reference computed here: the smallest axial distance s such that the parcels with
    # axial distance <= s hold >= 95 % of the liquid mass (parcel mass ~ N d^3).
    res = pipeline.run_snapshot(cloud, small_scene, ("raw_mass99",), mass_fraction=0.95)
    s = (cloud.position - cloud.origin) @ (cloud.axis / np.linalg.norm(cloud.axis))
    order = np.argsort(s)
    cum = np.cumsum((cloud.count * cloud.diameter**3)[order])
    expected = s[order][np.nonzero(cum >= 0.95 * cum[-1] * (1 - 1e-12))[0][0]]
    assert res.row("raw_mass99")["penetration_m"] == pytest.approx(expected, rel=1e-12)
    assert res.images == {}


def test_renders_and_errors_against_reference(small_scene, cloud):
    res = pipeline.run_snapshot(cloud, small_scene, ("eq12", "incoherent", "render_quick", "render"),
                                quick_spp=4, spp=16)
    assert res.row("render")["spp"] == 16 and res.row("render_quick")["spp"] == 4
    ref_img, ref_pen = res.images["render"], res.row("render")["penetration_m"]
    # The error columns, recomputed here from the images and tips: nrmse on max-normalised
    # images, nrmse_abs on radiances (absolute models only), penetration_dev relative to the
    # render's tip.
    b = ref_img / ref_img.max()
    for m in ("eq12", "incoherent", "render_quick", "render"):
        r, img = res.row(m), res.images[m]
        a = img / img.max()
        assert r["nrmse"] == pytest.approx(np.linalg.norm(a - b) / np.linalg.norm(b), rel=1e-12, abs=1e-15), m
        assert r["penetration_dev"] == pytest.approx((r["penetration_m"] - ref_pen) / ref_pen, rel=1e-12, abs=1e-15), m
        if m == "eq12":
            assert np.isnan(r["nrmse_abs"])  # eq12 is only proportional to the radiance
        else:
            want = np.linalg.norm(img - ref_img) / np.linalg.norm(ref_img)
            assert r["nrmse_abs"] == pytest.approx(want, rel=1e-12, abs=1e-15), m
    # The quick render is the same estimator with 4 instead of 16 samples and an independent
    # seed (seed + 1): its difference from the reference is Monte Carlo noise only, so
    # E|q - r|^2 = sum(var_4) + sum(var_16).  Each variance is measured here by a second render
    # at the same spp with other seeds (E|r' - r|^2 = 2 sum(var)); no convergence rate assumed
    # (the sheet integrator's noise falls faster than 1/sqrt(spp)).  A bias between the two
    # (other grid, optics or estimator) would add to |q - r| and fail this.
    seed = small_scene.integrator.seed
    r2 = pipeline.run_snapshot(cloud, small_scene, ("render",), spp=16, seed=seed + 2).images["render"]
    q2 = pipeline.run_snapshot(cloud, small_scene, ("render",), spp=4, seed=seed + 3).images["render"]
    var_16 = np.sum((r2 - ref_img) ** 2) / 2
    var_4 = np.sum((q2 - res.images["render_quick"]) ** 2) / 2
    predicted = np.sqrt(var_4 + var_16) / np.linalg.norm(ref_img)
    q = res.row("render_quick")
    print(f"quick vs render nrmse_abs {q['nrmse_abs']:.4f}, noise-only prediction {predicted:.4f}")
    assert q["nrmse_abs"] == pytest.approx(predicted, rel=0.25)  # one pair per variance: ~10 % scatter
    # ... and the 2 px blur before thresholding keeps the noise from moving the tip by a pixel
    assert abs(q["penetration_m"] - ref_pen) < small_scene.camera.pixel_size_m


def test_bad_models(small_scene, cloud):
    with pytest.raises(pipeline.PipelineError, match="unknown model"):
        pipeline.run_snapshot(cloud, small_scene, ("raw", "mie"))
    with pytest.raises(pipeline.PipelineError, match="twice"):
        pipeline.run_snapshot(cloud, small_scene, ("raw", "raw"))
    with pytest.raises(pipeline.PipelineError, match="ParcelCloud"):
        pipeline.run_snapshot(np.zeros((3, 3)), small_scene, ("raw",))


def test_failing_model_becomes_an_error_row(small_scene, cloud):
    def broken(cloud, geometry, ctx):
        raise ValueError("all-dark render refused")

    from dataclasses import replace

    from mitsuspray import models

    original = models.get("eq12")
    models.register(replace(original, run=broken), replace=True)
    try:
        with pytest.raises(ValueError, match="all-dark"):
            pipeline.run_snapshot(cloud, small_scene, ("raw", "eq12"))
        res = pipeline.run_snapshot(cloud, small_scene, ("raw", "eq12"), on_error="row")
    finally:
        models.register(original, replace=True)
    bad = res.row("eq12")
    assert bad["flag"].startswith("error: ValueError: all-dark") and np.isnan(bad["penetration_m"])
    assert not bad["boundary_found"] and "eq12" not in res.images
    assert res.row("raw")["boundary_found"]
    with pytest.raises(TypeError):
        pipeline.run_snapshot(cloud, small_scene, ("raw",), gama_step=0.5)  # typo is not ignored


def test_render_is_multiple_scattering_and_render_ss_single(small_scene, cloud):
    """``render`` (the reference) is the multiple-scattering image, ``render_ss`` the same
    scene with single scattering only, on the same optics and grid; both are default models
    of validate; the removed ``render_ms`` name is refused with a message saying why."""
    from mitsuspray import models
    from mitsuspray import engine as render

    assert {"render", "render_ss", "render_quick"} <= set(models.names("pipeline"))
    assert "render_ss" in models.names("validate")
    res = pipeline.run_snapshot(cloud, small_scene, ("incoherent", "render_ss", "render"), spp=8, seed=0)
    ss, ms = res.row("render_ss"), res.row("render")
    assert set(pipeline.ROW_COLUMNS) <= set(ss) and ss["spp"] == 8 and ss["seconds"] > 0
    assert ss["boundary_found"] and np.isfinite(ss["penetration_m"]) and ss["penetration_m"] > 0
    # Orders >= 2 only add light: the reference is brighter in total than single scattering.
    assert res.images["render"].sum() > 1.2 * res.images["render_ss"].sum()
    for k in ("penetration_dev", "nrmse", "ssim", "nrmse_abs"):
        assert np.isfinite(ss[k]), k
    assert res.metadata["render"]["ss"]["integrator"]["max_scattering_order"] == 1
    assert res.metadata["render"]["full"]["integrator"]["max_scattering_order"] > 1
    # render_ss is the single-scattering render of the same scene (same seed, same image)
    direct = render.render_snapshot(cloud, small_scene, spp=8, seed=0, max_scattering_order=1)
    np.testing.assert_allclose(res.images["render_ss"], direct.image, rtol=1e-6, atol=0)
    with pytest.raises(pipeline.PipelineError, match="render_ms.*removed.*multiple-scattering"):
        pipeline.run_snapshot(cloud, small_scene, ("render_ms",))
