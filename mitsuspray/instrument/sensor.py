"""Camera sensor model: image radiance -> expected counts -> noisy camera frames.

One file: radiance -> counts -> frames is one model whose steps share the sensor's constants;
split, the same values would pass between modules.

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

The settings (the ``[sensor]`` section, its keys and defaults) are
:mod:`mitsuspray.scene.sensor`.
"""

from __future__ import annotations

import json
import math
import shutil
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mitsuspray._checks import check_output_name
from mitsuspray._files import remove_dead_temporaries, temporary_name
from mitsuspray.instrument.frames import write_tiff_frames
from mitsuspray.scene.sensor import SensorError, SensorSpec

__all__ = ["SensorError", "SensorSpec", "SensorFrames", "write_camera_frames",
           "electrons_per_radiance", "expected_electrons", "expected_counts", "draw_frames",
           "sensor_magnification", "sensor_pixel_pitch_m", "check_frames_sensor", "frames_nbytes",
           "MAX_FRAMES", "MIN_SIGNAL_COUNTS", "PLANCK_J_S", "LIGHT_SPEED_M_S"]

PLANCK_J_S = 6.62607015e-34  # exact (SI 2019)
LIGHT_SPEED_M_S = 299_792_458.0  # exact
DEFAULT_F_NUMBER = 2.8  # chosen, used only when the camera states no aperture
DEFAULT_EXPOSURE_S = 20e-6  # chosen: a 20 kHz camera, as in the paper's Table 1
#: Most frames of one ``render --frames`` / :func:`write_camera_frames` (``frame_0000`` ...
#: ``frame_9999``); they are drawn in memory together (:func:`frames_nbytes`).
MAX_FRAMES = 10_000
#: Fewest counts of signal a sensor must span above its dark level (``min(full_well / gain,
#: ADC top - dark level)``) for frames worth writing: below it every frame holds one or two
#: values, which ``compare`` refuses.
MIN_SIGNAL_COUNTS = 2.0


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
    render_result : mitsuspray.engine.RenderResult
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
    check_output_name(out, "--frames-dir")  # written under a temporary name first: it must fit too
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
