"""`mixerlab run`: bad input, the smoke protocol into a run file, SIGKILL and SIGINT, resume bit for bit."""
import json
import os
import shutil
import signal
import subprocess
import sys
import time
import xml.etree.ElementTree as ET
from pathlib import Path
from types import SimpleNamespace

import h5py
import numpy as np
import pytest

from mixerlab.cli import main
from mixerlab.settings.config import Config
from mixerlab.io import load_checkpoint, read_run
from mixerlab.analysis.labels import colour_labels
from mixerlab.protocol import OBSERVABLES, RECOLOUR, SETTLE, STAGES
from mixerlab.runner.run import settle_line

pytestmark = pytest.mark.slow  # over 10 s each on the project's 2-core machine (the fast subset leaves them out)

PRESETS = Path(__file__).resolve().parent.parent / "presets"
SMOKE = str(PRESETS / "smoke.toml")
QUIET = ["--quiet", "--no-bed-cache"]


# Runs that step go through a fresh process: a second Simulator in one process recompiles its
# kernels (seconds), a fresh process loads them from Taichi's offline cache.
COMMAND = [sys.executable, "-m", "mixerlab.cli", "run"]
ENV = dict(os.environ, ENABLE_TAICHI_HEADER_PRINT="false")


def _run(*argv) -> subprocess.CompletedProcess:
    return subprocess.run([*COMMAND, *map(str, argv)], env=ENV, capture_output=True, text=True, timeout=300)


def _spawn(out: Path) -> subprocess.Popen:
    return subprocess.Popen([*COMMAND, SMOKE, "--out", str(out), *QUIET], env=ENV, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> Path:
    """The smoke preset's whole protocol, run without interruption."""
    out = tmp_path_factory.mktemp("reference") / "run.h5"
    done = _run(SMOKE, "--out", out, *QUIET)
    assert done.returncode == 0 and done.stderr == "", done.stderr
    return out


def _frames(path: Path) -> int:
    try:
        return read_run(path).n_frames
    except (OSError, ValueError, KeyError):  # not created yet
        return 0


def _wait_until(condition, proc: subprocess.Popen, timeout_s: float = 120.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert proc.poll() is None, f"the run ended before the test could stop it: {proc.communicate()}"
        assert time.monotonic() < deadline, "the run made no progress"
        time.sleep(0.02)


def assert_same_run(got_path: Path, want_path: Path, n_frames: int | None = None) -> None:
    """Every frame (or the first n_frames) and its observables are equal, bit for bit."""
    got, want = read_run(got_path), read_run(want_path)
    n = want.n_frames if n_frames is None else n_frames
    assert got.n_frames == n
    for name in ("steps", "times", "impeller_angle", "rpm"):
        np.testing.assert_array_equal(getattr(got, name), getattr(want, name)[:n])
    for name in OBSERVABLES:
        np.testing.assert_array_equal(got.observables[name], want.observables[name][:n])
    for name in ("positions", "velocities", "angular_velocities", "labels"):
        assert getattr(got, name).tobytes() == getattr(want, name)[:n].tobytes(), name


def assert_same_end_state(got_path: Path, want_path: Path) -> None:
    got, _ = load_checkpoint(got_path.with_suffix(".ckpt.h5"))
    want, _ = load_checkpoint(want_path.with_suffix(".ckpt.h5"))
    for name in ("x", "v", "omega", "xi", "ids", "labels"):
        assert got[name].tobytes() == want[name].tobytes(), name


def test_smoke_runs_the_whole_protocol_into_a_run_file(reference):
    config = Config.from_toml(SMOKE)
    run = read_run(reference)
    stage = run.observables["stage"].astype(int)
    assert run.n_frames >= 20 and run.steps[0] == 0
    assert run.times[-1] == pytest.approx(0.05 + 0.25 * 60 / 187 + 0.1, abs=1e-4)  # settle + spin-up + run
    assert [STAGES[s] for s in sorted(set(stage))] == list(STAGES) and (np.diff(stage) >= 0).all()
    assert run.parameters == config.to_dict()
    prov = run.provenance
    assert prov["precision"] == "float32" and prov["arch"] == "cpu" and prov["seed"] == 1 and prov["bed_cache"] == "off"
    assert prov["command_line"].startswith("mixerlab run ") and prov["version"] and prov["taichi_version"]
    assert len(prov["git_hash"]) == 40 or prov["git_hash"] == "unknown"
    settling = stage <= SETTLE
    assert (run.rpm[settling] == 0).all() and (run.impeller_angle[settling] == 0).all()
    assert (run.rpm[~settling] == config.impeller.rpm).all()
    recolour = int(np.nonzero(stage == RECOLOUR)[0][0])
    assert (run.labels[:recolour] == -1).all() and set(np.unique(run.labels[recolour:])) == {0, 1, 2, 3}
    frame = run.frame(recolour)
    want = colour_labels("quadrants", frame.x, config.shell.radius_m, 0.0, frame.impeller_angle)
    np.testing.assert_array_equal(frame.labels, want)
    assert run.observables["kinetic_energy_J"][0] == 0 and (run.observables["kinetic_energy_J"][1:] > 0).all()
    assert (run.observables["contacts"][1:] > 0).all()
    assert (run.observables["bed_depth_m"] > 0).all() and (run.observables["solids_fraction"] > 0.1).all()


def test_xdmf_sidecar_references_the_run(reference):
    root = ET.parse(reference.with_suffix(".xdmf")).getroot()
    grids = root.findall("./Domain/Grid/Grid")
    assert len(grids) == read_run(reference).n_frames
    refs = {item.text.strip() for item in root.iter("DataItem") if item.get("Format") == "HDF"}
    assert refs and all(ref.startswith(f"{reference.name}:/particles/all/") for ref in refs)


def test_sigkill_leaves_a_readable_file_and_resume_finishes_it_bit_for_bit(reference, tmp_path):
    out = tmp_path / "killed.h5"
    ckpt = out.with_suffix(".ckpt.h5")
    proc = _spawn(out)
    _wait_until(ckpt.exists, proc)
    frames_at_checkpoint = load_checkpoint(ckpt)[1]["frames"]
    _wait_until(lambda: _frames(out) >= frames_at_checkpoint + 2, proc)
    proc.kill()
    proc.wait()
    n = read_run(out).n_frames
    assert n >= frames_at_checkpoint + 2
    assert_same_run(out, reference, n_frames=n)
    assert _run(SMOKE, "--out", out, "--resume", *QUIET).returncode == 0
    assert_same_run(out, reference)
    assert_same_end_state(out, reference)


def test_ctrl_c_checkpoints_and_closes_cleanly_and_resume_is_bit_for_bit(reference, tmp_path):
    out = tmp_path / "interrupted.h5"
    proc = _spawn(out)
    _wait_until(lambda: _frames(out) >= 6, proc)
    proc.send_signal(signal.SIGINT)
    assert proc.wait(timeout=60) == 130
    stopped = read_run(out)
    with h5py.File(out, "r"):  # closed cleanly: opens without SWMR and without clearing flags
        pass
    _, meta = load_checkpoint(out.with_suffix(".ckpt.h5"))
    assert meta["state"]["steps"] >= stopped.steps[-1] and meta["stage"] in STAGES
    assert stopped.steps[-1] < read_run(reference).steps[-1]
    assert _run(SMOKE, "--out", out, "--resume", *QUIET).returncode == 0
    assert_same_run(out, reference)
    assert_same_end_state(out, reference)


def test_resume_of_a_finished_run_changes_nothing(reference, tmp_path):
    out = tmp_path / "run.h5"
    for path in (reference, reference.with_suffix(".ckpt.h5")):
        shutil.copy(path, tmp_path / path.name)
    assert _run(SMOKE, "--out", out, "--resume", *QUIET).returncode == 0
    assert_same_run(out, reference)


def test_simulation_failure_exits_1_with_the_diagnosis(tmp_path):
    out = tmp_path / "blown.h5"
    done = _run(SMOKE, "--out", out, "--set", "protocol.settle_s=0", "--set", "impeller.rpm=3500", *QUIET)  # under the tip limit (3548)
    assert done.returncode == 1 and done.stderr.startswith("mixerlab run: simulation failed: ")
    assert done.stderr.count("\n") == 1 and "particle" in done.stderr
    assert read_run(out).n_frames >= 1


def test_the_readme_first_command_says_the_smoke_bed_has_not_settled(tmp_path):
    """The smoke preset's 0.05 s settle is too short for the bed to come to rest: the first line a
    newcomer reads says so, rather than calling a falling bed twice the target depth "settled"."""
    done = _run(SMOKE, "--out", tmp_path / "smoke.h5", "--overwrite", "--no-bed-cache")
    assert done.returncode == 0, done.stderr
    lines = [line.strip() for line in done.stderr.replace("\r", "\n").split("\n") if "(target " in line]
    assert lines == ["bed after the 0.05 s settle: depth 15.12 mm (target 8.00 mm), solids fraction 0.325; not yet "
                     "settled: the smoke preset's settle stage (protocol.settle_s) is too short for the bed to come "
                     "to rest"], done.stderr


def test_a_bed_at_rest_is_called_settled():
    """At rest means a kinetic energy under 1 % of the energy of the bed's weight falling one mean diameter."""
    config = Config.from_toml(SMOKE)
    n, r, rho = 400, 0.0015, 2500.0
    scene = SimpleNamespace(radius=np.full(n, r), density=np.full(n, rho), gravity=(0.0, 0.0, -9.81))
    drop = n * 4 / 3 * np.pi * r ** 3 * rho * 9.81 * 2 * r  # [J]
    obs = {"bed_depth_m": 0.00984, "solids_fraction": 0.522}
    assert settle_line(config, scene, obs | {"kinetic_energy_J": 0.009 * drop}) == \
        "settled bed: depth 9.84 mm (target 8.00 mm), solids fraction 0.522"
    assert settle_line(config, scene, obs | {"kinetic_energy_J": 0.011 * drop}).startswith(
        "bed after the 0.05 s settle: depth 9.84 mm (target 8.00 mm), solids fraction 0.522; not yet settled")


def _tree(directory: Path) -> dict:
    return {p.relative_to(directory): p.read_bytes() for p in sorted(directory.rglob("*")) if p.is_file()}


# (name, extra files in the working directory, argv after "run", words the one line must hold)
BAD_INPUT = [
    ("unknown key", {}, [SMOKE, "--set", "impeller.rmp=60"], "did you mean 'impeller.rpm'"),
    ("wrong type", {}, [SMOKE, "--set", "impeller.rpm=fast"], "'impeller.rpm' = 'fast' must be a float"),
    ("negative size", {}, [SMOKE, "--set", "shell.radius_m=-0.02"], "'shell.radius_m' = -0.02"),
    ("zero size", {}, [SMOKE, "--set", "particles.diameter_min_m=0"], "'particles.diameter_min_m' = 0.0"),
    ("d_max < d_min", {}, [SMOKE, "--set", "particles.diameter_max_m=0.002"], ">= particles.diameter_min_m"),
    ("bed deeper than the shell", {}, [SMOKE, "--set", "particles.bed_depth_m=0.05"], "'particles.bed_depth_m'"),
    ("bed overfills the shell", {}, [SMOKE, "--set", "particles.bed_depth_m=0.025"], "'particles.bed_depth_m'"),
    ("blade wider than the shell", {}, [SMOKE, "--set", "impeller.blade_span_m=0.05"], "'impeller.blade_span_m'"),
    ("negative clearance", {}, [SMOKE, "--set", "impeller.blade_floor_clearance_m=-0.001"],
     "'impeller.blade_floor_clearance_m'"),
    ("rpm nan", {}, [SMOKE, "--set", "impeller.rpm=nan"], "'impeller.rpm' = nan"),
    ("rpm inf in TOML", {"inf.toml": b"[impeller]\nrpm = inf\n"}, ["inf.toml"], "'impeller.rpm' = inf"),
    ("dt above the limit", {}, [SMOKE, "--set", "numerics.dt_fraction=0.2"], "'numerics.dt_fraction' = 0.2"),
    ("unknown impeller", {}, [SMOKE, "--set", "impeller.type=paddle"], "allowed: blade, disc, mesh, none"),
    ("unknown colouring", {}, [SMOKE, "--set", "protocol.colouring=stripes"], "allowed: quadrants, annuli"),
    ("unknown fill", {}, [SMOKE, "--set", "particles.fill=poured"], "'particles.fill' = 'poured': allowed: lattice, random"),
    ("missing preset", {}, ["nope.toml"], "'nope.toml' not found"),
    ("malformed TOML", {"bad.toml": b"[shell\nradius_m = 1\n"}, ["bad.toml"], "not valid TOML"),
    ("preset not UTF-8", {"bin.toml": b"\xff\xfe[shell]\n"}, ["bin.toml"], "cannot read 'bin.toml' as UTF-8 TOML"),
    ("bad --set", {}, [SMOKE, "--set", "impeller.rpm"], "not of the form section.key=value"),
    ("output exists", {"o.h5": b"keep me"}, [SMOKE], "'o.h5' already exists"),
    ("checkpoint exists", {"o.ckpt.h5": b"keep me"}, [SMOKE], "'o.ckpt.h5' already exists"),
    ("output not .h5", {}, [SMOKE, "--out", "o.txt"], "must end in .h5"),
    ("output's folder is a file", {"f": b"keep me"}, [SMOKE, "--out", "f/o.h5"],
     "--out 'f/o.h5': its folder 'f' is a file; give a run file in a folder, or in one that can be made"),
    ("output's folder cannot be made", {"f": b"keep me"}, [SMOKE, "--out", "f/a/o.h5"],
     "--out 'f/a/o.h5': its folder 'f/a' cannot be made: 'f' is a file; give a run file in a folder, or in one"),
    ("resume in a folder that is a file", {"f": b"keep me"}, [SMOKE, "--out", "f/o.h5", "--resume"],
     "its folder 'f' is a file"),
    ("resume without a run", {}, [SMOKE, "--resume"], "run file 'o.h5' not found"),
    ("resume and overwrite", {}, [SMOKE, "--resume", "--overwrite"], "exclude each other"),
    ("unknown option", {}, [SMOKE, "--bogus"], "unrecognized arguments: --bogus"),
]


@pytest.mark.parametrize("name, files, argv, words", BAD_INPUT, ids=[b[0] for b in BAD_INPUT])
def test_bad_input_exits_2_with_one_line_and_writes_nothing(tmp_path, monkeypatch, capsys, name, files, argv, words):
    monkeypatch.chdir(tmp_path)
    for path, data in files.items():
        Path(path).write_bytes(data)
    before = _tree(tmp_path)
    out = [] if "--out" in argv else ["--out", "o.h5"]
    assert main(["run", *argv, *out, "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err and words in err, err
    assert _tree(tmp_path) == before


@pytest.mark.parametrize("other, differ", [(["--set", "seed=2"], "seed = 2 here, 1 there; resume it"),
                                           ([str(PRESETS / "classroom.toml")], " more; resume it")])
def test_resume_file_from_another_preset_is_refused(reference, tmp_path, monkeypatch, capsys, other, differ):
    """Refused in one line that names the settings that differ from the run's (a few, then how many more)."""
    monkeypatch.chdir(tmp_path)
    for path in (reference, reference.with_suffix(".ckpt.h5")):
        shutil.copy(path, tmp_path / path.name)
    before = _tree(tmp_path)
    preset = other[-1:] if other[0] != "--set" else [SMOKE, *other]
    assert main(["run", *preset, "--out", "run.h5", "--resume", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "'run.h5' was started with other settings than" in err and differ in err
    assert _tree(tmp_path) == before


def test_resume_names_the_keys_a_later_mixerlab_added(reference, tmp_path, monkeypatch, capsys):
    """A run file whose parameters lack a key this MixerLab has (as one started before that key existed)
    is refused with that key named as absent there, and with what started it."""
    from mixerlab.io.provenance import run_fingerprint

    monkeypatch.chdir(tmp_path)
    shutil.copy(reference.with_suffix(".ckpt.h5"), tmp_path / "run.ckpt.h5")
    shutil.copy(reference, tmp_path / "run.h5")
    with h5py.File(tmp_path / "run.h5", "r+") as f:  # as an older MixerLab wrote it: no mesh_scale, another print
        params = json.loads(f["parameters"].attrs["config_json"])
        del params["impeller"]["mesh_scale"]
        f["parameters"].attrs["config_json"] = json.dumps(params)
        f.attrs["provenance_json"] = json.dumps(json.loads(f.attrs["provenance_json"]) | {"config_fingerprint": "0" * 20})
    assert run_fingerprint(Config.from_toml(SMOKE)) != "0" * 20
    assert main(["run", SMOKE, "--out", "run.h5", "--resume", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "impeller.mesh_scale = 1.0 here, absent there; resume it with" in err
    assert "and the MixerLab that started it (MixerLab 0.1.0" in err


def test_guard_stop_exits_1_and_keeps_the_good_frames(tmp_path, capsys):
    """A run the overlap guard stops exits 1 with the diagnosis and leaves a readable file of good frames."""
    out = tmp_path / "rpm1000.h5"
    assert main(["run", "presets/hard/rpm-1000.toml", "--out", str(out), "--quiet", "--no-bed-cache"]) == 1
    err = capsys.readouterr().err
    assert "simulation failed: overlap guard:" in err and "good frames" in err and "Traceback" not in err
    run = read_run(out)
    assert run.n_frames >= 2 and np.isfinite(run.positions[-1]).all()
