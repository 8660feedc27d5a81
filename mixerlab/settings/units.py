"""Unit conversions done in one place, and the one way a name carries its unit: as a suffix of the
unit's symbols, where symbols that multiply run together and a `_` comes before each one that divides.
So `radius_m` [m], `impeller_torque_Nm` [N m], `stiffness_n_N_m` [N/m], `max_speed_m_s` [m/s],
`gravity_m_s2` [m/s^2], `density_kg_m3` [kg/m^3], `omega_core_rad_s` [rad/s]; a count per unit says
`_per_` (`ramp_rpm_per_s`, `particle_steps_per_s`). Config keys, run-file observables and summary
keys all follow it."""
import math


def rpm_to_rad_s(rpm: float) -> float:
    """Revolutions per minute to radians per second."""
    return rpm * 2.0 * math.pi / 60.0


def rad_s_to_rpm(omega: float) -> float:
    """Radians per second to revolutions per minute."""
    return omega * 60.0 / (2.0 * math.pi)
