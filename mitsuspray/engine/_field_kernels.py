"""Compiled kernels of the field estimator (numba): photon tracing and the camera pass.

One file: the photon pass and the camera pass share the grid layout, the voxel traversal and
the sampling helpers (numba functions compiled and cached together); each kernel is one
function, tested against stock Mitsuba volpath in tests/engine/test_ms_field.py.

Grid layout: the render frame, axis 0 along e_sheet, 1 along e_axis, 2 toward the camera;
flat index ``(i0 * n1 + i1) * n2 + i2``; quantities piecewise constant per voxel. See
:mod:`mitsuspray.engine.ms_field` for the estimator.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numba import njit, prange

__all__ = ["trace_source", "camera_pass", "n_threads", "phase_guide", "emit_photons"]

_GOLD = np.uint64(0x9E3779B97F4A7C15)

#: Additive recurrence constants of the R3 low-discrepancy sequence (Roberts 2018: powers of
#: the inverse of the plastic-like constant phi_3 = 1.2207440846), used to stratify photons
#: within each face cell over (across the sheet, along the axis, first-collision depth).
_R3_0 = 1.0 / 1.2207440846057596
_R3_1 = 1.0 / 1.2207440846057596 ** 2
_R3_2 = 1.0 / 1.2207440846057596 ** 3


def n_threads() -> int:
    return int(numba.get_num_threads())


@njit(cache=True, inline="always")
def _splitmix(state):
    z = state + _GOLD
    s = z
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    z = z ^ (z >> np.uint64(31))
    return s, z


@njit(cache=True, inline="always")
def _uniform(state):
    s, z = _splitmix(state)
    return s, (z >> np.uint64(11)) * (1.0 / 9007199254740992.0)


@njit(cache=True, inline="always")
def _slab(o, d, lo, hi, t0, t1):
    """One axis of the ray-box test: the entry and exit parameters narrowed by the slab
    [lo, hi] (t0 > t1 where the ray runs outside a slab it is parallel to)."""
    if d != 0.0:
        inv = 1.0 / d
        ta = (lo - o) * inv
        tb = (hi - o) * inv
        if ta > tb:
            ta, tb = tb, ta
        if ta > t0:
            t0 = ta
        if tb < t1:
            t1 = tb
    elif o < lo or o > hi:
        return 1.0, 0.0
    return t0, t1


@njit(cache=True, inline="always")
def _axis_start(x, d, t, c, h, n):
    """One axis of the traversal's start at parameter t: voxel index, step, parameter of the
    next face and between faces."""
    i = int(math.floor((x + t * d - c) / h))
    i = min(max(i, 0), n - 1)
    if d > 0:
        return i, 1, (c + (i + 1) * h - x) / d, h / d
    if d < 0:
        return i, -1, (c + i * h - x) / d, -h / d
    return i, 0, 1e300, 1e300


@njit(cache=True, inline="always")
def _enter(x0, x1, x2, d0, d1, d2, corner, h, n0, n1, n2):
    """Start of the exact voxel traversal of the ray x + t d (t >= 0): (t at entry, t at exit
    (entry >= exit: the ray misses the grid), then per axis the voxel, step, next face and
    face spacing). All scalars: the traversal state stays in registers."""
    t0, t1 = _slab(x0, d0, corner[0], corner[0] + n0 * h[0], -1e300, 1e300)
    t0, t1 = _slab(x1, d1, corner[1], corner[1] + n1 * h[1], t0, t1)
    t0, t1 = _slab(x2, d2, corner[2], corner[2] + n2 * h[2], t0, t1)
    t = max(t0, 0.0)
    i0, s0, m0, e0 = _axis_start(x0, d0, t, corner[0], h[0], n0)
    i1, s1, m1, e1 = _axis_start(x1, d1, t, corner[1], h[1], n1)
    i2, s2, m2, e2 = _axis_start(x2, d2, t, corner[2], h[2], n2)
    return t, t1, i0, i1, i2, s0, s1, s2, m0, m1, m2, e0, e1, e2


#: Optical depth beyond which a flight's expected track stops being recorded (its remaining
#: weight e^-TAU_RECORD_MAX = 6e-6 of the flight's).
TAU_RECORD_MAX = 12.0


@njit(cache=True, inline="always")
def _shelter(xa, da, ca, lo, ha, s, se, seg, inv_m):
    """``integral exp(-s u) exp(-se l(u)) du / m`` over a segment (0 <= u <= seg) in a voxel:
    l(u) the distance from the track's point to the voxel's camera-side face along the camera
    direction, by the axis it mostly runs along (``xa``, ``da``, ``ca``: the track's start,
    direction and the camera direction along that axis, ``lo``, ``ha``: the voxel's low face
    and edge along it), m the mean of exp(-se l) over the voxel (``inv_m`` = 1 / m when the
    caller has it per voxel, :func:`shelter_inverse_mean`, else < 0). So the voxel's constant
    emission in the camera pass carries the in-voxel transmittance of where the light is: a
    dense voxel's light lies near its faces, and the one toward the camera is the one seen."""
    face = lo + ha if ca > 0 else lo
    l0 = max((face - xa) / ca, 0.0)
    k = s - se * da / ca
    x = k * seg
    g = seg * (1.0 - 0.5 * x) if abs(x) < 1e-9 else -math.expm1(-x) / k
    if inv_m < 0:
        tv = se * ha / abs(ca)
        inv_m = 1.0 / (1.0 - 0.5 * tv if tv < 1e-9 else -math.expm1(-tv) / tv)
    return math.exp(-se * l0) * g * inv_m


#: voxels whose optical depth along the camera direction is below this record the plain track
#: length in the telecentric photon pass: their shelter weight is 1 within +-depth / 2 (mean 1),
#: and skipping its two exponentials there saves most of its cost (the image moves by less than
#: the estimator's noise: validation/results/shelter_threshold.md)
SHELTER_MIN_DEPTH = 0.05


def shelter_inverse_mean(sig_eff, h, cam_dir):
    """Per voxel, 1 / (mean of the in-voxel transmittance to the camera-side face) of
    :func:`_shelter` for a telecentric camera along ``cam_dir`` (one axis for every voxel:
    the one ``cam_dir`` mostly runs along), so the photon pass does not recompute it per
    segment; 0 where the voxel is thinner than :data:`SHELTER_MIN_DEPTH` toward the camera
    (the plain track length there). ``sig_eff`` (voxels,) [1/mm], ``h`` (3,) [mm]."""
    c = np.abs(np.asarray(cam_dir, float))
    a = 2 if (c[2] >= c[0] and c[2] >= c[1]) else (1 if c[1] >= c[0] else 0)
    tv = np.asarray(sig_eff, float) * (float(h[a]) / c[a])
    small = tv < 1e-9
    m = np.where(small, 1.0 - 0.5 * tv, -np.expm1(-tv) / np.where(small, 1.0, tv))
    # 0: the plain track length (voxels thinner than SHELTER_MIN_DEPTH toward the camera)
    return np.where(tv < SHELTER_MIN_DEPTH, 0.0, 1.0 / m)


@njit(cache=True, inline="always")
def _next_axis(m0, m1, m2):
    """The axis whose next voxel face the traversal reaches first, and that distance."""
    if m1 < m0:
        if m2 < m1:
            return 2, m2
        return 1, m1
    if m2 < m0:
        return 2, m2
    return 0, m0


@njit(cache=True)
def _fly(x0, x1, x2, d0, d1, d2, tau_goal, sig, corner, h, n0, n1, n2, record, wv, band, tele,
         cam_vec, theta_lo, dtheta, n_bands, lut, beta_t, acc, sig_eff, shelter, inv_m, expected):
    """Free flight from x along d until optical depth ``tau_goal`` (exact voxel traversal).
    With ``record``, also a track length estimate of the fluence: each voxel segment of the
    flight up to its collision (or the grid's exit) adds ``wv x its length x beta_b`` to
    ``acc[lut[voxel]]`` (the collision estimator's track: no segment beyond the ones the
    flight crosses); with ``expected``, the expected track length along the whole line to the
    grid's exit instead (or, once past the collision, until its optical depth from x exceeds
    TAU_RECORD_MAX), ``wv integral exp(-tau) ds x beta_b`` per segment, which costs twice the
    segments for no less noise on the sample (validation/results/field_track.md). wv: weight /
    voxel volume; b: the band of d's angle to the camera direction, ``band`` for a
    telecentric camera, per segment otherwise; ``beta_t`` (B, V). With ``shelter``, the track
    length weighted by the in-voxel transmittance (``sig_eff``) to the voxel's camera-side
    face over its voxel mean (:func:`_shelter`; ``inv_m`` its inverse per voxel, or empty to
    compute it per segment).
    Returns (1 if it collides, the collision point, optical depth travelled (to the exit if it
    does not collide; tau_goal = inf measures the exit depth), segments recorded)."""
    t, t1, i0, i1, i2, s0, s1, s2, m0, m1, m2, e0, e1, e2 = _enter(x0, x1, x2, d0, d1, d2,
                                                                   corner, h, n0, n1, n2)
    c0 = c1 = c2 = 0.0
    if t1 <= t:
        return 0, c0, c1, c2, 0.0, 0
    st1 = n2
    st0 = n1 * n2
    v = (i0 * n1 + i1) * n2 + i2
    tau = 0.0
    trans = 1.0  # exp(-tau), by products along the flight
    hit = 0
    rec = 0
    while True:
        a, tm = _next_axis(m0, m1, m2)
        t_next = min(tm, t1)
        s = sig[v]
        seg = t_next - t
        if seg > 0 and s > 0:
            dt = s * seg
            if hit == 0 and tau + dt >= tau_goal:
                tc = t + (tau_goal - tau) / s
                c0 = x0 + tc * d0
                c1 = x1 + tc * d1
                c2 = x2 + tc * d2
                hit = 1
                if not record:
                    return 1, c0, c1, c2, tau_goal, 0
                if not expected:  # the track ends at the collision
                    seg = tc - t
                    dt = tau_goal - tau
            if record:
                li = lut[v]
                em1 = math.expm1(-dt) if expected else 0.0
                if li >= 0:
                    bb = band
                    if tele:
                        cx, cy, cz = cam_vec[0], cam_vec[1], cam_vec[2]
                    else:
                        tmid = 0.5 * (t + t_next)
                        cx = cam_vec[0] - (x0 + tmid * d0)
                        cy = cam_vec[1] - (x1 + tmid * d1)
                        cz = cam_vec[2] - (x2 + tmid * d2)
                        cn = math.sqrt(cx * cx + cy * cy + cz * cz)
                        cx /= cn
                        cy /= cn
                        cz /= cn
                        mu_c = min(max(d0 * cx + d1 * cy + d2 * cz, -1.0), 1.0)
                        th = math.acos(mu_c)
                        bb = min(int((th - theta_lo) / dtheta), n_bands - 1) if th >= theta_lo else -1
                    if bb >= 0:
                        se = sig_eff[v]
                        im = inv_m[v] if inv_m.size > 0 else -1.0
                        sx = s if expected else 0.0  # the track's own attenuation, expected only
                        if shelter and se > 0 and im != 0.0:
                            if abs(cz) >= abs(cx) and abs(cz) >= abs(cy):
                                g = _shelter(x2 + t * d2, d2, cz, corner[2] + i2 * h[2], h[2], sx, se, seg, im)
                            elif abs(cy) >= abs(cx):
                                g = _shelter(x1 + t * d1, d1, cy, corner[1] + i1 * h[1], h[1], sx, se, seg, im)
                            else:
                                g = _shelter(x0 + t * d0, d0, cx, corner[0] + i0 * h[0], h[0], sx, se, seg, im)
                        elif expected:
                            g = (-em1) / s
                        else:
                            g = seg
                        acc[li] += wv * trans * g * beta_t[bb, li]
                        rec += 1
                trans *= 1.0 + em1
            tau += dt
            if hit == 1 and (not expected or tau > TAU_RECORD_MAX):
                return hit, c0, c1, c2, tau, rec
        if t_next >= t1:
            return hit, c0, c1, c2, tau, rec
        t = t_next
        if a == 0:
            i0 += s0
            if i0 < 0 or i0 >= n0:
                return hit, c0, c1, c2, tau, rec
            m0 += e0
            v += s0 * st0
        elif a == 1:
            i1 += s1
            if i1 < 0 or i1 >= n1:
                return hit, c0, c1, c2, tau, rec
            m1 += e1
            v += s1 * st1
        else:
            i2 += s2
            if i2 < 0 or i2 >= n2:
                return hit, c0, c1, c2, tau, rec
            m2 += e2
            v += s2


@njit(cache=True, inline="always")
def _voxel(x0, x1, x2, corner, h, n0, n1, n2):
    i0 = min(max(int((x0 - corner[0]) / h[0]), 0), n0 - 1)
    i1 = min(max(int((x1 - corner[1]) / h[1]), 0), n1 - 1)
    i2 = min(max(int((x2 - corner[2]) / h[2]), 0), n2 - 1)
    return (i0 * n1 + i1) * n2 + i2


#: Cells of the guide table that starts the search of each phase function's node CDF
#: (:func:`_sample_mu`): ~ nodes / cells + 1 nodes scanned per sample.
GUIDE_CELLS = 1 << 15


def phase_guide(cdf: np.ndarray, cells: int = GUIDE_CELLS) -> np.ndarray:
    """Guide table (K, cells + 1) int32 of node CDFs ``cdf`` (K, M): entry j of class k is a
    node i with ``cdf[k, i] <= u cdf[k, M - 1]`` for every u in [j / cells, (j + 1) / cells)
    (one below the last node under the cell's lower end, so rounding cannot overshoot)."""
    K, M = cdf.shape
    g = np.empty((K, cells + 1), np.int32)
    lo = np.arange(cells + 1) / cells
    for k in range(K):
        i = np.searchsorted(cdf[k], lo * cdf[k, M - 1], side="right") - 2
        g[k] = np.clip(i, 0, M - 2)
    return g


@njit(cache=True)
def _sample_mu(cp, guide, k, mu0, dmu, u):
    """Invert the piecewise-linear phase function of class k (``cp[k, i]``: node CDF and value):
    the node interval lo with cdf[lo] <= t < cdf[lo + 1] (t = u x the total; lo <= M - 2),
    found from the guide table's start by a short linear scan (the same lo as a bisection)."""
    M = cp.shape[1]
    t = u * cp[k, M - 1, 0]
    G = guide.shape[1] - 1
    lo = guide[k, min(int(u * G), G)]
    while lo > 0 and cp[k, lo, 0] > t:  # never taken unless the guide overshoots by rounding
        lo -= 1
    while lo < M - 2 and cp[k, lo + 1, 0] <= t:
        lo += 1
    r = t - cp[k, lo, 0]
    p0 = cp[k, lo, 1]
    p1 = cp[k, lo + 1, 1]
    slope = (p1 - p0) / dmu
    # p0 s + slope s^2 / 2 = r
    if abs(slope) < 1e-12 * max(p0, 1e-300):
        s = r / p0 if p0 > 0 else 0.5 * dmu
    else:
        disc = p0 * p0 + 2.0 * slope * r
        s = (math.sqrt(max(disc, 0.0)) - p0) / slope
    s = min(max(s, 0.0), dmu)
    return min(max(mu0 + lo * dmu + s, -1.0), 1.0)


@njit(cache=True, inline="always")
def _rotate(d0, d1, d2, mu, phi):
    """The direction at angle acos(mu) from d, azimuth phi."""
    st = math.sqrt(max(0.0, 1.0 - mu * mu))
    if abs(d2) < 0.9:
        ax, ay, az = 0.0, 0.0, 1.0
    else:
        ax, ay, az = 1.0, 0.0, 0.0
    # u = normalize(a x d), v = d x u
    ux = ay * d2 - az * d1
    uy = az * d0 - ax * d2
    uz = ax * d1 - ay * d0
    n = math.sqrt(ux * ux + uy * uy + uz * uz)
    ux /= n
    uy /= n
    uz /= n
    vx = d1 * uz - d2 * uy
    vy = d2 * ux - d0 * uz
    vz = d0 * uy - d1 * ux
    c = math.cos(phi) * st
    s = math.sin(phi) * st
    o0 = mu * d0 + c * ux + s * vx
    o1 = mu * d1 + c * uy + s * vy
    o2 = mu * d2 + c * uz + s * vz
    m = math.sqrt(o0 ** 2 + o1 ** 2 + o2 ** 2)
    return o0 / m, o1 / m, o2 / m


#: sqrt(2) and sqrt(2 pi)
_SQRT2 = math.sqrt(2.0)
_SQRT2PI = math.sqrt(2.0 * math.pi)


@njit(cache=True)
def _gauss_inverse(q, lo, hi, q_lo, q_hi, sg):
    """The s in [lo, hi] with Phi(s / sg) = q (Phi: the normal CDF; q_lo, q_hi = Phi at lo,
    hi), by Newton's method from the linear interpolant, kept inside the bracket (to ~1e-15)."""
    if not q_hi > q_lo:
        return 0.5 * (lo + hi)
    s = lo + (q - q_lo) / (q_hi - q_lo) * (hi - lo)
    a, b = lo, hi
    for _ in range(40):
        f = 0.5 * math.erfc(-s / (sg * _SQRT2)) - q
        if f > 0:
            b = s
        else:
            a = s
        dens = math.exp(-0.5 * (s / sg) ** 2) / (sg * _SQRT2PI)
        s_new = s - f / dens if dens > 0 else 0.5 * (a + b)
        if not a <= s_new <= b:
            s_new = 0.5 * (a + b)
        if abs(s_new - s) <= 1e-15 * (abs(s) + sg) or b - a <= 1e-15 * (abs(s) + sg):
            return s_new
        s = s_new
    return s


@njit(cache=True, inline="always")
def _emit(p, n, e_cdf, e_start, e_shift, e_w, e_axis, e_across, e_frame, e_par, corner, n2):
    """Photon p of n from the stratified emission tables (see
    :func:`mitsuspray.engine.ms_field._emission_tables`): its start on the entry face, weight
    before the forced flight's 1 - T and first-collision uniform."""
    C = e_cdf.size
    x = (p + e_par[0]) / n
    lo = 0  # cells: #{cdf <= x}, at most C - 1
    hi = C
    while lo < hi:
        mid = (lo + hi) >> 1
        if e_cdf[mid] <= x:
            lo = mid + 1
        else:
            hi = mid
    cell = min(lo, C - 1)
    rank = p - e_start[cell]
    u0 = (e_shift[cell, 0] + rank * _R3_0) % 1.0
    u1 = (e_shift[cell, 1] + rank * _R3_1) % 1.0
    u2 = (e_shift[cell, 2] + rank * _R3_2) % 1.0
    j = cell // n2
    k = cell - j * n2
    a = e_axis[0, j] + u1 * e_axis[1, j]
    if e_par[5] > 0:  # Gaussian profile
        q = e_across[2, k] + u0 * (e_across[3, k] - e_across[2, k])
        sn = _gauss_inverse(q, e_across[0, k], e_across[1, k], e_across[2, k], e_across[3, k], e_par[5])
    else:
        sn = e_across[0, k] + u0 * (e_across[1, k] - e_across[0, k])
    ca = (a - e_par[1]) / e_par[2]
    cs = (sn - e_par[3]) / e_par[4]
    x0 = corner[0] + ca * e_frame[1, 0] + cs * e_frame[2, 0]
    x1 = corner[1] + ca * e_frame[1, 1] + cs * e_frame[2, 1]
    x2 = corner[2] + ca * e_frame[1, 2] + cs * e_frame[2, 2]
    return x0, x1, x2, e_w[cell], u2


@njit(cache=True, parallel=True)
def emit_photons(lo, hi, n, e_cdf, e_start, e_shift, e_w, e_axis, e_across, e_frame, e_par, corner, n2):
    """Photons lo..hi - 1 of :func:`_emit`: (starts (m, 3), weights (m,), first-collision
    uniforms (m,)) (for tests; :func:`trace_source` makes them as it goes)."""
    m = hi - lo
    pts = np.empty((m, 3))
    w = np.empty(m)
    uf = np.empty(m)
    for i in prange(m):
        x0, x1, x2, wi, ui = _emit(lo + i, n, e_cdf, e_start, e_shift, e_w, e_axis, e_across, e_frame,
                                   e_par, corner, n2)
        pts[i, 0] = x0
        pts[i, 1] = x1
        pts[i, 2] = x2
        w[i] = wi
        uf[i] = ui
    return pts, w, uf


@njit(cache=True)
def _sheet_rows(x0, sig, corner, h, n0, n1, n2):
    """The first flights of photons that all start on the plane x_0 = ``x0`` and fly along
    axis 0: their traversal depends on the row (i1, i2) alone. Returns (segment start and end
    parameters (L,), (L,), voxel along axis 0 per segment (L,), optical depth after each
    segment per row (n1 n2, L)), by the arithmetic of :func:`_fly` along (1, 0, 0), so the
    forced first collision is the one the traversal finds."""
    t, t1, i0, _, _, s0, _, _, m0, _, _, e0, _, _ = _enter(x0, 0.5 * (2 * corner[1] + n1 * h[1]),
                                                            0.5 * (2 * corner[2] + n2 * h[2]), 1.0, 0.0,
                                                            0.0, corner, h, n0, n1, n2)
    ta = np.zeros(n0)
    tb = np.zeros(n0)
    iv = np.zeros(n0, np.int64)
    L = 0
    if t1 > t:
        while True:
            t_next = min(m0, t1)
            ta[L] = t
            tb[L] = t_next
            iv[L] = i0
            L += 1
            if t_next >= t1:
                break
            t = t_next
            i0 += s0
            if i0 < 0 or i0 >= n0:
                break
            m0 += e0
    cum = np.zeros((n1 * n2, L))
    for r in range(n1 * n2):
        tau = 0.0
        for k in range(L):
            s = sig[iv[k] * n1 * n2 + r]
            seg = tb[k] - ta[k]
            if seg > 0 and s > 0:
                tau += s * seg
            cum[r, k] = tau
    return ta[:L], tb[:L], iv[:L], cum


@njit(cache=True, inline="always")
def _phase_density(cp, k, mu0, dmu, mu):
    """Class k's phase function per steradian at cosine ``mu`` (the piecewise-linear table that
    :func:`_sample_mu` inverts, over its total times 2 pi)."""
    M = cp.shape[1]
    x = (mu - mu0) / dmu
    i = min(max(int(math.floor(x)), 0), M - 2)
    r = min(max(x - i, 0.0), 1.0)
    return (cp[k, i, 1] * (1.0 - r) + cp[k, i + 1, 1] * r) / (2.0 * math.pi * cp[k, M - 1, 0])


@njit(cache=True)
def _aimed_direction(st, dx, dy, dz, x0, x1, x2, tele, cam_vec, cp, guide, k, mu0, dmu, aim, cos_in, cos_out,
                     th_in, th_out):
    """A scattering's new direction from the mixture ``(1 - aim) p_k + aim q`` (p_k: class k's
    phase function about d, per sr; q: uniform in angle and azimuth between the angles
    ``acos(cos_in)`` < ``acos(cos_out)`` from the direction toward the camera, per sr
    ``1 / (2 pi sin(theta) (theta_out - theta_in))``; uniform in angle rather than in solid angle
    puts more of them near the forward cone, where the band coefficients are largest) and its
    weight factor ``p_k / mixture``; ``th_in``, ``th_out``: those angles (the caller's, once).
    Returns (state, direction, factor)."""
    if tele:
        cx, cy, cz = cam_vec[0], cam_vec[1], cam_vec[2]
    else:
        cx, cy, cz = cam_vec[0] - x0, cam_vec[1] - x1, cam_vec[2] - x2
        cn = math.sqrt(cx * cx + cy * cy + cz * cz)
        cx /= cn
        cy /= cn
        cz /= cn
    st, u = _uniform(st)
    if u < aim:
        st, u = _uniform(st)
        cc = math.cos(th_in + u * (th_out - th_in))
        st, u = _uniform(st)
        ox, oy, oz = _rotate(cx, cy, cz, cc, 2.0 * math.pi * u)
        mu = min(max(dx * ox + dy * oy + dz * oz, -1.0), 1.0)
    else:
        st, u = _uniform(st)
        mu = _sample_mu(cp, guide, k, mu0, dmu, u)
        st, u = _uniform(st)
        ox, oy, oz = _rotate(dx, dy, dz, mu, 2.0 * math.pi * u)
        cc = ox * cx + oy * cy + oz * cz
    p = _phase_density(cp, k, mu0, dmu, mu)
    q = 0.0
    if cos_out <= cc <= cos_in:
        q = 1.0 / (2.0 * math.pi * math.sqrt(max(1.0 - cc * cc, 1e-300)) * (th_out - th_in))
    mix = (1.0 - aim) * p + aim * q
    return st, ox, oy, oz, (p / mix if mix > 0.0 else 0.0)


@njit(cache=True, parallel=True)
def trace_source(n_ph, e_cdf, e_start, e_shift, e_w, e_axis, e_across, e_frame, e_par, d0, seed,
                 sig_t, sig_s_vk, cp, guide, mu0, dmu, corner, h, shape, tele, cam_vec,
                 theta_lo, dtheta, n_bands, lut, beta_t, max_order, rr_weight, n_chunks, out, sig_eff,
                 shelter, inv_m, expected, aim=0.0, aim_th_in=0.0, aim_th_out=0.0, aim_orders=0):
    """Trace ``n_ph`` photons from the sheet, made by :func:`_emit` from the emission tables
    ``e_*`` (start on the entry face, weight before the forced first collision), along ``d0``;
    every flight after a scattering adds its track's ``w x length / V x beta_b`` per voxel up to
    its next collision (with ``expected``, its expected track's ``w integral exp(-tau) ds / V x
    beta_b`` along the whole line, :func:`_fly`) to ``out[chunk, lut[voxel]]`` (chunk c: photons
    c, c + n_chunks, ...: deterministic sums). ``sig_t`` (voxels,): float32 where it holds the
    values exactly (half the cache);
    ``sig_s_vk`` (voxels, K): the classes' sigma_s per voxel; ``cp`` (K, M, 2): each phase
    function's node CDF and node values side by side; ``guide``: :func:`phase_guide` of the
    CDFs; ``beta_t`` (B, V): the band coefficients band-major; ``sig_eff``, ``shelter``, ``inv_m``: see
    :func:`_fly`. ``aim`` > 0: each scattering's direction is drawn with probability ``aim``
    uniformly in angle between ``aim_th_in`` and ``aim_th_out`` (rad) from the direction
    toward the camera, else from the droplet's phase function, and the
    weight carries the phase function over that mixture's density (importance sampling of the
    directions whose light the camera sees most, :func:`_aimed_direction`), at the first
    ``aim_orders`` scatterings only: every unaimed draw multiplies the weight by up to
    1 / (1 - aim), which over the hundreds of scatterings of an optically thick medium spreads
    the weights without bound. Returns the segments recorded per chunk."""
    n0, n1, n2 = shape[0], shape[1], shape[2]
    K = sig_s_vk.shape[1]
    inv_vol = 1.0 / (h[0] * h[1] * h[2])
    aim_cos_in, aim_cos_out = math.cos(aim_th_in), math.cos(aim_th_out)
    N = n_ph
    counts = np.zeros(n_chunks, np.int64)
    e0, e1, e2 = d0[0], d0[1], d0[2]
    # photons that start on one plane across axis 0 and fly along it (the sheet, the render
    # frame's axis 0): their first flights from a table per row
    rows = N > 0 and e0 == 1.0 and e1 == 0.0 and e2 == 0.0 and e_frame[1, 0] == 0.0 and e_frame[2, 0] == 0.0
    if rows:
        ta, _, iv, cum = _sheet_rows(corner[0], sig_t, corner, h, n0, n1, n2)
    else:
        ta = np.zeros(0)
        iv = np.zeros(0, np.int64)
        cum = np.zeros((0, 0))
    L = ta.size
    for c in prange(n_chunks):
        acc_c = out[c]
        nrec = 0
        for p in range(c, N, n_chunks):  # interleaved: every chunk sweeps the face in step
            st = np.uint64(seed) * np.uint64(0x2545F4914F6CDD1D) + np.uint64(p) * _GOLD
            st, _ = _splitmix(st)
            x0, x1, x2, w0p, u_first = _emit(p, N, e_cdf, e_start, e_shift, e_w, e_axis, e_across, e_frame,
                                             e_par, corner, n2)
            # forced first collision
            if rows:
                if (L == 0 or x1 < corner[1] or x1 > corner[1] + n1 * h[1] or x2 < corner[2]
                        or x2 > corner[2] + n2 * h[2]):
                    continue
                i1 = min(max(int(math.floor((x1 - corner[1]) / h[1])), 0), n1 - 1)
                i2 = min(max(int(math.floor((x2 - corner[2]) / h[2])), 0), n2 - 1)
                r = i1 * n2 + i2
                tau_row = cum[r, L - 1]
                if tau_row <= 0:
                    continue
                goal = -math.log1p(-u_first * (-math.expm1(-tau_row)))
                if not cum[r, L - 1] >= goal:
                    continue
                lo = -1  # first segment whose depth after it reaches the goal: (lo, hi]
                hi = L - 1
                while hi - lo > 1:
                    mid = (lo + hi) >> 1
                    if cum[r, mid] >= goal:
                        hi = mid
                    else:
                        lo = mid
                before = cum[r, hi - 1] if hi > 0 else 0.0
                tc = ta[hi] + (goal - before) / sig_t[iv[hi] * n1 * n2 + r]
                x0 = x0 + tc * e0
                x1 = x1 + tc * e1
                x2 = x2 + tc * e2
            else:
                hit, _, _, _, tau_row, _ = _fly(x0, x1, x2, e0, e1, e2, math.inf, sig_t, corner, h, n0,
                                                n1, n2, False, 0.0, -1, tele, cam_vec, theta_lo, dtheta,
                                                n_bands, lut, beta_t, acc_c, sig_eff, False, inv_m, False)
                if tau_row <= 0:
                    continue
                goal = -math.log1p(-u_first * (-math.expm1(-tau_row)))
                hit, x0, x1, x2, _, _ = _fly(x0, x1, x2, e0, e1, e2, goal, sig_t, corner, h, n0, n1, n2,
                                             False, 0.0, -1, tele, cam_vec, theta_lo, dtheta, n_bands,
                                             lut, beta_t, acc_c, sig_eff, False, inv_m, False)
                if hit == 0:
                    continue
            dx, dy, dz = e0, e1, e2
            w = w0p * (-math.expm1(-tau_row))
            w_rr = rr_weight * w
            order = 1
            while True:
                v = _voxel(x0, x1, x2, corner, h, n0, n1, n2)
                s_t = sig_t[v]
                if s_t <= 0:
                    break
                s_s = 0.0
                for k in range(K):
                    s_s += sig_s_vk[v, k]
                w *= s_s / s_t
                if w < w_rr:  # roulette: survivors carry w_rr
                    st, u = _uniform(st)
                    if u * w_rr >= w:
                        break
                    w = w_rr
                if order >= max_order:
                    break
                # direction: class by sigma_s_k, then its phase function
                st, u = _uniform(st)
                t = u * s_s
                kk = K - 1
                csum = 0.0
                for k in range(K):
                    csum += sig_s_vk[v, k]
                    if t < csum:
                        kk = k
                        break
                if aim > 0.0 and order <= aim_orders:
                    st, dx, dy, dz, f = _aimed_direction(st, dx, dy, dz, x0, x1, x2, tele, cam_vec, cp, guide, kk,
                                                         mu0, dmu, aim, aim_cos_in, aim_cos_out, aim_th_in,
                                                         aim_th_out)
                    w *= f
                    if not w > 0.0:
                        break
                else:
                    st, u = _uniform(st)
                    mu = _sample_mu(cp, guide, kk, mu0, dmu, u)
                    st, u = _uniform(st)
                    dx, dy, dz = _rotate(dx, dy, dz, mu, 2.0 * math.pi * u)
                st, u = _uniform(st)
                goal = -math.log(1.0 - u)
                band = -1
                if tele:
                    mu_c = min(max(dx * cam_vec[0] + dy * cam_vec[1] + dz * cam_vec[2], -1.0), 1.0)
                    th = math.acos(mu_c)
                    if th >= theta_lo:
                        band = min(int((th - theta_lo) / dtheta), n_bands - 1)
                # a telecentric flight inside the forward cone records nothing: it stops at its collision
                hit, x0, x1, x2, _, rec = _fly(x0, x1, x2, dx, dy, dz, goal, sig_t, corner, h, n0, n1, n2,
                                               band >= 0 or not tele, w * inv_vol, band, tele, cam_vec,
                                               theta_lo, dtheta, n_bands, lut, beta_t, acc_c, sig_eff,
                                               shelter, inv_m, expected)
                nrec += rec
                if hit == 0:
                    break
                order += 1
        counts[c] = nrec
    return counts


@njit(cache=True, inline="always")
def _trilinear(f, x, corner, h, n0, n1, n2):
    """Trilinear interpolation of a voxel-centred field (zero outside the grid)."""
    p0 = (x[0] - corner[0]) / h[0] - 0.5
    p1 = (x[1] - corner[1]) / h[1] - 0.5
    p2 = (x[2] - corner[2]) / h[2] - 0.5
    i0 = int(math.floor(p0))
    i1 = int(math.floor(p1))
    i2 = int(math.floor(p2))
    f0 = p0 - i0
    f1 = p1 - i1
    f2 = p2 - i2
    acc = 0.0
    for a in range(2):
        j0 = i0 + a
        if j0 < 0 or j0 >= n0:
            continue
        w0 = f0 if a else 1.0 - f0
        for b in range(2):
            j1 = i1 + b
            if j1 < 0 or j1 >= n1:
                continue
            w1 = f1 if b else 1.0 - f1
            for c in range(2):
                j2 = i2 + c
                if j2 < 0 or j2 >= n2:
                    continue
                w2 = f2 if c else 1.0 - f2
                acc += w0 * w1 * w2 * f[(j0 * n1 + j1) * n2 + j2]
    return acc


@njit(cache=True)
def _march(o0, o1, o2, d0, d1, d2, sig_t, sig_eff, j_ms, j_ss, corner, h, n0, n1, n2, smooth):
    """Along the line o + t d (d toward the camera): (P[j_ms, T_eff], P[j_ss, T_eff],
    P[j_ss, T]) with T the transmittance to the camera, by the exact voxel traversal from the
    camera side (emission per voxel like the medium, or with ``smooth`` trilinear between
    voxel centres at each segment's midpoint)."""
    # march from the camera side: along -d, from a start beyond the grid on the camera side
    md0, md1, md2 = -d0, -d1, -d2
    reach = (abs(o0 - corner[0]) + n0 * h[0]) + (abs(o1 - corner[1]) + n1 * h[1]) + \
        (abs(o2 - corner[2]) + n2 * h[2])
    q0 = o0 - reach * md0
    q1 = o1 - reach * md1
    q2 = o2 - reach * md2
    t, t1, i0, i1, i2, s0, s1, s2, m0, m1, m2, e0, e1, e2 = _enter(q0, q1, q2, md0, md1, md2,
                                                                   corner, h, n0, n1, n2)
    if t1 <= t:
        return 0.0, 0.0, 0.0
    st1 = n2
    st0 = n1 * n2
    v = (i0 * n1 + i1) * n2 + i2
    trans = 1.0  # exp(-tau) to the camera
    trans_e = 1.0  # the same with sigma_eff
    a_ms = 0.0
    a_se = 0.0
    a_st = 0.0
    xm = np.empty(3) if smooth else np.empty(0)
    while True:
        a, tm = _next_axis(m0, m1, m2)
        t_next = min(tm, t1)
        seg = t_next - t
        if seg > 0:
            if smooth:
                tmid = 0.5 * (t + t_next)
                xm[0] = q0 + tmid * md0
                xm[1] = q1 + tmid * md1
                xm[2] = q2 + tmid * md2
                ems = _trilinear(j_ms, xm, corner, h, n0, n1, n2)
                ess = _trilinear(j_ss, xm, corner, h, n0, n1, n2)
            else:
                ems = j_ms[v]
                ess = j_ss[v]
            s = sig_t[v]
            se = sig_eff[v]
            # integral of exp(-sigma s') over the segment; the transmittances by products
            em = math.expm1(-s * seg)
            eme = math.expm1(-se * seg)
            g = seg if s * seg < 1e-6 else -em / s
            ge = seg if se * seg < 1e-6 else -eme / se
            a_ms += ems * trans_e * ge
            a_se += ess * trans_e * ge
            a_st += ess * trans * g
            trans *= 1.0 + em
            trans_e *= 1.0 + eme
        if t_next >= t1:
            break
        t = t_next
        if a == 0:
            i0 += s0
            if i0 < 0 or i0 >= n0:
                break
            m0 += e0
            v += s0 * st0
        elif a == 1:
            i1 += s1
            if i1 < 0 or i1 >= n1:
                break
            m1 += e1
            v += s1 * st1
        else:
            i2 += s2
            if i2 < 0 or i2 >= n2:
                break
            m2 += e2
            v += s2
    return a_ms, a_se, a_st


@njit(cache=True, parallel=True)
def camera_pass(rows, cols, origin, e_col, e_row, px, tele, cam_vec, lens_tan, lens_uv, foot_uv,
                sig_t, sig_eff, j_ms, j_ss, corner, h, shape, smooth, out):
    """Each pixel of a rows x cols image (object-plane corner ``origin``, edge ``px``): the
    mean of :func:`_march` over footprint points ``foot_uv`` (F, 2, in [0, 1)) and lens points
    ``lens_uv`` (L, 2, on the unit disk) into ``out`` (3, rows, cols)."""
    n0, n1, n2 = shape[0], shape[1], shape[2]
    F = foot_uv.shape[0]
    L = lens_uv.shape[0]
    for r in prange(rows):
        f = np.empty(3)
        d = np.empty(3)
        bu = np.empty(3)
        bv = np.empty(3)
        for cidx in range(cols):
            s0 = 0.0
            s1 = 0.0
            s2 = 0.0
            for fi in range(F):
                for b in range(3):
                    f[b] = origin[b] + (cidx + foot_uv[fi, 0]) * px * e_col[b] + \
                        (r + foot_uv[fi, 1]) * px * e_row[b]
                if tele:
                    cx, cy, cz = cam_vec[0], cam_vec[1], cam_vec[2]
                else:
                    cx = cam_vec[0] - f[0]
                    cy = cam_vec[1] - f[1]
                    cz = cam_vec[2] - f[2]
                    cn = math.sqrt(cx * cx + cy * cy + cz * cz)
                    cx /= cn
                    cy /= cn
                    cz /= cn
                # a basis perpendicular to the chief ray
                for b in range(3):
                    bu[b] = e_col[b]
                dot = bu[0] * cx + bu[1] * cy + bu[2] * cz
                for b in range(3):
                    bu[b] -= dot * (cx, cy, cz)[b]
                nb = math.sqrt(bu[0] ** 2 + bu[1] ** 2 + bu[2] ** 2)
                for b in range(3):
                    bu[b] /= nb
                bv[0] = cy * bu[2] - cz * bu[1]
                bv[1] = cz * bu[0] - cx * bu[2]
                bv[2] = cx * bu[1] - cy * bu[0]
                for li in range(L):
                    d[0] = cx + lens_tan * (lens_uv[li, 0] * bu[0] + lens_uv[li, 1] * bv[0])
                    d[1] = cy + lens_tan * (lens_uv[li, 0] * bu[1] + lens_uv[li, 1] * bv[1])
                    d[2] = cz + lens_tan * (lens_uv[li, 0] * bu[2] + lens_uv[li, 1] * bv[2])
                    dn = math.sqrt(d[0] ** 2 + d[1] ** 2 + d[2] ** 2)
                    for b in range(3):
                        d[b] /= dn
                    a0, a1, a2 = _march(f[0], f[1], f[2], d[0], d[1], d[2], sig_t, sig_eff, j_ms, j_ss, corner,
                                         h, n0, n1, n2, smooth)
                    s0 += a0
                    s1 += a1
                    s2 += a2
            inv = 1.0 / (F * L)
            out[0, r, cidx] = s0 * inv
            out[1, r, cidx] = s1 * inv
            out[2, r, cidx] = s2 * inv
