"""On-disk cache of computed arrays (Mie tables, cross sections) under a content key.

One file: key canonicalisation, atomic writes, checks on load and the per-namespace entry checks
must agree on one file format.

Mie tables cost seconds to minutes (large size parameters, fine angle grids) and are the
same for every snapshot, model and Dask worker that shares a refractive index, wavelength,
size bins and angle grid. This module stores such results once, keyed by a hash of
*everything the result depends on* (the caller's ``key`` dict, plus the mitsuspray version
and :data:`CACHE_FORMAT`), and hands them back to any process on the same file system.

Layout: ``<root>/<namespace>/<key[:2]>/<key>.npz``; each file holds the arrays plus the
canonical key JSON (checked on load, so a hash collision or a foreign file is recomputed,
never returned) and a manifest of the arrays (name, dtype, shape, SHA-256 of the bytes).

Checks on load: besides the key, every entry must match its manifest, hold only finite
numbers, and pass the checks of its namespace (:func:`register_check`; mitsuspray's own Mie
namespaces check shapes against the key, signs, and the phase tables' normalisation). An entry
that fails is recomputed and rewritten, with a warning naming the file and what was wrong; a
fresh result that fails them is returned but not stored.

Concurrency: a result is written to a unique temporary file in the target folder and moved
into place with :func:`os.replace` (atomic on POSIX), so a reader sees either nothing or a
complete file; two workers computing the same key at once both write the same content and
the last rename wins. A corrupt or unreadable entry is recomputed and rewritten.

Location: ``$MITSUSPRAY_CACHE`` if set, else ``$XDG_CACHE_HOME/mitsuspray``, else
``~/.cache/mitsuspray``. ``MITSUSPRAY_NO_CACHE=1`` (or :func:`configure(enabled=False)`,
the CLI's ``--no-cache``) bypasses it: every call computes.

Example
-------
>>> from mitsuspray.optics.cache import cached_arrays
>>> out = cached_arrays("mie-bins", {"m": 1.39, "wavelength_m": 650e-9, "edges_m": edges},
...                     lambda: {"c_ext": compute_c_ext(edges)})   # doctest: +SKIP
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import importlib
import json
import logging
import math
import os
import threading
import time
import zipfile
import zlib
from collections import OrderedDict
from pathlib import Path
from typing import Any, Callable, Iterator, Mapping

import numpy as np

from mitsuspray._version import __version__
from mitsuspray._files import json_default, json_object_hook, remove_dead_temporaries, temporary_name

__all__ = ["CACHE_FORMAT", "CacheKeyError", "default_root", "cache_root", "configured_root", "cache_enabled",
           "configure", "settings", "stats", "clear_memory", "canonical_value", "canonical_key", "key_digest",
           "entry_path", "code_version", "cached_arrays", "clear", "cached_dataclass", "register_check",
           "check_entry"]

log = logging.getLogger(__name__)

#: Bump when the on-disk layout or the key canonicalisation changes (2: the array manifest).
CACHE_FORMAT = 2

_KEY_FIELD = "__mitsuspray_cache_key__"
_MANIFEST_FIELD = "__mitsuspray_cache_manifest__"


class CacheKeyError(TypeError):
    """A key value the cache cannot hash reproducibly (names the key path)."""


# ------------------------------------------------------------------ configuration
@dataclasses.dataclass
class _Settings:
    enabled: bool | None = None  # None: follow the environment
    root: Path | None = None  # None: follow the environment
    memory_items: int = 64  # per-process in-memory layer (most recently used entries)


_settings = _Settings()
_memory: "OrderedDict[str, dict[str, np.ndarray]]" = OrderedDict()
_lock = threading.Lock()
_stats = {"hits": 0, "memory_hits": 0, "misses": 0, "bypassed": 0, "writes": 0, "corrupt": 0, "write_errors": 0}


def default_root() -> Path:
    """The cache folder: ``$MITSUSPRAY_CACHE``, ``$XDG_CACHE_HOME/mitsuspray`` or ``~/.cache/mitsuspray``."""
    env = os.environ.get("MITSUSPRAY_CACHE")
    if env:
        return Path(env).expanduser()
    xdg = os.environ.get("XDG_CACHE_HOME")
    base = Path(xdg).expanduser() if xdg else Path.home() / ".cache"
    return base / "mitsuspray"


def cache_root() -> Path:
    """The folder in use now (after :func:`configure`)."""
    return _settings.root if _settings.root is not None else default_root()


def configured_root() -> Path | None:
    """The folder set by :func:`configure` / :func:`settings`, or None (the environment decides)."""
    return _settings.root


def cache_enabled() -> bool:
    """Whether lookups use the cache (False under ``MITSUSPRAY_NO_CACHE=1`` or ``--no-cache``)."""
    if _settings.enabled is not None:
        return _settings.enabled
    return os.environ.get("MITSUSPRAY_NO_CACHE", "").strip().lower() not in ("1", "true", "yes", "on")


def configure(*, enabled: bool | None = None, root: str | os.PathLike | None = None,
              memory_items: int | None = None) -> None:
    """Set this process's cache options (``None`` leaves an option as it is).

    ``enabled=False`` bypasses the cache entirely; ``root`` moves it (the environment
    variables are then ignored); ``memory_items`` sizes the in-process layer (0 disables it).
    """
    if enabled is not None:
        _settings.enabled = bool(enabled)
    if root is not None:
        _settings.root = Path(root).expanduser()
    if memory_items is not None:
        if memory_items < 0:
            raise ValueError(f"memory_items must be >= 0, got {memory_items}")
        _settings.memory_items = int(memory_items)
        with _lock:
            while len(_memory) > _settings.memory_items:
                _memory.popitem(last=False)


@contextlib.contextmanager
def settings(*, enabled: bool | None = None, root: str | os.PathLike | None = None) -> Iterator[None]:
    """Temporarily change :func:`configure` options (restored on exit)."""
    old = dataclasses.replace(_settings)
    try:
        configure(enabled=enabled, root=root)
        yield
    finally:
        _settings.enabled, _settings.root = old.enabled, old.root


def stats() -> dict[str, int]:
    """Counters of this process: disk hits, memory hits, misses (computed), bypassed, writes."""
    return dict(_stats)


def clear_memory() -> None:
    """Forget the in-process layer (disk entries stay)."""
    with _lock:
        _memory.clear()


# ------------------------------------------------------------------ key hashing
def canonical_value(value: Any, path: str) -> Any:
    """A JSON-able, exactly reproducible form of ``value`` (floats by their bits)."""
    if value is None or isinstance(value, (bool, str)):
        return value
    if isinstance(value, (int, np.integer)) and not isinstance(value, bool):
        return int(value)
    if isinstance(value, (float, np.floating)):
        f = float(value)
        if math.isnan(f):
            return {"float": "nan"}
        return {"float": f.hex()}
    if isinstance(value, (complex, np.complexfloating)):
        c = complex(value)
        return {"complex": [canonical_value(c.real, path), canonical_value(c.imag, path)]}
    if isinstance(value, np.ndarray) or (hasattr(value, "__array__") and not isinstance(value, (list, tuple))):
        arr = np.ascontiguousarray(np.asarray(value))
        if arr.dtype == object:
            raise CacheKeyError(f"cache key {path!r}: object arrays cannot be hashed")
        digest = hashlib.sha256(arr.tobytes()).hexdigest()
        return {"array": [arr.dtype.str, list(arr.shape), digest]}
    if isinstance(value, Path):
        return {"path": str(value)}
    if isinstance(value, Mapping):
        out = {}
        for k in sorted(value, key=str):
            if not isinstance(k, str):
                raise CacheKeyError(f"cache key {path!r}: keys must be strings, got {k!r}")
            out[k] = canonical_value(value[k], f"{path}.{k}")
        return out
    if isinstance(value, (list, tuple)):
        return [canonical_value(v, f"{path}[{i}]") for i, v in enumerate(value)]
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        fields = {f.name: getattr(value, f.name) for f in dataclasses.fields(value)}
        return {"dataclass": type(value).__qualname__, "fields": canonical_value(fields, path)}
    raise CacheKeyError(
        f"cache key {path!r}: cannot hash a {type(value).__name__}; "
        "use numbers, strings, arrays, lists, dicts or dataclasses of those"
    )


def canonical_key(namespace: str, key: Mapping[str, Any]) -> str:
    """The canonical JSON text of (namespace, key, mitsuspray version, cache format)."""
    if not isinstance(namespace, str) or not namespace or "/" in namespace or namespace.startswith("."):
        raise ValueError(f"cache namespace must be a non-empty name without '/', got {namespace!r}")
    if not isinstance(key, Mapping):
        raise CacheKeyError(f"cache key for {namespace!r} must be a dict, got {type(key).__name__}")
    doc = {
        "namespace": namespace,
        "mitsuspray": __version__,
        "format": CACHE_FORMAT,
        "key": canonical_value(dict(key), "key"),
    }
    return json.dumps(doc, sort_keys=True, separators=(",", ":"))


def key_digest(namespace: str, key: Mapping[str, Any]) -> str:
    """SHA-256 hex digest of :func:`canonical_key` (the file name of the entry)."""
    return hashlib.sha256(canonical_key(namespace, key).encode()).hexdigest()


def entry_path(namespace: str, key: Mapping[str, Any]) -> Path:
    """Where the entry for ``key`` lives (it may not exist)."""
    digest = key_digest(namespace, key)
    return cache_root() / namespace / digest[:2] / f"{digest}.npz"


_code_versions: dict[tuple[str, ...], str] = {}


def _is_missing(name: str, exc: ModuleNotFoundError) -> bool:
    """Whether ``exc`` says that ``name`` itself (or a package above it) does not exist, rather
    than that something it imports is missing."""
    return exc.name is not None and (name == exc.name or name.startswith(exc.name + "."))


def code_version(*modules: str) -> str:
    """Short hash of the files of ``modules`` (e.g. ``"mitsuspray.optics", "mitsuspray._mie"``).

    Put it into a cache key so that changed code (a new Mie core, a fixed quadrature) never
    reads entries computed by the old one. A module that does not exist (it, or a package
    above it, is not installed: an optional compiled core) counts as absent; a module that
    exists but fails to import raises that error.
    """
    hit = _code_versions.get(modules)
    if hit is None:
        h = hashlib.sha256()
        for name in modules:
            h.update(name.encode())
            try:
                mod = importlib.import_module(name)
            except ModuleNotFoundError as exc:
                if not _is_missing(name, exc):
                    raise  # the module exists but its import is broken: a bug, not an absence
                h.update(b"<absent>")
                continue
            src = getattr(mod, "__file__", None)
            if src and os.path.exists(src):
                h.update(Path(src).read_bytes())
        hit = _code_versions[modules] = h.hexdigest()[:16]
    return hit


# ------------------------------------------------------------------ storage
def _check_arrays(namespace: str, result: Any) -> dict[str, np.ndarray]:
    if not isinstance(result, Mapping):
        raise TypeError(f"cache {namespace!r}: compute() must return a dict of arrays, "
                        f"got {type(result).__name__}")
    out: dict[str, np.ndarray] = {}
    for name, value in result.items():
        if not isinstance(name, str) or not name or name in _RESERVED:
            raise TypeError(f"cache {namespace!r}: invalid array name {name!r}")
        arr = np.asarray(value)
        if arr.dtype == object:
            raise TypeError(f"cache {namespace!r}: array {name!r} has dtype object; "
                            "only numeric/string arrays can be stored")
        out[name] = arr
    return out


#: What np.load and reading an archive member raise for a truncated (full disk), garbled or
#: foreign file: such an entry is recomputed; anything else is a bug and surfaces.
_UNREADABLE = (OSError, EOFError, ValueError, KeyError, zipfile.BadZipFile, zlib.error)


_RESERVED = (_KEY_FIELD, _MANIFEST_FIELD)

#: Namespace -> check(key, arrays) returning None (fine) or what is wrong (see register_check).
_CHECKS: dict[str, Callable[[Mapping[str, Any], Mapping[str, np.ndarray]], str | None]] = {}


def register_check(namespace: str,
                   check: Callable[[Mapping[str, Any], Mapping[str, np.ndarray]], str | None]) -> None:
    """Check the entries of ``namespace`` on load (and fresh results before they are stored).

    ``check(key, arrays)`` gets the caller's key dict and the arrays and returns None when they
    are usable, else a short phrase saying what is wrong ("phase row 3 integrates to 3.0, not
    1"); such an entry is recomputed with a warning naming its file. Replaces an earlier check.
    """
    _CHECKS[namespace] = check


def _manifest(arrays: Mapping[str, np.ndarray]) -> dict[str, list]:
    return {name: [a.dtype.str, list(a.shape), hashlib.sha256(np.ascontiguousarray(a).tobytes()).hexdigest()]
            for name, a in arrays.items()}


def check_entry(namespace: str, key: Mapping[str, Any], arrays: Mapping[str, np.ndarray]) -> str | None:
    """What is wrong with ``arrays`` as the entry of (namespace, key), or None: any float or
    complex array holding NaN or an infinity, then the namespace's :func:`register_check`."""
    for name, a in arrays.items():
        if a.dtype.kind in "fc" and not np.isfinite(a).all():
            bad = int(a.size - np.count_nonzero(np.isfinite(a)))
            return f"array {name!r} holds {bad} NaN or infinite value(s)"
    check = _CHECKS.get(namespace)
    if check is None:
        return None
    try:
        return check(key, arrays)
    except (KeyError, IndexError, ValueError, TypeError) as exc:  # an array missing or misshapen
        return f"not the arrays of a {namespace!r} entry ({type(exc).__name__}: {exc})"


def _read_entry(path: Path, canonical: str, namespace: str = "",
                key: Mapping[str, Any] | None = None) -> dict[str, np.ndarray] | None:
    try:
        npz = np.load(path, allow_pickle=False)
        if not isinstance(npz, np.lib.npyio.NpzFile):  # a foreign .npy at the entry's path
            raise ValueError(f"a {type(npz).__name__}, not an .npz archive")
        with npz:
            stored = str(npz[_KEY_FIELD][()]) if _KEY_FIELD in npz.files else None
            if stored != canonical:
                log.warning("cache entry %s holds another key; recomputing", path)
                _stats["corrupt"] += 1
                return None
            manifest = json.loads(str(npz[_MANIFEST_FIELD][()])) if _MANIFEST_FIELD in npz.files else None
            arrays = {name: npz[name] for name in npz.files if name not in _RESERVED}
    except (FileNotFoundError, NotADirectoryError):  # no entry (or no usable cache folder)
        return None
    except _UNREADABLE as exc:
        log.warning("cache entry %s unreadable (%s: %s); recomputing", path, type(exc).__name__, exc)
        _stats["corrupt"] += 1
        return None
    why = _manifest_mismatch(manifest, arrays)
    if why is None:
        why = check_entry(namespace, key or {}, arrays)
    if why is not None:
        log.warning("cache entry %s is not usable (%s); recomputing it", path, why)
        _stats["corrupt"] += 1
        return None
    return arrays


def _manifest_mismatch(manifest: Any, arrays: Mapping[str, np.ndarray]) -> str | None:
    if not isinstance(manifest, dict):
        return "no manifest of its arrays"
    if set(manifest) != set(arrays):
        return (f"arrays {sorted(arrays)} differ from those it was written with {sorted(manifest)}")
    now = _manifest(arrays)
    for name, (dtype, shape, digest) in now.items():
        want = manifest[name]
        if [dtype, shape] != list(want[:2]):
            return f"array {name!r} is {dtype} {tuple(shape)}, written as {want[0]} {tuple(want[1])}"
        if digest != want[2]:
            return f"array {name!r} differs from what was written (SHA-256 mismatch)"
    return None


_unwritable_warned: set[str] = set()


def _write_entry(path: Path, canonical: str, arrays: Mapping[str, np.ndarray]) -> None:
    tmp = temporary_name(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(tmp, "wb") as fh:
            np.savez(fh, **{_KEY_FIELD: np.array(canonical),
                            _MANIFEST_FIELD: np.array(json.dumps(_manifest(arrays)))}, **arrays)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
        _stats["writes"] += 1
        remove_dead_temporaries(path.parent)  # what a killed writer left here
    except OSError as exc:
        # A read-only or full cache must not stop the computation that asked for it; one
        # warning per cache folder, not one per table.
        root = str(cache_root())
        if root not in _unwritable_warned:
            _unwritable_warned.add(root)
            log.warning("cache %s is not writable (%s: %s); computing without caching",
                        root, type(exc).__name__, exc)
        else:
            log.debug("could not write cache entry %s (%s)", path, exc)
        _stats["write_errors"] += 1
    finally:
        with contextlib.suppress(OSError):  # not there, or no usable folder at all
            tmp.unlink()


# ------------------------------------------------------------------ checks of mitsuspray's namespaces
# Entries written by mitsuspray.optics (keys and arrays as its cross_sections, per_droplet and
# build modules store them). Tolerances are far above round-off and far below any damage that
# would change an image: Q_sca <= Q_ext to 1e-6, |g| <= 1, phase rows normalised to 1e-6.
_TOL = 1e-6


def _check_mie_xs(key: Mapping[str, Any], a: Mapping[str, np.ndarray]) -> str | None:
    log_d, qe, qs, g = (np.asarray(a[k], float) for k in ("log_d", "qext", "qsca", "g"))
    n = log_d.size
    if log_d.ndim != 1 or any(v.shape != log_d.shape for v in (qe, qs, g)):
        return (f"log_d, qext, qsca, g of shapes {log_d.shape}, {qe.shape}, {qs.shape}, {g.shape}; "
                "expected one length")
    lo_n, hi_n = int(key.get("min_points", 2)), int(key.get("max_points", n))
    if not lo_n <= n <= hi_n:
        return f"{n} sizes, outside the key's {lo_n}..{hi_n}"
    lo, hi = float(key.get("lo", log_d[0])), float(key.get("hi", log_d[-1]))
    if abs(log_d[0] - lo) > 1e-12 * max(1.0, abs(lo)) or abs(log_d[-1] - hi) > 1e-12 * max(1.0, abs(hi)):
        return f"log_d spans {log_d[0]:.9g}..{log_d[-1]:.9g}, the key {lo:.9g}..{hi:.9g}"
    if n > 1 and not (np.diff(log_d) > 0).all():
        return "log_d is not increasing"
    if (qe < 0).any() or (qs < 0).any():
        return "negative efficiencies"
    if (qs > qe * (1 + _TOL) + 1e-12).any():
        return "Q_sca above Q_ext"
    if (np.abs(g) > 1 + _TOL).any():
        return "|g| above 1"
    return None


def _check_mie_dcs(key: Mapping[str, Any], a: Mapping[str, np.ndarray]) -> str | None:
    dcs = np.asarray(a["dcs"])
    want = (int(key["n"]), len(key["mu"]))
    if dcs.shape != want:
        return f"dcs of shape {dcs.shape}, expected {want}"
    if (dcs < 0).any():
        return "negative differential cross sections"
    return None


def _check_optics_phase(key: Mapping[str, Any], a: Mapping[str, np.ndarray]) -> str | None:
    phase, err = np.asarray(a["phase"], float), np.asarray(a["norm_error"], float)
    k, m = len(np.asarray(key["sub_diameter_m"])), int(key["n_mu"])
    if phase.shape != (k, m) or err.shape != (k,):
        return f"phase {phase.shape} and norm_error {err.shape}, expected {(k, m)} and {(k,)}"
    if (phase < 0).any() or (err < 0).any():
        return "negative phase-function values"
    # each row is stored normalised to 2 pi int p dmu = 1 (trapezoid rule on the uniform grid)
    mu = np.linspace(-1.0, 1.0, m)
    norm = 2.0 * np.pi * np.sum(0.5 * (phase[:, 1:] + phase[:, :-1]) * np.diff(mu), axis=1)
    bad = np.flatnonzero(np.abs(norm - 1.0) > _TOL)
    if bad.size:
        return f"phase row {int(bad[0])} integrates to {norm[bad[0]]:.6g} over the sphere, not 1"
    return None


register_check("mie-xs", _check_mie_xs)
register_check("mie-dcs", _check_mie_dcs)
register_check("optics-phase", _check_optics_phase)


def _remember(digest: str, arrays: dict[str, np.ndarray]) -> None:
    if _settings.memory_items <= 0:
        return
    with _lock:
        _memory[digest] = arrays
        _memory.move_to_end(digest)
        while len(_memory) > _settings.memory_items:
            _memory.popitem(last=False)


def cached_arrays(namespace: str, key: Mapping[str, Any],
                  compute: Callable[[], Mapping[str, Any]]) -> dict[str, np.ndarray]:
    """Return ``compute()``'s arrays, from the cache when an entry for ``key`` exists.

    Parameters
    ----------
    namespace : short name of the kind of result (``"mie-bins"``, ``"optics-table"``...);
        a folder of the cache.
    key : everything the result depends on (refractive index, wavelength, size bins,
        angle grid, method options, the version of the code that computes it). Values may
        be numbers (floats are hashed by their exact bits), complex numbers, strings,
        NumPy arrays (hashed by dtype, shape and bytes), lists, dicts and dataclasses.
        The mitsuspray version and :data:`CACHE_FORMAT` are added automatically.
    compute : called with no arguments on a miss; returns a dict name -> array.

    Returns
    -------
    dict of read-only NumPy arrays (the same content ``compute`` returned).
    """
    canonical = canonical_key(namespace, key)
    if not cache_enabled():
        _stats["bypassed"] += 1
        return _check_arrays(namespace, compute())
    digest = hashlib.sha256(canonical.encode()).hexdigest()
    with _lock:
        hit = _memory.get(digest)
        if hit is not None:
            _memory.move_to_end(digest)
    if hit is not None:
        _stats["memory_hits"] += 1
        return dict(hit)
    path = cache_root() / namespace / digest[:2] / f"{digest}.npz"
    arrays = _read_entry(path, canonical, namespace, key)
    if arrays is not None:
        _stats["hits"] += 1
    else:
        _stats["misses"] += 1
        arrays = _check_arrays(namespace, compute())
        why = check_entry(namespace, key, arrays)
        if why is None:
            _write_entry(path, canonical, arrays)
        else:  # what would be refused on load is not stored (and not warned about on every run)
            log.debug("not caching %s: the fresh result fails the entry checks (%s)", path, why)
    for arr in arrays.values():
        arr.setflags(write=False)
    _remember(digest, arrays)
    return dict(arrays)


def clear(namespace: str | None = None, *, older_than_s: float | None = None) -> int:
    """Delete cache entries (one namespace or all; optionally only those older than a time),
    and the temporaries of writers that no longer run.

    Returns the number of entries removed. Entries in use elsewhere stay valid for readers
    that already opened them (POSIX unlink semantics).
    """
    root = cache_root()
    base = root / namespace if namespace else root
    if not base.exists():
        return 0
    now = time.time()
    removed = 0
    for folder in [base, *(p for p in base.rglob("*") if p.is_dir())]:
        remove_dead_temporaries(folder)
    for path in base.rglob("*.npz"):
        if older_than_s is not None and now - path.stat().st_mtime < older_than_s:
            continue
        with contextlib.suppress(FileNotFoundError):
            path.unlink()
            removed += 1
    clear_memory()
    return removed


# ------------------------------------------------------------------ dataclass objects
def _flatten(obj: Any, prefix: str, arrays: dict[str, np.ndarray], seen: dict[int, str]) -> dict:
    """Describe a dataclass tree as JSON, putting its arrays into ``arrays``.

    Arrays shared by several fields (``phase_full is phase``) are stored once and restored
    as one object; nested dataclasses are flattened recursively.
    """
    desc: dict[str, Any] = {"__class__": f"{type(obj).__module__}:{type(obj).__qualname__}",
                            "fields": {}}
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if isinstance(value, np.ndarray):
            if value.dtype == object:
                raise TypeError(f"field {prefix}{f.name!r} of {type(obj).__name__} is an object array")
            if id(value) in seen:
                desc["fields"][f.name] = {"__array__": seen[id(value)]}
            else:
                name = f"a:{prefix}{f.name}"
                arrays[name] = value
                seen[id(value)] = name
                desc["fields"][f.name] = {"__array__": name, "writeable": bool(value.flags.writeable)}
        elif dataclasses.is_dataclass(value) and not isinstance(value, type):
            desc["fields"][f.name] = {"__dataclass__": _flatten(value, f"{prefix}{f.name}.", arrays, seen)}
        else:
            desc["fields"][f.name] = value
    return desc


def _unflatten(desc: dict, arrays: Mapping[str, np.ndarray], restored: dict[str, np.ndarray]) -> Any:
    module, _, qualname = desc["__class__"].partition(":")
    cls: Any = importlib.import_module(module)
    for part in qualname.split("."):
        cls = getattr(cls, part)
    values: dict[str, Any] = {}
    for name, v in desc["fields"].items():
        if isinstance(v, dict) and "__array__" in v:
            key = v["__array__"]
            if key not in restored:
                arr = np.array(arrays[key])  # a private copy: cache arrays are shared read-only
                arr.setflags(write=bool(v.get("writeable", False)))
                restored[key] = arr
            values[name] = restored[key]
        elif isinstance(v, dict) and "__dataclass__" in v:
            values[name] = _unflatten(v["__dataclass__"], arrays, restored)
        else:
            values[name] = v
    init_names = {f.name for f in dataclasses.fields(cls) if f.init}
    obj = cls(**{k: v for k, v in values.items() if k in init_names})
    for k, v in values.items():  # fields with init=False
        if k not in init_names:
            object.__setattr__(obj, k, v)
    return obj


def cached_dataclass(namespace: str, key: Mapping[str, Any], compute: Callable[[], Any]) -> Any:
    """Like :func:`cached_arrays` for a dataclass (tree) of arrays and JSON values.

    Used to cache whole ``OpticsTable`` objects (with their nested ``CrossSectionTable``).
    Tuples come back as lists. A dataclass whose fields cannot be stored is computed and
    returned uncached (with a warning).
    """
    box: dict[str, Any] = {}

    def _compute() -> dict[str, np.ndarray]:
        obj = compute()
        if not (dataclasses.is_dataclass(obj) and not isinstance(obj, type)):
            raise TypeError(f"cache {namespace!r}: compute() must return a dataclass instance")
        box["obj"] = obj
        arrays: dict[str, np.ndarray] = {}
        desc = _flatten(obj, "", arrays, {})
        try:
            text = json.dumps(desc, default=json_default)
        except (TypeError, ValueError) as exc:
            raise TypeError(f"cannot cache {type(obj).__name__}: a non-array field is not "
                            f"JSON-serialisable ({exc})") from None
        arrays["__tree__"] = np.array(text)
        return arrays

    try:
        arrays = cached_arrays(namespace, key, _compute)
    except TypeError as exc:
        if "obj" not in box:
            raise
        log.warning("not caching %s: %s", namespace, exc)
        return box["obj"]
    if "obj" in box:  # computed just now
        return box["obj"]
    desc = json.loads(str(arrays["__tree__"][()]), object_hook=json_object_hook)
    return _unflatten(desc, arrays, {})
