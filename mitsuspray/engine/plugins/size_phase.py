"""``size_phase``: size-resolved tabulated Mie phase function (Mitsuba plugin).

At an interaction point x the phase function is the mixture of the size classes present,
weighted by their scattering coefficients::

    p(x, mu) = sum_k sigma_s_k(x) p_k(mu) / sum_k sigma_s_k(x)

with each p_k tabulated on a uniform grid of mu = cos(theta) over [-1, 1] (physics
convention: mu = +1 forward) and linearly interpolated (the same layout as Mitsuba's
``tabphase``). Sampling picks class k with probability sigma_s_k/sigma_s (``sample1``),
then inverts the piecewise-linear CDF of p_k exactly (``sample2.x``); the azimuth is
uniform. The returned pdf is that of the whole mixture, so weight = value / pdf is 1
whenever each table integrates to 1 over 4 pi sr.
"""

from __future__ import annotations

from mitsuspray.engine.plugins._data import get_data, register_data, release_data
from mitsuspray.engine.plugins._jit import JitMedium
from mitsuspray.engine.plugins._variant import per_variant
from mitsuspray._llvm import drjit as dr

__all__ = ["phase_class", "phase_for"]


@per_variant
def phase_class(mi):
    class SizePhase(mi.PhaseFunction):
        def __init__(self, props):
            super().__init__(props)
            self.key = props["data_key"]
            self.med = JitMedium(mi, get_data(self.key))
            self.m_flags = mi.PhaseFunctionFlags.Anisotropic

        def class_weights(self, p, active):
            med = self.med
            flat, inside = med.flat_index(med.to_voxel(p), active)
            w = [dr.gather(mi.Float, med.sigma_s_k, k * med._n_vox + flat, inside) for k in range(med.K)]
            total = mi.Float(0.0)
            for wk in w:
                total += wk
            empty = total <= 0
            w = [dr.select(empty, 1.0 if k == 0 else 0.0, wk) for k, wk in enumerate(w)]
            total = dr.select(empty, 1.0, total)
            return w, total

        def value_pdf(self, w, total, mu):
            rows = self.med.phase_rows(mu)
            val = mi.Float(0.0)
            pdf = mi.Float(0.0)
            for k in range(self.med.K):
                val += w[k] * rows[k]
                pdf += w[k] * rows[k] * self.med.inv_norm_k[k]
            return val / total, pdf / total

        def sample(self, ctx, mei, sample1, sample2, active=True):
            med = self.med
            w, total = self.class_weights(mei.p, active)
            # class choice by cumulative weights
            target = sample1 * total
            k_sel = mi.UInt32(0)
            acc = mi.Float(0.0)
            for k in range(med.K - 1):
                acc += w[k]
                k_sel += mi.UInt32(dr.select(target >= acc, 1, 0))
            k_sel = dr.minimum(k_sel, med.K - 1)
            mu = med.sample_mu(k_sel, sample2.x, active)
            sin_t = dr.safe_sqrt(1.0 - mu * mu)
            s_phi, c_phi = dr.sincos(2.0 * dr.pi * sample2.y)
            local = mi.Vector3f(sin_t * c_phi, sin_t * s_phi, mu)
            wo = mi.Frame3f(-mei.wi).to_world(local)
            val, pdf = self.value_pdf(w, total, mu)
            weight = dr.select(pdf > 0, val / dr.select(pdf > 0, pdf, 1.0), 0.0)
            return wo, mi.Spectrum(weight), pdf

        def eval_pdf(self, ctx, mei, wo, active=True):
            w, total = self.class_weights(mei.p, active)
            mu = dr.dot(wo, -mei.wi)
            val, pdf = self.value_pdf(w, total, mu)
            return mi.Spectrum(val), pdf

        def traverse(self, callback):
            pass

        def parameters_changed(self, keys):
            pass

        def to_string(self):
            return f"SizePhase[K={self.med.K}, M={self.med.M}]"

    return SizePhase


def phase_for(mi, medium):
    """A ``size_phase`` plugin instance of ``medium`` (a MediumData) outside a Mitsuba scene;
    its ``med`` attribute is the medium's Dr.Jit copy (:class:`JitMedium`)."""

    key = register_data(medium)
    try:
        props = mi.Properties("size_phase")
        props["data_key"] = key
        return phase_class(mi)(props)
    finally:
        release_data(key)
