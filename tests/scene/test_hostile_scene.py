"""Hostile scene files (mitsuspray.scene): a file that is not text.

One test per hostile case; the promises they check are listed in tests/hostile_input.py.
"""

from __future__ import annotations

from mitsuspray.io import sample_case_path

from hostile_input import run  # tests/hostile_input.py


def test_garbage_scene_file_is_named(tmp_path, capsys):
    bad = tmp_path / "garbage.toml"
    bad.write_bytes(bytes(range(128, 256)) * 8)
    rc, _, err = run(capsys, "render", sample_case_path(), "--scene", bad, "--out", tmp_path / "r.exr")
    assert rc == 2 and f"{bad}: not a text file in UTF-8" in err
