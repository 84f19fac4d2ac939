"""Hostile input to the CFD metrics (mitsuspray.analysis.cfd): a stray parcel far away.

One test per hostile case; the promises they check are listed in tests/hostile_input.py.
"""

from __future__ import annotations

import numpy as np
import pytest

from mitsuspray.analysis.cfd import projected_liquid_volume
from mitsuspray.io import read_snapshot, sample_case_path
from mitsuspray.parcels import ParcelCloud


def test_stray_parcel_does_not_size_the_plv_image():
    cloud = read_snapshot(sample_case_path(), time=0.001)
    base = projected_liquid_volume(cloud)
    shapes = set()
    for far in (1.0, 100.0, 1e4):
        stray = ParcelCloud(
            position=np.vstack([cloud.position, cloud.origin + far * cloud.axis]),
            diameter=np.append(cloud.diameter, 20e-6), count=np.append(cloud.count, 1.0),
            origin=cloud.origin, axis=cloud.axis, source="stray")
        res = projected_liquid_volume(stray)
        shapes.add(res.image.shape)
        assert res.image.size < 2 * base.image.size  # not 1e4 m / 0.1 mm rows
        assert res.penetration_m == base.penetration_m  # the stray is left out
    assert len(shapes) == 1  # the cost does not depend on how far the stray is
    with pytest.raises(ValueError, match=r"exceeds 40000000 pixels; use a larger pixel_size_m"):
        projected_liquid_volume(cloud, pixel_size_m=1e-6)
