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

    settings = _trajectory_settings(config.to_dict())
    return digest({"version": __version__, "config": settings, "mesh": mesh_digest(config)})


def _trajectory_settings(data: dict) -> dict:
    """A resolved config's dict without what the fingerprint leaves out (output.path, threads, guards)."""
    data = json.loads(json.dumps(data))
    data.get("output", {}).pop("path", None)
    data.get("numerics", {}).pop("threads", None)
    data.pop("guards", None)
    return data


def settings_difference(started: dict, config: Config, most: int = 3) -> str:
    """In words, where config's fingerprinted settings differ from those a run was started with
    (its run file's parameters): up to `most` keys, 'KEY = HERE here, THERE there' ('absent' for a
    key one side lacks, as when a later MixerLab has added it); "" when none differ."""
    def flat(d: dict, prefix: str = "") -> dict:
        out = {}
        for key, value in d.items():
            out |= flat(value, f"{prefix}{key}.") if isinstance(value, dict) else {f"{prefix}{key}": value}
        return out

    def word(side: dict, key: str) -> str:
        return repr(side[key]) if key in side else "absent"

    here, there = flat(_trajectory_settings(config.to_dict())), flat(_trajectory_settings(started))
    keys = sorted(k for k in here.keys() | there.keys() if here.get(k, KeyError) != there.get(k, KeyError))
    words = [f"{k} = {word(here, k)} here, {word(there, k)} there" for k in keys[:most]]
    more = f" and {len(keys) - most} more" if len(keys) > most else ""
    return "; ".join(words) + more


def mesh_digest(config: Config) -> str:
    """SHA-256 (first 20 digits) of a mesh impeller's file ("" without one, or when it cannot be read):
    the same path with other triangles is another impeller."""
    if config.impeller.type != "mesh":
        return ""
    try:
        return hashlib.sha256(mesh_file(config.impeller.mesh_path).read_bytes()).hexdigest()[:20]
    except OSError:
        return ""
