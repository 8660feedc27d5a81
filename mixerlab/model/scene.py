"""Scene: what is simulated, as numpy arrays and boundary specs (no Taichi here).

A Scene is built from explicit arrays with any subset of boundaries (so single collisions need no
mixer), or from a Config by filling the shell (`Scene.from_config`).
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from mixerlab.model.geometry import Blade, Disc, Shell, impeller_for
from mixerlab.settings.config import MAX_DT_FRACTION, Config, ConfigError, MaterialConfig
from mixerlab.settings.contact import collision_time, damping_ratio


_PAPER = MaterialConfig()
PER_PARTICLE = ("x", "v", "omega", "radius", "density", "labels")  # the arrays of one row a particle


@dataclass(frozen=True)
class Material:
    """Contact law of one pair kind.

    k_n [N/m]; restitution e in (0, 1]; friction mu; k_t_ratio = k_t/k_n; damping_t_ratio = zeta_t/zeta_n;
    damping: "dashpot" or "clamped", how zeta_n follows from e (settings.contact.damping_ratio).
    The defaults are MaterialConfig's (the paper's law).
    """

    k_n: float = _PAPER.stiffness_n_N_m
    restitution: float = _PAPER.restitution
    friction: float = _PAPER.friction
    k_t_ratio: float = _PAPER.stiffness_t_ratio
    damping_t_ratio: float = _PAPER.damping_t_ratio
    damping: str = _PAPER.damping

    @classmethod
    def from_config(cls, m: MaterialConfig) -> "Material":
        return cls(m.stiffness_n_N_m, m.restitution, m.friction, m.stiffness_t_ratio, m.damping_t_ratio, m.damping)

    @property
    def zeta(self) -> float:
        """Normal damping ratio zeta_n of restitution e under this damping convention."""
        return damping_ratio(self.restitution, self.damping)

    def collision_time(self, m_eff: float) -> float:
        """Duration t_c [s] of a normal impact with effective mass m_eff [kg]."""
        return collision_time(self.k_n, self.restitution, m_eff)


@dataclass(frozen=True)
class Scene:
    """Particles (positions [m], velocities [m/s], angular velocities [rad/s], radii [m],
    densities [kg/m^3], labels) plus boundaries, materials, gravity [m/s^2] and time step.

    Boundaries: `floor` (plane z = 0), `shell`, `impeller` (Blade, Disc or None). `rpm` and
    `direction` set the impeller's turning rate about +z, `angle` [rad] where it starts. `dt` [s] overrides `dt_fraction` of t_c.
    `domain_lo`/`domain_hi` [m] bound the neighbour grid; a particle leaving it stops the run.
    Guards: a contact overlapping more than `overlap_limit` of the contact diameter, or a particle
    faster than `speed_limit` [m/s] (None: automatic, see Simulator.speed_limit) stops the run;
    so do NaN and escaped particles. `guards=False` compiles these checks out (for measuring their cost).
    """

    x: np.ndarray
    v: np.ndarray
    omega: np.ndarray
    radius: np.ndarray
    density: np.ndarray
    labels: np.ndarray
    floor: bool = True
    shell: Shell | None = None
    impeller: Blade | Disc | None = None
    rpm: float = 0.0
    direction: int = 1
    angle: float = 0.0
    particle_particle: Material = Material()
    particle_wall: Material = Material()
    gravity: tuple = (0.0, 0.0, -9.81)
    dt_fraction: float = 0.05
    dt: float | None = None
    domain_lo: tuple | None = None
    domain_hi: tuple | None = None
    skin: float = 0.0003
    max_neighbours: int = 0
    reorder_every: int = 25
    overlap_limit: float = 0.10
    speed_limit: float | None = None
    guards: bool = True

    @classmethod
    def from_arrays(cls, positions, velocities=None, angular_velocities=None, radii=0.00075,
                    densities=2500.0, labels=None, **options) -> "Scene":
        """A scene from explicit arrays; scalars broadcast. Options are the other fields."""
        x = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
        n = x.shape[0]

        def per_particle(value, shape, dtype):
            arr = np.broadcast_to(np.asarray(value, dtype=dtype), shape).copy()
            return arr

        scene = cls(
            x=x.copy(),
            v=per_particle(0.0 if velocities is None else velocities, (n, 3), np.float64),
            omega=per_particle(0.0 if angular_velocities is None else angular_velocities, (n, 3), np.float64),
            radius=per_particle(radii, (n,), np.float64),
            density=per_particle(densities, (n,), np.float64),
            labels=per_particle(-1 if labels is None else labels, (n,), np.int32),
            **options,
        )
        scene.check()
        return scene

    @classmethod
    def from_config(cls, config: Config, rng: np.random.Generator | None = None) -> "Scene":
        """The mixer of `config`, filled with loose non-overlapping particles (see mixerlab.model.fill)."""
        from mixerlab.model.fill import fill_shell

        rng = rng or np.random.default_rng(config.seed)
        impeller = impeller_for(config)  # a mesh is loaded and checked once, for the fill and the scene
        x, radius = fill_shell(config, rng, impeller)
        imp = config.impeller
        shell = Shell(config.shell.radius_m, config.shell.height_m, config.shell.lid)
        num = config.numerics
        return cls.from_arrays(
            x, radii=radius, densities=config.particles.density_kg_m3, floor=True, shell=shell,
            impeller=impeller, rpm=imp.rpm, direction=imp.direction,
            particle_particle=Material.from_config(config.material.particle_particle),
            particle_wall=Material.from_config(config.material.particle_wall),
            gravity=(0.0, 0.0, -config.gravity_m_s2), dt_fraction=num.dt_fraction, dt=num.dt_s or None,
            skin=num.skin_m, max_neighbours=num.max_neighbours, reorder_every=num.reorder_every,
            overlap_limit=config.guards.max_overlap_fraction, speed_limit=config.guards.max_speed_m_s or None,
        )

    @property
    def n(self) -> int:
        return int(self.x.shape[0])

    @property
    def mass(self) -> np.ndarray:
        """Particle masses [kg]."""
        return self.density * (4.0 / 3.0) * math.pi * self.radius**3

    def collision_time(self) -> float:
        """Smallest collision time t_c [s] over the pair kinds present (lightest particles)."""
        m_min = float(self.mass.min())
        t_c = self.particle_particle.collision_time(0.5 * m_min) if self.n > 1 else math.inf
        if self.floor or self.shell is not None or self.impeller is not None:
            t_c = min(t_c, self.particle_wall.collision_time(m_min))
        return t_c

    def time_step(self) -> float:
        """dt [s]: `dt` if given, else dt_fraction * t_c. Refused above t_c / 8."""
        t_c = self.collision_time()
        dt = self.dt if self.dt is not None else self.dt_fraction * t_c
        if not (dt > 0 and dt <= MAX_DT_FRACTION * t_c * (1 + 1e-9)):
            raise ConfigError(
                f"'dt' = {dt:.4g} s: must be in (0, t_c/8 = {MAX_DT_FRACTION * t_c:.4g} s]; "
                f"the collision time of the smallest pair is t_c = {t_c:.4g} s")
        return dt

    @property
    def friction(self) -> bool:
        """True when any contact has friction (the scene then keeps tangential history)."""
        walls = self.floor or self.shell is not None or self.impeller is not None
        return self.particle_particle.friction > 0 or (walls and self.particle_wall.friction > 0)

    def domain(self) -> tuple[np.ndarray, np.ndarray]:
        """Bounds [m] of the neighbour grid: given, else the shell (twice its height when open),
        else the particles' box padded."""
        r_max = float(self.radius.max())
        if self.domain_lo is not None and self.domain_hi is not None:
            return np.asarray(self.domain_lo, float), np.asarray(self.domain_hi, float)
        if self.shell is not None:  # an open shell gets headroom: the blade's start throws a few spheres up
            R, H = self.shell.radius, self.shell.height
            top = H if self.shell.lid else 2 * H
            return np.array([-R - r_max, -R - r_max, -r_max]), np.array([R + r_max, R + r_max, top])
        lo, hi = self.x.min(axis=0), self.x.max(axis=0)
        pad = 0.5 * (hi - lo).max() + 20 * r_max
        lo, hi = lo - pad, hi + pad
        if self.floor:
            lo[2] = -r_max
        return lo, hi

    def check(self) -> None:
        """Refuse arrays that cannot be simulated (shapes, non-finite values, sizes)."""
        n = self.n
        for name, arr, shape in (("v", self.v, (n, 3)), ("omega", self.omega, (n, 3)),
                                 ("radius", self.radius, (n,)), ("density", self.density, (n,)),
                                 ("labels", self.labels, (n,))):
            if arr.shape != shape:
                raise ConfigError(f"scene: '{name}' has shape {arr.shape}, expected {shape}")
        if n == 0:
            raise ConfigError("scene: 'positions' is empty: at least one particle is needed")
        for name, arr in (("positions", self.x), ("v", self.v), ("omega", self.omega)):
            if not np.isfinite(arr).all():
                raise ConfigError(f"scene: '{name}' holds non-finite values")
        if not (self.radius > 0).all() or not (self.density > 0).all():
            raise ConfigError("scene: 'radius' and 'density' must be > 0 for every particle")
        if self.direction not in (1, -1):
            raise ConfigError(f"scene: 'direction' = {self.direction!r}: allowed 1, -1")

    def replace(self, **changes) -> "Scene":
        """A copy with some fields changed."""
        return dataclasses.replace(self, **changes)

    def first(self, count: int) -> "Scene":
        """A copy with only the first `count` particles."""
        return self.replace(**{name: getattr(self, name)[:count] for name in PER_PARTICLE})
