"""Up-front checks of arguments and output locations, shared by the CLI and the API.

Each check raises a ``ValueError`` subclass whose message names the argument (a CLI option
such as ``--out`` or an API keyword) and the offending value, *before* any work starts, so
that a bad argument never costs a render and never leaves a partial output behind.
"""

from __future__ import annotations

import errno
import os
import tempfile
from pathlib import Path

#: Seeds are unsigned 32-bit integers (Mitsuba's sampler seed).
SEED_LIMIT = 2**32
#: Odd multiplier spreading the render passes of one seed over the 32-bit seed space.
_PASS_STRIDE = 1000003


class ArgumentError(ValueError):
    """An argument outside its allowed range (names the argument and the value)."""


class OutputPathError(ValueError):
    """An output location that cannot be written (names the path and why)."""


def check_seed(seed, arg: str = "seed") -> int | None:
    """``seed`` as an int in [0, 2**32), None passes through; else :class:`ArgumentError`."""
    if seed is None:
        return None
    if isinstance(seed, bool) or not float(seed).is_integer():
        raise ArgumentError(f"{arg} must be an integer in [0, 2**32), got {seed!r}")
    seed = int(seed)
    if not 0 <= seed < SEED_LIMIT:
        raise ArgumentError(f"{arg} must be in [0, 2**32) = [0, {SEED_LIMIT - 1}], got {seed}")
    return seed


def pass_seed(seed: int, index: int) -> int:
    """Seed of render pass ``index`` of a render with ``seed``: ``(seed * 1000003 + index)``
    modulo 2**32, so any seed in [0, 2**32) gives valid, distinct-per-pass 32-bit seeds
    (the multiplier is odd, so different seeds never share their first pass's seed)."""
    return (int(seed) * _PASS_STRIDE + int(index)) % SEED_LIMIT


#: Most samples per pixel a render takes (as the scene's keys): beyond it a render would run for
#: days, and Mitsuba's sample count overflows at 2**32.
MAX_SPP = 1 << 24


def check_count(value, arg: str, minimum: int = 1, maximum: int | None = None) -> int | None:
    """An integer count (samples per pixel, workers...) >= ``minimum`` (and <= ``maximum``);
    None passes through."""
    if value is None:
        return None
    if isinstance(value, bool) or not float(value).is_integer() or int(value) < minimum:
        raise ArgumentError(f"{arg} must be an integer >= {minimum}, got {value!r}")
    if maximum is not None and int(value) > maximum:
        raise ArgumentError(f"{arg} must be an integer <= {maximum} ({maximum:.3g}), got {value!r}")
    return int(value)


#: Bytes the atomic writers' hidden temporary name (``.<name>.<pid>.<8 hex>.tmp``,
#: :func:`mitsuspray._files.temporary_name`) adds to its target's name, for pids of up to 7
#: digits (Linux's most, 2**22).
TEMPORARY_NAME_EXTRA = len(".") + len(".4194304.0123abcd.tmp")

#: Longest file name where the file system does not say (``PC_NAME_MAX``), bytes.
DEFAULT_NAME_MAX = 255


def _exists(p: Path) -> bool:
    try:
        return p.exists()
    except OSError as exc:  # a name too long for its folder (Python 3.11 raises): not there
        if exc.errno != errno.ENAMETOOLONG:
            raise
        return False


def _nearest_existing(path: Path) -> Path:
    p = path
    while not _exists(p) and p != p.parent:
        p = p.parent
    return p


def _name_max(folder: Path) -> int:
    """Longest file name ``folder``'s file system takes, bytes (:data:`DEFAULT_NAME_MAX` where
    it does not say)."""
    try:
        n = os.pathconf(folder, "PC_NAME_MAX")
    except (OSError, ValueError, AttributeError):  # no pathconf (Windows), or no such key
        return DEFAULT_NAME_MAX
    return int(n) if n and n > 0 else DEFAULT_NAME_MAX


def check_output_name(path, arg: str = "--out", temporary: bool = True) -> Path:
    """An output path whose names fit its file system; else :class:`OutputPathError`.

    Checked: each folder still to be created and the final name are at most the nearest
    existing folder's ``PC_NAME_MAX`` bytes, and with ``temporary`` so is the hidden temporary
    name the atomic writers write under first (:data:`TEMPORARY_NAME_EXTRA` bytes longer): a
    name that fits but whose temporary does not failed at the end of a render, after all its
    work (``[Errno 36] File name too long``).
    """
    p = Path(path).expanduser()
    base = _nearest_existing(p)
    limit = _name_max(base if base.is_dir() else base.parent)
    parts = p.relative_to(base).parts if base != p else ()
    for part in parts[:-1]:
        if (n := len(os.fsencode(part))) > limit:
            raise OutputPathError(f"{arg} {p}: a folder name in it is {n} bytes, longer than the {limit} "
                                  "its file system allows; choose a shorter name")
    n = len(os.fsencode(p.name))
    most = limit - TEMPORARY_NAME_EXTRA if temporary else limit
    if n > most:
        why = (f"; it is written first under a hidden temporary name {TEMPORARY_NAME_EXTRA} bytes longer, "
               f"so at most {most} bytes fit" if temporary else "")
        raise OutputPathError(f"{arg} {p}: the name is {n} bytes, and its folder's file system allows "
                              f"{limit}{why}; choose a shorter name")
    return p


def _can_write_in(folder: Path) -> str | None:
    """None if a file can be created in ``folder``, else the reason. Tried for real (a temporary
    folder made and removed at once): ``os.access`` says yes to root everywhere, also on
    read-only or virtual file systems such as /proc."""
    if not os.access(folder, os.W_OK | os.X_OK):
        return "is not writable"
    try:
        os.rmdir(tempfile.mkdtemp(prefix=".mitsuspray-probe-", dir=folder))
    except OSError as exc:
        return f"is not writable ({exc.strerror})"
    return None


def _describe(path: Path) -> str:
    if path.is_dir():
        return "a directory"
    if path.is_file():
        return "a file"
    return "not a regular file or directory (a device, socket or pipe)"


def check_output_files(folder, names, arg: str = "--out") -> None:
    """Refuse, before any work, an output folder where one of the files ``names`` will be
    written but something else (a folder, a device) stands at that name: the write would fail
    after the work, with the other outputs already in place."""
    f = Path(folder).expanduser()
    for name in names:
        p = f / name
        if (p.exists() or p.is_symlink()) and not p.is_file():
            raise OutputPathError(f"{arg} {folder}: {name} there is {_describe(p)}, where a file of that name is "
                                  f"written; move it or choose another {arg}")


def check_output_dir(path, arg: str = "--out") -> Path:
    """An output folder that exists as a folder, or can be created; else :class:`OutputPathError`.

    Checked: the path is not a file or device, its nearest existing ancestor is a writable
    folder (or the folder itself is writable when it exists), and its names fit the file
    system (:func:`check_output_name`; a folder written whole under a temporary name and
    renamed into place checks that name with it).
    """
    p = check_output_name(path, arg, temporary=False)
    if p.exists():
        if not p.is_dir():
            raise OutputPathError(f"{arg} {p}: is {_describe(p)}, expected an output folder")
        if why := _can_write_in(p):
            raise OutputPathError(f"{arg} {p}: the folder {why}")
        return p
    base = _nearest_existing(p.parent)
    if not base.is_dir():
        raise OutputPathError(f"{arg} {p}: cannot create the folder, {base} is {_describe(base)}")
    if why := _can_write_in(base):
        raise OutputPathError(f"{arg} {p}: cannot create the folder, {base} {why}")
    return p


def check_output_file(path, arg: str = "--out") -> Path:
    """An output file that can be (re)written; else :class:`OutputPathError`.

    Checked: the path is not a folder or device, its folder exists and is writable or can
    be created, and its name and the hidden temporary name it is written under first fit the
    file system (:func:`check_output_name`).
    """
    p = check_output_name(path, arg)
    if p.exists() and not p.is_file():
        raise OutputPathError(f"{arg} {p}: is {_describe(p)}, expected a file to write")
    if p.exists() and (why := _can_write_in(p.parent)):
        raise OutputPathError(f"{arg} {p}: its folder {p.parent} {why}")
    if not p.exists():
        base = _nearest_existing(p.parent)
        if not base.is_dir():
            raise OutputPathError(f"{arg} {p}: cannot write there, {base} is {_describe(base)}")
        if why := _can_write_in(base):
            raise OutputPathError(f"{arg} {p}: cannot write there, {base} {why}")
    return p
