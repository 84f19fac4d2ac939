"""The `mitsuspray mie` and `mitsuspray figure mie-intensity` commands."""

from __future__ import annotations

import json
import math

import miepython  # peer library, in the [test] extra
import numpy as np
import pytest

from mitsuspray import cli


def test_cli_mie_json(capsys):
    rc = cli.main(["mie", "--m", "1.3892", "--wavelength-nm", "650", "--diameter-um", "10",
                   "--angles-deg", "0,90,180", "--json"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    x = math.pi * 10e-6 / 650e-9
    assert out["x"] == pytest.approx(x, rel=1e-14)
    # Reference: the peer library miepython 3 on the same droplet (|S|^2 in Bohren & Huffman's
    # normalisation = miepython's norm="wiscombe"; phase function norm="one", 1/sr).
    qext, qsca, qback, g = miepython.efficiencies_mx(1.3892, x)
    assert out["qext"] == pytest.approx(float(qext), rel=1e-11)
    assert out["qsca"] == pytest.approx(float(qsca), rel=1e-11)
    assert out["g"] == pytest.approx(float(g), rel=1e-11)
    assert out["qback"] == pytest.approx(float(qback), rel=1e-8)
    mu = np.cos(np.radians([0.0, 90.0, 180.0]))
    s1, s2 = miepython.S1_S2(1.3892, x, mu, norm="wiscombe")
    np.testing.assert_allclose(out["S1_sq"], np.abs(s1) ** 2, rtol=1e-9)
    np.testing.assert_allclose(out["S2_sq"], np.abs(s2) ** 2, rtol=1e-9)
    np.testing.assert_allclose(out["phase_per_sr"], miepython.i_unpolarized(1.3892, x, mu, norm="one"),
                               rtol=1e-9)


def test_cli_mie_text(capsys):
    assert cli.main(["mie", "--m", "1.5+0.1j", "--diameter-um", "2"]) == 0
    text = capsys.readouterr().out
    assert "qext" in text and "qback" in text
    # Reference: miepython on the same droplet at the default 650 nm (10 significant digits printed)
    printed = {k.strip(): float(v) for k, v in (line.split(":", 1) for line in text.splitlines())}
    x = math.pi * 2e-6 / 650e-9
    assert printed["x"] == pytest.approx(x, rel=1e-9)
    qext, qsca, qback, g = miepython.efficiencies_mx(1.5 + 0.1j, x)
    for key, ref in (("qext", qext), ("qsca", qsca), ("qabs", qext - qsca), ("qback", qback), ("g", g)):
        assert printed[key] == pytest.approx(float(ref), rel=1e-8), key


def test_cli_mie_bad_input(capsys):
    assert cli.main(["mie", "--m", "1.5-0.1j", "--diameter-um", "2"]) == 2
    assert "k must be >= 0" in capsys.readouterr().err
    assert cli.main(["mie", "--m", "1.33", "--diameter-um", "-2"]) == 2
    assert "argument --diameter-um" in capsys.readouterr().err  # names the option
    assert cli.main(["mie", "--m", "1.33", "--diameter-um", "1e6"]) == 2
    assert "outside the supported range [1e-06, 100000]" in capsys.readouterr().err


def test_cli_mie_and_figure_name_their_options(tmp_path, capsys):
    assert cli.main(["mie", "--m", "1.33", "--diameter-um", "2", "--angles-deg", "0,,90"]) == 2
    assert "empty entry" in capsys.readouterr().err  # was dropped silently
    for args, message in ((["--out", str(tmp_path / "f1.txt")], "--out"),
                          (["--wavelength-nm", "nan"], "--wavelength-nm"),
                          (["--fuel", "air"], "--fuel air: a gas")):
        assert cli.main(["figure", "mie-intensity", *args]) == 2
        assert message in capsys.readouterr().err


def test_cli_figure_mie_intensity(tmp_path, capsys):
    out = tmp_path / "fig1.png"
    assert cli.main(["figure", "mie-intensity", "--out", str(out)]) == 0
    assert out.stat().st_size > 10_000
    with open(out, "rb") as f:
        assert f.read(8) == b"\x89PNG\r\n\x1a\n"
    text = capsys.readouterr().out
    assert "d2_breakdown_diameter_um" in text
    assert not list(tmp_path.glob(".*"))  # no temp file left behind


def test_figure_numbers_consistent():
    from mitsuspray.report.mie_figure import mie_intensity_data

    d = mie_intensity_data(n_diameters=800)
    # the fitted D^2 law holds within the tolerance up to the breakdown diameter
    dm = d["diameter_m"]
    sel = dm <= d["breakdown_diameter_um"] * 1e-6
    ratio = d["i_smoothed"][sel] / (d["d2_coefficient"] * dm[sel] ** 2)
    assert np.all(ratio <= d["tolerance_factor"] * (1 + 1e-9))
    assert np.all(ratio >= 1 / d["tolerance_factor"] * (1 - 1e-9))
    # and fails somewhere beyond it
    beyond = dm > d["breakdown_diameter_um"] * 1e-6 * 1.05
    r2 = d["i_smoothed"][beyond] / (d["d2_coefficient"] * dm[beyond] ** 2)
    assert np.any((r2 > d["tolerance_factor"]) | (r2 < 1 / d["tolerance_factor"]))
    # The intensities themselves against miepython (peer library) at the figure's own m and x,
    # on every 40th diameter: perpendicular |S1|^2, parallel |S2|^2 (B&H normalisation =
    # miepython's "wiscombe"), unpolarised (|S1|^2 + |S2|^2) / 2 (eq. 2).  Tolerance: miepython's
    # own error at 90 deg, up to 9e-8 for x ~ 300 against the 50-digit mpmath series
    # (validation/mie_reference.py), which mitsuspray.optics.mie matches to 2e-13 on these diameters.
    for k in range(0, len(dm), 40):
        s1, s2 = miepython.S1_S2(d["m"], float(d["x"][k]), np.array([0.0]), norm="wiscombe")
        perp, par = abs(s1[0]) ** 2, abs(s2[0]) ** 2
        assert d["i_perpendicular"][k] == pytest.approx(perp, rel=3e-7)
        assert d["i_parallel"][k] == pytest.approx(par, rel=3e-7)
        assert d["i_unpolarised"][k] == pytest.approx(0.5 * (perp + par), rel=3e-7)


def test_figure_rayleigh_limit():
    # x << 1 (Bohren & Huffman sec. 5.2): S1 = -i x^3 (m^2 - 1) / (m^2 + 2) and S2 = S1 cos(theta),
    # so at 90 deg I_perp = x^6 |(m^2 - 1)/(m^2 + 2)|^2 and I_par vanishes (to O(x^2) relative).
    from mitsuspray.report.mie_figure import mie_intensity_data

    d = mie_intensity_data(d_min_m=2e-9, d_max_m=2e-8, n_diameters=60)
    m = d["m"]
    k2 = abs((m**2 - 1) / (m**2 + 2)) ** 2
    x = d["x"]
    assert x.max() < 0.1
    np.testing.assert_allclose(d["i_perpendicular"], x**6 * k2, rtol=2 * x.max() ** 2)
    assert np.all(d["i_parallel"] <= 1e-3 * d["i_perpendicular"])
    # the D^2 law does not hold here: I ~ D^6 (the free power-law exponent)
    assert d["free_fit_exponent"] == pytest.approx(6.0, abs=0.01)


def test_figure_bad_output_name(tmp_path):
    from mitsuspray.report.mie_figure import figure_mie_intensity

    with pytest.raises(ValueError, match="png"):
        figure_mie_intensity(tmp_path / "x.jpg")
