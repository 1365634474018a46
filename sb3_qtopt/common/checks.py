"""Input checks shared by the package: each raises a ``ValueError`` that names the bad argument and value.

``bool`` is rejected where a number is expected: it is an ``int`` subclass, but ``batch_size=True`` is
surely a mistake.
"""

from __future__ import annotations

import difflib
from typing import Any

import numpy as np


def check_int(name: str, value: Any, minimum: int) -> int:
    """``value`` as an ``int`` if it is an integer >= ``minimum``, else a ``ValueError`` naming ``name``."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        kind = {0: "a non-negative integer", 1: "a positive integer"}.get(minimum, f"an integer >= {minimum}")
        raise ValueError(f"{name} must be {kind}, got {value!r}")
    return int(value)


def check_fraction(name: str, value: Any) -> float:
    """``value`` as a ``float`` if it is a number in [0, 1], else a ``ValueError`` naming ``name``."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)) or not 0.0 <= value <= 1.0:
        raise ValueError(f"{name} must be a number in [0, 1], got {value!r}")
    return float(value)


def check_learning_rate(value: Any) -> None:
    """
    A ``ValueError`` naming ``learning_rate`` unless it is a finite number >= 0 or a schedule (a callable).

    0 is allowed: the RL Zoo's ``enjoy`` and ``record_video`` load models with ``learning_rate=0.0``.
    """
    if callable(value):
        return
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)) or not 0.0 <= value < np.inf:
        raise ValueError(f"learning_rate must be a number >= 0 or a schedule (a function of the progress), got {value!r}")


def unknown_names(names: Any, valid: list[str]) -> list[str]:
    """The ``names`` not in ``valid``, each quoted with the closest valid name: ``'epsilonn' (did you mean 'epsilon'?)``."""
    described = []
    for name in names:
        if name in valid:
            continue
        close = difflib.get_close_matches(name, valid, n=1) if isinstance(name, str) else []
        described.append(f"{name!r} (did you mean {close[0]!r}?)" if close else repr(name))
    return described


def check_name(kind: str, value: Any, valid: list[str]) -> None:
    """A ``ValueError`` listing the ``valid`` names (and the closest one) unless ``value`` is one of them."""
    if value in valid:
        return
    # case-insensitive: "CNNPolicy" -> "CnnPolicy"
    lowered = {name.lower(): name for name in valid}
    close = difflib.get_close_matches(value.lower(), list(lowered), n=1) if isinstance(value, str) else []
    hint = f" (did you mean {lowered[close[0]]!r}?)" if close else ""
    raise ValueError(f"{kind} {value!r} unknown{hint}; valid names: {valid}")
