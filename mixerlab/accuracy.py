"""Speed against error: sweep the settings that trade one for the other, one factor at a time.

For each setting the same small mixer (presets/accuracy.toml) is run twice, blade and disc, through
settle -> recolour -> a few revolutions, and measured: wall time per simulated second, the
restitution of a binary impact at that setting, the settled bed depth and solids fraction, the
% mixed of the blade by quadrants and of the disc by annuli, and the disc's omega(r) profile. Errors
are against the finest setting of the same factor.
"""
from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .analysis import angular_velocity_profile, mixing_state
from .config import Config, ConfigError, apply_override
from .protocol import COLOUR_CLASSES, colour_labels, measure_bed
from .scene import Material, Scene
from .simulator import SimulationError, Simulator

PRESET = Path(__file__).resolve().parent.parent / "presets" / "accuracy.toml"

# factor -> (override key, values, index of the reference (finest) value)
FACTORS = {
    "dt/t_c": ("numerics.dt_fraction", [1 / 10, 1 / 20, 1 / 30, 1 / 50], 3),
    "k_n [N/m]": ("material.stiffness_n_N_m", [300.0, 1000.0, 3000.0, 10000.0], 3),
    "precision": ("numerics.precision", ["float32", "float64"], 1),
    "size scale": ("particles.scale", [1.0, 1.5, 2.0], 0),
    "skin [d]": ("numerics.skin_d", [0.1, 0.2, 0.4], 0),
}


@dataclass
class Measure:
    """One setting's results (NaN where the run stopped)."""

    factor: str
    value: object
    outcome: str
    wall_per_sim_s: float = math.nan
    restitution: float = math.nan
    bed_depth_m: float = math.nan
    solids_fraction: float = math.nan
    blade_quadrants_pct: float = math.nan
    disc_annuli_pct: float = math.nan
    disc_omega: np.ndarray | None = None


def configure(base: Config, factor: str, value) -> Config:
    """The base config with one factor set (materials both pair kinds; size scale at equal bed depth)."""
    data = base.to_dict()
    key = FACTORS[factor][0]
    if key == "material.stiffness_n_N_m":
        for kind in ("particle_particle", "particle_wall"):
            data["material"][kind]["stiffness_n_N_m"] = value
    elif key == "particles.scale":
        for k in ("diameter_min_m", "diameter_max_m"):
            data["particles"][k] *= value
        for kind in ("particle_particle", "particle_wall"):
            data["material"][kind]["stiffness_n_N_m"] *= value  # k ~ d keeps impact overlaps / d
    elif key == "numerics.skin_d":
        data["numerics"]["skin_m"] = value * data["particles"]["diameter_max_m"]
    else:
        apply_override(data, f"{key}={value!r}" if isinstance(value, str) else f"{key}={value}")
    return Config.from_dict(data, source=f"accuracy {factor}={value}")


def impact_restitution(config: Config) -> float:
    """Measured restitution of a head-on pair at 1 m/s with this config's material and dt fraction."""
    m = config.material.particle_particle
    r = 0.5 * config.particles.diameter_min_m
    scene = Scene.from_arrays([[0, 0, 0], [2 * r * 1.01, 0, 0]], [[0.5, 0, 0], [-0.5, 0, 0]], radii=r,
                              densities=config.particles.density_kg_m3, floor=False, gravity=(0, 0, 0),
                              particle_particle=dataclasses.replace(Material.from_config(m), friction=0.0),
                              dt_fraction=config.numerics.dt_fraction)
    sim = Simulator(scene, precision=config.numerics.precision)
    sim.step(int(3 * sim.t_c / sim.dt) + 20)
    v = sim.frame().v
    sim.close()
    return float(v[1, 0] - v[0, 0])


def mixer_run(config: Config, impeller: str, colouring: str, revolutions: float):
    """Settle, recolour, turn; returns (wall s per simulated s, bed, % mixed, omega(r) or None)."""
    data = config.to_dict()
    data["impeller"]["type"] = impeller
    config = Config.from_dict(data, source="accuracy")
    sim = Simulator(config)
    R = config.shell.radius_m
    start = time.perf_counter()
    sim.set_rpm(0.0)
    sim.step(round(config.protocol.settle_s / sim.dt))
    f = sim.frame()
    bed = measure_bed(f.x, f.radius, R)
    labels = colour_labels(colouring, f.x.astype(float), R, bed.depth_m, f.impeller_angle)
    sim.set_rpm(config.impeller.rpm)
    turn_s = revolutions * 60.0 / config.impeller.rpm
    frames = []
    steps = round(turn_s / sim.dt)
    for k in range(10):
        sim.step(steps // 10)
        if k >= 5:
            frames.append(sim.frame())
    wall = (time.perf_counter() - start) / sim.t
    d = 0.5 * (config.particles.diameter_min_m + config.particles.diameter_max_m)
    mixed = mixing_state(frames[-1].x.astype(float), labels, 3.5 * d, COLOUR_CLASSES, seed=0).percent_mixed_mean
    omega = None
    if impeller == "disc":
        omega = angular_velocity_profile([fr.x.astype(float) for fr in frames], [fr.v.astype(float) for fr in frames],
                                         R, n_bins=10)[1]
    sim.close()
    return wall, bed, mixed, omega


def measure(base: Config, factor: str, value, revolutions: float) -> Measure:
    try:
        config = configure(base, factor, value)
        e = impact_restitution(config)
        wall_b, bed, blade, _ = mixer_run(config, "blade", "quadrants", revolutions)
        wall_d, _, disc, omega = mixer_run(config, "disc", "annuli", revolutions)
    except (SimulationError, ConfigError) as exc:
        return Measure(factor, value, f"stopped: {str(exc)[:80]}")
    return Measure(factor, value, "ok", 0.5 * (wall_b + wall_d), e, bed.depth_m, bed.solids_fraction, blade, disc, omega)


def sweep(base: Config | None = None, factors: list[str] | None = None, revolutions: float = 3.0) -> list[Measure]:
    base = base or Config.from_toml(PRESET)
    return [measure(base, f, v, revolutions) for f in factors or list(FACTORS) for v in FACTORS[f][1]]


def errors(results: list[Measure], target_e: float) -> list[dict]:
    """Per setting: time and errors against the reference setting of its factor."""
    rows = []
    for factor, (_, values, ref_index) in FACTORS.items():
        group = [m for m in results if m.factor == factor]
        if not group:
            continue
        ref = next((m for m in group if m.value == values[ref_index]), None)
        for m in group:
            ok = ref is not None and m.outcome == "ok" and ref.outcome == "ok"
            omega_err = math.nan
            if ok and m.disc_omega is not None and ref.disc_omega is not None:
                both = np.isfinite(m.disc_omega) & np.isfinite(ref.disc_omega)
                omega_err = float(np.sqrt(np.mean((m.disc_omega[both] - ref.disc_omega[both]) ** 2))
                                  / np.mean(np.abs(ref.disc_omega[both])))
            rows.append({
                "factor": factor, "value": m.value, "outcome": m.outcome, "reference": m.value == values[ref_index],
                "wall_per_sim_s": m.wall_per_sim_s,
                "restitution_error": abs(m.restitution - target_e) / target_e,
                "bed_depth_error": abs(m.bed_depth_m - ref.bed_depth_m) / ref.bed_depth_m if ok else math.nan,
                "solids_fraction_error": abs(m.solids_fraction - ref.solids_fraction) if ok else math.nan,
                "blade_quadrants_pts": m.blade_quadrants_pct - ref.blade_quadrants_pct if ok else math.nan,
                "disc_annuli_pts": m.disc_annuli_pct - ref.disc_annuli_pct if ok else math.nan,
                "disc_omega_error": omega_err,
            })
    return rows


def table(rows: list[dict]) -> str:
    out = ["| factor | value | outcome | wall s / sim s | restitution err | bed depth err | solids frac err | "
           "blade quadrants pts | disc annuli pts | disc omega(r) err |", "|---|---|---|---|---|---|---|---|---|---|"]
    fmt = lambda v, p: "-" if v is None or (isinstance(v, float) and math.isnan(v)) else p.format(v)  # noqa: E731
    for r in rows:
        value = f"1/{1 / r['value']:.0f}" if r["factor"] == "dt/t_c" else str(r["value"])
        out.append(f"| {r['factor']} | {value}{' (ref)' if r['reference'] else ''} | {r['outcome']} | "
                   f"{fmt(r['wall_per_sim_s'], '{:.1f}')} | {fmt(100 * r['restitution_error'], '{:.2f} %')} | "
                   f"{fmt(100 * r['bed_depth_error'], '{:.2f} %')} | {fmt(r['solids_fraction_error'], '{:.4f}')} | "
                   f"{fmt(r['blade_quadrants_pts'], '{:+.1f}')} | {fmt(r['disc_annuli_pts'], '{:+.1f}')} | "
                   f"{fmt(100 * r['disc_omega_error'], '{:.1f} %')} |")
    return "\n".join(out)


def pareto(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 4))
    for factor in FACTORS:
        pts = [(r["wall_per_sim_s"], abs(r["blade_quadrants_pts"])) for r in rows
               if r["factor"] == factor and not r["reference"] and r["outcome"] == "ok"]
        if pts:
            ax.plot(*zip(*pts), "o", label=factor)
    ax.axhline(2.0, ls="--", color="0.5", label="2 points")
    ax.set_xlabel("wall time per simulated second [s]")
    ax.set_ylabel("|% mixed - reference| (blade quadrants) [points]")
    ax.set_xscale("log")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)




def report(out: Path, factors: list[str] | None = None, revolutions: float = 2.0) -> str:
    """Run the sweep; write accuracy.json and pareto.png into out/; return the Markdown table."""
    import json

    base = Config.from_toml(PRESET)
    rows = errors(sweep(base, factors, revolutions), base.material.particle_particle.restitution)
    out.mkdir(parents=True, exist_ok=True)
    (out / "accuracy.json").write_text(json.dumps(rows, indent=1, default=float))
    pareto(rows, out / "pareto.png")
    return table(rows)
