"""General-geometry photon random walk through a :class:`MediumData` (Dr.Jit, vectorised).

Photons start at given world points and directions, fly by exact free-flight sampling
through the voxel traversal (:meth:`JitMedium.free_flight`, the sampler the sheet
integrator's higher orders use), scatter with the size-resolved tabulated phase function
(the ``size_phase`` plugin: class k with probability sigma_s_k / sigma_s, then the exact
inverse of its piecewise-linear CDF), and are tallied where they leave the grid box:
which face, after how many scatterings, with what weight and direction.

Absorption is either *weighted* (the photon carries weight w, multiplied by the local
albedo sigma_s / sigma_t at each collision; the absorbed part w (1 - albedo) is tallied)
or *analog* (the photon survives a collision with probability albedo and otherwise ends
there, weight 1). Both are unbiased estimators of the same transport; weighting has the
lower variance, analog is the independent second estimator.

This is a light-transport engine without a camera or a sheet: reflectance and
transmittance of slabs, energy balance, order-resolved escape. It shares the free flight,
the phase sampling and the grid data with the renderer, so checks of it against published
benchmarks check those parts of the renderer.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mitsuspray._llvm import drjit as dr, import_mitsuba
from mitsuspray.engine.plugins._data import MediumData
from mitsuspray.engine.plugins.size_phase import phase_for

__all__ = ["WalkResult", "random_walk", "ABSORBED", "UNFINISHED", "MISSED", "FACE_NAMES"]

#: ``WalkResult.face`` codes beyond the six box faces 0..5 (``2 axis + side``).
ABSORBED = 6  #: analog mode: the photon was absorbed at a collision
UNFINISHED = 7  #: the photon would have scattered more than ``max_order`` times
MISSED = 8  #: the photon started outside the grid box and never entered it

FACE_NAMES = ("axis0-", "axis0+", "axis1-", "axis1+", "axis2-", "axis2+")


@dataclass(eq=False)
class WalkResult:
    """Fate of every photon of one :func:`random_walk` (NumPy arrays, one entry per photon).

    face : (N,) int, the box face it left through (``2 a + s``: a the grid axis, s = 1 for the
        face at index n_a, 0 for the face at 0) or ABSORBED / UNFINISHED / MISSED.
    order : (N,) int, scatterings before it left (0 = unscattered); for UNFINISHED photons
        ``max_order``.
    weight : (N,) float, weight it left with (weighted mode: product of the albedos and phase
        weights; analog: 1, or 0 if ABSORBED); for UNFINISHED photons the weight still in flight.
    absorbed : (N,) float, weight absorbed on the way (weighted mode; analog: 1 if ABSORBED).
    position : (N, 3) world point of its last collision (its start if it never collided).
    direction : (N, 3) unit world direction it left with.
    max_order, mode : as passed to :func:`random_walk`.
    """

    face: np.ndarray
    order: np.ndarray
    weight: np.ndarray
    absorbed: np.ndarray
    position: np.ndarray
    direction: np.ndarray
    max_order: int
    mode: str

    @property
    def n(self) -> int:
        return int(self.face.size)

    def per_photon(self, faces, orders=None) -> np.ndarray:
        """Per-photon weight leaving through ``faces`` (int or iterable of face codes) with a
        scattering order in ``orders`` (None = all; an int, or an iterable of ints)."""
        sel = np.isin(self.face, np.atleast_1d(faces))
        if orders is not None:
            sel &= np.isin(self.order, np.atleast_1d(orders))
        return np.where(sel, self.weight, 0.0)

    def fraction(self, faces, orders=None) -> tuple[float, float]:
        """(mean, standard error) of the weight per incident photon leaving through ``faces``
        with scattering order in ``orders`` (see :meth:`per_photon`)."""
        x = self.per_photon(faces, orders)
        return float(x.mean()), float(x.std(ddof=1) / np.sqrt(x.size))

    def by_order(self, faces) -> np.ndarray:
        """(max_order + 1,) weight per incident photon leaving through ``faces`` by order."""
        sel = np.isin(self.face, np.atleast_1d(faces))
        return np.bincount(self.order[sel], weights=self.weight[sel],
                           minlength=self.max_order + 1)[: self.max_order + 1] / self.n

    def absorbed_fraction(self) -> tuple[float, float]:
        """(mean, standard error) of the absorbed weight per incident photon."""
        x = self.absorbed
        return float(x.mean()), float(x.std(ddof=1) / np.sqrt(x.size))


def random_walk(medium: MediumData, origins, directions, *, mode: str = "weight",
                max_order: int = 1000, seed: int = 0,
                variant: str = "llvm_ad_mono") -> WalkResult:
    """Trace photons through ``medium`` until each leaves the grid box (or is absorbed).

    Parameters
    ----------
    medium : the voxel medium (sigma_t, sigma_s_k in 1/length, the size classes' phase
        tables on a uniform mu grid), in its own length unit.
    origins : (N, 3) or (3,) world start points (same length unit as the medium); a start
        outside the box flies to the box first (photons that miss it are MISSED).
    directions : (N, 3) or (3,) world directions (normalised here).
    mode : "weight" (albedo weighting) or "analog" (absorption by survival probability).
    max_order : scatterings followed per photon (>= 1); a photon about to scatter once more
        ends UNFINISHED with the weight it still carries.
    seed : seed of Mitsuba's ``independent`` sampler.
    variant : Mitsuba variant.

    Returns
    -------
    WalkResult
    """
    if mode not in ("weight", "analog"):
        raise ValueError(f"random_walk mode must be 'weight' or 'analog', got {mode!r}")
    if int(max_order) < 1:
        raise ValueError(f"random_walk max_order must be >= 1, got {max_order}")
    o_np = np.atleast_2d(np.asarray(origins, float))
    d_np = np.atleast_2d(np.asarray(directions, float))
    n = max(len(o_np), len(d_np))
    o_np = np.broadcast_to(o_np, (n, 3))
    d_np = np.broadcast_to(d_np, (n, 3))
    norm = np.linalg.norm(d_np, axis=1, keepdims=True)
    if not (np.isfinite(o_np).all() and np.isfinite(d_np).all()) or np.any(norm == 0):
        raise ValueError("random_walk origins/directions must be finite and directions non-zero")
    d_np = d_np / norm

    mi = import_mitsuba(variant)

    phase = phase_for(mi, medium)
    med = phase.med  # one Dr.Jit copy of the grids

    sampler = mi.load_dict({"type": "independent"})
    sampler.seed(int(seed), n)
    ctx = mi.PhaseFunctionContext(sampler)
    col = lambda a, T: T(*[np.ascontiguousarray(a[:, i], np.float32) for i in range(3)])  # noqa: E731
    x = col(o_np, mi.Point3f)
    d = col(d_np, mi.Vector3f)
    analog = mode == "analog"
    max_order = int(max_order)

    # photons whose line misses the box (or points away from it) are MISSED at once
    lo, hi = med.box_interval(med.to_voxel(x), med.dir_to_voxel(d))
    enters = dr.maximum(lo, 0.0) < hi
    face = dr.select(enters, mi.UInt32(UNFINISHED), mi.UInt32(MISSED))

    def cond(sampler, x, d, w, absorbed, order, face, alive):
        return alive

    def body(sampler, x, d, w, absorbed, order, face, alive):
        hit, xn = med.free_flight(x, d, sampler.next_1d(alive), alive)
        leaves = alive & ~hit
        face = dr.select(leaves, med.exit_face(x, d), face)
        alive = alive & hit
        x = dr.select(alive, xn, x)
        stop = alive & (order >= max_order)  # one scattering too many: UNFINISHED, weight w
        alive = alive & ~stop
        alb = med.albedo(x, alive)
        if analog:
            dies = alive & (sampler.next_1d(alive) >= alb)
            face = dr.select(dies, mi.UInt32(ABSORBED), face)
            absorbed = dr.select(dies, w, absorbed)
            w = dr.select(dies, 0.0, w)
            alive = alive & ~dies
        else:
            absorbed = dr.select(alive, absorbed + w * (1.0 - alb), absorbed)
            w = dr.select(alive, w * alb, w)
        mei = dr.zeros(mi.MediumInteraction3f)
        mei.p = x
        mei.wi = -d
        mei.sh_frame = mi.Frame3f(-d)
        wo, pw, _ = phase.sample(ctx, mei, sampler.next_1d(alive), sampler.next_2d(alive), alive)
        w = dr.select(alive, w * pw.x, w)
        d = dr.select(alive, wo, d)
        order = dr.select(alive, order + 1, order)
        return sampler, mi.Point3f(x), mi.Vector3f(d), w, absorbed, order, face, alive

    state = (sampler, x, d, mi.Float(1.0), mi.Float(0.0), mi.UInt32(0), face, mi.Bool(enters))
    out = dr.while_loop(state, cond, body,
                        labels=("sampler", "x", "d", "w", "absorbed", "order", "face", "alive"))
    _, x, d, w, absorbed, order, face, _ = out
    dr.eval(x, d, w, absorbed, order, face)
    face_np = np.array(face, dtype=np.int64)
    w_np = np.array(w, dtype=np.float64)
    w_np[face_np == MISSED] = 1.0
    return WalkResult(face=face_np, order=np.array(order, dtype=np.int64), weight=w_np,
                      absorbed=np.array(absorbed, dtype=np.float64),
                      position=np.stack([np.array(v, float) for v in (x.x, x.y, x.z)], axis=1),
                      direction=np.stack([np.array(v, float) for v in (d.x, d.y, d.z)], axis=1),
                      max_order=max_order, mode=mode)
