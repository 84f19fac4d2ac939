"""Hostile input to batch runs (mitsuspray.batch): inputs that change between runs, sweeps whose
points collide, interrupted runs and Ctrl-C reaching the workers.

One test per hostile case; the promises they check are listed in tests/hostile_input.py.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from mitsuspray import batch, cli
from mitsuspray.io import read_snapshot

from hostile_input import SAMPLE_CSV, run  # tests/hostile_input.py


def test_batch_rerun_recomputes_a_snapshot_whose_input_changed(tmp_path, capsys):
    from test_batch import fake_pipeline, write_case

    case = write_case(tmp_path / "spray", times=(0.0005, 0.001))
    out = tmp_path / "out"
    kw = dict(models=["raw"], task_fn=fake_pipeline, processes=False, n_workers=1, progress=False)
    first = batch.run_batch([case], out, **kw)
    assert len(first.computed) == 2
    # rewrite the 1 ms snapshot's diameters (a rerun of the CFD, say): other sizes, masses
    dfile = case / "0.001" / "lagrangian" / "sprayCloud" / "d"
    d = read_snapshot(case, time=0.001).diameter
    rng = np.random.default_rng(3)
    import foam_writers as of

    dfile.write_bytes(of.format_field(d * rng.uniform(0.2, 3.0, d.size), "d"))
    again = batch.run_batch([case], out, **kw)
    assert [k for k in again.skipped] == ["spray/t0.0005/raw"]
    assert [k for k in again.computed] == ["spray/t0.001/raw"]
    row = next(r for r in batch.read_table(out) if r["time_s"] == 0.001)
    expected = fake_pipeline(read_snapshot(case, time=0.001), None, models=("raw",))["rows"][0]
    assert row["penetration_m"] == expected["penetration_m"]
    # reader options given on the command line are part of the fingerprint, stably
    names = {batch.plan.fn_name(cli.batch.case_opener({"units": {"d": "um"}})) for _ in range(2)}
    assert len(names) == 1
    name = names.pop()
    assert "'units'" in name and " at 0x" not in name
    # the rule is stated in --help
    rc, text, _ = run(capsys, "batch", "--help")
    assert rc == 0 and "the same content (SHA-256) of every input file" in " ".join(text.split())


def test_sweep_collision_names_the_sweep(tmp_path):
    from test_batch import fake_pipeline, write_case

    case = write_case(tmp_path / "spray", times=(0.0005,))
    with pytest.raises(batch.BatchError, match=r"sweep points give the same label"):
        batch.run_batch([case], tmp_path / "out", models=["raw"], task_fn=fake_pipeline,
                        sweep={"threshold": [0.5, 0.5000000001]}, processes=False, n_workers=1,
                        progress=False)


@pytest.mark.parametrize("sweep, message", [
    ("spp=0", "spp=0: spp must be an integer >= 1, got 0"),
    ("spp=16,-3", "spp=-3: spp must be an integer >= 1"),
    ("spp=1.5", "spp=1.5: spp must be an integer >= 1"),
    ("spp=abc", "spp='abc': spp must be an integer"),
    ("seed=-1", "seed=-1: seed must be in"),
    ("save_images=no", "save_images='no': save_images must be true or false"),
    ("smoth_px=1", "'smoth_px': not an option of the pipeline"),
])
def test_bad_sweep_value_is_refused_while_parsing(tmp_path, capsys, monkeypatch, sweep, message):
    # Parsing fails before run(): no case is opened, no cluster starts, no output folder appears.
    monkeypatch.setattr(cli.batch, "run", lambda args: pytest.fail("the batch ran"))
    out = tmp_path / "out"
    rc, _, err = run(capsys, "batch", SAMPLE_CSV, "--out", out, "--models", "eq12", "--sweep", sweep)
    last = err.strip().splitlines()[-1]
    assert rc == 2 and last.startswith("mitsuspray batch: error: argument --sweep: ") and message in last
    assert "Traceback" not in err and not out.exists()


def test_sweep_values_a_task_accepts_pass_the_parse_check(capsys, monkeypatch):
    got = {}
    monkeypatch.setattr(cli.batch, "run", lambda args: got.update(args.sweep) or 0)
    rc, _, err = run(capsys, "batch", SAMPLE_CSV, "--out", "unused", "--sweep", "spp=1,16",
                     "--sweep", "save_images=false", "--sweep", "threshold=otsu,0.5",
                     "--sweep", "scene.sheet.thickness_mm=0.5")
    assert rc == 0, err
    assert got == {"spp": [1, 16], "save_images": [False], "threshold": ["otsu", 0.5],
                   "scene.sheet.thickness_mm": [0.5]}


def test_interrupted_batch_table_includes_every_done_marker(tmp_path):
    from test_batch import fake_pipeline, write_case

    case = write_case(tmp_path / "spray", times=(0.0005, 0.001))
    out = tmp_path / "out"
    kw = dict(models=["raw"], task_fn=fake_pipeline, processes=False, n_workers=1, progress=False)
    batch.run_batch([case], out, **kw)
    # a second batch is interrupted after the workers finished, before the client collected
    orig = batch.driver._run_pending

    def interrupted(client, pending, config, records, *a):
        for task in pending:
            batch.execute_task(task, config)  # the worker writes the done-marker
        raise KeyboardInterrupt

    import mitsuspray.batch.driver as mb

    (out / "tasks").rename(tmp_path / "old_tasks")  # forget the first run's markers
    mb._run_pending = interrupted
    try:
        with pytest.raises(KeyboardInterrupt):
            batch.run_batch([case], out, **kw)
    finally:
        mb._run_pending = orig
    rows = batch.read_table(out)
    assert sorted(r["time_s"] for r in rows) == [0.0005, 0.001]


CTRL_C_SCRIPT = textwrap.dedent("""
    import sys, time
    from pathlib import Path
    from mitsuspray import batch
    sys.path.insert(0, sys.argv[3])
    from test_batch import write_case
    case = write_case(Path(sys.argv[1]) / "spray", times=(0.0005,))
    batch.run_batch([case], Path(sys.argv[1]) / "out", models=["raw"],
                    task_fn="test_hostile_batch:_slow_task", n_workers=1, progress=False)
""")


def _slow_task(cloud, scene, models=()):
    Path(cloud.source).parents[3].joinpath("started").write_text("1")
    time.sleep(60)
    return {"rows": []}


def _sigint_ignored() -> bool:
    return signal.getsignal(signal.SIGINT) == signal.SIG_IGN


def test_local_workers_leave_ctrl_c_to_the_client():
    # A terminal's Ctrl-C reaches the whole process group; workers that took it printed
    # tracebacks (while starting, or mid-task) before the client's clean "interrupted".
    before = signal.getsignal(signal.SIGINT)
    with batch.dask_client(n_workers=1) as client:
        assert signal.getsignal(signal.SIGINT) is before  # this process still takes Ctrl-C
        assert list(client.run(_sigint_ignored).values()) == [True]


@pytest.mark.slow
def test_ctrl_c_stops_a_batch_without_worker_tracebacks(tmp_path):
    here = Path(__file__).resolve().parent  # this file and test_batch; foam_writers and hostile_input above
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(here), str(here.parent)]))
    proc = subprocess.Popen([sys.executable, "-c", CTRL_C_SCRIPT, str(tmp_path), "", str(here)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True, env=env)
    try:
        t0 = time.monotonic()
        while not (tmp_path / "started").exists():
            assert proc.poll() is None, proc.communicate()[0]
            assert time.monotonic() - t0 < 120, "the task never started"
            time.sleep(0.2)
        os.killpg(proc.pid, signal.SIGINT)  # as a terminal's Ctrl-C: the whole process group
        out, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert "Dask Worker process" not in out and "nanny.py" not in out, out
    assert "batch interrupted" in out
