"""``dbi_integrator``: diffuse back-illumination (extinction) image, I/I0 per pixel.

Backward Monte Carlo from the camera (see :mod:`mitsuspray.scene.backlight` for the geometry and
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

import math
from dataclasses import dataclass

import numpy as np

from mitsuspray.engine.plugins._data import get_data
from mitsuspray.engine.plugins._jit import JitMedium, opaque_float, opaque_point
from mitsuspray.engine.plugins._variant import per_variant
from mitsuspray.engine.plugins.size_phase import phase_class
from mitsuspray._llvm import drjit as dr

__all__ = ["BacklightData", "integrator_class"]


@dataclass(frozen=True, eq=False)
class BacklightData:
    """The diffuser and lens in the render frame (scene units, mm).

    focus_point : (3,) a point of the object plane; axis : (3,) unit vector from the camera
    through the spray toward the diffuser; source_center : (3,) diffuser centre;
    source_radius : diffuser radius; emission_half_angle : the diffuser's emission half-angle
    (rad); lens_half_angle : the lens acceptance half-angle (rad); far : distance before P
    where paths start (outside the grid); max_order : scattering events per path.

    The kernels never form the cosine of a half-angle in single precision (cos 0.01 deg
    rounds to 1 in float32, which made a lens cone below ~0.02 deg a pinhole): the lens cone
    is sampled in ``1 - cos`` (``2 sin^2(theta / 2)``, from double precision) and a direction's
    angle to the axis is tested by the chord ``|d - axis|^2 = 4 sin^2(theta / 2)``.
    """

    focus_point: np.ndarray
    axis: np.ndarray
    source_center: np.ndarray
    source_radius: float
    emission_half_angle: float
    lens_half_angle: float
    far: float
    max_order: int

    @property
    def one_minus_cos_lens(self) -> float:
        """``1 - cos(lens_half_angle)`` without cancellation, ``2 sin^2(theta_L / 2)``."""
        return 2.0 * math.sin(0.5 * float(self.lens_half_angle)) ** 2

    @property
    def chord2_emission(self) -> float:
        """Squared chord between unit vectors at the emission half-angle,
        ``|d - axis|^2 = 2 (1 - cos theta_e) = 4 sin^2(theta_e / 2)``."""
        return 4.0 * math.sin(0.5 * float(self.emission_half_angle)) ** 2


@per_variant
def integrator_class(mi):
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
            self.chord2_em = float(b.chord2_emission)  # 4 sin^2(theta_e / 2), double precision
            self.omc_lens = float(b.one_minus_cos_lens)  # 1 - cos(theta_L), double precision
            self.far = opaque_float(mi, b.far)
            self.max_order = int(b.max_order)
            # ballistic passes only: a second extinction grid whose transmittance along the
            # same rays is the AOV "second" (the two deterministic models in one traversal)
            self.second = None
            if "second_sigma_t_key" in props:
                g = np.ascontiguousarray(get_data(props["second_sigma_t_key"]), np.float32).ravel()
                if g.size != dr.width(self.med.sigma_t):
                    raise ValueError(f"second extinction grid has {g.size} voxels, the medium "
                                     f"{dr.width(self.med.sigma_t)}")
                if self.max_order != 0:
                    raise ValueError("a second extinction grid needs a ballistic pass (max_order 0)")
                self.second = mi.Float(g)
            pp = mi.Properties("size_phase")
            pp["data_key"] = props["medium_key"]
            self.phase = phase_class(mi)(pp)

        def _source_hit(self, x, d, active):
            """1 where the half-line x + t d (t > 0) meets the diffuser inside its emission
            cone, else 0."""
            den = dr.dot(d, self.axis)
            # within theta_e of the axis: the chord |d - axis|^2 <= 4 sin^2(theta_e / 2), not
            # den >= cos(theta_e) (1 in float32 below ~0.02 deg)
            ok = mi.Bool(active) & (den > 0) & (dr.squared_norm(d - self.axis) <= self.chord2_em)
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
            # (1 - cos theta uniform on [0, 1 - cos theta_L]; sin from it: 1 - cos t * cos t
            # cancelled to 0 in float32 below ~0.02 deg, a pinhole)
            u = sampler.next_2d(active)
            omc = u.x * self.omc_lens
            cos_t = 1.0 - omc
            sin_t = dr.safe_sqrt(omc * (2.0 - omc))
            s_phi, c_phi = dr.sincos(2.0 * dr.pi * u.y)
            d = mi.Frame3f(d0).to_world(mi.Vector3f(sin_t * c_phi, sin_t * s_phi, cos_t))
            o = P - d * self.far
            # ballistic part (exact)
            p0 = med.to_voxel(o)
            dv = med.dir_to_voxel(d)
            lo, hi = med.box_interval(p0, dv)
            lo = dr.maximum(lo, 0.0)
            crosses = mi.Bool(active) & (lo < hi)
            hit_src = self._source_hit(o, d, active)
            if self.second is not None:
                tau, tau2 = med.optical_depth(p0, dv, lo, hi, crosses, self.second)
                tau2 = dr.select(crosses, tau2, 0.0)
            else:
                tau = med.optical_depth(p0, dv, lo, hi, crosses)
            tau = dr.select(crosses, tau, 0.0)
            T = dr.exp(-tau)
            L = T * hit_src
            if self.max_order == 0:  # ballistic only (the deterministic passes): no walk
                aovs = [] if self.second is None else [dr.exp(-tau2) * hit_src]
                return mi.Spectrum(dr.select(dr.isfinite(L), L, 0.0)), mi.Bool(active), aovs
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
            return ["second"] if self.second is not None else []

        def to_string(self):
            return f"DBIIntegrator[max_order={self.max_order}]"

    return DBIIntegrator
