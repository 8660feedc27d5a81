"""The shipped presets (TOML), the hard cases (hard/), sweep files (sweeps/) and impeller meshes
(meshes/), installed as package data of `mixerlab.presets` (see mixerlab.settings.presets)."""
