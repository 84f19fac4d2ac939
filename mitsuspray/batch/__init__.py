"""Batches of snapshots, cases, models and parameter sweeps as Dask tasks.

One *task* is one (case, snapshot time, model[, sweep point]); it reads its snapshot on the
worker, calls the per-snapshot pipeline (:func:`mitsuspray.pipeline.run_snapshot` by default;
any function ``fn(cloud, scene, models=..., **params)`` returning the same kind of result can
be injected) and writes its outputs itself. mitsuspray has no scheduler of its own: tasks run
on :mod:`dask.distributed`, by default on a :class:`~distributed.LocalCluster` on this machine
(one single-threaded worker process per core), or on an existing cluster given by the address
of its scheduler (cases and the output folder must then be on a file system all workers see).

Output folder layout (``DIR``)::

    DIR/results.parquet, DIR/results.csv   one tidy row per task (and model), column ``case``
                                           first, then the pipeline's columns (``time_s, model,
                                           penetration_m, cone_angle_deg, seconds, ...``), any
                                           sweep parameters, ``image``, ``error``
    DIR/errors.log                         every failed task with its traceback
    DIR/batch.json                         what was asked for (cases, models, scene, sweep)
    DIR/images/<case>/t<time>/<model>.npy  float64 image (rows, cols), as the model returned it
    DIR/images/<case>/t<time>/<model>.png  preview: linear, clipped at the 99.5th percentile
                                           of the positive pixels, grey
    DIR/tasks/<case>/t<time>/<model>.done.json    written LAST, when everything else of the
                                           task is complete; holds the rows and a fingerprint
    DIR/tasks/<case>/t<time>/<model>.failed.json  the error of the last failed attempt

Safety: every file is written under a temporary name in its final folder and renamed with
:func:`os.replace` once complete, so an interrupted batch never leaves a half-written file
under a final name. A rerun skips every task whose done-file exists and whose fingerprint (a
hash of the case path, time, model, scene, sweep point, task function, case opener, mitsuspray
version and the content (SHA-256) of every input file of the snapshot, see
:func:`input_fingerprint`) matches; everything else (never finished, failed, asked for with
other settings, or whose input files changed) is run.
A task that raises is caught on its worker: its row gets the error, the traceback goes to
``errors.log``, and the other tasks go on. A worker that dies is reported the same way.

Caching: workers use :mod:`mitsuspray.optics.cache` (``use_cache=False`` / ``--no-cache`` bypasses
it); :func:`mitsuspray.optics.build_optics` caches its own tables there, so optics tables are
computed once per distinct input across models, sweep points, reruns and workers.

Modules, in the order a batch runs: :mod:`~mitsuspray.batch.plan` (tasks, fingerprints),
:mod:`~mitsuspray.batch.worker` (one task on a worker), :mod:`~mitsuspray.batch.table` (the
results table) and :mod:`~mitsuspray.batch.driver` (the Dask run, :func:`run_batch`).
"""

from __future__ import annotations

from mitsuspray.batch.driver import BatchReport, dask_client, run_batch
from mitsuspray.batch.plan import (DEFAULT_TASK_FN, LEADING_COLUMNS, TRAILING_COLUMNS, BatchError,
    BatchTask, RunConfig, input_fingerprint, plan_tasks, replace_field)
from mitsuspray.batch.table import read_table, write_table
from mitsuspray.batch.worker import execute_task, task_paths

__all__ = ["BatchReport", "dask_client", "run_batch", 
           "DEFAULT_TASK_FN", "LEADING_COLUMNS", "TRAILING_COLUMNS", "BatchError", "BatchTask", "RunConfig",
           "input_fingerprint", "plan_tasks", "replace_field", "read_table", "write_table", "execute_task",
           "task_paths"]
