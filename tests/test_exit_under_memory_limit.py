"""A refused command exits cleanly under an address-space limit: one error line, exit 2, and no
abort from a native thread still running at exit (``terminate called ...``, exit 134)."""

from __future__ import annotations

import resource
import subprocess
import sys

import pytest

from mitsuspray.io import sample_case_path


def _limit():
    resource.setrlimit(resource.RLIMIT_AS, (1500 * 2**20, 1500 * 2**20))


@pytest.mark.parametrize("run", range(4))
def test_compare_with_an_unknown_model_exits_cleanly_under_a_memory_limit(tmp_path, run):
    cmd = [sys.executable, "-m", "mitsuspray.cli", "compare", str(sample_case_path()),
           "--images", str(tmp_path / "<time_us>us" / "*.tif"), "--pixel-size-mm", "0.15",
           "--injector-px", "2,32", "--axis-px", "1,0", "--models", "nonexistent", "--out", str(tmp_path / "o")]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120, preexec_fn=_limit)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "unknown model(s) ['nonexistent']" in lines[0]
    assert not (tmp_path / "o").exists()  # refused before anything was written
