"""Number checks shared by the frozen descriptions (platform, floor, scenario).

Each check takes an error factory, ``error(name, problem) -> Exception``, so that every caller
keeps its own exception type and message shape (``PlatformError("mass_kg", "must be > 0, got
-3.0")``, ``ValueError("key 'limits.x.max_jerk': must be > 0, got 0")``) while the rule itself
is written once.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Callable

ErrorFactory = Callable[[str, str], Exception]
"""``error(name, problem)``: the exception to raise for field or key ``name``."""


def real_number(
    name: str,
    value: object,
    error: ErrorFactory,
    *,
    kind: str = "a number",
    allow_infinite: bool = False,
    show: Callable[[float], str] = repr,
) -> float:
    """``value`` as a float: a real number (not a bool), not NaN, finite unless
    ``allow_infinite``; ``kind`` names what was expected, ``show`` formats a bad float."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise error(name, f"must be {kind}, got {value!r}")
    number = float(value)
    if math.isnan(number) or (not allow_infinite and math.isinf(number)):
        raise error(name, f"must be finite, got {show(number)}")
    return number


def positive_number(
    name: str,
    value: object,
    error: ErrorFactory,
    *,
    kind: str = "a number",
    show: Callable[[float], str] = repr,
) -> float:
    """A finite real number > 0 (:func:`real_number`)."""
    number = real_number(name, value, error, kind=kind, show=show)
    if number <= 0.0:
        raise error(name, f"must be > 0, got {show(number)}")
    return number


def non_negative_number(
    name: str,
    value: object,
    error: ErrorFactory,
    *,
    kind: str = "a number",
    show: Callable[[float], str] = repr,
) -> float:
    """A finite real number >= 0 (:func:`real_number`)."""
    number = real_number(name, value, error, kind=kind, show=show)
    if number < 0.0:
        raise error(name, f"must be >= 0, got {show(number)}")
    return number
