"""Fast, correctly rounded parsing of long ASCII number lists (OpenFOAM list bodies).

A numba kernel for long lists (compiled once per machine, cached; numba is required), else
pyarrow's CSV parser, else ``str.split``. ``MITSUSPRAY_FAST_PARSE=0`` disables the kernel,
``=1`` loads it for any long list.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from mitsuspray import _lazy
from mitsuspray.io.common import SnapshotReadError

numba = _lazy.load("numba")
pa = _lazy.load("pyarrow")
pacsv = _lazy.load("pyarrow.csv")

__all__ = ["parse_numbers", "parse_ascii_table", "get_fast_kernel"]

# --------------------------------------------------------------------------- fast ASCII numbers

_FAST_MIN_VALUES = 20_000  # lists this long use the kernel once it is loaded
# Importing numba and loading the cached kernel costs ~1-3 s once per process; a list
# this long (or MITSUSPRAY_FAST_PARSE=1) is worth it. MITSUSPRAY_FAST_PARSE=0 disables it.
_FAST_LOAD_VALUES = 2_000_000
_MAX_SLOW_TOKENS = 4096
_POW10 = np.array([10.0**k for k in range(23)])  # exact doubles
_fast_kernel = None


def _kernel_py(buf, out, pow10, slow, nslow):  # pragma: no cover - runs compiled by numba
    """Parse separator-delimited decimal numbers from ``buf`` (uint8) into ``out``.

    Separators: bytes <= 32 (whitespace), '(' and ')'. A number is converted here only on
    Clinger's fast path (decimal significand m < 2**53, power of ten |e| <= 22: m and
    10**|e| are exact doubles, so one multiplication/division rounds once, as strtod).
    Other tokens (more digits, large exponents, nan, inf, ...) are recorded in ``slow``
    as (start, end, index) for the caller to convert with float(), their count in
    ``nslow[0]``. Returns the number of values, -1 if ``out`` overflows, -2 if ``slow``
    overflows.
    """
    n = buf.size
    cap = out.size
    scap = slow.shape[0]
    ns = 0
    i = 0
    k = 0
    while i < n:
        c = buf[i]
        if c <= 32 or c == 40 or c == 41:  # whitespace/control, '(' and ')'
            i += 1
            continue
        if k >= cap:
            return -1
        start = i
        neg = c == 45
        if neg or c == 43:
            i += 1
        m = np.int64(0)  # decimal significand (<= 18 digits: no int64 overflow)
        e10 = 0
        nd = 0
        while i < n:
            dd = np.int64(buf[i]) - 48
            if dd < 0 or dd > 9:
                break
            m = m * 10 + dd
            nd += 1
            i += 1
        if i < n and buf[i] == 46:
            i += 1
            while i < n:
                dd = np.int64(buf[i]) - 48
                if dd < 0 or dd > 9:
                    break
                m = m * 10 + dd
                nd += 1
                e10 -= 1
                i += 1
        ok = nd > 0 and nd <= 18
        if ok and i < n and (buf[i] == 101 or buf[i] == 69):
            i += 1
            eneg = False
            if i < n and (buf[i] == 45 or buf[i] == 43):
                eneg = buf[i] == 45
                i += 1
            ev = 0
            got = 0
            while i < n:
                dd = np.int64(buf[i]) - 48
                if dd < 0 or dd > 9:
                    break
                if ev < 100000:
                    ev = ev * 10 + dd
                got += 1
                i += 1
            ok = got > 0
            e10 += -ev if eneg else ev
        if i < n:
            c = buf[i]
            if not (c <= 32 or c == 40 or c == 41):
                ok = False
        v = 0.0
        if ok and m > 9007199254740992:
            ok = False
        if ok:
            if m == 0:
                v = 0.0
            elif e10 >= 0:
                if e10 > 22:
                    ok = False
                else:
                    v = m * pow10[e10]
            else:
                if e10 < -22:
                    ok = False
                else:
                    v = m / pow10[-e10]
        if ok:
            out[k] = -v if neg else v
        else:
            while i < n:
                c = buf[i]
                if c <= 32 or c == 40 or c == 41:
                    break
                i += 1
            if ns >= scap:
                return -2
            slow[ns, 0] = start
            slow[ns, 1] = i
            slow[ns, 2] = k
            ns += 1
            out[k] = 0.0
        k += 1
    nslow[0] = ns
    return k


def get_fast_kernel(load: bool = True):
    """The compiled numba number kernel, or None when disabled (``MITSUSPRAY_FAST_PARSE=0``)
    or not yet loaded and ``load`` is False.

    numba is a required dependency: when it does not import this raises ImportError (naming
    numba and the switch) rather than quietly using the slower parsers.
    """
    global _fast_kernel
    if _fast_kernel is None and os.environ.get("MITSUSPRAY_FAST_PARSE") == "0":
        _fast_kernel = False
    if _fast_kernel is None and load:
        try:
            njit = numba.njit
        except ImportError as exc:
            raise ImportError(
                f"numba, a required dependency of mitsuspray's OpenFOAM reader, cannot be imported "
                f"({exc}); install it (pip install numba), or set MITSUSPRAY_FAST_PARSE=0 to "
                f"parse without it") from exc
        _fast_kernel = njit(cache=True, nogil=True)(_kernel_py)
    return _fast_kernel or None


def parse_numbers(text: bytes, count: int, load: bool = True) -> np.ndarray | None:
    """``count`` numbers from ASCII ``text`` (separators: whitespace and parentheses),
    correctly rounded, or None when the kernel is switched off or the text does not hold
    exactly ``count`` tokens. Tokens off the fast path (e.g. ``nan``, 17-digit values)
    are converted with Python's float(); a token that is not a number gives None."""
    kern = get_fast_kernel(load)
    if kern is None:
        return None
    out = np.empty(count, dtype=np.float64)
    slow = np.zeros((_MAX_SLOW_TOKENS, 3), dtype=np.int64)
    nslow = np.zeros(1, dtype=np.int64)
    got = kern(np.frombuffer(text, dtype=np.uint8), out, _POW10, slow, nslow)
    if got != count:
        return None
    ns = int(nslow[0])
    for s, e, k in slow[:ns].tolist():
        try:
            out[k] = float(text[s:e])
        except ValueError:
            return None
    return out


def parse_ascii_table(text: bytes, ncols: int, path: Path, field: str, nrows: int) -> np.ndarray:
    """Numbers separated by whitespace and parentheses (one record per line) ->
    (nrows, ncols) float64.

    Long lists: the numba kernel (:func:`parse_numbers`), else pyarrow's C++ CSV parser;
    short or irregular lists: ``str.split``. All are correctly rounded.
    """
    arr = None
    if nrows * ncols >= _FAST_MIN_VALUES:
        load = nrows * ncols >= _FAST_LOAD_VALUES or os.environ.get("MITSUSPRAY_FAST_PARSE") == "1"
        flat = parse_numbers(text, nrows * ncols, load=load)
        if flat is not None:
            return flat.reshape(nrows, ncols)
    if b"(" in text or b")" in text:
        text = text.translate(None, b"()")
    if nrows > 64:
        names = [f"c{i}" for i in range(ncols)]
        try:
            tab = pacsv.read_csv(
                pa.py_buffer(text),
                read_options=pacsv.ReadOptions(column_names=names, block_size=1 << 22),
                parse_options=pacsv.ParseOptions(delimiter=" ", ignore_empty_lines=True),
                convert_options=pacsv.ConvertOptions(
                    column_types={c: pa.float64() for c in names}, strings_can_be_null=False),
            )
        except pa.ArrowInvalid:  # irregular spacing, tabs, several records per line ...: split below
            tab = None
        if tab is not None and tab.num_rows == nrows:
            arr = np.empty((nrows, ncols))
            for i in range(ncols):
                col = tab.column(i)
                if col.null_count:
                    arr = None
                    break
                arr[:, i] = col.to_numpy()
    if arr is None:
        tokens = text.split()
        if len(tokens) != nrows * ncols:
            raise SnapshotReadError(
                f"{path}: field {field!r}: expected {nrows} entries of {ncols} number(s) "
                f"({nrows * ncols} numbers), found {len(tokens)} (truncated or corrupt file?)"
            )
        try:
            arr = np.array(tokens, dtype=np.float64).reshape(nrows, ncols)
        except ValueError as exc:
            raise SnapshotReadError(f"{path}: field {field!r}: non-numeric entry ({exc})") from None
    return arr
