"""Checks every snapshot reader applies to the values it read."""

from __future__ import annotations

import numpy as np

from mitsuspray.io.common import SnapshotReadError

__all__ = ["check_values"]


def check_values(arr, path, name, positive=False, nonneg=False) -> None:
    """Raise :class:`SnapshotReadError` naming ``path`` and field ``name`` unless every value of
    ``arr`` (one row per parcel) is finite, and > 0 (``positive``) or >= 0 (``nonneg``)."""
    bad = ~np.isfinite(arr)
    if bad.any():
        i = int(np.argwhere(bad.reshape(len(arr), -1).any(axis=1))[0, 0])
        raise SnapshotReadError(
            f"{path}: field {name!r} has {int(bad.sum())} non-finite value(s) (first at parcel {i}); "
            "expected finite numbers")
    if positive and (arr <= 0).any():
        i = int(np.argmax(arr <= 0))
        raise SnapshotReadError(f"{path}: field {name!r} must be > 0; parcel {i} has {float(arr[i])!r}")
    if nonneg and (arr < 0).any():
        i = int(np.argmax(arr < 0))
        raise SnapshotReadError(f"{path}: field {name!r} must be >= 0; parcel {i} has {float(arr[i])!r}")
