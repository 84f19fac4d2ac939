"""Raw-CFD metrics: mass penetration, ECN PLV, parcel cone angle, summary.

Reference values are constructed analytically (parcels placed where the answer is known
by hand) or come from the sample's manifest, computed by the sample helper's separate
script and by sprayFoam itself (log.sprayFoam)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from mitsuspray.analysis.cfd import (cone_angle_from_parcels, liquid_penetration,
                                    projected_liquid_volume, summary)
from mitsuspray.io import read_case, sample_case_path, sample_dir
from mitsuspray.parcels import ParcelCloud, ParcelDataError


def line_cloud(s, origin=(1.0, 2.0, 3.0), axis=(0.0, -1.0, 0.0), d=20e-6, count=None, lateral=None):
    o, a = np.asarray(origin), np.asarray(axis) / np.linalg.norm(axis)
    pos = o + np.outer(s, a)
    if lateral is not None:
        pos = pos + lateral
    n = len(s)
    return ParcelCloud(position=pos, diameter=np.broadcast_to(d, n), count=np.ones(n) if count is None else count,
                       origin=origin, axis=axis)


def test_penetration_equal_mass_line():
    # 100 equal-mass parcels at 1..100 mm: 99 % of the mass lies within 99 mm (by hand)
    cl = line_cloud(np.arange(1, 101) * 1e-3)
    assert liquid_penetration(cl) == pytest.approx(0.099, rel=1e-12)
    assert liquid_penetration(cl, 0.5) == pytest.approx(0.050, rel=1e-12)
    assert liquid_penetration(cl, 1.0) == pytest.approx(0.100, rel=1e-12)
    # a heavy parcel dominates: parcel at 10 mm holds 99.9 % of the mass
    count = np.ones(100)
    count[9] = 1e5
    assert liquid_penetration(line_cloud(np.arange(1, 101) * 1e-3, count=count)) == pytest.approx(0.010)


def test_penetration_errors():
    cl = line_cloud(np.arange(1, 11) * 1e-3)
    for bad in (0.0, 1.5, -0.1):
        with pytest.raises(ValueError, match="fraction"):
            liquid_penetration(cl, bad)
    anon = ParcelCloud(position=cl.position, diameter=cl.diameter, count=cl.count, source="x.csv")
    with pytest.raises(ParcelDataError, match="x.csv: injector origin/axis unknown"):
        liquid_penetration(anon)
    assert liquid_penetration(anon, origin=(1, 2, 3), axis=(0, -2, 0)) == pytest.approx(0.010)
    empty = ParcelCloud(position=np.zeros((0, 3)), diameter=[], count=[], origin=(0, 0, 0), axis=(0, 0, 1))
    with pytest.raises(ParcelDataError, match="no parcels"):
        liquid_penetration(empty)
    # a reversed axis put the liquid at -1..-10 mm: refused, not a negative penetration
    with pytest.raises(ParcelDataError, match=r"upstream of the injector .*penetration -0.001 m\); check the origin"):
        liquid_penetration(cl, axis=(0, 1, 0))
    assert liquid_penetration(line_cloud(np.zeros(3))) == 0.0  # all at the nozzle: 0, not an error


def test_plv_single_parcel_and_conservation():
    p = 1e-4
    cl = line_cloud(np.array([5.05e-3]), origin=(0, 0, 0), axis=(0, 0, 1), d=50e-6, count=np.array([3.0]))
    v_mm3 = 3 * np.pi / 6 * (50e-3) ** 3  # droplet volume in mm^3
    res = projected_liquid_volume(cl, line_of_sight=(1, 0, 0), pixel_size_m=p, smoothing_sigma_m=None)
    assert res.image.max() == pytest.approx(v_mm3 / (0.1 * 0.1), rel=1e-12)  # mm^3 per (0.1 mm)^2
    rng = np.random.default_rng(0)
    n = 500
    cloud = ParcelCloud(position=rng.normal(0, 2e-3, (n, 3)) + [0, 0, 0.01], diameter=rng.uniform(5e-6, 30e-6, n),
                        count=rng.uniform(1, 50, n), origin=(0, 0, 0), axis=(0, 0, 1))
    total_mm3 = float(np.sum(cloud.count * np.pi / 6 * (cloud.diameter * 1e3) ** 3))
    for sigma in (None, 2.5e-4):
        img = projected_liquid_volume(cloud, pixel_size_m=p, smoothing_sigma_m=sigma).image
        assert img.sum() * 0.01 == pytest.approx(total_mm3, rel=1e-10)


def test_plv_threshold_penetration_by_construction():
    # parcels on the axis at pixel centres (k+0.5) p, PLV_k = (100-k) 1e-4 + 0.5e-4 mm^3/mm^2:
    # 2e-3 is crossed half-way between k=80 and 81 -> 81 p; 0.2e-3 between 98 and 99 -> 99 p
    p = 1e-4
    k = np.arange(100)
    plv = (100 - k) * 1e-4 + 0.5e-4
    vol_m3 = plv * (0.1 * 0.1) * 1e-9
    d = (6 * vol_m3 / np.pi) ** (1 / 3)
    cl = ParcelCloud(position=np.column_stack([np.zeros(100), np.zeros(100), (k + 0.5) * p]), diameter=d,
                     count=np.ones(100), origin=(0, 0, 0), axis=(0, 0, 1))
    res = projected_liquid_volume(cl, line_of_sight=(0, 1, 0), pixel_size_m=p, smoothing_sigma_m=None)
    assert res.penetration_m[2e-3] == pytest.approx(81 * p, rel=1e-9)
    assert res.penetration_m[0.2e-3] == pytest.approx(99 * p, rel=1e-9)
    with pytest.raises(ValueError, match="parallel"):
        projected_liquid_volume(cl, line_of_sight=(0, 0, 1))


def test_cone_angle_by_construction():
    # all parcels on a cone of 10 deg half-angle -> full angle 20 deg
    n = 400
    s = np.linspace(1e-3, 40e-3, n)
    phi = np.linspace(0, 2 * np.pi, n, endpoint=False)
    r = s * np.tan(np.radians(10))
    pos = np.column_stack([r * np.cos(phi), r * np.sin(phi), s])
    cl = ParcelCloud(position=pos, diameter=np.full(n, 1e-5), count=np.ones(n), origin=(0, 0, 0), axis=(0, 0, 1))
    assert cone_angle_from_parcels(cl) == pytest.approx(20.0, rel=1e-9)
    # 90 % of the mass on the axis, 10 % on a 15 deg cone: the 95 % cone is 30 deg, the 85 % cone 0
    on_axis = np.column_stack([np.zeros(n), np.zeros(n), s])
    r15 = s * np.tan(np.radians(15))
    cone = np.column_stack([r15 * np.cos(phi), r15 * np.sin(phi), s])
    mix = ParcelCloud(position=np.r_[on_axis, cone], diameter=np.full(2 * n, 1e-5),
                      count=np.r_[np.full(n, 9.0), np.ones(n)], origin=(0, 0, 0), axis=(0, 0, 1))
    assert cone_angle_from_parcels(mix) == pytest.approx(30.0, rel=1e-9)
    assert cone_angle_from_parcels(mix, fraction=0.85) == pytest.approx(0.0, abs=1e-12)
    with pytest.raises(ValueError, match="window"):
        cone_angle_from_parcels(cl, window=(0.6, 0.1))


def test_sample_penetration_and_summary_vs_manifest():
    man = json.loads((sample_dir() / "manifest.json").read_text())
    case = read_case(sample_case_path())
    for entry in man["times"]:
        cl = case.snapshot(entry["time_s"])
        assert liquid_penetration(cl, 0.99) == pytest.approx(entry["pen99_axial_m"], rel=1e-7)
        assert liquid_penetration(cl, 0.95) == pytest.approx(entry["pen95_axial_m"], rel=1e-7)
        s = summary(cl)
        assert s["d10_m"] == pytest.approx(entry["openfoam_log"]["d10_m"], rel=1e-7)  # sprayFoam's log
        assert s["d32_m"] == pytest.approx(entry["openfoam_log"]["d32_m"], rel=1e-7)
        assert s["n_parcels"] == entry["parcels"] and s["pen99_m"] == pytest.approx(entry["pen99_axial_m"], rel=1e-7)
        # ECN PLV penetrations against the continuous Gaussian-kernel PLV evaluated here
        # without pixel binning; the 0.1 mm pixels of the binned field shift the crossing
        # by up to 0.42 of a pixel on these snapshots
        ref = _plv_penetration_continuous(cl, (0.2e-3, 2e-3))
        for thr, want in ref.items():
            assert s[f"plv_pen_{thr:g}_m"] == pytest.approx(want, abs=0.6e-4), thr
        assert s["plv_pen_0.0002_m"] > s["plv_pen_0.002_m"]  # a lower threshold reaches farther
        assert s["cone_angle_deg"] == pytest.approx(_cone_angle_reference(cl), rel=1e-12)


def _plv_penetration_continuous(cloud, thresholds_mm, sigma=0.25e-3, step=0.025e-3):
    """{threshold: farthest axial distance (m) where the lateral maximum of the PLV
    (mm^3/mm^2) reaches it}, the PLV being sum_i V_i G(s - s_i) G(t - t_i) with a 2-D Gaussian
    of ``sigma`` (the ECN smoothing) evaluated on a fine grid (``step`` axially, twice that
    laterally) over the last 30 % of the spray, line of sight perpendicular to the axis as in
    ``summary``."""
    a = cloud.axis / np.linalg.norm(cloud.axis)
    los = np.cross(a, np.eye(3)[int(np.argmin(np.abs(a)))])
    los /= np.linalg.norm(los)
    rel = cloud.position - cloud.origin
    si, ti = rel @ a, rel @ np.cross(a, los)
    v = cloud.count * np.pi / 6 * cloud.diameter**3  # m^3
    near = si > 0.7 * si.max() - 4 * sigma  # parcels that reach the last 30 %
    si, ti, v = si[near], ti[near], v[near]
    sg = np.arange(0.7 * si.max(), si.max() + 4 * sigma, step)
    tg = np.arange(ti.min() - 4 * sigma, ti.max() + 4 * sigma, 2 * step)
    g = lambda x, xi: np.exp(-0.5 * ((x[:, None] - xi[None, :]) / sigma) ** 2) / (np.sqrt(2 * np.pi) * sigma)  # noqa: E731
    prof = (((g(sg, si) * v) @ g(tg, ti).T) * 1e3).max(axis=1)  # m^3/m^2 -> mm^3/mm^2
    out = {}
    for thr in thresholds_mm:
        i = int(np.nonzero(prof >= thr)[0].max())
        out[thr] = float(sg[i] + (prof[i] - thr) / (prof[i] - prof[i + 1]) * step)
    return out


def _cone_angle_reference(cloud):
    """Full cone angle (deg) by the documented definition, written for the test: parcels at
    10-60 % of the 99 % mass penetration, the 95 % liquid-mass quantile of atan(r / s), x 2."""
    a = cloud.axis / np.linalg.norm(cloud.axis)
    rel = cloud.position - cloud.origin
    s = rel @ a
    r = np.linalg.norm(rel - s[:, None] * a, axis=1)
    w = cloud.count * cloud.diameter**3

    def quantile(values, weights, f):
        o = np.argsort(values, kind="stable")
        cum = np.cumsum(weights[o])
        return values[o][np.nonzero(cum >= f * cum[-1] * (1 - 1e-12))[0][0]]

    pen = quantile(s, w, 0.99)
    sel = (s > 0.1 * pen) & (s <= 0.6 * pen)
    return float(np.degrees(2 * quantile(np.arctan2(r[sel], s[sel]), w[sel], 0.95)))
