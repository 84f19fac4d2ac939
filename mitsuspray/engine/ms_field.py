"""The multiply scattered light as a field: estimated once per snapshot, imaged deterministically.

One file: the last-scattering bands, the photon pass's inputs and the camera pass's grid are
one estimator whose steps share the voxel layout and the band edges (the numba kernels are in
:mod:`mitsuspray.engine._field_kernels`).

Orders >= 2 of the sheet's light as the camera sees them, in three steps (the ``"field"``
estimator of :func:`mitsuspray.engine.render_snapshot`):

1. **Last-scattering coefficients, exact per droplet.** For every voxel holding droplets,
   ``beta_b = sum_i n_i W_i dC_sca,i/dOmega / V`` averaged over angular bands ``b`` of the
   angle theta between the light's direction and the direction toward the camera (bands of
   ``band_deg`` from ``forward_cone_deg`` to 180 deg), each parcel with its own diameter
   (:func:`mitsuspray.optics.droplet_scattering`, unpolarised; the band averages once per
   distinct diameter or table size, each parcel's interpolation of them,
   :func:`mitsuspray.optics.droplet_scattering_nodes`) and the render's deposition
   kernel; each band also averaged over the lens's cone of ray directions. The rest of the
   scattering, inside the forward cone, is ``sigma_fwd = sigma_s - sum_b beta_b dOmega_b``.
2. **The source toward the camera, by light tracing** (compiled,
   :func:`mitsuspray.engine._field_kernels.trace_source`): photons leave the sheet as in
   :func:`mitsuspray.engine.plugins.light_tracer.light_trace` (forced first collision, exact
   free flight through the voxels, the size classes' tabulated phase functions for
   transport, albedo weighting, Russian roulette on weight; with probability ``aim`` a
   scattering's direction is drawn toward the camera instead, uniformly in angle from the
   forward cone to ``aim_deg``, and the weight carries the phase function over the mixture's
   density, at the first ``aim_orders`` scatterings: the light the camera sees most comes from
   the rare flights 10-45 deg from the direction toward it, and aiming some flights there cuts
   the photons a noise needs 1.9-3.1x on the sample, validation/results/field_aim.md). Every
   flight after a scattering
   (weight w, direction d) adds, in each voxel v it crosses up to its next collision, the
   track length estimate of the fluence ``w x length in v / V`` times ``beta_b(v)`` of the band
   of d to the voxel's emission ``j(v)`` toward the camera, W m^-2 per unit length and sr
   (``track = "expected"``: the expected track length ``w integral exp(-tau) ds / V`` along the
   whole line to the grid's exit instead, twice the segments for the same noise on the
   sample, validation/results/field_track.md).
   Consistent: as photons grow, ``j`` tends to the voxel average of
   ``integral beta(theta) L_d dOmega`` over the bands (L_d: light scattered at least once).
   Each track's estimate is weighted by its in-voxel transmittance (sigma_t - sigma_fwd) to
   the voxel's camera-side face over that transmittance's voxel mean (``shelter``,
   :func:`mitsuspray.engine._field_kernels._shelter`): in a voxel of optical depth ~1 or more
   the light lies near the faces it entered by, and the camera sees the face toward it; the
   plain mean read the sample's dense first 5-mm bin of orders >= 2 a further 2.5-4 % dark at
   0.3 mm voxels, 10 % at 0.6 mm (validation/results/field_shelter.md). With it the constant ``j`` of step 3 gives each
   voxel the light it sends through its own depth, exact for rays that cross the voxel
   between its faces across the camera direction.
3. **A deterministic camera pass** (:func:`mitsuspray.engine._field_kernels.camera_pass`):
   each pixel integrates ``j`` (constant per voxel, as the medium's coefficients;
   ``trilinear`` interpolates between voxel centres, which moves emission by up to half a
   voxel toward less shelter in a dense core) times the transmittance to the lens along
   stratified rays over its footprint and the lens disk, through the exact voxel traversal. Light inside the forward
   cone of the camera direction is not banded (its diffraction peak would make the band
   estimate heavy-tailed); it is kept in the camera ray instead: the ray's extinction is
   ``sigma_t - sigma_fwd`` (what a droplet scatters by less than the cone angle stays in the
   ray, valid where the radiance toward the camera varies little over the cone), applied to
   ``j`` and to the sheet's single scattering ``j_ss``; the single-scattering image itself
   stays the exact per-droplet one of the sheet integrator, so the orders >= 2 image is
   ``P[j, T_eff] + P[j_ss, T_eff] - P[j_ss, T]``.

The pass runs on an internal grid no finer than half a voxel (the field's own resolution)
and is resampled to the pixels, so its time and noise do not grow with the pixel count. Where
the image axes run along the grid's, the internal cells nest in the voxel columns and are
area-weighted onto the pixels (``align``): footprint points at fixed fractions of a pixel
moved each voxel's image by up to a quarter voxel on voxel-sized pixels.

Units: the medium's length unit (mm) for positions and 1/sigma; photon weights carry
irradiance x area, so images are W m^-2 sr^-1 for the sheet's irradiance in W/m^2.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace

import numpy as np

from mitsuspray import _lazy
from mitsuspray.optics import droplet_scattering_nodes
from mitsuspray.medium import weights as _weights
from mitsuspray.medium.grid import GridTooLargeError
from mitsuspray.medium.weights import deposit_weights, slice_for
from mitsuspray.engine.plugins._data import face_cells
from mitsuspray.engine.camera import camera_data
from mitsuspray.engine.inputs import SCENE_UNIT_M, RenderError

ndimage = _lazy.load("scipy.ndimage")
sparse = _lazy.load("scipy.sparse")
special = _lazy.load("scipy.special")
#: the numba kernels (compiled on first use)
fk = _lazy.load("mitsuspray.engine._field_kernels")

__all__ = ["FieldSettings", "band_edges_rad", "last_scattering_bands", "field_image"]


#: The photon pass's fluence estimators along a flight (:attr:`FieldSettings.track`).
TRACK_ESTIMATORS = ("collision", "expected")


#: The largest share of aimed draws accepted: the weight factor of an unaimed draw reaches
#: 1 / (1 - aim); shares above 0.2 were not better on the sample (validation/results/field_aim.md).
AIM_MAX = 0.5


@dataclass(frozen=True)
class FieldSettings:
    """Settings of the field estimator (see the module docstring).

    photons : photons traced from the sheet.
    forward_cone_deg : half angle of the forward cone kept in the camera ray, deg.
    band_deg : width of the angular bands of the last scattering, deg.
    seed : seed of the photons' random numbers.
    max_order : scatterings per photon path followed.
    rr_weight : Russian roulette below this fraction of a photon's first weight.
    lens_points, footprint : lens-disk points and footprint points per axis of each ray bundle.
    trilinear : emission trilinear between voxel centres in the camera pass (False, the
        default: constant per voxel, as the medium and the unbiased estimator define it;
        trilinear read the sample's first 5-mm bin at 0.25 ms 15 % brighter than the hybrid,
        validation/results/field_bias.md).
    shelter : each track's emission weighted by its in-voxel transmittance to the voxel's
        camera-side face (True, the default; False: the plain voxel average, which read the
        sample's dense first 5-mm bin of orders >= 2 a further 2.5-4 % dark at 0.3 mm voxels,
        validation/results/field_shelter.md).
    align : the camera pass on cells nested in the voxel columns, area-weighted onto the
        pixels (True, the default, where the image axes run along the grid's; False: the
        footprint points of each pixel, validation/results/field_footprint.md).
    track : the photon pass's fluence estimator along each flight: ``"collision"`` (the
        default: the flight's own track up to its next collision) or ``"expected"`` (the
        expected track along the whole line to the grid's exit; see the module docstring).
    aim : probability, in [0, :data:`AIM_MAX`], of drawing a scattering's direction uniformly in angle between
        the forward cone and ``aim_deg`` about the direction toward the camera instead of from
        the droplet's phase function, the photon's weight times the phase function over the
        mixture's density (unbiased for any value; 0.1, the default, cuts the photons a noise
        needs 1.9-3.1x on the sample; in a uniform cube of optical depth 32 it costs 1.2x
        instead, validation/results/field_aim.md).
    aim_deg : outer angle of the aimed directions, deg (> ``forward_cone_deg`` where aim > 0).
    aim_orders : the aimed draws at the first this many scatterings of each photon only (each
        unaimed draw multiplies the weight by up to 1 / (1 - aim): over the hundreds of
        scatterings of an optically thick medium the weights would spread without bound).
    """

    photons: int = 1 << 21
    forward_cone_deg: float = 10.0
    band_deg: float = 1.0
    seed: int = 0
    max_order: int = 256
    rr_weight: float = 0.05
    lens_points: int = 8
    footprint: int = 2
    trilinear: bool = False
    shelter: bool = True
    align: bool = True
    track: str = "collision"
    aim: float = 0.1
    aim_deg: float = 60.0
    aim_orders: int = 8

    def __post_init__(self):
        if self.track not in TRACK_ESTIMATORS:
            raise ValueError(f"FieldSettings.track must be one of {TRACK_ESTIMATORS}, got {self.track!r}")
        if not 0.0 <= self.aim <= AIM_MAX:
            raise ValueError(f"FieldSettings.aim must be a probability in [0, {AIM_MAX:g}], got {self.aim!r}")
        if not (isinstance(self.aim_orders, (int, np.integer)) and self.aim_orders >= 0):
            raise ValueError(f"FieldSettings.aim_orders must be an integer >= 0, got {self.aim_orders!r}")
        if not 0.0 < self.aim_deg <= 180.0 or (self.aim > 0 and not self.forward_cone_deg < self.aim_deg):
            raise ValueError(f"FieldSettings.aim_deg must be in (forward_cone_deg = {self.forward_cone_deg:g}, 180] "
                             f"deg where aim > 0, got {self.aim_deg!r}")


def band_edges_rad(forward_cone_deg: float, band_deg: float) -> np.ndarray:
    """Edges (B + 1,) of the angular bands from the forward cone to pi, rad."""
    lo = math.radians(float(forward_cone_deg))
    n = max(1, int(math.ceil((math.pi - lo) / math.radians(float(band_deg)))))
    return np.linspace(lo, math.pi, n + 1)


#: Sub-angles per band in the bands' quadrature of each droplet's dC_sca/dOmega (midpoint rule
#: in theta, solid-angle weights), enough for the ripple of the largest droplets (period ~
#: pi / x rad, ~1 deg at x = 175).
SUB_PER_BAND = 6


#: Most distinct diameters whose band coefficients come from exact Mie one by one; beyond,
#: tables on this many sizes uniform in size parameter over the whole cloud's range
#: (:func:`mitsuspray.optics.droplet_scattering`): each diameter or table size costs the
#: amplitudes at ~1000 sub-angles, each parcel then only its interpolation of the bands.
MAX_EXACT_BAND_DIAMETERS = 8192


def _band_weights(edges: np.ndarray, lens_half_angle: float):
    """Quadrature of band averages: sub-angles (S,) and weights (S, B) such that
    ``dcs(theta_sub) @ W`` is each band's solid-angle average of dC/dOmega, the band smeared
    by the lens's spread of ray directions (a uniform disk of angular radius ``a`` projects
    onto the scattering angle as a semicircle law of half width a); and the bands' plain
    solid-angle weights (S, B) for sum_b dOmega_b (unsmeared, for sigma_fwd)."""
    a = float(lens_half_angle)
    B = edges.size - 1
    step = (edges[1] - edges[0]) / SUB_PER_BAND  # sub-angles aligned with the band edges
    n_lo = int(math.ceil(a / step)) if a > 0 else 0
    lo = edges[0] - n_lo * step
    n = n_lo + B * SUB_PER_BAND
    th = lo + (np.arange(n) + 0.5) * step
    th = th[th > 0]
    n = th.size
    dth = step
    dom = 2 * math.pi * np.sin(th) * dth  # solid angle of each sub-angle
    ib = np.clip(np.searchsorted(edges, th, side="right") - 1, 0, B - 1)
    inside = (th >= edges[0]) & (th <= edges[-1])
    plain = np.zeros((n, B))
    plain[np.arange(n)[inside], ib[inside]] = dom[inside]
    if a > 0:  # smear: a sub-angle th contributes to band b with the lens's chance that the
        # ray's angle shifts th into b (semicircle law of the shift)
        shifts = np.linspace(-a, a, 33)
        g = np.sqrt(np.clip(1 - (shifts / a) ** 2, 0, None))
        g /= g.sum()
        sm = np.zeros((n, B))
        for s, gs in zip(shifts, g):
            t2 = th + s
            ok = (t2 >= edges[0]) & (t2 <= edges[-1])
            b2 = np.clip(np.searchsorted(edges, t2, side="right") - 1, 0, B - 1)
            sm[np.arange(n)[ok], b2[ok]] += gs * dom[ok]
    else:
        sm = plain.copy()
    om_b = plain.sum(axis=0)  # each band's solid angle by the same quadrature
    return th, sm / om_b[None], plain


#: (rows x bands) elements of the float64 arrays a chunk of :func:`last_scattering_bands` makes at
#: once (~32 MB): its parcels' bands and each block of its product on the voxels it touches, which
#: a kernel of m^3 voxels makes up to m^3 times as many as its parcels.
BAND_BLOCK = 1 << 22


def last_scattering_bands_bytes(n_parcels: int, n_voxels: int, n_occupied: int, n_bands: int,
                                n_sub: int, kernel_voxels: int, chunk: int, n_sizes: int | None = None) -> int:
    """Most bytes :func:`last_scattering_bands` allocates beyond the grid, from its sizes: the
    bands (float32) and the forward remainder of the occupied voxels; the voxel look-up table
    (int64 per voxel); per parcel its scene position, voxel order and Mie node weights
    (~120 bytes); the node table of at most :data:`MAX_EXACT_BAND_DIAMETERS` sizes at the
    ``n_sub`` sub-angles (``n_sizes``, default as many as parcels up to that), with the Mie
    evaluation's and the re-ordered copy; the sub-angle
    weights; one chunk of ``chunk`` parcels, each touching ``kernel_voxels`` voxels
    (indices, weights, the sparse matrix: ~100 bytes per pair) and holding its bands; and one
    block of the chunk's product on the voxels it touches (at most ``n_occupied`` and ``chunk x
    kernel_voxels``, in blocks of :data:`BAND_BLOCK` / ``n_bands`` rows): float64, with the
    float32 copy of those rows of the bands.
    tests/engine/test_ms_field.py checks it against the traced peak."""
    per_parcel = 120
    k = min(int(n_parcels if n_sizes is None else n_sizes), MAX_EXACT_BAND_DIAMETERS)
    nodes = 4 * k * n_sub * 8
    rows = min(n_occupied, chunk * kernel_voxels, max(1, BAND_BLOCK // max(n_bands, 1)))
    chunk_b = chunk * (kernel_voxels * 100 + n_bands * 24) + rows * (n_bands * 12 + 8)
    return int(n_occupied * (n_bands * 4 + 8) + n_voxels * 8 + n_parcels * per_parcel + nodes
               + 3 * n_sub * n_bands * 8 + chunk_b)


def _bands_plan(cloud, grid, edges: np.ndarray, lens_half_angle: float, n_occupied: int):
    """The sub-angles and weights of :func:`_band_weights`, each parcel's half kernel width in
    voxels (or None), the parcels per chunk and the bytes :func:`last_scattering_bands` needs
    with the grid (:func:`last_scattering_bands_bytes`)."""
    nz, ny, nx = grid.shape
    th, w_sm, w_plain = _band_weights(edges, lens_half_angle)
    B = edges.size - 1
    kw = getattr(grid, "kernel_width_m", None)
    half_all = None if kw is None else np.asarray(kw, float) / (2.0 * float(grid.voxel_size_m))
    # a chunk's (parcels x bands) rows stay ~32 MB; the parcels in the order of their voxels, so
    # that each chunk adds to few voxels' rows
    S = max(1, min(slice_for(half_all, int(_weights.DEPOSIT_SLICE), grid.kernel), BAND_BLOCK // max(B, 1)))
    m = _weights.kernel_voxels_per_axis(_weights.kernel_support(grid.kernel)
                                        * np.asarray(0.5 if half_all is None else half_all))
    need = grid.nbytes + last_scattering_bands_bytes(len(cloud), nz * ny * nx, n_occupied, B, th.size,
                                                     m**3, min(S, len(cloud)),
                                                     n_sizes=int(np.unique(cloud.diameter).size))
    return th, w_sm, w_plain, half_all, S, need


def last_scattering_bands_memory(cloud, grid, edges: np.ndarray, lens_half_angle: float = 0.0, occupied=None) -> int:
    """Bytes :func:`last_scattering_bands` checks against the memory limit before it allocates
    (its arguments), the grid included."""
    V = (int(np.count_nonzero(np.asarray(grid.sigma_t) > 0)) if occupied is None
         else int(np.asarray(occupied).size))
    return _bands_plan(cloud, grid, edges, lens_half_angle, V)[-1]


def _refuse_bands(cloud, n_bands: int, n_occupied: int, need: int, limit: int) -> None:
    if need > limit:
        raise GridTooLargeError(
            f"{getattr(cloud, 'source', '<cloud>')}: the last-scattering bands ({n_bands} bands x {n_occupied} "
            f"voxels, {len(cloud)} parcels: {need / 2**20:.1f} MiB with the grid) exceed grid.memory_limit_MB = "
            f"{limit / 2**20:.1f}; use a larger grid.voxel_size_mm or integrator.field_band_deg")


def check_last_scattering_bands_memory(cloud, grid, edges: np.ndarray, lens_half_angle: float,
                                       memory_limit_bytes: int) -> None:
    """The :class:`GridTooLargeError` :func:`last_scattering_bands` would raise for these
    arguments (the occupied voxels: sigma_t > 0), raised now: before a render's other passes."""
    V = int(np.count_nonzero(np.asarray(grid.sigma_t) > 0))
    _refuse_bands(cloud, edges.size - 1, V, _bands_plan(cloud, grid, edges, lens_half_angle, V)[-1],
                  int(memory_limit_bytes))


def last_scattering_bands(cloud, grid, geometry, edges: np.ndarray, lens_half_angle: float = 0.0,
                          occupied=None, *, memory_limit_bytes: int | None = None):
    """Exact per-droplet band coefficients on the voxels that hold droplets.

    Parameters
    ----------
    cloud, grid, geometry : the snapshot, its :class:`mitsuspray.medium.VoxelGrid` and the placed
        scene.
    edges : (B + 1,) band edges in theta, rad (:func:`band_edges_rad`).
    lens_half_angle : half angle of the lens's cone of ray directions, rad.
    occupied : (V,) flat indices (grid order (nz, ny, nx)) of the voxels to keep (default:
        those with sigma_t > 0).

    Returns
    -------
    (occupied (V,), beta (V, B) float32 per m per sr, sigma_fwd (V,) float64 per m)

    The band averages and the forward cone's remainder are linear in dC/dOmega: they are
    computed once per node of :func:`mitsuspray.optics.droplet_scattering_nodes` (the distinct
    diameters, or the table's sizes over the whole cloud's diameter range) and each parcel
    gets its diameter's row or its linear interpolation between two table sizes, equal to the
    per-parcel product to rounding (tests/engine/test_ms_field.py); the per-parcel work is
    then the B bands, not the ~1000 sub-angles.
    """
    nz, ny, nx = grid.shape
    h = float(grid.voxel_size_m)
    if occupied is None:
        occupied = np.flatnonzero(np.asarray(grid.sigma_t).ravel() > 0)
    occupied = np.asarray(occupied, np.int64)
    B = edges.size - 1
    V = occupied.size
    mem = int(memory_limit_bytes if memory_limit_bytes is not None else
              geometry.scene.grid.memory_limit_bytes)
    th, W_sm, W_plain, half_all, S, need = _bands_plan(cloud, grid, edges, lens_half_angle, V)
    _refuse_bands(cloud, B, V, need, mem)
    lut = np.full(nz * ny * nx, -1, np.int64)
    lut[occupied] = np.arange(V)
    mu_sub = np.cos(th)
    order = np.argsort(mu_sub)
    mu_sorted = mu_sub[order]
    acc = np.zeros((V, B), np.float32)  # each chunk's sums in float64, added in float32
    acc_fwd = np.zeros(V)
    dims = np.array([nx, ny, nz], dtype=np.int64)
    R = max(1, BAND_BLOCK // max(B, 1))  # voxels per block of a chunk's product
    # dC/dOmega is linear in the node values (the distinct diameters, or the table's sizes with
    # each parcel linear in size parameter between two), and so are the band averages and the
    # forward cone's remainder: both once per node, then each parcel's interpolation of them
    nodes = droplet_scattering_nodes(grid.optics, cloud.diameter, mu_sorted, None,
                                     max_exact=MAX_EXACT_BAND_DIAMETERS)
    dcs_th = np.empty_like(nodes.dcs)
    dcs_th[:, order] = nodes.dcs
    band_nodes = dcs_th @ W_sm  # (K, B) band-averaged dC/dOmega, m^2/sr
    cone_nodes = dcs_th @ W_plain.sum(axis=1)  # (K,) scattered outside the forward cone, m^2
    del dcs_th
    u = (geometry.to_scene(cloud.position) - grid.lower) / h
    cell = np.clip(np.floor(u), 0, dims - 1).astype(np.int64)
    by_voxel = np.argsort((cell[:, 2] * ny + cell[:, 1]) * nx + cell[:, 0], kind="stable")
    del cell
    for a in range(0, len(cloud), S):
        sl = by_voxel[a:a + S]
        ci, cw = deposit_weights(u[sl], dims, grid.kernel, None if half_all is None else half_all[sl])
        li = np.where(cw > 0, lut[ci], -1)
        ok = li >= 0
        touch = ok.any(1)
        if not touch.any():
            continue
        sel = sl[touch]
        band = nodes.at_droplets(band_nodes, sel)  # (n, B) band-averaged dC/dOmega, m^2/sr
        fwd = nodes.c_sca[sel] - nodes.at_droplets(cone_nodes, sel)  # scattered inside the forward cone, m^2
        w = cw[touch] * cloud.count[sel][:, None]
        okt = ok[touch]
        rows = np.nonzero(okt)
        vi = li[touch][okt]
        ww = w[okt]
        # sum over the chunk's (voxel, parcel) pairs as a sparse product (np.add.at is slow)
        vu, vk = np.unique(vi, return_inverse=True)
        acc_fwd += np.bincount(vi, weights=ww * fwd[rows[0]], minlength=V)
        prod = sparse.csr_matrix((ww, (vk, rows[0])), shape=(vu.size, band.shape[0]))
        del ci, cw, li, ok, w, okt, rows, vi, ww, vk
        # the product in blocks of voxels: a wide kernel touches up to m^3 voxels per parcel,
        # and (voxels x bands) float64 with its float32 copy of acc would outgrow the chunk
        for r in range(0, vu.size, R):
            part = prod if vu.size <= R else prod[r:r + R]
            acc[vu[r:r + R]] += part @ band
        del prod, part, vu, band, fwd
    inv_v = 1.0 / h**3
    acc *= np.float32(inv_v)
    return occupied, acc, np.clip(acc_fwd * inv_v, 0.0, None)


def class_bands(medium, edges: np.ndarray, lens_half_angle: float = 0.0):
    """Band coefficients from the medium's size classes (for media given as arrays, without
    parcels): ``beta_b = sum_k sigma_s_k <p_k>_b`` with each class's tabulated phase function
    averaged over the band (and the lens, as :func:`last_scattering_bands`).

    Returns (occupied render-layout flat indices (V,), beta (V, B) float32 and sigma_fwd (V,),
    per length unit of the medium)."""
    th, W_sm, W_plain = _band_weights(edges, lens_half_angle)
    mu = np.cos(th)
    p = np.stack([np.interp(mu, medium.mu, medium.phase[k]) for k in range(medium.n_classes)])
    band_k = p @ W_sm  # (K, B)
    fwd_k = 1.0 - p @ W_plain.sum(axis=1)  # share of each class's scattering inside the cone
    sk = medium.sigma_s_k.reshape(medium.n_classes, -1).astype(np.float64)
    occ = np.flatnonzero(medium.sigma_t.ravel() > 0)
    beta = (sk[:, occ].T @ band_k).astype(np.float32)
    fwd = np.clip(sk[:, occ].T @ fwd_k, 0.0, None)
    return occ, beta, fwd


def _disk_points(n: int) -> np.ndarray:
    """n deterministic points on the unit disk, equal areas (a sunflower spiral)."""
    if n <= 1:
        return np.zeros((1, 2))
    k = np.arange(n) + 0.5
    r = np.sqrt(k / n)
    phi = k * math.pi * (3.0 - math.sqrt(5.0))
    return np.stack([r * np.cos(phi), r * np.sin(phi)], axis=1)


def _footprint_points(n: int) -> np.ndarray:
    u = (np.arange(n) + 0.5) / n
    a, b = np.meshgrid(u, u, indexing="ij")
    return np.stack([a.ravel(), b.ravel()], axis=1)


def _overlap(n_pix: int, px: float, u0: float, n_int: int, s: float) -> np.ndarray:
    """(n_pix, n_int) share of each pixel [c px, (c + 1) px) covered by each internal cell
    [u0 + k s, u0 + (k + 1) s)."""
    a = np.arange(n_pix)[:, None] * px
    b = u0 + np.arange(n_int)[None, :] * s
    return np.clip(np.minimum(a + px, b + s) - np.maximum(a, b), 0.0, None) / px


def check_pass_memory(rows: int, cols: int, ri: int, ci: int, limit_bytes: int, source: str = "") -> None:
    """Refuse a camera pass whose internal grid (ri x ci cells, three float64 images) and pixel
    weights (rows x ri and cols x ci) exceed ``limit_bytes``, before they are allocated: an
    image far wider or taller than the scene's field of view at its pixel size (the pixel
    size follows the columns) would need more cells than any voxel grid."""
    need = 8 * (3 * int(ri) * int(ci) + int(rows) * int(ri) + int(cols) * int(ci))
    if need > int(limit_bytes):
        raise RenderError(
            f"{source}: a {int(rows)} x {int(cols)} px image needs a {int(ri)} x {int(ci)} cell camera pass "
            f"({need / 2**20:.0f} MiB), above grid.memory_limit_MB = {int(limit_bytes) / 2**20:.0f}: the pixel "
            "size is the field of view's width / cols, so rows / cols far from the camera's own aspect ratio "
            "reach far beyond the field of view; check resolution (rows, cols)")


def _aligned_grid(cam, med, rows: int, cols: int, step: float, limit_bytes: int, source: str = ""):
    """An internal pass grid whose cells nest in the voxel columns, where the image axes run
    along two grid axes of equal voxel edge: (its camera, row and column area weights onto the
    pixels), else None. Footprint points at fixed fractions of pixels that straddle voxel edges
    sample the columns unevenly: the image of each voxel moved by up to a quarter voxel with
    2 x 2 points on voxel-sized pixels (the sample's dense first 5-mm bin read 3 % dark,
    validation/results/field_footprint.md); cells inside one column image it at its place
    (exactly for a telecentric camera)."""
    e_c, e_r = np.asarray(cam.e_col, float), np.asarray(cam.e_row, float)
    a_c, a_r = int(np.argmax(np.abs(e_c))), int(np.argmax(np.abs(e_r)))
    if a_c == a_r or abs(abs(e_c[a_c]) - 1) > 1e-9 or abs(abs(e_r[a_r]) - 1) > 1e-9:
        return None
    h = float(med.voxel[a_c])
    if abs(float(med.voxel[a_r]) - h) > 1e-9 * h:
        return None
    s = h / max(1, int(round(h / step)))
    px = float(cam.pixel_size)
    org = np.asarray(cam.image_origin, float)
    corner = np.asarray(med.corner, float)

    def start(a, e):  # the internal grid's start along one image axis, in (-s, 0]
        phi = ((corner[a] - org[a]) * e[a]) % s
        return phi - s if phi > 1e-12 * s else 0.0

    u0, v0 = start(a_c, e_c), start(a_r, e_r)
    ci = int(math.ceil((cols * px - u0) / s - 1e-9))
    ri = int(math.ceil((rows * px - v0) / s - 1e-9))
    check_pass_memory(rows, cols, ri, ci, limit_bytes, source)
    cam_i = replace(cam, image_origin=org + u0 * e_c + v0 * e_r, pixel_size=s)
    return cam_i, _overlap(rows, px, v0, ri, s), _overlap(cols, px, u0, ci, s)


def _emission_tables(sheet, medium, n: int, rng):
    """Photon starts on the grid face where the sheet enters, as
    :func:`mitsuspray.engine.plugins.light_tracer._emission` (cells by power x (1 - T) of their row,
    the sheet's profile across the cell, uniform along the axis; equal weights after the forced
    first flight), but stratified: cells get their expected share of photons (systematic
    sampling: photon i of n lies in the cell where the power's CDF passes (i + r) / n), and
    within a cell the photons follow a randomly shifted R3 sequence over the two face
    coordinates and the depth of the first collision. Unbiased (each coordinate is uniform); a
    pixel's noise from where photons start and first scatter mostly cancels.

    Returns the per-cell tables the kernel makes each photon from
    (:func:`mitsuspray.engine._field_kernels._emit`; ``emit_photons`` materialises them), or
    None when the sheet puts no power into the grid."""
    fc = face_cells(sheet, medium)
    Wc = (fc.power * -np.expm1(-fc.tau_row)).ravel()
    total = float(Wc.sum())
    if not total > 0 or n < 1:
        return None
    cdf = np.cumsum(Wc) / total
    r0 = rng.random()
    shift = rng.random((Wc.size, 3))
    # the first photon of each cell c >= 1: the first i with (i + r0) / n >= cdf[c - 1]
    i = np.clip(np.ceil(cdf[:-1] * n - r0), 0, n).astype(np.int64)
    for _ in range(2):  # the exact comparison the kernel's search makes
        i = np.where((i > 0) & ((i - 1 + r0) / n >= cdf[:-1]), i - 1, i)
        i = np.where((i < n) & ((i + r0) / n < cdf[:-1]), i + 1, i)
    start = np.concatenate([[0], i]).astype(np.int64)
    with np.errstate(divide="ignore"):  # rows without extinction get no photons
        w = total / n / -np.expm1(-fc.tau_row.ravel())
    if sheet.profile == "gaussian":
        sg = float(sheet.sigma)
        q_lo, q_hi = special.ndtr(fc.s_lo / sg), special.ndtr(fc.s_hi / sg)
    else:
        sg = 0.0
        q_lo = q_hi = np.zeros_like(fc.s_lo)
    return dict(e_cdf=cdf, e_start=start, e_shift=shift, e_w=np.ascontiguousarray(w),
                e_axis=np.ascontiguousarray(np.stack([fc.a_lo, fc.len_a]), float),
                e_across=np.ascontiguousarray(np.stack([fc.s_lo, fc.s_hi, q_lo, q_hi]), float),
                e_frame=np.ascontiguousarray(medium.frame, float),
                e_par=np.array([r0, fc.a0, fc.sgn_a, fc.s0, fc.sgn_n, sg], float))


def _phase_cdf(medium):
    """Node values and node CDF (2 pi integral over mu, trapezoid) of each class's phase table."""
    pdf = np.clip(np.asarray(medium.phase, float), 0.0, None)
    dmu = float(medium.mu[1] - medium.mu[0])
    cdf = np.zeros_like(pdf)
    cdf[:, 1:] = np.cumsum(0.5 * (pdf[:, 1:] + pdf[:, :-1]) * dmu, axis=1)
    return np.ascontiguousarray(pdf), np.ascontiguousarray(cdf), float(medium.mu[0]), dmu


def _sheet_source(inputs, mu_cam) -> np.ndarray:
    """The sheet's single scattering toward the camera per voxel (render layout, W m^-2 per
    length per sr): beta at the chief ray's angle x the voxel average of E T_sheet."""
    med, sheet = inputs.medium, inputs.sheet
    n0, n1, n2 = med.shape
    h = med.voxel
    out = np.zeros(med.shape)
    if med.beta is None:
        return out
    fc = face_cells(sheet, med)  # the profile's share of each voxel across and along
    frac_n, frac_a = fc.width_n / h[2], fc.len_a / h[1]
    s = med.sigma_t.astype(np.float64)
    tau0 = med.tau_sheet_entry()
    x = s * h[0]
    t_avg = np.exp(-tau0) * np.where(x > 1e-8, -np.expm1(-x) / np.where(x > 1e-8, x, 1.0), 1.0)
    E = float(sheet.irradiance_w_m2) * t_avg * frac_a[None, :, None] * frac_n[None, None, :]
    k0 = med.beta_k0
    nk = med.beta.shape[3]
    bmu = med.beta_mu
    mu_slab = np.broadcast_to(mu_cam if mu_cam.shape[2] == 1 else mu_cam[:, :, k0:k0 + nk], (n0, n1, nk))
    if bmu.size == 1:
        b = med.beta[0].astype(np.float64)
    else:
        pos = np.clip(np.interp(mu_slab, bmu, np.arange(bmu.size)), 0, bmu.size - 1)
        i = np.minimum(pos.astype(np.int64), bmu.size - 2)
        f = pos - i
        flat = np.arange(n0 * n1 * nk)
        bt = med.beta.reshape(bmu.size, -1).astype(np.float64)
        b = ((1 - f.ravel()) * bt[i.ravel(), flat] + f.ravel() * bt[i.ravel() + 1, flat]).reshape(n0, n1, nk)
    out[:, :, k0:k0 + nk] = b * E[:, :, k0:k0 + nk]
    return out


def camera_pass_grid(inputs, rows: int, cols: int, lens_tan: float, settings: FieldSettings):
    """The camera pass's internal grid, no finer than half a voxel, resampled to the rows x
    cols pixels: (the pixels' camera, the internal grid's, the aligned grid's (camera, row and
    column weights) or None, internal rows, internal columns). Its memory is checked against
    ``grid.memory_limit_MB`` first (:func:`check_pass_memory`): the render calls this before
    its other passes."""
    med = inputs.medium
    cam = camera_data(inputs, rows, cols, lens_tan)
    px = float(cam.pixel_size)
    step = max(px, 0.5 * float(med.voxel.min()))
    limit, src = int(inputs.scene.grid.memory_limit_bytes), str(inputs.scene.source)
    aligned = _aligned_grid(cam, med, rows, cols, step, limit, src) if settings.align else None
    if aligned is not None:
        return cam, aligned[0], aligned, aligned[1].shape[1], aligned[2].shape[1]
    ri, ci = max(1, int(round(rows * px / step))), max(1, int(round(cols * px / step)))
    check_pass_memory(0, 0, ri, ci, limit, src)
    cam_i = camera_data(inputs, ri, ci, lens_tan) if (ri, ci) != (rows, cols) else cam
    return cam, cam_i, None, ri, ci


def field_image(inputs, grid, rows: int, cols: int, lens_tan: float, settings: FieldSettings):
    """Orders >= 2 of ``inputs`` on a rows x cols image by the field estimator.

    Parameters
    ----------
    inputs : RenderInputs
        From :func:`mitsuspray.engine.prepare` (or :func:`inputs_from_arrays`: the size classes
        then give the band coefficients).
    grid : VoxelGrid or None
        The grid the medium was made from (per-droplet bands); None: the size classes.
    rows, cols : int
        Pixels of the image, over the scene camera's field of view.
    lens_tan : float
        tan of the lens's object-side acceptance half angle (0: pinhole or telecentric).
    settings : FieldSettings
        Photons, forward cone, bands, seed, order cap, ray bundle.

    Returns
    -------
    image : numpy.ndarray
        (rows, cols) float64 radiance of orders >= 2. [W m^-2 sr^-1 per W/m^2 of sheet
        irradiance, as the render]
    info : dict
        Photons, recorded segments, bands, internal grid, seconds per step.
    """
    t0 = time.perf_counter()
    med, sheet = inputs.medium, inputs.sheet
    cam, cam_i, aligned, ri, ci = camera_pass_grid(inputs, rows, cols, lens_tan, settings)
    if aligned is not None:
        _, Wr, Wc = aligned
    n0, n1, n2 = med.shape
    u = SCENE_UNIT_M
    lens_half = math.atan(float(lens_tan))
    edges = band_edges_rad(settings.forward_cone_deg, settings.band_deg)
    if grid is not None and len(inputs.cloud):  # exact per droplet
        occ, beta, sig_fwd = last_scattering_bands(inputs.cloud, grid, inputs.geometry, edges, lens_half)
        # grid order (k along n, j along a, i along s) -> render order (i, j, k), per scene unit
        kk, jj, ii = np.unravel_index(occ, grid.shape)
        occ_r = (ii * n1 + jj) * n2 + kk
        beta_r = np.ascontiguousarray(beta * u, np.float32)
        sig_fwd = sig_fwd * u
    else:  # a medium given as arrays: its size classes
        occ_r, beta_r, sig_fwd = class_bands(med, edges, lens_half)
    lut = np.full(n0 * n1 * n2, -1, np.int64)
    lut[occ_r] = np.arange(occ_r.size)
    sig_t = np.ascontiguousarray(med.sigma_t.ravel(), np.float64)
    fwd = np.zeros(n0 * n1 * n2)
    fwd[occ_r] = sig_fwd
    sig_eff = np.clip(sig_t - fwd, 0.0, None)
    t1 = time.perf_counter()

    tele = cam.projection == "telecentric"
    cam_vec = np.asarray(cam.camera_dir if tele else cam.camera_position, float)
    rng = np.random.default_rng([int(settings.seed), 0xF1E1D])
    n_ph = int(settings.photons)
    em = _emission_tables(sheet, med, n_ph, rng)
    pdf, cdf, mu0, dmu = _phase_cdf(med)
    nt = max(1, fk.n_threads())
    acc = np.zeros((nt, occ_r.size))
    n_coll = 0
    if em is not None:
        # the kernel's layouts: each voxel's class coefficients together, the bands band-major,
        # sigma_t as float32 where that holds it exactly (the medium's float32 grid)
        sig_k = sig_t.astype(np.float32)
        sig_k = sig_k if np.array_equal(sig_k, sig_t) else sig_t
        sig_s_vk = np.ascontiguousarray(np.asarray(med.sigma_s_k, np.float64).reshape(-1, n0 * n1 * n2).T)
        counts = fk.trace_source(n_ph, em["e_cdf"], em["e_start"], em["e_shift"], em["e_w"], em["e_axis"],
                                 em["e_across"], em["e_frame"], em["e_par"],
                                 np.asarray(sheet.e_sheet, float), int(settings.seed) % (1 << 63),
                                 sig_k, sig_s_vk, np.ascontiguousarray(np.stack([cdf, pdf], -1)),
                                 fk.phase_guide(cdf), mu0, dmu,
                                 np.asarray(med.corner, float), np.asarray(med.voxel, float),
                                 np.array(med.shape, np.int64), tele, cam_vec, float(edges[0]),
                                 float(edges[1] - edges[0]), int(edges.size - 1), lut,
                                 np.ascontiguousarray(beta_r.T), int(settings.max_order),
                                 float(settings.rr_weight), nt, acc, sig_eff, bool(settings.shelter),
                                 fk.shelter_inverse_mean(sig_eff, med.voxel, cam_vec) if tele and settings.shelter
                                 else np.zeros(0), settings.track == "expected", float(settings.aim),
                                 math.radians(settings.forward_cone_deg), math.radians(settings.aim_deg),
                                 int(settings.aim_orders))
        n_coll = int(counts.sum())
    j_ms = np.zeros(n0 * n1 * n2)
    j_ms[occ_r] = acc.sum(axis=0)
    t2 = time.perf_counter()

    # the chief ray's scattering angle at each voxel (for the sheet's single scattering)
    if tele:
        mu_cam = np.full((1, 1, 1), float(np.asarray(sheet.e_sheet) @ cam_vec))
    else:
        cx = med.corner[0] + (np.arange(n0) + 0.5) * med.voxel[0]
        cy = med.corner[1] + (np.arange(n1) + 0.5) * med.voxel[1]
        cz = med.corner[2] + (np.arange(n2) + 0.5) * med.voxel[2]
        X, Y, Z = np.meshgrid(cx, cy, cz, indexing="ij")
        v = np.stack([cam_vec[0] - X, cam_vec[1] - Y, cam_vec[2] - Z])
        mu_cam = (np.tensordot(np.asarray(sheet.e_sheet, float), v, axes=1)
                  / np.linalg.norm(v, axis=0))
    j_ss = _sheet_source(inputs, mu_cam).ravel()

    out = np.zeros((3, ri, ci))
    fk.camera_pass(ri, ci, np.asarray(cam_i.image_origin, float), np.asarray(cam_i.e_col, float),
                   np.asarray(cam_i.e_row, float), float(cam_i.pixel_size), tele, cam_vec,
                   float(lens_tan), _disk_points(settings.lens_points if lens_tan > 0 else 1),
                   _footprint_points(settings.footprint), sig_t, sig_eff, j_ms, j_ss,
                   np.asarray(med.corner, float), np.asarray(med.voxel, float),
                   np.array(med.shape, np.int64), bool(settings.trilinear), out)
    img_i = out[0] + out[1] - out[2]
    if aligned is not None:
        img = Wr @ img_i @ Wc.T
    elif (ri, ci) != (rows, cols):
        r = (np.arange(rows) + 0.5) * ri / rows - 0.5
        c = (np.arange(cols) + 0.5) * ci / cols - 0.5
        R, C = np.meshgrid(r, c, indexing="ij")
        img = ndimage.map_coordinates(img_i, [R, C], order=1, mode="nearest")
    else:
        img = img_i
    t3 = time.perf_counter()
    info = {"estimator": "field", "photons": n_ph, "collisions_recorded": n_coll,
            "bands": int(edges.size - 1), "band_deg": float(settings.band_deg),
            "forward_cone_deg": float(settings.forward_cone_deg), "track": settings.track,
            "aim": float(settings.aim), "aim_deg": float(settings.aim_deg), "aim_orders": int(settings.aim_orders),
            "occupied_voxels": int(occ_r.size),
            "per_droplet": bool(grid is not None and len(inputs.cloud)), "internal_shape": [ri, ci],
            "single_scattering_pass_mean": float(out[2].mean()),
            "forward_chain_share": float(out[1].sum() - out[2].sum()) / max(float(img_i.sum()), 1e-300),
            "seconds": {"bands": t1 - t0, "photons": t2 - t1, "camera_pass": t3 - t2}}
    return img, info
