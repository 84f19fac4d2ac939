"""Dr.Jit building blocks shared by the plugins: grid lookups, exact voxel traversal
(Amanatides & Woo 1987, "A fast voxel traversal algorithm for ray tracing",
Eurographics '87), the sheet profile and the size-class phase tables.

Everything works in the render frame of :mod:`mitsuspray.engine.plugins._data`: a world point
``x`` has continuous voxel coordinates ``u = F (x - corner) / h`` with ``F`` the rows
``e_sheet, e_axis, e_normal``. Medium quantities are constant within a voxel, so the
optical depth along a ray is the exact sum of sigma_t x (segment length) over the voxels
the traversal visits.
"""

from __future__ import annotations

import numpy as np

from mitsuspray._llvm import drjit as dr


def opaque_float(mi, v):
    """``v`` as an opaque Dr.Jit Float: an input of the kernels rather than a literal compiled
    into them, so that one compiled kernel serves every snapshot of a scene (a literal per
    grid or placement recompiled the render, ~5-7 s, for each new snapshot)."""
    return dr.opaque(mi.Float, float(v))


def opaque_point(mi, p):
    """A Point3f of three :func:`opaque_float` coordinates."""
    return mi.Point3f(*(opaque_float(mi, v) for v in p))


class JitMedium:
    """Dr.Jit copies of a :class:`MediumData` plus lookup helpers (one Mitsuba variant)."""

    def __init__(self, mi, data):
        self.mi, self.dr, self.data = mi, dr, data
        n0, n1, n2 = data.shape
        self.n = (n0, n1, n2)
        self.n_vox = n0 * n1 * n2
        self.K = data.n_classes
        self.M = data.mu.size
        f = data.frame
        self.frame = [mi.ScalarVector3f(*map(float, f[i])) for i in range(3)]
        self.corner = mi.ScalarPoint3f(*map(float, data.corner))
        self.h = [float(v) for v in data.voxel]
        # the grid's sizes, corner, voxel edges and per-grid constants: opaque (opaque_float)
        op = dr.opaque
        self._n_i = [op(mi.Int32, int(v)) for v in self.n]
        self._n_f = [opaque_float(mi, v) for v in self.n]
        self._n_vox = op(mi.UInt32, int(self.n_vox))
        self._corner = opaque_point(mi, data.corner)
        self._h = [opaque_float(mi, v) for v in self.h]
        self.sigma_t = mi.Float(data.sigma_t.ravel().astype(np.float32))
        self.sigma_s_k = mi.Float(data.sigma_s_k.reshape(self.K, -1).ravel().astype(np.float32))
        sig_s = data.sigma_s
        self.sigma_s = mi.Float(sig_s.ravel().astype(np.float32))
        self.tau_sheet = mi.Float(data.tau_sheet_entry().ravel().astype(np.float32))
        self.phase = mi.Float(data.phase.ravel().astype(np.float32))
        # Piecewise-linear sampling tables of each class: CDF at the nodes (trapezoid).
        dmu = 2.0 / (self.M - 1)
        self.dmu = dmu
        seg = 0.5 * (data.phase[:, 1:] + data.phase[:, :-1]) * dmu
        cdf = np.concatenate([np.zeros((self.K, 1)), np.cumsum(seg, axis=1)], axis=1)
        self.norm_k = cdf[:, -1].copy()  # \u222b p d mu of the interpolated table (1/(2 pi) if exact)
        if np.any(self.norm_k <= 0):
            raise ValueError("a size class has an all-zero phase table")
        self._norm_k = [opaque_float(mi, v) for v in self.norm_k]
        # 1 / (2 pi norm_k): the class tables' sampling pdf per unit value (1/sr)
        self.inv_norm_k = [opaque_float(mi, 1.0 / (2.0 * np.pi * float(v))) for v in self.norm_k]
        S = np.asarray(data.sigma_s_k, np.float64).reshape(self.K, -1).sum(axis=1)
        S = S / S.sum() if S.sum() > 0 else np.full(self.K, 1.0 / self.K)
        #: class weights of the lobe proposals (the sheet integrator's source lobe, the light
        #: tracer's camera lobe): half uniform, so that any class's peak is covered to within a
        #: factor 2K, half by the grid's total sigma_s_k
        self.lobe_class_weights = [opaque_float(mi, v) for v in 0.5 / self.K + 0.5 * S]
        cdf = cdf / cdf[:, -1:]
        self.cdf = mi.Float(cdf.ravel())
        # Exact per-droplet single-scattering coefficient on the sheet slab (or None).
        self.beta_grid = None
        if getattr(data, "beta", None) is not None:
            P, _, _, nk = data.beta.shape
            self.beta_grid = mi.Float(data.beta.ravel())
            self.beta_P, self.beta_nk, self.beta_k0 = int(P), int(nk), int(data.beta_k0)
            self.beta_n_slab = n0 * n1 * int(nk)
            self._beta_k0, self._beta_nk = op(mi.Int32, self.beta_k0), op(mi.Int32, self.beta_nk)
            self._beta_n_slab = op(mi.UInt32, self.beta_n_slab)
            th = np.arccos(np.clip(np.asarray(data.beta_mu, float), -1.0, 1.0))  # descending
            self.beta_th0 = float(th[0])
            self.beta_dth = float((th[0] - th[-1]) / (P - 1)) if P > 1 else 1.0
        pol = data.extra.get("phase_pol")
        self.phase_pol = None
        if pol is not None:  # (par, perp) tables: p(mu, phi) = par cos^2 phi + perp sin^2 phi
            self.phase_pol = tuple(mi.Float(np.asarray(t, float).ravel().astype(np.float32)) for t in pol)

    # ---- coordinates ---------------------------------------------------------
    def to_voxel(self, p):
        """World point -> continuous voxel coordinates (Vector3f)."""
        mi, dr = self.mi, self.dr
        rel = p - self._corner
        return mi.Vector3f(dr.dot(rel, self.frame[0]) / self._h[0],
                           dr.dot(rel, self.frame[1]) / self._h[1],
                           dr.dot(rel, self.frame[2]) / self._h[2])

    def dir_to_voxel(self, d):
        mi, dr = self.mi, self.dr
        return mi.Vector3f(dr.dot(d, self.frame[0]) / self._h[0],
                           dr.dot(d, self.frame[1]) / self._h[1],
                           dr.dot(d, self.frame[2]) / self._h[2])

    def flat_index(self, u, active=True):
        """Flat index of the voxel holding voxel coordinates ``u`` and an inside mask."""
        mi, dr = self.mi, self.dr
        i = mi.Int32(dr.floor(u.x))
        j = mi.Int32(dr.floor(u.y))
        k = mi.Int32(dr.floor(u.z))
        n0, n1, n2 = self._n_i
        inside = (i >= 0) & (i < n0) & (j >= 0) & (j < n1) & (k >= 0) & (k < n2) & active
        flat = mi.UInt32(dr.select(inside, (i * n1 + j) * n2 + k, 0))
        return flat, inside

    def box_interval(self, p0, dv):
        """Ray (voxel coords p0 + t dv) against the grid box [0, n]^3 -> (t_near, t_far)."""
        mi, dr = self.mi, self.dr
        lo = mi.Float(-dr.inf)
        hi = mi.Float(dr.inf)
        for a, n in zip(("x", "y", "z"), self._n_f):
            o = getattr(p0, a)
            v = getattr(dv, a)
            zero = dr.abs(v) < 1e-30
            inv = dr.select(zero, 0.0, dr.rcp(dr.select(zero, 1.0, v)))
            t1 = (0.0 - o) * inv
            t2 = (n - o) * inv
            inside_slab = (o >= 0.0) & (o <= n)
            lo = dr.select(zero, dr.select(inside_slab, lo, dr.inf), dr.maximum(lo, dr.minimum(t1, t2)))
            hi = dr.select(zero, dr.select(inside_slab, hi, -dr.inf), dr.minimum(hi, dr.maximum(t1, t2)))
        return lo, hi

    # ---- exact traversal -------------------------------------------------------
    def dda_start(self, p0, dv, t):
        """Traversal state at parameter t: (voxel index i,j,k as Int32, t of next crossing per axis,
        t increment per voxel per axis, step per axis)."""
        mi, dr = self.mi, self.dr
        u = p0 + dv * t
        idx, t_next, t_delta, step = [], [], [], []
        for a, n in zip(("x", "y", "z"), self._n_i):
            o, v, c = getattr(p0, a), getattr(dv, a), getattr(u, a)
            zero = dr.abs(v) < 1e-30
            i = dr.clip(mi.Int32(dr.floor(c)), 0, n - 1)
            pos = v > 0
            bound = mi.Float(i + dr.select(pos, 1, 0))
            inv = dr.rcp(dr.select(zero, 1.0, v))
            t_next.append(dr.select(zero, dr.inf, (bound - o) * inv))
            t_delta.append(dr.select(zero, dr.inf, dr.abs(inv)))
            step.append(dr.select(pos, mi.Int32(1), mi.Int32(-1)))
            idx.append(i)
        return idx, t_next, t_delta, step

    def dda_advance(self, idx, t_next, t_delta, step):
        """Move to the next voxel; return (t of the crossing, new idx, new t_next, still inside)."""
        mi, dr = self.mi, self.dr
        tx, ty, tz = t_next
        mx = (tx <= ty) & (tx <= tz)
        my = ~mx & (ty <= tz)
        mz = ~mx & ~my
        t_cross = dr.minimum(tx, dr.minimum(ty, tz))
        masks = (mx, my, mz)
        new_idx = [idx[a] + dr.select(masks[a], step[a], 0) for a in range(3)]
        new_next = [t_next[a] + dr.select(masks[a], t_delta[a], 0.0) for a in range(3)]
        inside = mi.Bool(True)
        for a, n in enumerate(self._n_i):
            inside &= (new_idx[a] >= 0) & (new_idx[a] < n)
        return t_cross, new_idx, new_next, inside

    def flat_of(self, idx):
        mi = self.mi
        n0, n1, n2 = self._n_i
        return mi.UInt32((idx[0] * n1 + idx[1]) * n2 + idx[2])

    def optical_depth(self, p0, dv, t0, t1, active, second=None):
        """Exact optical depth of the grid along p0 + t dv, t in [t0, t1] (t in metres); with
        ``second`` (a Float grid of the same layout) also that grid's, from the same traversal:
        returns (tau, tau_second)."""
        mi, dr = self.mi, self.dr
        lo, hi = self.box_interval(p0, dv)
        ta = dr.maximum(t0, lo)
        tb = dr.minimum(t1, hi)
        act = mi.Bool(active) & (ta < tb)
        idx, t_next, t_delta, step = self.dda_start(p0, dv, dr.select(act, ta, 0.0))
        t = mi.Float(ta)
        tau = mi.Float(0.0)
        tau2 = mi.Float(0.0)
        i0, i1, i2 = idx
        n0, n1, n2 = t_next

        def cond(t, tau, tau2, i0, i1, i2, n0, n1, n2, act):
            return act

        def body(t, tau, tau2, i0, i1, i2, n0, n1, n2, act):
            idx = [i0, i1, i2]
            t_cross, new_idx, new_next, inside = self.dda_advance(idx, [n0, n1, n2], t_delta, step)
            te = dr.minimum(t_cross, tb)
            flat = self.flat_of(idx)
            ds = dr.maximum(te - t, 0.0)
            tau = tau + dr.gather(mi.Float, self.sigma_t, flat, act) * ds
            if second is not None:
                tau2 = tau2 + dr.gather(mi.Float, second, flat, act) * ds
            act = act & inside & (t_cross < tb)
            return (te, tau, tau2, *new_idx, *new_next, act)

        out = dr.while_loop((t, tau, tau2, i0, i1, i2, n0, n1, n2, act), cond, body,
                            labels=("t", "tau", "tau2", "i0", "i1", "i2", "n0", "n1", "n2", "act"))
        return (out[1], out[2]) if second is not None else out[1]

    def free_flight(self, o, d, u, active=True):
        """Exact free-flight sampling through the voxel traversal.

        Samples a collision distance t >= 0 along ``o + t d`` with pdf sigma_t(t) T(0, t)
        (T the exact transmittance of the piecewise-constant grid) by inverting the optical
        depth: the collision is where the accumulated tau reaches -ln(1 - u).

        Parameters
        ----------
        o : Point3f, world start point (inside the grid or outside it: the flight begins
            where the ray enters the grid box).
        d : Vector3f, unit world direction.
        u : Float, uniform random number in [0, 1) (one per lane).
        active : Bool mask.

        Returns
        -------
        (hit, x) : Bool, True where the photon collides inside the grid (probability
            1 - T through the whole box); Point3f collision point (world; ``o`` where there
            is no hit -- the photon then leaves the grid box).
        """
        hit, x, _ = self._flight(o, d, u, active, forced=False)
        return hit, x

    def forced_flight(self, o, d, u, active=True):
        """Free flight forced to collide inside the grid: the distance is drawn from
        sigma_t T / (1 - T_exit) (T_exit: transmittance to where the ray leaves the grid box),
        with weight 1 - T_exit. Returns (hit, x, weight); ``hit`` is False only where the ray
        misses the grid or crosses no extinction."""
        return self._flight(o, d, u, active, forced=True)

    def _flight(self, o, d, u, active, forced):
        mi, dr = self.mi, self.dr
        p0 = self.to_voxel(o)
        dv = self.dir_to_voxel(d)
        lo, hi = self.box_interval(p0, dv)
        lo = dr.maximum(lo, 0.0)
        act = mi.Bool(active) & (lo < hi)
        weight = mi.Float(1.0)
        if forced:
            tau_exit = self.optical_depth(p0, dv, lo, hi, act)
            weight = -dr.expm1(-tau_exit) if hasattr(dr, "expm1") else 1.0 - dr.exp(-tau_exit)
            u = u * weight
        target = -dr.log(dr.maximum(1.0 - u, 1e-30))
        idx, t_next, t_delta, step = self.dda_start(p0, dv, dr.select(act, lo, 0.0))

        def cond(t, tau, hit, th, i0, i1, i2, n0, n1, n2, act):
            return act

        def body(t, tau, hit, th, i0, i1, i2, n0, n1, n2, act):
            idx = [i0, i1, i2]
            t_cross, new_idx, new_next, ins = self.dda_advance(idx, [n0, n1, n2], t_delta, step)
            te = dr.minimum(t_cross, hi)
            seg = dr.maximum(te - t, 0.0)
            sig = dr.gather(mi.Float, self.sigma_t, self.flat_of(idx), act)
            a = sig * seg
            h = act & (tau + a >= target) & (sig > 0)
            th = dr.select(h, t + (target - tau) / dr.select(sig > 0, sig, 1.0), th)
            hit = hit | h
            tau = tau + a
            act = act & ~h & ins & (t_cross < hi)
            return (te, tau, hit, th, *new_idx, *new_next, act)

        state = (mi.Float(lo), mi.Float(0.0), mi.Bool(False), mi.Float(0.0), *idx, *t_next, act)
        out = dr.while_loop(state, cond, body,
                            labels=("t", "tau", "hit", "th", "i0", "i1", "i2", "n0", "n1", "n2", "act"))
        hit, th = out[2], out[3]
        return hit, o + d * th, weight

    def exit_face(self, o, d):
        """Face of the grid box through which the ray ``o + t d`` (o inside) leaves it.

        Returns a UInt32 ``2 a + s``: a the grid axis (0 e_sheet, 1 e_axis, 2 e_normal),
        s = 1 for the face at index n_a (the ray moves toward +axis), 0 for the face at 0.
        """
        mi, dr = self.mi, self.dr
        p = self.to_voxel(o)
        v = self.dir_to_voxel(d)
        best_t = mi.Float(dr.inf)
        face = mi.UInt32(0)
        for a, (name, n) in enumerate(zip(("x", "y", "z"), self._n_f)):
            c, va = getattr(p, name), getattr(v, name)
            zero = dr.abs(va) < 1e-30
            pos = va > 0
            t = dr.select(zero, dr.inf,
                          (dr.select(pos, n, 0.0) - c) / dr.select(zero, 1.0, va))
            better = t < best_t
            best_t = dr.select(better, t, best_t)
            face = dr.select(better, mi.UInt32(2 * a) + dr.select(pos, mi.UInt32(1), mi.UInt32(0)), face)
        return face

    def albedo(self, x, active=True):
        """Single-scattering albedo sigma_s / sigma_t at world points x (0 outside the grid
        and in empty voxels)."""
        mi, dr = self.mi, self.dr
        flat, ins = self.flat_index(self.to_voxel(x), active)
        sig_t = dr.gather(mi.Float, self.sigma_t, flat, ins)
        sig_s = dr.gather(mi.Float, self.sigma_s, flat, ins)
        return dr.select(ins & (sig_t > 0), sig_s / dr.select(sig_t > 0, sig_t, 1.0), 0.0)

    # ---- phase tables ------------------------------------------------------------
    def phase_rows(self, mu, table=None):
        """List of K Floats: p_k(mu), linear interpolation in the uniform mu table (1/sr)."""
        mi, dr = self.mi, self.dr
        table = self.phase if table is None else table
        x = (dr.clip(mu, -1.0, 1.0) + 1.0) * (0.5 * (self.M - 1))
        i = dr.clip(mi.UInt32(dr.floor(x)), 0, self.M - 2)
        f = x - mi.Float(i)
        out = []
        for k in range(self.K):
            a = dr.gather(mi.Float, table, k * self.M + i)
            b = dr.gather(mi.Float, table, k * self.M + i + 1)
            out.append(dr.fma(f, b - a, a))
        return out

    def sample_mu(self, k_sel, u, active):
        """mu = cos(theta) of class ``k_sel`` (UInt32) for a uniform ``u`` in [0, 1): exact
        inversion of the piecewise-linear CDF of the interpolated table."""
        mi, dr = self.mi, self.dr
        base = k_sel * self.M
        idx = dr.binary_search(0, self.M - 1,
                               lambda i: dr.gather(mi.Float, self.cdf, base + i, active) <= u)
        b = dr.clip(mi.UInt32(idx) - 1, 0, self.M - 2)
        c0 = dr.gather(mi.Float, self.cdf, base + b, active)
        f0 = dr.gather(mi.Float, self.phase, base + b, active)
        f1 = dr.gather(mi.Float, self.phase, base + b + 1, active)
        norm = mi.Float(0.0)
        for k in range(self.K):
            norm = dr.select(k_sel == k, self._norm_k[k], norm)
        r = dr.maximum(u - c0, 0.0) * norm / self.dmu  # = f0 t + (f1 - f0) t^2 / 2
        disc = dr.maximum(f0 * f0 + 2.0 * (f1 - f0) * r, 0.0)
        denom = f0 + dr.sqrt(disc)
        t = dr.select(denom > 0, 2.0 * r / dr.select(denom > 0, denom, 1.0), 0.5)
        t = dr.clip(t, 0.0, 1.0)
        return dr.clip(-1.0 + (mi.Float(b) + t) * self.dmu, -1.0, 1.0)

    def class_pdfs(self, mu):
        """List of K Floats: the sampling pdf (1/sr) of each class's interpolated table at mu."""
        rows = self.phase_rows(mu)
        return [rows[k] / (2.0 * np.pi * self._norm_k[k]) for k in range(self.K)]

    def beta(self, flat, prow, active):
        """sigma_s(x) p(x, mu) = sum_k sigma_s_k(x) p_k(mu) in a voxel (1/(m sr))."""
        mi, dr = self.mi, self.dr
        acc = mi.Float(0.0)
        for k in range(self.K):
            acc += dr.gather(mi.Float, self.sigma_s_k, k * self._n_vox + flat, active) * prow[k]
        return acc

    def beta_weights(self, mu):
        """Node index and weight (j, f) of a ray's scattering-angle cosine ``mu`` in the
        exact single-scattering grid (nodes uniform in angle; clamped to the end nodes)."""
        mi, dr = self.mi, self.dr
        if self.beta_P == 1:
            return mi.UInt32(0), mi.Float(0.0)
        t = dr.clip((self.beta_th0 - dr.acos(dr.clip(mu, -1.0, 1.0))) / self.beta_dth,
                    0.0, float(self.beta_P - 1))
        j = dr.minimum(mi.UInt32(dr.floor(t)), self.beta_P - 2)
        return j, t - mi.Float(j)

    def beta_exact(self, idx, jf, active):
        """Exact per-droplet sigma_s p at the ray's angle in voxel ``idx`` (1/(m sr)):
        linear interpolation between the two nodes ``jf`` of :meth:`beta_weights`; 0 outside
        the stored slab."""
        mi, dr = self.mi, self.dr
        n0, n1, n2 = self._n_i
        kk = idx[2] - self._beta_k0
        ok = mi.Bool(active) & (kk >= 0) & (kk < self._beta_nk)
        flat = mi.UInt32(dr.select(ok, (idx[0] * n1 + idx[1]) * self._beta_nk + kk, 0))
        j, f = jf
        b0 = dr.gather(mi.Float, self.beta_grid, j * self._beta_n_slab + flat, ok)
        if self.beta_P == 1:
            return b0
        b1 = dr.gather(mi.Float, self.beta_grid, (j + 1) * self._beta_n_slab + flat, ok)
        return dr.fma(f, b1 - b0, b0)

    def tau_to_sheet_entry(self, u, flat, active):
        """Optical depth along -e_sheet from voxel coordinates u back to the grid face
        where the sheet enters (exact: the sheet runs along grid axis 0)."""
        mi, dr = self.mi, self.dr
        cum = dr.gather(mi.Float, self.tau_sheet, flat, active)
        sig = dr.gather(mi.Float, self.sigma_t, flat, active)
        frac = dr.clip(u.x - dr.floor(u.x), 0.0, 1.0)
        return cum + sig * frac * self._h[0]


class JitSheet:
    """Dr.Jit evaluation of a :class:`SheetData` profile."""

    def __init__(self, mi, sheet):
        self.mi, self.s = mi, sheet
        v = lambda a: mi.ScalarVector3f(*map(float, a))  # noqa: E731
        # the sheet's placement follows the snapshot's grid: opaque (opaque_float); its
        # directions are the scene's frame
        self.center = opaque_point(mi, sheet.center)
        self.axis_origin = opaque_point(mi, sheet.axis_origin)
        self.e_sheet = v(sheet.e_sheet)
        self.e_normal = v(sheet.e_normal)
        self.e_axis = v(sheet.e_axis)
        self.E0 = opaque_float(mi, sheet.irradiance_w_m2)
        self.W = opaque_float(mi, sheet.slab_half_width)

    def irradiance(self, p):
        mi, s = self.mi, self.s
        sn = dr.dot(p - self.center, self.e_normal)
        if s.profile == "gaussian":
            f = dr.exp(-0.5 * dr.square(sn / float(s.sigma)))
            f = dr.select(dr.abs(sn) <= self.W, f, 0.0)
        else:
            f = dr.select(dr.abs(sn) <= 0.5 * float(s.thickness), mi.Float(1.0), mi.Float(0.0))
        if np.isfinite(s.axial_lo) or np.isfinite(s.axial_hi):
            a = dr.dot(p - self.axis_origin, self.e_axis)
            f = dr.select((a >= float(s.axial_lo)) & (a <= float(s.axial_hi)), f, 0.0)
        return self.E0 * f
