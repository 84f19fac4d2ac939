"""Shared by the hostile-input tests (tests/*/test_hostile_*.py): what mitsuspray promises when
the input or the arguments are wrong, and the helpers those tests use.

The promises (README, "Reading your data"):

* every bad input gets a non-zero exit (CLI) or a ``ValueError`` (API) whose message names
  the file, the field, the scene key or the command-line argument -- never a traceback and
  never a silently wrong or stale number;
* nothing is written into an input folder;
* no output is left half-written (a render's EXR, PNG and JSON appear together or not at all).

Each hostile test is one hostile case, with the input as a fixture and the message fragment or
behaviour it must produce; the tests live with the package each guards (tests/README.md).
"""

from __future__ import annotations

import csv
from pathlib import Path

from mitsuspray import cli
from mitsuspray.io import sample_dir

SAMPLE_CSV = sample_dir() / "sprayCloud_0.001.csv"

SMALL_SCENE = """
name = "hostile"
[camera]
resolution = [32, 32]
field_of_view_mm = 76.8
[grid]
n_size_bins = 3
[optics]
n_mu = 2001
sub_diameters = 2
[integrator]
spp = 2
seed = 5
"""


def run(capsys, *argv):
    rc = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


def scaled_csv(path: Path, columns: dict[int, float], rename: dict[int, str] | None = None,
               extra_rows: list[list[float]] | None = None) -> Path:
    """The bundled sample CSV with columns multiplied (unit mistakes) or renamed."""
    rows = list(csv.reader(open(SAMPLE_CSV)))
    head = rows[0]
    for i, name in (rename or {}).items():
        head[i] = name
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(head)
        for r in rows[1:]:
            w.writerow([float(v) * columns.get(i, 1.0) for i, v in enumerate(r)])
        for r in extra_rows or []:
            w.writerow(r)
    return path


def small_scene_file(tmp_path: Path) -> Path:
    """SMALL_SCENE written as ``tmp_path/hostile.toml`` (the hostile tests' ``scene_file``)."""
    p = tmp_path / "hostile.toml"
    p.write_text(SMALL_SCENE)
    return p
