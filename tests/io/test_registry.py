"""The reader registry: built-in readers, detection order, and a reader added as one file
(a plugin in ``tmp_path``) that read_case, ``mitsuspray info`` and the batch planner use
with no other edit."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from mitsuspray import _plugins, batch, io
from mitsuspray.cli import main

#: A whole reader in one file: ``.spr``, blocks ``time <t>`` then rows ``x y z d n`` (SI).
SPR_READER = '''
"""A tiny text parcel format, ``.spr``: ``time <s>`` lines, each followed by ``x y z d n`` rows."""
from pathlib import Path

import numpy as np

from mitsuspray.io import Case, ReaderSpec, SnapshotReadError, register_reader
from mitsuspray.parcels import ParcelCloud


def _blocks(path):
    blocks, rows = {}, None
    for line in Path(path).read_text().splitlines():
        parts = line.split()
        if not parts or parts[0].startswith("#"):
            continue
        if parts[0] == "time":
            rows = blocks.setdefault(float(parts[1]), [])
        elif rows is None:
            raise SnapshotReadError(f"{path}: parcel row before any 'time' line")
        else:
            rows.append([float(v) for v in parts])
    return blocks


def open_case(path, cloud=None, **options):
    blocks = _blocks(path)

    def load(t):
        t = max(blocks) if t is None else t
        a = np.array(blocks[t], dtype=float).reshape(-1, 5)
        return ParcelCloud(position=a[:, :3], diameter=a[:, 3], count=a[:, 4], time=t,
                           source=str(path), metadata={"format": "spr"}, **options)

    return Case(path, "spr", list(blocks), load)


register_reader(ReaderSpec(name="spr", order=100, description=".spr parcel text file (test plugin)",
                           suffixes=(".spr",), open_case=open_case))
'''

T1 = [(0.0, 0.0, 0.001, 10e-6, 2.0), (0.0, 0.0, 0.002, 20e-6, 1.0)]
T2 = [(0.0, 0.0, 0.004, 10e-6, 3.0), (0.0, 0.001, 0.008, 30e-6, 1.0), (0.0, 0.0, 0.012, 5e-6, 4.0)]


def _write_spr(path, blocks):
    lines = ["# spr"]
    for t, rows in blocks:
        lines.append(f"time {t!r}")
        lines += [" ".join(repr(v) for v in r) for r in rows]
    path.write_text("\n".join(lines) + "\n")
    return path


def _d32(rows):
    d, n = np.array([r[3] for r in rows]), np.array([r[4] for r in rows])
    return float((n * d**3).sum() / (n * d**2).sum())


@pytest.fixture
def plugin_env(tmp_path, monkeypatch):
    """The .spr reader as a plugin file named in MITSUSPRAY_PLUGINS; forgotten afterwards."""
    plugin = tmp_path / "spr_reader.py"
    plugin.write_text(SPR_READER)
    monkeypatch.setenv(_plugins.ENV_VAR, str(plugin))
    yield plugin
    io.unregister_reader("spr")
    for key in [k for k in _plugins._loaded if k.startswith(str(tmp_path.resolve()))]:
        del _plugins._loaded[key]


def test_builtin_readers_and_their_detection_order(tmp_path):
    assert io.formats() == ("openfoam", "ensight", "vtk", "table")
    assert io.FORMATS == io.formats()
    assert [s.order for s in io.readers()] == [10, 20, 30, 40]
    # a folder holding both an EnSight .case and .vtp files is EnSight (the earlier reader)
    (tmp_path / "a.case").write_text("FORMAT\n")
    (tmp_path / "a.vtp").write_text("<VTKFile/>\n")
    assert io.detect_format(tmp_path) == "ensight"
    odd = tmp_path / "parcels.xyz"
    odd.write_text("1 2 3\n")
    with pytest.raises(io.SnapshotReadError, match="unknown snapshot format") as err:
        io.detect_format(odd)
    for spec in io.readers():  # the error lists every reader's description
        assert spec.description in str(err.value)


def test_spec_is_checked_and_names_are_unique():
    with pytest.raises(ValueError, match="lower case and start with"):
        io.ReaderSpec(name="x", description="x", suffixes=("SPR",), open_case=lambda p, **o: None)
    with pytest.raises(ValueError, match="suffixes, a folder test or both"):
        io.ReaderSpec(name="x", description="x", open_case=lambda p, **o: None)
    with pytest.raises(ValueError, match="one non-empty line"):
        io.ReaderSpec(name="x", description="a\nb", suffixes=(".x",), open_case=lambda p, **o: None)
    dup = io.ReaderSpec(name="vtk", description="x", suffixes=(".x",), open_case=lambda p, **o: None)
    with pytest.raises(ValueError, match="'vtk' is already registered"):
        io.register_reader(dup)
    assert io.get_reader("vtk").suffixes[0] == ".vtp"


def test_a_reader_in_one_plugin_file_serves_read_case_info_and_batch(tmp_path, plugin_env, capsys):
    spr = _write_spr(tmp_path / "run.spr", [(0.001, T1), (0.002, T2)])
    assert io.detect_format(spr) == "spr" and "spr" in io.FORMATS
    case = io.read_case(spr)
    assert case.format == "spr" and case.times == [0.001, 0.002]
    last = case.snapshot()
    assert last.time == 0.002 and len(last) == 3
    np.testing.assert_array_equal(last.diameter, [r[3] for r in T2])
    first = io.read_snapshot(spr, time=0.001)
    np.testing.assert_array_equal(first.count, [2.0, 1.0])
    # the table-only options are refused for it as for any non-table format
    with pytest.raises(io.SnapshotReadError, match="apply to CSV/Parquet tables only, not to spr data"):
        io.read_case(spr, units={"d": "um"})
    # plausibility checks apply: a diameter in um read as m is refused
    bad = _write_spr(tmp_path / "um.spr", [(0.0, [(0.0, 0.0, 0.001, 20.0, 1.0)])])
    with pytest.raises(io.SnapshotReadError, match="above the plausible"):
        io.read_snapshot(bad)

    # mitsuspray info
    assert main(["info", str(spr), "--json", "--time", "0.001"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["format"] == "spr" and info["times_s"] == [0.001, 0.002]
    assert info["n_parcels"] == 2 and info["n_droplets"] == 3.0
    assert info["d32_m"] == pytest.approx(_d32(T1), rel=1e-12)
    assert main(["info", "--help"]) == 0
    assert ".spr parcel text file" in capsys.readouterr().out

    # the batch planner: one task per time, fingerprints follow the file's content
    tasks, errors = batch.plan_tasks([spr], models=["raw"])
    assert errors == [] and [t.time_s for t in tasks] == [0.001, 0.002]
    assert [t.key for t in tasks] == ["run/t0.001/raw", "run/t0.002/raw"]
    before = batch.input_fingerprint(spr, 0.001)
    _write_spr(spr, [(0.001, T1), (0.002, T2[:2])])
    assert batch.input_fingerprint(spr, 0.001) != before


def test_load_reader_file_registers_and_returns_the_spec(tmp_path, monkeypatch):
    monkeypatch.delenv(_plugins.ENV_VAR, raising=False)
    plugin = tmp_path / "spr_reader.py"
    plugin.write_text(SPR_READER)
    try:
        (spec,) = io.load_reader_file(plugin)
        assert spec.name == "spr" and io.get_reader("spr") is spec
        assert io.load_reader_file(plugin) == ()  # imported once
        spr = _write_spr(tmp_path / "one.spr", [(0.5e-3, T1)])
        assert io.read_case(spr).times == [0.5e-3]
    finally:
        io.unregister_reader("spr")
        _plugins._loaded.pop(str(plugin.resolve()), None)


@pytest.mark.parametrize("name, text, expect", [
    ("syntax.py", "def broken(:\n", "SyntaxError"),
    ("raises.py", "raise RuntimeError('no licence\\nfor this')\n", "RuntimeError: no licence for this"),
    ("dup.py", textwrap.dedent("""
        from mitsuspray.io import ReaderSpec, register_reader
        register_reader(ReaderSpec(name="table", description="x", suffixes=(".x",), open_case=print))
        """), "'table' is already registered"),
    ("missing.py", None, "no such file"),
    ("notpython.txt", "x = 1\n", "not a Python (.py) file"),
])
def test_a_bad_plugin_file_is_one_line_naming_it(tmp_path, monkeypatch, capsys, name, text, expect):
    path = tmp_path / name
    if text is not None:
        path.write_text(text)
    other = tmp_path / "fine.csv"
    other.write_text("x,y,z,d,nParticle\n0,0,0.001,1e-5,1\n")
    monkeypatch.setenv(_plugins.ENV_VAR, os.pathsep.join(["", str(path)]))
    try:
        with pytest.raises(_plugins.PluginError) as err:
            io.read_case(other)
        msg = str(err.value)
        assert "\n" not in msg and str(path) in msg and expect in msg and "MITSUSPRAY_PLUGINS" in msg
        with pytest.raises(_plugins.PluginError, match="MITSUSPRAY_PLUGINS"):  # the same error again
            io.detect_format(other)
        assert main(["info", str(other)]) == 2
        err_lines = capsys.readouterr().err.strip().splitlines()
        assert len(err_lines) == 1 and str(path) in err_lines[0] and expect in err_lines[0]
    finally:
        _plugins._loaded.pop(str(path.resolve()), None)


def test_a_fresh_process_loads_the_plugins_named_in_the_environment(tmp_path):
    plugin = tmp_path / "spr_reader.py"
    plugin.write_text(SPR_READER)
    spr = _write_spr(tmp_path / "run.spr", [(0.001, T1), (0.002, T2)])
    env = {**os.environ, _plugins.ENV_VAR: str(plugin)}
    res = subprocess.run([sys.executable, "-m", "mitsuspray.cli", "info", str(spr), "--json"],
                         capture_output=True, text=True, env=env, timeout=300)
    assert res.returncode == 0, res.stderr
    info = json.loads(res.stdout)
    assert info["format"] == "spr" and info["n_parcels"] == 3
    assert info["d32_m"] == pytest.approx(_d32(T2), rel=1e-12)


def test_a_plugin_that_asks_the_registry_while_it_loads_is_imported_once(tmp_path, plugin_env):
    plugin_env.write_text(SPR_READER + "\nimport mitsuspray.io as _io\nCOUNT = len(_io.formats())\n")
    assert "spr" in io.formats()
    (module,) = _plugins.load_plugins()
    assert module.COUNT == 5 and io.get_reader("spr").module == module.__name__
