"""Range checks of the stages' parameters: a wrong value in a configuration is a
:class:`~pipeline.errors.ConfigError` naming ``section.field`` when the parameters are made,
not a silent change of behaviour (a NaN threshold that disables a check) or an error deep
in a stage.

>>> check("frames", "fallback_below_deg", float("nan"), low=0.0, high=90.0)
Traceback (most recent call last):
...
pipeline.errors.ConfigError: config frames.fallback_below_deg: must be a number in [0, 90), got nan
"""

from __future__ import annotations

import math
from typing import Any

from pipeline.errors import ConfigError

__all__ = ["check"]


def check(section: str, name: str, value: Any, *, low: float, high: float = math.inf,
          integer: bool = False, low_open: bool = False, high_closed: bool = False,
          optional: bool = False) -> None:
    """Raise :class:`ConfigError` unless ``value`` is a finite number in [low, high) (``(low,``
    with ``low_open``, ``high]`` with ``high_closed``), an integer with ``integer``, or None
    with ``optional``."""
    if optional and value is None:
        return
    kind = "an integer" if integer else "a number"
    ok = (not isinstance(value, bool) and isinstance(value, int if integer else int | float)
          and math.isfinite(value) and (value > low if low_open else value >= low)
          and (value <= high if high_closed else value < high))
    if not ok:
        lo = f"({low:g}" if low_open else f"[{low:g}"
        hi = "inf)" if math.isinf(high) else f"{high:g}{']' if high_closed else ')'}"
        raise ConfigError(f"{section}.{name}", f"must be {kind} in {lo}, {hi}{' or null' if optional else ''}, "
                          f"got {value!r}")
