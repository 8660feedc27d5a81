"""Geometry of the mixer, in one place: the shell, the blade's plates (boxes in the impeller frame),
the disc, a mesh impeller, and the impeller a Config asks for. The kernels' wall constants, the fill's keep-out,
the lab's blade-intrusion check and the viewer's meshes are all built from these (numpy only).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from mixerlab.model.mesh import ImpellerMesh, MeshError, load_mesh, plates_mesh
from mixerlab.model.mesh import distance as mesh_distance
from mixerlab.settings.config import Config
from mixerlab.settings.errors import ConfigError
from mixerlab.settings.presets import MESH_DIR, PRESET_DIR

if TYPE_CHECKING:
    import trimesh


@dataclass(frozen=True)
class Shell:
    """Cylindrical shell about the z axis: radius and height [m]; `lid` closes it at z = height."""

    radius: float
    height: float
    lid: bool = False


@dataclass(frozen=True)
class Blade:
    """Blade impeller: `arms` rectangular plates through the axis, evenly spaced.

    An even number of arms is arms/2 plates spanning the diameter; an odd number is that many
    half-plates from the axis. tip_radius, height, thickness, floor_clearance in m.
    """

    arms: int = 2
    tip_radius: float = 0.068
    height: float = 0.020
    thickness: float = 0.005
    floor_clearance: float = 0.0

    @property
    def plates(self) -> int:
        return self.arms // 2 if self.arms % 2 == 0 else self.arms

    @property
    def full_plates(self) -> bool:
        """True when each plate spans the whole diameter."""
        return self.arms % 2 == 0

    @property
    def top(self) -> float:
        """The blade's highest point [m]."""
        return self.floor_clearance + self.height

    @property
    def plate_angles(self) -> tuple[float, ...]:
        """Angle [rad] of each plate's axis from the impeller's: pi/plates apart for full plates,
        2 pi/plates for half plates."""
        return tuple(k * (1.0 if self.full_plates else 2.0) * math.pi / self.plates for k in range(self.plates))

    @property
    def box(self) -> tuple[np.ndarray, np.ndarray]:
        """A plate as a box in its own frame (along its axis, across it, height) [m]: lo (3,), hi (3,).
        Along the axis from -tip (full plates) or 0 (half plates) to tip; +-thickness/2 across."""
        lo = np.array([-self.tip_radius if self.full_plates else 0.0, -0.5 * self.thickness, self.floor_clearance])
        hi = np.array([self.tip_radius, 0.5 * self.thickness, self.floor_clearance + self.height])
        return lo, hi

    def mesh(self) -> trimesh.Trimesh:
        """The plates as closed triangle boxes (12 triangles a plate) in the impeller frame [m]."""
        return plates_mesh(*self.box, self.plate_angles)

    def distance(self, x: np.ndarray, angle: float = 0.0) -> np.ndarray:
        """Distance [m] (N,) from points x (N, 3) [m] to the nearest plate of the blade turned to
        `angle` [rad] (0 inside a plate): the closest point on each box, as kernels/walls.py."""
        x = np.asarray(x, float)
        lo, hi = self.box
        dist = np.full(len(x), np.inf)
        for phi in self.plate_angles:
            c, s = math.cos(angle + phi), math.sin(angle + phi)
            q = np.stack([x[:, 0] * c + x[:, 1] * s, -x[:, 0] * s + x[:, 1] * c, x[:, 2]], axis=1)
            dist = np.minimum(dist, np.linalg.norm(q - np.clip(q, lo, hi), axis=1))
        return dist

    def footprint(self, xy: np.ndarray, margin: float) -> np.ndarray:
        """Mask (N,) of plan-view points xy (N, 2) [m] within `margin` [m] (per axis) of a plate at
        impeller angle 0: the columns the fill keeps clear up to the blade's top."""
        lo, hi = self.box
        near = np.zeros(len(xy), dtype=bool)
        for phi in self.plate_angles:
            along = xy[:, 0] * math.cos(phi) + xy[:, 1] * math.sin(phi)
            across = -xy[:, 0] * math.sin(phi) + xy[:, 1] * math.cos(phi)
            near |= (np.abs(across) < hi[1] + margin) & (along > lo[0] - margin) & (along < hi[0] + margin)
        return near


@dataclass(frozen=True)
class Disc:
    """Disc impeller: the floor region r < radius [m] turns with the impeller."""

    radius: float


@dataclass(frozen=True, eq=False)
class MeshImpeller:
    """An impeller from a closed triangle mesh (model.mesh.ImpellerMesh, in the impeller frame [m]);
    `source` names the file it came from."""

    mesh: ImpellerMesh
    source: str = ""

    @property
    def tip_radius(self) -> float:
        """The largest distance of the mesh from the axis [m]."""
        return float(np.hypot(self.mesh.vertices[:, 0], self.mesh.vertices[:, 1]).max())

    @property
    def top(self) -> float:
        """The mesh's highest point [m]."""
        return float(self.mesh.vertices[:, 2].max())

    def distance(self, x: np.ndarray, angle: float = 0.0) -> np.ndarray:
        """Distance [m] (N,) from points x (N, 3) [m] to the mesh turned to `angle` [rad] (0 inside);
        points farther than the mesh's bounding box from it get at least their box distance."""
        x = np.asarray(x, float)
        c, s = math.cos(angle), math.sin(angle)
        body = np.stack([x[:, 0] * c + x[:, 1] * s, -x[:, 0] * s + x[:, 1] * c, x[:, 2]], axis=1)
        lo, hi = self.mesh.vertices.min(axis=0), self.mesh.vertices.max(axis=0)
        dist = np.linalg.norm(body - np.clip(body, lo, hi), axis=1)  # a lower bound
        near = dist < 0.01 * float(np.linalg.norm(hi - lo)) + 1e-3
        dist[near] = mesh_distance(self.mesh, body[near])
        return dist


MESH_KIND = "mesh:"  # a shipped mesh by name: "mesh:pitched-3" is meshes/pitched-3.stl
SHIPPED_MESH_SHELL_M = 0.070  # the shipped meshes are drawn in mm for the paper presets' shell radius


def shipped_mesh_scale(shell_radius_m: float) -> float:
    """Metres per mm unit of a shipped mesh in a shell of that radius [m]: it scales with the shell."""
    return 0.001 * shell_radius_m / SHIPPED_MESH_SHELL_M


def mesh_file(text: str) -> Path:
    """A mesh path as given, else the shipped one of that relative path (presets/meshes/...)."""
    path = Path(text)
    return path if path.is_file() or path.is_absolute() else PRESET_DIR / path


def impeller_for(config: Config, kind: str | None = None) -> Blade | Disc | MeshImpeller | None:
    """The impeller of config's [impeller] table, as `kind` ("blade", "disc", "mesh", "none", or
    "mesh:NAME" for a shipped mesh scaled with the shell, see shipped_mesh_scale; default
    impeller.type), with its sizes from the shell's radius. A mesh that cannot be used is a
    ConfigError naming the setting."""
    imp, shell = config.impeller, config.shell
    kind = imp.type if kind is None else kind
    if kind == "blade":
        return Blade(imp.blade_arms, imp.blade_tip_radius(shell.radius_m), imp.blade_height_m, imp.blade_thickness_m,
                     imp.blade_floor_clearance_m)
    if kind == "disc":
        return Disc(imp.disc_radius(shell.radius_m))
    if kind == "mesh" or kind.startswith(MESH_KIND):
        shipped = kind.startswith(MESH_KIND)
        path = MESH_DIR / f"{kind[len(MESH_KIND):]}.stl" if shipped else mesh_file(imp.mesh_path)
        scale, offset = (shipped_mesh_scale(shell.radius_m), (0.0, 0.0, 0.0)) if shipped else (
            imp.mesh_scale, (imp.mesh_offset_x_m, imp.mesh_offset_y_m, imp.mesh_offset_z_m))
        if not shipped and not path.is_file():
            raise ConfigError(f"impeller.mesh_path = '{imp.mesh_path}': no such file (looked from {Path.cwd()} and "
                              f"among the shipped presets, {PRESET_DIR})")
        try:
            mesh = load_mesh(path, scale, offset, shell_radius=shell.radius_m, shell_height=shell.height_m)
        except MeshError as exc:
            raise ConfigError(str(exc)) from None
        return MeshImpeller(mesh, str(path))
    return None
