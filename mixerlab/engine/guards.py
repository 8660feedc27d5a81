"""Checks that need more than one step to judge: the energy budget."""
from __future__ import annotations

from mixerlab.engine.simulator import SimulationError, Simulator


class EnergyBudget:
    """Flags a run that gains mechanical energy without input.

    Mechanical energy E = kinetic + gravitational. Between `reset()` and `check()`, contacts can only
    dissipate, so E may rise by at most the work W the impeller did on the particles. `check()`
    raises SimulationError when E - E0 - W exceeds `tolerance` times (|KE0| + |KE| + |W|), plus a
    floor of 1e-9 J for beds at rest (energy held in the springs is not counted; it is small).
    """

    def __init__(self, sim: Simulator, tolerance: float = 0.05):
        self.sim = sim
        self.tolerance = tolerance
        self.reset()

    def reset(self) -> None:
        d = self.sim.diagnostics()
        self.e0 = d["kinetic_energy"] + d["potential_energy"]
        self.ke0 = d["kinetic_energy"]
        self.w0 = d["impeller_work"]

    def excess(self) -> tuple[float, float]:
        """(energy gained beyond the impeller's work [J], the allowance [J])."""
        d = self.sim.diagnostics()
        work = d["impeller_work"] - self.w0
        gain = d["kinetic_energy"] + d["potential_energy"] - self.e0 - work
        allowance = self.tolerance * (abs(self.ke0) + d["kinetic_energy"] + abs(work)) + 1e-9
        return gain, allowance

    def check(self) -> None:
        gain, allowance = self.excess()
        if gain > allowance:
            raise SimulationError(
                f"energy guard: mechanical energy rose {gain:.3g} J more than the impeller put in "
                f"(allowed {allowance:.3g} J) by t={self.sim.t:.6g} s; the integration is unstable: "
                f"try a smaller numerics.dt_fraction (now dt = t_c/{self.sim.t_c / self.sim.dt:.1f})")

