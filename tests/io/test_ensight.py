"""EnSight Gold measured-particle reader: hand-written C-binary and ASCII cases in the
layout of the EnSight Gold manual (as foamToEnsight writes), bad input, and the
bundled foamToEnsight exports of the real sample."""

from __future__ import annotations

import numpy as np
import pytest

from mitsuspray.io import SnapshotReadError, read_case, read_snapshot, sample_case_path, sample_dir

N = 5
RNG = np.random.default_rng(5)
PTS = RNG.normal(0, 1e-2, (N, 3)).astype(np.float32)
D = RNG.uniform(5e-6, 40e-6, N).astype(np.float32)
NP = RNG.uniform(1, 100, N).astype(np.float32)
U = RNG.normal(0, 50, (N, 3)).astype(np.float32)

CASE = """FORMAT
type: ensight gold

GEOMETRY
model:          geometry
measured: 1     data/********/lagrangian/sprayCloud/positions

VARIABLE
scalar per measured node: 1    c0d             data/********/lagrangian/sprayCloud/d
scalar per measured node: 1    c0nParticle     data/********/lagrangian/sprayCloud/nParticle
vector per measured node: 1    c0U             data/********/lagrangian/sprayCloud/U

TIME
time set:               1
number of steps:        2
filename start number:  0
filename increment:     1
time values:
 2.50000e-04  5.00000e-04
# end
"""


def s80(text: str) -> bytes:
    return text.encode().ljust(80, b"\0")


def e12(v) -> str:
    return "%12.5e" % v


def write_case(root, binary=True, steps=2):
    (root / "x.case").write_text(CASE)
    for step in range(steps):
        d = root / "data" / f"{step:08d}" / "lagrangian" / "sprayCloud"
        d.mkdir(parents=True)
        if binary:
            (d / "positions").write_bytes(
                s80("C Binary") + s80("lagrangian/sprayCloud") + s80("particle coordinates")
                + np.int32(N).tobytes() + np.arange(1, N + 1, dtype="<i4").tobytes() + PTS.astype("<f4").tobytes())
            (d / "d").write_bytes(s80("d <scalar>") + D.astype("<f4").tobytes())
            (d / "nParticle").write_bytes(s80("nParticle <scalar>") + NP.astype("<f4").tobytes())
            (d / "U").write_bytes(s80("U <vector>") + U.astype("<f4").tobytes())
        else:
            lines = ["lagrangian/sprayCloud", "particle coordinates", "%8d" % N]
            lines += ["%8d" % (i + 1) + "".join(e12(v) for v in p) for i, p in enumerate(PTS)]
            (d / "positions").write_text("\n".join(lines) + "\n")

            def var(desc, vals):
                flat = np.ravel(vals)
                rows = ["".join(e12(v) for v in flat[i:i + 6]) for i in range(0, len(flat), 6)]
                return desc + "\n" + "\n".join(rows) + "\n"

            (d / "d").write_text(var("d <scalar>", D))
            (d / "nParticle").write_text(var("nParticle <scalar>", NP))
            (d / "U").write_text(var("U <vector>", U))
    return root / "x.case"


@pytest.mark.parametrize("binary", [True, False])
def test_ensight_case(tmp_path, binary):
    case = read_case(write_case(tmp_path, binary))
    assert case.times == [0.00025, 0.0005]
    cl = case.snapshot(0.0005)
    rtol = 0 if binary else 5e-6  # %12.5e keeps 6 significant digits
    np.testing.assert_allclose(cl.position, PTS, rtol=rtol, atol=1e-7 if not binary else 0)
    np.testing.assert_allclose(cl.diameter, D, rtol=rtol)
    np.testing.assert_allclose(cl.count, NP, rtol=rtol)
    np.testing.assert_allclose(cl.velocity, U, rtol=rtol, atol=1e-4 if not binary else 0)
    assert cl.time == 0.0005
    assert read_snapshot(tmp_path).time == 0.0005  # a directory holding one .case; latest time


def test_ensight_bad_input(tmp_path):
    casefile = write_case(tmp_path, True)
    casefile.write_text(CASE.replace("c0nParticle", "c0n").replace("sprayCloud/nParticle", "sprayCloud/n"))
    with pytest.raises(SnapshotReadError, match=r"missing field 'nParticle'"):
        read_snapshot(casefile, time=0.00025)
    casefile.write_text(CASE)
    with pytest.raises(SnapshotReadError, match=r"time 0.001 s does not exist"):
        read_snapshot(casefile, time=0.001)
    geo = tmp_path / "data" / "00000001" / "lagrangian" / "sprayCloud" / "positions"
    geo.write_bytes(geo.read_bytes()[:-8])
    with pytest.raises(SnapshotReadError, match=r"positions: field 'positions'.*truncated"):
        read_snapshot(casefile, time=0.0005)
    dfile = tmp_path / "data" / "00000000" / "lagrangian" / "sprayCloud" / "d"
    dfile.write_bytes(dfile.read_bytes()[:-4])
    with pytest.raises(SnapshotReadError, match=r"sprayCloud/d: field 'd'.*lengths disagree"):
        read_snapshot(casefile, time=0.00025)


def test_ensight_ascii_negative_diameter(tmp_path):
    casefile = write_case(tmp_path, False, steps=1)
    casefile.write_text(CASE.replace("number of steps:        2", "number of steps:        1"))
    f = tmp_path / "data" / "00000000" / "lagrangian" / "sprayCloud" / "d"
    f.write_text(f.read_text().replace(e12(D[3]), e12(-D[3])))
    with pytest.raises(SnapshotReadError, match=r"field 'd' must be > 0; parcel 3"):
        read_snapshot(casefile)


def test_ensight_ascii_values_without_a_decimal_point_are_read(tmp_path):
    # "2e-05" and "3" used to be skipped: a wrong count error, or with one value fewer
    # written the values shifted by one parcel
    casefile = write_case(tmp_path, False, steps=1)
    casefile.write_text(CASE.replace("number of steps:        2", "number of steps:        1"))
    d = tmp_path / "data" / "00000000" / "lagrangian" / "sprayCloud"
    f = d / "d"
    f.write_text(f.read_text().replace(e12(D[3]), " 2e-05", 1))
    f = d / "nParticle"
    f.write_text(f.read_text().replace(e12(NP[4]), " 7", 1))
    cl = read_snapshot(casefile)
    assert cl.diameter[3] == pytest.approx(2e-05) and cl.count[4] == 7
    np.testing.assert_allclose(np.delete(cl.diameter, 3), np.delete(D, 3), rtol=1e-5)
    np.testing.assert_allclose(np.delete(cl.count, 4), np.delete(NP, 4), rtol=1e-5)


@pytest.mark.parametrize("sub", ["EnSight", "EnSight_ascii"])
def test_sample_foamToEnsight_matches_openfoam(sub):
    """foamToEnsight v1912 exports (C binary float32 / ASCII %12.5e) vs the OpenFOAM fields."""
    ens = read_case(sample_dir() / sub)
    of = read_case(sample_case_path())
    t = ens.times[-1]
    t_of = min(of.times, key=lambda x: abs(x - t))
    assert t == pytest.approx(t_of, rel=1e-5)  # 6 significant digits in the .case file
    a, b = ens.snapshot(t), of.snapshot(t_of)
    assert a.n_parcels == b.n_parcels
    rel = 1e-7 if sub == "EnSight" else 5e-6
    np.testing.assert_allclose(a.position, b.position, rtol=0, atol=rel * 0.08)
    np.testing.assert_allclose(a.diameter, b.diameter, rtol=rel)
    np.testing.assert_allclose(a.count, b.count, rtol=rel)
