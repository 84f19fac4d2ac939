"""The paper's shortcut, eq. (12), and its incoherent-count variant.

One file: it is one model (the paper's eq. (12)): its parameters, its parameter sweep and its
report entries belong with the equation.

``eq12`` (relative image): per parcel ``I = sqrt(gamma * P(D) * (n^2/2 + n))``; P(D) is the
single-droplet Mie scattering at the camera's scattering angle (see :class:`Eq12Params.phase`),
gamma the sheltering factor from the depth rank of parcels sharing the same image x, y (a
pixel bin), after removing isolated parcels (KD-tree neighbour count). All parcels (the paper
projects the whole EnSight cloud, no sheet) unless ``sheet_only=True``.
``eq12_n`` (relative image, diagnostic): the same with ``I = gamma P n`` (incoherent count
scaling), every other choice kept.

The neighbour searches (isolated-parcel filter, depth rank per image bin) live in
:mod:`mitsuspray.models.neighbours`. The model is eqs. (10)-(12) of the paper ([Wang] in
:mod:`mitsuspray`, where it is cited in full); the Mie quantities follow Bohren & Huffman [1]_.
This module also holds what the validation report says about the two: whether the case
supports the paper's claim, which count scaling fits better, and eq. 12's sensitivity to its
free parameters (``eq12_sensitivity.csv``).

References
----------
.. [1] C. F. Bohren and D. R. Huffman, *Absorption and Scattering of Light by Small
       Particles*, Wiley, New York, 1983.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from mitsuspray import analysis as _analysis
from mitsuspray._text import num as _num
from mitsuspray._text import pct as _pct
from mitsuspray.models import registry as _registry
from mitsuspray.models.neighbours import isolated_parcel_mask, shelter_rank
from mitsuspray.models.projection import ShortcutError, camera_scattering_angle_rad, check_cloud, project_cloud, splat
from mitsuspray.models.registry import RELATIVE, ModelSpec, ReportTable, register
from mitsuspray.models.sets import DEFAULTS, FAST
from mitsuspray.optics import cache as _cache
from mitsuspray.optics import mie
from mitsuspray.optics.inputs import optics_inputs, table_code_version
from mitsuspray.parcels import ParcelCloud

__all__ = ["Eq12Params", "sheltering_factor", "mie_at_camera_angle", "optical_constants", "eq12_parcel_intensity",
           "eq12_image", "eq12_sensitivity", "EQ12_SWEEP"]


@dataclass(frozen=True)
class Eq12Params:
    """Free parameters of the paper's eq. (12), which the paper does not fix (defaults ours).

    Attributes
    ----------
    gamma_rule : {"geometric", "inverse"}, default "geometric"
        ``"geometric"``: ``gamma = gamma_step ** k``, ``k`` the number of parcels in front of
        this one in its shelter bin (0 for the front parcel, so gamma = 1 there);
        ``"inverse"``: ``gamma = 1 / (1 + k)``.
    gamma_step : float, default 0.9
        Per-parcel attenuation of the geometric rule, in (0, 1]; 1 turns sheltering off.
        [dimensionless]
    shelter_bin_px : float, default 1.0
        Side of the square image bins within which parcels count as sharing "approximate x
        and y values" (the paper's words). [px]
    filter_radius_m : float or None, default None
        Radius of the isolated-parcel filter (3-D); None: ``filter_radius_factor`` x the median
        nearest-neighbour distance of the snapshot's parcels, so "isolated" means sparse
        relative to the cloud itself (CFD parcel counts vary by orders of magnitude between
        codes and settings). [m]
    filter_radius_factor : float, default 3.0
        See ``filter_radius_m``. [dimensionless]
    filter_min_neighbours : int, default 2
        Parcels with fewer other parcels than this within the radius are removed (0 turns the
        filter off).
    phase : {"intensity", "normalised"}, default "intensity"
        What P(D) is. ``"intensity"``: the single-droplet scattered intensity at the camera's
        scattering angle, ``dC_sca/dOmega = C_sca p(theta)`` [m^2 sr^-1], the quantity of the
        paper's eq. (1) and Fig. 1 ("Mie-Scattering Intensity of Single Particle", which grows
        with D); ``"normalised"``: the phase function ``p(theta)`` itself [sr^-1], the literal
        words "phase function" (it does not grow with D).
    sheet_only : bool, default False
        Keep only parcels the light sheet illuminates (the paper keeps all).
    scaling : {"coherent", "incoherent"}, default "coherent"
        ``"coherent"`` (as published): ``I = sqrt(gamma P (n^2/2 + n))``; ``"incoherent"`` (a
        diagnostic variant with every other choice kept): ``I = gamma P n``, the count scaling
        of droplets that scatter incoherently (intensities, not amplitudes, add).
    kernel : {"bilinear", "pixel"}, default "bilinear"
        Splatting kernel.
    n_table : int, default 4096
        Diameters in the log-spaced P(D) table (interpolated per parcel).

    Notes
    -----
    In a uniform (Poisson) cloud the mean count within 3 median spacings is
    ``27 ln 2 = 18.7``, so the default filter (3 x, >= 2 neighbours) removes essentially nothing
    there (``e^-18.7 (1 + 18.7) ~ 1e-7``); it removes parcels whose local density is roughly ten
    times below the cloud's typical one -- the stragglers of the dilute edge and tip.
    """

    gamma_rule: str = "geometric"
    gamma_step: float = 0.9
    shelter_bin_px: float = 1.0
    filter_radius_m: float | None = None
    filter_radius_factor: float = 3.0
    filter_min_neighbours: int = 2
    phase: str = "intensity"
    sheet_only: bool = False
    scaling: str = "coherent"
    kernel: str = "bilinear"
    n_table: int = 4096

    def __post_init__(self) -> None:
        if self.gamma_rule not in ("geometric", "inverse"):
            raise ShortcutError(f"gamma_rule must be 'geometric' or 'inverse', got {self.gamma_rule!r}")
        if not (0.0 < self.gamma_step <= 1.0):
            raise ShortcutError(f"gamma_step must be in (0, 1], got {self.gamma_step}")
        if not (self.shelter_bin_px > 0):
            raise ShortcutError(f"shelter_bin_px must be > 0, got {self.shelter_bin_px}")
        if self.filter_radius_m is not None and not (self.filter_radius_m > 0):
            raise ShortcutError(f"filter_radius_m must be > 0 m or None, got {self.filter_radius_m}")
        if not (self.filter_radius_factor > 0):
            raise ShortcutError(f"filter_radius_factor must be > 0, got {self.filter_radius_factor}")
        if self.filter_min_neighbours < 0:
            raise ShortcutError(f"filter_min_neighbours must be >= 0, got {self.filter_min_neighbours}")
        if self.phase not in ("intensity", "normalised"):
            raise ShortcutError(f"phase must be 'intensity' or 'normalised', got {self.phase!r}")
        if self.scaling not in ("coherent", "incoherent"):
            raise ShortcutError(f"scaling must be 'coherent' or 'incoherent', got {self.scaling!r}")
        if self.n_table < 16:
            raise ShortcutError(f"n_table must be >= 16, got {self.n_table}")



def sheltering_factor(rank: np.ndarray, rule: str = "geometric", step: float = 0.9) -> np.ndarray:
    """Sheltering factor ``gamma`` of the paper's eq. (12) from the depth rank.

    Parameters
    ----------
    rank : array_like
        Number of parcels in front of each parcel in its image bin
        (:func:`mitsuspray.models.neighbours.shelter_rank`).
    rule : {"geometric", "inverse"}, default "geometric"
        ``step**k`` or ``1 / (1 + k)``.
    step : float, default 0.9
        Per-parcel attenuation of the geometric rule. [dimensionless]

    Returns
    -------
    numpy.ndarray
        ``gamma`` in (0, 1], shape of ``rank``. [dimensionless]
    """
    k = np.asarray(rank, dtype=np.float64)
    if rule == "geometric":
        return np.power(step, k)
    if rule == "inverse":
        return 1.0 / (1.0 + k)
    raise ShortcutError(f"gamma rule must be 'geometric' or 'inverse', got {rule!r}")


def _mie_table(m: complex, wavelength_m: float, n_medium: float, mu: float, polarization,
               d_min: float, d_max: float, n_table: int, phase: str):
    """The table in the optics cache (namespace ``eq12-mie``: in memory, then on disk)."""
    d = np.geomspace(d_min, d_max, n_table)

    def compute():
        x = mie.size_parameter(d, wavelength_m, n_medium)
        p = np.asarray(mie.phase_function(m, x, np.array([mu]), polarization=polarization))[:, 0]
        if phase == "intensity":
            _, c_sca = mie.cross_sections(m, d, wavelength_m, n_medium)
            p = p * np.asarray(c_sca)
        return {"p": p}

    a = _cache.cached_arrays("eq12-mie", {"m": m, "wavelength_m": wavelength_m, "n_medium": n_medium, "mu": mu,
                                          "polarization": polarization, "d_min": d_min, "d_max": d_max,
                                          "n": n_table, "phase": phase, "code": table_code_version()}, compute)
    return d, a["p"]


def _check_table(key, a) -> str | None:
    p = np.asarray(a["p"])
    if p.shape != (int(key["n"]),):
        return f"table of shape {p.shape}, expected ({int(key['n'])},)"
    if not np.isfinite(p).all() or (p < 0).any():
        return "negative or non-finite phase values"
    return None


_cache.register_check("eq12-mie", _check_table)


def mie_at_camera_angle(diameter_m: np.ndarray, optics: dict, phase: str = "intensity",
                        n_table: int = 4096) -> np.ndarray:
    """P(D) per parcel from a log-spaced Mie table at the camera angle.

    Parameters
    ----------
    diameter_m : numpy.ndarray
        Droplet diameters. [m]
    optics : dict
        ``m``, ``wavelength_m`` [m], ``n_medium``, ``scattering_angle_rad`` [rad],
        ``polarization`` (None or angle to the scattering plane, [rad]); see
        :func:`optical_constants`.
    phase : {"intensity", "normalised"}, default "intensity"
        ``C_sca p(theta)`` [m^2 sr^-1] or ``p(theta)`` [sr^-1].
    n_table : int, default 4096
        Diameters in the table.

    Returns
    -------
    numpy.ndarray
        P(D), shape of ``diameter_m``, log-log interpolated; unit per ``phase``.

    Notes
    -----
    The table spans the cloud's diameters rounded out to a quarter-decade grid so repeated
    snapshots reuse it; ripple structure finer than the table spacing
    (``d ln D = ln(range) / n_table``) is smoothed.
    """
    d = np.asarray(diameter_m, dtype=np.float64)
    if d.size == 0:
        return np.zeros(0)
    lo = 10 ** (np.floor(np.log10(d.min()) * 4) / 4)  # quarter-decade grid: tables reused
    hi = 10 ** (np.ceil(np.log10(d.max()) * 4) / 4)
    pol = optics.get("polarization")
    pol = None if pol is None else float(pol)
    dt, pt = _mie_table(complex(optics["m"]), float(optics["wavelength_m"]), float(optics["n_medium"]),
                        float(np.cos(optics["scattering_angle_rad"])), pol, float(lo), float(hi),
                        int(n_table), phase)
    return np.exp(np.interp(np.log(d), np.log(dt), np.log(np.maximum(pt, 1e-300))))


def optical_constants(geometry, **override) -> dict:
    """Optical constants for the shortcut models.

    Parameters
    ----------
    geometry : mitsuspray.scene.SceneGeometry
        The placed scene (camera, sheet, optics of the scene).
    **override
        ``m``, ``wavelength_m`` [m], ``n_medium``, ``polarization`` [rad],
        ``scattering_angle_rad`` [rad]; given values win over the scene's.

    Returns
    -------
    dict
        ``m`` (relative index of the fuel in the ambient, :mod:`mitsuspray.optics.materials`),
        ``wavelength_m`` [m], ``n_medium``, ``polarization`` [rad or None],
        ``scattering_angle_rad`` [rad].
    """
    out = {}
    spec = getattr(geometry, "scene", None)
    if spec is not None:  # the one optics adapter, as every optics table reads a scene
        out["m"], out["wavelength_m"], out["n_medium"] = optics_inputs(spec)
        out["polarization"] = spec.sheet.polarization_angle_rad
    out["scattering_angle_rad"] = camera_scattering_angle_rad(geometry)
    out.update({k: v for k, v in override.items() if v is not None})
    out.setdefault("n_medium", 1.0)
    out.setdefault("polarization", None)
    missing = [k for k in ("m", "wavelength_m") if k not in out]
    if missing:
        raise ShortcutError(f"optical constants {missing} unknown: pass them (e.g. m=1.39, wavelength_m=650e-9) "
                            "or a geometry placed from a scene")
    return out


def _in_sheet(geometry, points: np.ndarray) -> np.ndarray:
    return np.asarray(geometry.sheet_irradiance(points), dtype=np.float64) > 0.0


def eq12_parcel_intensity(cloud: ParcelCloud, geometry, params: Eq12Params = Eq12Params(), *,
                          phase_of_diameter=None, **optics) -> dict:
    """Per-parcel pieces of the paper's eq. (12) over the kept parcels.

    Parameters
    ----------
    cloud : ParcelCloud
        The snapshot (positions [m], diameters [m], droplet counts).
    geometry : mitsuspray.scene.SceneGeometry
        The placed scene (camera, sheet, optics of the scene).
    params : Eq12Params, default Eq12Params()
        The free parameters.
    phase_of_diameter : callable, optional
        ``D [m] -> P(D)`` replacing the Mie table (tests, other optics).
    **optics
        Overrides of the scene's optics (:func:`optical_constants`).

    Returns
    -------
    dict
        ``keep`` (bool over all parcels: survived the filter [and the sheet]),
        ``filter_radius_m`` [m], ``row``, ``col`` [px], ``depth`` [m], ``P`` (P(D), unit per
        ``params.phase``), ``coherent`` (``n^2/2 + n``), ``rank`` (parcels in front),
        ``gamma``, ``intensity`` = ``sqrt(gamma P (n^2/2 + n))`` [relative].

    Notes
    -----
    Eqs. (11)-(12) of the paper: ``I^2 = I_0 (n + C(n, 2)) = I_0 (n^2/2 + n)`` for the
    ``n`` droplets of a parcel, and ``I^2 ∝ gamma P(D) (n^2/2 + n)``.
    """
    check_cloud(cloud, "eq12")
    n_all = len(cloud)
    keep = np.ones(n_all, dtype=bool)
    if params.sheet_only and n_all:
        keep &= _in_sheet(geometry, cloud.position)
    radius = params.filter_radius_m
    if params.filter_min_neighbours > 0 and keep.any():
        idx = np.flatnonzero(keep)
        iso, radius = isolated_parcel_mask(cloud.position[idx], radius, params.filter_min_neighbours,
                                           params.filter_radius_factor, return_radius=True)
        keep[idx[iso]] = False
    pos = cloud.position[keep]
    d = cloud.diameter[keep]
    n = cloud.count[keep]
    r, c, z = project_cloud(geometry, pos) if len(pos) else (np.zeros(0),) * 3
    if phase_of_diameter is None:
        P = mie_at_camera_angle(d, optical_constants(geometry, **optics), params.phase, params.n_table)
    else:
        P = np.asarray(phase_of_diameter(d), dtype=np.float64)
    coherent = 0.5 * n * n + n  # eq. (11): n + C(n, 2) = n^2/2 + n (as published)
    rank = shelter_rank(r, c, z, params.shelter_bin_px)
    gamma = sheltering_factor(rank, params.gamma_rule, params.gamma_step)
    if params.scaling == "coherent":
        intensity = np.sqrt(gamma * P * coherent)  # eq. (12): I^2 ∝ gamma P(D) (n^2/2 + n)
    else:
        intensity = gamma * P * n  # incoherent droplets: intensity ∝ n
    return {"keep": keep, "filter_radius_m": radius, "row": r, "col": c, "depth": z, "P": P, "coherent": coherent,
            "rank": rank, "gamma": gamma, "intensity": intensity}


def eq12_image(cloud: ParcelCloud, geometry, params: Eq12Params | None = None, *,
               phase_of_diameter=None, **kw) -> np.ndarray:
    """The paper's eq. (12) image: per pixel, the sum of the kept parcels' intensities.

    Parameters
    ----------
    cloud : ParcelCloud
        The snapshot (positions [m], diameters [m], droplet counts).
    geometry : mitsuspray.scene.SceneGeometry
        The placed scene (camera, sheet, optics of the scene).
    params : Eq12Params, optional
        The free parameters (default ``Eq12Params()``).
    phase_of_diameter : callable, optional
        ``D [m] -> P(D)`` replacing the Mie table.
    **kw
        Keywords that name :class:`Eq12Params` fields override ``params``; the rest (``m``,
        ``wavelength_m``, ``n_medium``, ``polarization``, ``scattering_angle_rad``) override
        the scene's optics.

    Returns
    -------
    numpy.ndarray
        (rows, cols) image in relative units (eq. (12) is a proportionality).

    Notes
    -----
    Each kept parcel contributes ``sqrt(gamma P(D) (n^2/2 + n))``
    (:func:`eq12_parcel_intensity`). Intensities of different parcels in one pixel add: the
    paper considers superposition only inside a parcel, not between parcels (its section
    "Mie-scattering Based Particle Light Intensity Analysis").
    """
    params = params or Eq12Params()
    fields = set(Eq12Params.__dataclass_fields__)
    pkw = {k: kw.pop(k) for k in list(kw) if k in fields}
    if pkw:
        params = replace(params, **pkw)
    shape = tuple(geometry.image_shape)
    if len(cloud) == 0:
        return np.zeros(shape)
    parts = eq12_parcel_intensity(cloud, geometry, params, phase_of_diameter=phase_of_diameter, **kw)
    return splat(parts["row"], parts["col"], parts["intensity"], shape, params.kernel)


# ------------------------------------------------------------------ the validation report
#: eq. 12's free parameters and the values ``validate``'s sensitivity study tries, one at a time.
EQ12_SWEEP = {"gamma_step": (1.0, 0.95, 0.9, 0.7, 0.5), "filter_min_neighbours": (0, 2, 5),
              "filter_radius_factor": (1.0, 2.0, 3.0, 5.0)}


def eq12_sensitivity(cloud, geometry, ref_penetration_m: float, analysis_kw: dict, base=None) -> list[dict]:
    """Penetration of eq. 12 when one free parameter at a time moves off its default.

    Parameters
    ----------
    cloud : ParcelCloud
        The snapshot.
    geometry : mitsuspray.scene.SceneGeometry
        The placed scene.
    ref_penetration_m : float
        The converged render's penetration. [m]
    analysis_kw : dict
        The image analysis rule (:func:`mitsuspray.analysis.analyse_image` keywords).
    base : Eq12Params, optional
        The parameters moved off (default ``Eq12Params()``).

    Returns
    -------
    list of dict
        Rows: ``time_s``, ``parameter``, ``value``, ``default``, ``penetration_m`` [m],
        ``penetration_dev`` (against ``ref_penetration_m``).

    Notes
    -----
    The paper fixes neither the sheltering rule nor the filter; this shows how much the result
    depends on them (:data:`EQ12_SWEEP`).
    """
    base = base or Eq12Params()
    frame = _analysis.ImageFrame.from_geometry(geometry)
    out = []
    for name, values in EQ12_SWEEP.items():
        for v in values:
            prm = replace(base, **{name: v})
            img = eq12_image(cloud, geometry, prm)
            m = _analysis.analyse_image(img, frame, **analysis_kw)
            dev = (m.penetration_m - ref_penetration_m) / ref_penetration_m if ref_penetration_m else float("nan")
            out.append({"time_s": float(cloud.time), "parameter": name, "value": v,
                        "default": getattr(base, name) == v, "penetration_m": m.penetration_m,
                        "penetration_dev": dev})
    return out


def _sensitivity_rows(study) -> list[dict]:
    ref = study.reference_row
    if ref is None or not ref.get("boundary_found"):
        return []
    akw = dict(study.analysis_kw)
    akw.setdefault("smooth_px", _analysis.DEFAULT_SMOOTH_PX)  # run_snapshot's default
    return eq12_sensitivity(study.cloud, study.geometry, ref["penetration_m"], akw, study.options.get("eq12_params"))


def _sensitivity_section(rows, files, notes) -> list[str]:
    L = ["## Sensitivity of eq. 12 to its free parameters\n",
         "One parameter at a time off the default (`Eq12Params()`), mean over snapshots of the "
         "penetration deviation from the converged render (the paper fixes none of these):\n",
         "| parameter | value | mean dev. | mean abs dev. |", "|---|---:|---:|---:|"]
    for name, v in dict.fromkeys((r["parameter"], r["value"]) for r in rows):
        rs = [r for r in rows if r["parameter"] == name and r["value"] == v]
        dv = np.array([r["penetration_dev"] for r in rs], float)
        mark = " (default)" if rs[0]["default"] else ""
        L.append(f"| `{name}` | {v:g}{mark} | {_pct(np.nanmean(dv))} | {_pct(np.nanmean(np.abs(dv)))} |")
    L.append("")
    return L


def _paper_claim(summary, reference) -> list[str]:
    """Does eq. 12 match the render better than the raw-CFD penetration (the paper's claim)?"""
    e12 = summary.get("eq12")
    raw = next((m for m in summary if _registry.is_registered(m) and _registry.get(m).marks_images), None)
    if e12 is None or raw is None:
        return []
    r99 = summary[raw]
    if not (np.isfinite(r99["abs_dev_mean"]) and np.isfinite(e12["abs_dev_mean"])):
        return []
    verdict = "supports" if e12["abs_dev_mean"] < r99["abs_dev_mean"] else "does not support"
    return ["**The paper's claim** (eq. 12 matches the Mie image better than the raw-CFD 99 %-mass "
            f"penetration): against the render, `{raw}` deviates by {_pct(r99['abs_dev_mean'])} on "
            f"average (max {_pct(r99['abs_dev_max'])}, mean signed {_pct(r99['dev_mean'])}) and `eq12` by "
            f"{_pct(e12['abs_dev_mean'])} (max {_pct(e12['abs_dev_max'])}, signed {_pct(e12['dev_mean'])}): "
            f"this case {verdict} it."]


def _count_scaling(summary, reference) -> list[str]:
    """Which count scaling, the published coherent one or intensity proportional to n, fits better."""
    if "eq12" not in summary or "eq12_n" not in summary:
        return []
    a, b = summary["eq12"], summary["eq12_n"]
    by_img = "eq12_n" if (b["nrmse_mean"] < a["nrmse_mean"]) else "eq12"
    by_pen = "eq12_n" if (b["abs_dev_mean"] < a["abs_dev_mean"]) else "eq12"
    verdict = (f"both criteria favour `{by_img}`" if by_img == by_pen else
               f"the image error favours `{by_img}`, the penetration `{by_pen}`")
    return ["**Coherent vs incoherent count scaling:** with the paper's gamma, P(D) and filter kept, the "
            f"published sqrt(n^2/2 + n) (`eq12`: penetration {_pct(a['abs_dev_mean'])}, NRMSE "
            f"{_num(a['nrmse_mean'])}, SSIM {_num(a['ssim_mean'])}) versus intensity proportional to n "
            f"(`eq12_n`: {_pct(b['abs_dev_mean'])}, NRMSE {_num(b['nrmse_mean'])}, SSIM {_num(b['ssim_mean'])}): "
            f"{verdict}."]


def _share(scaling):
    def share(cloud, geometry, large, ctx) -> float:
        prm = replace(ctx.eq12_params or Eq12Params(), scaling=scaling)
        parts = eq12_parcel_intensity(cloud, geometry, prm)
        w = parts["intensity"]
        return float(w[large[parts["keep"]]].sum() / w.sum()) if w.sum() > 0 else float("nan")
    return share


def _run_eq12(cloud, geometry, ctx):
    return eq12_image(cloud, geometry, ctx.eq12_params), None


def _run_eq12_n(cloud, geometry, ctx):
    params = replace(ctx.eq12_params or Eq12Params(), scaling="incoherent")
    return eq12_image(cloud, geometry, params), None


register(ModelSpec(
    "eq12", _run_eq12, RELATIVE, "shortcut", "eq. 12 (paper)",
    "the paper's eq. 12, I = sqrt(gamma P(D) (n^2/2 + n)); gamma = gamma_step^k for k "
    "parcels in front in the same pixel (default step 0.9); P(D) = C_sca p(90 deg) from Mie",
    sets=DEFAULTS | FAST, color="tab:red", marker="o", order=30,
    parcels="all but isolated ones (default: fewer than 2 others within 3 median spacings)",
    findings=_paper_claim, signal_share=_share("coherent"),
    tables=(ReportTable("eq12_sensitivity.csv", _sensitivity_rows, _sensitivity_section, optional=True),)))
register(ModelSpec(
    "eq12_n", _run_eq12_n, RELATIVE, "shortcut", "eq. 12 with n scaling",
    "eq. 12 with I = gamma P(D) n (incoherent count scaling), all else equal",
    sets={"validate", "demo"}, color="tab:pink", marker="o", linestyle=":", order=110, parcels="as eq12",
    findings=_count_scaling, signal_share=_share("incoherent")))
