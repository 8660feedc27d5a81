"""Config: frozen, validated scene and run settings, built from TOML presets or Python.

Every key carries its unit in its name. Unknown keys, wrong types and out-of-range values raise
`ConfigError`, whose one-line message names the key, the value and what is allowed. Presets
override the built-in defaults; dotted overrides (`impeller.rpm=60`) override a preset.

Dimensions the paper does not give are assumptions (see docs/PRESETS.md): a 140 mm shell (at
R = 70 mm Knight's omega_D = sqrt(7g/9R) equals 100 rpm), 80 mm tall; a 2-arm blade 20 mm tall,
5 mm thick, 2 mm from the wall, on the floor; a disc of radius R - 2 mm.
"""
from __future__ import annotations

import dataclasses
import difflib
import math
import sys
import typing
from dataclasses import dataclass, field
from pathlib import Path

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

from mixerlab.settings.contact import collision_time
from mixerlab.settings.errors import ConfigError
from mixerlab.settings.presets import shipped_presets
from mixerlab.settings.units import rad_s_to_rpm, rpm_to_rad_s


@dataclass(frozen=True)
class ShellConfig:
    """Vertical cylindrical shell with its axis on z; floor at z = 0; `lid` closes it at height_m."""

    radius_m: float = 0.070
    height_m: float = 0.080
    lid: bool = False


@dataclass(frozen=True)
class ImpellerConfig:
    """Impeller turning about +z. direction +1 is anticlockwise seen from above (the paper's)."""

    type: str = "blade"
    rpm: float = 100.0
    direction: int = 1
    blade_arms: int = 2
    blade_span_m: float = 0.0
    blade_wall_clearance_m: float = 0.002
    blade_height_m: float = 0.020
    blade_thickness_m: float = 0.005
    blade_floor_clearance_m: float = 0.0
    disc_radius_m: float = 0.0
    mesh_path: str = ""
    mesh_scale: float = 1.0
    mesh_offset_x_m: float = 0.0
    mesh_offset_y_m: float = 0.0
    mesh_offset_z_m: float = 0.0

    def blade_tip_radius(self, shell_radius_m: float) -> float:
        """Distance from the axis to the blade tip [m]: span/2 if a span is set, else R - clearance."""
        if self.blade_span_m > 0:
            return 0.5 * self.blade_span_m
        return shell_radius_m - self.blade_wall_clearance_m

    def disc_radius(self, shell_radius_m: float) -> float:
        """Disc radius [m]: disc_radius_m if set, else R - 2 mm."""
        return self.disc_radius_m if self.disc_radius_m > 0 else shell_radius_m - 0.002


@dataclass(frozen=True)
class ParticlesConfig:
    """Near mono-size spheres, diameters uniform in [diameter_min_m, diameter_max_m].

    count 0 means from bed_depth_m; fill: how the shell is filled, "lattice" or "random" (see
    mixerlab.model.fill); fill_spacing is the fill lattice pitch in units of d_max (at least
    1.0 + 2 x 0.05 jitter, so that no two particles overlap).
    """

    diameter_min_m: float = 0.00145
    diameter_max_m: float = 0.00155
    density_kg_m3: float = 2500.0
    bed_depth_m: float = 0.025
    count: int = 0
    fill: str = "lattice"
    fill_spacing: float = 1.10


@dataclass(frozen=True)
class MaterialConfig:
    """Linear spring-dashpot with a Coulomb-limited tangential spring.

    stiffness_t_ratio = k_t / k_n (2/7 by default); damping_t_ratio = zeta_t / zeta_n; damping: how
    zeta_n follows from restitution ("dashpot" or "clamped", see damping_ratio).
    """

    stiffness_n_N_m: float = 1000.0
    restitution: float = 0.9
    friction: float = 0.4
    stiffness_t_ratio: float = 2.0 / 7.0
    damping_t_ratio: float = 1.0
    damping: str = "dashpot"


@dataclass(frozen=True)
class MaterialsConfig:
    """Contact laws per pair kind."""

    particle_particle: MaterialConfig = field(default_factory=MaterialConfig)
    particle_wall: MaterialConfig = field(default_factory=MaterialConfig)


@dataclass(frozen=True)
class NumericsConfig:
    """Time step, precision, backend and neighbour-search settings.

    dt_fraction: dt as a fraction of the smallest collision time t_c (at most 1/8).
    dt_s: dt [s] when > 0, overriding dt_fraction (still at most t_c/8).
    threads: CPU threads (0 = every core the process may use). skin_m: Verlet skin [m]. max_neighbours: slots per
    particle (0 = a packing bound). reorder_every: re-sort particles by cell every this many
    neighbour rebuilds (0 = never).
    """

    dt_fraction: float = 0.05
    dt_s: float = 0.0
    precision: str = "float32"
    arch: str = "cpu"
    threads: int = 0
    skin_m: float = 0.0003
    max_neighbours: int = 0
    reorder_every: int = 25


@dataclass(frozen=True)
class GuardsConfig:
    """Stability guards: stop with a diagnosis when a contact overlaps more than
    max_overlap_fraction of its diameter, a particle is faster than max_speed_m_s (0 = 10 x the
    largest of tip speed, free-fall speed and initial speed), or the mechanical energy rises more than
    energy_tolerance (relative) above the impeller's work."""

    max_overlap_fraction: float = 0.10
    max_speed_m_s: float = 0.0
    energy_tolerance: float = 0.05


@dataclass(frozen=True)
class ProtocolConfig:
    """The paper's protocol: fill, settle, spin up, recolour, run."""

    settle_s: float = 1.0
    spinup_revolutions: float = 2.0
    spinup_ramp_s: float = 0.0
    colouring: str = "quadrants"
    run_s: float = 8.0


@dataclass(frozen=True)
class OutputConfig:
    """Where and how often a run is written. path '' means runs/<preset name>.h5."""

    path: str = ""
    frame_interval_s: float = 0.05
    checkpoint_interval_s: float = 0.5


@dataclass(frozen=True)
class Config:
    """A whole scene and run. Build with `Config.from_toml(path)` or `Config.from_dict(d)`."""

    name: str = "default"
    seed: int = 1
    gravity_m_s2: float = 9.81
    shell: ShellConfig = field(default_factory=ShellConfig)
    impeller: ImpellerConfig = field(default_factory=ImpellerConfig)
    particles: ParticlesConfig = field(default_factory=ParticlesConfig)
    material: MaterialsConfig = field(default_factory=MaterialsConfig)
    numerics: NumericsConfig = field(default_factory=NumericsConfig)
    guards: GuardsConfig = field(default_factory=GuardsConfig)
    protocol: ProtocolConfig = field(default_factory=ProtocolConfig)
    output: OutputConfig = field(default_factory=OutputConfig)

    def __post_init__(self):
        validate(self)

    @classmethod
    def from_dict(cls, data: dict, source: str = "config") -> "Config":
        """Build from a nested dict (as read from TOML); unknown keys are errors."""
        return _build(cls, data, "", source)

    @classmethod
    def from_toml(cls, path, overrides: typing.Sequence[str] = ()) -> "Config":
        """Read a preset file and apply dotted `key=value` overrides on top of it."""
        path = Path(path)
        if not path.is_file():
            raise ConfigError(f"preset: file '{path}' not found (give a path to a .toml preset)")
        try:
            data = tomllib.loads(path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError) as exc:
            raise ConfigError(f"preset: cannot read '{path}' as UTF-8 TOML: {exc}") from None
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"preset: '{path}' is not valid TOML: {exc}") from None
        if not data:
            raise ConfigError(f"preset: '{path}' sets nothing (an empty preset would run the full default case for "
                              f"hours); give its settings, or start from a shipped preset: {', '.join(shipped_presets())}")
        data.setdefault("name", path.stem)
        for item in overrides:
            apply_override(data, item)
        return cls.from_dict(data, source=str(path))

    def to_dict(self) -> dict:
        """The fully resolved settings as a nested dict of plain values."""
        return dataclasses.asdict(self)

    def replace(self, **sections) -> "Config":
        """A copy with whole sections or top-level values replaced."""
        return dataclasses.replace(self, **sections)


def apply_override(data: dict, item: str) -> None:
    """Apply one `section.key=value` override (value parsed as TOML) to a nested dict in place."""
    if "=" not in item:
        raise ConfigError(f"--set: '{item}' is not of the form section.key=value")
    key, raw = item.split("=", 1)
    key = key.strip()
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()  # a bare word such as disc or float64
    node = data
    parts = key.split(".")
    for part in parts[:-1]:
        node = node.setdefault(part, {})
        if not isinstance(node, dict):
            raise ConfigError(f"--set: '{key}' goes through a value, not a section")
    node[parts[-1]] = value


def _build(cls, data, prefix: str, source: str):
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: '{prefix.rstrip('.')}' = {data!r} must be a table of keys")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    hints = typing.get_type_hints(cls)
    kwargs = {}
    for key, value in data.items():
        if key not in fields:
            near = difflib.get_close_matches(key, fields, n=1)
            hint = f"; did you mean '{prefix}{near[0]}'?" if near else f"; allowed: {', '.join(fields)}"
            raise ConfigError(f"{source}: unknown key '{prefix}{key}'{hint}")
        kwargs[key] = _coerce(hints[key], value, prefix + key, source)
    try:
        return cls(**kwargs)
    except ConfigError as exc:
        raise ConfigError(f"{source}: {exc}") from None


def _coerce(hint, value, key: str, source: str):
    if dataclasses.is_dataclass(hint):
        return _build(hint, value, key + ".", source)
    if hint is bool and isinstance(value, bool):
        return value
    if hint is float and isinstance(value, (int, float)) and not isinstance(value, bool):
        return float(value)
    if hint is int and isinstance(value, int) and not isinstance(value, bool):
        return value
    if hint is str and isinstance(value, str):
        return value
    raise ConfigError(f"{source}: '{key}' = {value!r} must be a {hint.__name__}")


IMPELLERS = ("blade", "disc", "mesh", "none")
COLOURINGS = ("quadrants", "annuli", "layers")
PRECISIONS = ("float32", "float64")
ARCHES = ("cpu", "cuda", "vulkan", "metal")
MAX_DT_FRACTION = 1.0 / 8.0
MAX_TIP_STEP = 0.05  # the impeller's tip may move at most this fraction of the smallest diameter a step
DAMPINGS = ("dashpot", "clamped")
FILLS = ("lattice", "random")


def smallest_collision_time(c: "Config") -> float:
    """t_c [s] of the lightest pair of c (two smallest spheres, or one on a wall): the time-step scale."""
    m_min = c.particles.density_kg_m3 * math.pi / 6.0 * c.particles.diameter_min_m**3
    pp, pw = c.material.particle_particle, c.material.particle_wall
    return min(collision_time(pp.stiffness_n_N_m, pp.restitution, 0.5 * m_min),
               collision_time(pw.stiffness_n_N_m, pw.restitution, m_min))


def dt_fraction_of(c: "Config") -> float:
    """dt / t_c that numerics asks for: dt_s over the smallest pair's t_c when set, else dt_fraction."""
    return c.numerics.dt_s / smallest_collision_time(c) if c.numerics.dt_s else c.numerics.dt_fraction


def max_rpm(reach_m: float, d_min_m: float, dt_s: float) -> float:
    """The fastest |rpm| at which a point at reach_m [m] from the axis (the impeller's tip; the shell
    radius bounds every impeller) moves at most MAX_TIP_STEP d_min_m [m] in one step dt_s [s]. At the
    default dt = t_c/20 that is one diameter a collision time: faster, a sphere in front of the tip is
    overrun before its contact can push it away (an impact at that speed overlaps by about d/pi)."""
    return rad_s_to_rpm(MAX_TIP_STEP * d_min_m / (reach_m * dt_s))


def rpm_limit_text(rpm: float, reach_m: float, d_min_m: float, dt_s: float) -> str:
    """Why |rpm| is too fast, in one line, with the limit."""
    moved = rpm_to_rad_s(abs(rpm)) * reach_m * dt_s / d_min_m
    return (f"the impeller's tip (r = {reach_m:g} m) would move {moved:.3g} of the smallest diameter "
            f"({d_min_m:g} m) in a step of {dt_s:.4g} s; at most {MAX_TIP_STEP:g} is allowed, i.e. "
            f"|rpm| <= {max_rpm(reach_m, d_min_m, dt_s):.0f}")


def _require(ok: bool, key: str, value, allowed: str) -> None:
    if not ok:
        raise ConfigError(f"'{key}' = {value!r}: {allowed}")


def _positive(obj, prefix: str, *names: str) -> None:
    for name in names:
        value = getattr(obj, name)
        _require(math.isfinite(value) and value > 0, prefix + name, value, "must be a finite number > 0")


def _non_negative(obj, prefix: str, *names: str) -> None:
    for name in names:
        value = getattr(obj, name)
        _require(math.isfinite(value) and value >= 0, prefix + name, value, "must be a finite number >= 0")


def validate(c: Config) -> None:
    """Check ranges and cross-field consistency; raise ConfigError naming the first bad key."""
    s, imp, p, num, pro, out = c.shell, c.impeller, c.particles, c.numerics, c.protocol, c.output
    _positive(s, "shell.", "radius_m", "height_m")
    _require(imp.type in IMPELLERS, "impeller.type", imp.type, f"allowed: {', '.join(IMPELLERS)}")
    _require(math.isfinite(imp.rpm), "impeller.rpm", imp.rpm, "must be a finite number")
    _require(imp.direction in (1, -1), "impeller.direction", imp.direction, "allowed: 1 (anticlockwise), -1")
    _require(1 <= imp.blade_arms <= 8, "impeller.blade_arms", imp.blade_arms, "allowed: 1 to 8")
    _positive(imp, "impeller.", "blade_height_m", "blade_thickness_m")
    _non_negative(imp, "impeller.", "blade_span_m", "blade_wall_clearance_m",
                  "blade_floor_clearance_m", "disc_radius_m")
    tip = imp.blade_tip_radius(s.radius_m)
    _require(tip <= s.radius_m, "impeller.blade_span_m" if imp.blade_span_m > 0 else "impeller.blade_wall_clearance_m",
             imp.blade_span_m or imp.blade_wall_clearance_m, f"the blade (tip radius {tip:g} m) must fit in the shell (radius {s.radius_m:g} m)")
    _require(tip > imp.blade_thickness_m, "impeller.blade_wall_clearance_m", imp.blade_wall_clearance_m,
             "leaves no blade: the tip radius must exceed the blade thickness")
    _require(imp.blade_floor_clearance_m + imp.blade_height_m <= s.height_m, "impeller.blade_height_m",
             imp.blade_height_m, f"blade top must be below the shell top ({s.height_m:g} m)")
    _require(0 < imp.disc_radius(s.radius_m) <= s.radius_m, "impeller.disc_radius_m", imp.disc_radius_m,
             f"must be in (0, shell.radius_m = {s.radius_m:g}]")
    _require(imp.type != "mesh" or imp.mesh_path != "", "impeller.mesh_path", imp.mesh_path,
             "impeller.type = \"mesh\" needs a mesh file (STL, OBJ or PLY), e.g. \"meshes/pitched-3.stl\"")
    _require(math.isfinite(imp.mesh_scale) and imp.mesh_scale > 0, "impeller.mesh_scale", imp.mesh_scale,
             "must be a finite number > 0 (the mesh's length unit in m, e.g. 0.001 for mm)")
    for axis in "xyz":
        value = getattr(imp, f"mesh_offset_{axis}_m")
        _require(math.isfinite(value), f"impeller.mesh_offset_{axis}_m", value, "must be a finite number [m]")
    _positive(p, "particles.", "diameter_min_m", "diameter_max_m", "density_kg_m3", "bed_depth_m")
    _require(p.diameter_max_m >= p.diameter_min_m, "particles.diameter_max_m", p.diameter_max_m,
             f"must be >= particles.diameter_min_m = {p.diameter_min_m:g}")
    _require(p.diameter_max_m < s.radius_m, "particles.diameter_max_m", p.diameter_max_m,
             f"must be smaller than shell.radius_m = {s.radius_m:g}")
    _require(p.bed_depth_m < s.height_m, "particles.bed_depth_m", p.bed_depth_m,
             f"the bed must be shallower than the shell (shell.height_m = {s.height_m:g})")
    _require(p.count >= 0, "particles.count", p.count, "must be >= 0 (0 = from bed_depth_m)")
    _require(p.fill in FILLS, "particles.fill", p.fill, f"allowed: {', '.join(FILLS)}")
    _require(math.isfinite(p.fill_spacing) and p.fill_spacing >= 1.1, "particles.fill_spacing", p.fill_spacing,
             "must be >= 1.1 (pitch in d_max; smaller would overlap particles at the fill)")
    g = c.guards
    _require(0 < g.max_overlap_fraction <= 0.5, "guards.max_overlap_fraction", g.max_overlap_fraction, "must be in (0, 0.5]")
    _non_negative(g, "guards.", "max_speed_m_s")
    _positive(g, "guards.", "energy_tolerance")
    for kind in ("particle_particle", "particle_wall"):
        m = getattr(c.material, kind)
        prefix = f"material.{kind}."
        _positive(m, prefix, "stiffness_n_N_m", "stiffness_t_ratio")
        _non_negative(m, prefix, "friction", "damping_t_ratio")
        _require(0 < m.restitution <= 1, prefix + "restitution", m.restitution, "must be in (0, 1]")
        _require(m.damping in DAMPINGS, prefix + "damping", m.damping, f"allowed: {', '.join(DAMPINGS)}")
        _require(m.damping != "clamped" or m.restitution > math.exp(-2.0), prefix + "restitution", m.restitution,
                 f"must be > exp(-2) = {math.exp(-2.0):.4f} with damping = \"clamped\" (the least an underdamped "
                 f"non-pulling contact gives)")
    if not 0 < num.dt_fraction <= MAX_DT_FRACTION:
        t_c = smallest_collision_time(c)
        raise ConfigError(f"'numerics.dt_fraction' = {num.dt_fraction!r} asks for dt = {num.dt_fraction * t_c:.4g} s: "
                          f"must be in (0, 1/8] of the collision time t_c = {t_c:.4g} s of the smallest pair, "
                          f"i.e. dt <= {MAX_DT_FRACTION * t_c:.4g} s")
    if num.dt_s != 0:
        t_c = smallest_collision_time(c)
        _require(math.isfinite(num.dt_s) and 0 < num.dt_s <= MAX_DT_FRACTION * t_c, "numerics.dt_s", num.dt_s,
                 f"must be 0 (use numerics.dt_fraction) or in (0, t_c/8 = {MAX_DT_FRACTION * t_c:.4g} s], "
                 f"t_c = {t_c:.4g} s being the collision time of the smallest pair")
    _require(num.precision in PRECISIONS, "numerics.precision", num.precision, f"allowed: {', '.join(PRECISIONS)}")
    _require(num.arch in ARCHES, "numerics.arch", num.arch, f"allowed: {', '.join(ARCHES)}")
    _require(num.threads >= 0, "numerics.threads", num.threads, "must be >= 0 (0 = every core the process may use)")
    _positive(num, "numerics.", "skin_m")
    _require(num.max_neighbours >= 0, "numerics.max_neighbours", num.max_neighbours, "must be >= 0 (0 = automatic)")
    _require(num.reorder_every >= 0, "numerics.reorder_every", num.reorder_every, "must be >= 0 (0 = never)")
    _non_negative(pro, "protocol.", "settle_s", "spinup_revolutions", "spinup_ramp_s", "run_s")
    if imp.rpm:
        longest = 2.0 * pro.spinup_revolutions * 60.0 / abs(imp.rpm)
        _require(pro.spinup_ramp_s <= longest, "protocol.spinup_ramp_s", pro.spinup_ramp_s,
                 f"must be at most {longest:.4g} s: the ramp must end within protocol.spinup_revolutions "
                 f"at impeller.rpm = {imp.rpm:g}")
    if imp.type != "none":
        dt = dt_fraction_of(c) * smallest_collision_time(c)
        _require(abs(imp.rpm) <= max_rpm(s.radius_m, p.diameter_min_m, dt), "impeller.rpm", imp.rpm,
                 rpm_limit_text(imp.rpm, s.radius_m, p.diameter_min_m, dt))
    _require(pro.colouring in COLOURINGS, "protocol.colouring", pro.colouring, f"allowed: {', '.join(COLOURINGS)}")
    _positive(out, "output.", "frame_interval_s", "checkpoint_interval_s")
    _positive(c, "", "gravity_m_s2")
    _require(c.seed >= 0, "seed", c.seed, "must be >= 0")
