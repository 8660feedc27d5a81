"""Model: what is simulated, as numpy: scene, impeller geometry, fill, frames, memory budget (no Taichi)."""
