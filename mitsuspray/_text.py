"""Numbers in report sentences: percentages and short numbers, "n/a" where undefined."""

from __future__ import annotations

import math

__all__ = ["pct", "num"]


def pct(v, digits: int = 1) -> str:
    """``v`` (a fraction) as a percentage, or ``"n/a"`` when it is not finite."""
    return "n/a" if v is None or not math.isfinite(v) else f"{100 * v:.{digits}f} %"


def num(v, fmt: str = ".3g") -> str:
    """``v`` formatted with ``fmt``, or ``"n/a"`` when it is None or not finite."""
    return "n/a" if v is None or not math.isfinite(v) else format(v, fmt)
