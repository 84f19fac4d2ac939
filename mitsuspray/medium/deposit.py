"""Parcels -> voxel grid: :func:`voxelize` (see :mod:`mitsuspray.medium`)."""

from __future__ import annotations

import math
import time
import warnings

import numpy as np

from mitsuspray.optics import MAX_EXACT_DIAMETERS, OpticsTable
from mitsuspray.parcels import median_spacing
from mitsuspray.medium import weights
from mitsuspray.medium.grid import GridTooLargeError, VoxelGrid, grid_bytes_per_voxel, grid_dims, pad_voxels
from mitsuspray.medium.single import single_scattering_grid
from mitsuspray.medium.size import smoothing_lengths, voxel_size_for
from mitsuspray.medium.weights import deposit_weights, slice_for

__all__ = ["voxelize"]


#: ``kernel = "auto"`` takes the gaussian where the box's median width spans more than this
#: many pixels (its faces would be imaged as squares), else the box: the gaussian's 3-sigma
#: support spans 5^3 voxels per parcel at the automatic voxel against the box's 3^3, which
#: sets the deposit's and the field bands' time on large snapshots
#: (validation/results/field_scaling.md)
AUTO_GAUSSIAN_PIXELS = 2.0


def auto_kernel(width, pixel_size_m: float) -> str:
    """The kernel ``"auto"`` resolves to: ``"gaussian"`` when the median deposition width
    (``width`` [m], per parcel, or None) exceeds :data:`AUTO_GAUSSIAN_PIXELS` pixels of
    ``pixel_size_m`` [m], else ``"cic"``.

    Parameters
    ----------
    width : numpy.ndarray or None
        Deposition widths of the parcels (:func:`smoothing_lengths`). [m]
    pixel_size_m : float
        Object-plane pixel size of the camera. [m]

    Returns
    -------
    str
        ``"gaussian"`` or ``"cic"``.
    """
    if width is None or not np.size(width):
        return "cic"
    return "gaussian" if float(np.median(width)) > AUTO_GAUSSIAN_PIXELS * float(pixel_size_m) else "cic"


def voxelize(cloud, optics, geometry, resolution=None, *, voxel_size_m: float | None = None,
             kernel: str | None = None, max_voxels: int | None = None,
             memory_limit_bytes: int | None = None, truncated: bool = True,
             beta_mu=None, beta_slab_m=None, polarization: float | None = None,
             smoothing_length=None) -> VoxelGrid:
    """Deposit a ParcelCloud onto a voxel grid aligned with ``geometry``'s scene frame.

    Parameters
    ----------
    cloud : ParcelCloud
        Positions [m], diameters [m], droplet counts.
    optics : mitsuspray.optics.OpticsTable
        Covering the cloud's diameters (:func:`mitsuspray.optics.build_optics`).
    geometry : mitsuspray.scene.SceneGeometry
        From :func:`mitsuspray.scene.place`; its scene's ``[grid]`` gives the defaults for
        everything below.
    resolution : (int, int, int), optional
        ``(nx, ny, nz)`` most voxels per axis (cubic voxels: ``h = max(extent / n)``); None
        for ``voxel_size_m`` / the scene's grid / automatic.
    voxel_size_m : float, optional
        Explicit cubic voxel edge. [m]
    kernel : {"auto", "cic", "gaussian", "ngp"}, optional
        Deposition kernel (module docstring; ``"auto"``: :func:`auto_kernel`).
    smoothing_length : str or float, optional
        Width of the box each parcel is spread over with ``"cic"``: ``"auto"``, ``"local"``,
        ``"voxel"`` or a length in m (:func:`smoothing_lengths`; default the scene's
        ``grid.smoothing_length_mm``); never narrower than a voxel. Ignored by ``"ngp"``.
    max_voxels : int, optional
        Most voxels (default from the scene's ``[grid]``).
    memory_limit_bytes : int, optional
        Most bytes of the grid (default from the scene's ``[grid]``). [bytes]
    truncated : bool, default True
        Use the optics table's forward-peak-truncated cross sections (if any).
    beta_mu : array_like, optional
        (P,) cosines of the scattering angle at which to add the exact single-scattering
        coefficient (:func:`single_scattering_grid`); None: no beta grid. [dimensionless]
    beta_slab_m : (float, float), optional
        Scene-frame ``e_normal`` range of the slab where beta is needed (the light sheet);
        beta is stored only for the grid layers along z that overlap it. None: the whole
        grid. [m]
    polarization : float, optional
        Sheet polarisation for beta, angle of the electric field to the scattering plane
        (None: unpolarised). [rad]

    Returns
    -------
    VoxelGrid
        ``sigma_t``, ``sigma_s_by_class`` [m^-1], ``albedo``, optional ``beta``
        [m^-1 sr^-1].

    Raises
    ------
    ValueError
        An empty cloud or diameters outside the optics table.
    GridTooLargeError
        An explicit grid exceeds the limits (raised before allocating).

    Notes
    -----
    ``sigma_t(x) = sum_p n_p C_ext(d_p) W(x - x_p)`` with the kernel ``W`` of unit integral,
    so ``sum(sigma_t) h^3 = sum(n C_ext)`` to float32 round-off. Parcels are deposited class by
    class in slices of :data:`DEPOSIT_SLICE`, so beyond the grid the call holds a few bytes per
    parcel plus slice temporaries of fixed size, whatever the cloud's size (measured by
    ``validation/bench_voxels.py --memory-n``, ``validation/results/bench_voxels.json``,
    ``memory``). The grid is the same as a one-shot deposit up to the float64 summation order.
    """
    t0 = time.perf_counter()
    gs = geometry.scene.grid
    src = getattr(cloud, "source", "<cloud>")
    cloud.require_nonempty("voxelise")
    kernel = (kernel or gs.kernel).lower()
    if kernel not in ("auto", "cic", "gaussian", "ngp"):
        raise ValueError(f"kernel must be 'auto', 'cic', 'gaussian' or 'ngp', got {kernel!r}")
    max_voxels = int(max_voxels if max_voxels is not None else gs.max_voxels)
    mem_limit = int(memory_limit_bytes if memory_limit_bytes is not None else gs.memory_limit_bytes)
    K = optics.n_bins
    per = grid_bytes_per_voxel(K)
    if beta_mu is not None:
        beta_mu = np.atleast_1d(np.asarray(beta_mu, dtype=float)).ravel()
        if beta_mu.size == 0 or not np.isfinite(beta_mu).all() or np.abs(beta_mu).max() > 1 \
                or (np.diff(beta_mu) <= 0).any():
            raise ValueError("beta_mu must be ascending cosines in [-1, 1]")

    n_parcels = len(cloud)
    S = int(weights.DEPOSIT_SLICE)
    pos = cloud.position
    # Scene-frame bounding box and size classes, slice by slice (never a full (N, 3) copy).
    qmin, qmax = np.full(3, np.inf), np.full(3, -np.inf)
    cls = np.empty(n_parcels, dtype=np.uint8 if K <= 256 else np.intp)
    for a in range(0, n_parcels, S):
        qs = geometry.to_scene(pos[a:a + S])
        qmin, qmax = np.minimum(qmin, qs.min(0)), np.maximum(qmax, qs.max(0))
        cls[a:a + S] = optics.bin_index(cloud.diameter[a:a + S])
    del qs
    ext = qmax - qmin
    info: dict = {}
    smoothing = gs.smoothing_length if smoothing_length is None else smoothing_length
    width = None
    if kernel in ("auto", "cic", "gaussian"):
        try:
            width = smoothing_lengths(geometry.to_scene(pos), smoothing)
        except ValueError as e:
            raise ValueError(f"{src}: grid.smoothing_length_mm: {e}") from None
        if width is not None and isinstance(smoothing, str) and width.size and not width.any():
            # no two distinct positions: no spacing sets the width, and one voxel's width
            # makes the parcel's self-shadowing (the image total) follow the voxel size
            warnings.warn(f"{src}: grid.smoothing_length_mm = {smoothing!r}: the snapshot has no two "
                          "distinct parcel positions, so each parcel is spread over one voxel and "
                          "the image depends on the voxel size; give grid.smoothing_length_mm (the "
                          "parcel's physical extent, mm) for such a snapshot", UserWarning, stacklevel=2)
    if kernel == "auto":
        kernel = auto_kernel(width, geometry.pixel_size_m)
    w_max = float(width.max(initial=0.0)) if width is not None else 0.0
    reach_m = w_max * weights.kernel_support(kernel)  # the kernel's full support (padding)
    span = float(ext.max()) if ext.size else 0.0
    if not isinstance(smoothing, str) and w_max > max(span, 0.0) and w_max > 0.0 and span > 0.0:
        # a parcel spread wider than the whole cloud: a grid padded by the kernel and box
        # weights of (width / voxel)^3 per parcel, for no physical meaning
        raise GridTooLargeError(
            f"{src}: grid.smoothing_length_mm = {w_max * 1e3:.4g} is wider than the whole snapshot "
            f"({span * 1e3:.4g} mm across its parcels); a parcel stands for droplets spread over about its "
            "own share of the spray: give a length of the order of the parcel spacing (mm) or 'auto'")
    if resolution is None and voxel_size_m is None:
        if gs.resolution is not None:
            resolution = gs.resolution
        elif gs.voxel_size_m is not None:
            voxel_size_m = gs.voxel_size_m
    if resolution is not None:
        res = np.asarray(resolution, dtype=np.int64).reshape(3)
        if (res < 3).any():
            raise ValueError(f"resolution must be >= 3 voxels per axis, got {res.tolist()}")
        h = float(np.max(np.maximum(ext, 1e-12) / (res - 2))) * (1 + 1e-9)
        for _ in range(20):  # wide kernels need more padding: fit the padded grid into res
            pad = pad_voxels(reach_m, h)
            if (grid_dims(ext, h, pad) <= res).all():
                break
            free = res - 2 * pad
            h = (float(np.max(np.maximum(ext, 1e-12) / free)) * (1 + 1e-9) if (free > 0).all()
                 else h * 1.5)
        auto = False
    elif voxel_size_m is not None:
        h = float(voxel_size_m)
        if not (h > 0 and math.isfinite(h)):
            raise ValueError(f"voxel_size_m must be > 0, got {voxel_size_m!r}")
        auto = False
    else:
        s_nn = median_spacing(geometry.to_scene(pos), exclude_coincident=True)
        # the smooth kernel resolved where the pixels resolve it (else voxel squares show)
        resolve = (float(np.median(width)) / math.sqrt(12.0)
                   if kernel == "gaussian" and width is not None and width.size else 0.0)
        h, info = voxel_size_for(ext, s_nn, geometry.pixel_size_m, K, max_voxels=max_voxels,
                                  memory_limit_bytes=mem_limit, width_max_m=reach_m,
                                  resolve_m=resolve)
        auto = True
    pad = pad_voxels(reach_m, h)
    dims = grid_dims(ext, h, pad)  # with a given resolution, dims <= resolution by the choice of h
    half = None if width is None else width / (2.0 * h)  # box half widths in voxels
    nv = int(np.prod(dims))
    need = nv * per
    if half is not None:  # one parcel's box weights are temporaries of m^3 voxels
        m = weights.kernel_voxels_per_axis(half * weights.kernel_support(kernel))
        box = m**3 * weights.BOX_BYTES_PER_VOXEL
        if box > mem_limit:
            raise GridTooLargeError(
                f"{src}: a deposition kernel of {float(np.max(width)) * 1e3:.4g} mm (grid.smoothing_length_mm) "
                f"spans {m}^3 voxels of {h * 1e3:.4g} mm: one parcel's weights need {box / 2**20:.3g} MiB, "
                f"above grid.memory_limit_MB = {mem_limit / 2**20:.4g}; use a smoothing length of at most "
                "a few mm (the spray's own scale) or 'auto'")
    if not auto and (nv > max_voxels or need > mem_limit):
        raise GridTooLargeError(
            f"{src}: a {dims[0]}x{dims[1]}x{dims[2]} voxel grid (h = {h * 1e3:.4g} mm over "
            f"{ext[0] * 1e3:.3g} x {ext[1] * 1e3:.3g} x {ext[2] * 1e3:.3g} mm) has {nv} voxels "
            f"needing {need / 2**20:.0f} MiB, above grid.max_voxels = {max_voxels} or "
            f"grid.memory_limit_MB = {mem_limit / 2**20:.0f}; use a larger grid.voxel_size_mm, "
            "a smaller grid.resolution, or 'auto'")
    nx, ny, nz = (int(v) for v in dims)
    center = 0.5 * (qmin + qmax)
    lower = center - 0.5 * dims * h
    # Exact per-droplet Mie for the whole cloud or, beyond MAX_EXACT_DIAMETERS distinct
    # diameters, fine tables for all of it (decided once, not per slice).
    exact_mie = int(np.unique(cloud.diameter).size) <= MAX_EXACT_DIAMETERS
    xs_kw = {"exact": exact_mie} if isinstance(optics, OpticsTable) else {}
    order = np.argsort(cls, kind="stable")
    bounds = np.concatenate([[0], np.cumsum(np.bincount(cls, minlength=K)[:K])])
    del cls
    vol = h**3
    S_dep = slice_for(half, S, kernel)
    t1 = time.perf_counter()
    st64 = np.zeros(nv)
    ss64 = np.zeros(nv)
    acc = np.zeros(nv)
    by_class = np.zeros((K, nz, ny, nx), dtype=np.float32)
    sums_ext, sums_sca = [], []
    for k in range(K):
        a, b = int(bounds[k]), int(bounds[k + 1])
        if a == b:
            continue
        acc[:] = 0.0
        for s0 in range(a, b, S_dep):
            sel = order[s0:min(b, s0 + S_dep)]
            c_ext, c_sca = optics.parcel_cross_sections(cloud.diameter[sel], truncated=truncated,
                                                        **xs_kw)
            cnt = cloud.count[sel]
            w_ext, w_sca = cnt * c_ext, cnt * c_sca
            del c_ext, c_sca, cnt
            sums_ext.append(float(w_ext.sum()))
            sums_sca.append(float(w_sca.sum()))
            corner_idx, corner_w = deposit_weights((geometry.to_scene(pos[sel]) - lower) / h, dims, kernel,
                                            None if half is None else half[sel])
            del sel
            ci = corner_idx.ravel()
            st64 += np.bincount(ci, weights=(corner_w * w_ext[:, None]).ravel(), minlength=nv)
            acc += np.bincount(ci, weights=(corner_w * w_sca[:, None]).ravel(), minlength=nv)
            del corner_idx, corner_w, ci, w_ext, w_sca
        ss64 += acc
        by_class[k] = (acc * (1.0 / vol)).reshape(nz, ny, nx)
    del acc, order
    sigma_t = (st64 * (1.0 / vol)).astype(np.float32).reshape(nz, ny, nx)
    total_ext = math.fsum(sums_ext)
    total_sca = math.fsum(sums_sca)
    mean_albedo = total_sca / total_ext if total_ext > 0 else 1.0
    with np.errstate(divide="ignore", invalid="ignore"):
        alb = np.where(st64 > 0, ss64 / st64, mean_albedo)
    albedo = np.clip(alb, 0.0, 1.0).astype(np.float32).reshape(nz, ny, nx)
    del st64, alb
    dominant = np.argmax(by_class, axis=0).astype(np.uint8) if K > 1 else np.zeros((nz, ny, nx), np.uint8)
    t2 = time.perf_counter()
    occupied = int(np.count_nonzero(ss64))
    stats = {
        "n_parcels": int(n_parcels), "n_droplets": float(cloud.count.sum()),
        "deposit_slice": S, "exact_mie": bool(exact_mie),
        "occupied_voxels": occupied,
        "parcels_per_occupied_voxel": float(n_parcels) / max(occupied, 1),
        "seconds_total": t2 - t0, "seconds_deposit": t2 - t1,
        "auto_voxel_size": auto, **info,
        "smoothing_length": smoothing if isinstance(smoothing, str) else float(smoothing),
        "padding_voxels": int(pad),
    }
    if width is not None:
        ew = np.maximum(width, h)
        stats.update({"kernel_width_median_m": float(np.median(ew)),
                      "kernel_width_min_m": float(ew.min()), "kernel_width_max_m": float(ew.max())})
    for a in (sigma_t, albedo, by_class, dominant):
        a.setflags(write=False)
    lower = np.asarray(lower, float)
    grid = VoxelGrid(
        sigma_t=sigma_t, albedo=albedo, sigma_s_by_class=by_class, dominant_class=dominant,
        lower=lower, voxel_size_m=float(h), origin=np.asarray(geometry.origin, float),
        rotation=np.asarray(geometry.rotation, float), kernel=kernel, optics=optics,
        total_ext_m2=total_ext, total_sca_m2=total_sca, stats=stats,
        kernel_width_m=None if width is None else np.maximum(width, h))
    if beta_mu is not None:
        grid = single_scattering_grid(cloud, grid, geometry, beta_mu, beta_slab_m, polarization,
                                      memory_limit_bytes=mem_limit)
    return grid
