"""The paper's protocol (Sinnott & Cleary 2003, "Filling the Mixer") as stages of whole time steps.

    fill      the shell is filled with loose, non-overlapping spheres (Scene.from_config)
    settle    impeller at rest for protocol.settle_s [s]
    spinup    impeller at impeller.rpm for protocol.spinup_revolutions, after a linear ramp from
              rest over protocol.spinup_ramp_s [s] (0: an impulsive start)
    recolour  labels fixed by position at that instant (protocol.colouring)
    run       impeller at impeller.rpm for protocol.run_s [s]

`Schedule` cuts the stages into steps and places frames and checkpoints: the one place that knows
where each stage begins and ends (pure Python; `Protocol` in driver.py steps a simulator through it).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from mixerlab.settings.config import Config

STAGES = ("fill", "settle", "spinup", "recolour", "run")
FILL, SETTLE, SPINUP, RECOLOUR, RUN = range(len(STAGES))
OBSERVABLES = ("kinetic_energy_J", "max_overlap", "contacts", "stage", "bed_depth_m", "solids_fraction",
               "impeller_torque_Nm", "impeller_power_W")


def turns(config: Config) -> bool:
    """Whether the impeller of config turns (spin-up and its ramp happen only then)."""
    return config.impeller.type != "none" and config.impeller.rpm != 0


def spinup_duration_s(config: Config) -> float:
    """Spin-up time [s]: protocol.spinup_revolutions at impeller.rpm after a linear ramp from rest
    over protocol.spinup_ramp_s, which turns the impeller half as far as full speed would, so
    spin-up lasts spinup_ramp_s / 2 longer. 0 when the impeller does not turn."""
    pro = config.protocol
    return pro.spinup_revolutions * 60.0 / abs(config.impeller.rpm) + 0.5 * pro.spinup_ramp_s if turns(config) else 0.0


def duration_s(config: Config) -> float:
    """The whole protocol [s]: settle, spin-up, run."""
    return config.protocol.settle_s + spinup_duration_s(config) + config.protocol.run_s


def reached_end(config: Config, last_step: int, last_t: float) -> bool:
    """Whether a run of config whose last frame is at step last_step, time last_t [s], reached the
    end of its Schedule (its dt is last_t / last_step)."""
    return last_step > 0 and last_step >= Schedule.from_config(config, last_t / last_step).run_end


@dataclass(frozen=True)
class Schedule:
    """Stage boundaries and output events, in steps of dt [s] from the start of the run.

    Steps 1..settle_end settle (impeller at rest), settle_end+1..spinup_end spin up (the first
    ramp_steps of them at a rising speed), the labels are set at spinup_end, and the run lasts to
    run_end. Frames are written at step 0, every
    frame_every steps and at each stage boundary; checkpoints every checkpoint_every steps (a
    multiple of frame_every, so each follows a frame) and at run_end.
    """

    dt: float
    settle_end: int
    spinup_end: int
    run_end: int
    frame_every: int
    checkpoint_every: int
    ramp_steps: int = 0

    @classmethod
    def from_config(cls, config: Config, dt: float) -> "Schedule":
        """Stages of `config` in steps of dt [s]. Spin-up is skipped when the impeller does not turn."""
        pro, out = config.protocol, config.output
        turning = turns(config)
        settle = round(pro.settle_s / dt)
        spinup = settle + round(spinup_duration_s(config) / dt)
        frame_every = max(1, round(out.frame_interval_s / dt))
        return cls(dt=dt, settle_end=settle, spinup_end=spinup, run_end=spinup + round(pro.run_s / dt),
                   frame_every=frame_every,
                   checkpoint_every=frame_every * max(1, round(out.checkpoint_interval_s / (frame_every * dt))),
                   ramp_steps=round(pro.spinup_ramp_s / dt) if turning else 0)

    def speed_fraction(self, step: int) -> float:
        """Impeller speed during `step` (from step - 1 to step) as a fraction of impeller.rpm:
        0 while settling, rising linearly over the ramp's steps, then 1."""
        if step <= self.settle_end:
            return 0.0
        return min(1.0, (step - self.settle_end) / self.ramp_steps) if self.ramp_steps else 1.0

    def stage(self, step: int) -> int:
        """Index into STAGES of the stage that step lies in (step 0 is the fill)."""
        if step == self.spinup_end:
            return RECOLOUR
        if step == 0:
            return FILL
        if step <= self.settle_end:
            return SETTLE
        return SPINUP if step < self.spinup_end else RUN

    def _boundaries(self) -> tuple[int, int, int]:
        return self.settle_end, self.spinup_end, self.run_end

    def is_frame(self, step: int) -> bool:
        return step % self.frame_every == 0 or step in self._boundaries()

    def is_checkpoint(self, step: int) -> bool:
        return step > 0 and (step % self.checkpoint_every == 0 or step == self.run_end)

    def next_event(self, step: int) -> int:
        """The first step after `step` with a frame, a checkpoint or a stage boundary (at most run_end)."""
        candidates = [(step // every + 1) * every for every in (self.frame_every, self.checkpoint_every)]
        candidates += [b for b in self._boundaries() if b > step]
        return min(min(candidates), self.run_end)


def motor_ramp(current_rpm: float, target_rpm: float, rpm_per_s: float, elapsed_s: float) -> float:
    """The impeller speed [rpm] after elapsed_s [s] of a motor that follows target_rpm at most
    rpm_per_s fast (a linear ramp, as the protocol's spin-up; rpm_per_s <= 0: at once)."""
    most = rpm_per_s * elapsed_s
    if most <= 0 or abs(target_rpm - current_rpm) <= most:
        return target_rpm
    return current_rpm + math.copysign(most, target_rpm - current_rpm)
