"""Atomic output files and their JSON encoding.

Atomic: write to a hidden temporary name beside the target, rename when complete.

An interrupted run never leaves a half-written file that looks done: readers see the old file
or the complete new one (``os.replace`` is atomic on POSIX within one folder).
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import os
import re
import shutil
import uuid
from pathlib import Path
from typing import Any

import numpy as np

from mitsuspray._checks import check_output_file, check_output_name

__all__ = ["temporary_name", "remove_dead_temporaries", "atomic_path", "atomic_write_bytes", "atomic_write_text",
           "json_default", "json_default_repr", "json_object_hook", "plain_json", "atomic_savefig"]


def temporary_name(path: Path) -> Path:
    """Hidden name next to ``path`` ending in ``.tmp`` (unique per process and call), at most
    :data:`mitsuspray._checks.TEMPORARY_NAME_EXTRA` bytes longer than its name."""
    return path.parent / f".{path.name}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp"


#: A name made by :func:`temporary_name`: ``.<name>.<pid>.<8 hex>.tmp``.
_TEMPORARY = re.compile(r"^\.(?P<name>.+)\.(?P<pid>\d+)\.[0-9a-f]{8}\.tmp$")


def _process_running(pid: int) -> bool:
    """Whether a process of this id runs on this host (unknown counts as running)."""
    if pid <= 0:
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:  # PermissionError: another user's process
        return True
    return True


def remove_dead_temporaries(folder: str | os.PathLike, name: str | None = None) -> list[Path]:
    """Remove the temporaries in ``folder`` (files or folders named by :func:`temporary_name`,
    for the target ``name`` only when given) whose process no longer runs: what a run killed
    by SIGKILL (or a power cut) leaves behind. Those of running processes are kept, also when
    their pid was reused. On a file system shared between hosts, a temporary of another host's
    running process whose pid is free here would be removed: give such runs their own folders.
    Returns the paths removed."""
    gone: list[Path] = []
    try:
        entries = list(Path(folder).iterdir())
    except OSError:  # not there (yet), or not readable: nothing to clean
        return gone
    for p in entries:
        m = _TEMPORARY.match(p.name)
        if m is None or (name is not None and m["name"] != name) or _process_running(int(m["pid"])):
            continue
        with contextlib.suppress(OSError):
            if p.is_dir() and not p.is_symlink():
                shutil.rmtree(p)
            else:
                p.unlink()
            gone.append(p)
    return gone


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, *, fsync: bool = False):
    """Yield a temporary path next to ``path``; on success rename it to ``path``.

    Writers must name the file format explicitly (the temporary name ends in ``.tmp``).
    On an exception the temporary file is removed and ``path`` is left as it was. A name whose
    temporary is too long for its folder is an :class:`mitsuspray._checks.OutputPathError`.
    """
    path = Path(path)
    check_output_name(path, "output")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = temporary_name(path)
    try:
        yield tmp
        if fsync and tmp.exists():
            with open(tmp, "rb") as fh:
                os.fsync(fh.fileno())
        os.replace(tmp, path)
    finally:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()


@contextlib.contextmanager
def atomic_paths(*paths: str | os.PathLike):
    """Yield temporary paths for several outputs that appear together or not at all.

    Every target is checked (not a folder, its folder writable) before the caller writes;
    after the caller returns, all are renamed into place. If a rename still fails, the
    targets already renamed are removed again, so that no subset is left that looks done
    (an older file of the same name is then lost, never mixed with new ones).
    """
    targets = [Path(p) for p in paths]
    for p in targets:
        check_output_file(p, "output")
        p.parent.mkdir(parents=True, exist_ok=True)
    tmps = [temporary_name(p) for p in targets]
    try:
        yield tmps
        done: list[Path] = []
        try:
            for tmp, p in zip(tmps, targets):
                os.replace(tmp, p)
                done.append(p)
        except OSError:
            for p in done:
                with contextlib.suppress(OSError):
                    p.unlink()
            raise
    finally:
        for tmp in tmps:
            with contextlib.suppress(FileNotFoundError):
                tmp.unlink()


def atomic_write_bytes(path: str | os.PathLike, data: bytes, *, fsync: bool = False) -> Path:
    with atomic_path(path, fsync=fsync) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def atomic_write_text(path: str | os.PathLike, text: str, *, fsync: bool = False) -> Path:
    with atomic_path(path, fsync=fsync) as tmp:
        with open(tmp, "w", encoding="utf-8", newline="") as fh:
            fh.write(text)
    return Path(path)


def json_default(value: Any) -> Any:
    """``json.dumps(default=...)`` for mitsuspray's files: NumPy scalars and arrays as numbers
    and lists, paths as strings, complex numbers as ``{"__complex__": [real, imag]}`` (read back
    by :func:`json_object_hook`), dataclasses as dicts of their fields; anything else is a
    TypeError (the caller decides whether a lossy ``repr`` is acceptable, see
    :func:`json_default_repr`)."""
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, os.PathLike):
        return os.fspath(value)
    if isinstance(value, complex):
        return {"__complex__": [value.real, value.imag]}
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: getattr(value, f.name) for f in dataclasses.fields(value)}
    raise TypeError(f"{type(value).__name__} is not JSON-serialisable")


def json_default_repr(value: Any) -> Any:
    """:func:`json_default`, with ``repr(value)`` for what it cannot encode (metadata files
    meant for people, where a readable note beats a failed write)."""
    try:
        return json_default(value)
    except TypeError:
        return repr(value)


def json_object_hook(d: dict) -> Any:
    """``json.loads(object_hook=...)`` undoing :func:`json_default`'s complex encoding."""
    if set(d) == {"__complex__"}:
        re_, im = d["__complex__"]
        return complex(re_, im)
    return d


def plain_json(obj: Any) -> Any:
    """``obj`` as plain JSON values (dicts with string keys, lists, numbers, strings), encoded
    as by :func:`json_default_repr`."""
    return json.loads(json.dumps(obj, default=json_default_repr))


def finite_or_null(obj: Any) -> Any:
    """``obj`` (plain JSON values) with every NaN or infinite float replaced by None, so that
    ``json.dumps(..., allow_nan=False)`` writes standard JSON (``null``): bare ``NaN`` is
    Python's extension, which strict parsers (JavaScript's ``JSON.parse``, ``jq``) refuse."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: finite_or_null(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [finite_or_null(v) for v in obj]
    return obj


def strict_json_text(obj: Any, **kw) -> str:
    """Standard JSON of ``obj`` (encoded as by :func:`json_default_repr`; NaN and infinities
    as ``null``)."""
    return json.dumps(finite_or_null(plain_json(obj)), allow_nan=False, **kw)


def atomic_savefig(fig, out_png) -> Path:
    """Save a matplotlib figure as a PNG (150 dpi) atomically; returns the path."""
    out = Path(out_png)
    if out.suffix.lower() != ".png":
        raise ValueError(f"out_png must end in .png, got {str(out_png)!r}")
    with atomic_path(out) as tmp:
        fig.savefig(tmp, dpi=150, format="png")
    return out
