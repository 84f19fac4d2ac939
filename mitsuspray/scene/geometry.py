"""Placement and projection: a :class:`~mitsuspray.scene.spec.SceneSpec` put in world coordinates.

:func:`place` puts a scene in world coordinates for one snapshot and returns a
:class:`SceneGeometry`, which every later stage (voxels, shortcut models, render, analysis)
uses for projections, camera rays and the light-sheet profile. The scene frame and image
convention are described in :mod:`mitsuspray.scene`.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field

import numpy as np

from mitsuspray.scene.parse import default_scene
from mitsuspray.scene.spec import SceneError, SceneSpec

__all__ = ["SceneGeometry", "place", "default_sheet_direction", "apply_rotation"]


def default_sheet_direction(axis: np.ndarray) -> np.ndarray:
    """A unit vector perpendicular to ``axis``: the world x, y or z axis least aligned with
    it (first in that order on ties), made orthogonal to ``axis``. For axis +z this is +x; for
    OpenFOAM's usual (0, -1, 0) it is +x."""
    axis = np.asarray(axis, dtype=float)
    helper = np.eye(3)[int(np.argmin(np.abs(axis) + np.array([0.0, 1e-9, 2e-9])))]
    v = helper - (helper @ axis) * axis
    return v / np.linalg.norm(v)


@dataclass(frozen=True, eq=False)
class SceneGeometry:
    """The scene placed in world coordinates for one snapshot (see the module docstring).

    Attributes
    ----------
    scene : the SceneSpec.
    origin : (3,) injector position, m.
    e_sheet, e_axis, e_normal : (3,) unit vectors of the scene frame.
    rotation : (3, 3) rows e_sheet, e_axis, e_normal (world -> scene frame).
    sheet_center : (3,) a point of the sheet plane on the spray axis side: origin +
        offset * e_normal.
    sheet_axial_range_m : (a_min, a_max) of the sheet's extent along the axis from the injector.
    camera_dir : (3,) unit vector from the sheet toward the camera (e_normal at 90 deg).
    e_col, e_row : (3,) world directions of +col and +row in the object plane.
    image_origin : (3,) world point of continuous pixel coordinate (0, 0) (top-left corner of
        the image) in the object plane through ``sheet_center`` perpendicular to camera_dir.
    image_shape : (rows, cols); pixel_size_m : object-plane pixel size, m.
    projection : 'telecentric' or 'perspective'; camera_position : (3,) pinhole (perspective) or
        the centre of the plane where telecentric rays start.
    injector_px : (row, col) continuous pixel position of the injector.
    axis_px : (2,) unit vector of the spray axis in (row, col).
    scattering_angle_deg : angle between e_sheet and camera_dir.
    coverage : dict of the cloud's fractions (of sum n d^2) inside the view and the sheet.
    """

    scene: SceneSpec
    origin: np.ndarray
    e_sheet: np.ndarray
    e_axis: np.ndarray
    e_normal: np.ndarray
    sheet_center: np.ndarray
    sheet_axial_range_m: tuple[float, float]
    camera_dir: np.ndarray
    e_col: np.ndarray
    e_row: np.ndarray
    image_origin: np.ndarray
    image_shape: tuple[int, int]
    pixel_size_m: float
    projection: str
    camera_position: np.ndarray
    camera_distance_m: float
    injector_px: tuple[float, float]
    axis_px: np.ndarray
    scattering_angle_deg: float
    coverage: dict = field(default_factory=dict)

    # -- frame transforms --------------------------------------------------------------
    @property
    def rotation(self) -> np.ndarray:
        return np.stack([self.e_sheet, self.e_axis, self.e_normal])

    def to_scene(self, points) -> np.ndarray:
        """World points (..., 3) -> scene-frame coordinates (s, a, n) relative to the injector."""
        return apply_rotation(np.asarray(points, dtype=float) - self.origin, self.rotation)

    def to_world(self, q) -> np.ndarray:
        """Scene-frame coordinates (..., 3) -> world points."""
        return apply_rotation(np.asarray(q, dtype=float), self.rotation.T) + self.origin

    @property
    def scene_to_world_matrix(self) -> np.ndarray:
        """4x4 homogeneous matrix mapping scene-frame coordinates to world (det +1)."""
        m = np.eye(4)
        m[:3, :3] = self.rotation.T
        m[:3, 3] = self.origin
        return m

    @property
    def wavelength_m(self) -> float:
        return self.scene.wavelength_m

    @property
    def forward(self) -> np.ndarray:
        """Viewing direction of the camera (-camera_dir)."""
        return -self.camera_dir

    # -- sheet ----------------------------------------------------------------------------
    def sheet_coordinate(self, points) -> np.ndarray:
        """Signed distance of points from the sheet plane along e_normal, m."""
        p = np.asarray(points, dtype=float)
        return (p - self.sheet_center) @ self.e_normal

    def sheet_irradiance(self, points) -> np.ndarray:
        """Irradiance of the sheet at each point before any extinction, W/m^2 (profile across
        the sheet times the hard-edged axial extent; the sheet is unbounded along e_sheet)."""
        p = np.asarray(points, dtype=float)
        s = (p - self.sheet_center) @ self.e_normal
        a = (p - self.origin) @ self.e_axis
        lo, hi = self.sheet_axial_range_m
        inside = (a >= lo) & (a <= hi)
        return self.scene.sheet.irradiance_W_m2 * self.scene.sheet.profile_weight(s) * inside

    # -- camera -------------------------------------------------------------------------
    def project(self, points, depth: bool = False):
        """World points (N, 3) -> (row, col) continuous pixel coordinates (pixel centres at
        integer + 0.5). With ``depth=True`` also the distance along the viewing direction from
        the camera (perspective: from the pinhole; telecentric: from the plane where the
        camera rays start), m; larger depth = farther from the camera."""
        p = np.atleast_2d(np.asarray(points, dtype=float))
        if self.projection == "telecentric":
            rel = p - self.image_origin
            col = rel @ self.e_col / self.pixel_size_m
            row = rel @ self.e_row / self.pixel_size_m
            dep = (self.camera_position - p) @ self.camera_dir
        else:
            v = p - self.camera_position
            dep = v @ self.forward
            with np.errstate(divide="ignore", invalid="ignore"):
                scale = np.where(dep > 0, self.camera_distance_m / dep, np.nan)
            c0 = self.image_center_world - self.camera_position
            # Offsets in the object plane relative to the principal point.
            du = (v @ self.e_col) * scale - c0 @ self.e_col
            dv = (v @ self.e_row) * scale - c0 @ self.e_row
            rows, cols = self.image_shape
            col = 0.5 * cols + du / self.pixel_size_m
            row = 0.5 * rows + dv / self.pixel_size_m
        if depth:
            return row, col, dep
        return row, col

    def depth(self, points) -> np.ndarray:
        """Distance along the viewing direction from the camera, m (see :meth:`project`)."""
        return self.project(points, depth=True)[2]

    @property
    def image_center_world(self) -> np.ndarray:
        """World point of the image centre in the object plane (the principal point)."""
        rows, cols = self.image_shape
        return self.pixel_to_world(0.5 * rows, 0.5 * cols)

    def pixel_to_world(self, rows, cols) -> np.ndarray:
        """Continuous pixel coordinates -> world points (..., 3) in the object plane."""
        r = np.asarray(rows, dtype=float)[..., None]
        c = np.asarray(cols, dtype=float)[..., None]
        return self.image_origin + (c * self.e_col + r * self.e_row) * self.pixel_size_m

    def pixel_centers(self) -> tuple[np.ndarray, np.ndarray]:
        """(rows, cols) arrays of shape image_shape holding each pixel's centre coordinate."""
        rows, cols = self.image_shape
        return np.meshgrid(np.arange(rows) + 0.5, np.arange(cols) + 0.5, indexing="ij")

    def camera_rays(self, rows=None, cols=None) -> tuple[np.ndarray, np.ndarray]:
        """World-space rays through continuous pixel coordinates (default: every pixel centre).

        Returns (origins, directions), each (..., 3). Telecentric: directions are all
        ``-camera_dir`` (``-e_normal`` at 90 deg) and the origins lie ``camera_distance_m``
        in front of the object plane. Perspective: origins are the pinhole.
        """
        if rows is None or cols is None:
            rows, cols = self.pixel_centers()
        target = self.pixel_to_world(rows, cols)
        if self.projection == "telecentric":
            origins = target + self.camera_distance_m * self.camera_dir
            dirs = np.broadcast_to(self.forward, origins.shape).copy()
        else:
            origins = np.broadcast_to(self.camera_position, target.shape).copy()
            dirs = target - origins
            dirs /= np.linalg.norm(dirs, axis=-1, keepdims=True)
        return origins, dirs

    def image_extent_mm(self) -> tuple[float, float, float, float]:
        """matplotlib ``extent`` (left, right, bottom, top) in mm relative to the injector:
        horizontal = lateral position along e_col, vertical = axial distance (down positive)."""
        rows, cols = self.image_shape
        r0, c0 = self.injector_px
        p = self.pixel_size_m * 1e3
        return (-c0 * p, (cols - c0) * p, (rows - r0) * p, -r0 * p)

    def describe(self) -> dict:
        """JSON-friendly summary (for sidecars and reports)."""
        f = lambda v: [float(x) for x in np.asarray(v).ravel()]  # noqa: E731
        return {"origin_m": f(self.origin), "e_sheet": f(self.e_sheet), "e_axis": f(self.e_axis),
                "e_normal": f(self.e_normal), "camera_dir": f(self.camera_dir),
                "image_shape": list(self.image_shape), "pixel_size_m": self.pixel_size_m,
                "projection": self.projection, "injector_px": f(self.injector_px),
                "axis_px": f(self.axis_px), "scattering_angle_deg": self.scattering_angle_deg,
                "sheet_axial_range_m": f(self.sheet_axial_range_m),
                "coverage": {k: float(v) for k, v in self.coverage.items()}}


def apply_rotation(v: np.ndarray, m: np.ndarray) -> np.ndarray:
    """``v @ m.T`` for (..., 3) arrays by explicit column arithmetic: a BLAS matmul with an inner
    dimension of 3 is slower and, on a loaded machine, suffers from thread oversubscription."""
    out = np.empty(v.shape, dtype=np.float64)
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    for i in range(3):
        out[..., i] = m[i, 0] * x + m[i, 1] * y + m[i, 2] * z
    return out


def _vec3(v, what: str) -> np.ndarray:
    a = np.asarray(v, dtype=float)
    if a.size != 3:
        raise SceneError(f"{what} must be 3 numbers (x, y, z), got {a.ravel().tolist()}")
    return a.reshape(3)


def _unit(v, what: str) -> np.ndarray:
    v = _vec3(v, what)
    n = float(np.linalg.norm(v))
    if not np.isfinite(n) or n == 0:
        raise SceneError(f"{what} must be a finite non-zero vector, got {v.tolist()}")
    return v / n


def place(scene: SceneSpec | None, cloud=None, *, origin=None, axis=None,
          check: bool = True) -> SceneGeometry:
    """Put ``scene`` in world coordinates for ``cloud`` (a ParcelCloud, or None).

    The injector origin and spray axis come from (first found): the ``origin``/``axis``
    arguments, the scene's ``[placement]``, the cloud's ``origin``/``axis``. With ``check``
    (default), an empty cloud, or a cloud none of whose droplets lie in the camera's view or
    in the light sheet, raises SceneError before any work is done; a cloud partly outside the
    view gives a warning. ``coverage`` reports fractions weighted by n d^2 (scattering
    cross-section proxy).
    """
    scene = scene if scene is not None else default_scene()
    src_scene = scene.source
    src_cloud = getattr(cloud, "source", "<no cloud>")
    o = origin if origin is not None else scene.placement.origin_m
    a = axis if axis is not None else scene.placement.axis
    if o is None and cloud is not None:
        o = cloud.origin
    if a is None and cloud is not None:
        a = cloud.axis
    if o is None or a is None:
        missing = " and ".join(n for n, v in (("origin", o), ("axis", a)) if v is None)
        raise SceneError(
            f"{src_cloud}: the snapshot does not state the injector {missing}; set them in the "
            f"scene file {src_scene} as [placement] origin_m = [x, y, z] (m) and axis = "
            "[ax, ay, az], or pass origin=/axis= to place()")
    o = _vec3(o, f"{src_scene}: placement origin")
    if not np.isfinite(o).all():
        raise SceneError(f"{src_scene}: placement origin must be finite, got {o.tolist()}")
    e_axis = _unit(a, f"{src_scene}: placement axis")
    if scene.sheet.direction is not None:
        e_sheet = _unit(scene.sheet.direction, f"{src_scene}: sheet.direction")
        c = float(e_sheet @ e_axis)
        if abs(c) > 1e-3:
            raise SceneError(
                f"{src_scene}: sheet.direction {list(scene.sheet.direction)} is not "
                f"perpendicular to the spray axis {e_axis.tolist()} (cos = {c:.4f}); the sheet "
                "plane must contain the axis")
        e_sheet = e_sheet - c * e_axis
        e_sheet /= np.linalg.norm(e_sheet)
    else:
        e_sheet = default_sheet_direction(e_axis)
    e_normal = np.cross(e_sheet, e_axis)
    e_normal /= np.linalg.norm(e_normal)

    cam = scene.camera
    th = math.radians(cam.scattering_angle_deg)
    if cam.scattering_angle_deg == 90.0:
        camera_dir = e_normal.copy()  # exact, no cos(pi/2) = 6e-17 residue
    else:
        camera_dir = math.cos(th) * e_sheet + math.sin(th) * e_normal
    e_row = e_axis.copy()
    e_col = np.cross(camera_dir, e_axis)
    e_col /= np.linalg.norm(e_col)
    rows, cols = cam.image_shape
    pix = cam.pixel_size_m
    sheet_center = o + scene.sheet.offset_m * e_normal
    r_inj = cam.injector_in_frame[1] * rows
    c_inj = cam.injector_in_frame[0] * cols
    # Object plane: through sheet_center, perpendicular to camera_dir. Injector's foot in it:
    foot = o + ((sheet_center - o) @ camera_dir) * camera_dir
    image_origin = foot - (c_inj * e_col + r_inj * e_row) * pix
    center = image_origin + (0.5 * cols * e_col + 0.5 * rows * e_row) * pix
    camera_position = center + cam.distance_m * camera_dir

    # Sheet axial extent; default centred on the field of view's axial extent.
    if scene.sheet.axial_center_m is not None:
        ac = scene.sheet.axial_center_m
    else:
        ac = (0.5 * rows - r_inj) * pix
    half = 0.5 * scene.sheet.height_m
    axis_px = np.array([1.0, 0.0])  # e_axis is always along +row (e_row = e_axis)

    geom = SceneGeometry(
        scene=scene, origin=o, e_sheet=e_sheet, e_axis=e_axis, e_normal=e_normal,
        sheet_center=sheet_center, sheet_axial_range_m=(ac - half, ac + half),
        camera_dir=camera_dir, e_col=e_col, e_row=e_row, image_origin=image_origin,
        image_shape=(rows, cols), pixel_size_m=pix, projection=cam.projection,
        camera_position=camera_position, camera_distance_m=cam.distance_m,
        injector_px=(float(r_inj), float(c_inj)), axis_px=axis_px,
        scattering_angle_deg=cam.scattering_angle_deg)
    if cam.projection == "perspective":
        r, c = geom.project(o[None])
        object.__setattr__(geom, "injector_px", (float(r[0]), float(c[0])))
    for arr in (o, e_sheet, e_axis, e_normal, sheet_center, camera_dir, e_col, e_row,
                image_origin, camera_position, axis_px):
        arr.setflags(write=False)

    if cloud is not None and check:
        cloud.require_nonempty("image")
        w = cloud.count * cloud.diameter**2
        wsum = float(w.sum())
        r, c = geom.project(cloud.position)
        in_view = (r >= 0) & (r < rows) & (c >= 0) & (c < cols)
        in_sheet = geom.sheet_irradiance(cloud.position) > 0
        cov = {"in_view": float(w[in_view].sum() / wsum),
               "in_sheet": float(w[in_sheet].sum() / wsum),
               "in_view_and_sheet": float(w[in_view & in_sheet].sum() / wsum)}
        object.__setattr__(geom, "coverage", cov)
        if not in_view.any():
            raise SceneError(
                f"{src_cloud}: no parcel lies inside the camera's field of view "
                f"({cols}x{rows} px of {pix * 1e3:g} mm, injector at px {geom.injector_px}); "
                f"check [placement] / camera.injector_in_frame in {src_scene}")
        if not in_sheet.any() and scene.backlight is None:  # DBI scenes need no sheet
            raise SceneError(
                f"{src_cloud}: no parcel lies inside the light sheet (thickness "
                f"{scene.sheet.thickness_m * 1e3:g} mm at offset {scene.sheet.offset_m * 1e3:g}"
                f" mm, axial range {geom.sheet_axial_range_m[0] * 1e3:.4g}.."
                f"{geom.sheet_axial_range_m[1] * 1e3:.4g} mm); check [sheet] in {src_scene}")
        if cov["in_view"] < 0.95:
            warnings.warn(f"{src_cloud}: only {100 * cov['in_view']:.1f} % of the droplets' "
                          "cross-section lies inside the camera's field of view", stacklevel=2)
    return geom
