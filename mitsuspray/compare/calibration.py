"""Calibration of a measurement and the scene camera made from it; model images on its pixel grid."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field

import numpy as np

from mitsuspray import _lazy
from mitsuspray import analysis as _analysis
from mitsuspray import scene as _scene

ndimage = _lazy.load("scipy.ndimage")

__all__ = ["CompareError", "CALIBRATION_TOLERANCE", "Calibration", "GridMap", "grid_map",
           "scene_for_calibration", "to_measurement_grid"]


#: Calibration-check tolerances (chosen): a scale beyond 1 +- 0.02 or a shift beyond 2 px between
#: the reference model and the measurement is reported as a possible calibration error.
CALIBRATION_TOLERANCE = {"scale": 0.02, "shift_px": 2.0}


class CompareError(ValueError):
    """A measurement, calibration or comparison that cannot be used (names file/argument)."""


@dataclass(frozen=True)
class Calibration:
    """Where the injector is on the measurement's pixel grid, which way the spray points, how
    big a pixel is (see the module docstring).

    pixel_size_m : object-plane pixel size, m.  injector_px : continuous (row, col).
    axis_px : (d_row, d_col), normalised here.  mirrored : sheet enters from the -lateral side.
    names : the argument/key names used in error messages (CLI flags or TOML keys).
    """

    pixel_size_m: float
    injector_px: tuple[float, float]
    axis_px: tuple[float, float] = (1.0, 0.0)
    mirrored: bool = False
    names: dict = field(default_factory=lambda: {"pixel_size_m": "pixel_size_m",
                                                 "injector_px": "injector_px",
                                                 "axis_px": "axis_px"}, compare=False)

    def __post_init__(self) -> None:
        n = self.names
        px = self.pixel_size_m
        if isinstance(px, bool) or not isinstance(px, (int, float)) or not (math.isfinite(px) and px > 0):
            raise CompareError(f"{n['pixel_size_m']}: must be a pixel size > 0, got {px!r}")
        inj = np.asarray(self.injector_px, dtype=float).reshape(-1)
        if inj.shape != (2,) or not np.isfinite(inj).all():
            raise CompareError(f"{n['injector_px']}: must be two finite numbers ROW,COL, got {self.injector_px!r}")
        ax = np.asarray(self.axis_px, dtype=float).reshape(-1)
        norm = float(np.hypot(*ax)) if ax.shape == (2,) and np.isfinite(ax).all() else 0.0
        if norm == 0.0:
            raise CompareError(f"{n['axis_px']}: must be a non-zero direction D_ROW,D_COL, got {self.axis_px!r}")
        object.__setattr__(self, "pixel_size_m", float(px))
        object.__setattr__(self, "injector_px", (float(inj[0]), float(inj[1])))
        object.__setattr__(self, "axis_px", (float(ax[0] / norm), float(ax[1] / norm)))

    @property
    def lateral_px(self) -> tuple[float, float]:
        """Unit (row, col) vector toward the side the sheet enters from."""
        a_r, a_c = self.axis_px
        sgn = -1.0 if self.mirrored else 1.0
        return (-a_c * sgn, a_r * sgn)

    def frame(self, shape) -> _analysis.ImageFrame:
        return _analysis.ImageFrame(self.injector_px, self.axis_px, self.pixel_size_m, tuple(shape))

    def check_in_frame(self, shape, source: str = "the images") -> None:
        """Error (naming the injector argument) if the injector lies outside a frame of ``shape``."""
        rows, cols = shape
        r, c = self.injector_px
        if not (0.0 <= r <= rows and 0.0 <= c <= cols):
            raise CompareError(
                f"{self.names['injector_px']}: injector at (row {r:g}, col {c:g}) lies outside "
                f"{source} ({cols}x{rows} px, rows 0..{rows}, cols 0..{cols})")

    def to_dict(self) -> dict:
        return {"pixel_size_m": self.pixel_size_m, "injector_px": list(self.injector_px),
                "axis_px": list(self.axis_px), "mirrored": self.mirrored}


@dataclass(frozen=True)
class GridMap:
    """Measurement pixel -> scene-camera pixel: R = r0 + (p - inj).axis, C = c0 + (p - inj).lat."""

    r0: float
    c0: float
    rows: int
    cols: int


def grid_map(cal: Calibration, shape) -> GridMap:
    rows, cols = shape
    inj = np.array(cal.injector_px)
    a = np.array(cal.axis_px)
    lat = np.array(cal.lateral_px)
    corners = np.array([[0, 0], [0, cols], [rows, 0], [rows, cols]], float) - inj
    s, t = corners @ a, corners @ lat
    centre00 = np.array([0.5, 0.5]) - inj
    out = []
    for proj, v00 in ((s, centre00 @ a), (t, centre00 @ lat)):
        base = 0.5 - v00  # puts measurement pixel centres on scene pixel centres (axis-aligned)
        k = math.ceil(-proj.min() - base - 1e-9)
        o = base + k
        n = max(1, math.ceil(o + proj.max() - 1e-9))
        out.append((o, n))
    (r0, nr), (c0, nc) = out
    return GridMap(r0=float(r0), c0=float(c0), rows=int(nr), cols=int(nc))


def scene_for_calibration(scene, cal: Calibration, shape):
    """The scene with its camera set to the calibration's pixel size, covering a measurement
    frame of ``shape`` (rows, cols); see the module docstring.  Returns (scene, grid map)."""
    cal.check_in_frame(shape)
    gm = grid_map(cal, shape)
    raw = json.loads(json.dumps(scene.raw))  # deep copy of plain TOML data
    cam = raw.setdefault("camera", {})
    for k in ("magnification", "sensor_pixel_um", "field_of_view_mm"):
        cam.pop(k, None)
    cam["resolution"] = [gm.cols, gm.rows]
    cam["field_of_view_mm"] = gm.cols * cal.pixel_size_m * 1e3
    cam["injector_in_frame"] = [gm.c0 / gm.cols, gm.r0 / gm.rows]
    try:
        sc = _scene.scene_from_dict(raw, scene.source)
    except _scene.SceneError as exc:
        raise CompareError(f"the scene camera for this calibration is not valid: {exc}") from None
    return sc, gm


def to_measurement_grid(image, cal: Calibration, gm: GridMap, shape) -> np.ndarray:
    """A scene-camera image (``gm.rows`` x ``gm.cols``) on the measurement's pixel grid."""
    img = np.asarray(image, dtype=np.float64)
    if img.shape != (gm.rows, gm.cols):
        raise CompareError(f"model image shape {img.shape} differs from the scene camera's {(gm.rows, gm.cols)}")
    rows, cols = shape
    a, lat = cal.axis_px, cal.lateral_px
    out = np.empty((rows, cols))
    d_c = (np.arange(cols) + 0.5)[None, :] - cal.injector_px[1]
    for r0 in range(0, rows, _ROWS_AT_A_TIME):  # in strips: a few arrays of a strip, not of the frame
        d_r = (np.arange(r0, min(r0 + _ROWS_AT_A_TIME, rows)) + 0.5)[:, None] - cal.injector_px[0]
        R = gm.r0 + d_r * a[0] + d_c * a[1]
        C = gm.c0 + d_r * lat[0] + d_c * lat[1]
        out[r0:r0 + len(d_r)] = ndimage.map_coordinates(img, [R - 0.5, C - 0.5], order=1, mode="constant",
                                                        cval=0.0)
    return out


#: Measurement rows re-gridded at a time by :func:`to_measurement_grid`.
_ROWS_AT_A_TIME = 256
