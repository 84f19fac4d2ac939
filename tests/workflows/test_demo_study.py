"""The README's main job end to end: ``mitsuspray demo`` on the bundled sample with the paper's
scene (320 x 192 px, 64 spp, all three snapshots, every default model).  About a minute on two
cores, so marked ``slow`` (run with ``MITSUSPRAY_SLOW=1``); the default suite keeps small real
renders (tests/test_pipeline.py, tests/engine/test_render_physics.py, tests/cli/test_validate_cli.py).

References: the sample's manifest (penetrations computed by the sample helper's own script and
sprayFoam's log), and physical bounds on an image tip (see the comments)."""

import csv
import json

import numpy as np
import pytest

from mitsuspray import cli
from mitsuspray.io import sample_dir


@pytest.mark.slow
def test_demo_on_the_papers_scene(tmp_path, capsys):
    out = tmp_path / "demo"
    assert cli.main(["demo", "--out", str(out)]) == 0
    assert "report:" in capsys.readouterr().out
    for name in ("report.md", "results.csv", "regions.csv", "penetration.png", "images.png",
                 "pareto.png", "headline.png"):
        assert (out / name).stat().st_size > 0, name
    rows = list(csv.DictReader((out / "results.csv").open()))
    man = {e["time_s"]: e for e in json.loads((sample_dir() / "manifest.json").read_text())["times"]}
    times = sorted({float(r["time_s"]) for r in rows})
    assert times == sorted(man)
    px = 0.3e-3  # scenes/paper_isooctane_10MPa.toml: 57.6 mm / 192 px
    tips = []
    for t in times:
        at = {r["model"]: r for r in rows if float(r["time_s"]) == t}
        pen = {m: float(r["penetration_m"]) for m, r in at.items()}
        # raw CFD penetration: the manifest's value (sample helper's script)
        assert pen["raw_mass99"] == pytest.approx(man[t]["pen99_axial_m"], rel=1e-7)
        # An image tip cannot lie beyond the farthest parcel (manifest) by more than the
        # camera pixel / splat (1 px), a lone parcel's 2 px Gaussian blur down to 5 % of the
        # maximum (4.9 px) and the half pixel of the threshold crossing.
        for m in ("raw", "eq12", "incoherent", "render_quick", "render"):
            assert pen[m] <= man[t]["max_axial_m"] + 6.4 * px, (t, m)
        # `incoherent` evaluates the same single-scattering radiance (Beer-Lambert along the
        # sheet and to the camera) deterministically per parcel, the render by Monte Carlo on
        # the voxel medium; the quick render is the render with 8 instead of 64 samples: their
        # tips agree to within a pixel
        assert abs(pen["incoherent"] - pen["render"]) < px, t
        assert abs(pen["render_quick"] - pen["render"]) < px, t
        d = out / "snapshots" / f"t{t * 1e6:08.1f}us"
        ref, quick = np.load(d / "render.npy"), np.load(d / "render_quick.npy")
        assert quick.sum() / ref.sum() == pytest.approx(1.0, abs=0.01)  # noise only, 6e4 pixels
        tips.append(pen["render"])
    assert np.all(np.diff(tips) > 0)  # the spray penetrates further with time
