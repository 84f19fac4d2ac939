"""The ``[sensor]`` scene section as plain data: the camera sensor's settings.

What the sensor does to light (radiance -> electrons -> counts -> frames) is
:mod:`mitsuspray.instrument.sensor`; this module only holds and checks the settings.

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

from dataclasses import asdict, dataclass

__all__ = ["SensorError", "SensorSpec", "parse_sensor_section", "ADC_TOP_FRACTION_OF_WELL", "PITCH_TOLERANCE"]

ADC_TOP_FRACTION_OF_WELL = 0.95  # chosen: auto gain puts the ADC top at 95 % of the full well
PITCH_TOLERANCE = 0.01  # a stated pixel pitch may differ from magnification x pixel by 1 %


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
