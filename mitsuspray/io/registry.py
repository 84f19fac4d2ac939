"""The reader registry: one :class:`ReaderSpec` per snapshot file format.

Each format module ends with ``register_reader(ReaderSpec(...))``. Everything that needs to
know the formats -- :func:`mitsuspray.io.detect_format`, :func:`~mitsuspray.io.read_case`,
:func:`~mitsuspray.io.read_snapshot`, the error that lists the formats, ``mitsuspray info``
and the batch planner's input fingerprints -- iterates :func:`readers` and names none.

A new format is one new file that registers a spec: a module of the package imported by
:mod:`mitsuspray.io`, or a plugin file named in ``MITSUSPRAY_PLUGINS`` (or loaded with
:func:`load_reader_file`); see ``docs/adding_a_reader.md``.
"""

from __future__ import annotations

import dataclasses
import os
import re
import threading
from pathlib import Path
from typing import Callable

from mitsuspray import _plugins
from mitsuspray.parcels import ParcelCloud
from mitsuspray.io.common import Case, SnapshotReadError

__all__ = ["ReaderSpec", "register_reader", "unregister_reader", "readers", "formats", "get_reader",
           "reader_for", "describe_formats", "input_files", "load_reader_file"]

_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_.+-]*$")


@dataclasses.dataclass(frozen=True)
class ReaderSpec:
    """What the program needs to know about one snapshot format.

    Attributes
    ----------
    name : the format's name (``Case.format``, ``mitsuspray info``'s "format").
    description : one line naming what the reader opens, e.g. ``".csv/.parquet parcel table"``;
        listed in the unknown-format error and in ``mitsuspray info --help``.
    open_case : ``open_case(path, cloud=None, **options) -> Case``: the snapshot times and a
        loader (``Case(path, name, times, loader)``; ``loader(None)`` is the latest).
        ``cloud`` is the cloud's name where a case may hold several (ignore it otherwise);
        ``options`` are the reader options of :func:`mitsuspray.io.read_snapshot`.
    order : detection priority: :func:`mitsuspray.io.detect_format` asks the readers in
        ascending order and takes the first that recognises the path.
    suffixes : lower-case file-name endings of the files it reads (``".csv.gz"``); a file is
        recognised when its lower-cased name ends with one.
    folder : ``folder(path) -> bool`` for a directory (None: it reads no directory).
    read_snapshot : ``read_snapshot(path, time, cloud=None, **options) -> ParcelCloud``, a direct
        read of one snapshot (None: ``open_case(...).snapshot(time)``).
    input_files : ``input_files(path, time_s) -> (base, files)``, the files a snapshot at
        ``time_s`` may be read from (the batch hashes them, with their paths relative to
        ``base``, to tell whether a finished task is still valid). None: a file itself --
        the folder it sits in for an index file (``index_suffixes``) -- and for a directory
        every file below it.
    index_suffixes : endings of index files that name other files in their folder.
    own_options : reader options only this format takes; the other readers refuse them.
    own_options_label : how that refusal names this format, e.g. ``"CSV/Parquet tables"``.
    """

    name: str
    description: str
    open_case: Callable[..., Case]
    order: int = 100
    suffixes: tuple[str, ...] = ()
    folder: Callable[[Path], bool] | None = None
    read_snapshot: Callable[..., ParcelCloud] | None = None
    input_files: Callable[[Path, float | None], tuple[Path, list[Path]]] | None = None
    index_suffixes: tuple[str, ...] = ()
    own_options: tuple[str, ...] = ()
    own_options_label: str = ""

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not _NAME.match(self.name):
            raise ValueError(f"reader name {self.name!r}: expected a letter then letters, digits or _.+-")
        if not isinstance(self.description, str) or not self.description.strip() or "\n" in self.description:
            raise ValueError(f"reader {self.name!r}: description must be one non-empty line")
        if not callable(self.open_case):
            raise ValueError(f"reader {self.name!r}: open_case must be callable")
        if isinstance(self.order, bool) or not isinstance(self.order, int):
            raise ValueError(f"reader {self.name!r}: order must be an int, got {self.order!r}")
        for field in ("suffixes", "index_suffixes", "own_options"):
            value = getattr(self, field)
            if isinstance(value, str) or not all(isinstance(v, str) and v for v in value):
                raise ValueError(f"reader {self.name!r}: {field} must be a tuple of non-empty strings")
            object.__setattr__(self, field, tuple(value))
        bad = [s for s in self.suffixes + self.index_suffixes if not s.startswith(".") or s != s.lower()]
        if bad:
            raise ValueError(f"reader {self.name!r}: suffixes {bad} must be lower case and start with '.'")
        if not self.suffixes and self.folder is None:
            raise ValueError(f"reader {self.name!r}: give suffixes, a folder test or both")

    def recognises(self, path: str | os.PathLike) -> bool:
        """Whether this reader takes ``path`` (an existing file or directory)."""
        p = Path(path)
        if p.is_file():
            return bool(self.suffixes) and p.name.lower().endswith(self.suffixes)
        if p.is_dir():
            return self.folder is not None and bool(self.folder(p))
        return False

    @property
    def module(self) -> str:
        """The module that defines the reader (of its ``open_case``)."""
        return getattr(self.open_case, "__module__", "?")


_lock = threading.RLock()
_readers: dict[str, ReaderSpec] = {}


def register_reader(spec: ReaderSpec) -> ReaderSpec:
    """Add ``spec`` to the registry; return it. A second reader of the same name is an error
    (call :func:`unregister_reader` first to replace one)."""
    if not isinstance(spec, ReaderSpec):
        raise TypeError(f"register_reader takes a ReaderSpec, got {type(spec).__name__}")
    with _lock:
        old = _readers.get(spec.name)
        if old is not None:
            raise ValueError(f"reader {spec.name!r} is already registered (by {old.module})")
        _readers[spec.name] = spec
    return spec


def unregister_reader(name: str) -> ReaderSpec | None:
    """Remove the reader ``name``; return its spec (None if there was none)."""
    with _lock:
        return _readers.pop(name, None)


def readers(plugins: bool = True) -> tuple[ReaderSpec, ...]:
    """The registered readers in detection order (``order``, then name). ``plugins``: first
    import the files of ``MITSUSPRAY_PLUGINS`` (once; a bad one is a
    :class:`mitsuspray._plugins.PluginError` naming it)."""
    if plugins:
        _plugins.load_plugins()
    with _lock:
        return tuple(sorted(_readers.values(), key=lambda s: (s.order, s.name)))


def formats() -> tuple[str, ...]:
    """The names of the registered readers, in detection order."""
    return tuple(s.name for s in readers())


def get_reader(name: str) -> ReaderSpec:
    """The reader called ``name``; a ``KeyError`` listing the formats when there is none."""
    for spec in readers():
        if spec.name == name:
            return spec
    raise KeyError(f"no reader {name!r}; formats: {', '.join(formats())}")


def describe_formats(sep: str = "; ") -> str:
    """The readers' one-line descriptions, joined by ``sep`` (for help texts: a plugin file that
    fails to load is left out here and reported where a reader is looked up)."""
    try:
        specs = readers()
    except _plugins.PluginError:
        specs = readers(plugins=False)
    return sep.join(s.description for s in specs)


def reader_for(path: str | os.PathLike) -> ReaderSpec:
    """The first reader, in detection order, that recognises ``path``.

    Raises ``FileNotFoundError`` for a path that does not exist and
    :class:`~mitsuspray.io.SnapshotReadError` listing the formats for one no reader takes.
    """
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"{p}: no such file or directory")
    if not p.is_file() and not p.is_dir():
        raise SnapshotReadError(f"{p}: is neither a regular file nor a directory (a device, socket "
                                "or pipe); expected a snapshot file or a case directory")
    specs = readers()
    for spec in specs:
        if spec.recognises(p):
            return spec
    expected = "; ".join(s.description for s in specs)
    if p.is_file():
        raise SnapshotReadError(f"{p}: unknown snapshot format (suffix {''.join(p.suffixes) or 'none'!r}); "
                                f"expected one of: {expected}")
    raise SnapshotReadError(f"{p}: directory is not a case of any known snapshot format; expected one of: "
                            f"{expected}")


def check_options(spec: ReaderSpec, path, options) -> None:
    """Refuse reader options that only another format takes (e.g. ``units`` for OpenFOAM)."""
    for other in readers():
        if other.name == spec.name:
            continue
        bad = sorted(set(options) & (set(other.own_options) - set(spec.own_options)))
        if bad:
            raise SnapshotReadError(f"{path}: {', '.join(bad)} apply to {other.own_options_label or other.name} "
                                    f"only, not to {spec.name} data (which is in SI units)")


def default_input_files(path: Path, index_suffixes: tuple[str, ...] = ()) -> tuple[Path, list[Path]]:
    """A file (its folder's files for an index file), or every file below a directory."""
    if path.is_file():
        if index_suffixes and path.name.lower().endswith(index_suffixes):
            return path.parent, sorted(q for q in path.parent.rglob("*") if q.is_file())
        return path.parent, [path]
    return path, [q for q in sorted(path.rglob("*")) if q.is_file()]


def input_files(path: str | os.PathLike, time_s: float | None = None) -> tuple[Path, list[Path]]:
    """``(base, files)``: the files a snapshot of ``path`` at ``time_s`` may be read from, as its
    reader declares them (:attr:`ReaderSpec.input_files`); a path no reader recognises (a
    custom case opener's) gets the default rule (:func:`default_input_files`)."""
    p = Path(path)
    try:
        spec = reader_for(p)
    except (SnapshotReadError, FileNotFoundError):
        return default_input_files(p)
    if spec.input_files is not None:
        return spec.input_files(p, time_s)
    return default_input_files(p, spec.index_suffixes)


def load_reader_file(path: str | os.PathLike) -> tuple[ReaderSpec, ...]:
    """Import the plugin file ``path`` (once; see :mod:`mitsuspray._plugins`) and return the
    readers it registered (none when it was imported before)."""
    before = set(_readers)
    _plugins.load_plugin_file(path, origin="reader file")
    with _lock:
        return tuple(s for name, s in _readers.items() if name not in before)
