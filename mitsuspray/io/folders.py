"""Which folder an input occupies, and the rule that no output goes inside one."""

from __future__ import annotations

from pathlib import Path

from mitsuspray._checks import OutputPathError
from mitsuspray.io.openfoam.case import locate_case_root
from mitsuspray.io.registry import input_files

__all__ = ["input_folder", "check_output_outside_input"]


def input_folder(path) -> Path | None:
    """The folder an input occupies: a case or snapshot folder (an OpenFOAM case's root also
    for ``<case>/<time>`` or ``.../lagrangian/<cloud>``), the folder of an index file that
    names other files in it (an EnSight ``.case``, a VTK ``.series``: its reader's
    ``index_suffixes``), or None for a single self-contained file."""
    p = Path(path).expanduser()
    if p.is_file():
        base, files = input_files(p)
        return None if [Path(f) for f in files] == [p] else Path(base)
    if not p.is_dir():
        return None
    return locate_case_root(p)[0]


def check_output_outside_input(path, inputs, arg: str = "--out") -> Path:
    """Refuse an output at or inside an input case folder (or the input file itself) with an
    :class:`OutputPathError` naming both: nothing is ever written into an input folder."""
    p = Path(path).expanduser()
    target = p.resolve()
    for inp in inputs:
        if inp is None or not Path(inp).expanduser().exists():
            continue
        folder = input_folder(inp)
        if folder is None:
            if target == Path(inp).expanduser().resolve():
                raise OutputPathError(f"{arg} {p}: is the input file {inp}; choose another name")
            continue
        if target == folder.resolve() or target.is_relative_to(folder.resolve()):
            raise OutputPathError(f"{arg} {p}: is inside the input case {folder}; nothing is "
                                  "written into an input folder, choose a place outside it")
    return p
