"""Where the shipped presets are: package data of `mixerlab.presets` (the top-level presets/ folder),
found through importlib.resources, so an installed (non-editable) MixerLab finds them too."""
from __future__ import annotations

from importlib.resources import files
from pathlib import Path

from mixerlab.settings.errors import UsageError

PRESET_DIR = Path(str(files("mixerlab.presets")))
HARD_DIR = PRESET_DIR / "hard"      # the hard cases of `mixerlab.studies.stability`
SWEEP_DIR = PRESET_DIR / "sweeps"   # sweep files of `mixerlab sweep` and `mixerlab bench accuracy`
MESH_DIR = PRESET_DIR / "meshes"    # impeller meshes


def shipped_presets() -> list[str]:
    """Names of the shipped presets (e.g. smoke)."""
    return sorted(p.stem for p in PRESET_DIR.glob("*.toml"))


def resolve_preset(text: str) -> Path:
    """A preset path, or the name of a shipped preset (`smoke` for the shipped smoke.toml)."""
    path = Path(text)
    if path.is_file():
        return path
    named = PRESET_DIR / f"{text}.toml"
    if path.suffix != ".toml" and named.is_file():
        return named
    raise UsageError(f"preset: file '{text}' not found (give a .toml path or a shipped preset: "
                     f"{', '.join(shipped_presets())})")
