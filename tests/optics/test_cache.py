"""On-disk content-keyed cache: hits, key sensitivity, bypass, corruption, concurrency."""

from __future__ import annotations

import dataclasses
import multiprocessing as mp
import os
from pathlib import Path

import numpy as np
import pytest

from mitsuspray.optics import cache


@pytest.fixture
def root(tmp_path):
    with cache.settings(root=tmp_path / "cache", enabled=True):
        cache.clear_memory()
        yield tmp_path / "cache"
        cache.clear_memory()


def _counter():
    calls = []

    def compute():
        calls.append(1)
        mu = np.linspace(-1, 1, 5)
        return {"mu": mu, "phase": mu**2 + 1.0}

    return calls, compute


KEY = {"m": 1.3892 + 0j, "wavelength_m": 650e-9, "edges_m": np.geomspace(1e-6, 1e-4, 9),
       "n_mu": 5, "code": "test-1"}


def test_miss_then_disk_hit_returns_same_arrays(root):
    calls, compute = _counter()
    first = cache.cached_arrays("mie-test", KEY, compute)
    cache.clear_memory()  # force the second lookup to read the file
    second = cache.cached_arrays("mie-test", KEY, compute)
    assert len(calls) == 1
    assert set(first) == set(second) == {"mu", "phase"}
    np.testing.assert_array_equal(first["phase"], second["phase"])
    files = list(root.rglob("*.npz"))
    assert len(files) == 1 and files[0] == cache.entry_path("mie-test", KEY)
    assert not list(root.rglob("*.tmp"))
    # Returned arrays are shared with the cache: they must not be writable.
    with pytest.raises(ValueError):
        second["phase"][0] = 0.0


def test_memory_layer_serves_repeat_lookups(root):
    calls, compute = _counter()
    cache.cached_arrays("mie-test", KEY, compute)
    before = cache.stats()["memory_hits"]
    cache.cached_arrays("mie-test", KEY, compute)
    assert len(calls) == 1
    assert cache.stats()["memory_hits"] == before + 1


def test_key_changes_that_must_miss(root):
    calls, compute = _counter()
    cache.cached_arrays("mie-test", KEY, compute)
    variants = [
        {**KEY, "m": 1.3892 + 1e-12j},                       # absorbing index, tiny
        {**KEY, "wavelength_m": np.nextafter(650e-9, 1.0)},  # one ulp of wavelength
        {**KEY, "edges_m": np.geomspace(1e-6, 1e-4, 10)},    # other size bins
        {**KEY, "edges_m": KEY["edges_m"].astype(np.float32)},  # same values, other dtype
        {**KEY, "n_mu": 6},                                  # other angle grid
        {**KEY, "code": "test-2"},                           # other code version
    ]
    for v in variants:
        cache.cached_arrays("mie-test", v, compute)
    cache.cached_arrays("other-namespace", KEY, compute)
    assert len(calls) == 1 + len(variants) + 1
    assert len(list(root.rglob("*.npz"))) == len(calls)


def test_equal_content_shares_an_entry(root):
    calls, compute = _counter()
    cache.cached_arrays("mie-test", KEY, compute)
    same = {k: KEY[k] for k in reversed(list(KEY))}       # other insertion order
    same["edges_m"] = np.array(KEY["edges_m"].tolist())  # another array object, same bytes
    cache.clear_memory()
    cache.cached_arrays("mie-test", same, compute)
    assert len(calls) == 1


def test_no_cache_bypasses_reads_and_writes(root):
    calls, compute = _counter()
    with cache.settings(enabled=False):
        cache.cached_arrays("mie-test", KEY, compute)
        cache.cached_arrays("mie-test", KEY, compute)
    assert len(calls) == 2
    assert not root.exists() or not list(root.rglob("*.npz"))


def test_environment_selects_location_and_bypass(tmp_path, monkeypatch):
    monkeypatch.setenv("MITSUSPRAY_CACHE", str(tmp_path / "envcache"))
    assert cache.default_root() == tmp_path / "envcache"
    monkeypatch.setenv("MITSUSPRAY_NO_CACHE", "1")
    old = cache._settings.enabled
    try:
        cache._settings.enabled = None  # follow the environment
        assert cache.cache_enabled() is False
        monkeypatch.setenv("MITSUSPRAY_NO_CACHE", "0")
        assert cache.cache_enabled() is True
    finally:
        cache._settings.enabled = old


def test_corrupt_entry_is_recomputed_and_rewritten(root):
    calls, compute = _counter()
    cache.cached_arrays("mie-test", KEY, compute)
    path = cache.entry_path("mie-test", KEY)
    path.write_bytes(path.read_bytes()[:50])  # truncated, as after a disk-full crash
    cache.clear_memory()
    out = cache.cached_arrays("mie-test", KEY, compute)
    assert len(calls) == 2
    np.testing.assert_array_equal(out["mu"], np.linspace(-1, 1, 5))
    cache.clear_memory()
    cache.cached_arrays("mie-test", KEY, compute)  # the rewritten file is good again
    assert len(calls) == 2


def test_entry_of_another_key_is_not_returned(root):
    """A file at the right path holding another key (collision/tampering) is recomputed."""
    calls, compute = _counter()
    other = {**KEY, "code": "other"}
    cache.cached_arrays("mie-test", other, lambda: {"mu": np.zeros(5), "phase": np.zeros(5)})
    src, dst = cache.entry_path("mie-test", other), cache.entry_path("mie-test", KEY)
    dst.parent.mkdir(parents=True, exist_ok=True)
    dst.write_bytes(src.read_bytes())
    cache.clear_memory()
    out = cache.cached_arrays("mie-test", KEY, compute)
    assert len(calls) == 1
    assert out["phase"][0] == 2.0  # (-1)^2 + 1 from compute, not the zeros of the other key


def test_unhashable_key_and_bad_results_are_clear_errors(root):
    with pytest.raises(cache.CacheKeyError, match="key.obj"):
        cache.cached_arrays("mie-test", {"obj": object()}, lambda: {})
    with pytest.raises(TypeError, match="dict of arrays"):
        cache.cached_arrays("mie-test", {"a": 1}, lambda: [1, 2])
    with pytest.raises(ValueError, match="namespace"):
        cache.cached_arrays("../up", {"a": 1}, lambda: {})


@dataclasses.dataclass(frozen=True)
class _Table:
    edges_m: np.ndarray
    c_ext: np.ndarray
    m: complex
    wavelength_m: float
    note: str = ""
    truncation: dict = dataclasses.field(default_factory=dict)


def test_cached_dataclass_round_trip(root):
    calls = []

    def build():
        calls.append(1)
        return _Table(np.geomspace(1e-6, 1e-4, 4), np.array([1.0, 2.0, 3.0]), 1.39 + 0.01j, 650e-9,
                      "delta-M", {"forward_fraction": 0.25, "bins": [1, 2]})

    a = cache.cached_dataclass("table-test", {"k": 1}, build)
    cache.clear_memory()
    b = cache.cached_dataclass("table-test", {"k": 1}, build)
    assert len(calls) == 1
    assert type(b) is _Table
    np.testing.assert_array_equal(a.edges_m, b.edges_m)
    np.testing.assert_array_equal(a.c_ext, b.c_ext)
    assert b.m == a.m and b.wavelength_m == a.wavelength_m and b.note == "delta-M"
    assert b.truncation == a.truncation


def _worker(args):
    root, delay = args
    import time as _time

    from mitsuspray.optics import cache as c

    c.configure(root=root, enabled=True)

    def compute():
        _time.sleep(delay)  # widen the race window
        x = np.arange(200_000, dtype=np.float64)
        return {"x": x, "pid": np.array(os.getpid())}

    out = c.cached_arrays("race", {"k": "same"}, compute)
    return float(out["x"].sum()), int(out["pid"]), c.stats()["misses"]


def test_concurrent_processes_share_one_complete_entry(root):
    ctx = mp.get_context("spawn")
    with ctx.Pool(4) as pool:
        results = pool.map(_worker, [(str(root), 0.2)] * 4 + [(str(root), 0.0)] * 4)
    expected = float(np.arange(200_000, dtype=np.float64).sum())
    assert all(r[0] == expected for r in results)
    files = list(Path(root).rglob("*"))
    assert [p.suffix for p in files if p.is_file()] == [".npz"]  # one entry, no temp files left
    # Whatever process computed it, a fresh reader now gets a complete entry without computing.
    cache.clear_memory()
    out = cache.cached_arrays("race", {"k": "same"}, lambda: pytest.fail("should be cached"))
    assert float(out["x"].sum()) == expected


def test_optics_table_round_trip_through_the_cache(root):
    """A real OpticsTable (nested CrossSectionTable, complex m, shared phase arrays)."""
    from mitsuspray import optics

    d = np.geomspace(2e-6, 60e-6, 50)
    source = (1.3915 / 1.00027, 650e-9, 1.00027)  # (m, wavelength, n_medium), isooctane/air
    built = cache.cached_dataclass("optics-test", {"d": d, "src": list(source)},
                                   lambda: optics.build_optics(source, d, n_bins=3, n_mu=201))
    cache.clear_memory()
    back = cache.cached_dataclass("optics-test", {"d": d, "src": list(source)},
                                  lambda: pytest.fail("should come from the cache"))
    assert type(back) is optics.OpticsTable and type(back.xs) is optics.CrossSectionTable
    assert back.m == built.m and back.weighting == built.weighting and back.info == built.info
    for f in dataclasses.fields(built):
        a = getattr(built, f.name)
        if isinstance(a, np.ndarray):
            np.testing.assert_array_equal(getattr(back, f.name), a, err_msg=f.name)
    np.testing.assert_array_equal(back.xs.qext, built.xs.qext)
    assert back.phase_full is back.phase  # untruncated: one array, as build_optics returns
    c_built = built.parcel_cross_sections(d[::7])
    c_back = back.parcel_cross_sections(d[::7])
    np.testing.assert_array_equal(c_back[0], c_built[0])


def test_code_version_changes_with_the_code(tmp_path, monkeypatch):
    mod = tmp_path / "fake_optics_mod.py"
    mod.write_text("X = 1\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    v1 = cache.code_version("fake_optics_mod", "no_such_module_xyz")
    assert v1 == cache.code_version("fake_optics_mod", "no_such_module_xyz")
    mod.write_text("X = 2\n")
    cache._code_versions.clear()  # a new process sees the new file
    assert cache.code_version("fake_optics_mod", "no_such_module_xyz") != v1


def test_code_version_raises_for_a_module_whose_import_is_broken(tmp_path, monkeypatch):
    # Only a module that does not exist counts as absent; one that exists but fails to import
    # (a missing dependency inside it, an error at import) is a bug and must surface.
    (tmp_path / "broken_dep_mod_xyz.py").write_text("import no_such_dependency_xyz\n")
    (tmp_path / "broken_err_mod_xyz.py").write_text("raise RuntimeError('boom at import')\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    with pytest.raises(ModuleNotFoundError, match="no_such_dependency_xyz"):
        cache.code_version("broken_dep_mod_xyz")
    with pytest.raises(RuntimeError, match="boom at import"):
        cache.code_version("broken_err_mod_xyz")
    # absent modules and absent packages above a module still hash, as "<absent>", and differ
    # from each other by name
    a = cache.code_version("no_such_pkg_xyz.sub")
    b = cache.code_version("mitsuspray.no_such_module_xyz")
    assert len(a) == len(b) == 16 and a != b


@pytest.mark.parametrize("damage", ["empty", "garbage", "foreign_npy", "half"])
def test_unreadable_entries_are_recomputed(root, damage):
    # Files a full disk, a foreign writer or garbling leave at an entry's path are recomputed.
    calls, compute = _counter()
    cache.cached_arrays("mie-test", KEY, compute)
    path = cache.entry_path("mie-test", KEY)
    raw = path.read_bytes()
    if damage == "empty":
        path.write_bytes(b"")
    elif damage == "garbage":
        path.write_bytes(b"not an archive " * 20)
    elif damage == "half":
        path.write_bytes(raw[: len(raw) // 2])
    else:
        with open(path, "wb") as fh:
            np.save(fh, np.arange(3.0))
    cache.clear_memory()
    out = cache.cached_arrays("mie-test", KEY, compute)
    assert len(calls) == 2
    np.testing.assert_array_equal(out["mu"], np.linspace(-1, 1, 5))


def test_a_bug_while_reading_an_entry_is_not_taken_for_corruption(root, monkeypatch):
    # Only the errors of unreadable files mean "recompute"; a TypeError (say, from a changed
    # numpy API) must surface instead of silently recomputing every entry.
    calls, compute = _counter()
    cache.cached_arrays("mie-test", KEY, compute)
    cache.clear_memory()

    def broken_load(*a, **k):
        raise TypeError("load() got an unexpected keyword argument")

    monkeypatch.setattr(cache.np, "load", broken_load)
    with pytest.raises(TypeError, match="unexpected keyword"):
        cache.cached_arrays("mie-test", KEY, compute)
    assert len(calls) == 1


# ------------------------------------------------------------------ damaged values in well-formed entries
def _rewrite_entry(path: Path, change, *, new_manifest: bool) -> None:
    """Change the arrays of an entry, keeping its key; with ``new_manifest`` the manifest is
    rewritten to match (a deliberate edit), else the old one stays (a stray edit)."""
    import json

    with np.load(path) as z:
        stored = {k: z[k] for k in z.files}
    data = {k: v for k, v in stored.items() if k not in cache._RESERVED}
    change(data)
    if new_manifest:
        stored[cache._MANIFEST_FIELD] = np.array(json.dumps(cache._manifest(data)))
    np.savez(path, **{k: stored[k] for k in cache._RESERVED}, **data)


def _nan_first(a):
    a = np.array(a, float)
    a.flat[0] = np.nan
    return a


DAMAGE = {
    "phase x3": ("optics-phase", lambda d: d.update(phase=3 * d["phase"]), True, "integrates to 3 "),
    "phase x3, old manifest": ("optics-phase", lambda d: d.update(phase=3 * d["phase"]), False, "SHA-256"),
    "phase NaN": ("optics-phase", lambda d: d.update(phase=_nan_first(d["phase"])), True, "NaN"),
    "phase negated": ("optics-phase", lambda d: d.update(phase=-d["phase"]), True, "negative"),
    "phase truncated": ("optics-phase", lambda d: d.update(phase=d["phase"][:, :100]), True,
                        "expected (3, 201)"),
    "qext NaN": ("mie-xs", lambda d: d.update(qext=_nan_first(d["qext"])), True, "NaN"),
    "qsca x3": ("mie-xs", lambda d: d.update(qsca=3 * d["qsca"]), True, "Q_sca above Q_ext"),
    "qsca negated": ("mie-xs", lambda d: d.update(qsca=-d["qsca"]), True, "negative"),
    "qext truncated": ("mie-xs", lambda d: d.update(qext=d["qext"][:-5]), True, "expected one length"),
    "g dropped": ("mie-xs", lambda d: d.pop("g"), True, "'g'"),
}


@pytest.mark.parametrize("damage", list(DAMAGE))
def test_damaged_mie_entries_are_recomputed_with_a_warning(root, damage, caplog):
    # A well-formed entry with the right key used to be trusted: a phase table x3 gave an image
    # 1e4 x too bright, NaN a wrong image, negated or truncated arrays tracebacks.
    from mitsuspray import optics
    from mitsuspray.optics import cross_sections

    namespace, change, new_manifest, reason = DAMAGE[damage]
    d = np.geomspace(2e-6, 60e-6, 50)
    source = (1.3915 / 1.00027, 650e-9, 1.00027)
    cross_sections._XS_CACHE.clear()
    good = optics.build_optics(source, d, n_bins=3, n_mu=201)
    assert 2 * np.pi * np.trapezoid(good.phase[0], good.mu) == pytest.approx(1.0, abs=1e-9)
    (path,) = (root / namespace).rglob("*.npz")
    _rewrite_entry(path, change, new_manifest=new_manifest)
    cache.clear_memory()
    cross_sections._XS_CACHE.clear()
    with caplog.at_level("WARNING", logger="mitsuspray.optics.cache"):
        back = optics.build_optics(source, d, n_bins=3, n_mu=201)
    warned = [r.getMessage() for r in caplog.records if r.name == "mitsuspray.optics.cache"]
    assert len(warned) == 1 and str(path) in warned[0] and "recomputing" in warned[0], warned
    assert reason in warned[0], warned
    np.testing.assert_array_equal(back.phase, good.phase)
    np.testing.assert_array_equal(back.xs.qext, good.xs.qext)
    np.testing.assert_array_equal(back.xs.qsca, good.xs.qsca)
    # the entry was rewritten: the next process reads it without a warning
    caplog.clear()
    cache.clear_memory()
    cross_sections._XS_CACHE.clear()
    before = cache.stats()["hits"]
    with caplog.at_level("WARNING", logger="mitsuspray.optics.cache"):
        optics.build_optics(source, d, n_bins=3, n_mu=201)
    assert not [r for r in caplog.records if r.name == "mitsuspray.optics.cache"]
    assert cache.stats()["hits"] >= before + 2  # mie-xs and optics-phase from disk


def test_entry_checks_of_the_namespaces(root):
    # fresh results that fail the checks are returned but not stored
    calls = []

    def compute():
        calls.append(1)
        return {"x": np.array([1.0, np.inf])}

    out = cache.cached_arrays("mie-test", KEY, compute)
    assert np.isinf(out["x"][1]) and not cache.entry_path("mie-test", KEY).exists()
    assert cache.check_entry("mie-dcs", {"n": 2, "mu": [0.0, 1.0, 0.5]}, {"dcs": np.ones((2, 2))}) \
        == "dcs of shape (2, 2), expected (2, 3)"
    assert cache.check_entry("mie-dcs", {"n": 1, "mu": [0.0]}, {"dcs": -np.ones((1, 1))}) \
        == "negative differential cross sections"
    assert cache.check_entry("mie-dcs", {"n": 1, "mu": [0.0]}, {"dcs": np.ones((1, 1))}) is None


def test_eq12_tables_live_in_the_one_optics_cache(root):
    """eq12's Mie tables at the camera angle go through the on-disk cache (namespace eq12-mie):
    a second lookup after the memory is cleared reads the file; a damaged file is recomputed.
    The values: C_sca p(theta) of a small water droplet against miepython (an independent Mie
    code), at the table's own nodes."""
    import miepython

    from mitsuspray.models import eq12

    optics = {"m": 1.33 + 0j, "wavelength_m": 532e-9, "n_medium": 1.0, "scattering_angle_rad": np.pi / 2,
              "polarization": None}
    d = np.array([2e-6, 5e-6, 10e-6])
    first = eq12.mie_at_camera_angle(d, optics, n_table=64)
    files = sorted((root / "eq12-mie").rglob("*.npz"))
    assert len(files) == 1
    hits = cache.stats()["hits"]
    cache.clear_memory()
    np.testing.assert_array_equal(eq12.mie_at_camera_angle(d, optics, n_table=64), first)
    assert cache.stats()["hits"] == hits + 1
    # independent: miepython's unpolarised phase function (per sr) times its C_sca, at a node
    table_d = np.geomspace(1e-6, 10 ** (-4.75), 64)  # the quarter-decade span of 2-10 um
    node = table_d[20]
    x = np.pi * node / 532e-9
    p = miepython.i_unpolarized(1.33, x, np.array([0.0]), norm="one")[0]
    q_sca = miepython.efficiencies_mx(1.33, x)[1]
    want = p * q_sca * np.pi * node**2 / 4
    got = eq12.mie_at_camera_angle(np.array([node]), optics, n_table=64)[0]
    assert got == pytest.approx(want, rel=1e-6)
    files[0].write_bytes(b"not an npz")
    cache.clear_memory()
    misses = cache.stats()["misses"]
    np.testing.assert_array_equal(eq12.mie_at_camera_angle(d, optics, n_table=64), first)
    assert cache.stats()["misses"] == misses + 1  # recomputed, not read
    assert "negative" in cache.check_entry("eq12-mie", {"n": 3}, {"p": -np.ones(3)})
    assert "shape" in cache.check_entry("eq12-mie", {"n": 3}, {"p": np.ones(4)})
    assert cache.check_entry("eq12-mie", {"n": 3}, {"p": np.ones(3)}) is None


def _dead_pid() -> int:
    proc = mp.get_context("spawn").Process(target=int)
    proc.start()
    proc.join()
    return proc.pid


def test_temporaries_of_a_killed_writer_are_removed(root):
    """A writer killed between writing its temporary and renaming it leaves ``.<name>.<pid>.<hex>.tmp``;
    the next write into that folder, and ``clear``, remove it (a running writer's stays)."""
    calls, compute = _counter()
    target = cache.entry_path("mie-test", KEY)
    target.parent.mkdir(parents=True)
    dead = target.parent / f".{target.name}.{_dead_pid()}.0123abcd.tmp"
    alive = target.parent / f".other.npz.{os.getpid()}.89abcdef.tmp"
    dead.write_bytes(b"partial"), alive.write_bytes(b"in progress")
    cache.cached_arrays("mie-test", KEY, compute)  # writes into that folder
    assert target.is_file() and not dead.exists() and alive.exists()
    dead.write_bytes(b"partial")
    cache.clear("mie-test")
    assert not dead.exists() and alive.exists()
