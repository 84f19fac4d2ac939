"""A deterministic estimate of the multiply scattered light: delta-M single scattering plus
order-by-order P1 transport of the rest.

One file: ``incoherent_ms`` is one estimate whose terms (delta-M single scattering, the P1
source, the order-by-order solve, the camera integral) share the voxel grid and conventions;
each term is its own function, tested on its own.

The ``incoherent_ms`` shortcut model is the sum of these terms on the render's voxel grid
(:mod:`mitsuspray.medium`), all in radiance per unit sheet irradiance (W m^-2 sr^-1):

1. **Single scattering with the forward lobe kept in the beam.** The size classes' phase
   functions are truncated at ``truncation_deg`` (delta-M style [1]_, [2]_, :func:`mitsuspray.optics.truncate`):
   the fraction ``f_k`` of class k's scattering inside the truncation cone is treated as
   unscattered, so the extinction along the sheet and the camera ray is
   ``sigma_t* = sigma_t - sum_k f_k sigma_s,k`` and a parcel scatters ``C_sca* p*(theta) =
   C_sca p(theta)`` toward the camera (outside the cone the product is unchanged). This is
   :func:`mitsuspray.models.incoherent.incoherent_image` on the truncated optics and grid
   (:func:`truncated_grid`): orders >= 2 that stay inside the forward cone are counted.
2. **Transport of the rest, order by order.** The light the sheet loses by (truncated)
   scattering, ``Q0 = sum_parcels n C_sca* E_sheet exp(-tau_sheet*) / V`` (W m^-3 per W m^-2),
   with its first moment ``Q1 = g* Q0 e_sheet`` (g* of the truncated table), is the source of
   the once-scattered light. On a coarsened copy of the grid (blocks of ``coarsen`` voxels)
   the light scattered n times (n = 1..``n_orders``) streams without scattering again, in P1
   form [3]_ (removal sigma_t*, ``D = 1 / (3 sigma_t*)``), and is the source of order n + 1
   (``sigma_s* phi_n``, first moment ``sigma_s* g* F_n``); the light scattered more often
   diffuses (one P1 solve with scattering, ``sigma_tr = sigma_a + sigma_s* (1 - g*)``):

       -div(D grad phi) + sigma_rem phi = Q0 - 3 div(D Q1),

   cell-centred finite volumes (7-point), harmonic-mean face diffusivities, conjugate
   gradients. Each solve uses the Levermore-Pomraning flux limiter [4]_ (:func:`solve_diffusion`):
   light cannot diffuse faster than it streams (``|F| <= phi``), which plain P1 violates in
   the optically thin cells around the core (there it lets light escape at once). Cells
   without medium are outside: a face between a medium cell and an empty cell (or the grid's
   edge) has the Marshak (vacuum) condition ``phi + 2 D d phi / dn = 0``.
3. **Toward the camera.** Light scattered n times out of a beam along e_sheet has, for a
   phase function that is the same everywhere, the angular distribution of the n-fold
   spherical convolution of the phase function about e_sheet (Legendre moments
   ``g_l^n``); scattered once more by class k it reaches a camera at ``mu_cs = e_sheet .
   e_cam`` with the density ``sum_l (2l+1)/(4 pi) g_k,l g_l^n P_l(mu_cs)`` per sr
   (:func:`order_phase_factors`; well below isotropic for the first orders at 90 deg, where
   a Mie phase function is small, and tending to isotropic as n grows; ``A_k,n`` = 4 pi x
   that density). The emission toward the camera is
   ``J = sum_n phi_n sum_k sigma_s,k* A_k,n / (4 pi) + 3 sigma_s* g* F_grad . e_cam / (4 pi)``
   (W m^-3 sr^-1; the last term is the P1 in-scattering of the net flux driven by the fluence
   gradient, across the sheet, bounded by ``|F| <= phi``), which the camera integrates
   through the fine grid's truncated transmittance.

There is no fitted constant. Limits (tested in tests/models/test_diffusion.py): albedo 0 -> no
diffuse term; optically thin -> the diffuse term vanishes as tau^2 against single
scattering; at albedo 1 the light leaving through the vacuum faces equals the source
(conservation); a uniform 1-D slab reproduces the analytic diffusion solution; the phase
factors of Henyey-Greenstein tables are Henyey-Greenstein with ``g^(n+1)``; the total light
toward the camera from a homogeneous droplet box agrees with the project's random-walk core.

For the default telecentric camera at 90 deg the camera integral is exact per voxel column
(:func:`column_radiance`, resampled bilinearly onto the pixels); other cameras splat each voxel's
transmitted emission at its projected centre (:func:`voxel_image`, slower).

What it does not model: the correlation between where the multiply scattered light is and
where it goes (its angular distribution is taken as that of an unbounded medium, about the
sheet direction, plus the P1 flux across the sheet); P1 streaming is crude within a few
coarse cells of the source; the defocus blur of a finite camera aperture (the diffuse light
comes from off the focal plane).

References
----------
.. [1] W. J. Wiscombe, "The delta-M method: rapid yet accurate radiative flux calculations
       for strongly asymmetric phase functions", *Journal of the Atmospheric Sciences*
       34(9), 1408-1422, 1977 (the truncation of the forward peak).
.. [2] J. H. Joseph, W. J. Wiscombe and J. A. Weinman, "The delta-Eddington approximation for
       radiative flux transfer", *Journal of the Atmospheric Sciences* 33(12), 2452-2459,
       1976.
.. [3] A. Ishimaru, *Wave Propagation and Scattering in Random Media*, Academic Press, 1978,
       ch. 9 (diffusion with a collimated source, its first-moment term and the Marshak
       boundary condition).
.. [4] C. D. Levermore and G. C. Pomraning, "A flux-limited diffusion theory", *The
       Astrophysical Journal* 248, 321-334, 1981.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from mitsuspray import _lazy
from mitsuspray import medium as voxels
from mitsuspray import optics as _optics
from mitsuspray.models.incoherent import incoherent_image
from mitsuspray.models.projection import splat
from mitsuspray.models.registry import ABSOLUTE, ModelSpec, register
from mitsuspray.models.sets import DEFAULTS, FAST

sparse = _lazy.load("scipy.sparse")
sparse_linalg = _lazy.load("scipy.sparse.linalg")

__all__ = ["forward_lobe_image", "DiffusionError", "truncated_grid", "block_mean", "DiffusionSolution",
           "levermore_pomraning", "solve_diffusion", "column_radiance", "grid_image",
           "voxel_image", "sheet_source", "legendre_moments", "legendre_at", "order_phase_factors",
           "incoherent_ms_image"]


class DiffusionError(ValueError):
    """Bad input to the diffusion estimate (names the argument)."""


# ------------------------------------------------------------------------- truncated medium
def truncated_grid(grid, optics_truncated, with_classes: bool = True):
    """The voxel grid with the forward peak of each size class kept in the beam.

    Parameters
    ----------
    grid : mitsuspray.medium.VoxelGrid
        The untruncated grid.
    optics_truncated : mitsuspray.optics.OpticsTable
        :func:`mitsuspray.optics.truncate` of ``grid.optics`` (same classes).
    with_classes : bool, default True
        Keep the (K, nz, ny, nx) class grids; False leaves ``sigma_s_by_class`` without
        classes: enough for optical depths and this model, not for rendering.

    Returns
    -------
    mitsuspray.medium.VoxelGrid
        ``sigma_t* = sigma_t - sum_k f_k sigma_s,k`` [m^-1] and
        ``sigma_s,k* = (1 - f_k) sigma_s,k`` [m^-1]; its cache holds ``sigma_s`` and
        ``sigma_s_g = sum_k g*_k sigma_s,k*`` [m^-1] (float32).

    Notes
    -----
    Exactly what voxelising the parcels with the truncated cross sections gives, because the
    deposition is linear and ``f_k`` is constant per class.
    """
    f = np.asarray(optics_truncated.trunc_fraction, dtype=np.float64)
    if len(f) != grid.n_classes:
        raise DiffusionError(f"optics_truncated has {len(f)} size classes, the grid {grid.n_classes}")
    K = grid.n_classes
    ss = grid.sigma_s_by_class.reshape(K, -1)
    g = np.asarray(optics_truncated.g_table, dtype=np.float64)
    w = np.stack([f, 1.0 - f, (1.0 - f) * g]).astype(np.float32)
    removed, sig_s, sig_sg = (w @ ss).reshape((3,) + grid.shape)  # one BLAS pass over the classes
    sigma_t = np.maximum(grid.sigma_t - removed, 0.0)
    albedo = np.where(sigma_t > 0, sig_s / np.where(sigma_t > 0, sigma_t, 1.0), grid.albedo)
    if with_classes:
        ss_t = grid.sigma_s_by_class * (1.0 - f).astype(np.float32)[:, None, None, None]
    else:
        ss_t = np.zeros((0,) + grid.shape, dtype=np.float32)
    new = replace(grid, sigma_t=sigma_t.astype(np.float32), albedo=albedo.astype(np.float32),
                  sigma_s_by_class=ss_t, optics=optics_truncated,
                  stats={**grid.stats, "truncation_deg": float(optics_truncated.truncation_deg)}, derived={})
    new.derived["sigma_s"] = sig_s.astype(np.float32)
    new.derived["sigma_s_g"] = sig_sg.astype(np.float32)
    return new


def block_mean(a: np.ndarray, factor: int) -> np.ndarray:
    """Mean over blocks of ``factor`` cells along each of the last three axes.

    Parameters
    ----------
    a : numpy.ndarray
        Array (..., nz, ny, nx), any unit.
    factor : int
        Block edge in cells, >= 1.

    Returns
    -------
    numpy.ndarray
        (..., ceil(nz/factor), ceil(ny/factor), ceil(nx/factor)) float64 block means, unit of
        ``a``; the zero padding up to a multiple of ``factor`` counts as empty cells.
    """
    if factor < 1:
        raise DiffusionError(f"coarsen factor must be >= 1, got {factor}")
    a = np.asarray(a)
    if factor == 1:
        return a.astype(np.float64)
    lead = a.shape[:-3]
    n = a.shape[-3:]
    m = tuple(-(-s // factor) for s in n)
    pad = [(0, 0)] * len(lead) + [(0, mm * factor - s) for mm, s in zip(m, n)]
    b = np.pad(a, pad)
    b = b.reshape(lead + (m[0], factor, m[1], factor, m[2], factor))
    k = len(lead)
    return b.sum(axis=k + 5, dtype=np.float64).sum(axis=k + 3).sum(axis=k + 1) / float(factor) ** 3


# ------------------------------------------------------------------------------ the solver
class DiffusionSolution:
    """The solution of :func:`solve_diffusion`.

    Attributes
    ----------
    phi : numpy.ndarray
        (nz, ny, nx) fluence, zero outside the medium. [source unit x m; W m^-2 per W m^-2 of
        sheet irradiance for the model's source]
    D : numpy.ndarray
        (nz, ny, nx) diffusivity used. [m]
    F : numpy.ndarray
        (3, nz, ny, nx) net diffuse flux ``-D grad phi + 3 D q1`` at cell centres (components
        along grid x, y, z). [unit of phi]
    leak, absorbed, source_power : float
        Power leaving through the vacuum faces, absorbed, and emitted by the source;
        ``leak + absorbed = source_power``. [source unit x m^3]
    iterations : int
        Conjugate-gradient iterations (all limiter sweeps).
    residual : float
        Final relative residual. [dimensionless]
    """

    def __init__(self, phi, D, F, leak, absorbed, source_power, iterations, residual):
        self.phi, self.D, self.F = phi, D, F
        self.leak, self.absorbed, self.source_power = leak, absorbed, source_power
        self.iterations, self.residual = iterations, residual


def levermore_pomraning(R: np.ndarray) -> np.ndarray:
    """Levermore-Pomraning flux limiter [1]_.

    Parameters
    ----------
    R : array_like
        ``|grad phi| / (sigma_tr phi)``, >= 0. [dimensionless]

    Returns
    -------
    numpy.ndarray
        ``lambda(R) = (coth R - 1/R) / R``: 1/3 for R -> 0 (diffusion), 1/R for R -> infinity
        (free streaming, ``|F| = phi``); a series ``1/3 - R^2/45`` below R = 1e-3.
        [dimensionless]

    References
    ----------
    .. [1] C. D. Levermore and G. C. Pomraning, "A flux-limited diffusion theory", *The
           Astrophysical Journal* 248, 321-334, 1981.
    """
    R = np.asarray(R, dtype=np.float64)
    out = np.full(R.shape, 1.0 / 3.0)
    big = R > 1e-3
    r = R[big]
    out[big] = (1.0 / np.tanh(r) - 1.0 / r) / r
    small = ~big
    out[small] = 1.0 / 3.0 - R[small] ** 2 / 45.0
    return out


def solve_diffusion(sigma_tr, sigma_a, q0, h: float, q1=None, *, medium=None,
                    open_axes=(0, 1, 2), flux_limiter: bool = False, limiter_iterations: int = 4,
                    d_max_cells: float = 1e3, rtol: float = 1e-6,
                    maxiter: int = 5000) -> DiffusionSolution:
    """Steady P1 diffusion on a cell-centred grid.

    Parameters
    ----------
    sigma_tr : numpy.ndarray
        (nz, ny, nx) transport coefficient. [m^-1]
    sigma_a : numpy.ndarray
        (nz, ny, nx) absorption coefficient. [m^-1]
    q0 : numpy.ndarray
        (nz, ny, nx) isotropic source. [W m^-3, or any consistent unit]
    h : float
        Cell edge. [m]
    q1 : numpy.ndarray, optional
        (3, nz, ny, nx) first moment of the source (components along grid x, y, z), unit of
        ``q0``; None: isotropic source.
    medium : numpy.ndarray of bool, optional
        (nz, ny, nx) cells that hold medium (default: ``sigma_tr > 0`` or ``q0 > 0``). Faces
        toward other cells are vacuum (Marshak) boundaries.
    open_axes : tuple of int, default (0, 1, 2)
        Grid axes (0 = x, 1 = y, 2 = z) whose outer faces are vacuum boundaries; the others
        reflect (zero flux): a slab infinite along y and z is ``open_axes=(0,)``.
    flux_limiter : bool, default False
        Levermore-Pomraning flux-limited diffusion [1]_, ``D = lambda(R) / sigma_tr`` with
        ``R = |grad phi| / (sigma_tr phi)`` (:func:`levermore_pomraning`), by fixed-point
        iteration from plain diffusion: light cannot diffuse faster than it streams
        (``|F| <= phi``), which plain P1 violates in optically thin cells. False: plain P1,
        ``D = 1 / (3 sigma_tr)``.
    limiter_iterations : int, default 4
        Solves of the fixed-point iteration with the limiter.
    d_max_cells : float, default 1e3
        Safety cap on D in cells (``D <= d_max_cells h``). [cells]
    rtol : float, default 1e-6
        Conjugate-gradient tolerance (relative residual). [dimensionless]
    maxiter : int, default 5000
        Conjugate-gradient iteration limit.

    Returns
    -------
    DiffusionSolution
        Fluence [unit of q0 x m], diffusivity [m], flux and the power balance.

    Notes
    -----
    Solves ``-div(D grad phi) + sigma_a phi = q0 - 3 div(D q1)`` by finite volumes (7-point),
    harmonic-mean face diffusivities, Marshak faces ``phi + 2 D d phi / dn = 0`` [2]_, by
    Jacobi-preconditioned conjugate gradients (the matrix is SPD).

    References
    ----------
    .. [1] C. D. Levermore and G. C. Pomraning, "A flux-limited diffusion theory", *The
           Astrophysical Journal* 248, 321-334, 1981.
    .. [2] A. Ishimaru, *Wave Propagation and Scattering in Random Media*, Academic Press,
           1978.
    """
    sigma_tr = np.asarray(sigma_tr, dtype=np.float64)
    sigma_a = np.asarray(sigma_a, dtype=np.float64)
    q0 = np.asarray(q0, dtype=np.float64)
    shape = sigma_tr.shape
    if sigma_tr.ndim != 3 or sigma_a.shape != shape or q0.shape != shape:
        raise DiffusionError(f"sigma_tr, sigma_a and q0 must be (nz, ny, nx) arrays of one shape, got "
                             f"{sigma_tr.shape}, {sigma_a.shape}, {q0.shape}")
    if not (h > 0):
        raise DiffusionError(f"cell size h must be > 0 m, got {h}")
    if (sigma_tr < 0).any() or (sigma_a < 0).any() or not np.isfinite(q0).all():
        raise DiffusionError("sigma_tr and sigma_a must be >= 0 and q0 finite")
    if int(limiter_iterations) < 1:
        raise DiffusionError(f"limiter_iterations must be >= 1, got {limiter_iterations}")
    if q1 is not None:
        q1 = np.asarray(q1, dtype=np.float64)
        if q1.shape != (3,) + shape:
            raise DiffusionError(f"q1 must have shape (3,) + {shape}, got {q1.shape}")
    if medium is None:
        medium = (sigma_tr > 0) | (q0 > 0)
    medium = np.asarray(medium, dtype=bool)
    idx = -np.ones(shape, dtype=np.int64)
    n = int(medium.sum())
    idx[medium] = np.arange(n)
    ii = np.flatnonzero(medium.ravel())
    phi = np.zeros(shape)
    F = np.zeros((3,) + shape)
    if n == 0:
        return DiffusionSolution(phi, np.zeros(shape), F, 0.0, 0.0, 0.0, 0, 0.0)
    d_max = d_max_cells * h
    A, V = h * h, h**3
    with np.errstate(divide="ignore"):
        D = np.where(medium, np.minimum(1.0 / (3.0 * sigma_tr), d_max), 0.0)

    # vacuum faces per cell and axis: medium next to a non-medium cell, or an open outer face
    n_vac = np.zeros(shape)
    pairs = []
    for ax in range(3):  # grid axis ax is array axis 2 - ax
        k = 2 - ax
        lo = [slice(None)] * 3
        hi = [slice(None)] * 3
        lo[k], hi[k] = slice(0, -1), slice(1, None)
        lo, hi = tuple(lo), tuple(hi)
        both = medium[lo] & medium[hi]
        out = np.zeros(shape)
        out[lo] += medium[lo] & ~medium[hi]
        out[hi] += medium[hi] & ~medium[lo]
        if ax in open_axes:
            e_lo = [slice(None)] * 3
            e_hi = [slice(None)] * 3
            e_lo[k], e_hi[k] = slice(0, 1), slice(-1, None)
            out[tuple(e_lo)] += medium[tuple(e_lo)]
            out[tuple(e_hi)] += medium[tuple(e_hi)]
        n_vac += out
        pairs.append((lo, hi, both, idx[lo][both], idx[hi][both]))

    def assemble(D):
        rows, cols, vals = [], [], []
        rhs = q0 * V * medium
        for ax, (lo, hi, both, ia, ib) in enumerate(pairs):
            da, db = D[lo][both], D[hi][both]
            d_f = 2.0 * da * db / (da + db)  # harmonic mean: flux continuity across the face
            cf = d_f * A / h
            rows += [ia, ib, ia, ib]
            cols += [ia, ib, ib, ia]
            vals += [cf, cf, -cf, -cf]
            if q1 is not None:  # first-moment flux 3 D_f q1_f through interior faces (antisymmetric)
                m = np.zeros(both.shape)
                m[both] = 3.0 * d_f * 0.5 * (q1[ax][lo][both] + q1[ax][hi][both]) * A
                r = np.zeros(shape)
                r[lo] -= m
                r[hi] += m
                rhs = rhs + r
        # Marshak face, phi + 2 D dphi/dn = 0 at the face half a cell out: conductance 2 D A / (h + 4 D)
        leak_coef = n_vac * 2.0 * D * A / (h + 4.0 * D)
        dvec = (sigma_a * V * medium + leak_coef).ravel()[ii]
        rows.append(np.arange(n))
        cols.append(np.arange(n))
        vals.append(dvec)
        M = sparse.coo_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                       shape=(n, n)).tocsr()
        return M, rhs.ravel()[ii], leak_coef

    total_it = 0
    x = None
    res = 0.0
    for sweep in range(int(limiter_iterations) if flux_limiter else 1):
        M, b, leak_coef = assemble(D)
        bnorm = float(np.linalg.norm(b))
        if bnorm == 0.0:
            x = np.zeros(n)
            break
        dinv = 1.0 / M.diagonal()
        pre = sparse_linalg.LinearOperator((n, n), matvec=lambda v: dinv * v, dtype=np.float64)
        it = [0]

        def count(_):
            it[0] += 1

        try:
            x, info = sparse_linalg.cg(M, b, x0=x, rtol=rtol, maxiter=maxiter, M=pre, callback=count)
        except TypeError:  # scipy < 1.12 spells it tol
            x, info = sparse_linalg.cg(M, b, x0=x, tol=rtol, maxiter=maxiter, M=pre, callback=count)
        if info < 0:
            raise DiffusionError(f"diffusion solve failed (scipy cg info={info})")
        total_it += it[0]
        res = float(np.linalg.norm(M @ x - b) / bnorm)
        phi = np.zeros(shape)
        phi.ravel()[ii] = x
        if flux_limiter and sweep + 1 < limiter_iterations:
            grad = np.sqrt(sum(np.gradient(phi, h, axis=a) ** 2 for a in range(3) if shape[a] > 1))
            with np.errstate(divide="ignore", invalid="ignore"):
                R = np.where(medium & (phi > 0), grad / (np.maximum(sigma_tr, 1e-300) * phi), 0.0)
                lam = levermore_pomraning(np.minimum(R, 1e12))
                D = np.where(medium, np.minimum(lam / np.maximum(sigma_tr, 1e-300), d_max), 0.0)
    phi = np.zeros(shape)
    if x is not None:
        phi.ravel()[ii] = x
    # net flux at cell centres: -D grad phi (central differences) + 3 D q1
    for ax in range(3):
        g = np.gradient(phi, h, axis=2 - ax) if shape[2 - ax] > 1 else np.zeros(shape)
        F[ax] = -D * g + (3.0 * D * q1[ax] if q1 is not None else 0.0)
    F *= medium
    leak = float((leak_coef * phi).sum())
    absorbed = float((sigma_a * V * phi * medium).sum())
    return DiffusionSolution(phi, D, F, leak, absorbed, float((q0 * V * medium).sum()), total_it, res)


# ----------------------------------------------------------------------- sources and camera
def sheet_source(cloud, geometry, optics_truncated, grid_truncated, coarse_h: float, coarse_shape,
                 factor: int, tau_sheet=None):
    """Once-scattered sheet light on the coarse cells.

    Parameters
    ----------
    cloud : ParcelCloud
        The snapshot.
    geometry : mitsuspray.scene.SceneGeometry
        The placed scene (sheet irradiance per unit sheet irradiance).
    optics_truncated : mitsuspray.optics.OpticsTable
        Truncated optics (``C_sca*`` [m^2], ``g*``).
    grid_truncated : mitsuspray.medium.VoxelGrid
        Truncated fine grid.
    coarse_h : float
        Coarse cell edge. [m]
    coarse_shape : tuple of int
        (nz, ny, nx) of the coarse grid.
    factor : int
        Fine voxels per coarse cell along each axis.
    tau_sheet : array_like, optional
        Lit parcels' optical depths to the sheet entry on ``grid_truncated``, if already known.
        [dimensionless]

    Returns
    -------
    q0 : numpy.ndarray
        (nz, ny, nx) isotropic source. [W m^-3 per W m^-2 of sheet irradiance]
    q1x : numpy.ndarray
        (nz, ny, nx) its first moment along the sheet (grid x).
        [W m^-3 per W m^-2 of sheet irradiance]

    Notes
    -----
    Per lit parcel ``n C_sca* E_sheet exp(-tau_sheet*)`` (the power the sheet loses to
    scattering outside the forward cone there), deposited into the coarse cell that holds it
    and divided by the cell volume; ``q1x = g*_k q0``.
    """
    pos = cloud.position
    E = np.asarray(geometry.sheet_irradiance(pos), dtype=np.float64)
    lit = E > 0
    q0 = np.zeros(coarse_shape)
    q1 = np.zeros(coarse_shape)
    if not lit.any():
        return q0, q1
    p = pos[lit]
    d = cloud.diameter[lit]
    _, c_sca = optics_truncated.parcel_cross_sections(d)
    if tau_sheet is None:
        tau_sheet = voxels.optical_depth_to_sheet_entry(grid_truncated, p)
    tau = np.asarray(tau_sheet, dtype=np.float64)
    w = cloud.count[lit] * np.asarray(c_sca) * E[lit] * np.exp(-tau)
    g = np.asarray(optics_truncated.g_table)[optics_truncated.bin_index(d)]
    u = grid_truncated.to_index(p) / factor
    nz, ny, nx = coarse_shape
    i = np.clip(np.floor(u).astype(np.int64), 0, [nx - 1, ny - 1, nz - 1])
    flat = (i[:, 2] * ny + i[:, 1]) * nx + i[:, 0]
    V = coarse_h**3
    q0 = np.bincount(flat, weights=w, minlength=nz * ny * nx).reshape(coarse_shape) / V
    q1 = np.bincount(flat, weights=w * g, minlength=nz * ny * nx).reshape(coarse_shape) / V
    return q0, q1


def column_radiance(sigma_t: np.ndarray, j: np.ndarray, h: float, cum=None) -> np.ndarray:
    """Radiance leaving the grid's top z face through each voxel column.

    Parameters
    ----------
    sigma_t : numpy.ndarray
        (nz, ny, nx) extinction coefficient. [m^-1]
    j : numpy.ndarray
        (nz, ny, nx) emission. [W m^-3 sr^-1 per unit sheet irradiance]
    h : float
        Voxel edge. [m]
    cum : numpy.ndarray, optional
        (nz+1, ny, nx) optical depths from each z face to the top
        (``VoxelGrid.cum_z_from_top``), computed if None. [dimensionless]

    Returns
    -------
    numpy.ndarray
        (ny, nx) radiance. [W m^-2 sr^-1 per unit sheet irradiance]

    Notes
    -----
    ``L = sum_k J_k (T_{k+1} - T_k) / sigma_k`` with ``T_k = exp(-tau from face k to the top)``,
    exact for ``J`` and ``sigma_t`` constant in each voxel; ``h T_{k+1}`` for an empty voxel.
    """
    s = np.asarray(sigma_t)
    if cum is None:
        st = s.astype(np.float64) * h
        cum = np.zeros((st.shape[0] + 1,) + st.shape[1:])
        cum[:-1] = np.cumsum(st[::-1], axis=0)[::-1]
    T = np.exp(-cum.astype(np.float32))
    dT = T[1:] - T[:-1]  # sigma_k * integral of exp(-tau) over voxel k (exact)
    thin = s * h < 1e-6
    with np.errstate(divide="ignore", invalid="ignore"):
        cell = np.where(thin, np.float32(h) * T[1:], dT / np.where(thin, np.float32(1.0), s))
    return (j * cell).sum(0, dtype=np.float64)


def grid_image(grid, geometry, column: np.ndarray) -> np.ndarray:
    """Resample an image on the grid's voxel columns onto the camera's pixels.

    Parameters
    ----------
    grid : mitsuspray.medium.VoxelGrid
        The grid (telecentric camera along grid z).
    geometry : mitsuspray.scene.SceneGeometry
        The placed camera.
    column : numpy.ndarray
        (ny, nx) image on the (x, y) voxel columns, any unit.

    Returns
    -------
    numpy.ndarray
        (rows, cols) image, bilinear between column centres, 0 outside the grid; unit of
        ``column``.
    """
    rows, cols = geometry.pixel_centers()
    w = geometry.pixel_to_world(rows, cols)
    u = grid.to_index(w.reshape(-1, 3))
    nx, ny, _ = grid.resolution
    x = u[:, 0] - 0.5
    y = u[:, 1] - 0.5
    inside = (u[:, 0] >= 0) & (u[:, 0] <= nx) & (u[:, 1] >= 0) & (u[:, 1] <= ny)
    x0 = np.clip(np.floor(x).astype(np.int64), 0, nx - 1)
    y0 = np.clip(np.floor(y).astype(np.int64), 0, ny - 1)
    x1 = np.minimum(x0 + 1, nx - 1)
    y1 = np.minimum(y0 + 1, ny - 1)
    fx = np.clip(x - x0, 0.0, 1.0)
    fy = np.clip(y - y0, 0.0, 1.0)
    c = np.asarray(column, dtype=np.float64)
    v = ((1 - fy) * ((1 - fx) * c[y0, x0] + fx * c[y0, x1]) + fy * ((1 - fx) * c[y1, x0] + fx * c[y1, x1]))
    return np.where(inside, v, 0.0).reshape(rows.shape)


def _camera_along_grid_z(geometry, grid) -> bool:
    return geometry.projection == "telecentric" and np.allclose(geometry.camera_dir, grid.rotation[2], atol=1e-9)


def voxel_image(grid, geometry, j: np.ndarray) -> np.ndarray:
    """Image of voxel emission for any camera.

    Parameters
    ----------
    grid : mitsuspray.medium.VoxelGrid
        The grid whose transmittance to the camera applies.
    geometry : mitsuspray.scene.SceneGeometry
        The placed camera.
    j : numpy.ndarray
        (nz, ny, nx) emission. [W m^-3 sr^-1 per unit sheet irradiance]

    Returns
    -------
    numpy.ndarray
        (rows, cols) radiance. [W m^-2 sr^-1 per unit sheet irradiance]

    Notes
    -----
    Each voxel's ``J V exp(-tau_cam)`` (transmittance from its centre,
    :func:`mitsuspray.medium.optical_depth_to_camera`) is splatted at its projected centre and
    divided by the pixel's object-plane area; blurred by a voxel compared with
    :func:`column_radiance`.
    """
    kk, jj, ii = np.nonzero(j > 0)
    shape = tuple(geometry.image_shape)
    if len(kk) == 0:
        return np.zeros(shape)
    h = grid.voxel_size_m
    q = grid.lower + (np.stack([ii, jj, kk], axis=1) + 0.5) * h
    pts = q @ grid.rotation + grid.origin
    tau = voxels.optical_depth_to_camera(grid, pts, geometry)
    w = j[kk, jj, ii].astype(np.float64) * h**3 * np.exp(-tau)
    r, c = geometry.project(pts)
    return splat(np.asarray(r, float), np.asarray(c, float), w, shape) / float(geometry.pixel_size_m) ** 2


def forward_lobe_image(cloud, geometry, optics=None, grid=None, *, truncation_deg: float = 10.0,
                       return_parts: bool = False):
    """Single scattering with the forward lobe kept in the beam.

    :func:`mitsuspray.models.incoherent.incoherent_image` on the delta-M truncated grid: the first
    term of :func:`incoherent_ms_image` and a shortcut of its own (no higher orders added).

    Parameters
    ----------
    cloud : ParcelCloud
        The snapshot.
    geometry : mitsuspray.scene.SceneGeometry
        The placed scene.
    optics : mitsuspray.optics.OpticsTable, optional
        The untruncated optics the render uses (built if None).
    grid : mitsuspray.medium.VoxelGrid
        The untruncated voxel grid the render uses (built if None).
    truncation_deg : float, default 10.0
        Forward-cone half-angle kept in the beam, in (0, 90). [degree]
    return_parts : bool, default False
        Also return ``(optics_truncated, grid_truncated, incoherent parts)``.

    Returns
    -------
    numpy.ndarray
        (rows, cols) radiance. [W m^-2 sr^-1 per W m^-2 of sheet irradiance]

    Notes
    -----
    Light a droplet scatters within ``truncation_deg`` of its direction counts as not scattered:
    ``sigma_t* = sigma_t - f sigma_s`` along the sheet and camera paths, ``f`` the class's
    fraction of ``C_sca`` inside the cone (delta-M [1]_); the in-scattering toward the camera
    (outside the cone) is each droplet's own Mie ``dC_sca/dOmega``, unchanged.

    References
    ----------
    .. [1] W. J. Wiscombe, "The delta-M method: rapid yet accurate radiative flux calculations
           for strongly asymmetric phase functions", *Journal of the Atmospheric Sciences*
           34(9), 1408-1422, 1977.
    """
    if not (0.0 < float(truncation_deg) < 90.0):
        raise DiffusionError(f"truncation_deg must be in (0, 90) deg, got {truncation_deg!r}")
    shape = tuple(geometry.image_shape)
    if len(cloud) == 0:
        return (np.zeros(shape), (None, None, {})) if return_parts else np.zeros(shape)
    if optics is None:
        optics = _optics.build_optics(geometry.scene, cloud)
    if grid is None:
        grid = voxels.voxelize(cloud, optics, geometry)
    opt_t = _optics.truncate(optics, truncation_deg)
    grid_t = truncated_grid(grid, opt_t, with_classes=False)
    out = incoherent_image(cloud, geometry, opt_t, grid_t, return_parts=True)
    single, ss_parts = out if isinstance(out, tuple) else (out, {})  # no lit parcel: image only
    return (single, (opt_t, grid_t, ss_parts)) if return_parts else single


def legendre_moments(phase_fn, l_max: int, n_nodes: int = 20001) -> np.ndarray:
    """Legendre moments ``g_l = 2 pi int p(mu) P_l(mu) dmu`` (l = 0..l_max) of phase functions.

    Parameters
    ----------
    phase_fn : callable
        ``phase_fn(mu)`` returns (K, len(mu)) phase functions [1/sr], normalised to 1 over
        4 pi, so ``g_0 = 1`` and ``g_1`` is the asymmetry parameter.
    l_max : int
        Highest Legendre order.
    n_nodes : int, default 20001
        Uniform cosines of the trapezoid rule (enough for forward-truncated tables, whose
        narrowest feature is far wider than the node spacing).

    Returns
    -------
    numpy.ndarray
        (K, l_max + 1) moments. [dimensionless]
    """
    x = np.linspace(-1.0, 1.0, int(n_nodes))
    w = np.full(x.size, x[1] - x[0])
    w[[0, -1]] *= 0.5
    p = np.atleast_2d(phase_fn(x)) * w
    out = np.empty((p.shape[0], l_max + 1))
    P0, P1 = np.ones_like(x), x.copy()
    out[:, 0] = p @ P0
    if l_max >= 1:
        out[:, 1] = p @ P1
    for ll in range(1, l_max):
        P0, P1 = P1, ((2 * ll + 1) * x * P1 - ll * P0) / (ll + 1)
        out[:, ll + 1] = p @ P1
    return 2.0 * np.pi * out


def legendre_at(l_max: int, mu: float) -> np.ndarray:
    """Legendre polynomials ``P_l(mu)``, l = 0..l_max (three-term recurrence).

    Parameters
    ----------
    l_max : int
        Highest order (>= 0).
    mu : float
        Cosine, in [-1, 1]. [dimensionless]

    Returns
    -------
    numpy.ndarray
        (l_max + 1,) values. [dimensionless]
    """
    out = np.empty(l_max + 1)
    out[0] = 1.0
    if l_max >= 1:
        out[1] = mu
    for ll in range(1, l_max):
        out[ll + 1] = ((2 * ll + 1) * mu * out[ll] - ll * out[ll - 1]) / (ll + 1)
    return out


def order_phase_factors(g_l: np.ndarray, weights: np.ndarray, mu_cs: float, n_orders: int) -> np.ndarray:
    """Phase function toward the camera of light scattered for the (n+1)-th time, x 4 pi.

    Light scattered ``n`` times out of a collimated beam along e_sheet has, to the extent the
    medium's phase function ``p_bar`` is the same everywhere, the angular distribution of the
    n-fold spherical convolution of ``p_bar`` about e_sheet (Legendre moments ``g_bar_l^n``,
    ``g_bar = weights @ g_l``); scattering it once more, by class k, toward a camera at
    ``mu_cs = e_sheet . e_to_camera`` has probability density
    ``sum_l (2l+1)/(4 pi) g_k,l g_bar_l^n P_l(mu_cs)`` per sr (the addition theorem).

    Parameters
    ----------
    g_l : numpy.ndarray
        (K, L+1) Legendre moments of the classes' phase functions (:func:`legendre_moments`).
    weights : numpy.ndarray
        (K,) share of each class in the scattering that produced the light (sums to 1).
    mu_cs : float
        Cosine between the sheet direction and the direction to the camera. [dimensionless]
    n_orders : int
        Orders n = 1..n_orders of the light scattered toward the camera.

    Returns
    -------
    numpy.ndarray
        (n_orders, K): ``4 pi`` times that density (1 for an isotropic radiance).
        [dimensionless]
    """
    g_l = np.asarray(g_l, dtype=np.float64)
    w = np.asarray(weights, dtype=np.float64)
    gbar = (w / w.sum()) @ g_l
    ll = np.arange(g_l.shape[1])
    pl = (2 * ll + 1) * legendre_at(g_l.shape[1] - 1, float(mu_cs))
    return np.stack([g_l @ (pl * gbar**n) for n in range(1, n_orders + 1)])


def incoherent_ms_image(cloud, geometry, optics=None, grid=None, *, truncation_deg: float = 10.0,
                        coarsen: int = 3, n_orders: int = 4, l_max: int = 100,
                        flux_limiter: bool = True, d_max_cells: float = 1e8,
                        limiter_iterations: int = 2, flux_term: bool = True, angular: bool = True,
                        rtol: float = 1e-4, return_parts: bool = False):
    """Forward-lobe single scattering plus an order-by-order transport estimate of every
    higher order.

    The ``incoherent_ms`` model; the method is in the module docstring.

    Parameters
    ----------
    cloud : ParcelCloud
        The snapshot.
    geometry : mitsuspray.scene.SceneGeometry
        The placed scene.
    optics : mitsuspray.optics.OpticsTable, optional
        The untruncated optics the render uses (built if None).
    grid : mitsuspray.medium.VoxelGrid, optional
        The untruncated voxel grid the render uses (built if None).
    truncation_deg : float, default 10.0
        Forward-cone half-angle kept in the beam, in (0, 90). [degree]
    coarsen : int, default 3
        Voxels per coarse transport cell along each axis (>= 1).
    n_orders : int, default 4
        Scattering orders (outside the forward cone) transported one by one (>= 1); the light
        scattered more often is one P1 diffusion solve.
    l_max : int, default 100
        Legendre order of the phase-function expansion (:func:`order_phase_factors`).
    flux_limiter : bool, default True
        Levermore-Pomraning flux limiting (:func:`solve_diffusion`).
    d_max_cells : float, default 1e8
        Cap of the diffusivity in coarse cells (:func:`solve_diffusion`); the default only
        guards cells with sigma = 0: a cap within reach of the optically thin cells breaks the
        thin limit (orders >= 2 proportional to tau^2). [cells]
    limiter_iterations : int, default 2
        Flux-limited solves per order.
    flux_term : bool, default True
        Add the P1 in-scattering ``3 g* F . e_cam`` of the net flux across the sheet.
    angular : bool, default True
        False: scatter the light toward the camera as if its radiance were isotropic (plain
        P1, for studies).
    rtol : float, default 1e-4
        Conjugate-gradient tolerance of each transport solve. [dimensionless]
    return_parts : bool, default False
        Also return a dict with the ``single`` and ``diffuse`` images, ``orders`` (the diffuse
        image's share per order, the last entry all higher orders) and the solutions.

    Returns
    -------
    numpy.ndarray
        (rows, cols) radiance. [W m^-2 sr^-1 per W m^-2 of sheet irradiance]
    """
    if not (0.0 < float(truncation_deg) < 90.0):
        raise DiffusionError(f"truncation_deg must be in (0, 90) deg, got {truncation_deg!r}")
    if int(coarsen) != coarsen or coarsen < 1:
        raise DiffusionError(f"coarsen must be an integer >= 1, got {coarsen!r}")
    if int(n_orders) != n_orders or n_orders < 1:
        raise DiffusionError(f"n_orders must be an integer >= 1, got {n_orders!r}")
    if int(l_max) != l_max or l_max < 2:
        raise DiffusionError(f"l_max must be an integer >= 2, got {l_max!r}")
    coarsen, n_orders, l_max = int(coarsen), int(n_orders), int(l_max)
    shape = tuple(geometry.image_shape)
    if len(cloud) == 0:
        return (np.zeros(shape), {}) if return_parts else np.zeros(shape)
    if optics is None:
        optics = _optics.build_optics(geometry.scene, cloud)
    if grid is None:
        grid = voxels.voxelize(cloud, optics, geometry)
    single, (opt_t, grid_t, ss_parts) = forward_lobe_image(cloud, geometry, optics, grid,
                                                           truncation_deg=truncation_deg,
                                                           return_parts=True)

    h = grid.voxel_size_m
    H = h * coarsen
    K = grid.n_classes
    sig_s_f = grid_t.sigma_s
    sg_f = grid_t.derived["sigma_s_g"]  # sigma_s* g* (fine)
    sig_t_f = grid_t.sigma_t
    sig_s_c = block_mean(sig_s_f, coarsen)
    sig_t_c = block_mean(sig_t_f, coarsen)
    sg_c = block_mean(sg_f, coarsen)
    sig_a_c = np.maximum(sig_t_c - sig_s_c, 0.0)
    sig_tr_c = np.maximum(sig_a_c + sig_s_c - sg_c, 0.0)
    q0, q1x = sheet_source(cloud, geometry, opt_t, grid_t, H, sig_s_c.shape, coarsen,
                           tau_sheet=ss_parts.get("tau_sheet"))

    # camera phase factors per order and class (4 pi x density toward the camera)
    e_cam = np.asarray(geometry.camera_dir, float) @ grid.rotation.T  # grid axes (x, y, z)
    e_cam /= np.linalg.norm(e_cam)
    mu_cs = float(e_cam[0])  # grid x is e_sheet
    f_k = np.asarray(opt_t.trunc_fraction, dtype=np.float64)
    ss_k = grid.sigma_s_by_class.reshape(K, -1)
    w_k = (1.0 - f_k) * ss_k.sum(1, dtype=np.float64)
    if angular:
        # 4001 nodes: the truncated tables have no feature narrower than ~1e-3 in mu
        g_l = legendre_moments(lambda m: opt_t.phase_at(m), l_max, n_nodes=4001)
        fac = order_phase_factors(g_l, w_k, mu_cs, n_orders + 1)  # (n_orders + 1, K)
    else:
        fac = np.ones((n_orders + 1, K))
    # per-order emission coefficient sum_k sigma_s,k* fac_k (fine grid), 1/m
    emis = ((fac * (1.0 - f_k)).astype(np.float32) @ ss_k).reshape((n_orders + 1,) + grid.shape)

    nz, ny, nx = grid.shape
    sl = (slice(0, nz), slice(0, ny), slice(0, nx))

    def up(a):
        return np.repeat(np.repeat(np.repeat(a, coarsen, 0), coarsen, 1), coarsen, 2)[sl]

    # light scattered n times (n = 1..n_orders): streaming without further scattering, P1
    # form (removal sigma_t*, D = 1 / (3 sigma_t*)); the rest diffuses with scattering
    q1 = np.zeros((3,) + q0.shape)
    q1[0] = q1x
    src0, src1 = q0, q1
    solutions = []
    j = np.zeros(grid.shape, dtype=np.float32)
    order_j = []
    e_cam_z = float(e_cam[2])
    for n in range(n_orders + 1):
        last = n == n_orders
        sol = solve_diffusion(sig_tr_c if last else sig_t_c, sig_a_c if last else sig_t_c, src0, H, src1,
                              flux_limiter=flux_limiter, limiter_iterations=limiter_iterations,
                              d_max_cells=d_max_cells, rtol=rtol)
        solutions.append(sol)
        jn = emis[n] * up(sol.phi.astype(np.float32))
        if flux_term:
            F_grad = sol.F - 3.0 * sol.D * src1  # net flux from the fluence gradient alone
            # |F| <= phi for any radiance; central differences next to a vacuum face overshoot
            with np.errstate(divide="ignore", invalid="ignore"):
                mag = np.sqrt((sol.F**2).sum(0))
                F_grad = F_grad * np.where(mag > sol.phi, sol.phi / mag, 1.0)
            jn += 3.0 * sg_f * e_cam_z * up(F_grad[2].astype(np.float32))
        jn = np.maximum(jn, 0.0)
        order_j.append(float(jn.sum(dtype=np.float64)))
        j += jn
        if not last:
            src0 = sig_s_c * sol.phi
            src1 = sg_c[None] * sol.F
    j *= np.float32(1.0 / (4 * np.pi))
    if _camera_along_grid_z(geometry, grid):
        diffuse = grid_image(grid, geometry, column_radiance(sig_t_f, j, h, cum=grid_t.cum_z_from_top()))
    else:
        diffuse = voxel_image(grid_t, geometry, j)
    img = single + diffuse
    if return_parts:
        tot = sum(order_j) or 1.0
        return img, {"single": single, "diffuse": diffuse, "solution": solutions[0], "solutions": solutions,
                     "orders": [v / tot for v in order_j], "phase_factors": fac,
                     "grid_truncated": grid_t, "optics_truncated": opt_t, "source": q0}
    return img


def _run_incoherent_fwd(cloud, geometry, ctx):
    opt, grid = ctx.optics_and_grid(cloud, geometry)
    return forward_lobe_image(cloud, geometry, opt, grid), None


def _run_incoherent_ms(cloud, geometry, ctx):
    opt, grid = ctx.optics_and_grid(cloud, geometry)
    return incoherent_ms_image(cloud, geometry, opt, grid), None


register(ModelSpec(
    "incoherent_fwd", _run_incoherent_fwd, ABSOLUTE, "shortcut", "single scattering, forward lobe in the beam",
    "incoherent single scattering with the light scattered within 10 deg of the forward "
    "direction kept in the beam (delta-M extinction along the sheet and camera paths); "
    "absolute radiance", sets=DEFAULTS | FAST, color="darkgoldenrod", marker=">", order=50,
    parcels="lit by the sheet scatter; all shelter"))
register(ModelSpec(
    "incoherent_ms", _run_incoherent_ms, ABSOLUTE, "shortcut", "incoherent + diffusion (multiple scattering)",
    "single scattering with the forward lobe (10 deg, delta-M) kept in the beam along the "
    "sheet and camera paths, plus the multiply scattered light transported order by order "
    "(flux-limited P1, orders 1-4 streamed, the rest diffused) "
    "on the voxel grid coarsened 3x, seen through the grid's transmittance; absolute radiance",
    sets=DEFAULTS | FAST, color="tab:olive", marker="<", order=60,
    parcels="lit by the sheet scatter once; all scatter the diffuse light and shelter"))
