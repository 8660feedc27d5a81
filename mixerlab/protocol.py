"""The paper's protocol (Sinnott & Cleary 2003, "Filling the Mixer") as stages of whole time steps.

    fill      the shell is filled with loose, non-overlapping spheres (Scene.from_config)
    settle    impeller at rest for protocol.settle_s [s]
    spinup    impeller at impeller.rpm for protocol.spinup_revolutions, after a linear ramp from
              rest over protocol.spinup_ramp_s [s] (0: an impulsive start)
    recolour  labels fixed by position at that instant (protocol.colouring)
    run       impeller at impeller.rpm for protocol.run_s [s]

`Schedule` cuts the stages into steps and places frames and checkpoints; `Protocol` steps a
Simulator from one event to the next and recolours at the end of spin-up; `measure_bed` gives
the bed depth and solids fraction of a frame.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .analysis.labels import annulus_labels, layer_labels, quadrant_labels
from .config import Config
from .frame import Frame
from .simulator import Simulator

STAGES = ("fill", "settle", "spinup", "recolour", "run")
FILL, SETTLE, SPINUP, RECOLOUR, RUN = range(len(STAGES))
OBSERVABLES = ("kinetic_energy_J", "max_overlap", "contacts", "stage", "bed_depth_m", "solids_fraction",
               "impeller_torque_Nm", "impeller_power_W")
COLOUR_CLASSES = 4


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
        pro, imp, out = config.protocol, config.impeller, config.output
        turning = imp.type != "none" and imp.rpm != 0
        spinup_s = pro.spinup_duration_s(imp.rpm) if turning else 0.0
        settle = round(pro.settle_s / dt)
        spinup = settle + round(spinup_s / dt)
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


@dataclass(frozen=True)
class BedMeasure:
    """depth_m [m]: height where the cross-section solids fraction falls to half its bulk value;
    solids_fraction: mean solids fraction of the bulk (one diameter above the floor to two below
    the top of the particles), averaged over the whole shell cross-section."""

    depth_m: float
    solids_fraction: float


def solids_profile(x: np.ndarray, radius: np.ndarray, area_m2: float, dz_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Solids fraction of horizontal slabs of thickness dz_m [m] from the floor up, counting the
    exact slice of every sphere in each slab. Returns slab centres [m] and fractions, each (S,)."""
    z, r = np.asarray(x, float)[:, 2], np.asarray(radius, float)
    edges = np.arange(0.0, float((z + r).max()) + 4 * dz_m, dz_m)  # the top slabs stay empty
    below = np.zeros(len(edges))  # particle volume below each edge [m^3]
    chunk = 16384  # particles at a time: bounds the (chunk, S) temporaries to a few MB
    for lo in range(0, len(z), chunk):
        zc, rc = z[lo:lo + chunk, None], r[lo:lo + chunk, None]
        s = np.clip((edges[None, :] - zc) / rc, -1.0, 1.0)  # edge height over radius, from the centre
        below += (math.pi / 3.0 * rc**3 * (1.0 + s) ** 2 * (2.0 - s)).sum(axis=0)
    return 0.5 * (edges[1:] + edges[:-1]), np.diff(below) / (area_m2 * dz_m)


def measure_bed(x: np.ndarray, radius: np.ndarray, shell_radius_m: float) -> BedMeasure:
    """Bed depth [m] and bulk solids fraction of particles at x (N, 3) [m] with radii (N,) [m].

    The solids-fraction profile over the shell cross-section (slabs of a quarter diameter,
    smoothed over one diameter) is averaged over the bulk band; the depth is the highest height
    at which the smoothed profile is still half that bulk value (linear between slabs). Robust to
    the floor's layering, a rough or heaped surface, and a few particles thrown clear.
    """
    r = np.asarray(radius, float)
    d = 2.0 * float(r.mean())
    dz = d / 4.0
    centres, phi = solids_profile(x, r, math.pi * shell_radius_m**2, dz)
    smooth = np.convolve(phi, np.full(4, 0.25), mode="same")
    top = float(np.percentile(np.asarray(x, float)[:, 2] + r, 99))
    band = (centres >= d) & (centres <= top - 2.0 * d)
    if not band.any():  # a bed only a few diameters deep
        band = centres <= 0.5 * top
    bulk = float(phi[band].mean())
    half = 0.5 * bulk
    k = int(np.nonzero(smooth >= half)[0][-1])
    depth = centres[k] + dz * (smooth[k] - half) / (smooth[k] - smooth[k + 1])
    return BedMeasure(depth_m=float(depth), solids_fraction=bulk)


def colour_labels(colouring: str, x: np.ndarray, shell_radius_m: float, bed_depth_m: float,
                  impeller_angle: float) -> np.ndarray:
    """Four colour classes (N,) int32 by position x (N, 3) [m].

    quadrants: azimuthal sectors starting at the impeller angle [rad] (a blade lies on a sector
    boundary); annuli: equal-area rings of the shell; layers: equal-height slices of the bed of
    depth bed_depth_m [m] (particles above it join the top layer).
    """
    if colouring == "quadrants":
        return quadrant_labels(x, math.fmod(impeller_angle, 2.0 * math.pi))
    if colouring == "annuli":
        return annulus_labels(x, shell_radius_m, COLOUR_CLASSES)
    if colouring == "layers":
        return layer_labels(x, COLOUR_CLASSES, z_top=bed_depth_m)
    raise ValueError(f"colouring '{colouring}' is not one of quadrants, annuli, layers")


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

        impeller_torque_Nm [N m] and impeller_power_W [W] are means over the interval since the
        previous frame (Simulator.take_impeller_means): the torque about +z the motor supplies
        against the particles, positive when they resist an impeller turning at +rpm; 0 at step 0
        and without an impeller."""
        diag = self.sim.diagnostics()
        torque, power = self.sim.take_impeller_means()
        bed = measure_bed(frame.x, frame.radius, self.config.shell.radius_m)
        return {"kinetic_energy_J": diag["kinetic_energy"], "max_overlap": diag["max_overlap"],
                "contacts": float(diag["contacts"]), "stage": float(self.schedule.stage(frame.step)),
                "bed_depth_m": bed.depth_m, "solids_fraction": bed.solids_fraction,
                "impeller_torque_Nm": torque, "impeller_power_W": power}
