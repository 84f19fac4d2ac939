"""Hostile arguments to the command line (mitsuspray.cli): seeds out of range, outputs that
cannot be written or lie inside the input case, nonsense values, messages that name options,
and a bad --models under an address-space limit.

One test per hostile case; the promises they check are listed in tests/hostile_input.py.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mitsuspray import _checks, batch, cli
from mitsuspray.io import sample_case_path
from mitsuspray.io.images import read_exr

from hostile_input import SMALL_SCENE, run, small_scene_file  # tests/hostile_input.py


@pytest.fixture
def scene_file(tmp_path):
    return small_scene_file(tmp_path)


def test_render_with_a_large_seed_and_negative_seed_rejected(tmp_path, capsys, scene_file):
    out = tmp_path / "r.exr"
    rc, text, err = run(capsys, "render", sample_case_path(), "--time", "0.001", "--scene",
                        scene_file, "--out", out, "--seed", 2**32 - 1, "--no-progress")
    assert rc == 0, err
    assert f"seed {2**32 - 1}" in text and out.exists()
    assert json.loads(out.with_suffix(".json").read_text())["seed"] == 2**32 - 1  # the seed asked for
    assert read_exr(out).shape == (32, 32)  # SMALL_SCENE's camera.resolution
    for bad in ("-1", "4294967296"):
        rc, _, err = run(capsys, "render", sample_case_path(), "--scene", scene_file, "--out", out,
                         "--seed", bad)
        assert rc == 2 and "argument --seed" in err and "[0, 2**32)" in err
    rc, _, err = run(capsys, "validate", sample_case_path(), "--out", tmp_path / "v", "--seed", "-1")
    assert rc == 2 and "argument --seed" in err
    (tmp_path / "neg.toml").write_text(SMALL_SCENE.replace("seed = 5", "seed = -1"))
    rc, _, err = run(capsys, "render", sample_case_path(), "--scene", tmp_path / "neg.toml",
                     "--out", out)
    assert rc == 2 and "integrator" in err and "seed" in err


def test_unwritable_output_is_refused_before_any_work(tmp_path, capsys, scene_file, monkeypatch):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    from mitsuspray import report
    from mitsuspray import engine as render

    def must_not_run(*a, **k):
        raise AssertionError("work started before the output was checked")

    monkeypatch.setattr(render, "render_snapshot", must_not_run)
    monkeypatch.setattr(report.validation, "_open_case", must_not_run)
    rc, _, err = run(capsys, "render", sample_case_path(), "--scene", scene_file,
                     "--out", blocker / "r.exr")
    assert rc == 2 and f"--out {blocker / 'r.exr'}: cannot write there, {blocker} is a file" in err
    rc, _, err = run(capsys, "validate", sample_case_path(), "--out", blocker / "v")
    assert rc == 2 and "--out" in err and "is a file" in err
    rc, _, err = run(capsys, "validate", sample_case_path(), "--out", "/dev/null")
    assert rc == 2 and "is not a regular file or directory" in err and "directory," not in err
    rc, _, err = run(capsys, "batch", sample_case_path(), "--out", blocker, "--no-progress")
    assert rc == 2 and "is a file, expected an output folder" in err
    with pytest.raises(_checks.OutputPathError, match=r"out_dir .*cannot create the folder, .* is a file"):
        batch.run_batch([sample_case_path()], blocker / "out", models=["raw"], progress=False)


@pytest.mark.skipif(not os.path.isdir("/proc/self"), reason="needs Linux /proc")
def test_output_on_a_file_system_that_refuses_writes_is_refused_before_any_work(capsys, scene_file,
                                                                                 monkeypatch):
    """/proc passes os.access for root (CI runs as root) but no folder can be made there: the
    check tries for real, so the render never starts."""
    from mitsuspray import report
    from mitsuspray import engine as render

    def must_not_run(*a, **k):
        raise AssertionError("work started before the output was checked")

    monkeypatch.setattr(render, "render_snapshot", must_not_run)
    monkeypatch.setattr(report.validation, "_open_case", must_not_run)
    rc, _, err = run(capsys, "render", sample_case_path(), "--scene", scene_file,
                     "--out", "/proc/mitsuspray-no/r.exr")
    assert rc == 2 and "--out /proc/mitsuspray-no/r.exr: cannot write there, /proc is not writable" in err
    rc, _, err = run(capsys, "validate", sample_case_path(), "--out", "/proc/mitsuspray-no")
    assert rc == 2 and "cannot create the folder, /proc is not writable" in err


def test_output_names_too_long_for_their_temporary_are_refused_before_any_work(tmp_path, capsys, scene_file,
                                                                              monkeypatch):
    """A 244-byte --out fits a 255-byte file system but its hidden temporary does not: the
    render ran to its end and died with '[Errno 36] File name too long'. Refused up front,
    naming the option, as are a folder name too long, a --frames-dir and a figure --out."""
    from mitsuspray import engine as render

    if os.pathconf(tmp_path, "PC_NAME_MAX") != 255:
        pytest.skip("the names below are sized for a 255-byte file name limit")

    def must_not_run(*a, **k):
        raise AssertionError("work started before the output was checked")

    monkeypatch.setattr(render, "render_snapshot", must_not_run)
    out = tmp_path / "out2"
    out.mkdir()  # a name too long in an existing folder: Path.exists() raises (Python 3.11)
    long = "x" * 240
    case = [sample_case_path(), "--time", "0.001", "--scene", scene_file]
    for argv, fragment in (
            (["render", *case, "--out", out / f"{long}.exr"], f"--out {out / long}.exr: the name is 244 bytes"),
            (["render", *case, "--out", out / ("y" * 300) / "r.exr"], "a folder name in it is 300 bytes"),
            (["render", *case, "--out", out / "r.exr", "--frames", "1", "--frames-dir", out / long],
             f"--frames-dir {out / long}: the name is 240 bytes"),
            (["render", *case, "--out", out / f"{'z' * 228}.exr", "--frames", "1"],  # fits, its .json too
             f"--out's frames folder {out / ('z' * 228)}_frames: the name is 235 bytes"),
            (["figure", "mie-intensity", "--out", out / f"{long}.png"], f"--out {out / long}.png: the name")):
        rc, _, err = run(capsys, *argv)
        assert rc == 2 and fragment in err and "Traceback" not in err, err
    assert not any(out.iterdir())  # nothing made, not even a folder


def test_the_longest_name_that_fits_is_written_atomically(tmp_path, monkeypatch):
    """check_output_file passes the longest name whose temporary fits (atomic_write_bytes
    writes it) and refuses one byte more, as atomic_write_text does; where the file system does
    not say its limit, 255 bytes."""
    from mitsuspray import _files

    limit = os.pathconf(tmp_path, "PC_NAME_MAX")
    fits = tmp_path / ("a" * (limit - _checks.TEMPORARY_NAME_EXTRA - 4) + ".bin")
    assert len(_files.temporary_name(fits).name) <= limit
    _checks.check_output_file(fits)
    assert _files.atomic_write_bytes(fits, b"ok").read_bytes() == b"ok"
    over = fits.with_name("a" + fits.name)
    with pytest.raises(_checks.OutputPathError, match=r"--out .*: the name is .* bytes"):
        _checks.check_output_file(over)
    with pytest.raises(_checks.OutputPathError, match=r"output .*: the name is"):
        _files.atomic_write_text(over, "no")
    assert sorted(p.name for p in tmp_path.iterdir()) == [fits.name]

    def no_pathconf(*a):
        raise OSError("not supported")

    monkeypatch.setattr(os, "pathconf", no_pathconf)
    _checks.check_output_file(tmp_path / ("b" * (255 - _checks.TEMPORARY_NAME_EXTRA)))
    with pytest.raises(_checks.OutputPathError, match="allows 255"):
        _checks.check_output_file(tmp_path / ("b" * (256 - _checks.TEMPORARY_NAME_EXTRA)))


def test_render_outputs_all_or_none(tmp_path, capsys, scene_file):
    target = tmp_path / "x.exr"
    target.mkdir()  # --out names a folder
    rc, _, err = run(capsys, "render", sample_case_path(), "--scene", scene_file, "--out", target)
    assert rc == 2 and "is a directory, expected a file" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["hostile.toml", "x.exr"]


@pytest.mark.parametrize("argv, fragment", [
    (["validate", "CASE", "--out", "OUT", "--spp", "0"], "argument --spp: expected an integer >= 1"),
    (["validate", "CASE", "--out", "OUT", "--quick-spp", "-3"], "argument --quick-spp"),
    (["validate", "CASE", "--out", "OUT", "--threshold", "-1"], "--threshold -1: an absolute threshold must be"),
    (["validate", "CASE", "--out", "OUT", "--threshold", "median"], "unknown threshold rule 'median'"),
    (["validate", "CASE", "--out", "OUT", "--fraction", "2"], "argument --fraction"),
    (["validate", "CASE", "--out", "OUT", "--smooth-px", "nan"], "argument --smooth-px"),
    # a 60 GiB allocation traceback once: bounded by the camera's image
    (["validate", "CASE", "--out", "OUT", "--smooth-px", "1e9"],
     "--smooth-px = 1e+09 px is a blur wider than the scene camera's image"),
    (["mie", "--m", "1.33", "--diameter-um", "2", "--angles-deg", ","], "argument --angles-deg"),
    (["mie", "--m", "1.33", "--diameter-um", "1e8"], "--diameter-um 1e+08 with --wavelength-nm 650"),
    (["render", "CASE", "--out", "OUT.exr", "--spp", "0"], "argument --spp"),
    (["batch", "CASE", "--out", "OUT", "--workers", "0"], "argument --workers"),
    (["penetration", "CASE", "--fraction", "0"], "argument --fraction"),
])
def test_nonsense_arguments_are_refused_up_front(tmp_path, capsys, argv, fragment):
    argv = [str(sample_case_path()) if a == "CASE" else str(tmp_path / "o") if a == "OUT"
            else str(tmp_path / "o.exr") if a == "OUT.exr" else a for a in argv]
    rc, out, err = run(capsys, *argv)
    assert rc == 2 and fragment in err and "done" not in out
    assert not (tmp_path / "o").exists()  # nothing was started


def test_cli_messages_name_options_not_api_keywords(tmp_path, capsys):
    p = tmp_path / "no_injector.csv"
    p.write_text("x,y,z,d,nParticle\n0,0,0.001,1e-5,10\n0,0,0.002,1e-5,10\n")
    rc, _, err = run(capsys, "penetration", p)
    assert rc == 2 and "--origin x,y,z" in err and "origin=(" not in err


def test_outputs_inside_an_input_case_are_refused(tmp_path, capsys):
    # README: "Nothing is ever written into an input folder"; `validate --out case/0.002`
    # created a folder that looks like a time step, render and compare wrote there too.
    import shutil

    case = tmp_path / "case"
    shutil.copytree(sample_case_path(), case)
    frames = tmp_path / "shots"
    frames.mkdir()
    before = sorted(str(p.relative_to(case)) for p in case.rglob("*"))
    runs = [
        (["validate", str(case), "--out", str(case / "0.002"), "--models", "raw"], "--out", case / "0.002"),
        (["validate", str(case / "0.0005"), "--out", str(case / "0.0005" / "v"), "--models", "raw"],
         "--out", case / "0.0005" / "v"),
        (["render", str(case), "--time", "0.0005", "--out", str(case / "r.exr")], "--out", case / "r.exr"),
        (["render", str(case / "0.0005"), "--out", str(tmp_path / "r.exr"), "--frames", "2",
          "--frames-dir", str(case / "frames")], "--frames-dir", case / "frames"),
        (["compare", str(case), "--images", str(frames / "s_<time_us>us.tif"), "--pixel-size-mm", "0.1",
          "--injector-px", "0,32", "--out", str(case / "constant" / "cmp")], "--out", case / "constant" / "cmp"),
    ]
    for argv, option, target in runs:
        assert cli.main(argv) == 2, argv
        err = capsys.readouterr().err.strip().splitlines()
        assert err == [f"mitsuspray {argv[0]}: error: {option} {target}: is inside the input case "
                       f"{case}; nothing is written into an input folder, choose a place outside it"], argv
    assert sorted(str(p.relative_to(case)) for p in case.rglob("*")) == before
    assert not (tmp_path / "r.exr").exists()


def test_outputs_beside_an_index_file_or_inside_a_batch_case_are_refused(tmp_path, capsys):
    # an EnSight .case names the files in its folder: validate --out that folder wrote its report
    # and snapshots among them; batch checked no input at all (its results went into a time folder)
    import shutil

    from mitsuspray.io import sample_dir

    ens = tmp_path / "EnSight"
    shutil.copytree(sample_dir() / "EnSight", ens)
    case = tmp_path / "case"
    shutil.copytree(sample_case_path(), case)
    before = {d: sorted(str(p.relative_to(d)) for p in d.rglob("*")) for d in (ens, case)}
    index = ens / "paper_isooctane_10MPa.case"
    runs = [
        (["validate", str(index), "--out", str(ens), "--origin", "0,0,0", "--axis", "0,-1,0", "--models", "raw"],
         ens, ens),
        (["render", str(index), "--out", str(ens / "r.exr")], ens / "r.exr", ens),
        (["batch", str(case), "--out", str(case / "0.0005"), "--models", "raw", "--workers", "1"],
         case / "0.0005", case),
    ]
    for argv, target, folder in runs:
        assert cli.main(argv) == 2, argv
        err = capsys.readouterr().err.strip().splitlines()
        assert err == [f"mitsuspray {argv[0]}: error: --out {target}: is inside the input case "
                       f"{folder}; nothing is written into an input folder, choose a place outside it"], argv
    assert {d: sorted(str(p.relative_to(d)) for p in d.rglob("*")) for d in (ens, case)} == before
    # a self-contained file's folder is not an input folder
    from mitsuspray.io.folders import input_folder

    assert input_folder(sample_dir() / "sprayCloud_0.001.csv") is None and input_folder(index) == ens


def test_a_folder_where_an_output_file_goes_is_refused_before_any_work(tmp_path, capsys):
    # validate installed its figures and then died on report.md (IsADirectoryError); batch wrote
    # its tasks and then died on results.csv
    for cmd, name in (("validate", "report.md"), ("batch", "results.csv")):
        out = tmp_path / cmd
        (out / name).mkdir(parents=True)
        argv = [cmd, str(sample_case_path()), "--out", str(out), "--models", "raw"]
        assert cli.main(argv) == 2, argv
        err = capsys.readouterr().err.strip().splitlines()
        assert err == [f"mitsuspray {cmd}: error: --out {out}: {name} there is a directory, where a file of "
                       "that name is written; move it or choose another --out"], err
        assert [p.name for p in out.iterdir()] == [name]


def test_compare_bad_models_exit_cleanly_under_an_address_space_limit(tmp_path):
    # `compare --models nonexistent` under `ulimit -v` printed the right error, then aborted in
    # 3 of 32 runs ("terminate called without an active exception", rc 134): the model names
    # were checked only after the frames and a snapshot had been read, so the snapshot
    # reader's native (Arrow) threads were still starting at exit. Now a bad argument exits
    # before anything is read: even an all-dark shot, which reading would refuse, is not read.
    import resource

    from mitsuspray.instrument.frames import write_tiff_frames

    shot = tmp_path / "dark_0500us.tif"
    write_tiff_frames(shot, np.full((1, 64, 64), 20, np.uint16), bit_depth=12)

    def limit():
        resource.setrlimit(resource.RLIMIT_AS, (3 * 2**30, 3 * 2**30))

    argv = [sys.executable, "-m", "mitsuspray.cli", "compare", str(sample_case_path()),
            "--images", str(shot), "--time", "0.0005", "--pixel-size-mm", "0.1",
            "--injector-px", "0,32", "--out", str(tmp_path / "out"), "--models", "raw,nonexistent"]
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [str(Path(__file__).resolve().parents[2]), os.environ.get("PYTHONPATH", "")]))
    for _ in range(6):
        p = subprocess.run(argv, capture_output=True, text=True, preexec_fn=limit, env=env, timeout=120)
        assert (p.returncode, p.stdout) == (2, ""), p.stderr[-2000:]
        assert p.stderr.splitlines() == [
            "mitsuspray compare: error: --models: unknown model(s) ['nonexistent']; choose from "
            + repr(tuple(_models_names()))], p.stderr[-2000:]
    assert not (tmp_path / "out").exists()


def _models_names():
    from mitsuspray import models

    return models.names()
