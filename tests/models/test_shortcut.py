"""Shortcut models: splatting, sheltering rank, isolated-parcel filter, eq. 12, raw, incoherent."""

import numpy as np
import pytest

from mitsuspray.optics import cache
from mitsuspray.models import neighbours as N
from mitsuspray.models import eq12 as EQ12
from mitsuspray.models import incoherent as INC
from mitsuspray.models import neighbours as NB
from mitsuspray.models import projection as PROJ
from mitsuspray.models import raw as RAW
from mitsuspray.parcels import ParcelCloud
from mitsuspray.synthetic import synthetic_spray


@pytest.fixture(autouse=True, scope="module")
def _private_cache(tmp_path_factory):
    # build_optics (incoherent model) caches its tables on disk: keep them out of ~/.cache.
    with cache.settings(root=tmp_path_factory.mktemp("shortcut-cache"), enabled=True):
        yield


class OrthoGeometry:
    """A telecentric test camera: spray axis +z -> +row, sheet along +x -> +col, camera on +y.

    Stands in for mitsuspray.scene.SceneGeometry (same attribute names) so these tests do not
    depend on the scene module; pixel [i, j] covers [i, i+1) x [j, j+1).
    """

    def __init__(self, shape=(64, 48), px=1e-3, row0=4.0, col0=24.0, sheet_half=0.5e-3, E0=2.0):
        self.image_shape = shape
        self.pixel_size_m = px
        self.row0, self.col0 = row0, col0
        self.sheet_half, self.E0 = sheet_half, E0
        self.injector_px = (row0, col0)
        self.axis_px = (1.0, 0.0)
        self.scattering_angle_rad = np.pi / 2

    def project(self, p, depth=False):
        p = np.asarray(p, float)
        r, c = self.row0 + p[:, 2] / self.pixel_size_m, self.col0 + p[:, 0] / self.pixel_size_m
        return (r, c, 1.0 - p[:, 1]) if depth else (r, c)

    def sheet_irradiance(self, p):
        return np.where(np.abs(np.asarray(p)[:, 1]) <= self.sheet_half, self.E0, 0.0)


def cloud_of(pos, d=10e-6, n=1.0):
    pos = np.asarray(pos, float)
    k = len(pos)
    return ParcelCloud(position=pos, diameter=np.full(k, d), count=np.broadcast_to(n, (k,)).astype(float),
                       origin=(0, 0, 0), axis=(0, 0, 1))


def test_splat_conserves_and_places():
    rng = np.random.default_rng(0)
    r = rng.uniform(2, 30, 1000)
    c = rng.uniform(2, 20, 1000)
    w = rng.random(1000)
    for kernel in ("bilinear", "pixel"):
        img = PROJ.splat(r, c, w, (32, 24), kernel)
        assert img.sum() == pytest.approx(w.sum(), rel=1e-12)
    img = PROJ.splat(np.array([5.5]), np.array([7.5]), np.array([3.0]), (10, 10), "bilinear")
    assert img[5, 7] == 3.0 and img.sum() == 3.0  # a point at a pixel centre stays in it
    img = PROJ.splat(np.array([5.0]), np.array([7.5]), np.array([2.0]), (10, 10), "bilinear")
    assert img[4, 7] == img[5, 7] == 1.0  # on the border between two pixels: half each
    img = PROJ.splat(np.array([5.9, -3.0]), np.array([7.1, 2.0]), np.array([1.0, 9.0]), (10, 10), "pixel")
    assert img[5, 7] == 1.0 and img.sum() == 1.0  # the out-of-frame point is dropped
    with pytest.raises(PROJ.ShortcutError, match="kernel"):
        PROJ.splat(r, c, w, (32, 24), "gauss")


def test_raw_image_is_mass():
    geo = OrthoGeometry()
    cloud = synthetic_spray(2000, penetration_m=0.04, seed=2)
    img = RAW.raw_image(cloud, geo)
    assert img.shape == geo.image_shape
    # All parcels are inside the 64 x 48 mm field: the image holds the whole liquid mass.
    assert img.sum() == pytest.approx(cloud.liquid_mass, rel=1e-10)


def test_shelter_rank_matches_brute_force():
    rng = np.random.default_rng(3)
    r = rng.uniform(0, 4, 300)
    c = rng.uniform(0, 4, 300)
    z = rng.random(300)
    rank = NB.shelter_rank(r, c, z, bin_px=1.0)
    same = (np.floor(r)[:, None] == np.floor(r)[None, :]) & (np.floor(c)[:, None] == np.floor(c)[None, :])
    brute = (same & (z[None, :] < z[:, None])).sum(axis=1)
    np.testing.assert_array_equal(rank, brute)
    rank2 = NB.shelter_rank(r, c, z, bin_px=2.0)
    same2 = (np.floor(r / 2)[:, None] == np.floor(r / 2)[None, :]) & (np.floor(c / 2)[:, None] == np.floor(c / 2)[None, :])
    np.testing.assert_array_equal(rank2, (same2 & (z[None, :] < z[:, None])).sum(axis=1))
    np.testing.assert_allclose(EQ12.sheltering_factor([0, 1, 3], "geometric", 0.5), [1, 0.5, 0.125])
    np.testing.assert_allclose(EQ12.sheltering_factor([0, 1, 3], "inverse"), [1, 0.5, 0.25])


def test_isolated_filter_matches_brute_force():
    rng = np.random.default_rng(4)
    pos = rng.normal(0, 1e-3, (400, 3))
    pos[:5] += 0.02  # five parcels moved far from the core and (below) from each other
    pos[:5] += rng.uniform(0, 0.05, (5, 3))
    radius = 0.4e-3
    dist = np.linalg.norm(pos[:, None] - pos[None], axis=-1)
    neighbours = (dist <= radius).sum(axis=1) - 1
    for k in (1, 2, 3):
        np.testing.assert_array_equal(NB.isolated_parcel_mask(pos, radius, k), neighbours < k)
    assert NB.isolated_parcel_mask(pos[:5], radius, 2).all()
    assert not NB.isolated_parcel_mask(pos, radius, 0).any()


def test_eq12_two_parcels_one_pixel():
    # Two parcels in one pixel, one behind the other; P(D) = 1 via phase_of_diameter.
    # eq. (11): n = 2 -> n^2/2 + n = 4; eq. (12): I = sqrt(gamma * P * 4).
    geo = OrthoGeometry()
    pos = [[0.0, 0.0, 0.01], [0.0, -0.2e-3, 0.01]]  # second is farther from the camera (+y side)
    cloud = cloud_of(pos, n=2.0)
    img = EQ12.eq12_image(cloud, geo, phase_of_diameter=np.ones_like, gamma_step=0.5,
                       filter_min_neighbours=0, kernel="pixel")
    assert img[14, 24] == pytest.approx(np.sqrt(4.0) + np.sqrt(0.5 * 4.0))
    assert img.sum() == pytest.approx(img[14, 24])
    inv = EQ12.eq12_image(cloud, geo, phase_of_diameter=np.ones_like, gamma_rule="inverse",
                       filter_min_neighbours=0, kernel="pixel")
    assert inv[14, 24] == pytest.approx(2.0 + np.sqrt(0.5 * 4.0))


def test_eq12_filter_and_sheet_only():
    geo = OrthoGeometry()
    core = np.random.default_rng(5).normal([0, 0, 0.02], 0.3e-3, (200, 3))
    lone = np.array([[0.0, 0.0, 0.05]])
    cloud = cloud_of(np.vstack([core, lone]))
    parts = EQ12.eq12_parcel_intensity(cloud, geo, EQ12.Eq12Params(filter_radius_m=1e-3, filter_min_neighbours=2),
                                    phase_of_diameter=np.ones_like)
    assert parts["keep"][:200].all() and not parts["keep"][200]
    img = EQ12.eq12_image(cloud, geo, phase_of_diameter=np.ones_like, filter_radius_m=1e-3)
    assert img[50:56].sum() == 0.0  # the lone parcel at z = 50 mm is gone
    kept = EQ12.eq12_parcel_intensity(cloud, geo, EQ12.Eq12Params(sheet_only=True, filter_min_neighbours=0),
                                   phase_of_diameter=np.ones_like)["keep"]
    np.testing.assert_array_equal(kept, np.abs(cloud.position[:, 1]) <= geo.sheet_half)
    with pytest.raises(PROJ.ShortcutError, match="gamma_step"):
        EQ12.Eq12Params(gamma_step=0.0)


def test_eq12_sheltering_dims_the_far_side_only():
    # A dense slab at y in [-1, 1] mm seen from +y: parcels behind more parcels get lower gamma.
    geo = OrthoGeometry()
    rng = np.random.default_rng(6)
    pos = np.column_stack([rng.uniform(-3e-3, 3e-3, 5000), rng.uniform(-1e-3, 1e-3, 5000),
                           rng.uniform(0.01, 0.02, 5000)])
    parts = EQ12.eq12_parcel_intensity(cloud_of(pos), geo, EQ12.Eq12Params(filter_min_neighbours=0),
                                    phase_of_diameter=np.ones_like)
    # Analytic expectation: the 1 mm pixel bins tile the slab's 6 x 10 mm face exactly (60
    # bins), so each of the other 4999 parcels shares a parcel's bin with probability 1/60 and
    # lies in front of it with probability u = (1 mm - y) / 2 mm; the geometric rule gives
    # E[gamma | u] = E[0.9^k] = (1 - 0.1 u / 60)^4999, averaged here over each group's u range.
    # Measured on seeds 6-9: within 3 % (near), 7 % (far), 6 % (middle) of it.
    def expected(y_lo, y_hi):
        u = np.linspace((1e-3 - y_hi) / 2e-3, (1e-3 - y_lo) / 2e-3, 2001)
        return float(np.trapezoid((1 - 0.1 * u / 60) ** 4999, u) / (u[-1] - u[0]))

    g, y = parts["gamma"], pos[:, 1]
    near, middle, far = y > 0.5e-3, np.abs(y) < 0.25e-3, y < -0.5e-3
    assert g[near].mean() == pytest.approx(expected(0.5e-3, 1e-3), rel=0.05)
    assert g[middle].mean() == pytest.approx(expected(-0.25e-3, 0.25e-3), rel=0.10)
    assert g[far].mean() == pytest.approx(expected(-1e-3, -0.5e-3), rel=0.15)
    assert g[near].mean() / g[far].mean() > 400  # exp(6.25) = 520 expected: sheltering is strong
    assert g.max() == 1.0 and (g > 0).all()


def test_eq12_mie_phase_against_miepython():
    import miepython  # peer library, in the [test] extra

    geo = OrthoGeometry()
    d = np.array([2e-6, 10e-6, 40e-6])
    cloud = cloud_of([[0, 0, 0.01], [0, 0, 0.02], [0, 0, 0.03]])
    cloud = ParcelCloud(position=cloud.position, diameter=d, count=np.ones(3))
    m, wl = 1.3915, 650e-9
    parts = EQ12.eq12_parcel_intensity(cloud, geo, EQ12.Eq12Params(filter_min_neighbours=0, n_table=20000),
                                    m=m, wavelength_m=wl, n_medium=1.0)
    # Reference: miepython 3.3 (peer library): dC_sca/dOmega = p(90 deg) C_sca with p the
    # unpolarised phase function normalised to 1 over 4 pi sr (norm="one") and
    # C_sca = Q_sca pi d^2 / 4.
    x = np.pi * d / wl
    ref = []
    for xi, di in zip(x, d):
        s1, s2 = miepython.S1_S2(m, xi, np.array([0.0]), norm="one")
        qsca = miepython.efficiencies_mx(m, xi)[1]
        ref.append((abs(s1[0]) ** 2 + abs(s2[0]) ** 2) / 2 * qsca * np.pi * di**2 / 4)
    # The table interpolates in log D; 20000 points over ~1 decade resolve the ripple to ~1 %.
    np.testing.assert_allclose(parts["P"], ref, rtol=0.03)


# ------------------------------------------------------------------ incoherent (absolute)
def _small_scene():
    from mitsuspray import scene

    return scene.load_scene(scene.scenes_dir() / "small_test.toml")


def _scene_cloud(geo, q, d, n):
    """Parcels at scene-frame coordinates q (s along the sheet, a along the axis, n normal)."""
    q = np.asarray(q, float)
    return ParcelCloud(position=geo.to_world(q), diameter=np.full(len(q), d), count=np.full(len(q), n),
                       origin=geo.origin, axis=geo.e_axis)


def test_incoherent_thin_cloud_matches_analytic_single_scattering():
    from mitsuspray import scene

    sc = _small_scene()
    rng = np.random.default_rng(7)
    k = 400
    q = np.column_stack([rng.uniform(-3e-3, 3e-3, k), rng.uniform(0.01, 0.03, k), rng.uniform(-0.4e-3, 0.4e-3, k)])
    geo = scene.place(sc, None, origin=(0, 0, 0), axis=(0, 0, 1))
    cloud = _scene_cloud(geo, q, 12e-6, 1e-3)  # optically thin: tau ~ 1e-7
    img = INC.incoherent_image(cloud, geo)
    # Reference: sum over parcels of n C_sca p(90 deg) E / A_pixel with C_sca and the
    # unpolarised p(90 deg) (1/sr) from the peer library miepython on the same droplet (the
    # shortcut uses the optics table's cell-averaged phase and interpolated C_sca).
    import miepython  # peer library, in the [test] extra

    m = sc.relative_index()
    x = np.pi * 12e-6 * sc.n_medium() / sc.wavelength_m
    p90 = float(miepython.i_unpolarized(m, x, np.array([0.0]), norm="one")[0])
    qsca = float(miepython.efficiencies_mx(m, x)[1])
    csca = [qsca * np.pi * (12e-6) ** 2 / 4]
    E = sc.sheet.irradiance_W_m2
    expected = k * 1e-3 * float(csca[0]) * p90 * E / geo.pixel_size_m**2
    assert img.sum() == pytest.approx(expected, rel=0.01)


def test_incoherent_slab_between_sheet_and_camera_dims_by_beer_lambert():
    from mitsuspray import optics, scene

    sc = _small_scene()
    rng = np.random.default_rng(8)
    d = 20e-6
    lit = np.column_stack([rng.uniform(-2e-3, 2e-3, 300), rng.uniform(0.015, 0.025, 300), rng.uniform(-0.3e-3, 0.3e-3, 300)])
    # The slab sits 4-8 mm in front of the sheet: clear of the sheet even after the grid's
    # cloud-in-cell deposition (the automatic voxel here is 1.2 mm).
    ns = 20000
    slab = np.column_stack([rng.uniform(-8e-3, 8e-3, ns), rng.uniform(0.006, 0.034, ns), rng.uniform(4e-3, 8e-3, ns)])
    geo = scene.place(sc, None, origin=(0, 0, 0), axis=(0, 0, 1))
    tab = optics.build_optics(sc, np.array([d]))
    c_ext = float(tab.parcel_cross_sections(np.array([d]))[0][0])
    tau = 1.0
    n_slab = tau * (16e-3 * 28e-3) / (ns * c_ext)  # droplets per slab parcel for column tau = 1
    alone = _scene_cloud(geo, lit, d, 1e-3)
    both = ParcelCloud(position=geo.to_world(np.vstack([lit, slab])), diameter=np.full(300 + ns, d),
                       count=np.r_[np.full(300, 1e-3), np.full(ns, n_slab)], origin=geo.origin, axis=geo.e_axis)
    i_alone = INC.incoherent_image(alone, geo, tab).sum()
    i_both, parts = INC.incoherent_image(both, geo, tab, return_parts=True)
    # The slab lies outside the 1 mm sheet (no scattering) but between the sheet and the camera:
    # Beer-Lambert exp(-tau) with tau = N n C_ext / area = 1; random parcel placement makes the
    # column depth fluctuate by ~ 1/sqrt(parcels per column) ~ 10 % per column, averaged over
    # 300 lit parcels -> 5 % tolerance.
    assert parts["lit"].sum() == 300
    assert i_both.sum() / i_alone == pytest.approx(np.exp(-tau), rel=0.05)
    assert np.median(parts["tau_cam"]) == pytest.approx(tau, rel=0.05)


def test_isolated_filter_auto_radius_poisson():
    # Uniform (Poisson) cloud: mean count within 3 median spacings is 27 ln 2 = 18.7, so the
    # probability of < 2 neighbours is e^-18.7 (1 + 18.7) ~ 1e-7 (analytic; boundary parcels see
    # half a ball, mean ~9, P ~ 1e-3): the default filter keeps (nearly) all of them, and removes
    # the stragglers placed far outside.
    rng = np.random.default_rng(11)
    pos = rng.uniform(0, 0.01, (20000, 3))
    far = 0.05 + rng.uniform(0, 0.05, (5, 3)) * np.arange(1, 6)[:, None]
    iso, radius = NB.isolated_parcel_mask(np.vstack([pos, far]), None, 2, return_radius=True)
    spacing = NB.median_spacing(pos)
    assert radius == pytest.approx(3 * spacing, rel=0.05)
    assert iso[:20000].mean() < 2e-3 and iso[20000:].all()


def _require_compiled_kernels():
    """numba is a hard dependency: a broken or missing numba fails these tests, never skips them."""
    import numba  # noqa: F401  (an ImportError here is a failure)

    assert N._cell_kernels() is not None, (
        "numba imports but the cell-list kernels are unavailable (MITSUSPRAY_CELL_FILTER=0 set?)")


def _spray_like_cloud(seed):
    """Dense core, dilute edge, far stragglers, exact duplicates and a planar patch."""
    rng = np.random.default_rng(seed)
    c = synthetic_spray(30000, penetration_m=0.05, seed=seed)
    pos = c.position.copy()
    pos[:40] += rng.uniform(-0.02, 0.02, (40, 3))
    pos[40:100] = pos[100:160]  # coincident parcels count as neighbours
    pos[160:400, 2] = pos[160, 2]
    return pos


@pytest.mark.parametrize("seed", [1, 2])
def test_cell_list_filter_is_the_kdtree_filter_exactly(seed):
    # The numba cell-list path must give the KD-tree path's mask and radius bit for bit, and
    # both must equal a brute-force count with the documented rule (other parcels strictly
    # closer than the radius; squared distances (dx^2 + dy^2) + dz^2 like cKDTree).
    _require_compiled_kernels()
    pos = _spray_like_cloud(seed)
    for radius in (None, 2.5e-4, 1e-3):
        for k in (1, 2, 4):
            fast = N._isolated_cells(pos, radius, k, 3.0)
            assert fast is not None
            ref = N._isolated_kdtree(pos, radius, k, 3.0)
            assert fast[1] == ref[1]
            np.testing.assert_array_equal(fast[0], ref[0])
            np.testing.assert_array_equal(NB.isolated_parcel_mask(pos, radius, k), ref[0])
    # brute force on a subset (all pairs): 3000 parcels of the dilute edge and the core
    sub = pos[::10]
    iso, radius = NB.isolated_parcel_mask(sub, None, 2, return_radius=True)
    d = sub[:, None, :] - sub[None, :, :]
    d2 = (d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1]) + d[..., 2] * d[..., 2]
    others = (d2 < radius**2).sum(axis=1) - 1
    np.testing.assert_array_equal(iso, others < 2)
    assert 0 < iso.sum() < len(sub)
    # the radius is 3 x the median nearest-neighbour distance (brute force, all parcels here)
    nn = np.sqrt(np.where(np.eye(len(sub), dtype=bool), np.inf, d2).min(axis=1))
    assert radius == 3.0 * float(np.median(nn))


def test_clustered_cloud_falls_back_to_the_kdtree():
    # 20000 parcels in a 1 um ball and two parcels 1 m away: radius-sized cells would need
    # ~1e13 columns; the cell-list path declines and the KD-tree path answers.
    rng = np.random.default_rng(3)
    pos = np.vstack([rng.normal(0, 1e-6, (20000, 3)), [[1.0, 0, 0], [0, 1.0, 0]]])
    assert N._isolated_cells(pos, None, 2, 3.0) is None
    got, radius = NB.isolated_parcel_mask(pos, None, 2, return_radius=True)
    ref = N._isolated_kdtree(pos, None, 2, 3.0)
    assert radius == ref[1]
    np.testing.assert_array_equal(got, ref[0])
    assert got[-2:].all() and got[:-2].mean() < 0.2  # the ball's dilute Gaussian tail


def test_compiled_sorts_equal_the_numpy_sorts():
    # The counting-sort kernels must reproduce the numpy permutations and ranks exactly
    # (ties included: quantised depths make many equal depths within a pixel bin).
    _require_compiled_kernels()
    pos = _spray_like_cloud(5)
    cell = float(np.max(pos.max(axis=0) - pos.min(axis=0))) / 256.0
    np.testing.assert_array_equal(N._spatial_cell_list(pos, cell, 10**7)[0], N._spatial_order(pos, cell))
    rng = np.random.default_rng(6)
    row, col = rng.uniform(0, 40, (2, 50000))
    depth = np.round(rng.normal(0, 1, 50000), 1)
    got = NB.shelter_rank(row, col, depth, 1.0)
    bi, bj = np.floor(row).astype(np.int64), np.floor(col).astype(np.int64)
    want = N._shelter_rank_sorted((bi - bi.min()) * (int((bj - bj.min()).max()) + 1) + bj - bj.min(), depth)
    np.testing.assert_array_equal(got, want)


def test_eq12_image_is_the_same_with_and_without_the_compiled_kernels(monkeypatch):
    # numba kernels (cell-list filter, counting-sort shelter rank) vs the KD-tree/numpy path.
    _require_compiled_kernels()
    from mitsuspray.scene import default_scene, place

    cloud = synthetic_spray(40000, penetration_m=0.05, seed=8)
    geo = place(default_scene(), cloud)
    fast = EQ12.eq12_image(cloud, geo)
    with N.kdtree_path():
        slow = EQ12.eq12_image(cloud, geo)
    assert N._cell_kernels() is not None  # switched back on after the block
    assert fast.sum() > 0
    np.testing.assert_array_equal(fast, slow)


def _cloud_with_an_isolated_parcel():
    rng = np.random.default_rng(21)
    return np.vstack([rng.uniform(0, 1e-3, (500, 3)), [[0.5, 0.5, 0.5]]])


def test_missing_numba_is_an_error_not_a_silent_kdtree_run(monkeypatch):
    # numba is a hard dependency: when it does not import, the neighbour search says so
    # (naming numba and the explicit switch) instead of quietly taking the KD-tree path.
    import sys

    monkeypatch.setitem(sys.modules, "numba", None)  # "import numba" raises ImportError
    monkeypatch.setattr(N, "_CELL_KERNELS", None)
    monkeypatch.delenv("MITSUSPRAY_CELL_FILTER", raising=False)
    pos = _cloud_with_an_isolated_parcel()
    with pytest.raises(N.NumbaUnavailableError, match="numba.*MITSUSPRAY_CELL_FILTER=0"):
        NB.isolated_parcel_mask(pos, 1e-4, 1)
    with pytest.raises(ImportError, match="numba"):
        NB.shelter_rank(np.zeros(3), np.zeros(3), np.arange(3.0))


def test_kdtree_path_is_an_explicit_choice(monkeypatch):
    # MITSUSPRAY_CELL_FILTER=0 chooses the KD-tree / numpy path without importing numba; its
    # answer is the brute-force one (the parcel 0.5 m away is the only isolated one, and ranks
    # in one bin follow depth).
    import sys

    monkeypatch.setitem(sys.modules, "numba", None)
    monkeypatch.setattr(N, "_CELL_KERNELS", None)
    monkeypatch.setenv("MITSUSPRAY_CELL_FILTER", "0")
    pos = _cloud_with_an_isolated_parcel()
    iso = NB.isolated_parcel_mask(pos, 5e-4, 1)
    d2 = ((pos[:, None, :] - pos[None, :, :]) ** 2).sum(axis=2)
    np.testing.assert_array_equal(iso, (d2 < 5e-4**2).sum(axis=1) - 1 < 1)
    assert iso[-1] and iso.sum() == 1
    np.testing.assert_array_equal(NB.shelter_rank(np.zeros(3), np.zeros(3), np.array([2.0, 0.0, 1.0])),
                                  [2, 0, 1])


def test_incoherent_parts_have_one_shape_and_size_shares_handles_an_unlit_cloud():
    # A cloud moved 5 cm off a 1 mm sheet is unlit: its incoherent image is zero and its parts
    # carry the same keys as a lit cloud's (empty per-lit-parcel arrays), so size_shares
    # reports no incoherent share (NaN) while the mass share, which does not depend on the
    # lighting, is still the share of the largest parcels' mass.
    from dataclasses import replace

    from mitsuspray.report.diagnostics import size_shares
    from mitsuspray.scene import default_scene, place

    lit_cloud = synthetic_spray(2000, penetration_m=0.05, seed=4)
    geo = place(default_scene(), lit_cloud)
    dark = replace(lit_cloud, position=lit_cloud.position + 0.05 * geo.e_normal)
    assert not (geo.sheet_irradiance(dark.position) > 0).any()
    img_lit, parts_lit = INC.incoherent_image(lit_cloud, geo, return_parts=True)
    img, parts = INC.incoherent_image(dark, geo, return_parts=True)
    assert img.shape == img_lit.shape and not img.any() and img_lit.sum() > 0
    assert set(parts) == set(parts_lit)
    assert parts["lit"].shape == (len(dark),) and not parts["lit"].any()
    assert all(len(parts[k]) == 0 for k in parts if k != "lit")
    empty = lit_cloud.subset(np.zeros(len(lit_cloud), dtype=bool))
    img0, parts0 = INC.incoherent_image(empty, geo, return_parts=True)
    assert not img0.any() and set(parts0) == set(parts_lit) and parts0["lit"].shape == (0,)

    shares = size_shares(dark, geo, ("raw", "incoherent"))
    assert np.isnan(shares["incoherent"])
    d = dark.diameter
    big = d >= np.quantile(d, 0.9)
    mass = dark.count * d**3  # density and pi/6 cancel in the share
    assert shares["raw"] == pytest.approx(mass[big].sum() / mass.sum(), rel=1e-12)
    assert 0.0 < size_shares(lit_cloud, geo, ("incoherent",))["incoherent"] < 1.0


def test_kdtree_path_block_switches_the_kernels_off_and_back(monkeypatch):
    # Inside kdtree_path() the searches never reach numba (so they run with numba removed) and
    # give the brute-force answer; after the block the kernels are asked for again.
    import sys

    monkeypatch.setitem(sys.modules, "numba", None)
    monkeypatch.setattr(N, "_CELL_KERNELS", None)
    monkeypatch.delenv("MITSUSPRAY_CELL_FILTER", raising=False)
    pos = _cloud_with_an_isolated_parcel()
    with N.kdtree_path():
        iso = NB.isolated_parcel_mask(pos, 5e-4, 1)
    d2 = ((pos[:, None, :] - pos[None, :, :]) ** 2).sum(axis=2)
    np.testing.assert_array_equal(iso, (d2 < 5e-4**2).sum(axis=1) - 1 < 1)
    with pytest.raises(N.NumbaUnavailableError):
        NB.isolated_parcel_mask(pos, 5e-4, 1)
