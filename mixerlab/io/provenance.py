"""Provenance of a run (what made it) and config fingerprints (what it is).

`provenance()` gives the root attributes of a run file: version, git hash, Taichi version,
precision, arch, seed and command line. `digest()` hashes plain data (nested dicts of numbers and
strings) into a stable hex string; `run_fingerprint()` identifies a run's settings so a checkpoint
is only resumed by the same run.
"""
from __future__ import annotations

import hashlib
import json
import shlex
import subprocess
from pathlib import Path

from mixerlab.model.geometry import mesh_file
from mixerlab.settings.config import Config

_REPO = Path(__file__).resolve().parents[2]


def git_hash() -> str:
    """`git rev-parse HEAD` of the checkout this package runs from, or "unknown"."""
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=_REPO, capture_output=True, text=True, timeout=5)
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return out.stdout.strip() if out.returncode == 0 and out.stdout.strip() else "unknown"


def provenance(config: Config, argv: list[str]) -> dict:
    """Root attributes of a run file. argv: the command line, program name first."""
    import taichi as ti

    from mixerlab import __version__

    return {
        "version": __version__,
        "git_hash": git_hash(),
        "taichi_version": ".".join(map(str, ti.__version__)),
        "precision": config.numerics.precision,
        "arch": config.numerics.arch,
        "seed": config.seed,
        "command_line": shlex.join(argv),
        "config_fingerprint": run_fingerprint(config),
    }


def digest(data) -> str:
    """Hex SHA-256 (first 20 digits) of data as canonical JSON (sorted keys, repr floats)."""
    text = json.dumps(data, sort_keys=True, separators=(",", ":"), allow_nan=True)
    return hashlib.sha256(text.encode()).hexdigest()[:20]


def run_fingerprint(config: Config) -> str:
    """Fingerprint of everything that shapes a run's trajectory and frames.

    The whole resolved config except output.path, numerics.threads and the guards (the file name,
    the thread count and the stop limits do not change the trajectory, so a run stopped by a guard
    can be resumed with a wider one), plus the MixerLab version.
    """
    from mixerlab import __version__

    data = config.to_dict()
    del data["output"]["path"], data["numerics"]["threads"], data["guards"]
    return digest({"version": __version__, "config": data, "mesh": mesh_digest(config)})


def mesh_digest(config: Config) -> str:
    """SHA-256 (first 20 digits) of a mesh impeller's file ("" without one, or when it cannot be read):
    the same path with other triangles is another impeller."""
    if config.impeller.type != "mesh":
        return ""
    try:
        return hashlib.sha256(mesh_file(config.impeller.mesh_path).read_bytes()).hexdigest()[:20]
    except OSError:
        return ""
