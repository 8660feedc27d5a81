"""Taichi kernels of the DEM step (installed as mixerlab.kernels).

The step (step) is one kernel of two passes: each pair of the half neighbour lists once
(contacts), then each particle's reverse pairs, boundary forces (walls) and move (integrate).
Neighbour search (neighbours) bins particles and builds the lists. Every input is an argument (the
Model and State bundles of mixerlab/engine/fields.py); nothing here calls ti.init or holds a field.
The contact law (law) is a pure function.
"""
