"""The worker side of a batch: read a task's snapshot, run the task function, write the
images, previews and the done-file (all atomically)."""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import os
import socket
import threading
import time
import traceback
from collections import OrderedDict
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from mitsuspray.optics import cache as _cache
from mitsuspray import models as _models
from mitsuspray._files import atomic_path
from mitsuspray._llvm import LLVMNotFoundError, configure, drjit as dr
from mitsuspray.io.images import write_png_preview
from mitsuspray.batch.plan import (
    BatchTask,
    RunConfig,
    atomic_write_json,
    default_open_case,
    fn_name,
    param_label,
    resolve_ref,
    safe_name,
    scene_for,
)

__all__ = ["task_paths", "uses_mitsuba", "limit_render_threads", "execute_task", "error_rows"]

log = logging.getLogger(__name__)

# ====================================================================== worker side
_case_lru: "OrderedDict[tuple[str, str], Any]" = OrderedDict()
_case_lock = threading.Lock()


def _load_snapshot(task: BatchTask, open_case: Any):
    """Read the task's snapshot (cases are opened once per worker process and kept)."""
    opener = resolve_ref(open_case) if open_case is not None else default_open_case
    lru_key = (task.case_path, fn_name(opener))
    with _case_lock:
        case = _case_lru.get(lru_key)
    if case is None:
        case = opener(task.case_path)
        with _case_lock:
            _case_lru[lru_key] = case
            while len(_case_lru) > 8:
                _case_lru.popitem(last=False)
    return case.snapshot(task.time_s)


def _plain(value: Any) -> Any:
    """A JSON/Parquet-friendly scalar for a result row (arrays and objects are dropped)."""
    if isinstance(value, np.generic):
        value = value.item()
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    if isinstance(value, Path):
        return str(value)
    return _DROP


_DROP = object()


def _result_rows_images(result: Any, task: BatchTask) -> tuple[list[dict], dict[str, np.ndarray]]:
    """Rows and images from a SnapshotResult (or a compatible dict/list)."""
    rows: Any = None
    images: Any = None
    if isinstance(result, Mapping):
        rows, images = result.get("rows"), result.get("images")
    elif isinstance(result, (list, tuple)):
        rows = result
    else:
        rows = getattr(result, "rows", None)
        if rows is None and callable(getattr(result, "to_rows", None)):
            rows = result.to_rows()
        images = getattr(result, "images", None)
    if rows is None:
        raise TypeError(f"{task.label}: the task function returned {type(result).__name__}, "
                        "which has no rows")
    out_rows = []
    for row in rows:
        if dataclasses.is_dataclass(row) and not isinstance(row, type):
            row = dataclasses.asdict(row)
        elif not isinstance(row, Mapping):
            row = dict(row)
        clean = {k: v for k, v in ((str(k), _plain(v)) for k, v in row.items()) if v is not _DROP}
        if clean.get("time_s") is None and task.time_s is not None:
            clean["time_s"] = task.time_s
        out_rows.append(clean)
    out_images: dict[str, np.ndarray] = {}
    for name, img in (dict(images) if images else {}).items():
        if img is None:
            continue
        arr = np.asarray(getattr(img, "image", img), dtype=np.float64)
        if arr.ndim == 2:
            out_images[str(name)] = arr
    return out_rows, out_images


def _save_image(stem: Path, image: np.ndarray) -> list[Path]:
    """Write ``stem.npy`` (float64) and ``stem.png`` (preview), each atomically."""
    npy = stem.parent / f"{stem.name}.npy"
    with atomic_path(npy) as tmp:
        with open(tmp, "wb") as fh:
            np.save(fh, image)
    png = stem.parent / f"{stem.name}.png"
    write_png_preview(png, image)
    return [npy, png]


def task_paths(out_dir: str | os.PathLike, task: BatchTask) -> dict[str, Path]:
    """Where a task's done-file, failure file and image stems live."""
    out = Path(out_dir)
    return {
        "done": out / "tasks" / f"{task.key}.done.json",
        "failed": out / "tasks" / f"{task.key}.failed.json",
        "images": out / "images" / Path(task.key).parent,  # images/<case>/t<time>/
    }


_render_threads_set: int | None = None


def uses_mitsuba(models: Sequence[str]) -> bool:
    """Whether any of ``models`` renders with Mitsuba (names a custom task function may
    invent, outside the registry, do not)."""
    return any(_models.is_registered(m) and _models.get(m).uses_mitsuba for m in models)


def limit_render_threads(n: int | None, models: Sequence[str] | None = None) -> None:
    """Give Dr.Jit ``n`` threads in this worker (cores / workers), before rendering: when one of
    ``models`` renders with Mitsuba, or always when ``models`` is None."""
    global _render_threads_set
    if not n or _render_threads_set == n or (models is not None and not uses_mitsuba(models)):
        return
    try:
        configure()
        dr.set_thread_count(int(n))
        _render_threads_set = n
    except (LLVMNotFoundError, ImportError) as exc:  # the render itself reports these clearly
        log.warning("could not set Dr.Jit's thread count: %s", exc)


def execute_task(task: BatchTask, config: RunConfig) -> dict[str, Any]:
    """Run one task on a worker; never raises for errors of the task itself.

    Returns ``{"status": "done"|"failed", "rows": [...], "error": str|None, ...}``. The
    done-file is written last, after every image; the failure file of an earlier attempt
    is removed on success.
    """
    paths = task_paths(config.out_dir, task)
    t0 = time.perf_counter()
    try:
        with _cache.settings(enabled=config.use_cache,
                             root=config.cache_root if config.cache_root else None):
            limit_render_threads(config.render_threads, task.models)
            fn = resolve_ref(config.task_fn)
            cloud = _load_snapshot(task, config.open_case)
            scene, kwargs = scene_for(config.scene, task.params)
            result = fn(cloud, scene, models=task.models, **kwargs)
            rows, images = _result_rows_images(result, task)
        if task.time_s is None:
            t_cloud = getattr(cloud, "time", None)
            for row in rows:
                row.setdefault("time_s", t_cloud)
        saved: dict[str, str] = {}
        suffix = f"__{param_label(task.params)}" if task.params else ""
        for name, img in images.items():
            written = _save_image(paths["images"] / f"{safe_name(name)}{suffix}", img)
            saved[name] = str(written[0].relative_to(config.out_dir))
        for row in rows:
            row["image"] = saved.get(str(row.get("model")))
            row["error"] = None
            for name, value in task.params:
                row[name] = _plain(value) if _plain(value) is not _DROP else repr(value)
        record = {
            "status": "done", "task": task.key, "label": task.label, "fingerprint": task.fingerprint,
            "rows": rows, "images": sorted(saved.values()),
            "seconds": time.perf_counter() - t0, "worker": f"{socket.gethostname()}:{os.getpid()}",
            "finished_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        }
        atomic_write_json(paths["done"], record)  # LAST: marks the task complete
        with contextlib.suppress(FileNotFoundError):
            paths["failed"].unlink()
        return record
    except Exception as exc:
        tb = traceback.format_exc()
        record = {
            "status": "failed", "task": task.key, "label": task.label,
            "fingerprint": task.fingerprint, "rows": error_rows(task, exc),
            "error": f"{type(exc).__name__}: {exc}", "traceback": tb,
            "seconds": time.perf_counter() - t0, "worker": f"{socket.gethostname()}:{os.getpid()}",
        }
        try:
            atomic_write_json(paths["failed"], record)
        except OSError as io_exc:
            record["traceback"] += f"\n(could not write {paths['failed']}: {io_exc})"
        return record


def error_rows(task: BatchTask, exc: BaseException | str) -> list[dict[str, Any]]:
    """One row per model of ``task`` carrying the error message ``exc``."""
    msg = exc if isinstance(exc, str) else f"{type(exc).__name__}: {exc}"
    rows = []
    for model in task.models:
        row: dict[str, Any] = {"case": task.case, "time_s": task.time_s, "model": model,
                               "image": None, "error": msg}
        for name, value in task.params:
            row[name] = _plain(value) if _plain(value) is not _DROP else repr(value)
        rows.append(row)
    return rows
