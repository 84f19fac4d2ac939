"""The synthetic spray: the droplet D32 it is asked for, and bad arguments named."""

import numpy as np
import pytest

from mitsuspray.synthetic import synthetic_spray


def _d32(cloud):  # Sauter mean of the droplets, computed here from the parcels
    return float(np.sum(cloud.count * cloud.diameter**3) / np.sum(cloud.count * cloud.diameter**2))


@pytest.mark.parametrize("want", [5e-6, 15e-6, 30e-6])
def test_droplet_d32_is_the_one_asked_for(want):
    c = synthetic_spray(5000, droplet_d32_m=want, seed=3)
    assert _d32(c) == pytest.approx(want, rel=1e-9)
    # the older size parameter keeps its spray: equal-mass parcels make the droplets' D32 the
    # parcels' harmonic mean, exp(-3 ln^2 sigma_g) of the log-normal's parcel D32 (analytic;
    # the spatial size scaling of +-30 % moves it by a few per cent)
    ratio = _d32(synthetic_spray(5000, d32_m=want, seed=3)) / want
    assert ratio == pytest.approx(np.exp(-3 * np.log(1.6) ** 2), rel=0.05)


@pytest.mark.parametrize("kw, name", [
    ({"n_parcels": 10.5}, "n_parcels"), ({"n_parcels": True}, "n_parcels"), ({"seed": -1}, "seed"),
    ({"d32_m": 0.0}, "d32_m"), ({"d32_m": 15.0}, "d32_m"), ({"cone_angle_deg": 180.0}, "cone_angle_deg"),
    ({"cone_angle_deg": -20.0}, "cone_angle_deg"), ({"penetration_m": -0.04}, "penetration_m"),
    ({"axis": (0, 1)}, "axis"), ({"axis": (0, 0, 0)}, "axis"), ({"origin": (0, 0, np.nan)}, "origin"),
    ({"droplet_d32_m": 1.0}, "droplet_d32_m"),
])
def test_bad_arguments_are_named(kw, name):
    with pytest.raises(ValueError, match=name):
        synthetic_spray(**{"n_parcels": 100, **kw})
