"""Batch runs on a real dask.distributed LocalCluster (2 worker processes).

Most tests inject a small per-snapshot function (``fake_pipeline``) so that they test the
batch machinery (planning, Dask, resume, atomic outputs, error rows) in seconds; the
reference values are the same function called directly on the same snapshot read through
:mod:`mitsuspray.io`. ``test_sample_case_real_pipeline`` runs the real
:func:`mitsuspray.pipeline.run_snapshot` on the bundled sample through the CLI.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from mitsuspray import batch
from mitsuspray.io import read_case
from mitsuspray.synthetic import synthetic_spray

import foam_writers as of

TIMES = (0.0005, 0.001, 0.0015)
HERE = Path(__file__).resolve().parent  # tests/batch
ROOT = HERE.parents[1]  # the repository


# ------------------------------------------------------------------ helpers (also used by workers)
def write_case(root: Path, times=TIMES, n: int = 300) -> Path:
    """A small OpenFOAM case (ASCII lagrangian fields, as OpenFOAM v1912 writes them)."""
    root = Path(root)
    (root / "constant").mkdir(parents=True, exist_ok=True)
    (root / "system").mkdir(exist_ok=True)
    for i, t in enumerate(times):
        c = synthetic_spray(n, penetration_m=0.01 + 0.01 * i, time_s=t, seed=i)
        d = root / f"{t:g}" / "lagrangian" / "sprayCloud"
        d.mkdir(parents=True, exist_ok=True)
        (d / "positions").write_bytes(of.format_positions(c.position, np.zeros(n, int)))
        (d / "d").write_bytes(of.format_field(c.diameter, "d"))
        (d / "nParticle").write_bytes(of.format_field(c.count, "nParticle"))
    return root


def _case_root(cloud) -> Path:
    return Path(cloud.source).parents[2]  # <case>/<time>/lagrangian/<cloud>


def fake_pipeline(cloud, scene, models=(), threshold=0.5):
    """A stand-in for pipeline.run_snapshot: penetration by 99 % mass, a projected-mass image.

    Logs each call to <case>/calls.log; blocks for 120 s once <case>/block_after (an
    integer k) exists and k calls were logged before (an "interrupted" long task).
    """
    root = _case_root(cloud)
    block = root / "block_after"
    log = root / "calls.log"
    if block.exists():
        done_before = len(log.read_text().splitlines()) if log.exists() else 0
        if done_before >= int(block.read_text()):
            time.sleep(120)
    with open(log, "a") as fh:
        fh.write(f"{cloud.time:g} {'+'.join(models)} {threshold}\n")
    z = cloud.position[:, 2]
    w = cloud.parcel_mass
    order = np.argsort(z)
    cum = np.cumsum(w[order])
    pen = float(z[order][np.searchsorted(cum, 0.99 * cum[-1])])
    img, _, _ = np.histogram2d(z, cloud.position[:, 0], bins=(24, 16),
                               range=((0, 0.04), (-0.01, 0.01)), weights=w)
    rows, images = [], {}
    for m in models:
        scale = 1.0 if m == "raw" else 0.9  # models differ, so mixed-up rows are caught
        rows.append({"time_s": cloud.time, "model": m, "penetration_m": scale * pen,
                     "cone_angle_deg": 20.0 * scale, "seconds": 0.001,
                     "threshold": threshold, "n_parcels": len(cloud)})
        images[m] = img * scale
    return {"rows": rows, "images": images}


def _calls(case: Path) -> list[str]:
    log = case / "calls.log"
    return log.read_text().splitlines() if log.exists() else []


@pytest.fixture(scope="module")
def client():
    """A real LocalCluster: 2 single-threaded worker processes, shared by this module."""
    from distributed import Client, LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                      dashboard_address=":0") as cluster, Client(cluster) as cl:
        yield cl


def _no_temp_files(out: Path) -> None:
    assert not [p for p in out.rglob("*") if p.name.endswith(".tmp")]


# ------------------------------------------------------------------ tests
def test_batch_runs_all_snapshots_and_reports_a_bad_one(tmp_path, client):
    case = write_case(tmp_path / "sprayA")
    # Corrupt the middle snapshot's positions file (a truncated write by the CFD code).
    bad = case / "0.001" / "lagrangian" / "sprayCloud" / "positions"
    bad.write_bytes(bad.read_bytes()[:700])
    out = tmp_path / "out"
    report = batch.run_batch([case, tmp_path / "missing_case"], out, models=["raw", "eq12"],
                             task_fn=fake_pipeline, client=client, progress=False)

    assert report.n_tasks == 6 and len(report.computed) == 4 and len(report.failed) == 2
    assert [e["case"] for e in report.case_errors] == ["missing_case"]
    rows = batch.read_table(out)
    assert list(rows[0])[:6] == list(batch.LEADING_COLUMNS)
    good = [r for r in rows if r["error"] is None]
    failed = [r for r in rows if r["error"] is not None and r["case"] == "sprayA"]
    assert {(r["time_s"], r["model"]) for r in good} == {(t, m) for t in (0.0005, 0.0015)
                                                          for m in ("raw", "eq12")}
    assert {r["model"] for r in failed} == {"raw", "eq12"} and all(r["time_s"] == 0.001 for r in failed)
    assert all("positions" in r["error"] for r in failed)  # the reader names the bad file
    assert any(r["case"] == "missing_case" and r["error"] for r in rows)

    # Reference: the same function called directly on the snapshot read through mitsuspray.io.
    ref_case = read_case(case)
    for r in good:
        ref = fake_pipeline(ref_case.snapshot(r["time_s"]), None, models=(r["model"],))
        assert r["penetration_m"] == ref["rows"][0]["penetration_m"]
        assert r["n_parcels"] == 300
        np.testing.assert_array_equal(np.load(out / r["image"]), ref["images"][r["model"]])
        assert (out / r["image"]).with_suffix(".png").stat().st_size > 0

    csv_lines = (out / "results.csv").read_text().splitlines()
    assert csv_lines[0].startswith("case,time_s,model,penetration_m,cone_angle_deg,seconds")
    assert len(csv_lines) == 1 + len(rows)
    log_text = (out / "errors.log").read_text()
    assert "Traceback" in log_text and str(bad) in log_text and "missing_case" in log_text
    _no_temp_files(out)

    # Rerun: finished tasks are skipped, the failed ones are tried again (and fail again).
    n_calls = len(_calls(case))
    again = batch.run_batch([case], out, models=["raw", "eq12"], task_fn=fake_pipeline,
                            client=client, progress=False)
    assert sorted(again.skipped) == sorted(report.computed)
    assert sorted(again.failed) == sorted(report.failed) and not again.computed
    assert len(_calls(case)) == n_calls  # the bad snapshot fails in the reader, before the model


def test_interrupted_batch_resumes_with_only_the_missing_tasks(tmp_path, client):
    case = write_case(tmp_path / "sprayB")
    out = tmp_path / "out"
    (case / "block_after").write_text("2")  # tasks after the 2nd block until interrupted
    script = textwrap.dedent(f"""
        import sys
        sys.path[:0] = [{str(HERE)!r}, {str(HERE.parent)!r}]  # test_batch, foam_writers
        import test_batch
        from mitsuspray.batch import run_batch
        run_batch([{str(case)!r}], {str(out)!r}, models=["raw", "eq12"],
                  task_fn=test_batch.fake_pipeline, n_workers=2, progress=False)
    """)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    # the child starts with Ctrl-C at its default disposition, as from a terminal: an ignored
    # SIGINT would be inherited, and Python then never raises KeyboardInterrupt in the child
    proc = subprocess.Popen([sys.executable, "-c", script], env=env, start_new_session=True,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        deadline = time.monotonic() + 90
        while len(list((out / "tasks").rglob("*.done.json"))) < 2:
            assert proc.poll() is None, proc.stdout.read().decode()[-3000:]
            assert time.monotonic() < deadline, "first two tasks did not finish"
            time.sleep(0.2)
        time.sleep(1.0)  # the next tasks are now blocked inside the task function
        # Ctrl-C of the user, pressed again every 20 s while the batch runs (in a cold fresh
        # clone, .ci/run, the batch outlived one Ctrl-C by over 100 s); all within the blocked
        # tasks' 120 s, so a batch that waited for them still fails
        output = None
        for _ in range(5):
            proc.send_signal(signal.SIGINT)
            try:
                output = proc.communicate(timeout=20)[0].decode()
                break
            except subprocess.TimeoutExpired:
                continue
        assert output is not None, "the batch did not stop on Ctrl-C"

        assert proc.returncode != 0, output[-2000:]
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    done_first = sorted(str(p.relative_to(out / "tasks")).removesuffix(".done.json")
                        for p in (out / "tasks").rglob("*.done.json"))
    assert len(done_first) == 2
    # The interrupted run wrote the table of what had finished; nothing half-written.
    assert len((out / "results.csv").read_text().splitlines()) == 1 + 2
    _no_temp_files(out)
    images_first = sorted(p.name for p in (out / "images").rglob("*.npy"))
    assert len(images_first) == 2

    (case / "block_after").unlink()
    calls_before = len(_calls(case))
    report = batch.run_batch([case], out, models=["raw", "eq12"], task_fn=fake_pipeline,
                             client=client, progress=False)
    all_keys = sorted(f"sprayB/t{t:.9g}/{m}" for t in TIMES for m in ("raw", "eq12"))
    assert sorted(report.skipped) == done_first
    assert sorted(report.computed) == sorted(set(all_keys) - set(done_first))
    # Independent of the report: the task function was called exactly for the missing tasks.
    new_calls = sorted(_calls(case)[calls_before:])
    expected = sorted(f"{k.split('/')[1][1:]} {k.split('/')[2]} 0.5" for k in set(all_keys) - set(done_first))
    assert new_calls == expected
    assert len(batch.read_table(out)) == 6 and all(r["error"] is None for r in batch.read_table(out))


def test_half_written_task_is_redone_and_sweeps_add_only_new_points(tmp_path, client):
    case = write_case(tmp_path / "sprayC", times=TIMES[:2])
    out = tmp_path / "out"
    first = batch.run_batch([case], out, models=["raw"], task_fn=fake_pipeline, client=client,
                            sweep={"threshold": [0.1]}, progress=False)
    assert len(first.computed) == 2
    # A crash after writing the image but before the done-file: the image is truncated
    # garbage, a temporary file is left, the done-file is missing.
    key = "sprayC/t0.001/raw__threshold=0.1"
    (out / "tasks" / f"{key}.done.json").unlink()
    img = out / "images" / "sprayC" / "t0.001" / "raw__threshold=0.1.npy"
    img.write_bytes(img.read_bytes()[:40])
    (img.parent / ".raw__threshold=0.1.npy.123.abcd.tmp").write_bytes(b"partial")
    n0 = len(_calls(case))
    second = batch.run_batch([case], out, models=["raw"], task_fn=fake_pipeline, client=client,
                             sweep={"threshold": [0.1, 0.2]}, progress=False)
    assert sorted(second.computed) == sorted([key, "sprayC/t0.0005/raw__threshold=0.2",
                                              "sprayC/t0.001/raw__threshold=0.2"])
    assert second.skipped == ["sprayC/t0.0005/raw__threshold=0.1"]
    assert sorted(_calls(case)[n0:]) == ["0.0005 raw 0.2", "0.001 raw 0.1", "0.001 raw 0.2"]
    ref = fake_pipeline(read_case(case).snapshot(0.001), None, models=("raw",))
    np.testing.assert_array_equal(np.load(img), ref["images"]["raw"])
    rows = batch.read_table(out)
    assert sorted((r["time_s"], r["threshold"]) for r in rows) == [
        (0.0005, 0.1), (0.0005, 0.2), (0.001, 0.1), (0.001, 0.2)]
    done = json.loads((out / "tasks" / f"{key}.done.json").read_text())
    assert done["status"] == "done" and done["rows"][0]["threshold"] == 0.1


def test_plan_rejects_bad_requests_with_clear_errors(tmp_path):
    case = write_case(tmp_path / "sprayD", times=TIMES[:1], n=20)
    with pytest.raises(batch.BatchError, match="unknown model.*'eq13'"):
        batch.plan_tasks([case], models=["eq12", "eq13"])
    with pytest.raises(batch.BatchError, match="twice"):
        batch.plan_tasks([case], models=["eq12", "eq12"])
    from mitsuspray.scene import default_scene

    with pytest.raises(batch.BatchError, match="sheet.thicknes_mm"):
        batch.plan_tasks([case], models=["eq12"], scene=default_scene(),
                         sweep={"scene.sheet.thicknes_mm": [1.0]})
    tasks, errors = batch.plan_tasks([case], models=["eq12"], times=[0.7])
    assert not tasks and "no snapshot at t = 0.7 s" in errors[0]["error"]
    tasks, errors = batch.plan_tasks([case], models=["eq12", "raw"], scene=default_scene(),
                                     sweep={"scene.sheet.thickness_mm": [0.5, 2.0]},
                                     group_models=True)
    assert not errors and len(tasks) == 2 and all(t.models == ("eq12", "raw") for t in tasks)
    assert len({t.fingerprint for t in tasks}) == 2
    # pipeline options are checked here too: each bad task used to fail on a worker
    for sweep, message in (({"smoth_px": [1, 2]}, "'smoth_px': not an option of the pipeline"),
                           ({"threshold": ["abc", "otsu"]}, "unknown threshold rule 'abc'"),
                           ({"fraction": [0.0, 0.05]}, "fraction must be in"),
                           ({"smooth_px": [-1, 2]}, "smooth_px must be a number >= 0"),
                           ({"spp": [4, 0]}, r"spp=0: spp must be an integer >= 1"),
                           ({"quick_spp": [2.5]}, r"quick_spp=2.5: quick_spp must be an integer >= 1"),
                           ({"region": ["biggest"]}, "region must be one of")):
        with pytest.raises(batch.BatchError, match=message):
            batch.plan_tasks([case], models=["eq12"], sweep=sweep)
    tasks, _ = batch.plan_tasks([case], models=["eq12"], sweep={"smooth_px": [0, 2.5], "threshold": ["otsu"]})
    assert len(tasks) == 2


# ------------------------------------------------------------------ the real pipeline
SMALL_SCENE = ROOT / "scenes" / "small_test.toml"


def test_sample_case_real_pipeline_cli_scheduler_and_cache(tmp_path, client):
    """`mitsuspray batch` on the bundled sample, on an existing cluster (--scheduler)."""
    from mitsuspray import cli, io, pipeline
    from mitsuspray.scene import load_scene

    case = io.sample_case_path()
    out, cache_dir = tmp_path / "out", tmp_path / "cache"
    argv = ["batch", str(case), "--scene", str(SMALL_SCENE), "--out", str(out),
            "--models", "raw_mass99,eq12,incoherent", "--scheduler", client.scheduler.address,
            "--cache-dir", str(cache_dir), "--no-progress"]
    assert cli.main(argv) == 0
    rows = batch.read_table(out)
    times = io.read_case(case).times
    assert len(rows) == 3 * len(times) and all(r["error"] is None for r in rows)
    assert {r["case"] for r in rows} == {case.name}
    # validate's columns, in validate's order, after `case`.
    assert [c for c in rows[0] if c in pipeline.ROW_COLUMNS] == list(pipeline.ROW_COLUMNS)
    assert list(rows[0])[0] == "case"
    # Reference: run_snapshot called directly on the same snapshot (same function, same input).
    t = times[-1]
    ref = pipeline.run_snapshot(io.read_case(case).snapshot(t), load_scene(SMALL_SCENE),
                                models=("raw_mass99", "eq12", "incoherent"))
    for model in ("raw_mass99", "eq12", "incoherent"):
        got = next(r for r in rows if r["time_s"] == t and r["model"] == model)
        want = ref.row(model)
        assert got["penetration_m"] == pytest.approx(want["penetration_m"], rel=1e-12)
        if np.isfinite(want["cone_angle_deg"]):
            assert got["cone_angle_deg"] == pytest.approx(want["cone_angle_deg"], rel=1e-12)
        if model != "raw_mass99":
            np.testing.assert_allclose(np.load(out / got["image"]), ref.images[model], rtol=1e-12)

    # One optics table per snapshot (incoherent builds it), stored once, reused on rerun.
    tables = sorted((cache_dir / "optics-phase").rglob("*.npz"))
    assert len(tables) == len(times)
    stamps = [p.stat().st_mtime_ns for p in tables]
    assert cli.main(argv + ["--force", "--models", "incoherent"]) == 0
    assert sorted((cache_dir / "optics-phase").rglob("*.npz")) == tables
    assert [p.stat().st_mtime_ns for p in tables] == stamps  # read, not rewritten

    # A scene sweep over the sheet reuses the same optics table (optics do not depend on it)
    # and gives one row per sweep point; --no-cache writes nothing.
    out2 = tmp_path / "sweep"
    assert cli.main(["batch", str(case), "--scene", str(SMALL_SCENE), "--out", str(out2),
                     "--models", "incoherent", "--times", str(t), "--sweep",
                     "scene.sheet.thickness_mm=0.5,3", "--scheduler", client.scheduler.address,
                     "--cache-dir", str(cache_dir), "--no-progress"]) == 0
    sweep_rows = batch.read_table(out2)
    assert sorted(r["scene.sheet.thickness_mm"] for r in sweep_rows) == [0.5, 3.0]
    img = {r["scene.sheet.thickness_mm"]: np.load(out2 / r["image"]) for r in sweep_rows}
    assert img[3.0].sum() > img[0.5].sum()  # a thicker sheet lights more droplets
    assert sorted((cache_dir / "optics-phase").rglob("*.npz")) == tables
    empty_cache = tmp_path / "nocache"
    assert cli.main(["batch", str(case), "--scene", str(SMALL_SCENE), "--out", str(tmp_path / "nc"),
                     "--models", "incoherent", "--times", str(t), "--no-cache",
                     "--scheduler", client.scheduler.address, "--cache-dir", str(empty_cache),
                     "--no-progress"]) == 0
    assert not empty_cache.exists() or not list(empty_cache.rglob("*.npz"))


def test_cli_reports_failures_with_exit_code(tmp_path, client, capsys):
    from mitsuspray import cli

    assert cli.main(["batch", str(tmp_path / "nope"), "--out", str(tmp_path / "o"),
                     "--models", "eq12", "--scheduler", client.scheduler.address,
                     "--no-progress"]) == 1
    err = capsys.readouterr().err
    assert "nope" in err and "no such case" in err
    (tmp_path / "c").mkdir()
    assert cli.main(["batch", str(tmp_path / "c"), "--out", str(tmp_path / "o"), "--models", "eq13",
                     "--no-progress"]) == 2
    assert "unknown model" in capsys.readouterr().err


def test_second_batch_on_the_same_output_is_refused(tmp_path):
    case = write_case(tmp_path / "sprayE", times=TIMES[:1], n=20)
    out = tmp_path / "out"
    out.mkdir()
    with batch.driver._exclusive(out):  # a batch already writing into out/
        with pytest.raises(batch.BatchError, match="another batch is writing here"):
            batch.run_batch([case], out, models=["raw"], task_fn=fake_pipeline, progress=False)
    import dask

    with dask.config.set({"distributed.comm.timeouts.connect": "1s"}):
        with pytest.raises(batch.BatchError, match="cannot connect to the Dask scheduler"):
            with batch.dask_client("tcp://127.0.0.1:9"):  # nothing listens on the discard port
                pass


def test_render_models_are_grouped_with_their_reference(tmp_path, client):
    """With `render` asked for, a snapshot's models run as one task, so that the pipeline's
    errors against the converged render are filled in; Dr.Jit runs inside the workers."""
    from mitsuspray import io

    case = io.sample_case_path()
    t = io.read_case(case).times[-1]
    report = batch.run_batch([case], tmp_path / "out", scene=SMALL_SCENE,
                             models=["eq12", "render"], times=[t], client=client, progress=False)
    assert report.ok and report.n_tasks == 1, report.rows
    rows = {r["model"]: r for r in report.rows}
    assert rows["render"]["spp"] == 16  # scenes/small_test.toml [integrator] spp
    ref = np.load(tmp_path / "out" / rows["render"]["image"])
    eq12 = np.load(tmp_path / "out" / rows["eq12"]["image"])
    assert ref.shape == eq12.shape == (64, 64) and ref.max() > 0
    # eq12's errors were computed against the render of the same task: recomputed here from
    # the two saved images (nrmse of max-normalised images) and the two tips.
    a, b = eq12 / eq12.max(), ref / ref.max()
    assert rows["eq12"]["nrmse"] == pytest.approx(np.linalg.norm(a - b) / np.linalg.norm(b), rel=1e-12)
    pen_ref = rows["render"]["penetration_m"]
    assert rows["eq12"]["penetration_dev"] == pytest.approx(
        (rows["eq12"]["penetration_m"] - pen_ref) / pen_ref, rel=1e-12, abs=1e-15)
    assert 0 < rows["eq12"]["ssim"] < 1


def crashing_pipeline(cloud, scene, models=(), threshold=0.5):
    """fake_pipeline, except that the worker process dies (as on a segfault) at t = 1 ms."""
    if abs(cloud.time - 0.001) < 1e-9:
        os._exit(3)
    return fake_pipeline(cloud, scene, models=models, threshold=threshold)


def test_worker_that_dies_is_reported_and_the_others_finish(tmp_path):
    import dask
    from distributed import Client, LocalCluster

    case = write_case(tmp_path / "sprayF")
    # One task per worker thread at a time, and a task that kills its worker once is given up
    # (instead of killing 3 more restarted workers): so only the crashing task is blamed.
    cfg = {"distributed.scheduler.allowed-failures": 0, "distributed.scheduler.worker-saturation": 1.0}
    with dask.config.set(cfg), LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                                            dashboard_address=":0") as cluster, Client(cluster) as cl:
        report = batch.run_batch([case], tmp_path / "out", models=["raw"], task_fn=crashing_pipeline,
                                 client=cl, progress=False)
    assert report.failed == ["sprayF/t0.001/raw"]
    assert sorted(report.computed) == ["sprayF/t0.0005/raw", "sprayF/t0.0015/raw"]
    bad = next(r for r in report.rows if r["time_s"] == 0.001)
    assert "KilledWorker" in bad["error"]
    assert "KilledWorker" in (tmp_path / "out" / "errors.log").read_text()


def test_render_thread_limit_warns_only_for_a_missing_llvm_or_drjit(monkeypatch, caplog):
    # No libLLVM: a warning (the render itself then fails with the install instructions);
    # any other error while setting the thread count is a bug and surfaces.
    from mitsuspray._llvm import LLVMNotFoundError
    from mitsuspray.batch import worker

    monkeypatch.setattr(worker, "_render_threads_set", None)

    def no_llvm():
        raise LLVMNotFoundError("no libLLVM >= 17 found")

    monkeypatch.setattr(worker, "configure", no_llvm)
    with caplog.at_level("WARNING", logger=worker.log.name):
        worker.limit_render_threads(2, ("render",))
    assert "no libLLVM" in caplog.text and worker._render_threads_set is None

    def bug():
        raise TypeError("configure() takes no arguments")

    monkeypatch.setattr(worker, "configure", bug)
    with pytest.raises(TypeError, match="takes no arguments"):
        worker.limit_render_threads(2, ("render",))


def test_sharing_cores_warns_only_for_a_lost_connection(caplog):
    # A scheduler that cannot be reached leaves Dr.Jit's default pool (a warning); an error
    # raised on the workers (a bug in the thread split) surfaces.
    from distributed.comm.core import CommClosedError

    from mitsuspray.batch import driver

    class Client:
        def __init__(self, exc):
            self.exc = exc

        def scheduler_info(self):
            return {"workers": {"tcp://10.0.0.1:1": {}, "tcp://10.0.0.1:2": {}}}

        def run(self, fn, *args):
            raise self.exc

    with caplog.at_level("WARNING", logger=driver.log.name):
        driver._share_cores(Client(CommClosedError("in <TCP>: Stream is closed")))
    assert "Stream is closed" in caplog.text
    with pytest.raises(NameError, match="undefined_name"):
        driver._share_cores(Client(NameError("name 'undefined_name' is not defined")))


def _rewrite_keeping_size_and_mtime(path: Path, data: bytes) -> None:
    st = path.stat()
    assert len(data) == st.st_size
    path.write_bytes(data)
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns))  # as cp -p, rsync -a, tar x do
    assert path.stat().st_mtime_ns == st.st_mtime_ns and path.stat().st_size == st.st_size


def test_fingerprint_follows_content_not_size_and_mtime(tmp_path):
    # resume used to key on (size, mtime): a CSV whose diameters changed under a kept mtime
    # served the old task's results
    csv = tmp_path / "spray.csv"
    csv.write_bytes(b"x,y,z,d,nParticle\n0,0,0.001,1.75e-05,1\n")
    before = batch.input_fingerprint(csv, None)
    (task_before,), _ = batch.plan_tasks([csv], models=["raw"])
    _rewrite_keeping_size_and_mtime(csv, b"x,y,z,d,nParticle\n0,0,0.001,1.26e-05,1\n")
    assert batch.input_fingerprint(csv, None) != before
    (task_after,), _ = batch.plan_tasks([csv], models=["raw"])
    assert task_after.key == task_before.key and task_after.fingerprint != task_before.fingerprint
    # the same bytes again (a fresh copy with a new mtime): the finished task still counts
    csv.write_bytes(b"x,y,z,d,nParticle\n0,0,0.001,1.75e-05,1\n")
    assert batch.input_fingerprint(csv, None) == before
    # an OpenFOAM field of one time, rewritten in place
    case = write_case(tmp_path / "foam", times=TIMES[:2], n=20)
    fp = {t: batch.input_fingerprint(case, t) for t in TIMES[:2]}
    d = case / f"{TIMES[0]:g}" / "lagrangian" / "sprayCloud" / "d"
    raw = d.read_bytes()
    i = raw.index(b"e-")  # a digit before the first exponent: same length, another diameter
    j = i - 1
    new = raw[:j] + (b"1" if raw[j:j + 1] != b"1" else b"2") + raw[j + 1:]
    _rewrite_keeping_size_and_mtime(d, new)
    assert batch.input_fingerprint(case, TIMES[0]) != fp[TIMES[0]]
    assert batch.input_fingerprint(case, TIMES[1]) == fp[TIMES[1]]


def nan_cone_pipeline(cloud, scene, models=(), threshold=0.5):
    """fake_pipeline whose rows have no cone angle (NaN), as a model that found none."""
    out = fake_pipeline(cloud, scene, models, threshold)
    for r in out["rows"]:
        r["cone_angle_deg"] = float("nan")
    return out


def _strict(text: str):
    def refuse(name):
        raise ValueError(f"non-standard JSON constant {name}")
    return json.loads(text, parse_constant=refuse)


def test_task_records_are_standard_json_and_a_resume_gives_the_same_table(tmp_path, client):
    """done.json and batch.json parse with a strict parser (NaN written as null), and a resumed
    batch, which reads the rows back from done.json, writes the same results.csv (NaN stays NaN)."""
    case = write_case(tmp_path / "sprayN", times=TIMES[:1])
    out = tmp_path / "out"
    first = batch.run_batch([case], out, models=["raw"], task_fn=nan_cone_pipeline, client=client,
                            progress=False)
    assert len(first.computed) == 1
    for f in [*(out / "tasks").rglob("*.done.json"), out / "batch.json"]:
        doc = _strict(f.read_text())
        if f.name.endswith(".done.json"):
            assert doc["rows"][0]["cone_angle_deg"] is None
    csv_first = (out / "results.csv").read_bytes()
    again = batch.run_batch([case], out, models=["raw"], task_fn=nan_cone_pipeline, client=client,
                            progress=False)
    assert again.computed == [] and len(again.skipped) == 1
    assert (out / "results.csv").read_bytes() == csv_first
    row = batch.read_table(out)[0]
    assert row["cone_angle_deg"] != row["cone_angle_deg"]  # NaN, not None, in the resumed table
