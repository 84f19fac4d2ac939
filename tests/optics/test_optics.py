"""Size classes, bin-averaged cross sections, phase tables and truncation (mitsuspray.optics)."""

import numpy as np
import pytest

from mitsuspray import optics
from mitsuspray.optics import cache
from mitsuspray.optics import mie
from mitsuspray.optics import OpticsError, build_optics, parcel_cross_sections, truncate
from mitsuspray.synthetic import synthetic_spray

# Isooctane in air at 650 nm (value used for these tests only; the scene takes it from
# mitsuspray.optics.materials). Absorbing variant for the truncation's absorption bookkeeping.
M = 1.39 + 0j
WL = 650e-9
NMED = 1.000277
SRC = (M, WL, NMED)


@pytest.fixture(autouse=True, scope="module")
def _private_cache(tmp_path_factory):
    # build_optics caches its tables on disk: keep this module's entries out of ~/.cache.
    with cache.settings(root=tmp_path_factory.mktemp("optics-cache"), enabled=True):
        yield


def test_bins_fit_the_range_and_index():
    d = np.array([2e-6, 6.5e-6, 20e-6, 150e-6])  # edges 2, 5.9, 17.3, 51, 150 um
    t = build_optics(SRC, d, n_bins=4, n_mu=2001, sub_diameters=2)
    assert t.n_bins == 4
    assert t.edges_m[0] <= d.min() and t.edges_m[-1] >= d.max()
    r = t.edges_m[1:] / t.edges_m[:-1]
    np.testing.assert_allclose(r, r[0], rtol=1e-9)  # log-spaced
    np.testing.assert_array_equal(t.bin_index(d), [0, 1, 2, 3])
    np.testing.assert_array_equal(t.bin_index([1e-9, 1.0]), [0, 3])  # clipped to the end bins
    assert (t.sub_diameter_m[:, 0] > t.edges_m[:-1]).all()
    assert (t.sub_diameter_m[:, -1] < t.edges_m[1:]).all()


def test_bin_cross_sections_are_averages_not_centre_samples():
    d = np.array([10e-6, 80e-6])
    t = build_optics(SRC, d, n_bins=3, n_mu=2001, sub_diameters=6)
    # Reference: direct Mie (mitsuspray.optics.mie) at 400 diameters uniform in log d across each bin
    # (the table's stated weighting without counts), independent of the table's 6 nodes.
    for k in range(t.n_bins):
        dd = np.exp(np.linspace(np.log(t.edges_m[k]), np.log(t.edges_m[k + 1]), 401))
        dd = np.sqrt(dd[1:] * dd[:-1])
        ce, cs = mie.cross_sections(M, dd, WL, NMED)
        assert t.c_sca[k] == pytest.approx(cs.mean(), rel=5e-3)
        assert t.c_ext[k] == pytest.approx(ce.mean(), rel=5e-3)
    # ... whereas the cross section at the bin's centre differs (the test can fail):
    _, cs_c = mie.cross_sections(M, t.diameter_m, WL, NMED)
    assert np.abs(cs_c / t.c_sca - 1).max() > 0.02


def test_counts_weighting_follows_the_snapshot():
    # With counts, a class holds the snapshot's own distinct diameters and droplet numbers, so
    # its cross sections and phase function are the exact n C_sca-weighted mixture of those
    # droplets. Reference: direct Mie (mitsuspray.optics.mie) at the three diameters.
    d = np.array([10e-6, 10.01e-6, 40e-6, 10e-6])
    n = np.array([5.0, 5.0, 1.0, 2.0])
    t = build_optics(SRC, d, n_bins=2, counts=n, n_mu=2001, sub_diameters=4)
    assert t.weighting == "counts"
    assert t.info["class_exact"] == [True, True]
    uniq, num = np.array([10e-6, 10.01e-6]), np.array([7.0, 5.0])  # class 0, duplicates merged
    ce, cs = mie.cross_sections(M, uniq, WL, NMED)
    assert t.c_sca[0] == pytest.approx((num * cs).sum() / num.sum(), rel=1e-9)
    assert t.c_ext[0] == pytest.approx((num * ce).sum() / num.sum(), rel=1e-9)
    mu = np.array([-0.5, 0.0, 0.3])
    p = mie.phase_function(M, mie.size_parameter(uniq, WL, NMED), mu)
    ref = (num[:, None] * cs[:, None] * p).sum(0) / (num * cs).sum()
    np.testing.assert_allclose(t.bin_phase(mu)[0], ref, rtol=1e-9)
    np.testing.assert_allclose(t.phase_at(mu)[0], ref, rtol=5e-3)  # 2001-point cell averages
    # More distinct diameters than sub_diameters: equal-light groups at snapshot diameters,
    # the class's scattering conserved exactly.
    rng = np.random.default_rng(1)
    dd = np.exp(rng.uniform(np.log(10e-6), np.log(20e-6), 50))
    nn = rng.uniform(1, 3, 50)
    t2 = build_optics(SRC, dd, n_bins=1, counts=nn, n_mu=2001, sub_diameters=8)
    assert t2.info["class_exact"] == [False]
    use = t2.sub_weight[0] > 0
    assert np.isin(t2.sub_diameter_m[0][use], dd).all()
    _, cs2 = mie.cross_sections(M, dd, WL, NMED)
    assert t2.c_sca[0] == pytest.approx((nn * cs2).sum() / nn.sum(), rel=1e-9)
    light = t2.sub_weight[0][use] * t2.sub_c_sca[0][use]
    np.testing.assert_allclose(light / light.sum(), 1 / use.sum(), rtol=0.35)  # ~equal shares


def test_light_class_edges_split_the_scattering_equally():
    rng = np.random.default_rng(2)
    d = np.exp(rng.normal(np.log(15e-6), 0.5, 4000))
    n = rng.uniform(0.5, 2.0, d.size)
    t = build_optics(SRC, d, n_bins=4, counts=n, n_mu=2001, sub_diameters=16, class_edges="light")
    assert t.info["class_edges"] == "light" and t.n_bins == 4
    _, cs = mie.cross_sections(M, d, WL, NMED)
    share = np.bincount(t.bin_index(d), n * cs, 4) / (n * cs).sum()
    np.testing.assert_allclose(share, 0.25, atol=0.01)
    with pytest.raises(OpticsError, match="class_edges"):
        build_optics(SRC, d, n_bins=4, counts=n, class_edges="linear")


@pytest.fixture(scope="module")
def wide_table():
    # 32 nodes per bin: the forward pass then uses every node (same mixture as bin_phase).
    return build_optics(SRC, [1e-6, 400e-6], n_bins=6, n_mu=20001, sub_diameters=32)


def test_phase_tables_are_normalised_and_match_mie(wide_table):
    t = wide_table
    assert t.mu[0] == -1.0 and t.mu[-1] == 1.0
    np.testing.assert_allclose(np.diff(t.mu), 2.0 / (len(t.mu) - 1), rtol=1e-9)
    for row in t.phase:
        assert 2 * np.pi * np.trapezoid(row, t.mu) == pytest.approx(1.0, abs=1e-12)
        assert (row >= 0).all()
    # Oversampling quadrature before renormalisation was accurate:
    assert t.norm_error.max() < 3e-3
    # Away from the forward peak, cell averages equal the exact mixture of the table's nodes
    # (direct Mie) pointwise for the bins below ~50 um; for larger bins 32 nodes leave the
    # single-droplet angular ripple (period pi/x < 0.6 deg), which the 0.1 deg oversampling
    # smooths, so compare the scattering into 53..127 deg instead.
    mu = np.array([-0.9, -0.5, 0.0, 0.5])
    exact = t.bin_phase(mu)
    np.testing.assert_allclose(t.phase_at(mu)[:4], exact[:4], rtol=0.02)
    band = np.linspace(-0.6, 0.6, 1201)
    ex_band = np.trapezoid(t.bin_phase(band), band, axis=1)
    tab_band = np.trapezoid(t.phase_at(band), band, axis=1)
    np.testing.assert_allclose(tab_band, ex_band, rtol=0.01)
    # Asymmetry parameter of the table vs Mie's g (efficiencies) of its nodes, C_sca-weighted.
    g_nodes = []
    for k in range(t.n_bins):
        d = t.sub_diameter_m[k]
        e = mie.efficiencies(M, mie.size_parameter(d, WL, NMED))
        w = t.sub_weight[k] * t.sub_c_sca[k]
        g_nodes.append((w * e.g).sum() / w.sum())
    np.testing.assert_allclose(t.g_table, g_nodes, atol=2e-3)


def test_bin_average_at_90_degrees_converges():
    # p(90 deg) of single droplets swings by factors of several with size (paper Fig. 1), so a
    # bin's mean needs hundreds of diameters. Reference: 8000 diameters uniform in log d per
    # bin, direct Mie (mitsuspray.optics.mie), C_sca-weighted; the table uses its default 512.
    t = build_optics(SRC, [5e-6, 40e-6], n_bins=3, n_mu=4001)
    mu = np.array([-0.5, 0.0, 0.5])
    for k in range(t.n_bins):
        le = np.linspace(np.log(t.edges_m[k]), np.log(t.edges_m[k + 1]), 8001)
        d = np.exp(0.5 * (le[1:] + le[:-1]))
        x = mie.size_parameter(d, WL, NMED)
        cs = mie.efficiencies(M, x).qsca * d**2
        ref = (cs[:, None] * mie.phase_function(M, x, mu)).sum(0) / cs.sum()
        np.testing.assert_allclose(t.phase_at(mu)[k], ref, rtol=0.02)
    # ... which a 6-diameter average misses by far more (the test can fail):
    few = build_optics(SRC, [5e-6, 40e-6], n_bins=3, n_mu=4001, sub_diameters=6)
    assert np.abs(few.phase_at(mu) / t.phase_at(mu) - 1).max() > 0.05


@pytest.mark.parametrize("k", [3, 5])
def test_forward_peak_energy_is_resolved(wide_table, k):
    # Fraction of scattered energy within ~2 deg (a cell boundary of the table) for the bins of
    # ~40-80 um and 200-400 um: from the table's cell averages vs a direct Mie integration on
    # 1500 angles inside that cone (independent fine quadrature of the exact bin mixture).
    t = wide_table
    h = t.mu[1] - t.mu[0]
    i = int(np.searchsorted(t.mu, np.cos(np.radians(2.0))))
    mu_b = t.mu[i] - 0.5 * h  # lower boundary of cell i
    widths = np.full(len(t.mu) - i, h)
    widths[-1] = 0.5 * h
    tab = 2 * np.pi * np.sum(widths * t.phase[k][i:])
    th = np.linspace(0, np.arccos(mu_b), 1500)
    ref = 2 * np.pi * np.trapezoid(t.bin_phase(np.cos(th))[k] * np.sin(th), th)
    assert ref > 0.3  # a large diffraction peak: the test means something
    assert tab == pytest.approx(ref, rel=2e-3)


def test_truncation_conserves_what_it_claims():
    m = 1.39 + 1e-4j  # slightly absorbing, so C_abs is not trivially zero
    t = build_optics((m, WL, NMED), [5e-6, 200e-6], n_bins=3, n_mu=20001, sub_diameters=3,
                     truncation_deg=5.0)
    f = t.trunc_fraction
    assert ((f > 0) & (f < 1)).all() and (np.diff(f) > 0).all()  # bigger drops, bigger peak
    # absorption cross section unchanged
    np.testing.assert_allclose(t.c_ext_eff - t.c_sca_eff, t.c_ext - t.c_sca, rtol=1e-9)
    # scattered intensity C_sca p unchanged outside the truncation cone
    out = t.mu <= np.cos(np.radians(5.0))
    np.testing.assert_allclose((t.c_sca_eff[:, None] * t.phase)[:, out],
                               (t.c_sca[:, None] * t.phase_full)[:, out], rtol=1e-9)
    for row in t.phase:
        assert 2 * np.pi * np.trapezoid(row, t.mu) == pytest.approx(1.0, abs=1e-12)
    # flat top: constant inside the cone
    inside = ~out
    assert np.ptp(t.phase[:, inside], axis=1).max() == 0
    # truncations start from the full table: they do not compound, and 0 undoes them
    t10 = build_optics((m, WL, NMED), [5e-6, 200e-6], n_bins=3, n_mu=20001, sub_diameters=3,
                       truncation_deg=10.0)
    np.testing.assert_array_equal(truncate(t, 10.0).phase, t10.phase)
    np.testing.assert_array_equal(truncate(t, 0.0).phase, t.phase_full)
    # per-parcel cross sections carry the same scaling
    d = np.array([6e-6, 150e-6])
    ce, cs = t.parcel_cross_sections(d)
    ce0, cs0 = t.parcel_cross_sections(d, truncated=False)
    fk = f[t.bin_index(d)]
    np.testing.assert_allclose(cs, (1 - fk) * cs0, rtol=1e-12)
    np.testing.assert_allclose(ce, ce0 - fk * cs0, rtol=1e-12)


def test_parcel_cross_sections_match_direct_mie():
    rng = np.random.default_rng(3)
    d = np.exp(rng.uniform(np.log(1e-6), np.log(400e-6), 800))
    ce, cs = parcel_cross_sections(SRC, d)
    ce_ref, cs_ref = mie.cross_sections(M, d, WL, NMED)  # direct evaluation per diameter
    rel = np.abs(ce / ce_ref - 1)
    assert np.median(rel) < 1e-3
    assert np.percentile(rel, 99) < 0.05  # narrow resonance ripples are not resolved (docstring)
    assert ce.sum() == pytest.approx(ce_ref.sum(), rel=1e-3)  # a population's total is accurate
    # The table path (its own fine table over the bins' range) is as accurate
    t = build_optics(SRC, d, n_bins=4, n_mu=2001, sub_diameters=2)
    ce2, _ = t.parcel_cross_sections(d)
    assert np.median(np.abs(ce2 / ce_ref - 1)) < 1e-3


def _amplitude_dcs(d, mu):
    """Unpolarised dC_sca/dOmega (|S1|^2 + |S2|^2) / (2 k^2) from the Mie amplitudes directly."""
    t = mie.scattering_table(M, np.asarray(mie.size_parameter(d, WL, NMED), float), mu)
    k2 = (2 * np.pi * NMED / WL) ** 2
    return 0.5 * (np.abs(t.s1) ** 2 + np.abs(t.s2) ** 2) / k2


def test_droplet_scattering_tables_interpolate_linearly_in_size_parameter():
    """Beyond max_exact distinct diameters every droplet's dC_sca/dOmega is np.interp in size
    parameter between max_exact sizes uniform in x over the quarter-decade range (the
    amplitudes evaluated here directly) and its cross sections the fine log-d table's; below,
    exact Mie per diameter. droplet_scattering_nodes holds the same as node values and
    per-droplet weights."""
    rng = np.random.default_rng(5)
    d = np.exp(rng.uniform(np.log(3e-6), np.log(40e-6), 300))
    d[:7] = d[7:14]  # repeated diameters
    mu = np.cos(np.radians([12.0, 45.0, 90.0, 150.0, 179.0]))
    n = 50
    ce, cs, dcs = optics.droplet_scattering(SRC, d, mu, max_exact=n)
    lo = 10 ** (np.floor(np.log10(d.min()) * 4) / 4)
    hi = 10 ** (np.ceil(np.log10(d.max()) * 4) / 4)
    x_t = np.linspace(mie.size_parameter(lo, WL, NMED), mie.size_parameter(hi, WL, NMED), n)
    dcs_t = _amplitude_dcs(x_t * WL / (np.pi * NMED), mu)
    x = mie.size_parameter(d, WL, NMED)
    ref = np.stack([np.interp(x, x_t, dcs_t[:, j]) for j in range(mu.size)], axis=1)
    np.testing.assert_allclose(dcs, ref, rtol=1e-9)
    xs = optics.cross_section_table(M, WL, NMED, d.min(), d.max())
    np.testing.assert_allclose(np.stack([ce, cs]), np.stack(xs.lookup(d)), rtol=1e-12)
    # the nodes: every droplet between its two table sizes, the values linear in its weights
    nodes = optics.droplet_scattering_nodes(SRC, d, mu, max_exact=n)
    assert not nodes.exact and nodes.dcs.shape == (n, mu.size)
    j, k = nodes.index.T
    assert (k == j + 1).all() and ((nodes.weight >= 0) & (nodes.weight <= 1)).all()
    xn = mie.size_parameter(nodes.node_diameter_m, WL, NMED)
    np.testing.assert_allclose((1 - nodes.weight) * xn[j] + nodes.weight * xn[k], x, rtol=1e-12)
    # below max_exact: each distinct diameter exactly, and the nodes are those diameters
    ce, cs, dcs = optics.droplet_scattering(SRC, d, mu)
    np.testing.assert_allclose(dcs, _amplitude_dcs(d, mu), rtol=1e-12)
    nodes = optics.droplet_scattering_nodes(SRC, d, mu)
    assert nodes.exact and nodes.node_diameter_m.size == np.unique(d).size == d.size - 7
    np.testing.assert_array_equal(nodes.node_diameter_m[nodes.index[:, 0]], d)


def test_bad_inputs():
    with pytest.raises(OpticsError, match="empty"):
        build_optics(SRC, [])
    with pytest.raises(OpticsError, match="n_bins"):
        build_optics(SRC, [1e-6, 2e-6], n_bins=0)
    with pytest.raises(OpticsError, match="refractive index"):
        build_optics((-1.0, WL, NMED), [1e-6])
    t = build_optics(SRC, [10e-6, 20e-6], n_bins=2, n_mu=2001, sub_diameters=1)
    with pytest.raises(OpticsError, match="outside the cross-section table"):
        t.parcel_cross_sections([100e-6])
    mono = build_optics(SRC, np.full(10, 20e-6), n_bins=8, n_mu=2001, sub_diameters=2)
    assert mono.n_bins == 1
    assert mono.diameter_m[0] == pytest.approx(20e-6, rel=1e-4)


def test_table_from_a_cloud_uses_its_counts():
    c = synthetic_spray(3000)
    t = build_optics(SRC, c, n_bins=5, n_mu=2001, sub_diameters=2)
    assert t.weighting == "counts"
    assert t.edges_m[0] <= c.diameter.min() and t.edges_m[-1] >= c.diameter.max()


def test_table_from_a_scene():
    from mitsuspray.scene import default_scene

    s = default_scene()
    t = build_optics(s, [5e-6, 50e-6], n_mu=2001, sub_diameters=2)
    assert t.n_bins == s.grid.n_size_bins
    # Isooctane / air at 650 nm, 20 degC, 100 kPa: 1.389239 estimated from published numbers
    # only (CRC isooctane lines, NIST/Ciddor air; see test_materials), good to ~1e-5.
    assert t.m.real == pytest.approx(1.389239, abs=3e-5) and t.m.imag == 0


def test_second_build_reads_the_disk_cache_and_gives_the_same_table(tmp_path):
    d = np.array([3e-6, 3.5e-6, 9e-6, 40e-6])  # the first two share a bin, not a sub-interval
    counts = np.array([5.0, 1.0, 2.0, 1.0])
    with cache.settings(root=tmp_path / "c", enabled=True):
        cache.clear_memory()
        optics.clear_cross_section_cache()
        s0 = cache.stats()
        a = build_optics(SRC, d, n_bins=3, counts=counts, n_mu=2001, sub_diameters=8)
        s1 = cache.stats()
        assert s1["misses"] - s0["misses"] == 2  # fine C_ext/C_sca table + phase tables
        assert s1["writes"] - s0["writes"] == 2
        assert len(list((tmp_path / "c").rglob("*.npz"))) == 2
        # A fresh process would only have the disk: drop both in-memory layers.
        cache.clear_memory()
        optics.clear_cross_section_cache()
        b = build_optics(SRC, d, n_bins=3, counts=counts, n_mu=2001, sub_diameters=8)
        s2 = cache.stats()
        assert s2["hits"] - s1["hits"] == 2 and s2["misses"] == s1["misses"]
        for name in ("edges_m", "c_ext", "c_sca", "g", "mu", "phase", "norm_error", "g_table"):
            np.testing.assert_array_equal(getattr(b, name), getattr(a, name), err_msg=name)
        np.testing.assert_array_equal(b.xs.qext, a.xs.qext)
        # Other weights (counts) are another key: computed, not read.
        build_optics(SRC, d, n_bins=3, counts=counts[[1, 0, 2, 3]], n_mu=2001, sub_diameters=8)
        assert cache.stats()["misses"] == s2["misses"] + 1  # phase only; the xs range is the same
    # With the cache bypassed the same inputs compute the same table.
    with cache.settings(enabled=False):
        optics.clear_cross_section_cache()
        c = build_optics(SRC, d, n_bins=3, counts=counts, n_mu=2001, sub_diameters=8)
    np.testing.assert_array_equal(c.phase, a.phase)
    np.testing.assert_array_equal(c.c_ext, a.c_ext)
