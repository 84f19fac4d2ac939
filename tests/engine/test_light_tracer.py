"""Light tracing from the sheet (orders >= 2) and the hybrid estimator, against stock Mitsuba
``volpath`` on the same medium, emitter and camera.

Reference: Mitsuba 3.9.1's ``volpath`` (a camera-side path tracer that samples the phase
function alone: an independent estimator of the same radiative transfer; it knows nothing of
light tracing, of the pixel map of the splats or of the forward-cone split).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from mitsuspray import engine as render
from mitsuspray.engine.plugins.light_tracer import light_trace
from mitsuspray.engine.camera import camera_data
from mitsuspray.scene import SceneError, place, scene_from_dict

from test_render_integrator import _hg, _random_medium


def _scene(projection="telecentric", res=16, estimator="hybrid", cone=10.0, photons=16.0,
           lens=None, chain="auto"):
    sc = scene_from_dict({
        "name": "box", "sheet": {"thickness_mm": 4.0, "profile": "gaussian", "height_mm": 100.0},
        "camera": {"resolution": [res, res], "field_of_view_mm": 16.0, "projection": projection,
                   "distance_mm": 120.0, "injector_in_frame": [0.5, 0.5],
                   **(lens or {"lens": "pinhole"})},
        "integrator": {"max_scattering_order": 1, "estimator": estimator,
                       "light_photons_per_sample": photons, "forward_cone_deg": cone,
                       "forward_chain": chain}})
    return sc, place(sc, None, origin=[0, 0, 0], axis=[0, 0, 1], check=False)


def _inputs(projection="telecentric", albedo=1.0, g=(0.0, 0.5), seed=1, **kw):
    sc, geo = _scene(projection, **kw)
    sig_t, sig_s = _random_medium(albedo=albedo, seed=seed)
    return render.inputs_from_arrays(geo, sc, sig_t, sig_s, [-8e-3] * 3, 1e-3,
                                     _hg(list(g), M=20001))


def _volpath(inp, order, seeds=range(100, 104), spp=1024):
    ims = [render.render_snapshot(None, inputs=inp, spp=spp, seed=s, method="volpath",
                                  max_scattering_order=order).image for s in seeds]
    return np.array(ims)


def _z_chi2(A, B):
    """z of the image means and chi^2 of the 4 x 4 block means (pooled relative variance)."""
    ma, mb = A.mean(axis=(1, 2)), B.mean(axis=(1, 2))
    z = (ma.mean() - mb.mean()) / math.hypot(ma.std(ddof=1) / math.sqrt(len(ma)),
                                             mb.std(ddof=1) / math.sqrt(len(mb)))
    blk = lambda X: X.reshape(len(X), 4, 4, 4, 4).mean(axis=(2, 4))  # noqa: E731
    a, b = blk(A), blk(B)
    pooled = lambda X: np.mean(X.var(0, ddof=1) / X.mean(0) ** 2) * X.mean(0) ** 2 / len(X)  # noqa: E731
    chi2 = float((((a.mean(0) - b.mean(0)) ** 2) / (pooled(a) + pooled(b))).sum())
    return float(z), chi2, float(ma.mean() / mb.mean())


@pytest.mark.parametrize("projection", ["telecentric", "perspective"])
def test_light_tracing_alone_matches_volpath(projection):
    """Orders 2-3 traced from the sheet (every connection angle, no forward-cone split), plus
    the sheet integrator's single scattering, against volpath orders 1-3: the photons' start
    distribution, their weights, the pixel map and the splat Jacobian (telecentric and
    perspective) all enter the mean and the block pattern."""
    inp = _inputs(projection)
    single = render.render_snapshot(None, inputs=inp, spp=64, seed=0).image
    cam = camera_data(inp, 16, 16)
    ours = np.array([single + light_trace(inp.medium, inp.sheet, cam, n_photons=200_000, seed=s,
                                          max_order=3) for s in range(4)])
    z, chi2, ratio = _z_chi2(ours, _volpath(inp, 3))
    print(f"{projection}: light tracing / volpath {ratio:.4f} z={z:.2f} chi2={chi2:.1f}; "
          f"orders >= 2 are {1 - single.mean() / ours.mean():.0%} of the image")
    assert single.mean() < 0.7 * ours.mean()  # real multiple scattering
    assert abs(z) < 4
    assert chi2 < 45.0  # 16 blocks, p ~ 1e-4
    assert abs(ratio - 1) < 0.04


@pytest.mark.parametrize("cone, chain, projection", [(3.0, 2, "telecentric"),
                                                     (30.0, 3, "perspective"),
                                                     (30.0, 4, "telecentric")])
def test_hybrid_matches_volpath_for_any_cone(cone, chain, projection):
    """The hybrid split (light tracing for the paths with a scattering outside the forward
    cone among their last ``chain``, connected through up to ``chain - 1`` forward
    scatterings; the camera-side walk for the rest) counts every path once: with
    forward-peaked classes (g = 0.7, 0.95, where the cone matters) orders 1-5 agree with
    volpath for a narrow and a wide cone (perspective: each later vertex is seen along its own
    ray to the pinhole)."""
    inp = _inputs(projection, albedo=0.95, g=(0.7, 0.95), seed=4, cone=cone, chain=chain)
    ours = np.array([render.render_snapshot(None, inputs=inp, spp=64, seed=s,
                                            max_scattering_order=5).image for s in range(4)])
    meta = render.render_snapshot(None, inputs=inp, spp=1, seed=0,
                                  max_scattering_order=5).metadata["integrator"]
    assert meta["estimator"] == "hybrid" and meta["forward_cone_deg"] == cone
    assert meta["forward_chain"] == chain
    z, chi2, ratio = _z_chi2(ours, _volpath(inp, 5))
    print(f"cone {cone}, chain {chain}: hybrid / volpath {ratio:.4f} z={z:.2f} chi2={chi2:.1f}")
    assert abs(z) < 4
    assert chi2 < 45.0
    assert abs(ratio - 1) < 0.08  # volpath's own noise through g = 0.95 is a few per cent


@pytest.mark.parametrize("projection, chain", [("telecentric", 2), ("perspective", 3)])
def test_hybrid_with_thin_lens_matches_camera_walk(projection, chain):
    """With the thin lens (no volpath reference: volpath has no lens here) the hybrid and the
    camera-side walk -- different estimators that sample the lens from opposite ends -- agree
    in mean and block pattern (perspective: the light tracer's later vertices are seen through
    the same lens point as the first)."""
    sc, geo = _scene(projection, lens={"lens": "thin", "f_number": 2.0, "magnification": 0.5},
                     chain=chain)
    assert render.lens_half_angle_rad(sc) > math.radians(2)  # a wide cone: the lens matters
    sig_t, sig_s = _random_medium(albedo=0.95, seed=4)
    inp = render.inputs_from_arrays(geo, sc, sig_t, sig_s, [-8e-3] * 3, 1e-3,
                                    _hg([0.7, 0.95], M=20001))
    run = lambda est, s: render.render_snapshot(None, inputs=inp, spp=256, seed=s,  # noqa: E731
                                                max_scattering_order=4, estimator=est).image
    A = np.array([run("hybrid", s) for s in range(4)])
    B = np.array([run("camera", 10 + s) for s in range(8)])  # the walk has the heavier tail
    z, chi2, ratio = _z_chi2(A, B)
    print(f"thin lens, {projection}: hybrid / camera walk {ratio:.4f} z={z:.2f} chi2={chi2:.1f}")
    assert abs(z) < 4
    assert chi2 < 45.0
    assert abs(ratio - 1) < 0.05


@pytest.mark.parametrize("key, value", [("estimator", "bidirectional"), ("light_photons_per_sample", 0),
                                        ("forward_cone_deg", 0.0), ("forward_cone_deg", 90.0),
                                        ("forward_chain", 5), ("forward_chain", "yes"),
                                        ("forward_chain", True)])
def test_bad_estimator_keys_name_the_key(key, value):
    with pytest.raises(SceneError, match=f"integrator.{key}"):
        scene_from_dict({"name": "bad", "integrator": {key: value}})


def test_one_kernel_serves_grids_of_any_shape_and_placement():
    """The render's kernels take the grid's sizes, corner, voxel edges, class weights and the
    sheet's placement as opaque values: a second medium of another shape, corner, voxel size
    and class mix reuses the first one's compiled kernels (literals recompiled them, ~5-7 s
    per new snapshot). Checked on Dr.Jit's kernel history: the second render's kernels of
    more than 500 operations have the first one's hashes."""
    from mitsuspray._llvm import configure

    configure()  # picks the libLLVM before drjit loads
    import drjit as dr

    sc, geo = _scene("telecentric", estimator="hybrid")
    sig_a, sig_sa = _random_medium(n=16, albedo=0.9, seed=1)
    sig_b, sig_sb = _random_medium(n=12, sigma=90.0, albedo=0.7, seed=2)
    a = render.inputs_from_arrays(geo, sc, sig_a, sig_sa, [-8e-3] * 3, 1e-3, _hg([0.0, 0.5], M=2001))
    b = render.inputs_from_arrays(geo, sc, sig_b[:, :10], sig_sb[:, :, :10], [-7e-3, -6e-3, -7.5e-3],
                                  1.2e-3, _hg([0.0, 0.5], M=2001))

    def big_kernels(inp):
        dr.kernel_history()  # clears the history
        render.render_snapshot(None, inputs=inp, spp=2, seed=0, max_scattering_order=8)
        return {k["hash"] for k in dr.kernel_history() if k.get("operation_count", 0) > 500}

    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        ka, kb = big_kernels(a), big_kernels(b)
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
    assert len(ka) >= 2  # the camera pass and the light tracer
    assert kb == ka
