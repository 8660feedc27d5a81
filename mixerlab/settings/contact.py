"""The contact law's time scales from its settings: the damping ratio that gives a restitution and
the collision time t_c [s] (Config's smallest_collision_time builds the time-step scale on it)."""
from __future__ import annotations

import math


def damping_ratio(restitution: float, damping: str = "dashpot") -> float:
    """Normal damping ratio zeta of a linear spring-dashpot that rebounds with restitution e.

    "dashpot": zeta = -ln e / sqrt(pi^2 + ln^2 e), exact for a dashpot that may pull near the end of
    the contact. MixerLab's force max(k delta - c v_n, 0) never pulls, so the contact ends early and
    rebounds faster than e; "clamped" gives the zeta at which that clamped law rebounds with e
    exactly (clamped_restitution inverted by bisection; Schwager & Poeschel 2007)."""
    if restitution >= 1.0:
        return 0.0
    if damping == "clamped":
        lo, hi = 0.0, 1.0 - 1e-12
        for _ in range(100):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if clamped_restitution(mid) > restitution else (lo, mid)
        return 0.5 * (lo + hi)
    ln_e = math.log(restitution)
    return -ln_e / math.sqrt(math.pi**2 + ln_e**2)


def clamped_restitution(zeta: float) -> float:
    """Restitution of the linear spring-dashpot of damping ratio zeta < 1 whose force is clamped at zero.

    In units of the undamped frequency the overlap is x = exp(-zeta t) sin(w t) / w (w = sqrt(1 -
    zeta^2), unit approach speed); the force x + 2 zeta x' first vanishes at w t* = pi - atan2(2 zeta w,
    1 - 2 zeta^2), and the sphere leaves with the speed it has then, -x'(t*)."""
    w = math.sqrt(1.0 - zeta * zeta)
    t = (math.pi - math.atan2(2.0 * zeta * w, 1.0 - 2.0 * zeta * zeta)) / w
    return -math.exp(-zeta * t) * (math.cos(w * t) - zeta * math.sin(w * t) / w)


def collision_time(k_n: float, restitution: float, m_eff: float) -> float:
    """Duration t_c = pi / sqrt(k/m - (c/2m)^2) [s] of a normal impact, c = 2 zeta sqrt(m k) with the
    "dashpot" zeta (the time-step scale, whichever damping is chosen)."""
    c = 2.0 * damping_ratio(restitution) * math.sqrt(m_eff * k_n)
    return math.pi / math.sqrt(k_n / m_eff - (c / (2.0 * m_eff)) ** 2)

