"""Running a batch on :mod:`dask.distributed`: the cluster, the exclusive lock on the output
folder, resuming finished tasks, collecting rows and errors."""

from __future__ import annotations

import contextlib
import dataclasses
import fcntl
import json
import logging
import os
import signal
import socket
import sys
import threading
import time
import traceback
import uuid
from pathlib import Path
from typing import Any, Mapping, Sequence

from mitsuspray import _files, _lazy
from mitsuspray.optics import cache as _cache
from mitsuspray import models as _models
from mitsuspray._checks import check_output_dir, check_output_files
from mitsuspray.io.folders import check_output_outside_input
from mitsuspray.pipeline import blank_row
from mitsuspray.scene import as_scene
from mitsuspray.batch.plan import (
    DEFAULT_TASK_FN,
    BatchError,
    BatchTask,
    RunConfig,
    atomic_write_json,
    atomic_write_text,
    fn_name,
    plan_tasks,
)
from mitsuspray.batch.table import write_table
from mitsuspray.batch.worker import error_rows, execute_task, limit_render_threads, task_paths, uses_mitsuba

distributed = _lazy.load("distributed")
tqdm_auto = _lazy.load("tqdm.auto")

__all__ = ["BatchReport", "dask_client", "run_batch"]

log = logging.getLogger(__name__)

# ====================================================================== driver
@dataclasses.dataclass
class BatchReport:
    """What a batch did. ``rows`` is the results table (also on disk)."""

    out_dir: Path
    rows: list[dict[str, Any]]
    n_tasks: int
    skipped: list[str]  # task keys finished before and not rerun
    computed: list[str]  # task keys run and finished now
    failed: list[str]  # task keys that failed now
    case_errors: list[dict[str, Any]]
    seconds: float
    files: dict[str, Path]

    @property
    def ok(self) -> bool:
        return not self.failed and not self.case_errors

    def summary(self) -> str:
        s = (f"{self.n_tasks} task(s): {len(self.computed)} run, {len(self.skipped)} already done, "
             f"{len(self.failed)} failed; {len(self.case_errors)} case(s) unreadable; "
             f"{self.seconds:.1f} s; results in {self.files.get('csv', self.out_dir)}")
        return s


#: Row columns that hold a float (NaN when undefined) in every model's row.
_NUMBER_COLUMNS = tuple(k for k, v in blank_row(0.0, "", 0).items() if isinstance(v, float))


def _load_done(path: Path, task: BatchTask, out_dir: Path) -> dict | None:
    try:
        record = json.loads(path.read_text())
    except (FileNotFoundError, json.JSONDecodeError, OSError):
        return None
    if record.get("fingerprint") != task.fingerprint or record.get("status") != "done":
        return None
    if not all((out_dir / p).exists() for p in record.get("images", [])):
        return None
    for row in record.get("rows", []):  # done.json is standard JSON: a number column's NaN was written null
        for k in _NUMBER_COLUMNS:
            if k in row and row[k] is None:
                row[k] = float("nan")
    return record


def _default_workers() -> int:
    try:
        n = len(os.sched_getaffinity(0))
    except AttributeError:
        n = os.cpu_count() or 1
    return max(1, n)


@contextlib.contextmanager
def dask_client(scheduler: str | None = None, n_workers: int | None = None,
                processes: bool = True, **cluster_kwargs):
    """A :class:`distributed.Client`: to ``scheduler`` if given, else on a fresh LocalCluster.

    The LocalCluster has ``n_workers`` (default: the usable cores) single-threaded worker
    processes and no dashboard; it is closed on exit.
    """
    if scheduler:
        try:
            client = distributed.Client(scheduler)
        except (OSError, TimeoutError) as exc:
            raise BatchError(f"cannot connect to the Dask scheduler at {scheduler!r}: {exc}") from exc
        try:
            yield client
        finally:
            client.close()
        return
    n = n_workers or _default_workers()
    cluster_kwargs.setdefault("dashboard_address", ":0")  # no fixed port to collide on
    cluster_kwargs.setdefault("silence_logs", logging.ERROR)
    # Worker processes start with Ctrl-C ignored (inherited), so that an interrupt reaches
    # only this process, which closes the cluster, instead of every worker printing a traceback.
    main = threading.current_thread() is threading.main_thread()
    old = signal.signal(signal.SIGINT, signal.SIG_IGN) if main else None
    try:
        cluster = distributed.LocalCluster(n_workers=n, threads_per_worker=1, processes=processes,
                                           **cluster_kwargs)
    finally:
        if main:
            signal.signal(signal.SIGINT, old)
    with cluster, distributed.Client(cluster) as client:
        yield client


@contextlib.contextmanager
def _exclusive(out: Path):
    """Hold an advisory lock on ``out/.batch.lock`` for the batch (released if it dies)."""
    path = out / ".batch.lock"
    fh = open(path, "a+")
    try:
        try:
            fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            fh.seek(0)
            holder = fh.read().strip() or "another process"
            raise BatchError(f"{out}: another batch is writing here ({holder}); wait for it or "
                             "choose another --out") from None
        fh.seek(0)
        fh.truncate()
        fh.write(f"pid {os.getpid()} on {socket.gethostname()}")
        fh.flush()
        yield
    finally:
        fh.close()


def _scene_or_default(scene: Any) -> Any:
    """None or a path as a SceneSpec; anything else is passed to the task function as it is."""
    if scene is None or isinstance(scene, (str, os.PathLike)):
        return as_scene(scene)
    return scene


#: The files :func:`run_batch` writes at the top of its output folder.
BATCH_FILES = ("batch.json", "results.csv", "results.parquet", "errors.log")


def run_batch(
    cases: Sequence[str | os.PathLike],
    out_dir: str | os.PathLike,
    *,
    scene: Any = None,
    models: Sequence[str] | None = None,
    sweep: Mapping[str, Sequence[Any]] | None = None,
    times: Sequence[float] | None = None,
    group_models: bool | None = None,
    scheduler: str | None = None,
    client: Any = None,
    n_workers: int | None = None,
    processes: bool = True,
    use_cache: bool | None = None,
    cache_root: str | os.PathLike | None = None,
    task_fn: Any = DEFAULT_TASK_FN,
    open_case: Any = None,
    force: bool = False,
    progress: bool = True,
    check_models: bool | None = None,
) -> BatchReport:
    """Run every (case, snapshot, model[, sweep point]) as a Dask task; resumable.

    Parameters
    ----------
    cases : case folders (anything :func:`mitsuspray.io.read_case` opens) or snapshot files.
    out_dir : output folder (created); see the module docstring for its layout.
    scene : SceneSpec, path of a scene TOML, or None for the paper's scene.
    models : registered model names (:mod:`mitsuspray.models`; default: the registry's
        ``"batch"`` set).
    sweep : parameter sweep, name -> list of values (Cartesian product). ``scene.<path>``
        names set a scene field (``scene.sheet.thickness_m``); other names are passed as
        keyword arguments to the task function. Each value is one more column.
    times : only these snapshot times, s (each must match a snapshot); None: all.
    group_models : True: one task per snapshot running all models (one read, one optics
        table, and the pipeline's comparison columns ``penetration_dev``, ``nrmse``, ``ssim``
        against the converged ``render``); False: one task per model (finer load balance and
        resume; comparison columns NaN). None (default): grouped when the reference model
        (``render``) is asked for.
    scheduler : address of an existing Dask scheduler (``tcp://host:8786``); None starts a
        LocalCluster of ``n_workers`` single-threaded worker processes (default: cores).
    client : an existing :class:`distributed.Client` to use instead (not closed).
    use_cache, cache_root : the on-disk cache of Mie tables (:mod:`mitsuspray.optics.cache`);
        ``use_cache=None`` follows this process (``MITSUSPRAY_NO_CACHE``,
        :func:`mitsuspray.optics.cache.configure`); ``cache_root=None`` lets each worker use its
        default (``$MITSUSPRAY_CACHE`` or ``~/.cache/mitsuspray``) unless this process
        configured one.
    task_fn : the per-snapshot function, ``fn(cloud, scene, models=..., **params)`` returning
        a SnapshotResult (``.rows``, ``.images``), or ``"module:function"``. Default:
        :func:`mitsuspray.pipeline.run_snapshot`.
    open_case : opener ``fn(path) -> case`` with ``.times`` and ``.snapshot(t)`` (default
        :func:`mitsuspray.io.read_case`), or ``"module:function"``.
    force : rerun tasks even when their done-file matches.
    progress : show a progress bar (tqdm, on stderr).

    Returns
    -------
    BatchReport; the table is also written to ``out_dir/results.{parquet,csv}``.
    A KeyboardInterrupt stops the batch after writing the table of what finished.
    """
    t_start = time.perf_counter()
    out = check_output_dir(out_dir, "out_dir").resolve()
    check_output_outside_input(out_dir, [c for c in cases if isinstance(c, (str, os.PathLike))], "out_dir")
    check_output_files(out, BATCH_FILES, "out_dir")
    out.mkdir(parents=True, exist_ok=True)
    with _exclusive(out):
        return _run_batch(
            cases, out, t_start, scene=scene, models=models, sweep=sweep, times=times,
            group_models=group_models, scheduler=scheduler, client=client, n_workers=n_workers,
            processes=processes, use_cache=use_cache, cache_root=cache_root, task_fn=task_fn,
            open_case=open_case, force=force, progress=progress, check_models=check_models)


def _run_batch(cases, out: Path, t_start: float, *, scene, models, sweep, times, group_models,
               scheduler, client, n_workers, processes, use_cache, cache_root, task_fn, open_case,
               force, progress, check_models) -> BatchReport:
    if check_models is None:
        check_models = task_fn == DEFAULT_TASK_FN
    if models is None:
        models = _models.names("batch")
    if group_models is None:
        group_models = _models.reference() in models
    if use_cache is None:
        use_cache = _cache.cache_enabled()
    if cache_root is None and _cache.configured_root() is not None:
        cache_root = _cache.configured_root()
    scene_obj = _scene_or_default(scene) if task_fn == DEFAULT_TASK_FN or scene is not None else None
    tasks, case_errors = plan_tasks(
        cases, models=models, scene=scene_obj, sweep=sweep, times=times,
        group_models=group_models, task_fn=task_fn, open_case=open_case, check_models=check_models,
    )
    first: dict[str, BatchTask] = {}
    for t in tasks:
        other = first.setdefault(t.key, t)
        if other is not t:
            why = ("their sweep points give the same label: a sweep value is repeated, or two "
                   "values agree to 6 significant digits, or two parameters share the last part "
                   "of their names"
                   if other.case_path == t.case_path else "give the cases distinct names")
            raise BatchError(f"two tasks would write the same outputs {t.key!r} ({other.label} and "
                             f"{t.label}): {why}")
    sweep_names = list(sweep or {})
    atomic_write_json(out / "batch.json", {
        "cases": [str(Path(c).expanduser().resolve()) for c in cases], "models": list(models),
        "sweep": {k: list(v) if isinstance(v, (list, tuple)) else v for k, v in (sweep or {}).items()},
        "times": None if times is None else list(times), "group_models": group_models,
        "scene": _files.json_default_repr(scene_obj) if scene_obj is not None else None,
        "task_fn": fn_name(task_fn), "n_tasks": len(tasks), "use_cache": use_cache,
        "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    })

    records: dict[str, dict] = {}
    skipped: list[str] = []
    pending: list[BatchTask] = []
    for task in tasks:
        done = None if force else _load_done(task_paths(out, task)["done"], task, out)
        if done is not None:
            records[task.key] = done
            skipped.append(task.key)
        else:
            pending.append(task)

    computed: list[str] = []
    failed: list[str] = []
    errors_log = out / "errors.log"
    log_lines: list[str] = []
    for err in case_errors:
        log_lines.append(f"== case {err['case']}\n{err['error']}\n")

    def finish_table() -> dict[str, Path]:
        rows = []
        for task in tasks:
            rec = records.get(task.key)
            if rec is None:
                continue
            for row in rec["rows"]:
                rows.append({"case": task.case, **row})
        for err in case_errors:
            rows.append({"case": err["case"], "time_s": None, "model": None, "error": err["error"]})
        files = write_table(rows, out, sweep_names)
        if log_lines:
            old = errors_log.read_text() if errors_log.exists() else ""
            stamp = time.strftime("%Y-%m-%d %H:%M:%S")
            atomic_write_text(errors_log, old + f"\n### batch run {stamp}\n" + "\n".join(log_lines))
        files["errors_log"] = errors_log
        nonlocal_rows.extend(rows)
        return files

    nonlocal_rows: list[dict[str, Any]] = []
    bar = None
    if progress:
        bar = tqdm_auto.tqdm(total=len(tasks), initial=len(skipped), desc="mitsuspray batch", unit="task",
                             dynamic_ncols=True, file=sys.stderr)
    files: dict[str, Path] = {}
    try:
        if pending:
            config = RunConfig(
                out_dir=str(out), scene=scene_obj, task_fn=task_fn, use_cache=use_cache,
                cache_root=str(cache_root) if cache_root else None,
                render_threads=None,  # set per worker by _share_cores (all clusters)
                open_case=open_case,
            )
            ctx = contextlib.nullcontext(client) if client is not None else \
                dask_client(scheduler, n_workers, processes=processes)
            with ctx as cl:
                _run_pending(cl, pending, config, records, computed, failed, log_lines, bar)
    except KeyboardInterrupt:
        log.warning("batch interrupted; writing the table of finished tasks")
        # tasks that finished on a worker (done-file written) before the client collected them
        for task in pending:
            if task.key not in records:
                rec = _load_done(task_paths(out, task)["done"], task, out)
                if rec is not None:
                    records[task.key] = rec
                    computed.append(task.key)
        files = finish_table()
        raise
    finally:
        if bar is not None:
            bar.close()
    files = finish_table()
    return BatchReport(out, nonlocal_rows, len(tasks), skipped, computed, failed, case_errors,
                       time.perf_counter() - t_start, files)


def _threads_for_this_worker(workers_per_host: dict[str, int], dask_worker=None) -> int:
    """On a worker: give Dr.Jit (cores of this host) / (workers on this host) threads."""
    host = dask_worker.address.rsplit(":", 1)[0] if dask_worker is not None else ""
    n = max(1, _default_workers() // max(1, workers_per_host.get(host, 1)))
    limit_render_threads(n)
    return n


def _share_cores(client) -> None:
    """Before render tasks: split each host's cores among its worker processes, so that N
    workers on one machine do not each start a Dr.Jit pool as large as the machine."""
    try:
        workers = client.scheduler_info().get("workers", {})
        per_host: dict[str, int] = {}
        for addr in workers:
            host = addr.rsplit(":", 1)[0]
            per_host[host] = per_host.get(host, 0) + 1
        client.run(_threads_for_this_worker, per_host)
    except OSError as exc:  # lost connection / timeout (distributed's CommClosedError is one):
        # rendering still works with Dr.Jit's default pool
        log.warning("could not set the render threads of the workers: %s", exc)


def _run_pending(client, pending, config, records, computed, failed, log_lines, bar) -> None:
    if any(uses_mitsuba(t.models) for t in pending):
        _share_cores(client)
    futures = {}
    for task in pending:
        fut = client.submit(execute_task, task, config, key=f"mitsuspray-{task.fingerprint[:16]}-"
                            f"{uuid.uuid4().hex[:6]}", pure=False, retries=0)
        futures[fut] = task
    try:
        for fut in distributed.as_completed(futures):
            task = futures[fut]
            try:
                record = fut.result()
            except Exception as exc:  # the worker died (KilledWorker), or the task could not run
                record = {"status": "failed", "task": task.key, "rows": error_rows(task, exc),
                          "error": f"{type(exc).__name__}: {exc}",
                          "traceback": "".join(traceback.format_exception(exc))}
            records[task.key] = record
            if record.get("status") == "done":
                computed.append(task.key)
            else:
                failed.append(task.key)
                log_lines.append(f"== {task.label} [{task.key}]\n{record.get('traceback') or record.get('error')}")
                msg = f"failed: {task.label}: {record.get('error')}"
                if bar is not None:
                    bar.write(msg, file=sys.stderr)
                else:
                    log.warning(msg)
            if bar is not None:
                bar.update(1)
                if failed:
                    bar.set_postfix(failed=len(failed))
    finally:
        for fut in futures:
            if not fut.done():
                fut.cancel()
