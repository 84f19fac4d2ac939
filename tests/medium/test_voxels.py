"""Parcels -> voxel grids: conservation, geometry, optical depths, limits (mitsuspray.medium)."""

import numpy as np
import pytest

from mitsuspray.optics import cache
from mitsuspray.optics import mie
from mitsuspray import medium as voxels
from mitsuspray.optics import build_optics
from mitsuspray.parcels import ParcelCloud
from mitsuspray.scene import place, scene_from_dict
from mitsuspray.synthetic import synthetic_spray
from mitsuspray.medium import (GridTooLargeError, lookup, optical_depth_along,
                               optical_depth_to_camera, optical_depth_to_sheet_entry, voxelize)

M, WL, NMED = 1.39 + 0j, 650e-9, 1.000277
SRC = (M, WL, NMED)


@pytest.fixture(autouse=True, scope="module")
def _private_cache(tmp_path_factory):
    # build_optics caches its tables on disk: keep this module's entries out of ~/.cache.
    with cache.settings(root=tmp_path_factory.mktemp("voxels-cache"), enabled=True):
        yield


def _scene(**over):
    d = {"camera": {"resolution": [64, 64], "field_of_view_mm": 76.8}}
    for k, v in over.items():
        sec, key = k.split("__")
        d.setdefault(sec, {})[key] = v
    return scene_from_dict(d, "test-scene")


@pytest.fixture(scope="module")
def spray():
    c = synthetic_spray(20000, axis=(0.0, -1.0, 0.0), origin=(0.001, 0.002, -0.003))
    g = place(_scene(), c)
    t = build_optics(SRC, c, n_bins=5, n_mu=2001, sub_diameters=2)
    return c, g, t


@pytest.mark.parametrize("kernel", ["cic", "ngp"])
def test_extinction_and_scattering_are_conserved(spray, kernel):
    c, g, t = spray
    grid = voxelize(c, t, g, kernel=kernel)
    ce, cs = t.parcel_cross_sections(c.diameter)
    V = grid.voxel_volume_m3
    assert grid.sigma_t.dtype == np.float32
    assert grid.sigma_t.astype(np.float64).sum() * V == pytest.approx((c.count * ce).sum(), rel=1e-6)
    assert grid.sigma_s.astype(np.float64).sum() * V == pytest.approx((c.count * cs).sum(), rel=1e-6)
    k = t.bin_index(c.diameter)
    for j in range(t.n_bins):
        want = (c.count * cs)[k == j].sum()
        assert grid.sigma_s_by_class[j].astype(np.float64).sum() * V == pytest.approx(want, rel=1e-5)
    assert np.isfinite(grid.sigma_t).all() and (grid.albedo >= 0).all() and (grid.albedo <= 1).all()
    # the grid covers the whole cloud (never cropped to the sheet)
    q = g.to_scene(c.position)
    assert (q >= grid.lower).all() and (q <= grid.upper).all()


def test_grid_axes_follow_the_scene_frame(spray):
    c, g, t = spray
    grid = voxelize(c, t, g, voxel_size_m=1e-3)
    # A single parcel displaced by 3 voxels along e_sheet lands 3 voxels further along x.
    p0 = g.origin + 0.02 * g.e_axis
    one = lambda p: ParcelCloud(position=[p, g.origin + 0.04 * g.e_axis], diameter=[20e-6, 20e-6],  # noqa: E731
                                count=[1.0, 1e-9], origin=g.origin, axis=g.e_axis)
    a = voxelize(one(p0), t, g, voxel_size_m=1e-3, kernel="ngp")
    b = voxelize(one(p0 + 3e-3 * g.e_sheet), t, g, voxel_size_m=1e-3, kernel="ngp")
    ia = np.unravel_index(np.argmax(a.sigma_t), a.shape)
    ib = np.unravel_index(np.argmax(b.sigma_t), b.shape)
    assert (ib[0] - ia[0], ib[1] - ia[1]) == (0, 0)
    assert ib[2] - ia[2] == 3 - round((b.lower[0] - a.lower[0]) / 1e-3)
    # to_world maps the unit cube centre to the grid centre and has det > 0
    T = grid.to_world
    centre = T @ np.array([0.5, 0.5, 0.5, 1.0])
    np.testing.assert_allclose(g.to_scene(centre[:3]), 0.5 * (grid.lower + grid.upper), atol=1e-12)
    assert np.linalg.det(T[:3, :3]) > 0
    # trilinear lookup at a voxel centre returns that voxel's value
    xs, ys, zs = grid.voxel_centers_scene()
    k, j, i = np.unravel_index(np.argmax(grid.sigma_t), grid.shape)
    pw = g.to_world(np.array([xs[i], ys[j], zs[k]]))
    assert lookup(grid, pw[None])[0] == pytest.approx(float(grid.sigma_t[k, j, i]), rel=1e-6)


def _slab(n_per_side=12, a=0.25e-3, d=30e-6, count=50.0):
    """Parcels on a cubic lattice (spacing a) filling a cube at the origin of a +z spray."""
    idx = np.arange(n_per_side) * a
    X, Y, Z = np.meshgrid(idx, idx, idx, indexing="ij")
    pos = np.stack([X.ravel(), Y.ravel(), Z.ravel()], 1) + [0.0, 0.0, 0.01]
    n = len(pos)
    return ParcelCloud(position=pos, diameter=np.full(n, d), count=np.full(n, count),
                       origin=[0, 0, 0], axis=[0, 0, 1], source="slab")


@pytest.mark.parametrize("interpolation", ["linear", "nearest"])
def test_homogeneous_slab_optical_depth_is_N_Cext_L(interpolation):
    a, nps, d, cnt = 0.25e-3, 12, 30e-6, 50.0
    cloud = _slab(nps, a, d, cnt)
    g = place(_scene(), cloud)
    t = build_optics(SRC, cloud, n_bins=1, n_mu=2001, sub_diameters=1)
    grid = voxelize(cloud, t, g, voxel_size_m=a)  # lattice spacing = voxel: CIC partition of unity
    c_ext, _ = mie.cross_sections(M, d, WL, NMED)  # direct Mie, not the interpolation table
    N = cnt / a**3  # droplets per m^3
    L = nps * a  # each parcel stands for a cube a^3
    tau_ref = N * c_ext * L
    centre = np.array([0.5, 0.5, 0.5]) * (nps - 1) * a + [0, 0, 0.01]
    # Along the sheet (+e_sheet = +x here): a point past the slab sees the full slab.
    far_x = g.to_world(g.to_scene(centre) + [0.01, 0.0, 0.0])
    far_cam = g.to_world(g.to_scene(centre) - [0.0, 0.0, 0.01])  # behind the slab (from camera)
    tau_s = optical_depth_to_sheet_entry(grid, far_x[None], interpolation)[0]
    tau_c = optical_depth_to_camera(grid, far_cam[None], g, interpolation)[0]
    assert tau_s == pytest.approx(tau_ref, rel=1e-5)
    assert tau_c == pytest.approx(tau_ref, rel=1e-5)
    # At the slab centre: half of it either way (the lattice is symmetric about the centre).
    assert optical_depth_to_sheet_entry(grid, centre[None], interpolation)[0] == pytest.approx(tau_ref / 2, rel=1e-5)
    assert optical_depth_to_camera(grid, centre[None], g, interpolation)[0] == pytest.approx(tau_ref / 2, rel=1e-5)
    # Points before the slab see nothing; outside the cross-section nothing either.
    before = g.to_world(g.to_scene(centre) - [0.01, 0.0, 0.0])
    aside = g.to_world(g.to_scene(centre) + [0.0, 0.02, 0.0])
    assert optical_depth_to_sheet_entry(grid, np.array([before, aside]))[:].tolist() == [0.0, 0.0]
    # Ray marching (used for non-axis cameras) agrees with the cumulative sums.
    march = optical_depth_along(grid, centre[None], g.camera_dir[None], interpolation=interpolation)
    assert march[0] == pytest.approx(tau_ref / 2, rel=2e-2)


def test_non_default_camera_uses_ray_marching(spray):
    c, _, t = spray
    g = place(_scene(camera__scattering_angle_deg=60.0), c)
    grid = voxelize(c, t, g)
    p = c.position[:50]
    tau = optical_depth_to_camera(grid, p, g)
    ref = optical_depth_along(grid, p, np.broadcast_to(g.camera_dir, p.shape), step_fraction=0.05)
    np.testing.assert_allclose(tau, ref, rtol=0.05, atol=1e-3)
    assert np.isfinite(tau).all() and (tau >= 0).all()


def test_hard_cases_stay_finite():
    rng = np.random.default_rng(7)
    n = 20000
    # dense core (huge counts), a sparse tip (few parcels far out), 1..400 um, fractional counts
    core = rng.normal(0, 0.5e-3, (n, 3)) + [0, 0, 0.01]
    tip = np.array([[0, 0, 0.045], [0.001, 0, 0.05], [0, 0.002, 0.055]])
    pos = np.vstack([core, tip])
    d = np.exp(rng.uniform(np.log(1e-6), np.log(400e-6), len(pos)))
    cnt = np.where(rng.random(len(pos)) < 0.3, 0.2, 2e4)
    cnt[-3:] = 0.05
    cloud = ParcelCloud(position=pos, diameter=d, count=cnt, origin=[0, 0, 0], axis=[0, 0, 1])
    g = place(_scene(), cloud)
    t = build_optics(SRC, cloud, n_bins=8, n_mu=2001, sub_diameters=2)
    grid = voxelize(cloud, t, g)
    ce, _ = t.parcel_cross_sections(cloud.diameter)
    assert grid.sigma_t.astype(np.float64).sum() * grid.voxel_volume_m3 == pytest.approx(
        (cloud.count * ce).sum(), rel=1e-6)
    tau = optical_depth_to_sheet_entry(grid, pos)
    assert np.isfinite(tau).all() and tau.max() > 100  # optically very dense core
    assert np.isfinite(grid.albedo).all() and np.isfinite(grid.sigma_s_by_class).all()
    assert grid.max_optical_depths()["along_camera"] > 100


def test_memory_limit_refuses_before_allocating(spray):
    c, g, t = spray
    with pytest.raises(GridTooLargeError, match="grid.max_voxels"):
        # ~1e13 voxels: must fail fast, not MemoryError (the box: a gaussian's weights of one
        # parcel at 1 um voxels already exceed the limit, a different refusal)
        voxelize(c, t, g, voxel_size_m=1e-6, kernel="cic")
    with pytest.raises(GridTooLargeError, match="memory_limit_MB"):
        voxelize(c, t, g, voxel_size_m=0.2e-3, memory_limit_bytes=1 << 20)
    # automatic size: coarsened to fit instead
    grid = voxelize(c, t, g, max_voxels=500)
    assert np.prod(grid.shape) <= 500
    assert grid.stats["coarsened_by_limits"]


def test_scene_grid_options_and_auto_size(spray):
    c, _, t = spray
    g = place(_scene(grid__voxel_size_mm=0.8), c)
    assert voxelize(c, t, g).voxel_size_m == pytest.approx(0.8e-3)
    g = place(_scene(grid__resolution=[20, 30, 20]), c)
    grid = voxelize(c, t, g)
    assert all(n <= m for n, m in zip(grid.resolution, (20, 30, 20)))
    g = place(_scene(), c)
    auto = voxelize(c, t, g)
    assert g.pixel_size_m <= auto.voxel_size_m <= 4 * g.pixel_size_m


def test_empty_cloud_is_an_error(spray):
    c, g, t = spray
    with pytest.raises(ValueError, match="no parcels"):
        voxelize(c.subset(np.zeros(len(c), bool)), t, g)


@pytest.mark.parametrize("kernel", ["cic", "ngp"])
def test_slice_wise_deposit_equals_one_slice(spray, kernel, monkeypatch):
    # voxelize deposits DEPOSIT_SLICE parcels at a time into float64 totals. With slices of
    # 997 parcels (every class split into several, uneven slices) the grid must equal the
    # one-slice deposit to float32 round-off and keep conservation exact to round-off.
    c, g, t = spray
    monkeypatch.setattr(voxels.weights, "DEPOSIT_SLICE", len(c) + 1)
    one = voxelize(c, t, g, kernel=kernel)
    monkeypatch.setattr(voxels.weights, "DEPOSIT_SLICE", 997)
    many = voxelize(c, t, g, kernel=kernel)
    assert many.stats["deposit_slice"] == 997 and one.stats["deposit_slice"] == len(c) + 1
    assert many.shape == one.shape and np.array_equal(many.lower, one.lower)
    scale = float(one.sigma_t.max())
    assert np.abs(many.sigma_t - one.sigma_t).max() <= 1e-6 * scale
    assert np.abs(many.sigma_s_by_class - one.sigma_s_by_class).max() <= 1e-6 * scale
    assert np.abs(many.albedo - one.albedo).max() <= 1e-6
    assert many.total_ext_m2 == pytest.approx(one.total_ext_m2, rel=1e-13)
    ce, cs = t.parcel_cross_sections(c.diameter)
    V = many.voxel_volume_m3
    assert many.sigma_t.astype(np.float64).sum() * V == pytest.approx((c.count * ce).sum(), rel=1e-6)
    assert many.total_sca_m2 == pytest.approx((c.count * cs).sum(), rel=1e-13)
    k = t.bin_index(c.diameter)
    for j in range(t.n_bins):
        want = (c.count * cs)[k == j].sum()
        assert many.sigma_s_by_class[j].astype(np.float64).sum() * V == pytest.approx(want, rel=1e-5)
