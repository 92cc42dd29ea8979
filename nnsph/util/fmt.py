"""The one number formatter of tables, reports and progress lines."""

from __future__ import annotations

import math
from typing import Any

import numpy as np


def fmt_value(v: Any, digits: int = 3, sci: bool = False) -> str:
    """`v` for a table cell: "-" for None or NaN; floats to `digits` significant digits (``sci``:
    always in exponent form); ints and bools as they are; strings cut at 40 characters; lists
    as [a, b], dicts as k=v, k=v."""
    if v is None or (isinstance(v, (float, np.floating)) and math.isnan(v)):
        return "-"
    if isinstance(v, (bool, np.bool_)):
        return str(bool(v))
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        return f"{float(v):.{digits - 1}e}" if sci else f"{float(v):.{digits}g}"
    if isinstance(v, str):
        return v if len(v) <= 40 else v[:37] + "..."
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(fmt_value(x, digits, sci) for x in v) + "]"
    if isinstance(v, dict):
        return ", ".join(f"{k}={fmt_value(x, digits, sci)}" for k, x in v.items())
    return str(v)
