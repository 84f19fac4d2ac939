"""Neighbour searches of the shortcut models: isolated parcels and depth ranks in image bins.

One file: each search has two paths (compiled cell lists, a KD-tree) that must make the same
decisions bit for bit; side by side they are checked against each other.

:func:`isolated_parcel_mask` (the paper's removal of isolated parcels before eq. (12)),
:func:`median_spacing` (the radius it defaults to) and :func:`shelter_rank` (the depth rank of
parcels sharing an image bin, from which :func:`mitsuspray.models.eq12.sheltering_factor` gives
gamma). Each runs compiled cell-list kernels (numba, a required dependency: a missing or
broken numba raises an error, :class:`NumbaUnavailableError` when it does not import) and has a KD-tree / NumPy path
(scipy.spatial.cKDTree, stable sorts) that makes the same decisions bit for bit; the KD-tree
path runs for clouds a grid does not suit, and for every cloud when the environment sets
``MITSUSPRAY_CELL_FILTER=0`` (an explicit choice, read once per process) or inside
:func:`kdtree_path`. Positions in metres, image coordinates in
pixels.
"""

from __future__ import annotations

import contextlib
import os
from concurrent.futures import ThreadPoolExecutor
from typing import Iterator

import numpy as np

from mitsuspray import _lazy
from mitsuspray.parcels import median_spacing

numba = _lazy.load("numba")
spatial = _lazy.load("scipy.spatial")

__all__ = ["NumbaUnavailableError", "isolated_parcel_mask", "kdtree_path", "median_spacing", "shelter_rank"]


def _spatial_order(pos: np.ndarray, cell: float) -> np.ndarray:
    """Permutation sorting points by a coarse grid cell (memory locality for the KD-tree
    queries; the gain is in validation/results/docstring_measurements.md).
    """
    q = np.floor((pos - pos.min(axis=0)) / cell).astype(np.int64)
    dims = q.max(axis=0) + 1
    if float(dims[0]) * float(dims[1]) * float(dims[2]) >= 9.0e18:
        return np.arange(len(pos))
    return np.argsort((q[:, 0] * dims[1] + q[:, 1]) * dims[2] + q[:, 2], kind="stable")


def isolated_parcel_mask(position: np.ndarray, radius_m: float | None, min_neighbours: int,
                         radius_factor: float = 3.0, return_radius: bool = False):
    """Parcels with fewer than ``min_neighbours`` other parcels within ``radius_m``.

    The paper's filter that removes isolated parcels before eq. (12) ([Wang] in
    :mod:`mitsuspray`; it states no radius or count).

    Parameters
    ----------
    position : numpy.ndarray
        (N, 3) parcel positions. [m]
    radius_m : float or None
        Neighbour radius; None: ``radius_factor`` x the median nearest-neighbour distance
        (:func:`median_spacing`). [m]
    min_neighbours : int
        Parcels with fewer other parcels than this within the radius are isolated (0: none
        is).
    radius_factor : float, default 3.0
        See ``radius_m``. [dimensionless]
    return_radius : bool, default False
        Also return the radius used.

    Returns
    -------
    mask : numpy.ndarray
        (N,) bool, True for isolated parcels.
    radius : float
        The radius used, only with ``return_radius``. [m]

    Notes
    -----
    A parcel is isolated when its ``(min_neighbours + 1)``-th nearest parcel (the first is the
    parcel itself) lies at or beyond the radius (distance strictly below the radius counts);
    coincident parcels count as neighbours. An exact pre-pass skips parcels whose grid cell of
    side ``radius / sqrt(3)`` (every pair inside is within the radius) already holds more than
    ``min_neighbours`` parcels. The rest go to a KD-tree (``scipy.spatial.cKDTree``) query with
    ``distance_upper_bound = radius_m``, or, by default, to numba-compiled loops over a cell list that
    make the same decisions bit for bit (the same float64 squared distances and strict
    comparison; the median spacing from an exact ring search over the same sample of query
    points). Clouds a grid does not suit (strongly clustered in a large box) and
    ``MITSUSPRAY_CELL_FILTER=0`` use the KD-tree. Timings of both paths:
    ``validation/bench_shortcut.py``, ``validation/results/bench_shortcut.json``.
    """
    out = _isolated(position, radius_m, min_neighbours, radius_factor)
    return out if return_radius else out[0]


def _isolated(position, radius_m, min_neighbours, radius_factor):
    pos = np.asarray(position, dtype=np.float64)
    n = len(pos)
    if min_neighbours <= 0 or n == 0:
        return np.zeros(n, dtype=bool), radius_m
    if n <= min_neighbours:
        return np.ones(n, dtype=bool), radius_m
    fast = _isolated_cells(pos, radius_m, min_neighbours, radius_factor)
    if fast is not None:
        return fast
    return _isolated_kdtree(pos, radius_m, min_neighbours, radius_factor)


def _isolated_kdtree(pos, radius_m, min_neighbours, radius_factor):
    n = len(pos)
    ext = float(np.max(pos.max(axis=0) - pos.min(axis=0)))
    order = _spatial_order(pos, max(ext / 256.0, 1e-12))
    ps = pos[order]
    tree = spatial.cKDTree(ps, balanced_tree=False, compact_nodes=False)
    if radius_m is None:
        radius_m = radius_factor * median_spacing(ps, tree=tree)
    if not (radius_m > 0):  # all parcels coincident: none isolated
        return np.zeros(n, dtype=bool), radius_m
    h = radius_m / np.sqrt(3.0) * (1.0 - 1e-9)
    q = np.floor((ps - ps.min(axis=0)) / h).astype(np.int64)
    dims = q.max(axis=0) + 1
    if float(dims[0]) * float(dims[1]) * float(dims[2]) < 9.0e18:
        key = (q[:, 0] * dims[1] + q[:, 1]) * dims[2] + q[:, 2]
        _, inv, cnt = np.unique(key, return_inverse=True, return_counts=True)
        cand = np.flatnonzero(cnt[inv] <= min_neighbours)
    else:  # absurd extent/radius ratio: no pre-pass
        cand = np.arange(n)
    iso_sorted = np.zeros(n, dtype=bool)
    if len(cand):
        d, _ = tree.query(ps[cand], k=[min_neighbours + 1], distance_upper_bound=radius_m, workers=-1)
        iso_sorted[cand] = ~np.isfinite(d[:, 0])
    iso = np.empty(n, dtype=bool)
    iso[order] = iso_sorted
    return iso, float(radius_m)


# ---------------------------------------------------------------- exact cell-list neighbour search
# The same decisions as the KD-tree path (squared distance (dx^2 + dy^2) + dz^2 in float64,
# strictly below radius^2, as scipy.spatial.cKDTree's distance_upper_bound), computed by
# compiled loops over a cell list: parcels sorted by (x, y, z) cell, a dense table of (x, y)
# columns, and the z cells of a column found by bisection. Used unless MITSUSPRAY_CELL_FILTER=0 and when
# the cloud suits a grid (see _cell_list); otherwise the KD-tree path runs.

def _isolated_cells_kernel(pc, cxy, cz, col_start, ny, st_x, st_y, st_z, r2, kmin, i0, i1, out):
    """out[i] = fewer than kmin + 1 parcels (itself included) at squared distance < r2,
    for i in [i0, i1); parcels ``pc`` sorted by cell; the stencil (st_x, st_y: column
    offsets, st_z: z half-range of that column) holds every cell that can hold such a parcel,
    nearest first (neighbours are found, and the loop left, sooner)."""
    nx = (col_start.shape[0] - 1) // ny
    for i in range(i0, i1):
        x = pc[i, 0]
        y = pc[i, 1]
        z = pc[i, 2]
        cx = cxy[i] // ny
        cy = cxy[i] - cx * ny
        czi = cz[i]
        cnt = 0
        for s in range(st_x.shape[0]):
            ax = cx + st_x[s]
            ay = cy + st_y[s]
            if ax < 0 or ax >= nx or ay < 0 or ay >= ny:
                continue
            col = ax * ny + ay
            a = col_start[col]
            b = col_start[col + 1]
            if a == b:
                continue
            seg = cz[a:b]
            lo = a + np.searchsorted(seg, czi - st_z[s], side="left")
            hi = a + np.searchsorted(seg, czi + st_z[s], side="right")
            for j in range(lo, hi):
                dx = x - pc[j, 0]
                dy = y - pc[j, 1]
                dz = z - pc[j, 2]
                if dx * dx + dy * dy + dz * dz < r2:
                    cnt += 1
                    if cnt > kmin:
                        break
            if cnt > kmin:
                break
        out[i] = cnt <= kmin


def _stencil(cell: float, radius: float):
    """Column offsets and z half-ranges (in cells) of every cell that can hold a parcel closer
    than ``radius`` to a parcel of the centre cell, nearest first: along each axis a parcel
    |o| cells away is at least (|o| - 1) cells away (a 1e-6 margin covers round-off)."""
    lim = (radius / cell) ** 2 * (1.0 + 1e-6)
    m = int(np.ceil(radius * (1.0 + 1e-6) / cell))
    rows = []
    for ox in range(-m, m + 1):
        for oy in range(-m, m + 1):
            gxy = max(abs(ox) - 1, 0) ** 2 + max(abs(oy) - 1, 0) ** 2
            if gxy > lim:
                continue
            oz = 0
            while oz < m and gxy + oz * oz <= lim:  # |o_z| = oz + 1 is (oz) cells away
                oz += 1
            rows.append((gxy, abs(ox) + abs(oy), ox, oy, oz))
    rows.sort()
    st = np.array([r[2:] for r in rows], dtype=np.int64)
    return st[:, 0].copy(), st[:, 1].copy(), st[:, 2].copy()


def _nn_cells_kernel(pc, cxy, cz, col_start, ny, nz, cell, query, out):
    """out[t] = squared distance from parcel query[t] to its nearest other parcel (exact:
    rings of cells are searched until no unsearched cell can hold a closer parcel)."""
    nx = (col_start.shape[0] - 1) // ny
    rmax = max(nx, ny, nz)
    for t in range(query.shape[0]):
        i = query[t]
        x = pc[i, 0]
        y = pc[i, 1]
        z = pc[i, 2]
        cx = cxy[i] // ny
        cy = cxy[i] - cx * ny
        czi = cz[i]
        best = np.inf
        r = 0
        while True:
            for ax in range(max(cx - r, 0), min(cx + r + 1, nx)):
                for ay in range(max(cy - r, 0), min(cy + r + 1, ny)):
                    col = ax * ny + ay
                    a = col_start[col]
                    b = col_start[col + 1]
                    if a == b:
                        continue
                    edge = ax == cx - r or ax == cx + r or ay == cy - r or ay == cy + r
                    for part in range(2 if not edge and r > 0 else 1):
                        seg = cz[a:b]
                        z_lo = czi - r if (edge or part == 0) else czi + r
                        z_hi = czi + r if (edge or part == 1) else czi - r
                        lo = a + np.searchsorted(seg, z_lo, side="left")
                        hi = a + np.searchsorted(seg, z_hi, side="right")
                        for j in range(lo, hi):
                            if j == i:
                                continue
                            dx = x - pc[j, 0]
                            dy = y - pc[j, 1]
                            dz = z - pc[j, 2]
                            d2 = dx * dx + dy * dy + dz * dz
                            if d2 < best:
                                best = d2
            # Unsearched parcels lie >= r cells away on some axis: farther than r * cell.
            reach = r * cell * (1.0 - 1e-9)
            if best <= reach * reach or r >= rmax:
                break
            r += 1
        out[t] = best


def _cell_sort_kernel(pos, lo, cell, nx, ny, order, cxy_s, cz_s, col_start):
    """Counting sort of the parcels by (x, y) column of cubic cells of side ``cell``, then by
    z cell within each column; returns the sum over cells of occupancy^2."""
    n = pos.shape[0]
    ncol = nx * ny
    col = np.empty(n, dtype=np.int64)
    czv = np.empty(n, dtype=np.int64)
    col_start[:] = 0
    for i in range(n):
        ix = np.int64(np.floor((pos[i, 0] - lo[0]) / cell))
        iy = np.int64(np.floor((pos[i, 1] - lo[1]) / cell))
        col[i] = ix * ny + iy
        czv[i] = np.int64(np.floor((pos[i, 2] - lo[2]) / cell))
        col_start[col[i] + 1] += 1
    for c in range(ncol):
        col_start[c + 1] += col_start[c]
    fill = col_start[:-1].copy()
    for i in range(n):
        c = col[i]
        order[fill[c]] = i
        fill[c] += 1
    occ2 = 0.0
    for c in range(ncol):
        a = col_start[c]
        b = col_start[c + 1]
        if b - a > 1:
            seg = order[a:b].copy()
            perm = np.argsort(czv[seg])
            for t in range(b - a):
                order[a + t] = seg[perm[t]]
        run = 0
        for k in range(a, b):
            cxy_s[k] = c
            cz_s[k] = czv[order[k]]
            if k > a and cz_s[k] != cz_s[k - 1]:
                occ2 += run * run
                run = 0
            run += 1
        occ2 += run * run
    return occ2


def _radix_order_kernel(key, nbits, order):
    """order = numpy.argsort(key, kind="stable") for keys in [0, 2**nbits): LSD radix sort
    with 11-bit digits (each pass a stable counting sort over 2048 buckets)."""
    n = key.shape[0]
    for i in range(n):
        order[i] = i
    if n < 2:
        return
    ks = key.copy()
    tmp = np.empty(n, dtype=np.int64)
    tmpk = np.empty(n, dtype=np.int64)
    cnt = np.empty(2049, dtype=np.int64)
    shift = 0
    while shift < nbits:
        cnt[:] = 0
        for t in range(n):
            cnt[((ks[t] >> shift) & 2047) + 1] += 1
        for d in range(2048):
            cnt[d + 1] += cnt[d]
        for t in range(n):
            k = ks[t]
            d = (k >> shift) & 2047
            tmp[cnt[d]] = order[t]
            tmpk[cnt[d]] = k
            cnt[d] += 1
        order[:] = tmp
        ks[:] = tmpk
        shift += 11


def _shelter_rank_kernel(key, nkeys, depth, rank):
    """rank[i] = number of parcels with the same key and (smaller depth, or equal depth and a
    smaller index): the order (key, depth, index) of two stable argsorts."""
    n = key.shape[0]
    cnt = np.zeros(nkeys + 1, dtype=np.int64)
    for i in range(n):
        cnt[key[i] + 1] += 1
    for k in range(nkeys):
        cnt[k + 1] += cnt[k]
    start = cnt.copy()
    order = np.empty(n, dtype=np.int64)
    for i in range(n):  # stable: index order within a key
        k = key[i]
        order[cnt[k]] = i
        cnt[k] += 1
    for k in range(nkeys):
        a = start[k]
        b = start[k + 1]
        if b - a == 1:
            rank[order[a]] = 0
        elif b - a > 1:
            seg = order[a:b].copy()
            perm = np.argsort(depth[seg], kind="mergesort")  # stable: ties keep index order
            for t in range(b - a):
                rank[seg[perm[t]]] = t


_CELL_KERNELS = None  # (isolated, nn, cell sort, radix sort, shelter rank) by numba, or False when switched off


class NumbaUnavailableError(ImportError):
    """numba, a required dependency, cannot be imported for the neighbour-search kernels."""


def _cell_kernels():
    """The numba-compiled cell-list kernels (numba caches them on disk), or None when
    ``MITSUSPRAY_CELL_FILTER=0`` chose the KD-tree / NumPy path.

    Raises :class:`NumbaUnavailableError` when numba does not import: the kernels are the
    default path, and a silent switch to the slower path would hide the broken install.
    """
    global _CELL_KERNELS
    if _CELL_KERNELS is None:
        if os.environ.get("MITSUSPRAY_CELL_FILTER", "").strip() == "0":
            _CELL_KERNELS = False
        else:
            try:
                njit = numba.njit
            except ImportError as exc:
                raise NumbaUnavailableError(
                    f"numba, a required dependency of mitsuspray's neighbour search, cannot be "
                    f"imported ({exc}); install it (pip install numba), or set "
                    f"MITSUSPRAY_CELL_FILTER=0 to choose the KD-tree path") from exc
            jit = njit(cache=True, nogil=True)
            _CELL_KERNELS = (jit(_isolated_cells_kernel), jit(_nn_cells_kernel), jit(_cell_sort_kernel),
                             jit(_radix_order_kernel), jit(_shelter_rank_kernel))
    return _CELL_KERNELS or None


@contextlib.contextmanager
def kdtree_path() -> Iterator[None]:
    """Within this block, :func:`isolated_parcel_mask` and :func:`shelter_rank` take the
    KD-tree / NumPy path (same results bit for bit; the baseline of the benchmarks).

    Not thread-safe: it switches the module's kernels off for every thread.

    Yields
    ------
    None
        Nothing; the switch holds for the ``with`` block.
    """
    global _CELL_KERNELS
    saved = _CELL_KERNELS
    _CELL_KERNELS = False
    try:
        yield
    finally:
        _CELL_KERNELS = saved


def _cell_list(pos: np.ndarray, cell: float, max_columns: int):
    """Parcels sorted by cubic cell of side ``cell`` (x, then y, then z cell), or None when
    the (x, y) column table would exceed ``max_columns``.

    Returns (order, sorted positions, column index, z cell, column starts, ny, nz, mean
    occupancy: the mean over parcels of the number of parcels in their own cell)."""
    sort_kernel = _cell_kernels()[2]
    n = len(pos)
    lo = pos.min(axis=0)
    dims = np.floor((pos.max(axis=0) - lo) / cell) + 1.0  # the largest index + 1, per axis
    if not np.isfinite(dims).all() or dims[0] * dims[1] > max_columns or dims.prod() >= 9.0e18:
        return None
    nx, ny, nz = (int(v) for v in dims)
    order = np.empty(n, dtype=np.int64)
    cxy_s = np.empty(n, dtype=np.int64)
    cz_s = np.empty(n, dtype=np.int64)
    col_start = np.empty(nx * ny + 1, dtype=np.int64)
    occ2 = sort_kernel(pos, lo, float(cell), nx, ny, order, cxy_s, cz_s, col_start)
    return order, pos[order], cxy_s, cz_s, col_start, ny, nz, float(occ2) / n


def _spatial_cell_list(pos: np.ndarray, cell: float, max_columns: int):
    """:func:`_cell_list` whose order is :func:`_spatial_order`'s (same key, stable radix
    sort), or None."""
    n = len(pos)
    q = np.floor((pos - pos.min(axis=0)) / cell).astype(np.int64)
    dims = q.max(axis=0) + 1
    if float(dims[0]) * float(dims[1]) > max_columns or \
            float(dims[0]) * float(dims[1]) * float(dims[2]) >= 2.0**62:
        return None
    ny, nz = int(dims[1]), int(dims[2])
    key = (q[:, 0] * ny + q[:, 1]) * nz + q[:, 2]
    del q
    order = np.empty(n, dtype=np.int64)
    _cell_kernels()[3](key, max(int(int(dims.prod()) - 1).bit_length(), 1), order)
    ks = key[order]
    del key
    cxy_s = ks // nz
    cz_s = ks - cxy_s * nz
    occ = np.diff(np.concatenate([[0], np.flatnonzero(ks[1:] != ks[:-1]) + 1, [n]])).astype(np.float64)
    col_start = np.zeros(int(dims[0]) * ny + 1, dtype=np.int64)
    np.cumsum(np.bincount(cxy_s, minlength=int(dims[0]) * ny), out=col_start[1:])
    return order, pos[order], cxy_s, cz_s, col_start, ny, nz, float((occ * occ).sum() / n)


def _threads(fn, n: int, *args, min_chunk: int = 50_000) -> None:
    """fn(*args, i0, i1) over [0, n) split across the cores (the kernels release the GIL)."""
    workers = min(os.cpu_count() or 1, max(1, n // min_chunk))
    if workers <= 1:
        fn(*args, 0, n)
        return
    cuts = np.linspace(0, n, workers + 1).astype(np.int64)
    with ThreadPoolExecutor(workers) as ex:
        list(ex.map(lambda k: fn(*args, int(cuts[k]), int(cuts[k + 1])), range(workers)))


#: A cell list is used while its parcels share their cell with at most this many others on
#: average (clustered clouds in a coarse grid would make the loops quadratic: KD-tree then).
_MAX_MEAN_OCCUPANCY_COUNT = 1024.0
_MAX_MEAN_OCCUPANCY_NN = 256.0


def _isolated_cells(pos, radius_m, min_neighbours, radius_factor, n_sample=20000, seed=0):
    """The KD-tree path's (mask, radius) by exact cell-list searches, or None (not suitable)."""
    kern = _cell_kernels()
    if kern is None:
        return None
    iso_kernel, nn_kernel = kern[:2]
    n = len(pos)
    ext = pos.max(axis=0) - pos.min(axis=0)
    max_columns = max(4 * n, 1 << 20)
    if radius_m is None:
        # median_spacing's query points are drawn as the KD-tree path draws them: indices into
        # the parcels in _spatial_order (cells of side ext/256), so the radius is bit-identical.
        # That sort is also a cell list, which the exact ring search uses directly.
        cell = max(float(np.max(ext)) / 256.0, 1e-12)
        grid = _spatial_cell_list(pos, cell, max_columns)
        if grid is None or grid[7] > _MAX_MEAN_OCCUPANCY_NN:
            return None
        order, pc, cxy, cz, col_start, ny, nz, _ = grid
        qs = np.random.default_rng(seed).choice(n, n_sample, replace=False) if n > n_sample else np.arange(n)
        d2 = np.empty(len(qs))
        _threads(lambda i0, i1: nn_kernel(pc, cxy, cz, col_start, ny, nz, cell, qs[i0:i1], d2[i0:i1]),
                 len(qs), min_chunk=5_000)
        radius_m = radius_factor * float(np.median(np.sqrt(d2)))
    else:
        cell = float(radius_m) * (1.0 + 1e-7)
        grid = None
    if not (radius_m > 0):  # all parcels coincident: none isolated
        return np.zeros(n, dtype=bool), radius_m
    reach = radius_m * (1.0 + 1e-7)
    if grid is None or reach > 3.0 * cell or cell > 2.0 * reach:  # cells of the radius itself
        cell = reach
        grid = _cell_list(pos, cell, max_columns)
        if grid is None or grid[7] > _MAX_MEAN_OCCUPANCY_COUNT:
            return None
    st_x, st_y, st_z = _stencil(cell, float(radius_m))
    order, pc, cxy, cz, col_start, ny, nz, _ = grid
    out = np.empty(n, dtype=np.bool_)
    _threads(lambda i0, i1: iso_kernel(pc, cxy, cz, col_start, ny, st_x, st_y, st_z,
                                       float(radius_m) ** 2, int(min_neighbours), i0, i1, out), n)
    iso = np.empty(n, dtype=bool)
    iso[order] = out
    return iso, float(radius_m)


def shelter_rank(row: np.ndarray, col: np.ndarray, depth: np.ndarray, bin_px: float = 1.0) -> np.ndarray:
    """Number of parcels in front of each parcel (smaller depth) in its square image bin.

    The depth order of parcels "sharing approximate x and y values" from which the paper's
    sheltering factor gamma is computed (:func:`mitsuspray.models.eq12.sheltering_factor`).

    Parameters
    ----------
    row, col : numpy.ndarray
        (N,) continuous pixel coordinates. [px]
    depth : numpy.ndarray
        (N,) distance from the camera, any length unit (only its order matters).
    bin_px : float, default 1.0
        Side of the square image bins. [px]

    Returns
    -------
    numpy.ndarray
        (N,) int64 rank, 0 for the front parcel of its bin; ties keep the input order.
    """
    n = len(depth)
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    bi = np.floor(np.asarray(row) / bin_px).astype(np.int64)
    bj = np.floor(np.asarray(col) / bin_px).astype(np.int64)
    bi -= bi.min()
    bj -= bj.min()
    key = bi * (int(bj.max()) + 1) + bj
    nkeys = (float(bi.max()) + 1.0) * (float(bj.max()) + 1.0)
    kern = _cell_kernels() if nkeys <= 8 * n + (1 << 22) else None
    if kern is not None:  # the same ranks by a compiled counting sort (bins x depth), faster
        rank = np.empty(n, dtype=np.int64)
        kern[4](key, int(nkeys), np.ascontiguousarray(depth, dtype=np.float64), rank)
        return rank
    return _shelter_rank_sorted(key, np.asarray(depth))


def _shelter_rank_sorted(key: np.ndarray, depth: np.ndarray) -> np.ndarray:
    """shelter_rank by two stable argsorts (by bin, then near-to-far; cheaper than lexsort)."""
    n = len(key)
    by_depth = np.argsort(depth, kind="stable")
    order = by_depth[np.argsort(key[by_depth], kind="stable")]
    sk = key[order]
    start = np.r_[True, sk[1:] != sk[:-1]]
    first = np.maximum.accumulate(np.where(start, np.arange(n), 0))
    rank = np.empty(n, dtype=np.int64)
    rank[order] = np.arange(n) - first
    return rank
