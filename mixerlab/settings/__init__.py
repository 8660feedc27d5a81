"""Settings: the preset schema, loading and validation, units, the shipped presets and their docs (pure Python)."""
