"""ParcelCloud: one Lagrangian spray snapshot as validated NumPy arrays (SI units).

A parcel stands for ``count`` droplets of one ``diameter`` at one ``position``.
OpenFOAM calls ``count`` ``nParticle``; it is a float and may be below one.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mitsuspray import _lazy

spatial = _lazy.load("scipy.spatial")

__all__ = ["ParcelDataError", "EmptyCloudError", "ParcelCloud", "median_spacing"]


class ParcelDataError(ValueError):
    """Parcel data that cannot describe a spray (names the source and the field)."""


class EmptyCloudError(ParcelDataError):
    """A cloud without parcels given to a stage that needs some (the one error for it)."""


def _as_array(name: str, value: Any, source: str, shape_tail: tuple[int, ...]) -> np.ndarray:
    try:
        arr = np.ascontiguousarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ParcelDataError(f"{source}: field {name!r} is not numeric ({exc})") from None
    if arr.ndim != 1 + len(shape_tail) or arr.shape[1:] != shape_tail:
        want = "(N," + ",".join(str(s) for s in shape_tail) + ")" if shape_tail else "(N,)"
        raise ParcelDataError(f"{source}: field {name!r} has shape {arr.shape}, expected {want}")
    bad = ~np.isfinite(arr)
    if bad.any():
        idx = int(np.argwhere(bad.reshape(len(arr), -1).any(axis=1))[0, 0])
        raise ParcelDataError(
            f"{source}: field {name!r} has {int(bad.sum())} non-finite value(s) "
            f"(first at parcel {idx}: {arr[idx].tolist()!r})"
        )
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class ParcelCloud:
    """A spray snapshot: parcels with positions, diameters and droplet counts.

    Attributes
    ----------
    position : (N, 3) array, m
    diameter : (N,) array, m, > 0
    count : (N,) array, droplets per parcel (OpenFOAM ``nParticle``), > 0
    velocity : (N, 3) array, m/s, optional
    temperature : (N,) array, K, optional
    density : (N,) array, liquid density kg/m^3, optional
    time : float, s (the solver's time of the snapshot; readers put the time after start
        of injection in ``metadata['time_after_soi_s']`` where they know it)
    source : str, where the data came from (file or case path)
    origin : (3,) array, m, injector position, optional
    axis : (3,) unit vector, spray axis (injection direction), optional
    liquid_density : float, kg/m^3, used for mass when ``density`` is absent
    """

    position: np.ndarray
    diameter: np.ndarray
    count: np.ndarray
    velocity: np.ndarray | None = None
    temperature: np.ndarray | None = None
    density: np.ndarray | None = None
    time: float = 0.0
    source: str = "<memory>"
    origin: np.ndarray | None = None
    axis: np.ndarray | None = None
    liquid_density: float = 690.0  # isooctane at 20 degC, kg/m^3
    metadata: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        src = self.source
        pos = _as_array("position", self.position, src, (3,))
        n = len(pos)
        set_ = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731
        set_("position", pos)
        for name in ("diameter", "count"):
            arr = _as_array(name, getattr(self, name), src, ())
            if len(arr) != n:
                raise ParcelDataError(f"{src}: field {name!r} has {len(arr)} values, position has {n}")
            if n and (arr <= 0).any():
                i = int(np.argmax(arr <= 0))
                raise ParcelDataError(
                    f"{src}: field {name!r} must be > 0; parcel {i} has {float(arr[i])!r}"
                )
            set_(name, arr)
        for name, tail in (("velocity", (3,)), ("temperature", ()), ("density", ())):
            value = getattr(self, name)
            if value is None:
                continue
            arr = _as_array(name, value, src, tail)
            if len(arr) != n:
                raise ParcelDataError(f"{src}: field {name!r} has {len(arr)} values, position has {n}")
            if name in ("temperature", "density") and n and (arr <= 0).any():
                i = int(np.argmax(arr <= 0))
                raise ParcelDataError(f"{src}: field {name!r} must be > 0; parcel {i} has {float(arr[i])!r}")
            set_(name, arr)
        if self.origin is not None:
            set_("origin", _as_array("origin", np.reshape(self.origin, (1, 3)), src, (3,))[0])
        if self.axis is not None:
            a = _as_array("axis", np.reshape(self.axis, (1, 3)), src, (3,))[0]
            norm = float(np.linalg.norm(a))
            if norm == 0:
                raise ParcelDataError(f"{src}: field 'axis' is the zero vector")
            a = a / norm
            a.setflags(write=False)
            set_("axis", a)
        if not np.isfinite(self.time):
            raise ParcelDataError(f"{src}: field 'time' is not finite")
        if not (self.liquid_density > 0):
            raise ParcelDataError(f"{src}: field 'liquid_density' must be > 0")

    # --- size -------------------------------------------------------------
    def __len__(self) -> int:
        return len(self.diameter)

    @property
    def n_parcels(self) -> int:
        return len(self.diameter)

    @property
    def n_droplets(self) -> float:
        """Total number of droplets, sum of ``count``."""
        return float(self.count.sum())

    # --- derived quantities -------------------------------------------------
    @property
    def droplet_volume(self) -> np.ndarray:
        """Volume of one droplet of each parcel, m^3."""
        return np.pi / 6.0 * self.diameter**3

    @property
    def parcel_mass(self) -> np.ndarray:
        """Liquid mass of each parcel, kg (count x droplet volume x density)."""
        rho = self.density if self.density is not None else self.liquid_density
        return self.count * self.droplet_volume * rho

    @property
    def liquid_mass(self) -> float:
        """Total liquid mass, kg."""
        return float(self.parcel_mass.sum())

    @property
    def sauter_mean_diameter(self) -> float:
        """D32 = sum(n d^3) / sum(n d^2), m. NaN for an empty cloud."""
        if len(self) == 0:
            return float("nan")
        return float(np.sum(self.count * self.diameter**3) / np.sum(self.count * self.diameter**2))

    d32 = sauter_mean_diameter

    def injector(self) -> tuple[np.ndarray, np.ndarray]:
        """(origin, axis) of the spray; raises if the source did not state them."""
        if self.origin is None or self.axis is None:
            raise ParcelDataError(
                f"{self.source}: injector origin/axis unknown; pass origin= and axis= "
                "(or read an OpenFOAM case whose injection model states them)"
            )
        return self.origin, self.axis

    def subset(self, mask: np.ndarray) -> "ParcelCloud":
        """A new cloud holding the parcels selected by a boolean mask or index array."""
        pick = lambda a: None if a is None else a[mask]  # noqa: E731
        return ParcelCloud(
            position=self.position[mask], diameter=self.diameter[mask], count=self.count[mask],
            velocity=pick(self.velocity), temperature=pick(self.temperature),
            density=pick(self.density), time=self.time, source=self.source,
            origin=self.origin, axis=self.axis, liquid_density=self.liquid_density,
            metadata=dict(self.metadata),
        )

    def require_nonempty(self, task: str | None = None) -> None:
        """Raise :class:`EmptyCloudError` when the cloud holds no parcels; ``task`` (e.g.
        "render") completes the message "nothing to <task>"."""
        if len(self) == 0:
            tail = f"; nothing to {task}" if task else ""
            raise EmptyCloudError(f"{self.source}: the cloud holds no parcels{tail}")

    def __repr__(self) -> str:
        if len(self) == 0:
            return f"ParcelCloud(0 parcels, t={self.time:g} s, source={self.source!r})"
        return (
            f"ParcelCloud({len(self)} parcels, {self.n_droplets:.3g} droplets, "
            f"t={self.time:g} s, D32={self.d32 * 1e6:.3g} um, source={self.source!r})"
        )


def median_spacing(position: np.ndarray, n_sample: int = 20000, seed: int = 0, tree=None, *,
                   exclude_coincident: bool = False) -> float:
    """Median nearest-neighbour distance of the parcels.

    Parameters
    ----------
    position : numpy.ndarray
        (N, 3) parcel positions. [m]
    n_sample : int, default 20000
        Query parcels drawn at random for larger clouds; the KD-tree holds all parcels, so each
        distance is exact and only the median is estimated.
    seed : int, default 0
        Seed of the query-parcel sample.
    tree : scipy.spatial.cKDTree, optional
        A tree over ``position`` to reuse.
    exclude_coincident : bool, default False
        Drop query parcels whose nearest neighbour sits at distance 0 (the result is 0.0 when
        every one does); by default coincident parcels count as neighbours at distance 0.

    Returns
    -------
    float
        Median distance to the nearest other parcel (NaN for fewer than 2 parcels). [m]
    """
    pos = np.asarray(position, dtype=np.float64)
    if len(pos) < 2:
        return float("nan")
    q = pos
    if len(pos) > n_sample:
        q = pos[np.random.default_rng(seed).choice(len(pos), n_sample, replace=False)]
    if tree is None:
        tree = spatial.cKDTree(pos, balanced_tree=False, compact_nodes=False)
    d, _ = tree.query(q, k=[2], workers=-1)
    d = d[:, 0]
    if exclude_coincident:
        d = d[d > 0]
        if d.size == 0:
            return 0.0
    return float(np.median(d))
