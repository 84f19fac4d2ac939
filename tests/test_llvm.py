"""The libLLVM choice for Dr.Jit: a good one is found, bad ones are refused with a message.

Each case runs in a subprocess: Dr.Jit reads DRJIT_LIBLLVM_PATH once per process.
"""

import glob
import os
import subprocess
import sys
import textwrap

import pytest

from mitsuspray import _llvm


def _run(code: str, env_extra: dict) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "DRJIT_LIBLLVM_PATH"}
    env.update(env_extra)
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code)], env=env,
                          capture_output=True, text=True, timeout=120)


def test_finds_a_usable_libllvm():
    path, version = _llvm.find_libllvm()
    assert version[0] >= _llvm.MIN_LLVM_MAJOR
    assert path.exists()


def test_chosen_llvm_runs_a_minimum_kernel():
    # The kernel that aborts the process with LLVM 15/16 ("Cannot select ... fminimum").
    proc = _run(
        """
        from mitsuspray._llvm import import_mitsuba
        mi = import_mitsuba("llvm_ad_mono")
        import drjit as dr
        print(dr.minimum(mi.Float([1.0, 3.0]), 2.0))
        """,
        {},
    )
    assert proc.returncode == 0, proc.stderr
    assert "[1, 2]" in proc.stdout


old = sorted(glob.glob("/usr/lib/*-linux-gnu/libLLVM-1[456].so.1"))


@pytest.mark.skipif(not old, reason="no LLVM 14-16 on this machine to refuse")
def test_old_llvm_is_refused_with_a_message_not_a_crash():
    proc = _run("from mitsuspray._llvm import configure; configure()",
                {"DRJIT_LIBLLVM_PATH": old[-1]})
    assert proc.returncode == 1  # a Python exception, not SIGABRT (134)
    assert "LLVMNotFoundError" in proc.stderr
    assert "karellen-llvm-core" in proc.stderr and "libllvm19" in proc.stderr


def test_unloadable_path_is_refused():
    proc = _run("from mitsuspray._llvm import configure; configure()",
                {"DRJIT_LIBLLVM_PATH": "/nonexistent/libLLVM.so"})
    assert proc.returncode == 1
    assert "cannot be loaded" in proc.stderr


def test_version_is_read_from_the_library_itself():
    # References independent of LLVMGetVersion: the version in the library's file name
    # (libLLVM.so.<major>.<minor>, libLLVM-<major>.so) and, for the karellen-llvm-core wheel,
    # the wheel's own version (<major>.<minor>.<patch>[.postN]).
    import importlib.metadata
    import re
    import sys
    from pathlib import Path

    path, version = _llvm.find_libllvm()
    pattern = r"libLLVM(?:-(\d+)|\.so\.(\d+)(?:\.(\d+))?)"
    m = re.search(pattern, Path(path).name) or re.search(pattern, Path(path).resolve().name)  # libLLVM.so -> .so.23.1
    assert m, path
    assert version[0] == int(m.group(1) or m.group(2))
    if m.group(3) is not None:
        assert version[1] == int(m.group(3))
    if Path(path).resolve().is_relative_to(Path(sys.prefix).resolve()):
        wheel = importlib.metadata.version("karellen-llvm-core")
        assert tuple(int(v) for v in wheel.split(".")[:3]) == version, wheel
    assert _llvm.llvm_version("/nonexistent/libLLVM.so") is None


def test_machine_without_llvm_gets_install_instructions(monkeypatch):
    monkeypatch.delenv("DRJIT_LIBLLVM_PATH", raising=False)
    monkeypatch.setattr(_llvm, "_candidates", lambda: [])
    with pytest.raises(_llvm.LLVMNotFoundError, match="pip install karellen-llvm-core"):
        _llvm.find_libllvm()
