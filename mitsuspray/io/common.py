"""What every reader shares: the CFD field names, the required fields, the read error and
:class:`Case`, the time series a reader opens."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Callable, Iterator

from mitsuspray.parcels import ParcelCloud, ParcelDataError
from mitsuspray.io.times import same_time

__all__ = ["FIELD_MAP", "REQUIRED_FIELDS", "SnapshotReadError", "Case", "check_single_time"]

#: OpenFOAM's Lagrangian field names (used by its VTK and EnSight exports too) ->
#: :class:`~mitsuspray.parcels.ParcelCloud` attributes; ``d`` and ``nParticle`` are required.
FIELD_MAP = {"d": "diameter", "nParticle": "count", "U": "velocity", "T": "temperature", "rho": "density"}
#: The fields every snapshot must hold.
REQUIRED_FIELDS = ("d", "nParticle")


class SnapshotReadError(ParcelDataError):
    """A snapshot that cannot be read (names the file, the field and what was expected).

    Subclass of :class:`mitsuspray.parcels.ParcelDataError` and thus of ``ValueError``.
    """


def check_single_time(cloud: ParcelCloud, t) -> ParcelCloud:
    if t is not None and not same_time(cloud.time, float(t)):
        raise SnapshotReadError(f"{cloud.source}: holds only time {cloud.time:g} s, not {t:g} s")
    return cloud


class Case:
    """A time series of snapshots read lazily, in time order.

    Attributes
    ----------
    path : Path read.
    format : reader name.
    times : ascending list of snapshot times, s.
    """

    def __init__(self, path, fmt: str, times: list[float], loader: Callable[[float | None], ParcelCloud],
                 info: dict | None = None):
        self.path = Path(path)
        self.format = fmt
        try:
            self.times = sorted(float(t) for t in times)
        except (TypeError, ValueError):
            raise SnapshotReadError(f"{path}: the {fmt} reader gave snapshot times that are not numbers: "
                                    f"{times!r}") from None
        bad = [t for t in self.times if not math.isfinite(t)]
        if bad:
            raise SnapshotReadError(f"{path}: the {fmt} reader gave non-finite snapshot times {bad}")
        twice = [b for a, b in zip(self.times, self.times[1:]) if same_time(a, b)]
        if twice:
            raise SnapshotReadError(f"{path}: the {fmt} reader gave the snapshot time {twice[0]:g} s twice")
        if not callable(loader):
            raise SnapshotReadError(f"{path}: the {fmt} reader gave no snapshot loader")
        self._loader = loader
        self.info = dict(info or {})

    def snapshot(self, time: float | None = None) -> ParcelCloud:
        """The snapshot at ``time`` (s); when None, the reader's default (the latest, or the time a
        path names). What the reader gives is checked: a :class:`ParcelCloud` (of that time)."""
        cloud = self._loader(time)
        if not isinstance(cloud, ParcelCloud):
            raise SnapshotReadError(f"{self.path}: the {self.format} reader gave {type(cloud).__name__} for the "
                                    f"snapshot at {'the latest time' if time is None else f'{time:g} s'}, "
                                    "not a ParcelCloud")
        if time is not None and cloud.time is not None and math.isfinite(cloud.time) and \
                not same_time(cloud.time, float(time)):
            raise SnapshotReadError(f"{self.path}: the {self.format} reader gave a snapshot of time {cloud.time:g} s "
                                    f"when asked for {float(time):g} s")
        return cloud

    def __iter__(self) -> Iterator[ParcelCloud]:
        for t in self.times:
            yield self.snapshot(t)

    def __len__(self) -> int:
        return len(self.times)

    def __repr__(self) -> str:
        span = f"{self.times[0]:g}..{self.times[-1]:g} s" if self.times else "no times"
        return f"Case({self.format}, {len(self.times)} times, {span}, path={str(self.path)!r})"
