"""Unit conversion at the edges: scenario files may say psi, cm, g, deg; inside it is SI.

A value in a scenario is either a plain number (already SI) or a string
``"<number> <unit>"`` such as ``"1.2 psi"``, ``"83 mm"``, ``"0.4 pi rad"``.
The conversion happens once, when the scenario is loaded.
"""
from __future__ import annotations

import math
import re


from fmus.common.vartable import PSI

# factor to the SI unit named second
TO_SI = {
    "psi": (PSI, "Pa"), "Pa": (1.0, "Pa"), "kPa": (1e3, "Pa"), "bar": (1e5, "Pa"), "mbar": (1e2, "Pa"),
    "m": (1.0, "m"), "cm": (1e-2, "m"), "mm": (1e-3, "m"),
    "kg": (1.0, "kg"), "g": (1e-3, "kg"),
    "s": (1.0, "s"), "ms": (1e-3, "s"),
    "Hz": (1.0, "Hz"),
    "rad": (1.0, "rad"), "deg": (math.pi / 180.0, "rad"), "pi rad": (math.pi, "rad"),
    "N": (1.0, "N"), "N/m": (1.0, "N/m"), "N.s/m": (1.0, "N.s/m"),
    "m/s": (1.0, "m/s"), "cm/s": (1e-2, "m/s"),
    "1": (1.0, "1"),
}

_VALUE = re.compile(r"^\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*(.*?)\s*$")


def to_si(value, expected_unit: str | None = None):
    """Return (SI value, SI unit or None). Raises ValueError with the accepted units."""
    if isinstance(value, bool) or isinstance(value, (int, float)):
        return value, None
    if not isinstance(value, str):
        raise ValueError(f"expected a number or a string like '1.2 psi', got {value!r}")
    m = _VALUE.match(value)
    if not m:
        raise ValueError(f"{value!r} is not '<number> <unit>'")
    number, unit = float(m.group(1)), m.group(2)
    if not unit:
        return number, None
    if unit not in TO_SI:
        import difflib

        close = difflib.get_close_matches(unit, list(TO_SI), n=3, cutoff=0.6)
        hint = f" (did you mean {', '.join(repr(c) for c in close)}?)" if close else ""
        raise ValueError(f"unknown unit {unit!r} in {value!r}{hint}; known units: {', '.join(TO_SI)}")
    factor, si = TO_SI[unit]
    if expected_unit is not None and si != expected_unit:
        raise ValueError(f"{value!r} is in {si}, but the variable is in {expected_unit}")
    return number * factor, si
