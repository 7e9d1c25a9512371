"""
Extreme parameter values for the property tests over every live parameter of every node.

``any_value()`` draws what a client can send to a parameter service: numbers that are
huge, tiny, zero, negative, NaN and infinite; integers at int64's ends; booleans;
strings YAML reads as numbers (``1e-9``, ``.inf``, ``0x10``) and as text, empty and
long; lists of each kind. Each value is one rclpy can carry (``Parameter(name,
value=v)`` types it), so the same values go through the in-process set path and over
the parameter services.
"""
from __future__ import annotations

import math

from hypothesis import strategies as st

INT64_MIN, INT64_MAX = -(1 << 63), (1 << 63) - 1
SPECIAL_FLOATS = (0.0, -0.0, 1e-300, -1e-300, 5e-324, 1e-9, 1e300, -1e300, 1e308, -1e308,
                  1.7976931348623157e308, math.nan, math.inf, -math.inf, -1.0, 1.0)
YAML_TEXTS = ("1e-9", "1.0e-9", "1e308", "-1", "0", "nan", ".nan", ".inf", "-.inf", "0x10",
              "1_000", "true", "no", "~", "", " ", "{a: 1}", "[1, 2]", "sine", "hold",
              "-35+35j, -35-35j, -25", "-1e-9,-2e-9,-3e-9", "1e308,1e308,1e308",
              "-35, fast", "/etc/hostname", "../../secret.csv", "\x00", "é" * 3)


def floats():
    """Any double, the special ones most often."""
    return st.one_of(st.sampled_from(SPECIAL_FLOATS), st.floats(allow_nan=True,
                                                                 allow_infinity=True))


def integers():
    return st.one_of(st.sampled_from((0, -1, 1, INT64_MIN, INT64_MAX, 1 << 40)),
                     st.integers(INT64_MIN, INT64_MAX))


def texts():
    return st.one_of(st.sampled_from(YAML_TEXTS), st.text(max_size=40),
                     st.just("x" * 100_000))


def any_value():
    """One value of any type a parameter can hold."""
    scalars = st.one_of(floats(), integers(), st.booleans(), texts())
    lists = st.one_of(st.lists(floats(), max_size=6), st.lists(integers(), min_size=1,
                                                                max_size=4),
                      st.lists(st.booleans(), min_size=1, max_size=3),
                      st.lists(texts(), min_size=1, max_size=3))
    return st.one_of(scalars, scalars, scalars, lists)


def live_names(settings_class) -> list[str]:
    from pam_core.settings import specs

    return [spec.name for spec in specs(settings_class) if spec.live]


def edge_value(spec):
    """Values of the parameter's own kind at and around its declared bounds or choices."""
    if spec.choices:
        return st.sampled_from(spec.choices)
    if spec.kind == "bool":
        return st.booleans()
    if spec.kind in ("float", "int"):
        low = -1e6 if spec.low is None else spec.low
        high = 1e6 if spec.high is None else spec.high
        edges = [low, high, math.nextafter(low, -math.inf), math.nextafter(high, math.inf),
                 math.nextafter(low, math.inf), low + 1e-300, low + 1e-9]   # just inside
        if spec.kind == "int":
            return st.one_of(st.integers(int(low), int(high)),
                             st.sampled_from([int(low) - 1, int(high) + 1]))
        return st.one_of(st.floats(low, high), st.sampled_from(edges))
    if spec.kind == "str":
        return st.sampled_from([spec.default, *YAML_TEXTS])
    return any_value()


def changes(settings_class, max_size: int = 3):
    """``{name: value}``: one to ``max_size`` live parameters set at once (atomically)."""
    from pam_core.settings import specs

    def value(spec):   # a quarter any value at all, the rest near the bounds or choices
        anything, near = any_value(), edge_value(spec)
        return st.integers(0, 3).flatmap(lambda i: anything if i == 0 else near)

    per_name = {spec.name: value(spec)
                for spec in specs(settings_class) if spec.live}
    return st.sets(st.sampled_from(sorted(per_name)), min_size=1, max_size=max_size).flatmap(
        lambda names: st.fixed_dictionaries({name: per_name[name] for name in sorted(names)}))


def same(a, b) -> bool:
    """Equality that takes NaN as equal to NaN and tuples as lists."""
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b))
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return a == b
