"""Physics of the render against independent references.

References: Beer-Lambert exp(-N C_ext L) and the single-scattering sum n C_sca p(theta) E with
C_ext, C_sca and p(theta) from the peer library miepython 3 (Prahl) run on the same input;
hard cases checked for finiteness and fireflies. All renders use the sheet integrator
(single scattering unless stated) on small images.
"""

from __future__ import annotations

import numpy as np
import pytest

import miepython  # peer library, in the [test] extra
from rt_reference import chandrasekhar_H  # tests/rt_reference.py

from mitsuspray import engine as render  # noqa: E402
from mitsuspray.parcels import ParcelCloud  # noqa: E402
from mitsuspray.scene import place, scene_from_dict  # noqa: E402

WL = 650e-9


def _scene(res=24, fov_mm=12.0, thickness_mm=2.0, voxel_mm=0.25, bins=1, n_mu=2001, order=1, **sheet):
    """A small scene; single scattering through a pinhole unless ``order`` says otherwise."""
    return scene_from_dict({
        "name": "physics_test",
        "sheet": {"thickness_mm": thickness_mm, "profile": "tophat", "height_mm": 200.0, **sheet},
        "camera": {"resolution": [res, res], "field_of_view_mm": fov_mm,
                   "injector_in_frame": [0.5, 0.5], "lens": "pinhole"},
        "grid": {"voxel_size_mm": voxel_mm, "n_size_bins": bins},
        "optics": {"n_mu": n_mu, "sub_diameters": 1},
        "integrator": {"spp": 4, "seed": 3, "max_scattering_order": order},
    })


def _lattice(lo, hi, spacing):
    """Regular lattice of points in the scene-frame box [lo, hi] (s, a, n), m."""
    axes = [np.arange(a + 0.5 * spacing, b, spacing) for a, b in zip(lo, hi)]
    g = np.meshgrid(*axes, indexing="ij")
    return np.stack([v.ravel() for v in g], axis=1)


def _cloud(q, diameter, count, origin=(0.0, 0.0, 0.0), axis=(0.0, 0.0, 1.0)):
    """ParcelCloud from scene-frame points q (s, a, n) with origin 0 and axis +z.

    place() with axis +z gives e_sheet = +x, e_axis = +z, e_normal = e_sheet x e_axis = -y.
    """
    e_s, e_a = np.array([1.0, 0, 0]), np.array([0, 0, 1.0])
    e_n = np.cross(e_s, e_a)
    pos = np.asarray(origin) + q[:, :1] * e_s + q[:, 1:2] * e_a + q[:, 2:3] * e_n
    n = len(q)
    return ParcelCloud(position=pos, diameter=np.broadcast_to(diameter, (n,)).copy(),
                       count=np.broadcast_to(count, (n,)).copy(), origin=np.asarray(origin, float),
                       axis=np.asarray(axis, float), source="test-lattice")


def _mie(scene, d):
    """(C_ext, C_sca, p(90 deg) in 1/sr) from miepython for the scene's droplet and ambient.

    p(90 deg) is averaged over the phase table's cell around mu = 0 (width 2/(n_mu - 1)),
    which is what a tabulated phase function holds: for x >~ 100 the Mie pattern near 90 deg
    oscillates on scales finer than any practical table (and than a camera's aperture)."""
    n_drop, n_med = scene.n_droplet(), scene.n_medium()
    qext, qsca, _, _ = miepython.efficiencies(n_drop, d, WL, n_env=n_med)
    area = np.pi * d**2 / 4
    x = np.pi * d * n_med / WL
    half = 1.0 / (scene.optics.n_mu - 1)
    mu = np.linspace(-half, half, 2001)
    p = miepython.i_unpolarized(n_drop / n_med, x, mu, norm="one")
    p90 = float(np.trapezoid(p, mu) / (2 * half))
    return float(qext) * area, float(qsca) * area, p90


class MieOptics:
    """A one-class optics table built from miepython alone (the peer library), so these
    tests check the renderer against an independent Mie implementation, not against
    mitsuspray.optics. Phase: miepython's unpolarised p(mu) (norm 'one', 1/sr) on a uniform
    mu grid, renormalised by the trapezoid rule like any tabulated phase function."""

    def __init__(self, scene, d, n_mu=4001):
        self.d = float(d)
        self.c_ext1, self.c_sca1, _ = _mie(scene, d)
        self.n_bins = 1
        self.truncation_deg = 0.0
        self.mu = np.linspace(-1.0, 1.0, n_mu)
        x = np.pi * d * scene.n_medium() / WL
        p = miepython.i_unpolarized(scene.n_droplet() / scene.n_medium(), x, self.mu, norm="one")
        self.phase = np.asarray(p, float)[None, :]
        self.c_ext_eff = np.array([self.c_ext1])
        self.c_sca_eff = np.array([self.c_sca1])

    def p90(self):
        return float(self.phase[0, (len(self.mu) - 1) // 2])

    def parcel_cross_sections(self, diameter_m, truncated=True):
        d = np.asarray(diameter_m, float)
        if not np.allclose(d, self.d, rtol=1e-12):
            raise ValueError("MieOptics is monodisperse")
        return np.full(d.shape, self.c_ext1), np.full(d.shape, self.c_sca1)

    def bin_index(self, diameter_m):
        return np.zeros(np.shape(diameter_m), dtype=np.intp)


_MIE_CACHE: dict = {}


def _mie_optics(scene, d):
    key = (id(scene), float(d))
    if key not in _MIE_CACHE:
        _MIE_CACHE[key] = MieOptics(scene, d)
    return _MIE_CACHE[key]


def _render(cloud, scene, spp=4, seed=3, **kw):
    if "optics" not in kw and len(np.unique(cloud.diameter)) == 1:
        kw["optics"] = _mie_optics(scene, float(cloud.diameter[0]))
    return render.render_snapshot(cloud, scene, spp=spp, seed=seed, **kw)


# A thin target in the sheet (|n| < 0.5 mm), laterally over the central 8 x 8 mm.
TARGET = ((-4e-3, -4e-3, -0.5e-3), (4e-3, 4e-3, 0.5e-3))


def _target(d, count, spacing=0.125e-3):
    return _lattice(*TARGET, spacing), d, count


@pytest.fixture(scope="module")
def scene():
    return _scene()


def test_thin_cloud_absolute_radiance(scene):
    """Optically thin monodisperse cloud: sum over the image of L * A_pixel equals
    sum over parcels of n C_sca p(90 deg) E (W/sr), E = the sheet's irradiance."""
    d = 10e-6
    q, _, _ = _target(d, 1.0)
    count = 0.005  # droplets per parcel (< 1, as OpenFOAM allows); tau < 2e-3 on all paths
    cloud = _cloud(q, d, count)
    res = _render(cloud, scene)
    c_ext, c_sca, p90 = _mie(scene, d)
    assert _mie_optics(scene, d).p90() == pytest.approx(p90, rel=2e-3)  # table vs point value
    geo = res.geometry
    power = res.image.sum() * geo.pixel_size_m**2  # W/sr (per unit E = 1 W/m^2)
    expected = len(q) * count * c_sca * p90 * scene.sheet.irradiance_W_m2
    # tau < 2e-3 along sheet and camera paths: remove it from the comparison exactly enough
    n_density = count / (0.125e-3) ** 3
    tau_sheet = n_density * c_ext * 8e-3  # across the whole target along the sheet
    assert tau_sheet < 5e-3
    assert power == pytest.approx(expected, rel=1e-2)


def test_two_diameters_scale_as_csca_p90(scene):
    """Same positions and counts, two diameters: image sums in the ratio of C_sca p(90)."""
    out = []
    for d in (5e-6, 30e-6):
        q, _, _ = _target(d, 1.0)
        out.append(_render(_cloud(q, d, 0.001), scene).image.sum())  # tau < 0.01
    def block_transmittance(c_ext, count=0.001, spacing=0.125e-3, ls=8e-3, ln=1e-3):
        # mean of exp(-sigma s) exp(-sigma n) over the uniform block (sheet path s, camera n)
        sig = count / spacing**3 * c_ext
        return (-np.expm1(-sig * ls) / (sig * ls)) * (-np.expm1(-sig * ln) / (sig * ln))

    ref = [(_mie(scene, d)[1] * _mie(scene, d)[2] * block_transmittance(_mie(scene, d)[0]))
           for d in (5e-6, 30e-6)]
    assert out[1] / out[0] == pytest.approx(ref[1] / ref[0], rel=3e-3)


@pytest.mark.parametrize("tau", [0.5, 5.0, 20.0])
def test_droplet_slab_between_sheet_and_camera_dims_by_beer_lambert(scene, tau):
    """A laterally uniform droplet slab between the sheet and the camera (outside the sheet)
    dims every pixel behind it by exp(-N C_ext L) -- also for an optically thick tau = 20."""
    d = 8e-6
    c_ext, _, _ = _mie(scene, d)
    qt, _, _ = _target(d, 1.0)
    target = _cloud(qt, d, 0.2)
    # slab: n in [2, 4] mm (camera side, e_normal points to the camera), laterally beyond the
    # target's view so that every target pixel looks through uniform slab
    spacing = 0.125e-3
    slab_q = _lattice((-5.5e-3, -5.5e-3, 2e-3), (5.5e-3, 5.5e-3, 4e-3), spacing)
    L = 2e-3
    N = tau / (c_ext * L)  # droplets per m^3
    count = N * spacing**3
    both = ParcelCloud(position=np.concatenate([target.position, _cloud(slab_q, d, 1).position]),
                       diameter=np.full(len(qt) + len(slab_q), d),
                       count=np.concatenate([target.count, np.full(len(slab_q), count)]),
                       origin=target.origin, axis=target.axis, source="target+slab")
    a = _render(target, scene, resolution=None).image
    b = _render(both, scene).image
    rows = slice(8, 16)  # central pixels: target region (8 mm of 12 mm FOV -> px 4..20)
    ratio = b[rows, rows].sum() / a[rows, rows].sum()
    expected = np.exp(-N * c_ext * L)  # Beer-Lambert with miepython's C_ext
    assert np.isfinite(b).all()
    assert ratio == pytest.approx(expected, rel=2e-3)


@pytest.mark.filterwarnings("ignore:.*field of view")  # the upstream slab is outside the view on purpose
def test_sheet_extinction_along_the_sheet(scene):
    """A slab upstream in the sheet's path (s < target, outside the view) dims the target by
    exp(-N C_ext L): the sheet transmittance is taken through the whole medium."""
    d = 8e-6
    c_ext, _, _ = _mie(scene, d)
    qt, _, _ = _target(d, 1.0)
    target = _cloud(qt, d, 0.2)
    spacing = 0.125e-3
    slab_q = _lattice((-9e-3, -5e-3, -1.5e-3), (-7e-3, 5e-3, 1.5e-3), spacing)  # left of view
    tau = 1.5
    N = tau / (c_ext * 2e-3)
    both = ParcelCloud(position=np.concatenate([target.position, _cloud(slab_q, d, 1).position]),
                       diameter=np.full(len(qt) + len(slab_q), d),
                       count=np.concatenate([target.count, np.full(len(slab_q), N * spacing**3)]),
                       origin=target.origin, axis=target.axis, source="target+upstream slab")
    a = _render(target, scene).image
    b = _render(both, scene).image
    c = slice(8, 16)
    assert b[c, c].sum() / a[c, c].sum() == pytest.approx(np.exp(-tau), rel=2e-3)


def test_fixed_seed_reproduces_the_image(scene):
    q, _, _ = _target(10e-6, 1.0)
    cloud = _cloud(q + np.random.default_rng(0).normal(0, 1e-4, q.shape), 10e-6, 1.0)
    a = _render(cloud, scene, seed=11).image
    b = _render(cloud, scene, seed=11).image
    c = _render(cloud, scene, seed=12).image
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)


def _hard_cloud(seed=0, core_count=2e5):
    """Dense core (tau >> 10 across), a sparse tip (one parcel per many voxels), diameters
    1-400 um together, fractional droplet counts (OpenFOAM nParticle < 1)."""
    rng = np.random.default_rng(seed)
    core = rng.normal(0, 0.8e-3, (3000, 3)) * [1, 3, 1]
    tip = np.column_stack([rng.uniform(-3e-3, 3e-3, 60), rng.uniform(3e-3, 5.5e-3, 60),
                           rng.uniform(-3e-3, 3e-3, 60)])
    q = np.concatenate([core, tip])
    d = np.exp(rng.uniform(np.log(1e-6), np.log(400e-6), len(q)))
    count = np.concatenate([np.full(len(core), core_count) * (10e-6 / np.maximum(d[:3000], 1e-6)) ** 2,
                            rng.uniform(0.05, 0.9, len(tip))])
    return _cloud(q, d, count)


def test_hard_cases_finite_and_no_fireflies():
    """Hard cases together: optical depth >> 10, a sparse tip, 1-400 um, nParticle < 1 in one
    snapshot: finite image, no fireflies (pixel noise between two seeds small and the brightest
    pixel not an outlier of its neighbourhood).  Sheltering itself is measured on a uniform block in
    test_dense_block_shelters_its_far_half_by_beer_lambert."""
    scene = _scene(res=32, bins=6, n_mu=4001)
    cloud = _hard_cloud()
    inputs = render.prepare(cloud, scene)
    assert inputs.grid_info["max_optical_depth_normal"] > 10
    assert inputs.grid_info["max_optical_depth_sheet"] > 10
    runs = {spp: [render.render_snapshot(None, inputs=inputs, spp=spp, seed=s).image
                  for s in (1, 2)] for spp in (8, 128)}
    for imgs in runs.values():
        assert all(np.isfinite(im).all() and (im >= 0).all() for im in imgs)
    ref = 0.5 * (runs[128][0] + runs[128][1])
    lit = ref > 0.05 * ref.max()
    assert lit.sum() > 20
    # Noise between seeds must fall like 1/sqrt(spp) (16x spp -> 4x less); a firefly that
    # does not average out would keep the difference high.
    d8 = np.abs(runs[8][0] - runs[8][1])[lit].mean() / ref[lit].mean()
    d128 = np.abs(runs[128][0] - runs[128][1])[lit].mean() / ref[lit].mean()
    print(f"hard case: mean |seed difference| / mean = {d8:.3f} (8 spp), {d128:.3f} (128 spp)")
    assert d128 < 0.4 * d8
    assert d128 < 0.2
    # converged image: the brightest pixel is not an isolated spike
    assert ref.max() / np.percentile(ref[lit], 95) < 5.0


def test_dense_block_shelters_its_far_half_by_beer_lambert():
    """A uniform monodisperse block, optical depth 4 across it along the sheet: the sheet
    light reaching depth s into the block is exp(-sigma s) (Beer-Lambert with miepython's
    C_ext), so with single scattering the image column at s is, up to a factor common to all
    columns (the camera path crosses the same block thickness everywhere), proportional to
    exp(-sigma s), and the far half is dimmer than the near half by exp(-sigma Delta) for
    columns Delta apart.  The sheet (0.5 mm) lies well inside the block (3 mm) so that the
    lit droplets sit where the cloud-in-cell medium is uniform across the sheet."""
    scene = _scene(res=32, thickness_mm=0.5)
    d, spacing = 8e-6, 0.125e-3
    c_ext, _, _ = _mie(scene, d)
    sigma = 500.0  # 1/m: tau = 4 across the 8 mm block, 0.19 per 0.375 mm pixel
    q = _lattice((-4e-3, -4e-3, -1.5e-3), (4e-3, 4e-3, 1.5e-3), spacing)
    res = _render(_cloud(q, d, sigma / c_ext * spacing**3), scene, spp=8, max_scattering_order=1)
    geo = res.geometry
    # (the gaussian kernel's weights, from erf differences, sum to 1 within ~1e-9)
    assert res.metadata["grid"]["max_optical_depth_sheet"] == pytest.approx(4.0, rel=1e-7)
    cols = np.arange(geo.image_shape[1])
    s_col = geo.to_scene(geo.pixel_to_world(np.full(len(cols), 16.0), cols + 0.5))[:, 0]
    # the sheet runs along +s (it enters the block at s = -4 mm); rows well inside the block
    rows = np.abs(geo.to_scene(geo.pixel_to_world(np.arange(32) + 0.5, np.full(32, 16.0)))[:, 1]) < 3e-3
    column = res.image[rows].sum(axis=0)
    near = np.nonzero((s_col > -3.6e-3) & (s_col < 0))[0]
    shift = 10  # pixels between a near column and its far partner (3.75 mm)
    far = near + (shift if s_col[-1] > s_col[0] else -shift)  # the partner farther along +s
    delta = float(np.mean(s_col[far] - s_col[near]))
    assert delta == pytest.approx(shift * geo.pixel_size_m, rel=1e-9) and len(near) >= 8
    ratio = column[far].sum() / column[near].sum()
    print(f"far / near half: {ratio:.4f}, Beer-Lambert exp(-sigma Delta) = {np.exp(-sigma * delta):.4f}")
    assert ratio == pytest.approx(np.exp(-sigma * delta), rel=0.01)  # measured 0.1533 vs 0.1534
    # and column by column: the decay constant of a straight-line fit of log(column) vs s
    inner = (s_col > -3.6e-3) & (s_col < 3.6e-3)
    slope = np.polyfit(s_col[inner], np.log(column[inner]), 1)[0]
    assert -slope == pytest.approx(sigma, rel=0.01)


# ------------------------------------------------------------ multiple scattering, closed form
def _semi_infinite(omega, order, spp=256, roulette_order=None):
    """A homogeneous isotropic medium 200 mean free paths deep and wide, lit at normal incidence
    by the sheet (thicker than the medium), seen at 120 deg (mu = 0.5 from the surface normal)."""
    from types import SimpleNamespace

    sc = scene_from_dict({"name": "semi-infinite", "sheet": {"thickness_mm": 1000.0, "height_mm": 1000.0},
                          "camera": {"resolution": [8, 8], "field_of_view_mm": 4.0,
                                     "injector_in_frame": [0.5, 0.5], "scattering_angle_deg": 120.0,
                                     "lens": "pinhole"}})
    geo = place(sc, None, origin=[0, 0, 0], axis=[0, 0, 1], check=False)
    sigma = 1000.0  # 1/m: mean free path 1 mm
    sig_t = np.full((8, 8, 8), sigma)
    mu = np.linspace(-1, 1, 201)
    iso = SimpleNamespace(mu=mu, phase=np.full((1, 201), 1 / (4 * np.pi)), n_bins=1, truncation_deg=0.0)
    inp = render.inputs_from_arrays(geo, sc, sig_t, omega * sig_t, [0.0, -0.1, -0.1], 25e-3, iso)
    # the camera-side walk: a 4 mm field on a 200 mm medium is where it is strong, and light
    # tracing from the whole lit face would spend nearly every photon out of view
    r = render.render_snapshot(None, inputs=inp, spp=spp, seed=1, max_scattering_order=order,
                               roulette_order=order if roulette_order is None else roulette_order,
                               estimator="camera")
    return r.image.mean(), r.image.std() / np.sqrt(r.image.size)


@pytest.mark.parametrize("omega,order,roulette", [(0.8, 40, None), (0.99, 1500, None), (0.8, 200, 3)])
def test_multiple_scattering_matches_chandrasekhar(omega, order, roulette):
    """Reflected radiance of a semi-infinite isotropic medium, all orders, collimated normal
    incidence E = 1 W/m^2, exit cosine mu = 0.5: I = omega E/(4 pi) mu0/(mu + mu0) H(mu) H(mu0)
    (Chandrasekhar 1960, eq. IV.(62)); orders beyond ``order`` are < 1e-4 of it."""
    H = chandrasekhar_H(omega)
    mu0, mu_v = 1.0, 0.5
    exact = omega / (4 * np.pi) * mu0 / (mu_v + mu0) * H(mu_v) * H(mu0)
    single = omega / (4 * np.pi) * mu0 / (mu_v + mu0)
    one, _ = _semi_infinite(omega, 1, spp=16)
    assert one == pytest.approx(single, rel=1e-3)  # single scattering alone, exact
    val, err = _semi_infinite(omega, order, roulette_order=roulette)  # roulette: unbiased
    assert abs(val - exact) < 4 * err + 1e-3 * exact
    assert val / single > 2.0  # multiple scattering dominates here


def test_energy_conservation_albedo_one():
    """Albedo 1: a semi-infinite conservative medium. H(1) of the iteration reproduces
    Chandrasekhar's tabulated 2.9078 (Radiative Transfer, Table XI); the render's reflected
    radiance (10000 orders, 200 mfp wide) approaches omega = 1's exact value within 3 % (the
    remainder: paths longer than 10000 scatterings and lateral escape). A walk that lost only
    1 % of its energy per scattering (the omega = 0.99 value) would read 23 % lower."""
    H = chandrasekhar_H(1.0)
    assert H(1.0) == pytest.approx(2.9078, abs=2e-3)
    exact = 1 / (4 * np.pi) * 1 / 1.5 * H(0.5) * H(1.0)
    lossy = chandrasekhar_H(0.99)
    lossy_exact = 0.99 / (4 * np.pi) / 1.5 * lossy(0.5) * lossy(1.0)
    val, err = _semi_infinite(1.0, 10000)
    print(f"albedo 1: render {val:.5g} +- {err:.2g}, exact {exact:.5g}, omega 0.99 {lossy_exact:.5g}")
    assert val == pytest.approx(exact, rel=3e-2)
    assert val > lossy_exact * 1.15


def test_hard_cases_multiple_scattering_full_phase():
    """The default physics (every order, full Mie tables of 1-400 um droplets, thin lens) on
    the hard snapshot: optical depth ~20 across the core, a sparse tip, nParticle < 1. Finite
    and non-negative; the seed-to-seed difference falls as spp grows (16 -> 256: 0.25 for a
    finite variance; measured 0.30 with the field estimator at 1024 photons per spp, 0.34 with the
    hybrid estimator, 0.55 with the camera-side walk
    alone, whose 400 um classes keep a heavy tail, see validation/results/ms_variance.md); the
    brightest pixel of the mean is not an isolated
    spike; multiple scattering is a large share of the light."""
    scene = _scene(res=24, bins=6, n_mu=20001, order=256)
    scene = scene_from_dict({**scene.raw, "camera": {**scene.raw["camera"], "lens": "thin"},
                             "integrator": {**scene.raw.get("integrator", {}), "field_photons_per_spp": 1024}})
    cloud = _hard_cloud(core_count=400.0)
    inputs = render.prepare(cloud, scene)
    tau = inputs.grid_info["max_optical_depth_normal"]
    assert 12 < tau < 40, tau
    assert inputs.grid_info["max_optical_depth_sheet"] > 10
    runs = {spp: [render.render_snapshot(None, inputs=inputs, spp=spp, seed=s).image
                  for s in (1, 2, 3, 4)] for spp in (16, 256)}
    for imgs in runs.values():
        assert all(np.isfinite(im).all() and (im >= 0).all() for im in imgs)
    ref = np.mean(runs[256], axis=0)
    lit = ref > 0.05 * ref.max()
    assert lit.sum() > 20

    def spread(ims):  # mean |seed difference| / mean over the lit pixels, two pairs
        return np.mean([np.abs(ims[0] - ims[1])[lit].mean(), np.abs(ims[2] - ims[3])[lit].mean()]) \
            / ref[lit].mean()

    d16, d256 = spread(runs[16]), spread(runs[256])
    print(f"hard case MS: tau {tau:.1f}, |seed difference| / mean = {d16:.3f} (16 spp), {d256:.3f} (256 spp)")
    assert d256 < 0.7 * d16
    assert ref.max() / np.percentile(ref[lit], 95) < 5.0
    ss = render.render_snapshot(None, inputs=inputs, spp=16, seed=1, max_scattering_order=1).image
    assert ref.sum() > 1.2 * ss.sum()


def test_thin_lens_blurs_out_of_focus_light_by_the_acceptance_cone():
    """A small lit cluster 4 mm in front of the focal plane (the sheet mid-plane) images as a
    disk of radius 4 mm x tan(a) with a thin lens (geometric optics of a lens focused on the
    sheet), and as a point with the pinhole; in focus, both give the same image position.
    f/1 at magnification 1: tan(a) = 1 / (2 N (1 + 1/M)) = 0.25 -> radius 1 mm."""
    def scene_for(lens):
        return scene_from_dict({
            "name": "lens", "sheet": {"thickness_mm": 12.0, "profile": "tophat", "height_mm": 200.0},
            "camera": {"resolution": [48, 48], "field_of_view_mm": 4.8, "injector_in_frame": [0.5, 0.5],
                       "lens": lens, "f_number": 1.0, "magnification": 1.0},
            "grid": {"voxel_size_mm": 0.05, "n_size_bins": 1},
            "optics": {"n_mu": 2001, "sub_diameters": 1},
            "integrator": {"max_scattering_order": 1}})
    rng = np.random.default_rng(2)
    q = rng.normal(0, 0.03e-3, (300, 3)) + [0.0, 0.0, 4e-3]  # (s, a, n): 4 mm toward the camera
    cloud = _cloud(q, 5e-6, 10.0)
    radii = {}
    for lens in ("pinhole", "thin"):
        img = render.render_snapshot(cloud, scene_for(lens), spp=64, seed=1).image
        r, c = np.indices(img.shape) + 0.5
        w = img / img.sum()
        r0, c0 = (w * r).sum(), (w * c).sum()
        radii[lens] = float(np.sqrt(2 * (w * ((r - r0) ** 2 + (c - c0) ** 2)).sum()) * 0.1)  # mm
    print(f"out-of-focus cluster: image radius pinhole {radii['pinhole']:.3f} mm, thin {radii['thin']:.3f} mm")
    assert radii["pinhole"] < 0.15
    assert radii["thin"] == pytest.approx(1.0, rel=0.12)
