"""Hostile input to the optics (mitsuspray.optics): an unusable cache folder, and diameters whose
size parameter says they were read in the wrong unit.

One test per hostile case; the promises they check are listed in tests/hostile_input.py.
"""

from __future__ import annotations

import logging

import numpy as np
import pytest

from mitsuspray.optics import cache

from hostile_input import run, scaled_csv, small_scene_file  # tests/hostile_input.py


@pytest.fixture
def scene_file(tmp_path):
    return small_scene_file(tmp_path)


def test_unusable_cache_warns_once_and_computes(tmp_path, caplog):
    blocker = tmp_path / "not_a_folder"
    blocker.write_text("a file where the cache folder should be")
    calls = []

    def compute():
        calls.append(1)
        return {"v": np.arange(3.0)}

    with cache.settings(enabled=True, root=blocker / "cache"), caplog.at_level(logging.WARNING):
        cache.clear_memory()
        a = cache.cached_arrays("hostile", {"k": 1}, compute)
        b = cache.cached_arrays("hostile", {"k": 2}, compute)
    np.testing.assert_array_equal(a["v"], [0, 1, 2])
    np.testing.assert_array_equal(b["v"], [0, 1, 2])
    assert len(calls) == 2
    warnings = [r for r in caplog.records if "computing without caching" in r.getMessage()]
    assert len(warnings) == 1 and str(blocker / "cache") in warnings[0].getMessage()


def test_size_parameter_error_names_the_data(tmp_path, capsys, scene_file):
    um = scaled_csv(tmp_path / "um.csv", {3: 1e6})
    rc, _, err = run(capsys, "render", um, "--allow-implausible", "--scene", scene_file,
                     "--out", tmp_path / "r.exr", "--origin", "0,0,0", "--axis", "0,-1,0")
    assert rc == 2 and f"{um}: field 'd' (diameter)" in err and "size parameter" in err
    assert "um or mm read as m" in err
