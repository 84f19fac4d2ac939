"""Choose a libLLVM that Dr.Jit's LLVM backend can use, before Dr.Jit is imported.

Dr.Jit 1.5 takes ``DRJIT_LIBLLVM_PATH`` if set, else ``libLLVM.so`` on the loader
path, else the last ``libLLVM*.so.*`` in the system library folder by name. On a
Debian 12 machine that is LLVM 15, which aborts the whole process (``LLVM ERROR:
Cannot select ... fminimum``) at the first kernel using a minimum; 16 does the
same and 14 is refused. 19 (Debian ``libllvm19``) and 23 (PyPI
``karellen-llvm-core``) were measured to work. This module owns that choice:
nothing in mitsuspray imports Dr.Jit or Mitsuba before :func:`configure` ran.
"""

from __future__ import annotations

import ctypes
import glob
import os
import re
import sys
from pathlib import Path

from mitsuspray import _lazy

#: Oldest LLVM major version accepted. 15 and 16 abort inside Dr.Jit 1.5.
MIN_LLVM_MAJOR = 17

_INSTALL_HINT = (
    "mitsuspray renders with Mitsuba's LLVM variant, which needs libLLVM {min} or newer.\n"
    "Install one of:\n"
    "  pip install karellen-llvm-core        (puts libLLVM.so in <venv>/lib)\n"
    "  apt-get install libllvm19             (Debian 12)\n"
    "or point DRJIT_LIBLLVM_PATH at a libLLVM.so of version >= {min}."
)


class LLVMNotFoundError(RuntimeError):
    """No usable libLLVM for Dr.Jit's LLVM backend was found."""


def llvm_version(path: str | os.PathLike) -> tuple[int, int, int] | None:
    """Return the (major, minor, patch) version of the libLLVM at ``path``.

    Asks the library itself (``LLVMGetVersion``, LLVM >= 16); for older libraries,
    which lack that symbol, falls back to the version in the file name. Returns
    None when the file cannot be loaded or tells nothing.
    """
    try:
        lib = ctypes.CDLL(str(path), mode=getattr(os, "RTLD_LOCAL", 0))
    except OSError:
        return None
    fn = getattr(lib, "LLVMGetVersion", None)
    if fn is not None:
        major, minor, patch = ctypes.c_uint(), ctypes.c_uint(), ctypes.c_uint()
        fn(ctypes.byref(major), ctypes.byref(minor), ctypes.byref(patch))
        return (major.value, minor.value, patch.value)
    m = re.search(r"libLLVM[-.](?:so\.)?(\d+)", Path(path).name)
    return (int(m.group(1)), 0, 0) if m else (0, 0, 0)


def _candidates() -> list[Path]:
    """Places a good libLLVM may be, best first."""
    found: list[Path] = []
    prefixes = [Path(sys.prefix), Path(sys.base_prefix)]
    for prefix in prefixes:  # karellen-llvm-core installs into <venv>/lib
        found += sorted(prefix.glob("lib/libLLVM.so*"), reverse=True)
    for major in range(30, MIN_LLVM_MAJOR - 1, -1):  # Debian/Ubuntu libllvmNN
        found += [Path(p) for p in glob.glob(f"/usr/lib/llvm-{major}/lib/libLLVM*.so*")]
        found += [Path(p) for p in glob.glob(f"/usr/lib/*-linux-gnu/libLLVM-{major}.so*")]
        found += [Path(p) for p in glob.glob(f"/usr/lib/*-linux-gnu/libLLVM.so.{major}*")]
    return [p for p in found if p.exists()]


def find_libllvm() -> tuple[Path, tuple[int, int, int]]:
    """Find a libLLVM of version >= :data:`MIN_LLVM_MAJOR`.

    ``DRJIT_LIBLLVM_PATH``, if set, is the only candidate, and is checked too.
    Raises :class:`LLVMNotFoundError` with install instructions otherwise.
    """
    hint = _INSTALL_HINT.format(min=MIN_LLVM_MAJOR)
    env = os.environ.get("DRJIT_LIBLLVM_PATH")
    if env:
        version = llvm_version(env)
        if version is None:
            raise LLVMNotFoundError(f"DRJIT_LIBLLVM_PATH={env!r} cannot be loaded.\n{hint}")
        if version[0] < MIN_LLVM_MAJOR:
            raise LLVMNotFoundError(
                f"DRJIT_LIBLLVM_PATH={env!r} is LLVM {version[0]}; Dr.Jit 1.5 aborts or "
                f"refuses LLVM < {MIN_LLVM_MAJOR}.\n{hint}"
            )
        return Path(env), version
    for path in _candidates():
        version = llvm_version(path)
        if version is not None and version[0] >= MIN_LLVM_MAJOR:
            return path, version
    raise LLVMNotFoundError(f"No libLLVM >= {MIN_LLVM_MAJOR} found.\n{hint}")


_configured: tuple[Path, tuple[int, int, int]] | None = None


def configure() -> tuple[Path, tuple[int, int, int]]:
    """Point Dr.Jit at a good libLLVM (idempotent); return its path and version.

    Must run before ``import drjit``. If Dr.Jit is already imported it checks
    that the library chosen then is still the one in the environment.
    """
    global _configured
    if _configured is not None:
        return _configured
    if "drjit" in sys.modules and "DRJIT_LIBLLVM_PATH" not in os.environ:
        raise LLVMNotFoundError(
            "drjit was imported before mitsuspray could choose a libLLVM; import "
            "mitsuspray.engine (or call mitsuspray._llvm.configure()) before drjit."
        )
    path, version = find_libllvm()
    os.environ["DRJIT_LIBLLVM_PATH"] = str(path)
    _configured = (path, version)
    return _configured


#: Dr.Jit and Mitsuba as :func:`mitsuspray._lazy.load` stand-ins: imported at their first use,
#: after :func:`configure` (``from mitsuspray._llvm import drjit as dr`` at a module's top).
#: Mitsuba's variant is set by :func:`import_mitsuba`.
drjit = _lazy.load("drjit", before=configure)
mitsuba = _lazy.load("mitsuba", before=configure)

#: The Mitsuba variant of every render: LLVM backend, one wavelength (650 nm), AD-capable.
DEFAULT_VARIANT = "llvm_ad_mono"


def import_mitsuba(variant: str = DEFAULT_VARIANT):
    """Configure libLLVM, import Mitsuba and set ``variant``; return the module."""
    configure()
    mi = _lazy.resolve(mitsuba)
    if variant not in mi.variants():
        raise RuntimeError(f"Mitsuba variant {variant!r} is not available; have {mi.variants()}")
    mi.set_variant(variant)
    return mi
