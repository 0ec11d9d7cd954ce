"""Argument checks for the configurable classes: each raises one ``ValueError`` naming the key.

Every message reads ``<name> must be <expected>, got <value>``, so a
configuration error points at the key that holds the bad value. ``bool`` is
never accepted as a number (``True`` is an ``int`` in Python, never a size).
"""

from __future__ import annotations

import math
from collections.abc import Collection
from typing import Any

import numpy as np


def is_int(value: Any) -> bool:
    """``value`` is a Python or numpy integer, not a bool."""
    return isinstance(value, (int, np.integer)) and not isinstance(value, bool)


def is_real(value: Any) -> bool:
    """``value`` is a Python or numpy real number (NaN and inf included), not a bool."""
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool)


def short_repr(value: Any, limit: int = 40) -> str:
    """``repr(value)``, cut to ``limit`` characters (a bad value in a file may be huge)."""
    text = repr(value)
    return text if len(text) <= limit else text[:limit - 3] + "..."


def check(name: str, ok: bool, expected: str, value: Any) -> None:
    """Raise ``ValueError('<name> must be <expected>, got <value>')`` unless ``ok``."""
    if not ok:
        raise ValueError(f"{name} must be {expected}, got {value!r}")


def check_int(name: str, value: Any, minimum: int, *, none_ok: bool = False) -> int | None:
    """``value`` as an int, if it is an integer ``>= minimum`` (or None where ``none_ok``)."""
    if none_ok and value is None:
        return None
    check(name, is_int(value) and value >= minimum,
          f"an integer >= {minimum}" + (" or None" if none_ok else ""), value)
    return int(value)


def check_positive(name: str, value: Any, *, allow_zero: bool = False) -> float:
    """``value`` as a float, if it is a finite number ``> 0`` (or ``>= 0``)."""
    ok = is_real(value) and math.isfinite(value) and (value >= 0 if allow_zero else value > 0)
    check(name, ok, "a finite number >= 0" if allow_zero else "a finite number > 0", value)
    return float(value)


def check_finite(name: str, value: Any, *, none_ok: bool = False) -> float | None:
    """``value`` as a float, if it is a finite number (or None where ``none_ok``)."""
    if none_ok and value is None:
        return None
    check(name, is_real(value) and math.isfinite(value),
          "a finite number" + (" or None" if none_ok else ""), value)
    return float(value)


def check_in_range(name: str, value: Any, low: float, high: float, *, low_open: bool = False,
                   high_open: bool = False, none_ok: bool = False) -> float | None:
    """``value`` as a float, if it is a number in the interval from ``low`` to ``high`` (or None where ``none_ok``)."""
    if none_ok and value is None:
        return None
    ok = is_real(value) and (low < value if low_open else low <= value) and (
        value < high if high_open else value <= high)
    interval = f"{'(' if low_open else '['}{low:g}, {high:g}{')' if high_open else ']'}"
    check(name, ok, f"a number in {interval}" + (" or None" if none_ok else ""), value)
    return float(value)


def check_probability(name: str, value: Any) -> float:
    """``value`` as a float, if it is a number in ``[0, 1]``."""
    return check_in_range(name, value, 0.0, 1.0)


def check_choice(name: str, value: Any, choices: Collection[str]) -> str:
    """``value``, if it is one of ``choices``."""
    check(name, isinstance(value, str) and value in choices, f"one of {', '.join(choices)}", value)
    return value


def check_instance(name: str, value: Any, cls: type | tuple[type, ...], expected: str) -> None:
    """``value`` is an instance of ``cls`` (the message names the type it got, not its value)."""
    if not isinstance(value, cls):
        raise ValueError(f"{name} must be {expected}, got {type(value).__name__}")


def check_rng(value: Any) -> np.random.Generator:
    """``value`` (the argument ``rng``), if it is a ``numpy.random.Generator``."""
    check_instance("rng", value, np.random.Generator, "a numpy.random.Generator")
    return value


def check_bool(name: str, value: Any) -> bool:
    """``value``, if it is a bool."""
    check(name, isinstance(value, (bool, np.bool_)), "a bool", value)
    return bool(value)
