"""The paper's measures of one run file: mixing between its limits, rates, centroids, omega(r), oscillation.

    analysis = analyze_run("runs/fast-blade-quadrants.h5")
    analysis.summary()            # plain numbers for scripts (--json)

Both colourings (quadrants and annuli) are measured on every run: the labels are fixed by position
at the recolour instant and never enter the physics, so one trajectory serves both, as the paper's
two colourings of each impeller did.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from mixerlab.analysis import (
    angular_velocity_profile,
    as_impeller_multiple,
    centroids,
    core_layer_profile,
    exponential_mixing_constant,
    knight_omega,
    mixing_rate,
    mixing_state,
    rate_per_revolution,
    turning_rate,
)
from mixerlab.analysis.signals import Peak
from mixerlab.settings.config import Config
from mixerlab.settings.units import rpm_to_rad_s
from mixerlab.io import read_run
from mixerlab.analysis.bed import floor_cover, measure_bed, surface_by_blade_angle
from mixerlab.analysis.labels import COLOUR_CLASSES, colour_labels
from mixerlab.protocol.schedule import RECOLOUR, RUN, SETTLE, duration_s, reached_end
from mixerlab.report.targets import line, run_targets

PAPER_COLOURINGS = ("quadrants", "annuli")  # the paper's two (Table 1); the lab's settings.config.COLOURINGS adds "layers"
PAPER_IMPELLERS = ("blade", "disc")  # Sinnott & Cleary's two: the cases of `reproduce` and `bench accuracy`
PAPER_TABLE_1 = {("disc", "quadrants"): 65.0, ("disc", "annuli"): 7.0,
                 ("blade", "quadrants"): 87.0, ("blade", "annuli"): 75.0}
PAPER_OSCILLATION_HZ = 2.5
TABLE_1_REVOLUTIONS = 13.0


@dataclass
class ColouringSeries:
    """Mixing of one colouring against time since recolour: CoV, its limits and % mixed (mean over classes).

    percent_mixed = 100 (CoV_s - CoV) / (CoV_s - CoV_r) with the ideal segregated limit
    CoV_s = sqrt((1 - p)/p); percent_from_start puts the recolour state's own CoV in place of CoV_s
    (on a grid of finite cells, cells that straddle a colour boundary make the recoloured bed start
    above 0 % on the first measure)."""

    cov: np.ndarray
    cov_s: np.ndarray
    cov_r: np.ndarray
    percent_mixed: np.ndarray
    percent_from_start: np.ndarray
    percent_per_class: np.ndarray
    lacey: np.ndarray
    rate_per_revolution: np.ndarray


@dataclass
class FirstLayer:
    """The core's (r < R/2) first layer of particles above the floor at each frame from the recolour:
    its mean spin about the radial direction [rad/s] (rolling under the bed), the second layer's mean
    omega_z [rad/s], and the floor the first layer covers (analysis.floor_cover)."""

    spin: np.ndarray
    omega_second: np.ndarray
    cover: np.ndarray


@dataclass
class ImpellerLoad:
    """The impeller's torque about +z [N m] (what the motor supplies against the particles) and
    power [W] at each frame, as the run file holds them (means over the interval ending at the
    frame), against the frame time t [s from the start]; recolour_s [s from the start] where the
    run stage begins, and the means over the run stage (weighted by the frame intervals)."""

    t: np.ndarray
    torque: np.ndarray
    power: np.ndarray
    recolour_s: float
    mean_torque: float
    mean_power: float


@dataclass
class RunAnalysis:
    """Everything the report shows for one run. t [s] and revolutions count from the recolour."""

    name: str
    impeller: str
    rpm: float
    shell_radius_m: float
    diameter_m: float
    t: np.ndarray
    revolutions: np.ndarray
    series: dict[str, ColouringSeries]
    centroid_radius_d: np.ndarray
    omega_r: np.ndarray
    omega: np.ndarray
    omega_counts: np.ndarray
    omega_window_s: float
    knight_omega: float
    oscillation: dict[str, Peak] = field(default_factory=dict)
    end_s: float = math.nan           # the run's last frame [s from the start]
    protocol_end_s: float = math.nan  # where the protocol ends [s from the start]
    reached_end: bool = False         # the run's last frame is its Schedule's last step
    mixer: str = ""                   # the run's own geometry, in words
    path: str = ""                    # the run file
    recolour_frame: int = 0           # its frame index of the recolour
    quadrant_labels: np.ndarray | None = None  # (N,) each particle's quadrant, 0..3, set at the recolour
    settled_bed: tuple[float, float] = (math.nan, math.nan)  # depth [m], solids fraction at the end of settling
    cell_diameters: float = 3.5       # the CoV grid's cell size in mean particle diameters
    cov_regions: str = "cells"        # the CoV's regions: cubic cells, or spheres centred at grid points
    load: ImpellerLoad | None = None  # None when the run file has no impeller torque
    guard_stop: dict | None = None    # {"t" [s], "step", "diagnosis"} when a stability guard stopped the run
    peak_overlap: tuple[float, float] = (math.nan, math.nan)  # largest overlap / contact diameter, its time [s]
    core_layers: tuple[np.ndarray, np.ndarray] | None = None  # core omega_z and spin about r_hat [rad/s] by layer
    first_layer: FirstLayer | None = None  # the core's first layer against time
    blade_surface: tuple[np.ndarray, np.ndarray] | None = None  # a blade run's surface [m] by angle from the blade [deg]
    centroid_angle: np.ndarray | None = None  # (frames, 4) each quadrant centroid's azimuth [rad], unwrapped

    @property
    def complete(self) -> bool:
        """True when the run reached the end of its protocol."""
        return self.reached_end

    @property
    def status(self) -> str:
        """'complete', or 'INCOMPLETE (...)' with where the run stopped (and the guard's diagnosis)."""
        if self.complete:
            return "complete"
        why = f" by a stability guard: {self.guard_stop['diagnosis']}" if self.guard_stop else ""
        return (f"INCOMPLETE: the run stopped at t = {self.end_s:.3f} s of {self.protocol_end_s:.3f} s, "
                f"{self.revolutions[-1]:.1f} revolutions after the recolour{why}")

    def revolutions_at(self, revolutions: float = TABLE_1_REVOLUTIONS) -> float:
        """The revolutions after recolour of the frame that index_at picks (fewer when the run is shorter)."""
        return float(self.revolutions[self.index_at(revolutions)])

    def index_at(self, revolutions: float = TABLE_1_REVOLUTIONS) -> int:
        """Frame index (from the recolour) at the given revolutions, or the last one if the run is shorter."""
        return min(int(np.searchsorted(self.revolutions, revolutions)), len(self.revolutions) - 1)

    def percent_mixed_at(self, colouring: str, revolutions: float = TABLE_1_REVOLUTIONS) -> float:
        """% mixed (class mean) at the given revolutions after recolour, or at the end if the run is shorter."""
        return float(self.series[colouring].percent_mixed[self.index_at(revolutions)])

    def summary(self) -> dict:
        """Plain numbers (JSON-serialisable)."""
        spin = rpm_to_rad_s(self.rpm)
        core = self.omega[(self.omega_r < 0.5) & np.isfinite(self.omega)]
        k13 = self.index_at()
        return {
            "name": self.name, "impeller": self.impeller, "rpm": self.rpm, "shell_radius_m": self.shell_radius_m,
            "complete": self.complete, "status": self.status, "mixer": self.mixer,
            "cell_diameters": self.cell_diameters, "cov_regions": self.cov_regions,
            "end_s": self.end_s, "protocol_end_s": self.protocol_end_s,
            "revolutions_after_recolour": float(self.revolutions[-1]),
            "table_1_at_revolutions": self.revolutions_at(),
            "percent_mixed_at_13_rev": {c: self.percent_mixed_at(c) for c in self.series},
            "paper_percent_mixed": {c: PAPER_TABLE_1.get((self.impeller, c)) for c in self.series},
            "final_percent_mixed": {c: float(s.percent_mixed[-1]) for c, s in self.series.items()},
            "percent_mixed_at_recolour": {c: float(s.percent_mixed[0]) for c, s in self.series.items()},
            "percent_from_start_at_13_rev": {c: float(s.percent_from_start[k13]) for c, s in self.series.items()},
            "lacey_at_13_rev": {c: float(s.lacey[k13]) for c, s in self.series.items()},
            "omega_core_rad_s": float(np.mean(core)) if len(core) else math.nan,
            "omega_core_over_impeller": float(np.mean(core)) / spin if len(core) and spin else math.nan,
            "knight_omega_rad_s": self.knight_omega,
            "bulk_omega_over_impeller": self.bulk_omega_ratio,
            "centroid_omega_over_impeller": self.centroid_omega_ratio,
            "impeller_omega_rad_s": spin,
            "settled_bed_depth_m": self.settled_bed[0], "settled_solids_fraction": self.settled_bed[1],
            "mixing_constant_per_rev": {c: exponential_mixing_constant(self.revolutions, s.cov, s.cov_r)[0]
                                        for c, s in self.series.items()},
            "oscillation": {k: {"hz": p.hz, "amplitude": p.amplitude, "false_alarm": p.false_alarm,
                                "impeller_multiple": as_impeller_multiple(p.hz, self.rpm)}
                            for k, p in self.oscillation.items()},
            "max_overlap_fraction": self.peak_overlap[0], "max_overlap_t_s": self.peak_overlap[1],
            "mean_torque_run_Nm": self.load.mean_torque if self.load else math.nan,
            "mean_power_run_W": self.load.mean_power if self.load else math.nan,
            "omega_profile": [[float(r), float(w)] for r, w in zip(self.omega_r, self.omega) if np.isfinite(w)],
            "core_omega_by_layer_rad_s": _finite_list(self.core_layers[0]) if self.core_layers else [],
            "core_spin_by_layer_rad_s": _finite_list(self.core_layers[1]) if self.core_layers else [],
            "first_layer_cover": ([float(self.first_layer.cover[0]), float(self.first_layer.cover[-1])]
                                  if self.first_layer else []),
            "centroid_half_revolutions": self.centroid_half_revolutions(),
            "targets": run_targets(self),
        }

    @property
    def bulk_omega_ratio(self) -> float:
        """The particles' mean angular velocity about the axis over the impeller's, over omega_window_s:
        the paper reads its blade's 2.5 Hz as "the bulk circulation rate of the particles is less than
        the blade speed" (line 151), i.e. arms x (1 - this) times the rotation rate."""
        spin = rpm_to_rad_s(self.rpm)
        seen = np.isfinite(self.omega) & (self.omega_counts > 0)
        if not spin or not seen.any():
            return math.nan
        return float(np.average(self.omega[seen], weights=self.omega_counts[seen]) / spin)

    @property
    def centroid_omega_ratio(self) -> float:
        """How fast the quadrants' centroids turn about the axis over the impeller's omega: the slope of
        each one's unwrapped azimuth over the run stage (least squares), averaged over the four. A
        blade of `arms` arms passes a centroid arms x (1 - this) times a revolution (NaN without one)."""
        spin = rpm_to_rad_s(self.rpm)
        if self.centroid_angle is None or not spin:
            return math.nan
        return turning_rate(self.t, self.centroid_angle) / spin

    def centroid_half_revolutions(self) -> float:
        """Revolutions after the recolour until the quadrants' mean centroid radius first falls to half
        its value at the recolour (NaN if it never does)."""
        mean = np.nanmean(self.centroid_radius_d, axis=1)
        below = np.flatnonzero(mean <= 0.5 * mean[0])
        return float(self.revolutions[below[0]]) if len(below) else math.nan


def analyze_run(path, cell_diameters: float = 3.5, min_count: int = 10, n_shuffles: int = 5,
                omega_window_s: float = 4.0, seed: int = 0, regions: str = "cells") -> RunAnalysis:
    """Measure a run file from its recolour frame on (see the module docstring)."""
    run = read_run(path)
    params = run.parameters
    R = float(params["shell"]["radius_m"])
    p = params["particles"]
    diameter = 0.5 * (float(p["diameter_min_m"]) + float(p["diameter_max_m"]))
    rpm = float(params["impeller"]["rpm"])
    start = _recolour_frame(run)
    if start is None:
        raise ValueError(f"{path}: no recolour frame (the run ended before spin-up finished)")
    ref = run.frame(start)
    depth = measure_bed(ref.x, ref.radius, R).depth_m
    labels = {c: colour_labels(c, ref.x.astype(np.float64), R, depth, ref.impeller_angle) for c in PAPER_COLOURINGS}
    frames = range(start, run.n_frames)
    t = run.times[start:] - run.times[start]
    revolutions = t * abs(rpm) / 60.0
    cell = cell_diameters * diameter
    states = {c: [mixing_state(run.positions[k].astype(np.float64), labels[c], cell, COLOUR_CLASSES, min_count,
                               n_shuffles, seed, regions) for k in frames] for c in PAPER_COLOURINGS}
    series = {c: _series(st, t, rpm) for c, st in states.items()}
    xy = np.array([centroids(run.positions[k].astype(np.float64), labels["quadrants"], COLOUR_CLASSES)[:, :2]
                   for k in frames])  # (frames, 4, 2) [m]: each quadrant's centroid, read once a frame
    centroid = np.hypot(xy[..., 0], xy[..., 1]) / diameter
    window = [k for k in frames if run.times[k] >= run.times[-1] - omega_window_s]
    r_bins, omega, counts = angular_velocity_profile([run.positions[k].astype(np.float64) for k in window],
                                                     [run.velocities[k].astype(np.float64) for k in window], R)
    analysis = RunAnalysis(run.parameters.get("name", str(path)), params["impeller"]["type"], rpm, R, diameter, t,
                           revolutions, series, centroid, r_bins, omega, counts, min(omega_window_s, float(t[-1])),
                           knight_omega(R, float(params.get("gravity_m_s2", 9.81))))
    analysis.core_layers, analysis.first_layer = _core_layers(run, frames, window, R, diameter)
    analysis.oscillation = _oscillations(analysis)
    analysis.centroid_angle = np.unwrap(np.arctan2(xy[..., 1], xy[..., 0]), axis=0)
    config = Config.from_dict(params)
    analysis.end_s, analysis.protocol_end_s = float(run.times[-1]), duration_s(config)
    analysis.reached_end = reached_end(config, int(run.steps[-1]), float(run.times[-1]))
    analysis.mixer = describe_mixer(params, run.n_particles)
    analysis.path, analysis.recolour_frame, analysis.quadrant_labels = str(path), start, labels["quadrants"]
    analysis.settled_bed = _settled_bed(run)
    analysis.cell_diameters, analysis.cov_regions = cell_diameters, regions
    analysis.load = _impeller_load(run, start)
    analysis.guard_stop = run.stop
    analysis.peak_overlap = _peak_overlap(run)
    if params["impeller"]["type"] == "blade":
        analysis.blade_surface = _blade_surface(run, frames, R, params["impeller"])
    return analysis


def _blade_surface(run, frames, R: float, impeller: dict) -> tuple[np.ndarray, np.ndarray]:
    """The bed's surface against the angle from the blade (analysis.bed.surface_by_blade_angle), the
    mean over the frames from the recolour on: the paper's "heap in front of the approaching blade"."""
    profiles = [surface_by_blade_angle(run.positions[k], run.impeller_angle[k], R, int(impeller["blade_arms"]),
                                       int(impeller["direction"])) for k in frames]
    return profiles[0][0], np.nanmean([heights for _, heights in profiles], axis=0)


def heap_rise_m(analysis: RunAnalysis, ahead_deg: float = 30.0) -> float:
    """How far the surface ahead of the blade (0 to ahead_deg [deg]) stands above the surface between
    its arms (the bins over 60 % of the way to the next arm) [m]; NaN for a disc run."""
    if analysis.blade_surface is None:
        return math.nan
    centres, surface = analysis.blade_surface
    half = np.abs(centres).max()
    return float(np.mean(surface[(centres > 0) & (centres < ahead_deg)])
                 - np.mean(surface[np.abs(centres) > 0.6 * half]))


def _core_layers(run, frames, window, shell_radius: float, diameter: float
                 ) -> tuple[tuple[np.ndarray, np.ndarray], FirstLayer]:
    """The core's layers frame by frame: their omega_z and spin pooled over the `window` frames (the
    sample-weighted mean of each frame's means), and the first layer at each of `frames`."""
    omega, spin, counts, cover = [], [], [], []
    for k in frames:
        x = run.positions[k].astype(np.float64)
        om, sp, n = core_layer_profile(x, run.velocities[k].astype(np.float64),
                                       run.angular_velocities[k].astype(np.float64), shell_radius, diameter)
        omega.append(om)
        spin.append(sp)
        counts.append(n)
        cover.append(floor_cover(x, run.radius, shell_radius, diameter))
    omega, spin, counts = np.array(omega), np.array(spin), np.array(counts)
    in_window = set(window)
    inside = [i for i, k in enumerate(frames) if k in in_window]
    n = counts[inside]
    with np.errstate(invalid="ignore"):
        pooled = tuple(np.nansum(m[inside] * n, axis=0) / n.sum(axis=0) for m in (omega, spin))
    return pooled, FirstLayer(spin[:, 0], omega[:, 1], np.array(cover))


def _finite_list(values: np.ndarray) -> list[float]:
    """The leading finite values as floats (layers above the bed are empty, NaN)."""
    out = []
    for value in values:
        if not np.isfinite(value):
            break
        out.append(float(value))
    return out


def _peak_overlap(run) -> tuple[float, float]:
    """The largest overlap over contact diameter of the whole run and the time [s] of the frame that
    reported it (each frame's max_overlap covers the steps since the previous one); NaN without it."""
    overlap = np.asarray(run.observables.get("max_overlap", []), dtype=float)
    if not np.isfinite(overlap).any():
        return math.nan, math.nan
    k = int(np.nanargmax(overlap))
    return float(overlap[k]), float(run.times[k])


def describe_mixer(parameters: dict, n_particles: int) -> str:
    """The run's own mixer and bed in words, from its parameters."""
    c = Config.from_dict(parameters)
    R, imp, p = c.shell.radius_m, c.impeller, c.particles
    mm = lambda v: f"{1e3 * v:.3g} mm"  # noqa: E731
    if imp.type == "blade":
        wall = R - imp.blade_tip_radius(R)
        impeller = (f"a {imp.blade_arms}-arm blade {mm(imp.blade_height_m)} tall and {mm(imp.blade_thickness_m)} thick, "
                    f"{mm(wall)} from the wall and {mm(imp.blade_floor_clearance_m)} above the floor")
    elif imp.type == "disc":
        impeller = f"a disc of radius {mm(imp.disc_radius(R))} on the floor"
    elif imp.type == "mesh":
        impeller = f"the mesh impeller {imp.mesh_path} (x {imp.mesh_scale:g} m per unit)"
    else:
        impeller = "no impeller"
    k = c.material.particle_particle.stiffness_n_N_m
    return (f"shell {mm(2 * R)} across and {mm(c.shell.height_m)} tall; {impeller}, at {imp.rpm:g} rpm; "
            f"{n_particles} spheres of {mm(p.diameter_min_m)} to {mm(p.diameter_max_m)} ({p.density_kg_m3:g} kg/m^3), "
            f"a bed {mm(p.bed_depth_m)} deep; k_n = {k:g} N/m")


def _settled_bed(run) -> tuple[float, float]:
    """Bed depth [m] and solids fraction of the last frame of the settle stage (NaN without one)."""
    stage = np.asarray(run.observables.get("stage", []))
    settled = np.flatnonzero(stage == SETTLE)
    if not len(settled) or "bed_depth_m" not in run.observables:
        return math.nan, math.nan
    k = int(settled[-1])
    return float(run.observables["bed_depth_m"][k]), float(run.observables["solids_fraction"][k])


def _impeller_load(run, recolour: int) -> ImpellerLoad | None:
    """The torque and power series of the run file and their run-stage means (None without them)."""
    obs = run.observables
    if "impeller_torque_Nm" not in obs:
        return None
    t, torque, power = run.times, obs["impeller_torque_Nm"], obs["impeller_power_W"]
    k = np.flatnonzero(np.asarray(obs["stage"]) == RUN)
    k = k[k > 0]
    span = t[k] - t[k - 1]  # each frame's value is the mean over the interval since the frame before

    def mean(y: np.ndarray) -> float:
        return float(np.sum(y[k] * span) / np.sum(span)) if len(k) else math.nan

    return ImpellerLoad(t, torque, power, float(t[recolour]), mean(torque), mean(power))


def _recolour_frame(run) -> int | None:
    """First frame at or after the end of spin-up (stage observable >= run), else the first labelled frame."""
    stage = run.observables.get("stage")
    if stage is not None:
        hits = np.flatnonzero(np.asarray(stage) >= RECOLOUR)
        if len(hits):
            return int(hits[0])
    for k in range(run.n_frames):
        if (run.labels_at(k) >= 0).all():
            return k
    return None


def _series(states, t: np.ndarray, rpm: float) -> ColouringSeries:
    mean = lambda name: np.array([np.mean(getattr(s, name)) for s in states])  # noqa: E731
    percent = np.array([s.percent_mixed_mean for s in states])
    cov_class = np.array([s.cov for s in states])
    cov_r_class = np.array([s.cov_r for s in states])
    from_start = 100 * np.mean((cov_class[0] - cov_class) / (cov_class[0] - cov_r_class), axis=1)
    window = max(0.5, 3 * float(np.median(np.diff(t)))) if len(t) > 2 else 1.0
    rate = mixing_rate(t, percent, window) if len(t) > 2 else np.zeros_like(percent)
    return ColouringSeries(mean("cov"), mean("cov_s"), mean("cov_r"), percent, from_start,
                           np.array([s.percent_mixed for s in states]), np.array([s.lacey_mean for s in states]),
                           rate_per_revolution(rate, abs(rpm)) if rpm else rate)


def _oscillations(a: RunAnalysis) -> dict[str, Peak]:
    """The dominant oscillation over the whole run stage of the quadrant CoV, of the four quadrants'
    centroid radii (their powers averaged: Figure 9's curves, the target's reading) and of their mean
    (report.targets.line: less a running mean over one revolution, which keeps the blade-passing
    oscillation the paper reports; peaks below half the impeller frequency ignored)."""
    series = {"quadrant_cov": a.series["quadrants"].cov, "quadrant_centroids": a.centroid_radius_d,
              "centroid_radius": np.nanmean(a.centroid_radius_d, axis=1)}
    peaks = {name: line(a, y) for name, y in series.items()}
    return {name: peak for name, peak in peaks.items() if peak is not None}
