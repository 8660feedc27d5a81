"""Taichi kernels of the DEM step (installed as mixerlab.kernels).

One kernel per phase: bin particles and build neighbour lists (neighbours), particle-particle
contact forces (contacts), boundary forces (walls), time integration (integrate). Every input is an
argument; nothing here calls ti.init or holds a field. The contact law (law) is a pure function.
"""
