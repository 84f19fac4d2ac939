"""Hostile input to the render (mitsuspray.engine): a film too large for the memory limit.

One test per hostile case; the promises they check are listed in tests/hostile_input.py.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from mitsuspray.io import read_snapshot, sample_case_path


def test_film_memory_checked_before_rendering(tmp_path, monkeypatch):
    from mitsuspray import engine as render
    from mitsuspray.scene import load_scene, with_overrides

    sc = with_overrides(load_scene(Path(__file__).parents[2] / "scenes" / "small_test.toml"),
                        {"camera.resolution": [16384, 16384]})
    monkeypatch.setattr(render.driver, "prepare", lambda *a, **k: pytest.fail("optics/voxels built first"))
    with pytest.raises(render.RenderError, match=r"16384x16384 pixel film needs about 16384 MiB.*"
                                                  r"grid.memory_limit_MB = 2048"):
        render.render_snapshot(read_snapshot(sample_case_path(), time=0.001), sc)
