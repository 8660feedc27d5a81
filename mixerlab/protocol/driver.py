"""Protocol: steps a simulator through the stages of its Schedule, recolours at the end of spin-up,
and measures the per-frame observables. Needs only the simulator object it is given (no Taichi import)."""
from __future__ import annotations

from typing import TYPE_CHECKING

from mixerlab.analysis.bed import measure_bed
from mixerlab.analysis.labels import colour_labels
from mixerlab.model.frame import Frame
from mixerlab.protocol.schedule import Schedule
from mixerlab.settings.config import Config

if TYPE_CHECKING:
    from mixerlab.engine.simulator import Simulator


class Protocol:
    """Steps a Simulator built from `config` through the stages of its Schedule.

    The impeller is held at rest while settling and turns at impeller.rpm afterwards; at the end
    of spin-up the particles are recoloured. Call `begin()` once on a fresh run (step 0), then
    `advance()` until `done`; a run restored with Simulator.load_state just goes on advancing.
    """

    def __init__(self, config: Config, sim: Simulator):
        self.config = config
        self.sim = sim
        self.schedule = Schedule.from_config(config, sim.dt)

    @property
    def done(self) -> bool:
        return self.sim.steps >= self.schedule.run_end

    @property
    def stage(self) -> int:
        """Index into STAGES of the current step."""
        return self.schedule.stage(self.sim.steps)

    def begin(self) -> None:
        """Prepare step 0: the impeller's controls, and the labels if there is neither settling nor spin-up."""
        self._set_controls()
        if self.schedule.spinup_end == 0:
            self.recolour()

    def _set_controls(self) -> None:
        """The impeller's speed for the next step: at rest until the end of settling, then ramped up to impeller.rpm."""
        imp = self.config.impeller
        self.sim.control.direction = imp.direction
        self.sim.set_rpm(imp.rpm * self.schedule.speed_fraction(self.sim.steps + 1))

    def advance(self, max_steps: int) -> int:
        """Step until the next event or for max_steps, whichever comes first; return the step reached.
        During the ramp the speed is set before every step."""
        sim, sch = self.sim, self.schedule
        start = sim.steps
        target = min(sch.next_event(start), start + max(1, max_steps))
        while sim.steps < target:
            self._set_controls()
            ramping = sch.settle_end < sim.steps + 1 < sch.settle_end + sch.ramp_steps
            sim.step(1 if ramping else target - sim.steps)
        if target == sch.spinup_end:
            self.recolour()
        return target

    def recolour(self) -> None:
        """Fix the labels by position now (protocol.colouring)."""
        frame = self.sim.frame()
        depth = measure_bed(frame.x, frame.radius, self.config.shell.radius_m).depth_m
        self.sim.set_labels(colour_labels(self.config.protocol.colouring, frame.x, self.config.shell.radius_m,
                                          depth, frame.impeller_angle))

    def observables(self, frame: Frame) -> dict[str, float]:
        """The per-frame observables (OBSERVABLES) of the current state, which `frame` shows.

        max_overlap is the largest since the previous frame (Simulator.take_max_overlap);
        impeller_torque_Nm [N m] and impeller_power_W [W] are means over the interval since the
        previous frame (Simulator.take_impeller_means): the torque about +z the motor supplies
        against the particles, positive when they resist an impeller turning at +rpm; 0 at step 0
        and without an impeller."""
        diag = self.sim.diagnostics()
        torque, power = self.sim.take_impeller_means()
        bed = measure_bed(frame.x, frame.radius, self.config.shell.radius_m)
        return {"kinetic_energy_J": diag["kinetic_energy"], "max_overlap": self.sim.take_max_overlap(),
                "contacts": float(diag["contacts"]), "stage": float(self.schedule.stage(frame.step)),
                "bed_depth_m": bed.depth_m, "solids_fraction": bed.solids_fraction,
                "impeller_torque_Nm": torque, "impeller_power_W": power}
