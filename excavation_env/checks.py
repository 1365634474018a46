"""Input checks shared by the package: each raises a ``ValueError`` naming the bad argument and value.

Booleans are rejected where numbers are expected: ``float(True) == 1.0`` would pass silently (#12).
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Iterable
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


def check_number(name: str, value: Any) -> float:
    """``float(value)`` if it is a finite real number (not a bool, a string or bytes), else a ValueError."""
    return check_range(name, value, -math.inf, math.inf)


def check_pair(name: str, value: Any) -> tuple[float, float]:
    """A ``(low, high)`` pair of numbers with ``low <= high``, else a ValueError naming ``name``.

    A string or bytes is never a pair: ``low, high = "12"`` would unpack it character by character (#23).
    """
    if not isinstance(value, (tuple, list, np.ndarray)) or len(value) != 2:
        raise ValueError(f"`{name}` must be a (low, high) pair of numbers, got {value!r}")
    low, high = (check_number(f"{name} {end}", v) for end, v in zip(("low", "high"), value, strict=True))
    if not high >= low:
        raise ValueError(f"`{name}` must satisfy low <= high, got {value!r}")
    return low, high


def check_names(what: str, given: Iterable[Any], valid: Iterable[str]) -> None:
    """Raise a ValueError if ``given`` holds names that are not in ``valid``, naming each with a
    did-you-mean suggestion (``difflib``, as the CAT keywords of ``sb3_qtopt`` do) and listing the valid ones.

    :param what: what the names are, e.g. ``"argument(s) of Excavation-v0"``.
    :param given: the names passed.
    :param valid: the accepted names.
    """
    valid = list(valid)
    unknown = [name for name in given if name not in valid]
    if not unknown:
        return
    names = []
    for name in unknown:
        close = difflib.get_close_matches(name, valid, n=1) if isinstance(name, str) else []
        names.append(f"{name!r} (did you mean {close[0]!r}?)" if close else repr(name))
    raise ValueError(f"Unknown {what}: {', '.join(names)}; valid names: {sorted(valid)}")
