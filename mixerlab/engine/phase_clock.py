"""The per-phase profile's clock (Simulator.step with timings): synchronised wall time [s] per phase."""
import time

import taichi as ti


class PhaseClock:
    """Adds synchronised wall time per phase into a dict; does nothing without one."""

    def __init__(self, timings: dict | None):
        self.timings = timings
        self.last = time.perf_counter()

    def lap(self, phase: str) -> None:
        if self.timings is None:
            return
        ti.sync()
        now = time.perf_counter()
        self.timings[phase] = self.timings.get(phase, 0.0) + now - self.last
        self.last = now
