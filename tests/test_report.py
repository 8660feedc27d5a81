"""The run analysis and report on a synthetic run with known answers."""
import json
import math

import numpy as np
import pytest

from mixerlab.settings.config import Config, ProtocolConfig, ShellConfig
from mixerlab.model.frame import Frame
from mixerlab.io import RunWriter
from mixerlab.protocol import RECOLOUR, RUN
from mixerlab.report.measures import analyze_run
from mixerlab.report.reproduction import analyze


def _rigid_run(path, spin=3.0, frames=80, frame_dt=0.05, protocol=ProtocolConfig()):
    """A bed turning rigidly at `spin` rad/s and gaining a sine wobble in z at 2.5 Hz, written as a
    run of `protocol` (the default protocol runs 10.3 s, so 4 s of frames make an incomplete run)."""
    rng = np.random.default_rng(0)
    config = Config(shell=ShellConfig(radius_m=0.02, height_m=0.05), protocol=protocol)  # ~30 particles per cell
    R = config.shell.radius_m
    n = 6000
    r = R * np.sqrt(rng.uniform(0, 0.95, n))
    phi = rng.uniform(0, 2 * np.pi, n)
    z = rng.uniform(0.001, 0.025, n)
    radius = np.full(n, 0.00075)
    with RunWriter(path, radius=radius, parameters=config.to_dict(), provenance={"version": "test"},
                   observables=["stage"]) as w:
        for k in range(frames):
            t = k * frame_dt
            a = phi + spin * t
            x = np.column_stack([r * np.cos(a), r * np.sin(a), z]).astype(np.float32)
            v = np.column_stack([-spin * r * np.sin(a), spin * r * np.cos(a), np.zeros(n)]).astype(np.float32)
            w.write_frame(Frame(t=t, step=k, x=x, v=v, omega=np.zeros((n, 3), np.float32), radius=radius,
                                labels=np.full(n, -1, np.int32), impeller_angle=0.0, rpm=100.0),
                          {"stage": float(RECOLOUR if k == 0 else RUN)})
    return spin


def test_rigid_rotation_report(tmp_path):
    """Rigid motion keeps the colours where they were (0 % mixed from the recolour state, by both
    colourings), gives a flat omega(r) equal to the spin, and the report carries every figure."""
    spin = _rigid_run(tmp_path / "rigid.h5")
    summary = analyze(tmp_path / "rigid.h5", tmp_path / "out")
    assert summary["omega_core_rad_s"] == pytest.approx(spin, rel=1e-5)
    assert summary["knight_omega_rad_s"] == pytest.approx(math.sqrt(7 * 9.81 / (9 * 0.02)))
    # every layer of the core turns with the bed, and nothing rolls
    assert summary["core_omega_by_layer_rad_s"] == pytest.approx([spin] * 8, rel=1e-5)
    assert summary["core_spin_by_layer_rad_s"] == pytest.approx([0.0] * 8, abs=1e-12)
    analysis = analyze_run(tmp_path / "rigid.h5")
    assert analysis.first_layer.spin == pytest.approx(np.zeros(len(analysis.t)), abs=1e-12)
    assert analysis.first_layer.omega_second == pytest.approx(np.full(len(analysis.t), spin), rel=1e-5)
    # turning rigidly about the axis keeps every particle in or out of the core's first layer
    assert summary["first_layer_cover"][0] > 0 and summary["first_layer_cover"][1] == summary["first_layer_cover"][0]
    # rigid rotation leaves every annulus where it was: what remains is the sampling noise of ~30
    # particles per cell passing through fixed cells (a few %; a real mixing would give tens of %)
    assert abs(summary["percent_from_start_at_13_rev"]["annuli"]) < 8.0
    assert summary["percent_mixed_at_recolour"]["annuli"] < 40.0
    for name in ("report.md", "report.html", "summary.json", "table1.png", "default-cov.png",
                 "default-rate.png", "default-centroids.png", "default-omega.png", "default-snapshots.png",
                 "default-first-layer.png"):
        assert (tmp_path / "out" / name).stat().st_size > 500, name
    page = (tmp_path / "out" / "report.html").read_text()
    assert page.count("data:image/png;base64,") == 7
    assert json.loads((tmp_path / "out" / "summary.json").read_text())[0]["impeller"] == "blade"


def _red_pixels_on_top(path):
    from PIL import Image

    top = np.asarray(Image.open(path).convert("RGB"))[:30].astype(int)
    return int(((top[..., 0] > 180) & (top[..., 1] < 90) & (top[..., 2] < 90)).sum())


def test_an_incomplete_run_is_marked_in_every_output(tmp_path):
    """A run that stopped short says so, with the revolutions its values are at, in the JSON, the
    Markdown, the HTML and the figures; the report describes the run's own 40 mm mixer."""
    _rigid_run(tmp_path / "short.h5")
    summary = analyze(tmp_path / "short.h5", tmp_path / "short")
    assert summary["complete"] is False and summary["status"].startswith("INCOMPLETE")
    assert summary["end_s"] == pytest.approx(3.95) and summary["protocol_end_s"] == pytest.approx(10.2)
    assert summary["table_1_at_revolutions"] == pytest.approx(3.95 * 100 / 60)
    md = (tmp_path / "short" / "report.md").read_text()
    assert "**INCOMPLETE: the run stopped at t = 3.950 s of 10.200 s" in md and "| 6.6 | INCOMPLETE |" in md
    assert "shell 40 mm across and 50 mm tall" in md and "140 mm" not in md
    assert "<strong>INCOMPLETE" in (tmp_path / "short" / "report.html").read_text()
    end = 79 * 0.05
    _rigid_run(tmp_path / "done.h5", protocol=ProtocolConfig(settle_s=0.0, spinup_revolutions=0.0, run_s=end))
    done = analyze(tmp_path / "done.h5", tmp_path / "done")
    assert done["complete"] is True and "INCOMPLETE" not in (tmp_path / "done" / "report.md").read_text()
    for name in ("default-cov.png", "default-rate.png", "table1.png"):
        assert _red_pixels_on_top(tmp_path / "short" / name) > 50, name  # the red INCOMPLETE banner
        assert _red_pixels_on_top(tmp_path / "done" / name) == 0, name
