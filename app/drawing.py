"""Drawing a Snapshot on a viser page, shared by the live lab (app/server.py) and the replay (app/replay.py).

`SceneView` draws one mixer (shell, floor, impeller, particles) at an offset along x, sending only
what changed: the positions when the Frame's are another array, the colours when the colouring or its
labels changed, the impeller's rotation. `colours_for` and `chart_data` turn a Snapshot into the
particles' colours and the % mixed chart's columns.
"""
from __future__ import annotations

import numpy as np

from mixerlab.lab import MixingCurve, Snapshot

from .meshes import floor_mesh, impeller_mesh, quaternion_z, shell_mesh

# colour classes 0..3 (and grey for -1, not coloured yet)
QUADRANT_COLOURS = np.array([[230, 57, 70], [252, 191, 73], [42, 157, 143], [69, 123, 157]], np.uint8)
ANNULUS_COLOURS = np.array([[255, 214, 10], [247, 127, 0], [214, 40, 40], [106, 4, 15]], np.uint8)
UNCOLOURED = np.array([160, 160, 160], np.uint8)
LAYER_COLOURS = np.array([[68, 1, 84], [49, 104, 142], [53, 183, 121], [253, 231, 37]], np.uint8)  # viridis, bottom up
PALETTES = {"quadrants": QUADRANT_COLOURS, "annuli": ANNULUS_COLOURS, "layers": LAYER_COLOURS}
COLOURING_LABELS = {"quadrants": "quadrant", "annuli": "annulus", "layers": "height layer"}
SIDE_BY_SIDE_RADII = 2.4  # the distance between two mixers' axes [shell radii]


def colours_for(snap: Snapshot, colouring: str) -> np.ndarray:
    """(N, 3) uint8 particle colours of a snapshot by the labels of a colouring (quadrant, annulus
    or height layer, all fixed at the last recolour); grey before the first recolour."""
    labels = snap.labels[colouring]
    palette = PALETTES[colouring]
    out = np.empty((len(labels), 3), np.uint8)
    ok = labels >= 0
    out[ok] = palette[labels[ok] % len(palette)]
    out[~ok] = UNCOLOURED
    return out


def chart_data(*curves: MixingCurve) -> tuple[np.ndarray, ...]:
    """The % mixed chart's columns (revolutions, then quadrants and annuli of each curve), never empty:
    viser's uPlot component keeps the x range relative to the data's (min, max), (inf, -inf) for empty
    arrays, after which its x scale stays NaN for good (no line, no ticks). All curves empty: one
    point (0, NaN, ...). One curve: its own points. Several: on the union of their revolutions, each
    interpolated linearly (held at its ends; 0 where it has no point yet)."""
    filled = [c for c in curves if len(c.revolutions)]
    if not filled:
        return (np.zeros(1), *(np.full(1, np.nan) for _ in range(2 * len(curves))))
    if len(curves) == 1:
        c = curves[0]
        return c.revolutions, np.nan_to_num(c.quadrants, nan=0.0), np.nan_to_num(c.annuli, nan=0.0)
    x = np.unique(np.concatenate([c.revolutions for c in filled]))
    columns = [x]
    for c in curves:
        for values in (c.quadrants, c.annuli):
            columns.append(np.interp(x, c.revolutions, np.nan_to_num(values, nan=0.0)) if len(c.revolutions)
                           else np.zeros(len(x)))
    return tuple(columns)


class SceneView:
    """One mixer drawn in a viser scene: nodes named `prefix`/mixer/... and `prefix`/particles, placed
    at offset_x [m] along x. Call draw() from one thread (the caller holds its lock)."""

    def __init__(self, scene, prefix: str = "", offset_x: float = 0.0):
        self.scene = scene
        self.prefix = prefix
        self.position = (float(offset_x), 0.0, 0.0)
        self.cloud = None
        self.impeller = None          # the impeller mesh's handle (None without one)
        self._shell = self._floor = None
        self._geometry_id = None
        self._x = None                # the positions array the page has
        self._n = None
        self._point_size = None
        self._colour_key = None
        self.points_sent = 0          # position arrays sent (tests and benchmarks read it)

    def _set_scene(self, snap: Snapshot) -> None:
        for handle in (self._shell, self._floor, self.impeller):
            if handle is not None:
                handle.remove()
        self._shell = self._floor = self.impeller = None
        common = {"position": self.position, "cast_shadow": False, "receive_shadow": False}
        if snap.shell is not None:
            sm, fm = shell_mesh(snap.shell), floor_mesh(snap.shell)
            self._shell = self.scene.add_mesh_simple(f"{self.prefix}/mixer/shell", sm.vertices, sm.faces,
                                                     color=(170, 190, 210), opacity=0.18, side="double", **common)
            self._floor = self.scene.add_mesh_simple(f"{self.prefix}/mixer/floor", fm.vertices, fm.faces,
                                                     color=(120, 120, 130), opacity=0.5, **common)
        mesh = impeller_mesh(snap.impeller)
        if mesh is not None:
            self.impeller = self.scene.add_mesh_simple(f"{self.prefix}/mixer/impeller", mesh.vertices, mesh.faces,
                                                       color=(90, 90, 100),
                                                       wxyz=quaternion_z(snap.frame.impeller_angle), **common)
        self._geometry_id = snap.geometry_id

    def draw(self, snap: Snapshot, colouring: str) -> bool:
        """Show snap coloured by colouring; True when its geometry was new (the shell and impeller drawn)."""
        frame = snap.frame
        new_geometry = snap.geometry_id != self._geometry_id
        if new_geometry:
            self._set_scene(snap)
        colour_key = (colouring, id(snap.labels[colouring]))
        size = float(np.mean(frame.radius))
        if self.cloud is None or self._n != frame.n or self._point_size != size:
            if self.cloud is not None:
                self.cloud.remove()
            self.cloud = self.scene.add_point_cloud(
                f"{self.prefix}/particles", frame.x.astype(np.float32, copy=False), colours_for(snap, colouring),
                point_size=size, point_shape="circle", point_shading="gradient", precision="float32",
                position=self.position)
            self._n, self._point_size, self._colour_key = frame.n, size, colour_key
            self.points_sent += 1
        else:
            if frame.x is not self._x:
                self.cloud.points = frame.x.astype(np.float32, copy=False)
                self.points_sent += 1
            if colour_key != self._colour_key:
                self.cloud.colors = colours_for(snap, colouring)
                self._colour_key = colour_key
        self._x = frame.x
        if self.impeller is not None:
            self.impeller.wxyz = quaternion_z(frame.impeller_angle)
        return new_geometry
