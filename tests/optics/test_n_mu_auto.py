"""``[optics] n_mu = "auto"``: the phase-table count chosen from the droplets and the angles.

Reference: the first diffraction minimum located here on miepython's phase function (Prahl),
not the rule's 3.83 / x; the DBI render itself is checked against an independent reference in
``validation/check_dbi_forward_peak.py`` (results in ``validation/results/dbi_forward_peak.md``).
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

import miepython

from mitsuspray.optics import OpticsError, build_optics
from mitsuspray.optics.build import (CONE_CELLS, N_MU_FLOOR, N_MU_MAX, N_MU_STEP, PEAK_CELLS, auto_n_mu,
                                     required_n_mu)
from mitsuspray.scene import SceneError, scene_from_dict

M_REL = 1.389  # isooctane / air at 650 nm


def _first_minimum_rad(x):
    """First local minimum of miepython's unpolarised phase function, by a fine angle scan."""
    th = np.linspace(1e-6, 3 * 3.83 / x, 6001)
    p = miepython.i_unpolarized(M_REL, x, np.cos(th), norm="one")
    i = int(np.flatnonzero((p[1:-1] < p[:-2]) & (p[1:-1] <= p[2:]))[0]) + 1
    return float(th[i])


def _cells(n_mu, theta):
    return (1.0 - math.cos(theta)) / (2.0 / (n_mu - 1))


@pytest.mark.parametrize("x", [250.0, 290.0, 400.0])  # below 225 the floor has the cells
def test_auto_puts_the_cells_across_mieythons_first_lobe_when_a_dbi_edge_is_inside(x):
    th_min = _first_minimum_rad(x)
    # source cone 0.7 first minima, lens half that: the acceptance edges lie inside the lobe
    ts, tl = 0.7 * th_min, 0.35 * th_min
    n, why = auto_n_mu(x, collection_half_angle_rad=ts, lens_half_angle_rad=tl)
    assert why["limited_by"] == "diffraction peak"
    assert (n - 1) % N_MU_STEP == 0 and n % 2 == 1
    # miepython's minimum is within 1 % of 3.83 / x for these x, so the rule's 16 cells hold
    assert _cells(n, th_min) >= 0.98 * PEAK_CELLS
    assert _cells(n - N_MU_STEP, th_min) < 1.02 * PEAK_CELLS  # the smallest such count
    assert required_n_mu(x, collection_half_angle_rad=ts, lens_half_angle_rad=tl)[0] <= n


def test_auto_keeps_the_floor_where_the_peak_shape_is_not_recorded():
    x = 290.0
    th_min = _first_minimum_rad(x)
    assert auto_n_mu(x)[0] == N_MU_FLOOR  # side scatter: no DBI cone, no truncation
    # acceptance edges past two first minima (measured: 100001 within 0.02 % there)
    n, why = auto_n_mu(x, collection_half_angle_rad=2.6 * th_min, lens_half_angle_rad=0.33 * th_min)
    assert (n, why["limited_by"]) == (N_MU_FLOOR, "floor")


def test_auto_gives_a_truncation_angle_its_cells_and_warns_past_the_cap():
    # a narrow cone over a flat peak (x = 20: first minimum 11 deg) needs nothing (measured)
    assert auto_n_mu(20.0, collection_half_angle_rad=math.radians(0.18),
                     lens_half_angle_rad=math.radians(0.18))[0] == N_MU_FLOOR
    n, why = auto_n_mu(20.0, truncation_rad=math.radians(0.2))
    assert why["limited_by"] == "truncation angle" and _cells(n, math.radians(0.2)) >= CONE_CELLS
    with pytest.warns(UserWarning, match=r"\[optics\] n_mu = 'auto'.*above the most, 2000001"):
        n, why = auto_n_mu(5000.0, collection_half_angle_rad=1e-4, lens_half_angle_rad=0.5e-4)
    assert n == N_MU_MAX and why["needed"] > N_MU_MAX


def _scene(n_mu=None, backlight=True, **optics):
    d = {"name": "n_mu_test", "wavelength_nm": 650.0,
         "camera": {"resolution": [8, 8], "field_of_view_mm": 6.0, "injector_in_frame": [0.5, 0.5]},
         "fuel": {"name": "isooctane"}, "optics": {"sub_diameters": 1, **optics}}
    if n_mu is not None:
        d["optics"]["n_mu"] = n_mu
    if backlight:
        d["backlight"] = {"source_diameter_mm": 200.0, "source_distance_mm": 100.0,
                          "emission_half_angle_deg": 0.5, "lens_half_angle_deg": 0.25}
    return scene_from_dict(d, "n_mu_test.toml")


def test_build_optics_takes_the_count_from_the_diameters_and_the_backlight():
    sc = _scene()  # "auto" is the default
    assert sc.optics.n_mu == "auto"
    d = np.full(4, 60e-6)
    t = build_optics(sc, d, n_bins=1)
    x = math.pi * 60e-6 * sc.n_medium() / 650e-9
    want = auto_n_mu(x, collection_half_angle_rad=math.radians(0.5),
                     lens_half_angle_rad=math.radians(0.25))[0]
    assert len(t.mu) == want == 400_001
    assert t.info["n_mu_rule"]["limited_by"] == "diffraction peak"
    assert len(build_optics(sc, np.full(4, 5e-6), n_bins=1).mu) == N_MU_FLOOR  # a flat peak
    assert len(build_optics(_scene(backlight=False), d, n_bins=1).mu) == N_MU_FLOOR
    t = build_optics(_scene(4001), d, n_bins=1)  # an explicit count is kept
    assert len(t.mu) == 4001 and t.info["n_mu_rule"] == {"setting": 4001}


@pytest.mark.parametrize("bad", ["foo", -5, 0, 2.5, 3_000_001, True])
def test_bad_n_mu_names_the_key(bad):
    with pytest.raises(SceneError, match=r"optics\.n_mu"):
        _scene(bad)


@pytest.mark.parametrize("bad", ["foo", -5, 2.5, [3]])
def test_build_optics_rejects_a_bad_n_mu(bad):
    with pytest.raises(OpticsError, match="n_mu"):
        build_optics((M_REL, 650e-9, 1.0), [10e-6], n_bins=1, n_mu=bad)


def test_auto_truncation_scene_parses_and_builds_its_cells():
    # an explicit 1001 puts 2 deg inside the last cell (refused at parse); "auto" refines
    with pytest.raises(SceneError, match="forward_truncation_deg"):
        _scene(1001, backlight=False, forward_truncation_deg=2.0)
    sc = _scene("auto", backlight=False, forward_truncation_deg=0.5)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        t = build_optics(sc, np.full(2, 20e-6), n_bins=1)
    assert _cells(len(t.mu), math.radians(0.5)) >= CONE_CELLS and t.truncation_deg == 0.5
