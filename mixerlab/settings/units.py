"""Unit conversions done in one place."""
import math


def rpm_to_rad_s(rpm: float) -> float:
    """Revolutions per minute to radians per second."""
    return rpm * 2.0 * math.pi / 60.0


def rad_s_to_rpm(omega: float) -> float:
    """Radians per second to revolutions per minute."""
    return omega * 60.0 / (2.0 * math.pi)
