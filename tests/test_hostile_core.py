"""Hostile arguments to the top-level modules: seeds (mitsuspray._checks), a rename that fails
while outputs are written together (mitsuspray._files), bad counts given to the API
(mitsuspray.pipeline, mitsuspray.report).

One test per hostile case; the promises they check are listed in tests/hostile_input.py.
"""

from __future__ import annotations

import os

import pytest

from mitsuspray import _checks
from mitsuspray._files import atomic_paths
from mitsuspray.io import read_snapshot, sample_case_path


def test_any_32_bit_seed_gives_valid_pass_seeds():
    top = 2**32 - 1
    seeds = [_checks.pass_seed(s, i) for s in (0, 4295, 123456789, top) for i in range(16)]
    assert all(0 <= v < 2**32 for v in seeds)
    assert len(set(seeds)) == len(seeds)  # distinct passes, distinct seeds
    assert _checks.pass_seed(7, 2) == 7 * 1000003 + 2  # small seeds render as before
    for bad in (-1, 2**32, 1.5):
        with pytest.raises(_checks.ArgumentError, match=r"seed must be"):
            _checks.check_seed(bad)


def test_atomic_paths_rolls_back_when_a_rename_fails(tmp_path, monkeypatch):
    a, b = tmp_path / "a.exr", tmp_path / "a.json"
    real = os.replace

    def second_fails(src, dst):
        if str(dst) == str(b):
            raise OSError("disk full")
        return real(src, dst)

    monkeypatch.setattr(os, "replace", second_fails)
    with pytest.raises(OSError, match="disk full"):
        with atomic_paths(a, b) as (ta, tb):
            ta.write_text("exr")
            tb.write_text("json")
    assert list(tmp_path.iterdir()) == []  # neither file, no temporary left


def test_api_refuses_bad_counts_rather_than_flagging_rows(tmp_path):
    from mitsuspray.pipeline import run_snapshot
    from mitsuspray.report import validate

    cloud = read_snapshot(sample_case_path(), time=0.001)
    with pytest.raises(ValueError, match=r"spp must be an integer >= 1, got 0"):
        run_snapshot(cloud, models=["raw"], spp=0, on_error="row")
    with pytest.raises(ValueError, match=r"quick_spp must be an integer >= 1, got -3"):
        validate(sample_case_path(), tmp_path / "v", quick_spp=-3)
    with pytest.raises(ValueError, match=r"absolute threshold must be a finite intensity > 0"):
        run_snapshot(cloud, models=["raw"], threshold=-1.0, on_error="row")
    assert not (tmp_path / "v").exists()
