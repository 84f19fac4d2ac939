"""Injector position, direction and timing from ``constant/<cloud>Properties``, and the
injected/evaporated/escaped mass from ``<cloud>OutputProperties``."""

from __future__ import annotations

import re
from pathlib import Path

from mitsuspray.io.openfoam.foamfile import find_foam_file, read_bytes, strip_comments

__all__ = ["read_injector", "read_cloud_output_properties"]

# --------------------------------------------------------------------------- injector

_VEC = rb"\(\s*([-+0-9.eE]+)\s+([-+0-9.eE]+)\s+([-+0-9.eE]+)\s*\)"
_DIRECTION = re.compile(rb"\bdirection\s+" + _VEC + rb"\s*;")


def read_injector(case: Path, cloud: str) -> dict:
    """Injector ``position``/``direction`` (and SOI, duration, model) from
    ``constant/<cloud>Properties``; {} when the file or the entries are absent.

    Raises OSError, or :class:`mitsuspray.io.SnapshotReadError` naming the file, when the file is there but
    cannot be read (corrupt gzip)."""
    f = find_foam_file(Path(case) / "constant", f"{cloud}Properties")
    if f is None:
        return {}
    text = strip_comments(read_bytes(f))  # a file that is there but unreadable is an error
    i = text.find(b"injectionModels")
    if i < 0:
        return {}
    sub = text[i:]
    out: dict = {"file": str(f)}
    mt = re.search(rb"\btype\s+([A-Za-z0-9_]+)\s*;", sub)
    if mt:
        out["model"] = mt.group(1).decode()
    many = _injectors(sub)
    if len(many) > 1:  # a multi-hole case: which plume to measure is the user's choice
        out["injectors"] = many
        return out
    if many:
        out["position"] = many[0]["position"]
        if many[0]["direction"] is not None:
            out["direction"] = many[0]["direction"]
    for key in ("SOI", "duration"):
        m = re.search(rb"\b" + key.encode() + rb"\s+([-+0-9.eE]+)\s*;", sub)
        if m:
            out[key] = float(m.group(1))
    return out


def _injectors(sub: bytes) -> list[dict]:
    """Every distinct injector position (``position`` or ``positionAxis``'s first point)
    and direction in an ``injectionModels`` text, in file order."""
    found = []
    pos = list(re.finditer(rb"\bposition\s+" + _VEC + rb"\s*;", sub))
    for i, m in enumerate(pos):
        # its direction: between it and the next position, else between the previous and it
        # (a dictionary's entries come in any order, the same in every injector's block)
        after = sub[m.end():pos[i + 1].start() if i + 1 < len(pos) else len(sub)]
        before = sub[pos[i - 1].end() if i else 0:m.start()]
        md = _DIRECTION.search(after) or _DIRECTION.search(before)
        found.append(([float(m.group(k)) for k in (1, 2, 3)],
                      [float(md.group(k)) for k in (1, 2, 3)] if md else None))
    for m in re.finditer(rb"\bpositionAxis\s*\(\s*\(\s*" + _VEC + rb"\s*" + _VEC, sub):
        found.append(([float(m.group(k)) for k in (1, 2, 3)], [float(m.group(k)) for k in (4, 5, 6)]))
    out = []
    for pos, d in found:
        if all(pos != e["position"] for e in out):
            out.append({"position": pos, "direction": d})
    return out


def several_injectors_error(inj: dict) -> str:
    """The message for a case with several injectors and no origin / axis given."""
    listed = "; ".join(f"position {e['position']} direction {e['direction']}" for e in inj["injectors"])
    return (f"{inj['file']}: {len(inj['injectors'])} injectors ({listed}); pass the plume to measure "
            "as origin= and axis= (CLI: --origin x,y,z --axis x,y,z)")


def read_cloud_output_properties(uniform_dir: Path, cloud: str) -> dict:
    """Injected / evaporated / escaped liquid mass (kg) from
    ``<time>/uniform/lagrangian/<cloud>/<cloud>OutputProperties``; {} if absent.
    For a decomposed case each processor holds its own share; only the one given is read."""
    f = find_foam_file(Path(uniform_dir), f"{cloud}OutputProperties")
    if f is None:
        return {}
    text = strip_comments(read_bytes(f))  # a file that is there but unreadable is an error
    out = {}
    inj = re.findall(rb"\bmassInjected\s+([-+0-9.eE]+)\s*;", text)
    if inj:
        out["mass_injected_kg"] = float(sum(float(v) for v in inj))
    m = re.search(rb"phaseChangeModel\s*\{[^}]*?\bmass\s+([-+0-9.eE]+)\s*;", text)
    if m:
        out["mass_evaporated_kg"] = float(m.group(1))
    m = re.search(rb"\bescapedMass\s+([-+0-9.eE]+)\s*;", text)
    if m:
        out["mass_escaped_kg"] = float(m.group(1))
    return out
