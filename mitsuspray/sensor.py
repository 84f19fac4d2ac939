"""Camera sensor model: image radiance -> expected counts -> noisy camera frames.

A render (or the ``incoherent`` model) gives radiance, W m^-2 sr^-1, for the scene's sheet
irradiance.  A camera records counts.  This module makes the two the same kind of object:

1. **Light on the pixel.**  A pixel sees the object-plane area ``A = pixel_size_m**2`` (the
   scene camera's pixel) through the lens aperture, solid angle ``Omega`` seen from the sheet,
   with lens transmission ``T``.  Energy per pixel per exposure
   ``Q = L * A * Omega * T * t_eff`` (J), with ``L`` the radiance scaled from the scene's sheet
   irradiance to the sensor section's light source, and ``t_eff`` the exposure (CW sheet) or
   pulse energy / sheet irradiance (pulsed sheet).  ``Omega = pi D^2 / (4 d^2)`` from
   ``camera.aperture_diameter_mm`` and ``camera.distance_mm``; from ``camera.f_number`` N it is
   ``pi M^2 / (4 N^2 (1 + M)^2)`` with the camera's lens magnification ``M``
   (``camera.magnification``, or ``focal_length_mm`` with ``distance_mm``: the same M that sets
   the thin lens's acceptance cone), the camera equation with working f-number ``N (1 + M)``,
   unit pupil magnification; without either, f/2.8 (chosen).  The sensor pixel pitch is
   ``M * pixel_size`` (a render pixel imaged on the sensor); ``[sensor] pixel_pitch_um``, when
   given, must agree with it to 1 % (a scene error names both keys otherwise).
2. **Electrons.**  ``e = QE * Q / (h c / lambda) + background_e`` (photoelectrons plus a uniform
   background, e.g. chamber-wall reflections and dark current over the exposure).
3. **Frames.**  Photon (shot) noise ``Poisson(e)``, clipped at the full well; Gaussian read noise
   (``read_noise_e``, rms electrons); conversion ``counts = e / gain + dark_level``; rounding to
   integers and clipping to ``[0, 2**bit_depth - 1]`` (quantisation and ADC saturation).  A
   pixel at the full well or at the ADC top is *saturated*.  Each frame is drawn from its own
   seed (``seed + k``), so frame ``k`` is reproducible alone.

The noise-free counts of step 3 without noise (:func:`expected_counts`) are the truth a test can
check a measurement against.

Defaults (all "chosen": the paper states no camera data)
--------------------------------------------------------
Typical values for a monochrome high-speed CMOS camera of the kind used for spray Mie imaging,
as manufacturers' datasheets state them in ranges, not one camera's exact numbers:

===========================  =========  ===================================================
key                          default    datasheet-typical range (words, not a citation)
===========================  =========  ===================================================
``quantum_efficiency``       0.4        about 0.3 to 0.6 at 650 nm for front-illuminated
                                        high-speed CMOS (peak QE is higher, in the green)
``full_well_e``              16000      about 10 000 to 45 000 electrons for 10-28 um pixels
``read_noise_e``             20         about 10 to 40 electrons rms at full frame rate
``bit_depth``                12         12 bits is usual; some cameras record 8, 10 or 16
``dark_level_counts``        100        black-level offset of tens to ~100 counts, so read
                                        noise is not clipped at zero
``gain_e_per_count``         "auto"     0.95 x full well / (ADC top - dark level): the ADC
                                        tops out just below the full well, so a saturated
                                        pixel reads the ADC top as on most cameras, not a
                                        value scattered below it by read noise (about
                                        3.8 e-/count here; 2-10 is typical)
``background_e``             0          chamber/window stray light; set from a real
                                        background frame
``pixel_pitch_um``           derived    ``camera.magnification`` x the object pixel; when
                                        given, a check (1 %); real pixels are about
                                        10-28 um, a render pixel may stand for several
``lens_transmission``        0.9        a coated camera lens, about 0.85-0.95
``laser_power_W``            0.02       a CW sheet of 20 mW (the paper's 650 nm source is
                                        not specified): the paper scene's bright core sits
                                        near 70 % of the full well
``pulse_energy_mJ``          unset      pulsed sheet instead of CW (exclusive with the power)
``exposure_s``               camera's   ``camera.exposure_s``, else 20 us (a 20 kHz camera)
``seed``                     0          first frame's noise seed
===========================  =========  ===================================================

The sheet's irradiance from a power ``P`` (or fluence from a pulse energy ``E``) is ``P`` over
the sheet's cross-section, effective thickness x height (``sheet.thickness_mm`` x
``sheet.height_mm``): a top-hat sheet, uniformly spread.
"""

from __future__ import annotations

import json
import math
import shutil
import warnings
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ._files import remove_dead_temporaries, temporary_name
from .frames import write_tiff_frames

__all__ = ["SensorError", "SensorSpec", "SensorFrames", "parse_sensor_section", "write_camera_frames",
           "electrons_per_radiance", "expected_electrons", "expected_counts", "draw_frames",
           "sensor_magnification", "sensor_pixel_pitch_m", "check_frames_sensor", "frames_nbytes",
           "MAX_FRAMES", "MIN_SIGNAL_COUNTS", "PLANCK_J_S", "LIGHT_SPEED_M_S"]

PLANCK_J_S = 6.62607015e-34  # exact (SI 2019)
LIGHT_SPEED_M_S = 299_792_458.0  # exact
DEFAULT_F_NUMBER = 2.8  # chosen, used only when the camera states no aperture
DEFAULT_EXPOSURE_S = 20e-6  # chosen: a 20 kHz camera, as in the paper's Table 1
ADC_TOP_FRACTION_OF_WELL = 0.95  # chosen: auto gain puts the ADC top at 95 % of the full well
PITCH_TOLERANCE = 0.01  # a stated pixel pitch may differ from magnification x pixel by 1 %
#: Most frames of one ``render --frames`` / :func:`write_camera_frames` (``frame_0000`` ...
#: ``frame_9999``); they are drawn in memory together (:func:`frames_nbytes`).
MAX_FRAMES = 10_000
#: Fewest counts of signal a sensor must span above its dark level (``min(full_well / gain,
#: ADC top - dark level)``) for frames worth writing: below it every frame holds one or two
#: values, which ``compare`` refuses.
MIN_SIGNAL_COUNTS = 2.0


class SensorError(ValueError):
    """Sensor settings or inputs that cannot be used (names the key or argument)."""


@dataclass(frozen=True)
class SensorSpec:
    """The ``[sensor]`` scene section, SI units (see the module docstring for the defaults).

    Attributes
    ----------
    quantum_efficiency : float
        Photoelectrons per photon at the scene's wavelength, in (0, 1]. [dimensionless]
    full_well_e : float
        Pixel capacity. [electrons]
    read_noise_e : float
        RMS read noise. [electrons]
    bit_depth : int
        ADC bits; counts lie in ``[0, 2**bit_depth - 1]``.
    gain_e_per_count : float or None
        Conversion gain, or ``None`` for "auto" (see :attr:`gain`). [electrons/count]
    dark_level_counts : float
        Black-level offset added to every pixel. [counts]
    background_e : float
        Uniform background signal per pixel per exposure. [electrons]
    pixel_pitch_m : float or None
        Sensor pixel pitch as stated in the scene, or None (derived:
        :func:`sensor_pixel_pitch_m`); it does not set the magnification, the camera does. [m]
    lens_transmission : float
        Fraction of the collected light reaching the sensor. [dimensionless]
    laser_power_W : float or None
        CW sheet power (``None`` with a pulse energy). [W]
    pulse_energy_J : float or None
        Pulsed sheet energy (``None`` for a CW sheet). [J]
    exposure_s : float or None
        Exposure; ``None``: the camera's ``exposure_s``, else 20 us. [s]
    seed : int
        Noise seed of the first frame (frame ``k`` uses ``seed + k``).
    """

    quantum_efficiency: float = 0.4
    full_well_e: float = 16000.0
    read_noise_e: float = 20.0
    bit_depth: int = 12
    gain_e_per_count: float | None = None
    dark_level_counts: float = 100.0
    background_e: float = 0.0
    pixel_pitch_m: float | None = None
    lens_transmission: float = 0.9
    laser_power_W: float | None = 0.02
    pulse_energy_J: float | None = None
    exposure_s: float | None = None
    seed: int = 0

    @property
    def adc_max(self) -> int:
        """Largest count the ADC records, ``2**bit_depth - 1``."""
        return (1 << int(self.bit_depth)) - 1

    @property
    def gain(self) -> float:
        """Electrons per count: as given, or ``0.95 full_well / (adc_max - dark_level)`` (the
        ADC saturates at 95 % of the full well; chosen, see the module docstring)."""
        if self.gain_e_per_count is not None:
            return float(self.gain_e_per_count)
        return ADC_TOP_FRACTION_OF_WELL * float(self.full_well_e) / (self.adc_max - float(self.dark_level_counts))

    def to_dict(self) -> dict:
        d = asdict(self)
        d["gain_e_per_count_used"] = self.gain
        d["adc_max"] = self.adc_max
        return d


def parse_sensor_section(sec, camera=None) -> SensorSpec:
    """Build a :class:`SensorSpec` from the scene's ``[sensor]`` table.

    Parameters
    ----------
    sec : mitsuspray.scene.Section
        The scene parser's section object: typed, bounds-checked access and unknown-key errors
        with the dotted name (``sensor.<key>``). File units as in the key names
        (``pixel_pitch_um`` in um, ``pulse_energy_mJ`` in mJ, ``laser_power_W`` in W,
        ``exposure_s`` in s).
    camera : mitsuspray.scene.CameraSpec, optional
        The scene's camera: a stated ``pixel_pitch_um`` is checked against its magnification
        x object pixel.

    Returns
    -------
    SensorSpec
        The settings in SI units.

    Raises
    ------
    mitsuspray.scene.SceneError
        A value out of range or exclusive keys given together; the message names the key.
    """
    d = SensorSpec()
    qe = sec.number("quantum_efficiency", d.quantum_efficiency, gt=0, le=1)
    fw = sec.number("full_well_e", d.full_well_e, gt=0, le=1e8)
    rn = sec.number("read_noise_e", d.read_noise_e, ge=0, le=1e5)
    bits = sec.number("bit_depth", d.bit_depth, ge=1, le=16, integer=True)
    dark = sec.number("dark_level_counts", d.dark_level_counts, ge=0)
    if dark >= (1 << int(bits)) - 1:
        raise sec.err("dark_level_counts", f"= {dark:g} leaves no range below the ADC top "
                      f"{(1 << int(bits)) - 1} of a {bits}-bit sensor")
    g = sec.get("gain_e_per_count", "auto")
    if isinstance(g, str):
        if g.lower() != "auto":
            raise sec.err("gain_e_per_count", f"must be a number of electrons per count or 'auto', got {g!r}")
        gain = None
    else:
        gain = sec.number("gain_e_per_count", None, gt=0)
    bg = sec.number("background_e", d.background_e, ge=0)
    pitch = sec.number("pixel_pitch_um", None, gt=0, le=1000, allow_none=True)
    if pitch is not None:
        pitch = pitch / 1e6
        m = None if camera is None else camera.lens_magnification
        if m is not None:
            derived = m * camera.pixel_size_m
            if abs(pitch / derived - 1.0) > PITCH_TOLERANCE:
                raise sec.err("pixel_pitch_um", f"= {pitch * 1e6:g} um disagrees with the camera: "
                              f"camera magnification {m:.4g} x object pixel "
                              f"{camera.pixel_size_m * 1e3:.4g} mm = {derived * 1e6:.4g} um on the "
                              "sensor; drop sensor.pixel_pitch_um (it is derived) or change "
                              "camera.magnification / field_of_view_mm")
    lt = sec.number("lens_transmission", d.lens_transmission, gt=0, le=1)
    has_p, has_e = sec.has("laser_power_W"), sec.has("pulse_energy_mJ")
    if has_p and has_e:
        raise sec.err("pulse_energy_mJ", "and laser_power_W are exclusive (pulsed or CW sheet)")
    power = sec.number("laser_power_W", d.laser_power_W, gt=0, le=1e15)
    pulse = sec.number("pulse_energy_mJ", None, gt=0, le=1e9, allow_none=True)  # 1e300: NaN counts
    if pulse is not None:
        power = None
        pulse = pulse * 1e-3
    exp = sec.number("exposure_s", None, gt=0, le=10, allow_none=True)
    seed = sec.number("seed", d.seed, ge=0, lt=2**32, integer=True)
    sec.done()
    return SensorSpec(quantum_efficiency=qe, full_well_e=fw, read_noise_e=rn, bit_depth=int(bits),
                      gain_e_per_count=gain, dark_level_counts=dark, background_e=bg,
                      pixel_pitch_m=pitch, lens_transmission=lt, laser_power_W=power,
                      pulse_energy_J=pulse, exposure_s=exp, seed=int(seed))


def check_frames_sensor(sensor: SensorSpec) -> None:
    """Refuse a sensor whose frames could not show an image, before anything is rendered.

    Parameters
    ----------
    sensor : SensorSpec
        The settings.

    Raises
    ------
    SensorError
        The counts a signal can span above the dark level, ``min(full_well / gain, ADC top -
        dark level)``, are fewer than :data:`MIN_SIGNAL_COUNTS`: every frame would read (nearly)
        one value, which ``compare`` refuses. The message names the keys to change.
    """
    s = sensor
    well = float(s.full_well_e) / s.gain  # counts of a full well
    room = s.adc_max - float(s.dark_level_counts)  # counts between the dark level and the ADC top
    if well < MIN_SIGNAL_COUNTS and well <= room:
        raise SensorError(
            f"sensor.gain_e_per_count = {s.gain:.4g} e/count with sensor.full_well_e = "
            f"{s.full_well_e:g}: a full pixel is {well:.3g} counts above the dark level, so every "
            f"frame would read about {s.dark_level_counts:g} counts everywhere (an image 'compare' "
            f"refuses); use a gain below {s.full_well_e / MIN_SIGNAL_COUNTS:.4g} e/count, or 'auto'")
    if room < MIN_SIGNAL_COUNTS:
        raise SensorError(
            f"sensor.dark_level_counts = {s.dark_level_counts:g} leaves {room:g} count(s) below the "
            f"ADC top {s.adc_max} of the {s.bit_depth}-bit sensor: every frame would hold one or two "
            "values (an image 'compare' refuses); lower the dark level or raise sensor.bit_depth")


def frames_nbytes(n: int, rows: int, cols: int) -> int:
    """Memory :func:`write_camera_frames` needs for a set of frames.

    Parameters
    ----------
    n : int
        Number of frames.
    rows, cols : int
        Frame size. [px]

    Returns
    -------
    int
        The frames (uint16) held together plus about six float64 working images of one
        frame. [bytes]
    """
    return int(n) * int(rows) * int(cols) * 2 + 6 * 8 * int(rows) * int(cols)


def _constant_frame_problem(drawn, s: SensorSpec) -> str | None:
    """Why the drawn frames would be refused by ``compare`` (a frame holding one value), or
    None. A constant background only: None (:func:`write_camera_frames` warns)."""
    flat = [bool(f.min() == f.max()) for f in drawn.frames]
    if all(flat):
        v = int(drawn.frames[0].flat[0])
        top = v >= s.adc_max
        return (f"every frame holds {v} counts in every pixel ("
                + ("the ADC top: the image saturates everywhere; lower sensor.laser_power_W / "
                   "pulse_energy_mJ or the exposure, or raise sensor.gain_e_per_count"
                   if top else
                   "the image is below one count of the dark level; raise sensor.laser_power_W / "
                   "pulse_energy_mJ or the exposure, or lower sensor.gain_e_per_count")
                + "): 'compare' refuses such frames, so none were written")
    return None


def _sensor_of(scene, sensor) -> SensorSpec:
    if sensor is not None:
        return sensor
    return getattr(scene, "sensor", None) or SensorSpec()


def sensor_magnification(scene, sensor: SensorSpec | None = None) -> float:
    """Image/object magnification of the camera, for the camera equation.

    Parameters
    ----------
    scene : mitsuspray.scene.SceneSpec
        The scene: its camera's lens magnification is used; only a camera without one (no
        ``magnification`` or focal length) takes ``[sensor] pixel_pitch_um`` / object pixel.
    sensor : SensorSpec, optional
        Sensor settings (default: the scene's ``[sensor]`` section, else the defaults).

    Returns
    -------
    float
        ``M``. [dimensionless]

    Raises
    ------
    SensorError
        Neither the camera nor the sensor gives a magnification.
    """
    s = _sensor_of(scene, sensor)
    cam = scene.camera
    m = cam.lens_magnification
    if m is not None:
        return float(m)
    if s.pixel_pitch_m is not None:
        return s.pixel_pitch_m / cam.pixel_size_m
    raise SensorError("the camera equation with camera.f_number needs camera.magnification (or "
                      "focal_length_mm with distance_mm) or sensor.pixel_pitch_um")


def sensor_pixel_pitch_m(scene, sensor: SensorSpec | None = None) -> float:
    """Sensor pixel pitch: magnification x object pixel.

    Parameters
    ----------
    scene : mitsuspray.scene.SceneSpec
        The scene (camera pixel size and lens).
    sensor : SensorSpec, optional
        Sensor settings (default: the scene's ``[sensor]`` section, else the defaults).

    Returns
    -------
    float
        Pitch (``pixel_pitch_um`` when stated without a camera magnification). [m]
    """
    return sensor_magnification(scene, sensor) * scene.camera.pixel_size_m


def collection_solid_angle_sr(scene, sensor: SensorSpec | None = None) -> float:
    """Solid angle of the lens aperture seen from the object plane.

    Parameters
    ----------
    scene : mitsuspray.scene.SceneSpec
        The scene (wavelength, camera pixel size and aperture, sheet irradiance).
    sensor : SensorSpec, optional
        Sensor settings (default: the scene's ``[sensor]`` section, else the defaults).

    Returns
    -------
    float
        ``Omega``. [sr]

    Notes
    -----
    With ``camera.aperture_diameter_mm`` ``D`` at distance ``d``: ``Omega = pi D^2 / (4 d^2)``.
    With ``camera.f_number`` ``N`` (default 2.8): ``Omega = pi M^2 / (4 N^2 (1 + M)^2)``,
    magnification ``M`` of the camera (:func:`sensor_magnification`; the camera equation with
    working f-number ``N (1 + M)``, unit pupil magnification).
    """
    cam = scene.camera
    if cam.aperture_diameter_m is not None:
        return math.pi * cam.aperture_diameter_m**2 / (4.0 * cam.distance_m**2)
    n = cam.f_number if cam.f_number is not None else DEFAULT_F_NUMBER
    m = sensor_magnification(scene, sensor)
    return math.pi * m * m / (4.0 * n * n * (1.0 + m) ** 2)


def effective_exposure_s(scene, sensor: SensorSpec | None = None) -> float:
    """Exposure time that scales the scene's sheet irradiance to the sensor's light source.

    Parameters
    ----------
    scene : mitsuspray.scene.SceneSpec
        The scene (wavelength, camera pixel size and aperture, sheet irradiance).
    sensor : SensorSpec, optional
        Sensor settings (default: the scene's ``[sensor]`` section, else the defaults).

    Returns
    -------
    float
        ``t_eff``: the time for which the scene's sheet irradiance would deliver the energy the
        sensor section's source delivers in one exposure. [s]

    Notes
    -----
    CW: ``t_eff = t (P / A_sheet) / E_sheet``; pulsed: ``t_eff = (E_pulse / A_sheet) /
    E_sheet``, with ``A_sheet`` the sheet cross-section (effective thickness x height) and
    ``E_sheet`` the scene's sheet irradiance.
    """
    s = _sensor_of(scene, sensor)
    sheet = scene.sheet
    area = sheet.effective_thickness_m * sheet.height_m  # sheet cross-section, m^2
    if s.pulse_energy_J is not None:
        return s.pulse_energy_J / area / sheet.irradiance_W_m2
    t = s.exposure_s or scene.camera.exposure_s or DEFAULT_EXPOSURE_S
    if s.laser_power_W is None:
        return t
    return t * (s.laser_power_W / area) / sheet.irradiance_W_m2


def electrons_per_radiance(scene, sensor: SensorSpec | None = None) -> float:
    """Photoelectrons per pixel per exposure for a unit image radiance.

    Parameters
    ----------
    scene : mitsuspray.scene.SceneSpec
        The scene (wavelength, camera pixel size and aperture, sheet irradiance).
    sensor : SensorSpec, optional
        Sensor settings (default: the scene's ``[sensor]`` section, else the defaults).

    Returns
    -------
    float
        ``QE T A Omega t_eff / (h c / lambda)``, ``A`` the pixel's object-plane area.
        [electrons per (W m^-2 sr^-1)]
    """
    s = _sensor_of(scene, sensor)
    photon_J = PLANCK_J_S * LIGHT_SPEED_M_S / scene.wavelength_m
    area = scene.camera.pixel_size_m**2
    return (s.quantum_efficiency * s.lens_transmission * area * collection_solid_angle_sr(scene, s)
            * effective_exposure_s(scene, s) / photon_J)


def _radiance(image, name: str = "radiance") -> np.ndarray:
    arr = np.asarray(image, dtype=np.float64)
    if arr.ndim != 2 or arr.size == 0:
        raise SensorError(f"{name}: expected a 2-D image (rows, cols), got shape {arr.shape}")
    if not np.isfinite(arr).all():
        raise SensorError(f"{name}: holds non-finite pixels")
    if (arr < 0).any():
        raise SensorError(f"{name}: holds negative radiance (min {arr.min():.3g})")
    return arr


def expected_electrons(radiance, scene, sensor: SensorSpec | None = None) -> np.ndarray:
    """Mean electrons per pixel (signal + background), before noise and full-well clipping.

    Parameters
    ----------
    radiance : array_like
        (rows, cols) image radiance, finite and >= 0. [W m^-2 sr^-1]
    scene : mitsuspray.scene.SceneSpec
        The scene (wavelength, camera pixel size and aperture, sheet irradiance).
    sensor : SensorSpec, optional
        Sensor settings (default: the scene's ``[sensor]`` section, else the defaults).

    Returns
    -------
    numpy.ndarray
        (rows, cols) mean electrons. [electrons]
    """
    s = _sensor_of(scene, sensor)
    return _radiance(radiance) * electrons_per_radiance(scene, s) + s.background_e


def expected_counts(radiance, scene, sensor: SensorSpec | None = None) -> np.ndarray:
    """Noise-free counts: full well and ADC range applied, no rounding or noise.

    Parameters
    ----------
    radiance : array_like
        (rows, cols) image radiance, finite and >= 0. [W m^-2 sr^-1]
    scene : mitsuspray.scene.SceneSpec
        The scene (wavelength, camera pixel size and aperture, sheet irradiance).
    sensor : SensorSpec, optional
        Sensor settings (default: the scene's ``[sensor]`` section, else the defaults).

    Returns
    -------
    numpy.ndarray
        (rows, cols) float counts in ``[0, adc_max]``. [counts]
    """
    s = _sensor_of(scene, sensor)
    e = np.minimum(expected_electrons(radiance, scene, s), s.full_well_e)
    return np.clip(e / s.gain + s.dark_level_counts, 0.0, s.adc_max)


@dataclass(eq=False)
class SensorFrames:
    """Frames drawn by :func:`draw_frames`.

    Attributes
    ----------
    frames : numpy.ndarray
        (n, rows, cols) uint16. [counts]
    expected : numpy.ndarray
        (rows, cols) noise-free counts (float). [counts]
    saturated_px : numpy.ndarray
        (n,) pixels per frame at the full well or the ADC top.
    sensor : SensorSpec
        The settings used.
    electrons_per_radiance : float
        The conversion used. [electrons per (W m^-2 sr^-1)]
    seeds : tuple of int
        Noise seed of each frame.
    """

    frames: np.ndarray
    expected: np.ndarray
    saturated_px: np.ndarray
    sensor: SensorSpec
    electrons_per_radiance: float
    seeds: tuple[int, ...]

    def metadata(self) -> dict:
        return {"sensor": self.sensor.to_dict(), "electrons_per_radiance": self.electrons_per_radiance,
                "n_frames": int(self.frames.shape[0]), "seeds": list(self.seeds),
                "saturated_px": [int(v) for v in self.saturated_px],
                "expected_counts_max": float(self.expected.max()),
                "units": {"frames": "counts (ADC units)", "radiance": "W m^-2 sr^-1"}}


def draw_frames(radiance, scene, n: int, sensor: SensorSpec | None = None, *,
                seed: int | None = None) -> SensorFrames:
    """Draw noisy frames of ``radiance`` as the scene's sensor records them.

    Parameters
    ----------
    radiance : array_like
        (rows, cols) image radiance, finite and >= 0; zero gives background frames (dark
        level, background and read noise only). [W m^-2 sr^-1]
    scene : mitsuspray.scene.SceneSpec
        The scene (wavelength, camera pixel size and aperture, sheet irradiance).
    n : int
        Number of frames, >= 1.
    sensor : SensorSpec, optional
        Sensor settings (default: the scene's ``[sensor]`` section, else the defaults).
    seed : int, optional
        Seed of frame 0 (default the sensor's); frame ``k`` uses NumPy
        ``default_rng(seed + k)``.

    Returns
    -------
    SensorFrames
        The frames [counts], the noise-free counts and the saturation per frame.

    Notes
    -----
    Per pixel: electrons ``Poisson(e_mean)`` clipped at the full well, plus Gaussian read
    noise; ``counts = round(e / gain + dark_level)`` clipped to ``[0, 2**bit_depth - 1]``.
    """
    s = _sensor_of(scene, sensor)
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or not 1 <= n <= MAX_FRAMES:
        raise SensorError(f"number of frames must be an integer in [1, {MAX_FRAMES}], got {n!r}")
    seed = s.seed if seed is None else seed
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or not 0 <= seed < 2**32:
        raise SensorError(f"seed must be an integer in [0, 2**32), got {seed!r}")  # 1.7 was 1
    seed = int(seed)
    mean_e = expected_electrons(radiance, scene, s)
    k_e = electrons_per_radiance(scene, s)
    out = np.empty((int(n),) + mean_e.shape, dtype=np.uint16)
    sat = np.zeros(int(n), dtype=np.int64)
    seeds = tuple((seed + k) % 2**32 for k in range(int(n)))
    # a mean far above the full well is clipped there anyway; numpy's Poisson refuses a mean
    # above ~9e18 ("lam value too large"), so cap it where Poisson(cap) < full well is < 1e-80
    cap = float(s.full_well_e) + 20.0 * math.sqrt(float(s.full_well_e)) + 100.0
    lam = np.minimum(mean_e, cap)
    for k, sd in enumerate(seeds):
        rng = np.random.default_rng(sd)
        e = rng.poisson(lam).astype(np.float64)
        well = e >= s.full_well_e
        e = np.minimum(e, s.full_well_e)
        if s.read_noise_e > 0:
            e = e + rng.normal(0.0, s.read_noise_e, size=e.shape)
        counts = np.clip(np.rint(e / s.gain + s.dark_level_counts), 0, s.adc_max)
        sat[k] = int((well | (counts >= s.adc_max)).sum())
        out[k] = counts.astype(np.uint16)
    return SensorFrames(frames=out, expected=expected_counts(radiance, scene, s), saturated_px=sat,
                        sensor=s, electrons_per_radiance=k_e, seeds=seeds)


def write_camera_frames(render_result, scene, out_dir, n: int, sensor: SensorSpec | None = None,
                        *, seed: int | None = None) -> dict:
    """Write noisy frames of a render as a measurement folder that ``compare`` reads.

    Parameters
    ----------
    render_result : mitsuspray.render.RenderResult
        The render (image radiance [W m^-2 sr^-1] and its camera geometry).
    scene : mitsuspray.scene.SceneSpec
        The scene (wavelength, camera pixel size and aperture, sheet irradiance).
    out_dir : str or os.PathLike
        Folder to write; an existing one is replaced only if it holds a ``frames.json`` (an
        earlier run), else it is an error.
    n : int
        Number of frames.
    sensor : SensorSpec, optional
        Sensor settings (default: the scene's ``[sensor]`` section, else the defaults).
    seed : int, optional
        Seed of frame 0 (default the sensor's); the background frame uses ``(seed + n) mod 2**32``.

    Returns
    -------
    dict
        ``dir``, ``bit_depth``, ``expected_counts_max`` [counts], ``saturated_frames``,
        ``n_frames``.

    Notes
    -----
    ``out_dir`` receives ``frame_0000.tif`` ... (16-bit TIFF, counts of a ``bit_depth``-bit
    sensor, the bit depth in a JSON ImageDescription), ``background.tif`` (a frame of zero
    radiance), ``frames.json`` (the sensor, seeds, saturated pixels per frame) and
    ``measurement.toml`` (time, file pattern and the calibration of the render's camera: pixel
    size, injector pixel, axis). Everything is written into a temporary folder renamed into
    place at the end; the temporary folders that killed runs left beside ``out_dir`` (their
    process no longer runs) are removed first.
    """
    s = _sensor_of(scene, sensor)
    geom = render_result.geometry
    if geom is None:
        raise SensorError("the render result carries no camera geometry; cannot state a calibration")
    out = Path(out_dir)
    if out.exists() and not (out / "frames.json").is_file():
        raise SensorError(f"--frames-dir {out}: exists and is not a frames folder written by "
                          "mitsuspray (no frames.json); choose another folder")
    check_frames_sensor(s)
    seed = int(s.seed if seed is None else seed)
    drawn = draw_frames(render_result.image, scene, n, s, seed=seed)
    bg = draw_frames(np.zeros_like(np.asarray(render_result.image, float)), scene, 1, s,
                     seed=(seed + int(n)) % 2**32)  # wraps like the frames' seeds
    problem = _constant_frame_problem(drawn, s)
    if problem:
        raise SensorError(problem)
    bgf = bg.frames[0]
    if bgf.min() == bgf.max():
        noise = math.sqrt(s.read_noise_e**2 + s.background_e) / s.gain
        warnings.warn(f"the background frame holds {int(bgf.flat[0])} counts in every pixel (read "
                      f"noise and background, {noise:.2g} counts rms, round away): 'compare' refuses "
                      "a constant background; drop the background line of measurement.toml there, "
                      "or raise sensor.read_noise_e / background_e", stacklevel=2)
    out.parent.mkdir(parents=True, exist_ok=True)
    remove_dead_temporaries(out.parent, out.name)  # those of runs killed while writing frames
    tmp = temporary_name(out)
    tmp.mkdir()
    try:
        meta = {"sensor": s.to_dict()}
        for k in range(int(n)):
            write_tiff_frames(tmp / f"frame_{k:04d}.tif", drawn.frames[k], bit_depth=s.bit_depth,
                              metadata={**meta, "seed": drawn.seeds[k]})
        write_tiff_frames(tmp / "background.tif", bg.frames[0], bit_depth=s.bit_depth,
                          metadata={**meta, "seed": bg.seeds[0], "background": True})
        info = drawn.metadata()
        info.update(background_seed=bg.seeds[0], time_s=_render_time(render_result))
        (tmp / "frames.json").write_text(json.dumps(info, indent=1))
        t = _render_time(render_result)
        inj = geom.injector_px
        ax = [float(v) for v in geom.axis_px]
        toml = (
            "# Synthetic camera frames written by `mitsuspray render --frames`: the render seen by the\n"
            "# scene's [sensor] (frames.json). Calibration = the render's camera.\n"
            f"bit_depth = {s.bit_depth}\n"
            'background = "background.tif"\n\n'
            "[calibration]\n"
            f"pixel_size_mm = {geom.pixel_size_m * 1e3!r}\n"
            f"injector_px = [{float(inj[0])!r}, {float(inj[1])!r}]  # continuous (row, col)\n"
            f"axis_px = [{ax[0]!r}, {ax[1]!r}]\n\n"
            "[[time]]\n"
            f"time_s = {t!r}\n"
            'images = "frame_*.tif"\n')
        (tmp / "measurement.toml").write_text(toml)
        if out.exists():
            shutil.rmtree(out)
        tmp.rename(out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return {"dir": str(out), "bit_depth": s.bit_depth, "expected_counts_max": float(drawn.expected.max()),
            "saturated_frames": int((drawn.saturated_px > 0).sum()), "n_frames": int(n)}


def _render_time(render_result) -> float:
    snap = render_result.metadata.get("snapshot", {})
    for key in ("time_s", "time"):
        if isinstance(snap, dict) and key in snap:
            return float(snap[key])
    return float("nan")
