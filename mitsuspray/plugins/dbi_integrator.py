"""``dbi_integrator``: diffuse back-illumination (extinction) image, I/I0 per pixel.

Backward Monte Carlo from the camera (see :mod:`mitsuspray.backlight` for the geometry and
for which forward-scattered light is recorded). Per camera sample:

1. The sensor ray fixes the pixel's object point P (its intersection with the object plane
   through the spray axis, where the lens is focused). A direction ``d`` is drawn uniformly
   in solid angle inside the lens's acceptance cone (half-angle theta_L) about the sensor
   ray; the path starts outside the grid on the line through P along ``d``.
2. Ballistic part, exact: the optical depth tau of the whole line through the voxel grid
   (exact traversal); it contributes ``exp(-tau)`` if the line, continued beyond the grid,
   hits the diffuser inside its emission cone.
3. Scattered part: a first collision forced inside the grid (distance drawn with pdf
   proportional to sigma_t T, conditioned on a collision; weight 1 - exp(-tau)), then a
   random walk with the size-resolved phase function (``size_phase``), the albedo as weight
   and exact free flights (:meth:`JitMedium.free_flight`), up to ``max_scattering_order``
   events. A path that leaves the grid toward the diffuser and hits it inside its emission
   cone carries the diffuser's radiance (1: the image is I/I0 directly, since the diffuser
   fills every pixel's lens cone and I0 = 1).

Splitting off the ballistic part makes the estimate of a thin medium noise-free up to the
(small) scattered part, so tau of a thin cloud is exact to float precision plus the
scattered-in light. Paths beyond ``max_scattering_order`` are dropped (a bias only in media
where a noticeable fraction of the recorded light scattered that often).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._data import get_data
from ._jit import JitMedium, opaque_float, opaque_point
from ._variant import per_variant
from .size_phase import phase_class

__all__ = ["BacklightData", "integrator_class"]


@dataclass(frozen=True, eq=False)
class BacklightData:
    """The diffuser and lens in the render frame (scene units, mm).

    focus_point : (3,) a point of the object plane; axis : (3,) unit vector from the camera
    through the spray toward the diffuser; source_center : (3,) diffuser centre;
    source_radius : diffuser radius; cos_emission : cosine of the emission half-angle;
    cos_lens : cosine of the lens acceptance half-angle; far : distance before P where paths
    start (outside the grid); max_order : scattering events per path.
    """

    focus_point: np.ndarray
    axis: np.ndarray
    source_center: np.ndarray
    source_radius: float
    cos_emission: float
    cos_lens: float
    far: float
    max_order: int


@per_variant
def integrator_class(mi):
    import drjit as dr  # noqa: PLC0415  (heavy optional dependency)

    class DBIIntegrator(mi.SamplingIntegrator):
        def __init__(self, props):
            super().__init__(props)
            self.med = JitMedium(mi, get_data(props["medium_key"]))
            b = get_data(props["backlight_key"])
            v = lambda a: mi.ScalarVector3f(*map(float, a))  # noqa: E731
            # placements that follow the snapshot's grid: opaque (opaque_float)
            self.focus = opaque_point(mi, b.focus_point)
            self.axis = v(b.axis)
            self.src = opaque_point(mi, b.source_center)
            self.R2 = opaque_float(mi, float(b.source_radius) ** 2)
            self.cos_em = float(b.cos_emission)
            self.cos_lens = float(b.cos_lens)
            self.far = opaque_float(mi, b.far)
            self.max_order = int(b.max_order)
            pp = mi.Properties("size_phase")
            pp["data_key"] = props["medium_key"]
            self.phase = phase_class(mi)(pp)

        def _source_hit(self, x, d, active):
            """1 where the half-line x + t d (t > 0) meets the diffuser inside its emission
            cone, else 0."""
            den = dr.dot(d, self.axis)
            ok = mi.Bool(active) & (den >= self.cos_em) & (den > 0)
            t = dr.dot(self.src - x, self.axis) / dr.select(ok, den, 1.0)
            q = x + d * t
            ok &= (t > 0) & (dr.squared_norm(q - self.src) <= self.R2)
            return dr.select(ok, mi.Float(1.0), mi.Float(0.0))

        def sample(self, scene, sampler, ray, medium=None, active=True):
            med = self.med
            o0 = mi.Point3f(ray.o)
            d0 = dr.normalize(mi.Vector3f(ray.d))
            den = dr.dot(d0, self.axis)
            t_f = dr.dot(self.focus - o0, self.axis) / dr.select(dr.abs(den) > 1e-12, den, 1.0)
            P = o0 + d0 * t_f
            # direction uniform in solid angle inside the lens cone about d0
            u = sampler.next_2d(active)
            cos_t = 1.0 - u.x * (1.0 - self.cos_lens)
            sin_t = dr.safe_sqrt(1.0 - cos_t * cos_t)
            s_phi, c_phi = dr.sincos(2.0 * dr.pi * u.y)
            d = mi.Frame3f(d0).to_world(mi.Vector3f(sin_t * c_phi, sin_t * s_phi, cos_t))
            o = P - d * self.far
            # ballistic part (exact)
            p0 = med.to_voxel(o)
            dv = med.dir_to_voxel(d)
            lo, hi = med.box_interval(p0, dv)
            lo = dr.maximum(lo, 0.0)
            crosses = mi.Bool(active) & (lo < hi)
            tau = dr.select(crosses, med.optical_depth(p0, dv, lo, hi, crosses), 0.0)
            T = dr.exp(-tau)
            L = T * self._source_hit(o, d, active)
            # scattered part: forced first collision, then an analog random walk
            thr = -dr.expm1(-tau) if hasattr(dr, "expm1") else 1.0 - T
            u1 = sampler.next_1d(active)
            hit, x = med.free_flight(o, d, u1 * thr, crosses & (tau > 0))
            ctx = mi.PhaseFunctionContext(sampler)

            def cond(sampler, order, x, wi, thr, L, hit):
                return hit & (order <= self.max_order)

            def body(sampler, order, x, wi, thr, L, hit):
                flat, ins = med.flat_index(med.to_voxel(x), hit)
                sig_t = dr.gather(mi.Float, med.sigma_t, flat, ins)
                sig_s = dr.gather(mi.Float, med.sigma_s, flat, ins)
                alb = dr.select(sig_t > 0, sig_s / dr.select(sig_t > 0, sig_t, 1.0), 0.0)
                mei = dr.zeros(mi.MediumInteraction3f)
                mei.p = x
                mei.wi = wi
                mei.sh_frame = mi.Frame3f(wi)
                wo, w, _ = self.phase.sample(ctx, mei, sampler.next_1d(hit), sampler.next_2d(hit), hit)
                thr = thr * alb * w.x
                alive = hit & (thr > 0)
                hit2, x2 = med.free_flight(x, wo, sampler.next_1d(alive), alive)
                escaped = alive & ~hit2
                L = L + dr.select(escaped, thr * self._source_hit(x, wo, escaped), 0.0)
                return sampler, order + 1, mi.Point3f(x2), mi.Vector3f(-wo), thr, L, mi.Bool(hit2)

            state = (sampler, mi.UInt32(1), mi.Point3f(x), mi.Vector3f(-d), mi.Float(thr),
                     mi.Float(L), mi.Bool(hit))
            out = dr.while_loop(state, cond, body)
            L = out[5]
            L = dr.select(dr.isfinite(L), L, 0.0)
            return mi.Spectrum(L), mi.Bool(active), []

        def aov_names(self):
            return []

        def to_string(self):
            return f"DBIIntegrator[max_order={self.max_order}]"

    return DBIIntegrator
