"""``sheet_integrator``: single (and optionally multiple) scattering of a light sheet,
sampled where the sheet is.

Single scattering (order 1), per camera ray x(t) = o + t d::

    L1 = \u222b_sheet sigma_s(x) p(x, theta) E(x) T_sheet(x) T_cam(x) dt     [W m^-2 sr^-1]

with cos(theta) = e_sheet . (-d), E the sheet irradiance profile (W/m^2, no extinction),
T_sheet = exp(-tau from the grid face where the sheet enters to x along e_sheet) and
T_cam = exp(-tau from x back to the camera along the ray), both through the WHOLE medium.
The ray is clipped analytically to the sheet slab; inside the slab the exact voxel
traversal visits every voxel, and in each one the integral of sigma_s p E T_sheet T_cam
is estimated by one point sampled proportionally to the local attenuation
exp(-sigma_t s) (exact for a top-hat sheet seen along a grid axis; unbiased otherwise).
T_cam accumulates along the same traversal from where the ray enters the grid, and
T_sheet is a lookup in the precomputed cumulative optical depth along grid axis 0 (the
sheet direction). ``sigma_s p`` is the exact per-droplet coefficient ``beta(theta)`` of the
medium's single-scattering grid when it has one (``MediumData.beta``: each parcel's own
dC_sca/dOmega on the sheet slab, at nodes in angle interpolated linearly per ray), else the
size-class sum ``sum_k sigma_s_k p_k(mu)``; beta is tabulated at the camera rays' angles
only, so the next-event segments of orders >= 2 always use the size classes. The only
randomness left is the sub-pixel position, so a pixel converges like the pixel-footprint average of a smooth field.

Orders >= 2 (``max_depth`` > 2, Mitsuba's depth convention: 2 = direct light only), all
with the full tabulated phase function:

* the first vertex x_1 on the camera ray is a forced collision (distance pdf sigma_t T /
  (1 - T_exit), weight 1 - T_exit);
* at each vertex x_k (weight albedo), order k + 1 is a *segment* next-event estimate: a
  direction wo is drawn and the order-1 estimator above is run along x_k + t wo, i.e. the
  light of the sheet scattered once more anywhere along that segment (exact transmittances,
  phase at cos = e_sheet . (-wo)), times p(x_k, wi -> wo) / q(wo); ``next_event_segments``
  (4) independent segments are averaged (the segment estimate, not the walk, carries most of
  the variance of image totals: 4 segments cut the seed-to-seed spread of the total ~2x for
  about the same time on the bundled sample);
* the walk continues along an independent direction (weight p / q') to an exact free-flight
  vertex x_{k+1}.

q is a one-sample MIS mixture of the local phase function about the path and of the grid's
class mixture (half uniform over the classes, half by their total sigma_s) about the
direction toward the sheet's source, -e_sheet, with source-lobe share ``sheet_lobe_fraction``
(0.5). The source-lobe component puts samples where the next estimate falls in the
diffraction peak (~1e4-1e5 /sr): a direction along the sheet then carries
p / q <= p(x_k, wi -> wo) / (share x p_mix(lobe)), so phase x next-event stays bounded by
~2K / share x p(x_k, wi -> wo) (K classes) instead of the peak value. With
``nee_stratified`` the segments are split between the two components in fixed numbers
(multi-sample balance heuristic); ``next_event_segments_deep`` sets the count beyond the first
vertex. The walk direction q' uses the same mixture with share ``walk_lobe_fraction`` (0.2)
at vertices the sheet lights (``walk_lobe_lit_only``; everywhere if False; for the first
``walk_lobe_vertices`` vertices): most of the multiply scattered light has been forward
scattered along the sheet more than once, and only the lobe turns the walk from the camera
ray into the sheet direction (without it the sample's orders 3-16 show fireflies). Its
weights p / q', ~1 / (1 - share) for most directions, compound along the path, so the
variance grows geometrically with the order; outside the lit sheet the lobe leads nowhere
lit and is left out (validation/results/ms_variance.md). Russian roulette from order
``rr_depth`` on (``rr_mode``): "fixed" (default) keeps a path with probability
``rr_survival`` (0.9) and divides by it (a throughput-based probability would turn a
small-throughput path along the sheet's lobe into a firefly); "albedo" keeps it with
probability thr / thr_1 (thr_1 its weight at the first vertex), capped at 1, so a survivor's
weight never exceeds thr_1 (analog absorption; measured no better with the walk mixture on).
Random numbers inside the order loop come from a PCG32
stream carried as loop state (Mitsuba's multijitter sampler returns one value per call site in
a symbolic loop). The orders run in one symbolic Dr.Jit loop (compile time independent of
``max_depth``; a SIMD packet runs until its longest path ends, so cutting paths early saves
little time). ``diagnostics`` adds AOVs splitting the estimate by order and next-event
component (``_DIAG_CHANNELS``).

Hybrid split (``forward_cone_cos`` > -1): only paths whose last ``forward_vertices`` (N, 2)
scatterings (at the first N vertices from the camera; a next-event segment's own scattering
point counts when it is among them) all have cosine >= ``forward_cone_cos`` are counted, and
no source-lobe share is drawn at those N vertices;
:func:`mitsuspray.engine.plugins.light_tracer.light_trace` (``forward_chain`` = N) counts the rest.

Camera lens (``lens_tan_half_angle`` > 0, a thin lens focused on the sheet mid-plane): each
camera ray keeps its point f on the mid-plane and is replaced by the ray through f from a
uniform point of the lens disk, i.e. a direction inside the object-side acceptance cone
(tan-radius ``lens_tan_half_angle``); the single-scattering term evaluates the phase function
at each ray's own angle. Works for telecentric and perspective cameras.

Checked against stock ``volpath`` (albedo 1, orders 1-3; forward-peaked g = 0.7/0.95 classes;
each estimator option with roulette at albedo 0.8),
Chandrasekhar's semi-infinite H-function solution (albedo 0.8, 0.99, 1; with and without
roulette) in tests/engine/test_render_physics.py and tests/engine/test_render_integrator.py.
"""

from __future__ import annotations

import numpy as np

from mitsuspray.engine.plugins._data import get_data
from mitsuspray.engine.plugins._jit import JitMedium, JitSheet, opaque_float
from mitsuspray.engine.plugins._variant import per_variant
from mitsuspray.engine.plugins.size_phase import phase_class
from mitsuspray._llvm import drjit as dr

__all__ = ["integrator_class"]


#: AOV channels of the ``diagnostics`` mode: order 1, order 2 through the phase-function
#: and the source-lobe component of the next-event mixture, orders 3-4, 5-16, 17+
_DIAG_CHANNELS = ("o1", "o2_phase", "o2_lobe", "o3_4", "o5_16", "o17up")


@per_variant
def integrator_class(mi):
    class _LoopSampler:
        """The ``next_1d``/``next_2d`` interface over a PCG32 stream (inside symbolic loops)."""

        def __init__(self, rng):
            self.rng = rng

        def next_1d(self, active=True):
            return self.rng.next_float32(mi.Bool(active))

        def next_2d(self, active=True):
            a = self.rng.next_float32(mi.Bool(active))
            return mi.Point2f(a, self.rng.next_float32(mi.Bool(active)))

    class SheetIntegrator(mi.SamplingIntegrator):
        def __init__(self, props):
            super().__init__(props)
            self.med = JitMedium(mi, get_data(props["medium_key"]))
            self.sheet = JitSheet(mi, get_data(props["sheet_key"]))
            self.max_depth = int(props.get("max_depth", 2))
            self.single = bool(props.get("single_scattering", True))
            self.lobe_fraction = float(props.get("sheet_lobe_fraction", 0.5))
            self.walk_lobe_fraction = float(props.get("walk_lobe_fraction", 0.2))
            self.n_segments = int(props.get("next_event_segments", 4))
            # segments at vertices 2, 3, ... (orders >= 3); -1: as at the first vertex
            self.n_segments_deep = int(props.get("next_event_segments_deep", -1))
            # vertices (from the first) at which the walk direction uses the source-lobe mixture
            self.walk_lobe_vertices = int(props.get("walk_lobe_vertices", 1 << 30))
            # the walk's source-lobe mixture only at vertices inside the lit sheet
            self.walk_lobe_lit_only = bool(props.get("walk_lobe_lit_only", True))
            # split the segments between the two mixture components in fixed numbers
            self.nee_stratified = bool(props.get("nee_stratified", False))
            self.rr_depth = int(props.get("rr_depth", 1 << 30))
            self.rr_survival = float(props.get("rr_survival", 0.9))
            self.rr_mode = str(props.get("rr_mode", "fixed"))
            if self.rr_mode not in ("albedo", "fixed"):
                raise ValueError(f"rr_mode must be 'albedo' or 'fixed', got {self.rr_mode!r}")
            self.lens_tan = float(props.get("lens_tan_half_angle", 0.0))
            # count only the paths whose last ``forward_vertices`` scatterings all have cosine
            # >= this (the light tracer, ``light_tracer.light_trace`` with ``forward_chain`` the
            # same, counts the rest); <= -1: every path
            self.forward_cos = float(props.get("forward_cone_cos", -2.0))
            self.forward_vertices = int(props.get("forward_vertices", 2))
            if self.forward_vertices < 1:
                raise ValueError(f"forward_vertices must be >= 1, got {self.forward_vertices}")
            # studies: split the estimate into AOVs by order and next-event component
            self.diagnostics = bool(props.get("diagnostics", False))
            self.reach = opaque_float(mi, np.linalg.norm(self.med.data.extent))
            self.phase = None
            if self.max_depth > 2:
                props_phase = mi.Properties("size_phase")
                props_phase["data_key"] = props["medium_key"]
                self.phase = phase_class(mi)(props_phase)

        # ------------------------------------------------------------------ order 1
        def _single(self, o, d, sampler, active, camera=True):
            med, sh = self.med, self.sheet
            p0 = med.to_voxel(o)
            dv = med.dir_to_voxel(d)
            lo, hi = med.box_interval(p0, dv)
            lo = dr.maximum(lo, 0.0)
            so = dr.dot(o - sh.center, sh.e_normal)
            dn = dr.dot(d, sh.e_normal)
            par = dr.abs(dn) < 1e-12
            inv = dr.rcp(dr.select(par, 1.0, dn))
            t1 = (-sh.W - so) * inv
            t2 = (sh.W - so) * inv
            inside = dr.abs(so) <= sh.W
            ta = dr.select(par, dr.select(inside, -dr.inf, dr.inf), dr.minimum(t1, t2))
            tb = dr.select(par, dr.select(inside, dr.inf, -dr.inf), dr.maximum(t1, t2))
            ta = dr.maximum(ta, lo)
            tb = dr.minimum(tb, hi)
            valid = mi.Bool(active) & (ta < tb)
            tau0 = med.optical_depth(p0, dv, lo, ta, valid)
            mu = dr.dot(sh.e_sheet, -d)
            # per-droplet beta (tabulated at the camera's angles only), else size classes
            exact = camera and med.beta_grid is not None
            prow = None if exact else med.phase_rows(mu)
            jf = med.beta_weights(mu) if exact else None
            u = sampler.next_1d(valid)
            idx, t_next, t_delta, step = med.dda_start(p0, dv, dr.select(valid, ta, 0.0))

            def cond(t, tau, L, i0, i1, i2, n0, n1, n2, act):
                return act

            def body(t, tau, L, i0, i1, i2, n0, n1, n2, act):
                idx = [i0, i1, i2]
                t_cross, new_idx, new_next, ins = med.dda_advance(idx, [n0, n1, n2], t_delta, step)
                te = dr.minimum(t_cross, tb)
                seg = dr.maximum(te - t, 0.0)
                flat = med.flat_of(idx)
                sig = dr.gather(mi.Float, med.sigma_t, flat, act)
                a = sig * seg
                big = a > 1e-4
                one_m = -dr.expm1(-a) if hasattr(dr, "expm1") else 1.0 - dr.exp(-a)
                g = dr.select(big, one_m / dr.select(big, sig, 1.0), seg * (1.0 - 0.5 * a))
                s_star = dr.select(big, -dr.log(dr.maximum(1.0 - u * one_m, 1e-30)) / dr.select(big, sig, 1.0),
                                   u * seg)
                s_star = dr.clip(s_star, 0.0, seg)
                x = o + d * (t + s_star)
                E = sh.irradiance(x)
                tau_sh = med.tau_to_sheet_entry(med.to_voxel(x), flat, act)
                b = med.beta_exact(idx, jf, act) if exact else med.beta(flat, prow, act)
                L = L + dr.select(act, dr.exp(-tau - tau_sh) * g * b * E, 0.0)
                tau = tau + a
                act = act & ins & (t_cross < tb)
                return (te, tau, L, *new_idx, *new_next, act)

            state = (mi.Float(ta), mi.Float(tau0), mi.Float(0.0), *idx, *t_next, valid)
            out = dr.while_loop(state, cond, body)
            return out[2], valid

        # ------------------------------------------------------- exact free flight
        def _free_flight(self, o, d, sampler, active, forced=False):
            """Exact free flight (:meth:`JitMedium.free_flight`, or
            :meth:`JitMedium.forced_flight` with ``forced``); returns (hit, point, weight)."""
            u = sampler.next_1d(active)
            if forced:
                return self.med.forced_flight(o, d, u, active)
            hit, x = self.med.free_flight(o, d, u, active)
            return hit, x, mi.Float(1.0)

        def _multiple(self, o, d, sampler, active):
            """Orders 2 .. max_depth-1 (see module docstring)."""
            med = self.med
            phase = self.phase
            hit, x, w_first = self._free_flight(o, d, sampler, active, forced=True)
            wi = -d
            thr = mi.Float(w_first)
            L = mi.Float(0.0)
            n_orders = self.max_depth - 1  # scatterings in the path
            frac_n = self.lobe_fraction
            frac_c = self.walk_lobe_fraction
            n_nee = self.n_segments
            n_deep = n_nee if self.n_segments_deep < 0 else min(self.n_segments_deep, n_nee)
            n_lobe = int(round(frac_n * n_nee))
            n_lobe_deep = int(round(frac_n * n_deep))
            # a fixed split needs at least one segment per component at every vertex
            strat = self.nee_stratified and 0 < n_lobe < n_nee and 0 < n_lobe_deep < n_deep
            rr_depth = self.rr_depth
            p_rr = self.rr_survival
            rr_fixed = self.rr_mode == "fixed"
            lit_only = self.walk_lobe_lit_only
            thr0 = mi.Float(w_first)
            cos_min = self.forward_cos
            cut = cos_min > -1.0
            n_fwd = self.forward_vertices
            e_sh = mi.Vector3f(self.sheet.e_sheet)

            # Random numbers inside the symbolic loop come from a PCG32 stream carried as loop
            # state: stratified samplers (multijitter) return the same value at a call site in
            # every iteration of a symbolic loop, which would correlate the orders.
            n_lanes = dr.width(x)
            s_hi = mi.UInt64(mi.UInt32(sampler.next_1d(active) * 4294967295.0))
            s_lo = mi.UInt64(mi.UInt32(sampler.next_1d(active) * 4294967295.0))
            rng = mi.PCG32(n_lanes, initstate=(s_hi << 32) | s_lo,
                           initseq=dr.arange(mi.UInt64, n_lanes))

            diag = self.diagnostics
            n_diag = len(_DIAG_CHANNELS) - 1 if diag else 0

            def cond(rng, order, x, wi, thr, L, hit, *D):
                return hit & (order <= n_orders)

            def body(rng, order, x, wi, thr, L, hit, *D):
                D = list(D)
                sampler = _LoopSampler(rng)
                # Russian roulette from order rr_depth on. "albedo": survival probability
                # thr / thr0 (thr0 the weight at the first vertex), capped at 1, so a survivor
                # carries thr0 again: analog absorption, the weight never grows (for albedo ~1
                # nothing is cut). "fixed": survival rr_survival, the weight grows as
                # rr_survival^-(order - rr_depth) (a heavy tail in dense sprays).
                if rr_depth < n_orders:
                    rr = hit & (order > rr_depth)
                    if rr_fixed:
                        q = mi.Float(p_rr)
                    else:
                        q = dr.minimum(thr / dr.select(thr0 > 0, thr0, 1.0), 1.0)
                    alive = ~rr | (sampler.next_1d(rr) < q)
                    thr = dr.select(rr & (q > 0), thr / dr.select(q > 0, q, 1.0), thr)
                    hit = hit & alive
                # scatter at the current vertex (albedo weight of analog free flight)
                flat, ins = med.flat_index(med.to_voxel(x), hit)
                sig_t = dr.gather(mi.Float, med.sigma_t, flat, ins)
                sig_s = dr.gather(mi.Float, med.sigma_s, flat, ins)
                alb = dr.select(sig_t > 0, sig_s / dr.select(sig_t > 0, sig_t, 1.0), 0.0)
                thr = thr * alb
                w, total = phase.class_weights(x, hit)
                # order ``order``: light of the sheet scattered once more anywhere along a new
                # segment, integrated along it like order 1 (exact transmittances); the
                # segment's direction comes from the next-event mixture
                for j in range(n_nee):  # n_nee independent segments, averaged
                    act_j = hit if j < n_deep else hit & (order == 2)
                    inv_n = dr.select(order == 2, 1.0 / n_nee, 1.0 / n_deep) if n_deep != n_nee \
                        else 1.0 / n_nee
                    pick, frac_j = None, frac_n
                    if strat:  # fixed numbers per component: the first ones take the lobe
                        # (multi-sample balance heuristic, Veach 1997 sec. 9.2: the weight uses the
                        # mixture with the components' shares of the segments)
                        first = order == 2
                        pick = mi.Bool(j < n_lobe) if n_deep == n_nee else \
                            dr.select(first, j < n_lobe, j < n_lobe_deep)
                        frac_j = n_lobe / n_nee if n_deep == n_nee else \
                            dr.select(first, n_lobe / n_nee, n_lobe_deep / max(n_deep, 1))
                    if cut:  # the first n_fwd vertices scatter forward only: no source lobe
                        frac_j = dr.select(order <= n_fwd + 1, 0.0, frac_j)
                    wo_n, w_n, lobe = self._sample_direction(x, wi, w, total, frac_j, sampler, act_j,
                                                             pick=pick)
                    if cut:  # the vertex's own angle, and (within the first n_fwd - 1
                        # vertices) the angle at the segment's own scattering point
                        out = (order <= n_fwd + 1) & (dr.dot(wo_n, -wi) < cos_min)
                        out |= (order <= n_fwd) & (dr.dot(e_sh, -wo_n) < cos_min)
                        w_n = dr.select(out, 0.0, w_n)
                    L_seg, _ = self._single(x, wo_n, sampler, act_j & (w_n > 0), camera=False)
                    c = dr.select(act_j & (w_n > 0), thr * w_n * L_seg * inv_n, 0.0)
                    L = L + c
                    if diag:  # channels: order 2 (phase / lobe component), 3-4, 5-16, 17+
                        D[0] += dr.select((order == 2) & ~lobe, c, 0.0)
                        D[1] += dr.select((order == 2) & lobe, c, 0.0)
                        D[2] += dr.select((order >= 3) & (order <= 4), c, 0.0)
                        D[3] += dr.select((order >= 5) & (order <= 16), c, 0.0)
                        D[4] += dr.select(order >= 17, c, 0.0)
                # the walk continues along an independent direction of the (milder) walk mixture
                # (a smaller source-lobe share than for the next-event segment: its weights, up
                # to 1 / (1 - frac_c) per vertex, compound along the path)
                fc = frac_c if self.walk_lobe_vertices >= n_orders else \
                    dr.select(order - 1 <= self.walk_lobe_vertices, frac_c, 0.0)
                if lit_only and frac_c > 0:  # the lobe leads upstream along the sheet: only
                    # useful where the sheet lights the vertex (outside, its weights
                    # ~1 / (1 - share) would compound for nothing)
                    fc = dr.select(self.sheet.irradiance(x) > 0, fc, 0.0)
                if cut:
                    fc = dr.select(order <= n_fwd + 1, 0.0, fc)
                wo, w_c, _ = self._sample_direction(x, wi, w, total, fc, sampler, hit)
                if cut:
                    w_c = dr.select((order <= n_fwd + 1) & (dr.dot(wo, -wi) < cos_min), 0.0, w_c)
                thr = thr * w_c
                hit = hit & (thr > 0)
                hit, x, _ = self._free_flight(x, wo, sampler, hit & (order < n_orders))
                wi = -wo
                return (sampler.rng, order + 1, mi.Point3f(x), mi.Vector3f(wi), thr, L, hit, *D)

            state = (rng, mi.UInt32(2), mi.Point3f(x), mi.Vector3f(wi), thr, L, mi.Bool(hit),
                     *[mi.Float(0.0) for _ in range(n_diag)])
            out = dr.while_loop(state, cond, body)
            if diag:
                return out[5], list(out[7:])
            return out[5]

        def _sample_direction(self, x, wi, w, total, frac, sampler, active, pick=None):
            """One-sample MIS direction at vertex x (path arriving from -wi): with probability
            1 - frac the local phase function about the path, else the global class mixture
            about the direction toward the sheet's source. Returns (wo, p(wi, wo) / q(wo)),
            q the mixture pdf (1/sr). ``pick`` (Bool) forces the component (True: the lobe),
            ``frac`` then being the share that component has among the samples."""
            med, phase = self.med, self.phase
            to_light = -mi.Vector3f(self.sheet.e_sheet)
            gw = med.lobe_class_weights
            u_c = sampler.next_1d(active)
            s1 = sampler.next_1d(active)
            s2 = sampler.next_2d(active)
            pick_b = (u_c < frac) if pick is None else mi.Bool(pick)
            target = s1 * dr.select(pick_b, 1.0, total)
            k_sel = mi.UInt32(0)
            acc_a = mi.Float(0.0)
            acc_b = 0.0
            for k in range(med.K - 1):
                acc_a += w[k]
                acc_b += gw[k]
                k_sel += mi.UInt32(dr.select(target >= dr.select(pick_b, acc_b, acc_a), 1, 0))
            k_sel = dr.minimum(k_sel, med.K - 1)
            mu_s = med.sample_mu(k_sel, s2.x, active)
            sin_t = dr.safe_sqrt(1.0 - mu_s * mu_s)
            s_phi, c_phi = dr.sincos(2.0 * dr.pi * s2.y)
            axis = dr.select(pick_b, to_light, -wi)
            wo = mi.Frame3f(axis).to_world(mi.Vector3f(sin_t * c_phi, sin_t * s_phi, mu_s))
            val_a, pdf_a = phase.value_pdf(w, total, dr.dot(wo, -wi))
            if not isinstance(frac, (int, float)) or frac > 0:
                pk = med.class_pdfs(dr.dot(wo, to_light))
                pdf_b = mi.Float(0.0)
                for k in range(med.K):
                    pdf_b += gw[k] * pk[k]
                q = (1.0 - frac) * pdf_a + frac * pdf_b
            else:
                q = pdf_a
            return wo, dr.select(active & (q > 0), val_a / dr.select(q > 0, q, 1.0), 0.0), pick_b

        # ------------------------------------------------------------ camera lens
        def _lens_ray(self, o, d, sampler, active):
            """Thin lens focused on the sheet mid-plane: keep the pixel's point f on that
            plane and pick the ray through f from a uniform point of the lens disk (object
            side: directions inside the acceptance cone, tan-radius ``lens_tan``)."""
            sh = self.sheet
            dn = dr.dot(d, sh.e_normal)
            ok = dr.abs(dn) > 1e-6
            t_f = dr.select(ok, -dr.dot(o - sh.center, sh.e_normal) / dr.select(ok, dn, 1.0), 0.0)
            f = o + d * t_f
            xi = sampler.next_2d(active)
            r = self.lens_tan * dr.sqrt(xi.x)
            s_phi, c_phi = dr.sincos(2.0 * dr.pi * xi.y)
            fr = mi.Frame3f(d)
            d2 = dr.normalize(d + fr.s * (r * c_phi) + fr.t * (r * s_phi))
            o2 = f - d2 * (dr.abs(t_f) + self.reach)
            return dr.select(ok, o2, o), dr.select(ok, d2, d)

        def sample(self, scene, sampler, ray, medium=None, active=True):
            o = mi.Point3f(ray.o)
            d = mi.Vector3f(ray.d)
            if self.lens_tan > 0:
                o, d = self._lens_ray(o, d, sampler, active)
            L, valid = self._single(o, d, sampler, active)
            if not self.single:
                L = mi.Float(0.0)
            aovs = []
            if self.max_depth > 2:
                m = self._multiple(o, d, sampler, active)
                if self.diagnostics:
                    aovs = [mi.Float(L)] + m[1]
                    m = m[0]
                L = L + m
            L = dr.select(dr.isfinite(L), L, 0.0)
            return mi.Spectrum(L), valid, aovs

        def aov_names(self):
            return list(_DIAG_CHANNELS) if self.diagnostics and self.max_depth > 2 else []

        def to_string(self):
            return f"SheetIntegrator[max_depth={self.max_depth}]"

    return SheetIntegrator
