"""Trimesh meshes of the mixer, built from the same geometry the physics uses (mixerlab.model.geometry).

The impeller meshes are in the impeller's own frame (angle 0): draw them rotated about +z by
the Frame's impeller_angle. A blade is drawn as its own Blade.mesh(), the plates the physics uses.
The disc is the floor region r < radius: drawn as a thin cylinder just under z = 0 with a raised
radial stripe so its turning shows.
"""
from __future__ import annotations

import math

import numpy as np
import trimesh

from mixerlab.lab import Blade, Disc, MeshImpeller, Shell

DISC_THICKNESS_M = 0.001


def quaternion_z(angle: float) -> np.ndarray:
    """wxyz quaternion of a rotation by angle [rad] about +z."""
    return np.array([math.cos(0.5 * angle), 0.0, 0.0, math.sin(0.5 * angle)])


def disc_mesh(disc: Disc, stripe_width_m: float | None = None) -> trimesh.Trimesh:
    """A thin cylinder of the disc's radius under the floor plus a low radial stripe along +x."""
    body = trimesh.creation.cylinder(radius=disc.radius, height=DISC_THICKNESS_M, sections=96)
    body.apply_translation((0.0, 0.0, -0.5 * DISC_THICKNESS_M))
    width = stripe_width_m or 0.08 * disc.radius
    stripe = trimesh.creation.box(extents=(disc.radius, width, 0.2 * DISC_THICKNESS_M))
    stripe.apply_translation((0.5 * disc.radius, 0.0, 0.1 * DISC_THICKNESS_M))
    return trimesh.util.concatenate([body, stripe])


def impeller_mesh(impeller: Blade | Disc | None) -> trimesh.Trimesh | None:
    """The drawn impeller (None without one)."""
    if isinstance(impeller, Blade):
        return impeller.mesh()
    if isinstance(impeller, Disc):
        return disc_mesh(impeller)
    if isinstance(impeller, MeshImpeller):
        return trimesh.Trimesh(impeller.mesh.vertices, impeller.mesh.triangles, process=False)
    return None


def shell_mesh(shell: Shell, wall_m: float | None = None) -> trimesh.Trimesh:
    """The cylindrical shell as a thin tube (inner radius = shell radius) from z = 0 to its height."""
    wall = wall_m or 0.01 * shell.radius
    tube = trimesh.creation.annulus(r_min=shell.radius, r_max=shell.radius + wall, height=shell.height, sections=96)
    tube.apply_translation((0.0, 0.0, 0.5 * shell.height))
    return tube


def floor_mesh(shell: Shell) -> trimesh.Trimesh:
    """The floor z = 0 inside the shell, as a thin disc just below it."""
    floor = trimesh.creation.cylinder(radius=shell.radius, height=0.0005 * shell.radius, sections=96)
    floor.apply_translation((0.0, 0.0, -0.002 * shell.radius))
    return floor
