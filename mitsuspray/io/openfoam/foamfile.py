"""OpenFOAM files: the ``FoamFile`` header, lists ``N(...)`` / ``N{v}`` in ASCII and binary,
``IOField`` fields and ``positions`` / ``coordinates`` records.

Any file may be gzip compressed (``d.gz``); binary values have the width and byte order
stated by the header's ``arch "LSB;label=32;scalar=64"``.
"""

from __future__ import annotations

import gzip
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mitsuspray.io.common import SnapshotReadError
from mitsuspray.io.openfoam.numparse import parse_ascii_table

__all__ = ["FoamFile", "RawPositions", "find_foam_file", "read_foam_file", "read_field",
           "read_positions", "read_bytes", "read_list", "list_start", "ascii_list_body", "strip_comments",
           "SKIP_BLANKS"]

_FIELD_NCOMP = {
    "scalarField": 1, "labelField": 1, "vectorField": 3, "sphericalTensorField": 1,
    "symmTensorField": 6, "tensorField": 9, "scalarList": 1, "labelList": 1, "vectorList": 3,
    "pointField": 3, "boolField": 1,
}

# --------------------------------------------------------------------------- files


def find_foam_file(directory: Path, name: str) -> Path | None:
    """``directory/name`` or its gzip-compressed ``name.gz``, whichever exists."""
    p = Path(directory) / name
    gz = p.with_name(p.name + ".gz")
    if p.is_file():
        if gz.is_file():
            raise SnapshotReadError(
                f"{directory}: both {name!r} and {name + '.gz'!r} exist; which one is current is "
                "unknown, remove the stale one")
        return p
    return gz if gz.is_file() else None


def read_bytes(path: Path) -> bytes:
    """The bytes of ``path``, gunzipped when they start with the gzip magic number."""
    with open(path, "rb") as fh:
        raw = fh.read()
    if raw[:2] == b"\x1f\x8b":
        try:
            raw = gzip.decompress(raw)
        except (OSError, EOFError) as exc:
            raise SnapshotReadError(f"{path}: gzip data is corrupt or truncated ({exc})") from None
    return raw


_HEADER_ENTRY = re.compile(rb"\s*([A-Za-z_][A-Za-z0-9_]*)\s+(\"[^\"]*\"|[^;]*?)\s*;")
_COMMENT_LINE = re.compile(rb"//[^\n]*")
_COMMENT_BLOCK = re.compile(rb"/\*.*?\*/", re.S)


def strip_comments(text: bytes) -> bytes:
    """``text`` without ``//`` line and ``/* */`` block comments (a block becomes one space)."""
    return _COMMENT_BLOCK.sub(b" ", _COMMENT_LINE.sub(b"", text))


@dataclass
class FoamFile:
    """One OpenFOAM file: header entries, raw body bytes, format details."""

    path: Path
    header: dict
    body: bytes
    binary: bool
    label_dtype: np.dtype
    scalar_dtype: np.dtype

    @property
    def foam_class(self) -> str:
        return self.header.get("class", "")


def read_foam_file(path: str | Path) -> FoamFile:
    """Read an OpenFOAM file (gzip or not) and split off its ``FoamFile`` header."""
    path = Path(path)
    raw = read_bytes(path)
    m = re.search(rb"\bFoamFile\s*\{", raw[:4096])
    header: dict = {}
    if m is None:
        body_start = 0
    else:
        close = raw.find(b"}", m.end())
        if close < 0:
            raise SnapshotReadError(f"{path}: FoamFile header is not closed by '}}' (truncated?)")
        text = _COMMENT_BLOCK.sub(b" ", _COMMENT_LINE.sub(b"", raw[m.end():close]))
        for km in _HEADER_ENTRY.finditer(text):
            header[km.group(1).decode()] = km.group(2).decode().strip('"')
        body_start = close + 1
    fmt = header.get("format", "ascii").lower()
    if fmt not in ("ascii", "binary"):
        raise SnapshotReadError(f"{path}: header 'format' is {fmt!r}, expected 'ascii' or 'binary'")
    arch = header.get("arch", "LSB;label=32;scalar=64")
    endian = ">" if "MSB" in arch else "<"
    lm = re.search(r"label\s*=\s*(\d+)", arch)
    sm = re.search(r"scalar\s*=\s*(\d+)", arch)
    lbits = int(lm.group(1)) if lm else 32
    sbits = int(sm.group(1)) if sm else 64
    if lbits not in (32, 64) or sbits not in (32, 64):
        raise SnapshotReadError(f"{path}: unsupported arch {arch!r} (label 32/64, scalar 32/64 bits)")
    return FoamFile(
        path=path, header=header, body=raw[body_start:], binary=(fmt == "binary"),
        label_dtype=np.dtype(f"{endian}i{lbits // 8}"), scalar_dtype=np.dtype(f"{endian}f{sbits // 8}"),
    )


# --------------------------------------------------------------------------- lists

#: Largest compact uniform list ``N{value}`` accepted (its size is not bounded by the file's).
_MAX_UNIFORM_LIST = 1 << 28

#: whitespace and comments between tokens
SKIP_BLANKS = re.compile(rb"(?:\s+|//[^\n]*|/\*.*?\*/)*", re.S)
_INT = re.compile(rb"[+-]?\d+")


def list_start(ff: FoamFile, pos: int, field: str) -> tuple[int, bytes, int]:
    """Find ``N(`` or ``N{`` at/after ``pos``; return (N, delimiter, index after delimiter)."""
    body = ff.body
    pos = SKIP_BLANKS.match(body, pos).end()
    m = _INT.match(body, pos)
    if m is None:
        if body[pos:pos + 1] == b"(" and not ff.binary:
            return -1, b"(", pos + 1  # list without a size (legal in ASCII)
        snippet = body[pos:pos + 40]
        raise SnapshotReadError(
            f"{ff.path}: field {field!r}: expected a list 'N(...)' after the header, found {snippet!r}"
        )
    n = int(m.group())
    pos = SKIP_BLANKS.match(body, m.end()).end()
    delim = body[pos:pos + 1]
    if delim not in (b"(", b"{"):
        raise SnapshotReadError(
            f"{ff.path}: field {field!r}: expected '(' or '{{' after the list size {n}, "
            f"found {body[pos:pos + 20]!r} (truncated file?)"
        )
    # Check the size before anything is allocated for it: an ASCII entry takes at least two
    # bytes (digit and separator), a binary one at least a 32-bit label.
    room = len(body) - pos
    most = room // 4 if ff.binary else room // 2 + 1
    if delim == b"{":
        most = _MAX_UNIFORM_LIST
    if n < 0 or n > most:
        raise SnapshotReadError(
            f"{ff.path}: field {field!r}: header says {n} values, the file holds at most {most} "
            "(corrupt list size?)")
    return n, delim, pos + 1


def ascii_list_body(ff: FoamFile, start: int, field: str, n: int) -> bytes:
    """The body of an ASCII list of ``n`` entries: from ``start`` up to its closing ``)``."""
    body = ff.body
    end = body.rfind(b")")
    if end < start:
        raise SnapshotReadError(
            f"{ff.path}: field {field!r}: list of {n} entries is not closed by ')' (truncated file?)"
        )
    return body[start:end]


def read_field(path: str | Path, field: str | None = None, ncomp: int | None = None) -> np.ndarray:
    """Read an OpenFOAM ``IOField``/``IOList`` of scalars, labels or vectors.

    Returns float64 (N,) for one component, (N, ncomp) otherwise (labels as float64,
    exact up to 2**53). ``ncomp`` is taken from the header class when not given.
    """
    ff = read_foam_file(path)
    field = field or Path(path).name.removesuffix(".gz")
    return read_list(ff, 0, field, ncomp)[0]


def _ncomp_for(ff: FoamFile, ncomp: int | None) -> tuple[int | None, bool]:
    cls = ff.foam_class
    is_label = cls.startswith("label") or cls.startswith("bool")
    if ncomp is None:
        ncomp = _FIELD_NCOMP.get(cls)
    return ncomp, is_label


def read_list(ff: FoamFile, pos: int, field: str, ncomp: int | None, is_label: bool | None = None,
               ) -> tuple[np.ndarray, int]:
    """The list at/after ``pos`` as an (N,) or (N, ncomp) array and the index after it."""
    ncomp, label_cls = _ncomp_for(ff, ncomp)
    is_label = label_cls if is_label is None else is_label
    n, delim, p = list_start(ff, pos, field)
    body = ff.body
    if delim == b"{":  # compact uniform list N{value}
        close = body.find(b"}", p)
        if close < 0:
            raise SnapshotReadError(f"{ff.path}: field {field!r}: uniform list '{n}{{' not closed by '}}'")
        if ff.binary:
            dt = ff.label_dtype if is_label else ff.scalar_dtype
            nc = ncomp or 1
            val = np.frombuffer(body, dt, nc, p).astype(np.float64)
        else:
            toks = body[p:close].replace(b"(", b" ").replace(b")", b" ").split()
            try:
                val = np.array(toks, dtype=np.float64)
            except ValueError:
                raise SnapshotReadError(
                    f"{ff.path}: field {field!r}: uniform value {body[p:close]!r} is not numeric") from None
            if ncomp is not None and val.size != ncomp:
                raise SnapshotReadError(
                    f"{ff.path}: field {field!r}: uniform value has {val.size} components, expected {ncomp}")
        nc = val.size
        out = np.broadcast_to(val, (n, nc)).copy()
        return (out[:, 0] if nc == 1 else out), close + 1
    if ff.binary:
        dt = ff.label_dtype if is_label else ff.scalar_dtype
        nc = ncomp or 1
        if ncomp is None:
            # infer the component count from the byte count up to the closing ')'
            end = body.rfind(b")")
            nbytes = end - p
            if n > 0 and nbytes % (n * dt.itemsize) == 0:
                nc = nbytes // (n * dt.itemsize)
        nbytes = n * nc * dt.itemsize
        if len(body) < p + nbytes or body[p + nbytes:p + nbytes + 1] != b")":
            have = max(len(body) - p, 0)
            raise SnapshotReadError(
                f"{ff.path}: field {field!r}: binary list of {n} x {nc} {dt.name} needs {nbytes} bytes "
                f"then ')', found {have} bytes after '(' (truncated file or wrong 'arch'?)"
            )
        out = np.frombuffer(body, dt, n * nc, p).astype(np.float64)
        out = out if nc == 1 else out.reshape(n, nc)
        return out, p + nbytes + 1
    # ASCII
    if ncomp is None:
        first = SKIP_BLANKS.match(body, p).end()
        if body[first:first + 1] == b"(":
            close = body.find(b")", first)
            ncomp = len(body[first + 1:close].split())
        else:
            ncomp = 1
    text = ascii_list_body(ff, p, field, n)
    end_pos = p + len(text) + 1
    if n < 0:
        n = len(text.translate(None, b"()").split()) // ncomp
    arr = parse_ascii_table(text, ncomp, ff.path, field, n)
    return (arr[:, 0] if ncomp == 1 else arr), end_pos


# --------------------------------------------------------------------------- positions


@dataclass
class RawPositions:
    """Positions as written: Cartesian or barycentric, with the tet addressing."""

    kind: str  # "cartesian" or "barycentric"
    values: np.ndarray  # (N, 3) Cartesian or (N, 4) barycentric
    celli: np.ndarray | None
    tetfacei: np.ndarray | None
    tetpti: np.ndarray | None
    path: Path


def read_positions(path: str | Path) -> RawPositions:
    """Read a ``positions``/``coordinates`` file (class ``Cloud<...>``), ASCII or binary."""
    ff = read_foam_file(path)
    path = ff.path
    field = path.name.removesuffix(".gz")
    n, delim, p = list_start(ff, 0, field)
    body = ff.body
    if delim == b"{":
        raise SnapshotReadError(f"{path}: field {field!r}: positions cannot be a uniform list")
    if n == 0:
        return RawPositions("cartesian", np.zeros((0, 3)), np.zeros(0, int), None, None, path)
    if ff.binary:
        return _binary_positions(ff, n, p, field)
    first = SKIP_BLANKS.match(body, p).end()
    m = re.match(rb"\(([^()]*)\)([^\n()]*)", body[first:first + 512])
    if m is None:
        raise SnapshotReadError(
            f"{path}: field {field!r}: expected records '(x y z) celli' or '(a b c d) celli tetFacei "
            f"tetPti', found {body[first:first + 60]!r}"
        )
    k_in, k_out = len(m.group(1).split()), len(m.group(2).split())
    text = ascii_list_body(ff, p, field, n)
    if n < 0:
        n = len(text.translate(None, b"()").split()) // (k_in + k_out)
    arr = parse_ascii_table(text, k_in + k_out, path, field, n)
    return _positions_from_table(arr, k_in, k_out, path, field)


def _positions_from_table(arr, k_in, k_out, path, field) -> RawPositions:
    if k_in == 4 and k_out >= 3:
        return RawPositions("barycentric", arr[:, :4], arr[:, 4].astype(np.int64),
                            arr[:, 5].astype(np.int64), arr[:, 6].astype(np.int64), path)
    if k_in == 3 and k_out >= 1:
        tf = arr[:, 4].astype(np.int64) if k_out >= 3 else None
        tp = arr[:, 5].astype(np.int64) if k_out >= 3 else None
        return RawPositions("cartesian", arr[:, :3], arr[:, 3].astype(np.int64), tf, tp, path)
    raise SnapshotReadError(
        f"{path}: field {field!r}: records hold ({k_in} numbers) + {k_out} labels; expected "
        "'(x y z) celli [tetFacei tetPti]' or '(a b c d) celli tetFacei tetPti'"
    )


def _binary_positions(ff: FoamFile, n: int, p: int, field: str) -> RawPositions:
    body, path = ff.body, ff.path
    L, S = ff.label_dtype.itemsize, ff.scalar_dtype.itemsize
    # record layouts OpenFOAM writes: (numbers in struct, labels in struct)
    layouts = [(4, 3), (3, 1), (3, 3)]  # barycentric, v1706+ Cartesian, pre-v5 Cartesian
    while body[p:p + 1] in (b" ", b"\n", b"\r", b"\t"):
        p += 1
    for k_in, k_out in layouts:
        s = k_in * S + k_out * L
        stride = s + 3  # '(' raw ')' '\n'
        end = p + n * stride
        if len(body) < end or body[end:end + 1] != b")":
            continue
        rec = np.frombuffer(body, np.uint8, n * stride, p).reshape(n, stride)
        if not (np.all(rec[:, 0] == ord("(")) and np.all(rec[:, s + 1] == ord(")"))):
            continue
        raw = np.ascontiguousarray(rec[:, 1:s + 1])
        nums = raw[:, :k_in * S].copy().view(ff.scalar_dtype).reshape(n, k_in).astype(np.float64)
        labs = raw[:, k_in * S:].copy().view(ff.label_dtype).reshape(n, k_out).astype(np.float64)
        return _positions_from_table(np.hstack([nums, labs]), k_in, k_out, path, field)
    raise SnapshotReadError(
        f"{path}: field {field!r}: binary positions of {n} particles match no known record layout "
        f"(barycentric 4 scalars + 3 labels, Cartesian 3 scalars + 1 or 3 labels; "
        f"label {8 * L} bit, scalar {8 * S} bit), or the file is truncated"
    )
