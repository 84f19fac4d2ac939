"""The settings of one render, checked once: :class:`RenderSettings` (side scatter) and
:class:`DBISettings` (back-lit extinction).

A scene's own values were checked when it was read (:mod:`mitsuspray.scene.parse`); the values
a caller gives instead of the scene's (a keyword of :func:`mitsuspray.engine.render_snapshot`,
a command-line option) are checked here, when the settings are built, before any optics or
voxels are: every error names the argument and the value. Inside the engine the settings are
plain typed data; nothing downstream checks them again or falls back to a default of its own.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import asdict, dataclass, field, fields, replace

from mitsuspray import scene as scene_mod
from mitsuspray._checks import MAX_SPP, ArgumentError, check_count, check_seed
from mitsuspray._files import plain_json
from mitsuspray._llvm import DEFAULT_VARIANT
from mitsuspray.engine.inputs import RenderError
from mitsuspray.engine.ms_field import AIM_MAX

__all__ = ["RenderSettings", "DBISettings", "RenderSettingsError", "SCENE_KEYS", "METHODS",
           "ESTIMATORS", "LENSES", "FORWARD_CHAINS", "MAX_PHOTONS", "FIELD_MAX_CONE_DEG"]


#: Most photons one light pass traces (``light_photons``, or what the per-sample and per-spp
#: counts give): 2^36, about a day at the photon pass's ~10^6 photons/s on 2 cores.
MAX_PHOTONS = 1 << 36

#: Widest forward cone of the field estimator, deg: inside it a droplet's scattering stays in the
#: camera ray, an approximation whose bias grows about as the cone cubed (orders >= 2: -1.6 % at
#: 20 deg against 10 deg, validation/results/field_cone.md; -65 % at 89 deg against the hybrid).
FIELD_MAX_CONE_DEG = 20.0


class RenderSettingsError(RenderError, ArgumentError):
    """A render setting outside its allowed range (names the argument and the value)."""


#: Integrators of :attr:`RenderSettings.method`.
METHODS = ("sheet", "volpath")
#: Estimators of orders >= 2 (:attr:`RenderSettings.estimator`).
ESTIMATORS = ("field", "hybrid", "camera")
#: Camera lenses (:attr:`RenderSettings.lens`).
LENSES = ("pinhole", "thin")
#: Values of :attr:`RenderSettings.forward_chain`.
FORWARD_CHAINS = (2, 3, 4, "auto")

#: The scene key (dotted, as in the TOML file) each scene-backed field comes from; the fields
#: not listed (resolution, passes, light_photons, single_scattering, variant,
#: integrator_extra) are the caller's only (their defaults mean "as the scene / automatic").
SCENE_KEYS = {
    "method": "integrator.method", "spp": "integrator.spp", "seed": "integrator.seed",
    "max_scattering_order": "integrator.max_scattering_order",
    "roulette_order": "integrator.roulette_order",
    "sheet_lobe_fraction": "integrator.sheet_lobe_fraction",
    "estimator": "integrator.estimator",
    "light_photons_per_sample": "integrator.light_photons_per_sample",
    "forward_cone_deg": "integrator.forward_cone_deg",
    "forward_chain": "integrator.forward_chain",
    "field_photons_per_spp": "integrator.field_photons_per_spp",
    "field_band_deg": "integrator.field_band_deg",
    "field_aim": "integrator.field_aim",
    "field_aim_deg": "integrator.field_aim_deg",
    "lens": "camera.lens",
}


#: A scene of every default (:class:`mitsuspray.scene.SceneSpec`): the class defaults of the
#: scene-backed fields are its values, not a copy of them.
_SCENE = scene_mod.SceneSpec()


def _err(arg: str, what: str, value) -> RenderSettingsError:
    return RenderSettingsError(f"{arg} must be {what}, got {value!r}")


def _count(value, arg: str, minimum: int = 1, maximum: int | None = None) -> int:
    want = f"an integer >= {minimum}" + (f" and <= {maximum}" if maximum is not None else "")
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise _err(arg, want, value)
    try:
        return check_count(value, arg, minimum, maximum)
    except (TypeError, ValueError, OverflowError):
        raise _err(arg, want, value) from None


def _seed(value) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise _err("seed", "an integer in [0, 2**32)", value)
    try:
        return check_seed(value, "seed")
    except (TypeError, ValueError, OverflowError):
        raise _err("seed", "an integer in [0, 2**32)", value) from None


def _number(value, arg: str, what: str, ok) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise _err(arg, what, value)
    v = float(value)
    if not (math.isfinite(v) and ok(v)):
        raise _err(arg, what, value)
    return v


def _choice(value, arg: str, choices) -> str:
    if not isinstance(value, str) or value not in choices:
        raise _err(arg, "one of " + ", ".join(repr(c) for c in choices), value)
    return value


@dataclass(frozen=True)
class RenderSettings:
    """Every knob of a side-scatter render (:func:`mitsuspray.engine.render_snapshot`), checked.

    Build it with :meth:`from_scene` (the scene's values, some replaced); the constructor checks
    every value too (a :class:`RenderSettingsError` names the field). The constructor's
    defaults of the scene-backed fields are those of a scene without the keys
    (:class:`mitsuspray.scene.IntegratorSpec`, :class:`mitsuspray.scene.CameraSpec`).

    Attributes
    ----------
    method : ``"sheet"`` (the sheet-sampling integrator) or ``"volpath"`` (stock Mitsuba, the
        reference; pinhole camera only). Scene: ``[integrator] method``.
    spp : samples per pixel, >= 1. Scene: ``[integrator] spp``.
    seed : random seed, 0 <= seed < 2**32; pass ``i`` uses
        :func:`mitsuspray._checks.pass_seed` (seed, i). Scene: ``[integrator] seed``.
    max_scattering_order : most scattering events per path, >= 1 (1 = single scattering).
        Scene: ``[integrator] max_scattering_order``.
    roulette_order : scattering order from which Russian roulette starts, >= 1.
        Scene: ``[integrator] roulette_order``.
    sheet_lobe_fraction : share of the one-sample MIS mixture that samples toward the sheet's
        source, in [0, 1) [dimensionless]. Scene: ``[integrator] sheet_lobe_fraction``.
    estimator : how orders >= 2 are estimated: ``"field"`` (a field over the voxels imaged
        deterministically, :mod:`mitsuspray.engine.ms_field`), ``"hybrid"`` (mostly by light
        tracing from the sheet, :func:`mitsuspray.engine.plugins.light_tracer.light_trace`) or
        ``"camera"`` (all by the camera-side walk); only the sheet method with orders >= 2
        uses it. Scene: ``[integrator] estimator``.
    light_photons_per_sample : photons the hybrid traces per camera sample, > 0
        [photons / (pixel sample)]. Scene: ``[integrator] light_photons_per_sample``.
    forward_cone_deg : half angle of the forward cone that splits the hybrid's paths (and the
        field's camera-ray share), in (0, 90) [deg]; a render whose field pass runs (estimator
        ``"field"``, method ``"sheet"``, orders > 1) takes at most :data:`FIELD_MAX_CONE_DEG`.
        Scene: ``[integrator] forward_cone_deg``.
    forward_chain : 2, 3, 4 or ``"auto"`` (forward scatterings the hybrid leaves to the camera
        walk). Scene: ``[integrator] forward_chain``.
    field_photons_per_spp : photons the field estimator traces per spp, >= 1 [photons].
        Scene: ``[integrator] field_photons_per_spp``.
    field_band_deg : width of the field estimator's angular bands, in [0.05, 10] [deg].
        Scene: ``[integrator] field_band_deg``.
    field_aim : probability, in [0, 0.5], that the field's photon pass draws a scattering's
        direction toward the camera instead of from the phase function (weight-corrected).
        Scene: ``[integrator] field_aim``.
    field_aim_deg : outer angle of the aimed directions about the direction toward the camera,
        in (0, 180] [deg], above ``forward_cone_deg`` where ``field_aim`` > 0.
        Scene: ``[integrator] field_aim_deg``.
    lens : ``"pinhole"`` or ``"thin"``. Scene: ``[camera] lens``.
    resolution : (rows, cols) pixels, each >= 1; None: the scene's camera resolution. The pixel
        size is the field of view's width / cols and the image starts at the field's top-left
        corner, so rows / cols other than the camera's aspect ratio crop the field of view at
        the bottom (fewer rows) or extend it beyond (more).
    passes : render passes the spp are split into, >= 1 (at most spp are used); None: about
        8 spp per pass with a progress bar, one pass otherwise.
    light_photons : photons the hybrid or field estimator traces in all, in [1, 2^36]; None: from
        ``light_photons_per_sample`` (hybrid) or ``field_photons_per_spp`` (field).
    single_scattering : include order 1 (False: orders >= 2 only, for studies).
    variant : Mitsuba variant.
    integrator_extra : further sheet-integrator properties (studies and benchmarks, e.g. the
        earlier estimator: ``{"walk_lobe_lit_only": False}``), a copy.
    """

    method: str = _SCENE.integrator.method
    spp: int = _SCENE.integrator.spp
    seed: int = _SCENE.integrator.seed
    max_scattering_order: int = _SCENE.integrator.max_scattering_order
    roulette_order: int = _SCENE.integrator.roulette_order
    sheet_lobe_fraction: float = _SCENE.integrator.sheet_lobe_fraction
    estimator: str = _SCENE.integrator.estimator
    light_photons_per_sample: float = _SCENE.integrator.light_photons_per_sample
    forward_cone_deg: float = _SCENE.integrator.forward_cone_deg
    forward_chain: int | str = _SCENE.integrator.forward_chain
    field_photons_per_spp: int = _SCENE.integrator.field_photons_per_spp
    field_band_deg: float = _SCENE.integrator.field_band_deg
    field_aim: float = _SCENE.integrator.field_aim
    field_aim_deg: float = _SCENE.integrator.field_aim_deg
    lens: str = _SCENE.camera.lens
    resolution: tuple[int, int] | None = None
    passes: int | None = None
    light_photons: int | None = None
    single_scattering: bool = True
    variant: str = DEFAULT_VARIANT
    integrator_extra: dict = field(default_factory=dict)

    def __post_init__(self):
        put = lambda name, value: object.__setattr__(self, name, value)  # noqa: E731  (frozen)
        put("method", _choice(self.method, "method", METHODS))
        put("spp", _count(self.spp, "spp", maximum=MAX_SPP))
        put("seed", _seed(self.seed))
        put("max_scattering_order", _count(self.max_scattering_order, "max_scattering_order"))
        put("roulette_order", _count(self.roulette_order, "roulette_order"))
        put("sheet_lobe_fraction", _number(self.sheet_lobe_fraction, "sheet_lobe_fraction",
                                           "a number in [0, 1)", lambda v: 0.0 <= v < 1.0))
        put("estimator", _choice(self.estimator, "estimator", ESTIMATORS))
        put("light_photons_per_sample", _number(self.light_photons_per_sample,
                                                "light_photons_per_sample", "a number > 0",
                                                lambda v: v > 0))
        put("forward_cone_deg", _number(self.forward_cone_deg, "forward_cone_deg",
                                        "an angle in (0, 90) deg", lambda v: 0 < v < 90))
        chain = self.forward_chain
        if isinstance(chain, bool) or chain not in FORWARD_CHAINS:
            raise _err("forward_chain", "2, 3, 4 or 'auto'", chain)
        put("forward_chain", chain if chain == "auto" else int(chain))
        put("field_photons_per_spp", _count(self.field_photons_per_spp, "field_photons_per_spp", maximum=MAX_SPP))
        put("field_band_deg", _number(self.field_band_deg, "field_band_deg",
                                      "an angle in [0.05, 10] deg", lambda v: 0.05 <= v <= 10))
        put("field_aim", _number(self.field_aim, "field_aim", f"a probability in [0, {AIM_MAX:g}]",
                                 lambda v: 0.0 <= v <= AIM_MAX))
        put("field_aim_deg", _number(self.field_aim_deg, "field_aim_deg", "an angle in (0, 180] deg",
                                     lambda v: 0 < v <= 180))
        put("lens", _choice(self.lens, "lens", LENSES))
        if self.resolution is not None:
            res = self.resolution
            if isinstance(res, (str, bytes)) or not hasattr(res, "__len__") or len(res) != 2:
                raise _err("resolution", "(rows, cols), two integers >= 1", res)
            try:
                put("resolution", (_count(res[0], "resolution"), _count(res[1], "resolution")))
            except RenderSettingsError:
                raise _err("resolution", "(rows, cols), two integers >= 1", res) from None
        if self.passes is not None:
            put("passes", _count(self.passes, "passes"))
        if self.light_photons is not None:
            put("light_photons", _count(self.light_photons, "light_photons", maximum=MAX_PHOTONS))
        if not isinstance(self.single_scattering, bool):
            raise _err("single_scattering", "True or False", self.single_scattering)
        if not isinstance(self.variant, str) or not self.variant:
            raise _err("variant", "a Mitsuba variant name", self.variant)
        extra = {} if self.integrator_extra is None else self.integrator_extra
        if not isinstance(extra, dict) or not all(isinstance(k, str) for k in extra):
            raise _err("integrator_extra", "a dict of integrator properties", self.integrator_extra)
        put("integrator_extra", dict(extra))

    @classmethod
    def from_scene(cls, scene=None, **overrides) -> RenderSettings:
        """The settings of ``scene`` (a SceneSpec, a scene TOML path or None: the paper's), with
        ``overrides`` (field names, :class:`RenderSettings`) in place of its values; an override
        of None keeps the scene's value. An unknown name or a bad value is a
        :class:`RenderSettingsError` naming it."""
        sc = scene_mod.as_scene(scene)
        isp, cam = sc.integrator, sc.camera
        base = {name: getattr(isp, key.split(".")[1]) for name, key in SCENE_KEYS.items()
                if key.startswith("integrator.")}
        base["lens"] = cam.lens
        return cls(**base)._replaced(overrides)

    def with_overrides(self, **overrides) -> RenderSettings:
        """These settings with some fields replaced (None: kept), checked like the constructor."""
        return self._replaced(overrides)

    def _replaced(self, overrides: dict) -> RenderSettings:
        names = {f.name for f in fields(self)}
        unknown = sorted(k for k in overrides if k not in names)
        if unknown:
            raise RenderSettingsError(f"unknown render setting(s) {', '.join(unknown)}; "
                                      f"known: {', '.join(sorted(names))}")
        given = {k: v for k, v in overrides.items() if v is not None}
        return replace(self, **given) if given else self

    def scene_overrides(self, scene) -> dict:
        """``{scene key: value}`` of the scene-backed fields whose value differs from
        ``scene``'s (what these settings change of the scene)."""
        own = RenderSettings.from_scene(scene)
        return {key: getattr(self, name) for name, key in SCENE_KEYS.items()
                if getattr(self, name) != getattr(own, name)}

    def to_dict(self) -> dict:
        """JSON-friendly dict of every field."""
        d = asdict(self)
        d["resolution"] = None if self.resolution is None else list(self.resolution)
        return plain_json(d)


@dataclass(frozen=True)
class DBISettings:
    """The settings of a DBI render (:func:`mitsuspray.engine.dbi.render_dbi`), checked.

    Attributes
    ----------
    spp : camera paths per pixel, >= 1.
    seed : random seed, 0 <= seed < 2**32.
    spp_from : where ``spp`` came from: ``"backlight.spp"`` (the scene's), ``"integrator.spp"``
        (the scene's, ``[backlight] spp`` not given) or ``"argument"`` (the caller's
        ``spp``, in place of the scene's).
    seed_from : ``"integrator.seed"`` or ``"argument"``.
    """

    spp: int
    seed: int = 0
    spp_from: str = "argument"
    seed_from: str = "argument"

    def __post_init__(self):
        object.__setattr__(self, "spp", _count(self.spp, "spp", maximum=MAX_SPP))
        object.__setattr__(self, "seed", _seed(self.seed))

    @classmethod
    def from_scene(cls, scene, spp=None, seed=None) -> DBISettings:
        """The DBI settings of ``scene`` (a SceneSpec with ``[backlight]``): ``spp`` (default
        ``[backlight] spp``, else ``[integrator] spp``) and ``seed`` (default ``[integrator]
        seed``); a ``spp`` or ``seed`` given replaces the scene's, checked here."""
        bl = scene.backlight
        if spp is not None:
            spp_from = "argument"
        elif bl is not None and bl.spp is not None:
            spp, spp_from = bl.spp, "backlight.spp"
        else:
            spp, spp_from = scene.integrator.spp, "integrator.spp"
        seed_from = "argument" if seed is not None else "integrator.seed"
        return cls(spp=spp, seed=scene.integrator.seed if seed is None else seed,
                   spp_from=spp_from, seed_from=seed_from)

    def to_dict(self) -> dict:
        """JSON-friendly dict of every field."""
        return asdict(self)
