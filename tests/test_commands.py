"""mixerlab analyze / reproduce / bench on the command line (exit codes, outputs, reuse of runs)."""
import json
import shutil

import pytest

from mixerlab.cli import main

pytestmark = pytest.mark.slow  # over 10 s each on the project's 2-core machine (the fast subset leaves them out)


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("smoke") / "smoke.h5"
    assert main(["run", "smoke", "--out", str(out), "--quiet"]) == 0
    return out


def test_analyze_writes_figures_and_prints_json(smoke_run, tmp_path, capsys):
    assert main(["analyze", str(smoke_run), "--out", str(tmp_path / "rep"), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["impeller"] == "blade" and set(summary["percent_mixed_at_13_rev"]) == {"quadrants", "annuli"}
    # the smoke run stirs 0.1 s at 187 rpm (0.31 rev, frames 0.031 rev apart), short of 13 rev: Table 1
    # takes its last frame, and the blade has mixed the quadrants since the recolour (measured +6 points)
    assert summary["table_1_at_revolutions"] == summary["revolutions_after_recolour"]
    assert summary["revolutions_after_recolour"] == pytest.approx(0.1 * 187 / 60, abs=0.0312)
    mixed = summary["percent_mixed_at_13_rev"]
    assert mixed == summary["final_percent_mixed"]
    assert mixed["quadrants"] > summary["percent_mixed_at_recolour"]["quadrants"]
    assert summary["percent_from_start_at_13_rev"]["quadrants"] > 0
    assert (tmp_path / "rep" / "report.html").stat().st_size > 10_000
    assert sorted(p.name for p in (tmp_path / "rep").glob("*.png")) == [
        "smoke-centroids.png", "smoke-cov.png", "smoke-first-layer.png", "smoke-omega.png", "smoke-rate.png",
        "smoke-snapshots.png", "smoke-torque.png", "table1.png"]


def test_reproduce_reuses_complete_runs(smoke_run, tmp_path, capsys):
    runs = tmp_path / "runs"
    runs.mkdir()
    for impeller in ("blade", "disc"):
        shutil.copy(smoke_run, runs / f"fast-{impeller}-quadrants.h5")
    assert main(["reproduce", "--runs", str(runs), "--out", str(tmp_path / "rep"), "--quiet",
                 "--bed-cache", str(tmp_path / "beds")]) == 0
    report = (tmp_path / "rep" / "report.md").read_text()
    assert "## Table 1" in report and "| blade quadrants |" in report
    assert len(json.loads((tmp_path / "rep" / "summary.json").read_text())) == 2


def test_bad_inputs_exit_2_with_one_line(tmp_path, capsys):
    assert main(["analyze", str(tmp_path / "missing.h5")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "missing.h5' not found" in err[0]
    assert main(["bench", "accuracy", "--factors", "nonsense"]) == 2
    assert "'nonsense' is not one of" in capsys.readouterr().err
    assert main(["serve", "no-such-preset"]) == 2
    assert "preset: file 'no-such-preset' not found" in capsys.readouterr().err


@pytest.mark.parametrize("name, content", [("empty.h5", b""), ("text.h5", b"not hdf5\n"), ("hdf5.h5", None),
                                           ("smoke.toml", b"[shell]\nradius_m = 0.02\n")])
def test_analyze_refuses_what_is_not_a_run_file_in_one_line(tmp_path, capsys, name, content):
    import h5py

    path = tmp_path / name
    if content is None:
        h5py.File(path, "w").close()  # a valid HDF5 file that is no run file
    else:
        path.write_bytes(content)
    assert main(["analyze", str(path), "--out", str(tmp_path / "rep")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"run file '{path}'" in err[0] and "Traceback" not in err[0]
    assert not (tmp_path / "rep").exists()


def test_reproduce_reuses_finished_runs_and_resumes_unfinished_ones(tmp_path, monkeypatch, capsys):
    """reproduce on two smoke-sized cases: a finished blade run is read, not rerun; an interrupted
    disc run is continued from its checkpoint to the end; one with no checkpoint is refused."""
    import os
    import signal
    import subprocess
    import sys
    import time
    from pathlib import Path

    import mixerlab.cli.reproduce
    from mixerlab.io import read_run
    from mixerlab.runner.status import run_is_complete

    presets, runs = tmp_path / "presets", tmp_path / "runs"
    presets.mkdir()
    runs.mkdir()
    smoke = (Path(mixerlab.cli.reproduce.PRESET_DIR) / "smoke.toml").read_text()
    for impeller in ("blade", "disc"):
        text = smoke.replace('name = "smoke"', f'name = "fast-{impeller}-quadrants"')
        (presets / f"fast-{impeller}-quadrants.toml").write_text(text.replace('type = "blade"', f'type = "{impeller}"'))
    monkeypatch.setattr(mixerlab.cli.reproduce, "PRESET_DIR", presets)
    blade, disc = runs / "fast-blade-quadrants.h5", runs / "fast-disc-quadrants.h5"
    assert main(["run", str(presets / "fast-blade-quadrants.toml"), "--out", str(blade), "--quiet", "--no-bed-cache"]) == 0
    finished = blade.stat().st_mtime_ns
    proc = subprocess.Popen([sys.executable, "-m", "mixerlab.cli", "run", str(presets / "fast-disc-quadrants.toml"),
                             "--out", str(disc), "--quiet", "--no-bed-cache"],
                            env=dict(os.environ, ENABLE_TAICHI_HEADER_PRINT="false"))
    deadline = time.monotonic() + 120
    while not (disc.with_suffix(".ckpt.h5").exists() and read_run(disc).n_frames >= 4):
        assert proc.poll() is None and time.monotonic() < deadline
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    assert proc.wait(timeout=60) == 130 and not run_is_complete(disc)
    stopped_at = read_run(disc).n_frames

    hidden = runs / "hidden"
    hidden.mkdir()
    os.rename(disc.with_suffix(".ckpt.h5"), hidden / "ckpt.h5")  # first without its checkpoint: refused
    assert main(["reproduce", "--runs", str(runs), "--out", str(tmp_path / "rep"), "--quiet",
                 "--bed-cache", str(tmp_path / "beds")]) == 2
    assert "is incomplete and has no checkpoint" in capsys.readouterr().err
    os.rename(hidden / "ckpt.h5", disc.with_suffix(".ckpt.h5"))
    assert main(["reproduce", "--runs", str(runs), "--out", str(tmp_path / "rep"), "--quiet",
                 "--bed-cache", str(tmp_path / "beds")]) == 0
    assert blade.stat().st_mtime_ns == finished  # reused as it was
    assert run_is_complete(disc) and read_run(disc).n_frames > stopped_at
    summary = json.loads((tmp_path / "rep" / "summary.json").read_text())
    assert [s["impeller"] for s in summary] == ["blade", "disc"] and all(s["complete"] for s in summary)


def test_analyze_takes_the_grid_cell_size(smoke_run, tmp_path, capsys):
    """The CoV grid's cell is a setting of the analysis: its size is reported, and changes the CoV."""
    covs = {}
    for d in (2.0, 5.0):
        assert main(["analyze", str(smoke_run), "--out", str(tmp_path / str(d)), "--json", "--cell-diameters", str(d)]) == 0
        summary = json.loads(capsys.readouterr().out)
        assert summary["cell_diameters"] == d
        covs[d] = summary["percent_mixed_at_recolour"]["quadrants"]
    assert covs[2.0] != covs[5.0]
    assert main(["analyze", str(smoke_run), "--cell-diameters", "0"]) == 2
    assert "--cell-diameters = 0.0: must be a number > 0" in capsys.readouterr().err
