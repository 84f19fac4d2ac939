"""Uncertainties of a comparison: the bootstrap of the shots, a render's own noise from two
independent halves, and the model side of ``z`` by component."""

from __future__ import annotations

import math

import numpy as np

from mitsuspray import analysis as _analysis

__all__ = ["BOOTSTRAP_RESAMPLES", "bootstrap", "model_u", "NOISE_SEED_OFFSET", "half_counts", "split_noise"]


#: Bootstrap resamples of the shots for the uncertainty of the ensemble-average analysis.
BOOTSTRAP_RESAMPLES = 100


def bootstrap(sub: list, frame, threshold, ana: dict, n_boot: int = BOOTSTRAP_RESAMPLES,
               seed: int = 0) -> tuple[float, float]:
    """Standard deviation of the penetration (m) and cone angle (deg) of the ensemble average
    over bootstrap resamples of the shots (Efron & Tibshirani 1993): the statistical
    uncertainty of the analysed average, nonlinear threshold included.  NaN for one shot."""
    n = len(sub)
    if n < 2:
        return float("nan"), float("nan")
    stack = np.asarray(sub)  # the shot stack itself (no copy) or a list of shots
    flat = stack.reshape(n, -1)  # a view: the resample's mean is one weighted sum, not n copies
    rng = np.random.default_rng(seed)
    pen, cone = [], []
    for _ in range(int(n_boot)):
        idx = rng.integers(0, n, n)
        mean = (np.bincount(idx, minlength=n) / n) @ flat
        m = _analysis.analyse_image(mean.reshape(stack.shape[1:]), frame, threshold, **ana)
        pen.append(m.penetration_m)
        cone.append(m.cone_angle_deg)
    pen, cone = np.array(pen), np.array(cone)
    sd = lambda v: float(np.std(v[np.isfinite(v)], ddof=1)) if np.isfinite(v).sum() > 1 else float("nan")  # noqa: E731
    return sd(pen), sd(cone)


def model_u(res_p_m: float, res_c_deg: float, noise_p_m: float, noise_c_deg: float,
            cfd_p_m: float | None, cfd_c_deg: float | None) -> dict:
    """The model side of ``z``, by component, and their quadrature sums.

    Parameters
    ----------
    res_p_m, res_c_deg : resolution of the model's image on the measurement grid: one pixel as
        a rectangular distribution (GUM 4.3.7, as the measurement's), m and deg; 0 for a model
        without image.
    noise_p_m, noise_c_deg : the model's own noise on its penetration (m) and cone angle (deg):
        0 for a deterministic model, :func:`split_noise` for a sampled one, NaN when it could not
        be estimated (then left out of the sum, and the row says so).
    cfd_p_m, cfd_c_deg : the stated standard uncertainty of the CFD's penetration (m) and cone
        angle (deg), or None.

    Returns
    -------
    dict
        ``model_penetration_u_{res,noise,cfd}_m`` and ``model_cone_angle_u_{res,noise,cfd}_deg``
        (the components; NaN where not given or not estimated), ``model_penetration_u_m`` and
        ``model_cone_angle_u_deg`` (their quadrature sum over the finite ones).
    """
    nan = float("nan")
    parts_p = (res_p_m, noise_p_m, nan if cfd_p_m is None else cfd_p_m)
    parts_c = (res_c_deg, noise_c_deg, nan if cfd_c_deg is None else cfd_c_deg)
    q = lambda v: math.sqrt(sum(x * x for x in v if math.isfinite(x)))  # noqa: E731
    out = {f"model_penetration_u_{k}_m": float(v) for k, v in zip(("res", "noise", "cfd"), parts_p)}
    out.update({f"model_cone_angle_u_{k}_deg": float(v) for k, v in zip(("res", "noise", "cfd"), parts_c)})
    out.update(model_penetration_u_m=q(parts_p), model_cone_angle_u_deg=q(parts_c))
    return out


#: Seed of the second half of a sampled model's render: the stated seed plus this (mod 2^32),
#: far from the seed + 1 of the quick render, so the halves are independent of every other image.
NOISE_SEED_OFFSET = 1 << 31


def half_counts(n: int) -> tuple[int, int]:
    """Samples per pixel of the two halves a sampled model's render is split into."""
    return (int(n) + 1) // 2, int(n) // 2


def split_noise(x1: float, x2: float, n1: int, n2: int) -> float:
    """Standard uncertainty of a quantity read from the average of two independent renders of
    ``n1`` and ``n2`` samples per pixel, from its values ``x1``, ``x2`` on each.

    Parameters
    ----------
    x1, x2 : the quantity (penetration, cone angle) analysed on each half.
    n1, n2 : samples per pixel of each half.

    Returns
    -------
    float
        ``|x1 - x2| sqrt(n1 n2) / (n1 + n2)``: with a variance c / n per render of n samples,
        var(x1 - x2) = c (1/n1 + 1/n2) and the n1 + n2 sample average has c / (n1 + n2); for
        equal halves ``|x1 - x2| / 2``.  One degree of freedom (an estimate as uncertain as a
        single pair of renders allows); NaN when either value is not finite.
    """
    if not (math.isfinite(x1) and math.isfinite(x2)) or n1 < 1 or n2 < 1:
        return float("nan")
    return abs(x1 - x2) * math.sqrt(n1 * n2) / (n1 + n2)
