"""
Printed precision: whether a computed number rounds to what the thesis printed.

A printed number carries its own precision: ``0.4038`` means "some value within
half a unit of the fourth decimal", ``11000`` (no decimal point) means two
significant figures, ``-3e-5`` one significant figure at 1e-5. A computed value
matches when it lies within half a unit in the last printed place, bounds
included, so ties round either way.
"""
from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np

# Relative slack on the half-unit bound, for binary floating-point only.
_FLOAT_SLACK = 1e-14


def last_place(printed: str) -> float:
    """
    Return the unit in the last significant place of a printed number.

    Parameters
    ----------
    printed : str
        A number as printed, e.g. ``"0.4038"``, ``"11000"``, ``"-3e-5"``.

    Returns
    -------
    float
        ``1e-4`` for ``"0.4038"``, ``1000`` for ``"11000"``, ``1e-5`` for ``"-3e-5"``.
        Integers without a decimal point count trailing zeros as not significant;
        a printed ``"0"`` has unit 1.

    Raises
    ------
    ValueError
        If ``printed`` is not a number.

    """
    text = printed.strip().lower()
    float(text)  # raises ValueError with the offending text
    mantissa, _, exponent = text.partition("e")
    exponent_value = int(exponent) if exponent else 0
    mantissa = mantissa.lstrip("+-")
    if "." in mantissa:
        decimals = len(mantissa.split(".", 1)[1])
        return 10.0 ** (exponent_value - decimals)
    digits = mantissa.lstrip("0")
    if not digits:
        return 10.0 ** exponent_value
    trailing_zeros = len(digits) - len(digits.rstrip("0"))
    return 10.0 ** (exponent_value + trailing_zeros)


def matches_printed(printed: str, computed: float, extra_tolerance: float = 0.0) -> bool:
    """
    Tell whether ``computed`` rounds to ``printed`` at the printed precision.

    Parameters
    ----------
    printed : str
        The thesis's number as printed.
    computed : float
        Our value.
    extra_tolerance : float, optional
        Added to the half-unit bound, for values computed from other rounded
        printed numbers (see ``propagated_tolerance``).

    """
    if not math.isfinite(computed):
        return False
    value = float(printed)
    bound = 0.5 * last_place(printed) + extra_tolerance
    return abs(computed - value) <= bound * (1.0 + _FLOAT_SLACK) + _FLOAT_SLACK * abs(value)


def matches_truncated(printed: str, computed: float) -> bool:
    """
    Tell whether cutting ``computed`` after the printed last place gives ``printed``.

    For numbers the thesis truncated instead of rounding (its a31 = 0.706 for
    0.70652): ``|printed| <= |computed| < |printed| + unit``, same sign.
    """
    if not math.isfinite(computed):
        return False
    value = float(printed)
    unit = last_place(printed)
    slack = _FLOAT_SLACK * max(abs(value), unit)
    if value != 0.0 and math.copysign(1.0, value) != math.copysign(1.0, computed):
        return False
    return abs(value) - slack <= abs(computed) < abs(value) + unit - slack


def propagated_tolerance(function: Callable[..., float], inputs: Sequence[float],
                         half_units: Sequence[float]) -> float:
    """
    First-order bound on how much rounding of the inputs moves ``function``.

    Parameters
    ----------
    function : callable
        ``function(*inputs) -> float``.
    inputs : sequence of float
        The printed input values.
    half_units : sequence of float
        Half a unit in the last printed place of each input.

    Returns
    -------
    float
        ``sum |df/dx_i| * half_units[i]`` with central differences.

    """
    inputs = np.asarray(inputs, dtype=float)
    total = 0.0
    for index, half_unit in enumerate(half_units):
        if half_unit == 0.0:
            continue
        step = np.zeros_like(inputs)
        step[index] = half_unit
        slope = (function(*(inputs + step)) - function(*(inputs - step))) / (2.0 * half_unit)
        total += abs(slope) * half_unit
    return float(total)
