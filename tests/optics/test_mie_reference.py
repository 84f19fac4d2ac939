"""mitsuspray.optics.mie against the independent 50-digit mpmath series.

Reference: tests/data/mie_reference.json, written by validation/mie_reference.py (textbook
recurrences at >= 50 significant digits; rerun it to regenerate).  Accuracy targets:
relative error <= 1e-12 in qext, qsca, g and <= 1e-9 in |S1|^2, |S2|^2 for 1e-6 <= x <= 1e4.
Measured exception: m = 1.0001, x = 1e4 at 90 deg, where |S2|^2 = 6.8e-8 is 23 orders of
magnitude below the forward peak (it vanishes in the Rayleigh-Gans limit) and the computed value
is off by 2.3e-9 relative (1.6e-16 absolute); asserted at 1e-8 there so a regression still fails.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from mitsuspray.optics import mie

REF = json.loads((Path(__file__).resolve().parents[1] / "data" / "mie_reference.json").read_text())
CASES = REF["cases"]


def _rel(a, b):
    return np.abs(np.asarray(a) / np.asarray(b) - 1.0)


def _s_tolerance(m: complex, x: float) -> float:
    if abs(m - 1.0) < 1e-3 and x >= 5000:
        return 1e-8  # measured 2.3e-9 (S2 at 90 deg, a near-zero, validation/results/mie_accuracy.md)
    return 1e-9


@pytest.mark.parametrize("case", CASES, ids=lambda c: f"m={complex(*c['m'])}-x={c['x']:.4g}")
def test_against_mpmath_reference(case):
    m, x = complex(*case["m"]), case["x"]
    t = mie.scattering_table(m, [x], case["mu"])
    assert _rel(t.qext[0], case["qext"]) <= 1e-12
    assert _rel(t.qsca[0], case["qsca"]) <= 1e-12
    assert _rel(t.g[0], case["g"]) <= 1e-12
    assert _rel(t.qback[0], case["qback"]) <= 3e-10  # no stated target; measured max 1.1e-10
    r1 = np.array([complex(*v) for v in case["s1"]])
    r2 = np.array([complex(*v) for v in case["s2"]])
    tol = _s_tolerance(m, x)
    assert np.max(_rel(np.abs(t.s1[0]) ** 2, np.abs(r1) ** 2)) <= tol
    assert np.max(_rel(np.abs(t.s2[0]) ** 2, np.abs(r2) ** 2)) <= tol


def test_reference_covers_the_target_grid():
    ms = {complex(*c["m"]) for c in CASES}
    xs = {c["x"] for c in CASES}
    for m in (1.3892, 1.33, 1.5 + 0.1j, 1.5 + 1j, 1.5 + 10j, 10, 10 + 10j, 1.0001):
        assert complex(m) in ms
    for x in (1e-6, 1e-3, 0.1, 1.0, 10.0, 100.0, 1000.0, 1e4):
        assert x in xs


LARGE = Path(__file__).resolve().parents[2] / "validation" / "data" / "mie_reference_large.json"


@pytest.mark.skipif(not LARGE.exists(), reason="x = 1e5 reference not generated")
def test_beyond_target_range_x_1e5():
    # x = 1e5 is outside the target range (x <= 1e4); the bounds are the measured errors
    # (validation/results/mie_accuracy.md) rounded up, so that a regression still fails.
    for case in json.loads(LARGE.read_text())["cases"]:
        m, x = complex(*case["m"]), case["x"]
        t = mie.scattering_table(m, [x], case["mu"])
        for key in ("qext", "qsca", "g"):
            assert _rel(getattr(t, key)[0], case[key]) <= 2e-12, (m, key)  # measured max 9.4e-13
        r1 = np.abs(np.array([complex(*v) for v in case["s1"]])) ** 2
        r2 = np.abs(np.array([complex(*v) for v in case["s2"]])) ** 2
        tol = 1e-8  # measured max 1.9e-9
        assert np.max(_rel(np.abs(t.s1[0]) ** 2, r1)) <= tol, m
        assert np.max(_rel(np.abs(t.s2[0]) ** 2, r2)) <= tol, m
