"""Lorenz-Mie scattering of a homogeneous sphere (Python API over the native core).

One file: the Python API of the native core, one function per Mie quantity, with the argument
checks and conventions they share.

Conventions (Bohren & Huffman [1]_, ch. 4):

* relative refractive index ``m = n + i k`` with ``k >= 0`` for an absorbing sphere (time
  dependence ``exp(-i omega t)``); a negative ``k`` is rejected, never conjugated;
* size parameter ``x = pi d n_medium / lambda`` (``lambda`` the vacuum wavelength);
* amplitude functions ``S1`` (perpendicular), ``S2`` (parallel to the scattering plane)
  normalised so that ``Q_ext = 4 / x**2 * Re S1(0)``;
* ``mu = cos(theta)``, theta the scattering angle (0 = forward).

The native core (``mitsuspray._mie``, C++17) computes ``x + 8.5 x^(1/3) + 6`` terms (longer
than Wiscombe's rule ``x + 4.05 x^(1/3) + 2`` [2]_, which leaves |a_N| ~ 1e-7 at x = 1000,
visible in Q_back and backward S at the 1e-10 level) and drops trailing terms below 1e-20 of
the largest; logarithmic derivatives by downward recurrence from a Lentz continued-fraction
start, carried as ``E_n = D_n - (n+1)/z`` so that ``m D_n(mx) - D_n(x)`` does not cancel for
``x << 1``; ``psi_n`` as a product of ratios (accurate for ``x << 1``); for ``|m - 1| < 0.1``
a recurrence for the differences ``m E_n(mx) - E_n(x)`` themselves (no cancellation as
``m -> 1``); ``a_n = N/(N + iC)`` so that ``Re a_n = |a_n|^2`` to round-off for real ``m``;
extended precision (long double) for the real-argument functions when ``x > 2000``.  It is
vectorised over sizes x angles, multi-threaded (``MITSUSPRAY_NUM_THREADS`` or all cores) and
releases the GIL.  Cosines that come in exact pairs ``+mu, -mu`` share one ``pi_n, tau_n``
recurrence; :func:`symmetric_mu_grid` builds such a grid.

Accuracy is measured against an independent 50-digit mpmath series
(``validation/mie_reference.py``, stored in ``tests/data/mie_reference.json``); the table of
largest relative errors per size decade and refractive index is
``validation/results/mie_accuracy.md``.
Supported ranges: ``1e-6 <= x <= 1e5``, ``Re m >= 1e-12``, ``0 <= Im m``, ``|m| <= 1000``.

The paper's eqs. (1)-(8) ([Wang] in :mod:`mitsuspray`) state the same theory; its eqs.
(5)-(8) contain typos, so the textbook form of [1]_ is implemented.

References
----------
.. [1] C. F. Bohren and D. R. Huffman, *Absorption and Scattering of Light by Small
       Particles*, Wiley, New York, 1983, ch. 4.
.. [2] W. J. Wiscombe, "Improved Mie scattering algorithms", *Applied Optics* 19(9),
       1505-1509, 1980.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

try:
    from mitsuspray import _mie
except ImportError as exc:  # pragma: no cover - only without a build
    raise ImportError(
        "mitsuspray._mie (the native Mie core) is not built: run `pip install -e .` or "
        "`bash scripts/build_inplace.sh` in the repository"
    ) from exc

__all__ = [
    "X_MIN",
    "X_MAX",
    "MieEfficiencies",
    "ScatteringTable",
    "efficiencies",
    "amplitudes",
    "phase_function",
    "scattering_table",
    "size_parameter",
    "cross_sections",
    "droplet_report",
    "symmetric_mu_grid",
    "n_terms",
]

#: smallest and largest size parameter accepted (the tested range)
X_MIN: float = float(_mie.X_MIN)
X_MAX: float = float(_mie.X_MAX)
#: largest |m| accepted
ABS_M_MAX: float = float(_mie.ABS_M_MAX)


# ----------------------------------------------------------------------------- checks

#: Smallest real part of m the core takes: far below any material's (metals in the visible
#: reach ~0.03); at ~1e-160 and below the recurrences' products underflow to NaN.
RE_M_MIN = 1e-12

def _check_m_array(m, name: str = "m") -> np.ndarray:
    try:
        arr = np.asarray(m, dtype=np.complex128)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number or array of numbers (m = n + ik), got {m!r}") from None
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} (refractive index) must be finite, got NaN or inf")
    if np.any(arr.imag < 0):
        k = float(arr.imag.min())
        raise ValueError(
            f"{name}: imaginary part k must be >= 0 (m = n + ik, k >= 0 absorbing); got k = {k:g}. "
            "mitsuspray does not conjugate negative k silently."
        )
    if np.any(arr.real < RE_M_MIN):  # ~1e-160 and below gave NaN silently (products underflow)
        raise ValueError(f"{name}: real part n must be >= {RE_M_MIN:g}, got {float(arr.real.min()):g}")
    if np.any(np.abs(arr) > ABS_M_MAX):
        raise ValueError(f"{name}: |m| must be <= {ABS_M_MAX:g}, got {float(np.abs(arr).max()):g}")
    return arr


def _check_m_scalar(m, name: str = "m") -> complex:
    arr = _check_m_array(m, name)
    if arr.ndim != 0 and arr.size != 1:
        raise ValueError(f"{name} must be a scalar here (one material), got shape {arr.shape}")
    return complex(arr.reshape(()))


def _check_x(x, name: str = "x") -> np.ndarray:
    try:
        arr = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{name} (size parameter) must be real numbers, got {x!r}") from None
    if np.iscomplexobj(np.asarray(x)):
        raise ValueError(f"{name} (size parameter) must be real")
    if np.any(np.isnan(arr)):
        raise ValueError(f"{name} (size parameter) contains NaN")
    if np.any(arr <= 0):
        raise ValueError(f"{name} (size parameter) must be > 0, got {float(arr.min()):g}")
    if np.any(arr < X_MIN):
        raise ValueError(f"{name} (size parameter) must be >= {X_MIN:g}, got {float(arr.min()):g}")
    if np.any(arr > X_MAX):
        raise ValueError(
            f"{name} (size parameter) must be <= {X_MAX:g} (supported range), got {float(arr.max()):g}"
        )
    return arr


def _check_mu(mu, name: str = "mu") -> np.ndarray:
    arr = np.atleast_1d(np.asarray(mu, dtype=np.float64))
    if arr.ndim != 1:
        raise ValueError(f"{name} (cos of scattering angle) must be 1-D, got shape {arr.shape}")
    if np.any(np.isnan(arr)):
        raise ValueError(f"{name} (cos of scattering angle) contains NaN")
    if np.any(np.abs(arr) > 1.0):
        raise ValueError(f"{name} (cos of scattering angle) must satisfy -1 <= mu <= 1, got "
                         f"[{float(arr.min()):g}, {float(arr.max()):g}]")
    return np.ascontiguousarray(arr)


def _check_x_1d(x) -> np.ndarray:
    arr = _check_x(np.atleast_1d(x))
    if arr.ndim != 1:
        raise ValueError(f"x (size parameter) must be 1-D here, got shape {arr.shape}")
    return np.ascontiguousarray(arr)


def _positive(value, name: str, unit: str) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if np.any(~np.isfinite(arr)) or np.any(arr <= 0):
        raise ValueError(f"{name} must be finite and > 0 ({unit}), got {value!r}")
    return arr


# ------------------------------------------------------------------------- results
@dataclass(frozen=True)
class MieEfficiencies:
    """Efficiency factors and asymmetry parameter of spheres.

    Arrays of the broadcast shape of ``m`` and ``x`` (0-d for scalars).

    Attributes
    ----------
    qext : numpy.ndarray
        Extinction efficiency ``C_ext / (pi d^2 / 4)``. [dimensionless]
    qsca : numpy.ndarray
        Scattering efficiency. [dimensionless]
    qback : numpy.ndarray
        Backscattering efficiency,
        ``Q_b = |sum_n (2n+1)(-1)^n (a_n - b_n)|^2 / x^2`` (Bohren & Huffman [1]_).
        [dimensionless]
    g : numpy.ndarray
        Asymmetry parameter ``<cos theta>``. [dimensionless]

    References
    ----------
    .. [1] C. F. Bohren and D. R. Huffman, *Absorption and Scattering of Light by Small
           Particles*, Wiley, New York, 1983, ch. 4.
    """

    qext: np.ndarray
    qsca: np.ndarray
    qback: np.ndarray
    g: np.ndarray

    @property
    def qabs(self) -> np.ndarray:
        """Absorption efficiency ``qext - qsca``."""
        return self.qext - self.qsca


@dataclass(frozen=True)
class ScatteringTable:
    """Amplitudes and efficiencies of one material over sizes and cosines.

    Attributes
    ----------
    m : complex
        Relative refractive index ``n + ik``. [dimensionless]
    x : numpy.ndarray
        Size parameters, shape (K,). [dimensionless]
    mu : numpy.ndarray
        Cosines of the scattering angle, shape (M,). [dimensionless]
    s1, s2 : numpy.ndarray
        Complex amplitude functions ``S1`` (perpendicular) and ``S2`` (parallel), shape
        (K, M), Bohren & Huffman normalisation. [dimensionless]
    qext, qsca, qback, g : numpy.ndarray
        Efficiencies and asymmetry parameter, shape (K,). [dimensionless]
    """

    m: complex
    x: np.ndarray
    mu: np.ndarray
    s1: np.ndarray
    s2: np.ndarray
    qext: np.ndarray
    qsca: np.ndarray
    qback: np.ndarray
    g: np.ndarray

    def phase_function(self, polarization: float | None = None) -> np.ndarray:
        """Phase function (K, M) in 1/sr, see :func:`phase_function`."""
        return _phase_from(self.s1, self.s2, self.x, self.qsca, polarization)


# ------------------------------------------------------------------------------ API
def n_terms(x: float) -> int:
    """Number of series terms computed for size parameter ``x``.

    Parameters
    ----------
    x : float
        Size parameter ``pi d n_medium / lambda``. [dimensionless]

    Returns
    -------
    int
        ``x + 8.5 x^(1/3) + 6`` rounded, before trailing terms below 1e-20 of the largest are
        dropped.
    """
    return int(_mie.n_terms(float(_check_x(x))))


def _amplitude_coefficients(m, x: float, nmax: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Lorenz-Mie coefficients ``(a_n, b_n)``, ``n = 1..nmax`` (default Wiscombe's length).
    Internal helper for tests and diagnostics."""
    mm = _check_m_scalar(m)
    xx = float(_check_x(x))
    return _mie.coefficients(mm, xx, int(nmax or 0))


def _threads(threads) -> int:
    """``threads`` for the native core: None (its default, 0) or an integer >= 1."""
    if threads is None:
        return 0
    if isinstance(threads, bool) or not isinstance(threads, (int, np.integer)) or threads < 1:
        raise ValueError(f"threads must be an integer >= 1 (or None: all cores), got {threads!r}")
    return int(threads)


def efficiencies(m, x, *, threads: int | None = None) -> MieEfficiencies:
    """Mie efficiencies of homogeneous spheres.

    Parameters
    ----------
    m : complex or array_like
        Relative refractive index ``n + ik`` (``k >= 0``), broadcast against ``x``.
        [dimensionless]
    x : float or array_like
        Size parameter ``pi d n_medium / lambda`` in ``[X_MIN, X_MAX]``. [dimensionless]
    threads : int, optional
        Worker threads (default: ``MITSUSPRAY_NUM_THREADS`` or all cores).

    Returns
    -------
    MieEfficiencies
        ``qext``, ``qsca``, ``qback``, ``g`` as arrays of the broadcast shape (0-d for
        scalars). [dimensionless]

    Notes
    -----
    ``Q_ext = 2/x^2 sum_n (2n+1) Re(a_n + b_n)`` and
    ``Q_sca = 2/x^2 sum_n (2n+1) (|a_n|^2 + |b_n|^2)`` (Bohren & Huffman [1]_, ch. 4).

    References
    ----------
    .. [1] C. F. Bohren and D. R. Huffman, *Absorption and Scattering of Light by Small
           Particles*, Wiley, New York, 1983, ch. 4.
    """
    mm = _check_m_array(m)
    xx = _check_x(x)
    try:
        mb, xb = np.broadcast_arrays(mm, xx)
    except ValueError:
        raise ValueError(f"m and x shapes do not broadcast: m {mm.shape}, x {xx.shape}") from None
    shape = xb.shape
    qe, qs, qb, g = _mie.efficiencies(
        np.ascontiguousarray(mb.ravel()), np.ascontiguousarray(xb.ravel()), _threads(threads)
    )
    return MieEfficiencies(qe.reshape(shape), qs.reshape(shape), qb.reshape(shape), g.reshape(shape))


def scattering_table(m, x, mu, *, threads: int | None = None) -> ScatteringTable:
    """Amplitudes and efficiencies of one material in a single native call.

    Parameters
    ----------
    m : complex
        Relative refractive index ``n + ik`` of the one material (``k >= 0``). [dimensionless]
    x : array_like
        Size parameters, 1-D (a scalar counts as one size). [dimensionless]
    mu : array_like
        Cosines of the scattering angle, 1-D, in [-1, 1]. [dimensionless]
    threads : int, optional
        Worker threads (default: ``MITSUSPRAY_NUM_THREADS`` or all cores).

    Returns
    -------
    ScatteringTable
        ``s1``, ``s2`` of shape ``(len(x), len(mu))`` and the efficiencies of shape
        ``(len(x),)``. [dimensionless]
    """
    mm = _check_m_scalar(m)
    xx = _check_x_1d(x)
    uu = _check_mu(mu)
    s1, s2, qe, qs, qb, g = _mie.amplitudes(mm, xx, uu, _threads(threads))
    return ScatteringTable(mm, xx, uu, s1, s2, qe, qs, qb, g)


def amplitudes(m, x, mu, *, threads: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Amplitude functions ``S1`` and ``S2`` of a sphere.

    Parameters
    ----------
    m : complex
        Relative refractive index ``n + ik`` (``k >= 0``). [dimensionless]
    x : array_like
        Size parameters, 1-D (a scalar counts as one size). [dimensionless]
    mu : array_like
        Cosines of the scattering angle, 1-D, in [-1, 1]. [dimensionless]
    threads : int, optional
        Worker threads (default: ``MITSUSPRAY_NUM_THREADS`` or all cores).

    Returns
    -------
    s1 : numpy.ndarray
        ``S1``, complex, shape ``(len(x), len(mu))``. [dimensionless]
    s2 : numpy.ndarray
        ``S2``, complex, shape ``(len(x), len(mu))``. [dimensionless]

    Notes
    -----
    Bohren & Huffman [1]_ normalisation: ``Q_ext = 4/x^2 Re S1(mu=1)``; the scattered
    irradiance at distance ``r`` for unit incident irradiance is ``|S|^2 / (k^2 r^2)``, ``k``
    the wavenumber in the medium.

    References
    ----------
    .. [1] C. F. Bohren and D. R. Huffman, *Absorption and Scattering of Light by Small
           Particles*, Wiley, New York, 1983, ch. 4.
    """
    t = scattering_table(m, x, mu, threads=threads)
    return t.s1, t.s2


def _phase_from(s1, s2, x, qsca, polarization) -> np.ndarray:
    if np.any(np.asarray(qsca) <= 0):
        raise ValueError("phase function undefined: Q_sca = 0 (index-matched sphere, m = 1)")
    i1 = np.abs(s1) ** 2
    i2 = np.abs(s2) ** 2
    norm = np.pi * (np.asarray(x) ** 2 * np.asarray(qsca))[:, None]  # = k^2 C_sca
    if polarization is None:
        return 0.5 * (i1 + i2) / norm
    phi = float(polarization)
    if not math.isfinite(phi):
        raise ValueError(f"polarization (angle to the scattering plane, rad) must be finite, got {polarization!r}")
    # eq. (2) of the paper: I = |S1|^2 sin^2(phi) + |S2|^2 cos^2(phi)
    return (i1 * math.sin(phi) ** 2 + i2 * math.cos(phi) ** 2) / norm


def phase_function(m, x, mu, polarization: float | None = None, *, threads: int | None = None) -> np.ndarray:
    """Phase function ``p(mu)`` of a sphere, normalised to one over the sphere.

    Parameters
    ----------
    m : complex
        Relative refractive index ``n + ik`` (``k >= 0``). [dimensionless]
    x : array_like
        Size parameters, 1-D. [dimensionless]
    mu : array_like
        Cosines of the scattering angle, 1-D, in [-1, 1]. [dimensionless]
    polarization : float, optional
        ``None`` (default): unpolarised incident light. Otherwise the angle ``phi`` between the
        incident electric field and the scattering plane. [rad]
    threads : int, optional
        Worker threads (default: ``MITSUSPRAY_NUM_THREADS`` or all cores).

    Returns
    -------
    numpy.ndarray
        ``p``, shape ``(len(x), len(mu))``; ``integral p dOmega = 1`` over 4 pi sr. [sr^-1]

    Notes
    -----
    Unpolarised: ``p = (|S1|^2 + |S2|^2) / (2 pi x^2 Q_sca)``.

    Polarised at ``phi`` to the scattering plane (eq. (2) of the paper, [Wang] in
    :mod:`mitsuspray`): ``p = (|S1|^2 sin^2 phi + |S2|^2 cos^2 phi) / (pi x^2 Q_sca)``, i.e.
    ``(dC_sca/dOmega) / C_sca`` for that polarisation; its average over ``phi`` is the
    unpolarised phase function. ``phi = 0``: parallel (``|S2|^2``), ``phi = pi/2``:
    perpendicular (``|S1|^2``).
    """
    t = scattering_table(m, x, mu, threads=threads)
    return t.phase_function(polarization)


def symmetric_mu_grid(n: int) -> np.ndarray:
    """Cosines uniformly spaced on [-1, 1], symmetric to the last bit.

    Parameters
    ----------
    n : int
        Number of cosines, ``>= 2``.

    Returns
    -------
    numpy.ndarray
        ``mu`` of shape (n,) with ``mu[i] == -mu[n-1-i]`` exactly, so the native core evaluates
        each ``+mu/-mu`` pair with one recurrence. [dimensionless]
    """
    n = int(n)
    if n < 2:
        raise ValueError(f"n (number of cosines) must be >= 2, got {n}")
    mu = np.linspace(-1.0, 1.0, n)
    return 0.5 * (mu - mu[::-1])


def size_parameter(diameter_m, wavelength_m, n_medium=1.0) -> np.ndarray | float:
    """Size parameter of a sphere.

    Parameters
    ----------
    diameter_m : float or array_like
        Sphere diameter ``d``. [m]
    wavelength_m : float or array_like
        Vacuum wavelength ``lambda``. [m]
    n_medium : float or array_like, default 1.0
        Refractive index of the surrounding medium. [dimensionless]

    Returns
    -------
    float or numpy.ndarray
        ``x = pi d n_medium / lambda`` (float for scalar input). [dimensionless]
    """
    d = _positive(diameter_m, "diameter_m", "m")
    lam = _positive(wavelength_m, "wavelength_m", "m")
    nm = _positive(n_medium, "n_medium", "refractive index of the medium")
    x = np.pi * d * nm / lam
    return float(x) if np.ndim(x) == 0 else x


def cross_sections(m, diameter_m, wavelength_m, n_medium=1.0):
    """Extinction and scattering cross sections of spheres.

    Parameters
    ----------
    m : complex or array_like
        Relative refractive index ``n + ik`` (``k >= 0``). [dimensionless]
    diameter_m : float or array_like
        Sphere diameter ``d``. [m]
    wavelength_m : float or array_like
        Vacuum wavelength. [m]
    n_medium : float or array_like, default 1.0
        Refractive index of the surrounding medium. [dimensionless]

    Returns
    -------
    c_ext : float or numpy.ndarray
        Extinction cross section ``Q_ext pi d^2 / 4`` (float for scalar input). [m^2]
    c_sca : float or numpy.ndarray
        Scattering cross section ``Q_sca pi d^2 / 4`` (float for scalar input). [m^2]
    """
    d = _positive(diameter_m, "diameter_m", "m")
    x = size_parameter(d, wavelength_m, n_medium)
    e = efficiencies(m, x)
    area = np.pi * d**2 / 4.0
    c_ext, c_sca = e.qext * area, e.qsca * area
    if np.ndim(c_ext) == 0:
        return float(c_ext), float(c_sca)
    return c_ext, c_sca


def droplet_report(m, wavelength_m, diameter_m, n_medium=1.0, angles_deg=None) -> dict:
    """Everything about one droplet, JSON-serialisable (used by ``mitsuspray mie``).

    Parameters
    ----------
    m : complex
        Relative refractive index ``n + ik`` (``k >= 0``). [dimensionless]
    wavelength_m : float
        Vacuum wavelength. [m]
    diameter_m : float
        Droplet diameter. [m]
    n_medium : float, default 1.0
        Refractive index of the surrounding medium. [dimensionless]
    angles_deg : array_like, optional
        Scattering angles in [0, 180] at which to report the amplitudes. [degree]

    Returns
    -------
    dict
        ``m_real``, ``m_imag``, ``wavelength_m`` [m], ``diameter_m`` [m], ``n_medium``, ``x``,
        ``n_terms``, ``qext``, ``qsca``, ``qabs``, ``qback``, ``g`` [dimensionless],
        ``c_ext_m2``, ``c_sca_m2`` [m^2]; with ``angles_deg`` also ``angles_deg`` [degree],
        ``S1_sq``, ``S2_sq`` (``|S1|^2, |S2|^2``, Bohren & Huffman normalisation,
        [dimensionless]) and ``phase_per_sr`` (unpolarised phase function, [sr^-1]).
    """
    mm = _check_m_scalar(m)
    d = float(_positive(diameter_m, "diameter_m", "m"))
    lam = float(_positive(wavelength_m, "wavelength_m", "m"))
    nmed = float(_positive(n_medium, "n_medium", "refractive index of the medium"))
    x = size_parameter(d, lam, nmed)
    if not (X_MIN <= x <= X_MAX):
        raise ValueError(
            f"size parameter x = pi d n_medium / lambda = {x:g} (diameter_m={d:g}, "
            f"wavelength_m={lam:g}, n_medium={nmed:g}) is outside the supported range "
            f"[{X_MIN:g}, {X_MAX:g}]"
        )
    report = {
        "m_real": mm.real,
        "m_imag": mm.imag,
        "wavelength_m": lam,
        "diameter_m": d,
        "n_medium": nmed,
        "x": float(x),
        "n_terms": int(_mie.series_length(mm, x)),
    }
    if angles_deg is None:
        e = efficiencies(mm, x)
        qe, qs, qb, g = float(e.qext), float(e.qsca), float(e.qback), float(e.g)
    else:
        ang = np.atleast_1d(np.asarray(angles_deg, dtype=np.float64))
        if ang.ndim != 1 or np.any(~np.isfinite(ang)) or np.any(ang < 0) or np.any(ang > 180):
            raise ValueError(f"angles_deg must be finite scattering angles in [0, 180] deg, got {angles_deg!r}")
        t = scattering_table(mm, [x], np.cos(np.radians(ang)))
        qe, qs, qb, g = float(t.qext[0]), float(t.qsca[0]), float(t.qback[0]), float(t.g[0])
    area = math.pi * d * d / 4.0
    report.update(
        qext=qe, qsca=qs, qabs=qe - qs, qback=qb, g=g, c_ext_m2=qe * area, c_sca_m2=qs * area
    )
    if angles_deg is not None:
        report["angles_deg"] = [float(a) for a in ang]
        report["S1_sq"] = [float(v) for v in np.abs(t.s1[0]) ** 2]
        report["S2_sq"] = [float(v) for v in np.abs(t.s2[0]) ** 2]
        report["phase_per_sr"] = [float(v) for v in t.phase_function()[0]]
    return report
