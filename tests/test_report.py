"""The run analysis and report on a synthetic run with known answers."""
import json
import math

import numpy as np
import pytest

from mixerlab.config import Config, ShellConfig
from mixerlab.frame import Frame
from mixerlab.io import RunWriter
from mixerlab.protocol import RECOLOUR, RUN
from mixerlab.reproduce import analyze


def _rigid_run(path, spin=3.0, frames=80, frame_dt=0.05):
    """A bed turning rigidly at `spin` rad/s and gaining a sine wobble in z at 2.5 Hz."""
    rng = np.random.default_rng(0)
    config = Config(shell=ShellConfig(radius_m=0.02, height_m=0.05))  # dense enough: ~30 particles per cell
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
    # rigid rotation leaves every annulus where it was: what remains is the sampling noise of ~30
    # particles per cell passing through fixed cells (a few %; a real mixing would give tens of %)
    assert abs(summary["percent_from_start_at_13_rev"]["annuli"]) < 8.0
    assert summary["percent_mixed_at_recolour"]["annuli"] < 40.0
    for name in ("report.md", "report.html", "summary.json", "table1.png", "default-cov.png",
                 "default-rate.png", "default-centroids.png", "default-omega.png"):
        assert (tmp_path / "out" / name).stat().st_size > 500, name
    page = (tmp_path / "out" / "report.html").read_text()
    assert page.count("data:image/png;base64,") == 5
    assert json.loads((tmp_path / "out" / "summary.json").read_text())[0]["impeller"] == "blade"
