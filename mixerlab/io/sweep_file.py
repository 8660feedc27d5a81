"""Sweep files: their keys, validation (one-line errors, nothing started), and the jobs they plan.
The format is described in studies/sweep.py, which runs the jobs on Dask."""
from __future__ import annotations

import itertools
import json
import re
import sys
from dataclasses import dataclass
from pathlib import Path

from mixerlab.settings.errors import UsageError
from mixerlab.settings.presets import SWEEP_DIR, resolve_preset
from mixerlab.settings.config import Config, ConfigError
from mixerlab.io.provenance import digest, run_fingerprint

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

KEYS = ("base", "seeds", "combine", "set", "axes", "reference")
COMBINES = ("cross", "zip")
SET_BY_SWEEP = ("seed", "numerics.threads", "output.path")
GUARD_STOP = "guard stop"
FINISHED = ("ok", GUARD_STOP)


@dataclass(frozen=True)
class Sweep:
    """A checked sweep file: the base preset, seeds per point, how the axes combine, overrides and axes."""

    path: Path
    base: Path
    seeds: int
    combine: str
    fixed: dict
    axes: dict
    reference: dict | None


@dataclass(frozen=True)
class Job:
    """One run of the sweep: its point (axis key -> value), seed, `--set` items, run file, config digest
    (the whole config) and trajectory fingerprint (io.provenance.run_fingerprint: the config less its
    guards, threads and output path, as `mixerlab run --resume` checks it)."""

    name: str
    point: dict
    seed: int
    base: str
    overrides: tuple
    run: str
    digest: str
    fingerprint: str

    def settings(self) -> dict:
        """The job's columns of the results table: its name, axis values and seed."""
        return {"job": self.name, **self.point, "seed": self.seed}


# ----- the sweep file ----------------------------------------------------------------------------


def resolve_sweep(text: str) -> Path:
    """A sweep file's path, or the name of a shipped one (`smoke-dt` for presets/sweeps/smoke-dt.toml)."""
    path, named = Path(text), SWEEP_DIR / f"{text}.toml"
    if path.is_file() or path.suffix == ".toml" or not named.is_file():
        return path
    return named


def flatten(table: dict, prefix: str = "") -> dict:
    """{"a": {"b": 1}} -> {"a.b": 1}: a sweep file's dotted keys (written quoted or as TOML tables), and a
    run summary's nested measures (studies.sweep)."""
    flat = {}
    for key, value in table.items():
        if isinstance(value, dict):
            flat.update(flatten(value, f"{prefix}{key}."))
        else:
            flat[prefix + key] = value
    return flat


def _check_values(where: str, table: str, values: dict, lists: bool) -> None:
    """Plain values (lists of them for axes), no key the sweep sets itself."""
    for key, value in values.items():
        if key in SET_BY_SWEEP:
            raise UsageError(f"{where}: [{table}] '{key}': set by the sweep itself (seed by 'seeds', "
                             f"numerics.threads = 1, output.path under --out)")
        if lists and not isinstance(value, list):
            raise UsageError(f"{where}: axis '{key}' = {value!r} must be a list of values")
        if lists and not value:
            raise UsageError(f"{where}: axis '{key}' is empty; give it at least one value")
        bad = [v for v in (value if lists else [value]) if not isinstance(v, (bool, int, float, str))]
        if bad:
            raise UsageError(f"{where}: [{table}] '{key}' = {bad[0]!r}: must be a number, string or boolean")


def load_sweep(text: str) -> Sweep:
    """Read and check a sweep file's keys and values (the configs they make are checked by plan)."""
    path = resolve_sweep(text)
    if not path.is_file():
        shipped = ", ".join(sorted(p.stem for p in SWEEP_DIR.glob("*.toml")))
        raise UsageError(f"sweep file '{text}' not found (give a .toml path or a shipped sweep: {shipped})")
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise UsageError(f"{path}: cannot read it as TOML: {exc}") from None
    unknown = [k for k in data if k not in KEYS]
    if unknown:
        raise UsageError(f"{path}: unknown key '{unknown[0]}'; allowed: {', '.join(KEYS)}")
    if not isinstance(data.get("base"), str):
        raise UsageError(f"{path}: 'base' must name the preset (a .toml path or a shipped preset such as smoke)")
    try:
        base = resolve_preset(data["base"]).resolve()
    except UsageError as exc:
        raise UsageError(f"{path}: base: {exc}") from None
    seeds, combine = data.get("seeds", 1), data.get("combine", "cross")
    if not isinstance(seeds, int) or isinstance(seeds, bool) or seeds < 1:
        raise UsageError(f"{path}: 'seeds' = {seeds!r} must be a whole number >= 1")
    if combine not in COMBINES:
        raise UsageError(f"{path}: 'combine' = {combine!r}; allowed: {', '.join(COMBINES)}")
    tables = {}
    for table in ("set", "axes", "reference"):
        if not isinstance(data.get(table, {}), dict):
            raise UsageError(f"{path}: '{table}' must be a table of setting = value")
        tables[table] = flatten(data.get(table, {}))
    fixed, axes, reference = tables["set"], tables["axes"], tables["reference"]
    _check_values(str(path), "set", fixed, lists=False)
    _check_values(str(path), "axes", axes, lists=True)
    both = [k for k in axes if k in fixed]
    if both:
        raise UsageError(f"{path}: '{both[0]}' is both in [set] and in [axes]; keep one")
    lengths = {len(v) for v in axes.values()}
    if combine == "zip" and len(lengths) > 1:
        raise UsageError(f"{path}: combine = 'zip' needs axes of one length; got "
                         + ", ".join(f"'{k}' {len(v)}" for k, v in axes.items()))
    sweep = Sweep(path, base, seeds, combine, fixed, axes, reference or None)
    if reference and reference not in points(sweep):
        raise UsageError(f"{path}: reference {_label(reference)} is not a point of the sweep (it needs one value "
                         f"of each axis: {', '.join(axes) or 'no axes'})")
    return sweep


def points(sweep: Sweep) -> list[dict]:
    """The sweep's points in order, each axis key -> value ([{}] without axes)."""
    if not sweep.axes:
        return [{}]
    combined = itertools.product if sweep.combine == "cross" else zip
    return [dict(zip(sweep.axes, values)) for values in combined(*sweep.axes.values())]


def _label(point: dict) -> str:
    return ", ".join(f"{k}={_text(v)}" for k, v in point.items()) or "(the base preset)"


def _text(value) -> str:
    """A value as `--set` takes it (TOML): strings quoted, booleans lower case, floats exact."""
    if isinstance(value, bool):
        return "true" if value else "false"
    return json.dumps(value) if isinstance(value, str) else repr(value)


def job_name(point: dict, seed: int) -> str:
    """The run file's stem: axis key-value pairs and the seed, e.g. numerics.dt_fraction-0.05__seed-1."""
    parts = [f"{key}-{value if isinstance(value, str) else _text(value)}" for key, value in point.items()]
    return re.sub(r"[^A-Za-z0-9.+-]", "_", "__".join([*parts, f"seed-{seed}"]))


def plan(sweep: Sweep, out: Path) -> list[Job]:
    """Every job of the sweep, each one's config built and checked first (ConfigError names the point)."""
    jobs = []
    for point in points(sweep):
        for seed in range(1, sweep.seeds + 1):
            overrides = [f"{k}={_text(v)}" for k, v in {**sweep.fixed, **point}.items()]
            overrides += [f"seed={seed}", "numerics.threads=1"]
            try:
                config = Config.from_toml(sweep.base, overrides)
            except ConfigError as exc:
                raise ConfigError(f"{sweep.path}: point {_label(point)}: {exc}") from None
            name = job_name(point, seed)
            jobs.append(Job(name, point, seed, str(sweep.base), tuple(overrides), str(out / "runs" / f"{name}.h5"),
                            digest(config.to_dict()), run_fingerprint(config)))
    names = [job.name for job in jobs]
    twice = [name for name in names if names.count(name) > 1]
    if twice:
        raise UsageError(f"{sweep.path}: two jobs would share the run file '{twice[0]}.h5' "
                         f"(a value repeated in an axis?)")
    return jobs


# ----- one job -----------------------------------------------------------------------------------
