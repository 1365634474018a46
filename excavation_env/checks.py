"""Input checks shared by the package: each raises a ``ValueError`` naming the bad argument and value.

Booleans are rejected where numbers are expected: ``float(True) == 1.0`` would pass silently (#12).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np


def check_range(name: str, value: Any, low: float, high: float, include_low: bool = True, include_high: bool = True) -> float:
    """``float(value)`` if it is a finite number in the interval, else a ValueError naming ``name``."""
    if isinstance(value, (bool, np.bool_)):  # float(True) == 1.0 would pass silently (#12)
        raise ValueError(f"`{name}` must be a number, got the bool {value!r}")
    if isinstance(value, (str, bytes)):  # float("1") == 1.0 would pass silently too
        raise ValueError(f"`{name}` must be a number, got the string {value!r}")
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"`{name}` must be a number, got {value!r}") from None
    above = number >= low if include_low else number > low
    below = number <= high if include_high else number < high
    if not (math.isfinite(number) and above and below):
        interval = f"{'[' if include_low else '('}{low:g}, {high:g}{']' if include_high else ')'}"
        raise ValueError(f"`{name}` must be in {interval}, got {value!r}")
    return number


def check_int(name: str, value: Any, lowest: int) -> int:
    """``int(value)`` if it is an integer (not a bool) >= ``lowest``, else a ValueError naming ``name``."""
    if not isinstance(value, (int, np.integer)) or isinstance(value, (bool, np.bool_)):
        raise ValueError(f"`{name}` must be an int, got {value!r}")
    if value < lowest:
        raise ValueError(f"`{name}` must be >= {lowest}, got {value!r}")
    return int(value)
