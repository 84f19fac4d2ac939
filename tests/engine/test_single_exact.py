"""Single scattering exact per droplet, against an independent per-voxel computation.

The reference is written here in NumPy and shares nothing with the render but the placement
of the voxel grid (its lower corner and edge, read from the prepared inputs): its own Mie
calls (``mitsuspray.optics.mie`` amplitudes used directly, tied to the peer library miepython on a
subset), its own nearest-grid-point binning, and the exact integral over every voxel of
``beta E T_sheet T_cam`` for piecewise-constant extinction, a top-hat sheet along grid axis 0
and a telecentric camera along grid axis 2:

    sum over voxels of beta_v E0 exp(-tau_s0 - tau_c0) * (1 - exp(-sig h)) / sig * L_a *
    integral over the lit part [z0, z1] of exp(-sig (z_top - z)) dz

with ``tau_s0`` the optical depth from the grid face where the sheet enters to the voxel and
``tau_c0`` from the voxel's camera-side face out of the grid. ``L_a`` is the voxel's length
inside an axial bin, so the 5-mm bins of the image are integrated exactly.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from mitsuspray import io
from mitsuspray.optics import mie
from mitsuspray import engine as render
from mitsuspray.parcels import ParcelCloud
from mitsuspray.scene import (camera_acceptance_half_angle_rad, default_scene, place, scene_from_dict,
                              with_overrides)

WL = 650e-9
H = 0.25e-3  # voxel edge = pixel size, m
BIN = 5e-3  # axial bin, m


def _scene(kernel="ngp", res=96, fov_mm=24.0):
    return scene_from_dict({
        "name": "single_exact_test",
        "sheet": {"thickness_mm": 1.0, "profile": "tophat", "height_mm": 200.0},
        "camera": {"resolution": [res, res], "field_of_view_mm": fov_mm,
                   "injector_in_frame": [0.5, 0.5], "lens": "pinhole"},
        "grid": {"voxel_size_mm": H * 1e3, "n_size_bins": 4, "kernel": kernel},
        "optics": {"n_mu": 4001, "sub_diameters": 64},
        "integrator": {"spp": 64, "seed": 1, "max_scattering_order": 1},  # the term under test
    })


def _dense_cloud(n=3000, tau_sheet=14.0, seed=7):
    """Parcels in the scene-frame box s in [-4, 4] mm, a in [-10, 10] mm, n in [-1.5, 1.5] mm
    (origin 0, axis +z: e_sheet = +x, e_axis = +z, e_normal = -y), a dense core at s = 0,
    continuous log-normal diameters (4-60 um, all distinct), counts scaled so the peak
    optical depth along the sheet is about ``tau_sheet``."""
    rng = np.random.default_rng(seed)
    s = np.clip(rng.normal(0.0, 1.6e-3, n), -4e-3, 4e-3)
    a = rng.uniform(-10e-3, 10e-3, n)
    nn = rng.uniform(-1.5e-3, 1.5e-3, n)
    d = np.exp(rng.normal(np.log(16e-6), 0.5, n))
    while ((d < 4e-6) | (d > 60e-6)).any():  # redraw (not clip: every diameter distinct)
        out = (d < 4e-6) | (d > 60e-6)
        d[out] = np.exp(rng.normal(np.log(16e-6), 0.5, int(out.sum())))
    q = np.stack([s, a, nn], axis=1)
    e_s, e_a = np.array([1.0, 0, 0]), np.array([0, 0, 1.0])
    e_n = np.cross(e_s, e_a)
    pos = q[:, :1] * e_s + q[:, 1:2] * e_a + q[:, 2:3] * e_n
    # number density for tau_sheet: n_drop C_ext / volume ~ tau / length across the core
    c_ext = 0.5 * np.pi * d**2  # Q_ext ~ 2 for the scaling only
    vol = 8e-3 * 20e-3 * 3e-3
    scale = tau_sheet / 8e-3 * vol / c_ext.sum() * 0.19
    count = np.full(n, scale)
    return ParcelCloud(position=pos, diameter=d, count=count, origin=np.zeros(3),
                       axis=np.array([0.0, 0, 1.0]), source="dense-test-cloud")


def exact_reference(cloud, scene, inputs):
    """Independent exact single scattering (see module docstring): total radiance x area
    (W/sr) and per axial bin, plus the grid's peak sheet optical depth."""
    geom = inputs.geometry
    lower = np.asarray(inputs.grid_info["lower_frame_m"], float)
    h = float(inputs.grid_info["voxel_m"][0])
    shape = tuple(inputs.grid_info["shape"])  # (n_s, n_a, n_n)
    q = geom.to_scene(cloud.position)
    ijk = np.floor((q - lower) / h).astype(int)
    assert (ijk >= 0).all() and (ijk < np.array(shape)).all()
    m = complex(scene.relative_index())
    nmed = float(scene.n_medium())
    x = np.pi * cloud.diameter * nmed / WL
    s1, s2 = mie.amplitudes(m, x, np.array([0.0]))
    k = 2 * np.pi * nmed / WL
    dcs = 0.5 * (np.abs(s1[:, 0]) ** 2 + np.abs(s2[:, 0]) ** 2) / k**2  # m^2/sr at 90 deg
    qext = mie.efficiencies(m, x).qext
    c_ext = qext * 0.25 * np.pi * cloud.diameter**2
    flat = np.ravel_multi_index(ijk.T, shape)
    nv = int(np.prod(shape))
    vol = h**3
    sig = (np.bincount(flat, cloud.count * c_ext, nv) / vol).reshape(shape)
    beta = (np.bincount(flat, cloud.count * dcs, nv) / vol).reshape(shape)
    tau = sig * h
    tau_s0 = np.cumsum(tau, axis=0) - tau  # from the grid's -e_sheet face to the voxel
    tau_c0 = np.cumsum(tau[:, :, ::-1], axis=2)[:, :, ::-1] - tau  # voxel's top face -> out
    # the camera looks along +e_normal = +grid axis 2 (check, not assume)
    assert np.allclose(geom.camera_dir, geom.e_normal)
    with np.errstate(divide="ignore", invalid="ignore"):
        fx = np.where(sig > 0, -np.expm1(-sig * h) / sig, h)  # integral of exp(-sig x), x in voxel
    z_lo = lower[2] + np.arange(shape[2]) * h
    z_hi = z_lo + h
    half = 0.5 * scene.sheet.thickness_m
    n_c = float(geom.to_scene(geom.sheet_center[None])[0, 2])
    a_ = np.clip(z_lo, n_c - half, n_c + half)
    b_ = np.clip(z_hi, n_c - half, n_c + half)
    # integral over z in [a_, b_] of exp(-sig (z_hi - z))
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        fz = np.where(sig > 0, (np.exp(-sig * (z_hi - b_)) - np.exp(-sig * (z_hi - a_))) / sig,
                      b_ - a_)
    E0 = scene.sheet.irradiance_W_m2
    per_vox = beta * E0 * np.exp(-tau_s0 - tau_c0) * fx * fz  # W/sr per metre of axial length
    col = per_vox.sum(axis=(0, 2))  # (n_a,) along the axis
    a_lo = lower[1] + np.arange(shape[1]) * h
    edges = np.arange(-10e-3, 10e-3 + 0.5 * BIN, BIN)
    bins = np.array([(col * np.clip(np.minimum(a_lo + h, e1) - np.maximum(a_lo, e0), 0, None)).sum()
                     for e0, e1 in zip(edges[:-1], edges[1:])])
    total = float((col * h).sum())
    return total, bins, edges, float(tau.sum(axis=0).max())


def _image_bins(result, geom, edges):
    """Radiance x pixel area summed over the image and over the rows of each axial bin."""
    img = result.image
    A = geom.pixel_size_m**2
    origin = np.asarray(geom.origin, float)
    rows = [float(geom.project((origin + e * geom.e_axis)[None])[0][0]) for e in edges]
    assert np.allclose(rows, np.round(rows), atol=1e-6)  # bin edges fall on pixel rows
    r = np.round(rows).astype(int)
    return float(img.sum() * A), np.array([img[a:b].sum() * A for a, b in zip(r[:-1], r[1:])])


@pytest.fixture(scope="module")
def dense():
    scene = _scene()
    cloud = _dense_cloud()
    geom = place(scene, cloud)
    return scene, cloud, geom


def test_reference_mie_matches_the_peer_library(dense):
    """The reference's own Mie numbers (C_ext, dC_sca/dOmega at 90 deg) agree with miepython."""
    miepython = pytest.importorskip("miepython")
    scene, cloud, _ = dense
    m = complex(scene.relative_index())
    nmed = float(scene.n_medium())
    d = cloud.diameter[:12]
    x = np.pi * d * nmed / WL
    s1, s2 = mie.amplitudes(m, x, np.array([0.0]))
    k = 2 * np.pi * nmed / WL
    dcs = 0.5 * (np.abs(s1[:, 0]) ** 2 + np.abs(s2[:, 0]) ** 2) / k**2
    qext, qsca = mie.efficiencies(m, x).qext, mie.efficiencies(m, x).qsca
    for i in range(len(d)):
        qe, qs, _, _ = miepython.efficiencies_mx(m, float(x[i]))
        p = miepython.i_unpolarized(m, float(x[i]), np.array([0.0]), norm="one")[0]
        assert qext[i] == pytest.approx(qe, rel=1e-6)
        c_sca = qs * 0.25 * np.pi * d[i] ** 2
        assert dcs[i] == pytest.approx(c_sca * p, rel=1e-5)
        assert qsca[i] == pytest.approx(qs, rel=1e-6)


def test_dense_cloud_single_scattering_is_exact_per_droplet(dense):
    """>= 1000 parcels, continuous diameters, sheet optical depth > 10: the render's single
    scattering (exact per-droplet beta) is within 0.3 % of the independent reference in total
    and 1 % in every 5-mm axial bin; the size classes alone are not (they are what beta fixes)."""
    scene, cloud, geom = dense
    inp = render.prepare(cloud, scene, geometry=geom)
    assert inp.grid_info["single_scattering"]["exact_per_droplet"]
    total_ref, bins_ref, edges, tau_max = exact_reference(cloud, scene, inp)
    assert len(cloud) >= 1000 and len(np.unique(cloud.diameter)) == len(cloud)
    assert tau_max > 10.0
    res = render.render_snapshot(cloud, scene, spp=64, seed=1, inputs=inp)
    total, bins = _image_bins(res, res.geometry, edges)
    assert total == pytest.approx(total_ref, rel=3e-3)
    np.testing.assert_allclose(bins, bins_ref, rtol=1e-2)
    # the size-class path on the same grid misses by more (the reason for beta)
    inp_cls = render.prepare(cloud, scene, geometry=geom, exact_single=False)
    res_cls = render.render_snapshot(cloud, scene, spp=64, seed=1, inputs=inp_cls)
    total_cls, bins_cls = _image_bins(res_cls, res_cls.geometry, edges)
    assert np.abs(bins_cls / bins_ref - 1).max() > 2 * np.abs(bins / bins_ref - 1).max()


# ------------------------------------------------------------------ angles and a perspective camera
def _thin_sheet_cloud(n_side=40, seed=5):
    """A thin layer of parcels in the sheet plane (|n| <= 0.1 mm) over 30 x 30 mm, continuous
    diameters 5-50 um, 0.002 droplets per parcel: sheet optical depth <= 3e-4."""
    rng = np.random.default_rng(seed)
    s, a = np.meshgrid(np.linspace(-15e-3, 15e-3, n_side), np.linspace(-15e-3, 15e-3, n_side), indexing="ij")
    q = np.stack([s.ravel(), a.ravel(), rng.uniform(-1e-4, 1e-4, s.size)], axis=1)
    q[:, :2] += rng.uniform(-0.3e-3, 0.3e-3, (len(q), 2))
    d = np.exp(rng.uniform(np.log(5e-6), np.log(50e-6), len(q)))
    e_s, e_a = np.array([1.0, 0, 0]), np.array([0, 0, 1.0])
    e_n = np.cross(e_s, e_a)
    pos = q[:, :1] * e_s + q[:, 1:2] * e_a + q[:, 2:3] * e_n
    return ParcelCloud(position=pos, diameter=d, count=np.full(len(q), 0.002), origin=np.zeros(3),
                       axis=np.array([0.0, 0, 1.0]), source="thin-sheet-cloud")


def _perspective_scene():
    return scene_from_dict({
        "name": "perspective_test",
        "sheet": {"thickness_mm": 1.0, "profile": "tophat", "height_mm": 200.0},
        "camera": {"resolution": [64, 64], "field_of_view_mm": 40.0, "injector_in_frame": [0.5, 0.5],
                   "projection": "perspective", "distance_mm": 150.0},
        "grid": {"voxel_size_mm": 0.5, "n_size_bins": 2, "kernel": "ngp"},
        "optics": {"n_mu": 4001, "sub_diameters": 16},
        "integrator": {"spp": 16, "seed": 1},
    })


def test_angle_nodes_cover_the_camera_rays():
    scene = _perspective_scene()
    cloud = _thin_sheet_cloud(8)
    geom = place(scene, cloud)
    mu = render.single_scattering_mu_nodes(geom)
    # every pixel ray's mu = e_sheet . (toward the pinhole) lies inside the node range
    rows, cols = geom.image_shape
    r, c = np.meshgrid(np.arange(rows + 1), np.arange(cols + 1), indexing="ij")
    pts = geom.image_origin + (r.ravel()[:, None] * geom.e_row + c.ravel()[:, None] * geom.e_col) * geom.pixel_size_m
    v = geom.camera_position - pts
    mus = (v @ geom.e_sheet) / np.linalg.norm(v, axis=1)
    assert mu[0] <= mus.min() + 1e-12 and mu[-1] >= mus.max() - 1e-12
    th = np.arccos(mu)
    np.testing.assert_allclose(-np.diff(th), render.BETA_NODE_SPACING_RAD, rtol=0.02)
    # a lens aperture widens the range by its half angle on both sides
    wide = render.single_scattering_mu_nodes(geom, np.radians(2.0))
    th_w = np.arccos(wide)
    assert th_w.max() == pytest.approx(th.max() + np.radians(2.0), abs=1e-9)
    assert th_w.min() == pytest.approx(th.min() - np.radians(2.0), abs=1e-9)
    # telecentric at 90 deg: one node at mu = 0
    tele = place(_scene(), _dense_cloud(200))
    np.testing.assert_allclose(render.single_scattering_mu_nodes(tele), [0.0], atol=1e-15)
    assert len(render.single_scattering_mu_nodes(tele, np.radians(1.0))) > 10
    with pytest.raises(render.RenderError, match="acceptance_half_angle_rad"):
        render.single_scattering_mu_nodes(tele, -0.1)


def test_beta_grid_is_the_per_droplet_sum_at_every_angle():
    """The deposited beta at every node and slab voxel equals an independent NGP sum of
    n dC_sca/dOmega / V (mitsuspray.optics.mie amplitudes used directly) at that angle."""
    scene = _perspective_scene()
    cloud = _thin_sheet_cloud(20)
    geom = place(scene, cloud)
    inp = render.prepare(cloud, scene, geometry=geom)
    med = inp.medium
    assert med.beta is not None and med.beta.shape[0] > 100
    lower = np.asarray(inp.grid_info["lower_frame_m"], float)
    h = float(inp.grid_info["voxel_m"][0])
    ijk = np.floor((geom.to_scene(cloud.position) - lower) / h).astype(int)
    m, nmed = complex(scene.relative_index()), float(scene.n_medium())
    x = np.pi * cloud.diameter * nmed / WL
    pick = np.array([0, len(med.beta_mu) // 3, len(med.beta_mu) - 1])
    s1, s2 = mie.amplitudes(m, x, med.beta_mu[pick])
    dcs = 0.5 * (np.abs(s1) ** 2 + np.abs(s2) ** 2) / (2 * np.pi * nmed / WL) ** 2
    shape = tuple(inp.grid_info["shape"])
    k0, nk = med.beta_k0, med.beta.shape[3]
    assert (ijk[:, 2] >= k0).all() and (ijk[:, 2] < k0 + nk).all()  # the layer lies in the slab
    for col, p in enumerate(pick):
        ref = np.zeros(shape)
        np.add.at(ref, tuple(ijk.T), cloud.count * dcs[:, col] / h**3)
        got = med.beta[p] / render.SCENE_UNIT_M  # stored per scene unit (mm)
        np.testing.assert_allclose(got, ref[:, :, k0:k0 + nk], rtol=2e-6, atol=1e-6 * ref.max())


def test_perspective_camera_thin_limit_matches_per_droplet_angles():
    """Optically thin layer, perspective camera (+-7.6 deg across the field): the image's
    radiance x object-plane pixel area equals sum n dC_sca/dOmega(theta_p) E D^2 / (depth_p^2
    cos gamma_p) with each parcel's own angle to the pinhole (interpolated nodes in the render)."""
    scene = _perspective_scene()
    cloud = _thin_sheet_cloud(40)
    geom = place(scene, cloud)
    inp = render.prepare(cloud, scene, geometry=geom)
    # 256 spp: each voxel holds ~1 parcel, and a pixel's share of it is a sampled area
    res = render.render_snapshot(cloud, scene, spp=256, seed=2, inputs=inp)
    v = geom.camera_position - cloud.position
    dist = np.linalg.norm(v, axis=1)
    mu_p = (v @ geom.e_sheet) / dist
    m, nmed = complex(scene.relative_index()), float(scene.n_medium())
    x = np.pi * cloud.diameter * nmed / WL
    dcs = np.empty(len(x))
    for i in range(len(x)):  # each parcel at its own angle (independent per-parcel Mie calls)
        a1, a2 = mie.amplitudes(m, x[i:i + 1], mu_p[i:i + 1])
        dcs[i] = 0.5 * (abs(a1[0, 0]) ** 2 + abs(a2[0, 0]) ** 2) / (2 * np.pi * nmed / WL) ** 2
    depth = -(v @ geom.forward)
    # A pixel's ray bundle at distance r along a ray at angle gamma off the optical axis has the
    # cross-section A_pix cos^3(gamma) r^2 / D^2, so sum L A_pix = I D^2 / (depth^2 cos gamma).
    cos_g = depth / dist
    ref = float((cloud.count * dcs * scene.sheet.irradiance_W_m2 * (geom.camera_distance_m / depth) ** 2
                 / cos_g).sum())
    got = float(res.image.sum() * geom.pixel_size_m**2)
    assert got == pytest.approx(ref, rel=3e-3)
    assert np.ptp(np.degrees(np.arccos(mu_p))) > 10  # the field really spans many ripples


def test_polarised_sheet_uses_the_polarised_cross_section():
    """Thin layer, telecentric camera, sheet polarised perpendicular to the scattering plane:
    the image total is sum n |S1(90 deg)|^2 / k^2 E (paper eq. 2), not the unpolarised value."""
    scene = scene_from_dict({
        "name": "polarised_test",
        "sheet": {"thickness_mm": 1.0, "profile": "tophat", "height_mm": 200.0,
                  "polarization": "perpendicular"},
        "camera": {"resolution": [64, 64], "field_of_view_mm": 40.0, "injector_in_frame": [0.5, 0.5]},
        "grid": {"voxel_size_mm": 0.5, "n_size_bins": 2, "kernel": "ngp"},
        "optics": {"n_mu": 4001, "sub_diameters": 16},
    })
    cloud = _thin_sheet_cloud(40)
    res = render.render_snapshot(cloud, scene, spp=256, seed=3)
    m, nmed = complex(scene.relative_index()), float(scene.n_medium())
    s1, s2 = mie.amplitudes(m, np.pi * cloud.diameter * nmed / WL, np.array([0.0]))
    k2 = (2 * np.pi * nmed / WL) ** 2
    perp = float((cloud.count * np.abs(s1[:, 0]) ** 2 / k2).sum())
    unpol = float((cloud.count * 0.5 * (np.abs(s1[:, 0]) ** 2 + np.abs(s2[:, 0]) ** 2) / k2).sum())
    got = float(res.image.sum() * res.geometry.pixel_size_m**2)
    assert abs(perp / unpol - 1) > 0.05  # the two differ: the check can fail
    assert got == pytest.approx(perp, rel=3e-3)


def test_classes_of_a_discrete_spray_are_exact_in_the_thin_limit():
    """48 discrete sizes in a thin layer (every droplet equally lit and seen): the size classes
    hold the snapshot's own diameters, so single scattering through them (exact_single=False)
    equals sum n dC_sca/dOmega(90 deg) E within 0.3 %. (In a dense cloud they cannot match per
    droplet: the few droplets nearest the sheet entry and the camera are not their classes'
    average; validation/results/optics_classes.md.)"""
    scene = scene_from_dict({
        "name": "classes_test",
        "sheet": {"thickness_mm": 1.0, "profile": "tophat", "height_mm": 200.0},
        "camera": {"resolution": [64, 64], "field_of_view_mm": 40.0, "injector_in_frame": [0.5, 0.5]},
        "grid": {"voxel_size_mm": 0.5, "n_size_bins": 4, "kernel": "ngp"},
        "optics": {"n_mu": 20001, "sub_diameters": 64},
    })
    thin = _thin_sheet_cloud(40)
    sizes = np.geomspace(5e-6, 50e-6, 48)
    i = np.argmin(np.abs(np.log(thin.diameter)[:, None] - np.log(sizes)[None]), axis=1)
    cloud = ParcelCloud(position=thin.position, diameter=sizes[i], count=thin.count,
                        origin=thin.origin, axis=thin.axis, source="thin-48-sizes")
    assert len(np.unique(cloud.diameter)) == 48
    inp = render.prepare(cloud, scene, exact_single=False)
    assert all(inp.optics.info["class_exact"])
    res = render.render_snapshot(cloud, scene, spp=256, seed=3, inputs=inp)
    m, nmed = complex(scene.relative_index()), float(scene.n_medium())
    s1, s2 = mie.amplitudes(m, np.pi * cloud.diameter * nmed / WL, np.array([0.0]))
    ref = float((cloud.count * 0.5 * (np.abs(s1[:, 0]) ** 2 + np.abs(s2[:, 0]) ** 2)).sum()
                / (2 * np.pi * nmed / WL) ** 2)
    assert res.image.sum() * res.geometry.pixel_size_m**2 == pytest.approx(ref, rel=3e-3)


def test_single_scattering_grid_too_large_names_the_scene_key():
    scene = _perspective_scene()
    cloud = _thin_sheet_cloud(8)
    geom = place(scene, cloud)
    from mitsuspray.optics import build_optics
    from mitsuspray.medium import GridTooLargeError, single_scattering_grid, voxelize

    grid = voxelize(cloud, build_optics(scene, cloud), geom)
    mu = render.single_scattering_mu_nodes(geom, np.radians(2.0))
    with pytest.raises(GridTooLargeError, match="grid.memory_limit_MB"):
        single_scattering_grid(cloud, grid, geom, mu, memory_limit_bytes=grid.nbytes + 1000)
    with pytest.raises(ValueError, match="ascending cosines"):
        single_scattering_grid(cloud, grid, geom, mu[::-1])


# ------------------------------------------------------------------ a lens's cone of angles
def test_prepare_spans_the_lens_cone_and_a_pinhole_beta_is_not_reused(dense):
    """A thin lens of acceptance half angle a sees each voxel over chief ray +- a, so the exact
    single scattering must be stored over at least 2a of scattering angle. prepare() does that
    by default; a grid prepared for a pinhole (one angle) handed to a lens render is rebuilt
    (the same image as the render's own), and pinhole inputs= are refused with a clear error
    instead of taking one angle for the whole cone."""
    _, cloud, _ = dense
    thin = with_overrides(_scene(res=48), {"camera.lens": "thin"})
    a = camera_acceptance_half_angle_rad(thin.camera)
    assert a > 0.01  # the scene's f/2.8 lens: about 1.5 deg
    geom = place(thin, cloud)
    inp = render.prepare(cloud, thin, geometry=geom)
    th = np.arccos(np.clip(inp.grid.beta_mu, -1, 1))
    assert np.ptp(th) >= 2 * a - 1e-9
    pin = render.prepare(cloud, thin, geometry=geom, acceptance_half_angle_rad=0.0)
    assert pin.grid.beta_mu.size == 1
    assert not render.beta_covers(pin.grid, inp.grid.beta_mu)
    n_c = float(geom.to_scene(np.asarray(geom.sheet_center, float)[None])[0, 2])
    slab = (n_c - thin.sheet.half_extent_m, n_c + thin.sheet.half_extent_m)
    assert render.beta_covers(inp.grid, inp.grid.beta_mu, slab, None)
    assert not render.beta_covers(inp.grid, inp.grid.beta_mu, slab, 0.3)  # made for unpolarised light
    own = render.render_snapshot(cloud, thin, spp=16, seed=3, geometry=geom).image
    reused = render.render_snapshot(cloud, thin, spp=16, seed=3, geometry=geom, grid=pin.grid).image
    np.testing.assert_array_equal(reused, own)
    with pytest.raises(render.RenderError, match="acceptance_half_angle_rad"):
        render.render_snapshot(cloud, thin, spp=16, seed=3, inputs=pin)


def test_thin_lens_single_scattering_is_the_aperture_average_of_tilted_pinhole_views():
    """A telecentric thin lens focused on the sheet sees each point over the directions of its
    aperture: the in-plane tilt of a uniform disk of half angle a follows the semicircle law,
    so its single-scattering image is the Gauss-Chebyshev (second kind) average of pinhole
    renders with the camera tilted by those angles about the spray axis (scattering angles
    90 deg + x). On the 1 ms sample the visible droplets scatter 8-16 % more at 88.5 deg
    than at 90 deg, so one stored angle for the cone (what a pinhole-prepared table gave) is
    several per cent off; the lens render must match the tilt average instead."""
    cloud = io.read_snapshot(io.sample_case_path(), time=1e-3)
    base = default_scene()
    a = math.degrees(render.lens_half_angle_rad(base))
    kw = dict(spp=32, seed=2, max_scattering_order=1, resolution=(160, 96))  # 0.6 mm pixels
    thin = render.render_snapshot(cloud, base, **kw).image
    n = 5
    i = np.arange(1, n + 1)
    x, w = a * np.cos(i * np.pi / (n + 1)), np.sin(i * np.pi / (n + 1)) ** 2
    w /= w.sum()
    tilted = sum(wi * render.render_snapshot(
        cloud, with_overrides(base, {"camera.lens": "pinhole", "camera.scattering_angle_deg": 90.0 + xi}), **kw).image
        for xi, wi in zip(x, w))
    chief = render.render_snapshot(cloud, with_overrides(base, {"camera.lens": "pinhole"}), **kw).image
    assert thin.sum() == pytest.approx(tilted.sum(), rel=0.01)
    rows = thin.shape[0] // 8 * 8
    bt, ba = (im[:rows].sum(1).reshape(-1, 8).sum(1) for im in (thin, tilted))
    lit = ba > 0.1 * ba.max()  # the dim nozzle bin: the lens's defocus moves light across its edge
    np.testing.assert_allclose(bt[lit], ba[lit], rtol=0.03)
    assert abs(chief.sum() / tilted.sum() - 1) > 0.03  # the chief ray alone is measurably off
