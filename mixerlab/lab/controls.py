"""The rules for every value a lab client may send, checked on the server before anything is asked.

Each `check_*` returns the value as the Controller uses it, or raises ControlError with one line
naming the control, the value and what is allowed. A browser's own limits (a slider's max, a
dropdown's options) are not trusted: a crafted message can send anything, and these are the rules.
The rpm limit is the preset key's (settings.config.max_rpm) at the scene's current time step.
"""
from __future__ import annotations

import math
from numbers import Real

from mixerlab.settings.config import COLOURINGS, Config, max_rpm, rpm_limit_text, smallest_collision_time

RPM_RANGE = (0.0, 300.0)          # the speed slider [rev/min]
QUALITY_RANGE = (0.01, 0.125)     # dt / t_c: finer than 1/100 is too slow to watch, 1/8 is the stability limit
MAX_COUNT = 200_000               # particles a rebuild may ask for (0 = the preset's bed depth)


class ControlError(ValueError):
    """A client value that the lab refuses (one line: the control, the value, what is allowed)."""


def is_number(value) -> bool:
    """A finite real number, and not a bool (JSON's true would be 1)."""
    return not isinstance(value, bool) and isinstance(value, Real) and math.isfinite(float(value))


def check_range(control: str, value, lo: float, hi: float, unit: str = "") -> float:
    """A finite number in lo..hi, as a float; else ControlError naming the control and the range."""
    if not is_number(value):
        raise ControlError(f"{control} = {value!r}: must be a finite number, in {lo:g}..{hi:g}{unit}")
    if not lo <= float(value) <= hi:
        raise ControlError(f"{control} = {value!r}: must be in {lo:g}..{hi:g}{unit}")
    return float(value)


def _tip_limit(control: str, value, config: Config, rpm: float, dt_fraction: float) -> None:
    """ControlError when rpm at dt = dt_fraction t_c moves the tip past settings.config.max_rpm's limit."""
    reach, d_min = config.shell.radius_m, config.particles.diameter_min_m
    dt = dt_fraction * smallest_collision_time(config)
    if abs(rpm) > max_rpm(reach, d_min, dt):
        at = "" if control == "rpm" else f"at {rpm:g} rpm "
        raise ControlError(f"{control} = {value!r}: {at}{rpm_limit_text(rpm, reach, d_min, dt)}")


def check_rpm(value, config: Config, dt_fraction: float) -> float:
    """Impeller speed [rev/min] in RPM_RANGE, and at most the tip-speed limit at dt = dt_fraction t_c."""
    rpm = check_range("rpm", value, *RPM_RANGE)
    _tip_limit("rpm", value, config, rpm, dt_fraction)
    return rpm


def check_quality(value, config: Config, rpm: float) -> float:
    """Time step as a fraction of t_c, in QUALITY_RANGE, and not so coarse that rpm passes the tip limit."""
    fraction = check_range("dt/t_c", value, *QUALITY_RANGE)
    _tip_limit("dt/t_c", value, config, rpm, fraction)
    return fraction


def check_count(value) -> int:
    """A rebuild's particle count: a whole number in 0..MAX_COUNT (0 = from the preset's bed depth)."""
    allowed = f"a whole number in 0..{MAX_COUNT} (0 = the preset's bed depth)"
    if not is_number(value) or float(value) != int(value) or not 0 <= int(value) <= MAX_COUNT:
        raise ControlError(f"particles = {value!r}: must be {allowed}")
    return int(value)


def check_choice(control: str, value, allowed) -> str:
    """One of `allowed` (names, compared as strings only: nothing else is looked up)."""
    allowed = tuple(allowed)
    if not isinstance(value, str) or value not in allowed:
        shown = repr(value) if len(repr(value)) <= 80 else f"{repr(value)[:77]}..."
        raise ControlError(f"{control} = {shown}: allowed {', '.join(allowed)}")
    return value


def check_colouring(value) -> str:
    return check_choice("colouring", value, COLOURINGS)
