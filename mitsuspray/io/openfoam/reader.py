"""The OpenFOAM entry of the reader registry: how a case folder is recognised, opened and
which of its files a snapshot is read from."""

from __future__ import annotations

from pathlib import Path

from mitsuspray.io.common import Case
from mitsuspray.io.registry import ReaderSpec, register_reader
from mitsuspray.io.openfoam.case import OpenFOAMCase, _time_value, is_openfoam_case, locate_case_root

__all__ = ["open_case", "input_files"]


def _is_case(path: Path) -> bool:
    return is_openfoam_case(locate_case_root(path)[0])


def open_case(path, cloud: str | None = None, positions: str = "auto", **options) -> Case:
    """The case of ``path`` (a case, ``<case>/<time>`` or ``<case>/<time>/lagrangian/<cloud>``)."""
    case = OpenFOAMCase(path, cloud=cloud, positions=positions)
    return Case(case.path, "openfoam", case.times, lambda t: case.snapshot(t, **options),
                info={"cloud": case.cloud, "injector": case.injector})


def input_files(path: Path, time_s: float | None) -> tuple[Path, list[Path]]:
    """What the reader reads for ``time_s`` (all times when None): the files of the time
    directory (``<time>/``, ``processor*/<time>/``) and of ``constant/`` (mesh, injector) --
    so that a case gaining a new time or a growing solver log keeps a batch's finished
    tasks, while a rewritten field of this time, a new mesh or new injector properties rerun
    them. Relative to the case root."""
    root = locate_case_root(Path(path))[0]
    files = []
    for q in sorted(root.rglob("*")):
        rel = q.relative_to(root).parts
        if not q.is_file():
            continue
        head = rel[1] if len(rel) > 2 and rel[0].startswith("processor") else rel[0]
        if head == "constant" and len(rel) > 1:
            files.append(q)
            continue
        t = _time_value(head) if len(rel) > 1 else None
        if t is not None and (time_s is None or abs(t - time_s) <= 1e-9 * max(abs(time_s), 1e-6)):
            files.append(q)
    return root, files


register_reader(ReaderSpec(
    name="openfoam", order=10,
    description="OpenFOAM case directory, <case>/<time> or <case>/<time>/lagrangian/<cloud> "
                "(with system/, constant/ or processor*/)",
    folder=_is_case, open_case=open_case, input_files=input_files))
