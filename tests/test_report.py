"""The run analysis and report on a synthetic run with known answers."""
import json
import math

import numpy as np
import pytest

from mixerlab.settings.config import Config, ProtocolConfig, ShellConfig
from mixerlab.model.frame import Frame
from mixerlab.io import RunWriter, read_run
from mixerlab.protocol import RECOLOUR, RUN
from mixerlab.report.measures import PAPER_COLOURINGS, analyze_run
from mixerlab.report.reproduction import analyze

pytestmark = pytest.mark.slow  # over 10 s each on the project's 2-core machine (the fast subset leaves them out)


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


def test_rigid_rotation_report(tmp_path, drawn):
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
    # the quadrants' centroids turn with the bed, at its spin over the impeller's 100 rpm
    assert analysis.centroid_omega_ratio == pytest.approx(spin / (100 * 2 * math.pi / 60), rel=1e-5)
    assert summary["centroid_omega_over_impeller"] == pytest.approx(analysis.centroid_omega_ratio, rel=1e-12)
    assert analysis.first_layer.spin == pytest.approx(np.zeros(len(analysis.t)), abs=1e-12)
    assert analysis.first_layer.omega_second == pytest.approx(np.full(len(analysis.t), spin), rel=1e-5)
    # turning rigidly about the axis keeps every particle in or out of the core's first layer
    assert summary["first_layer_cover"][0] > 0 and summary["first_layer_cover"][1] == summary["first_layer_cover"][0]
    # rigid rotation leaves every annulus where it was: what remains is the sampling noise of ~30
    # particles per cell passing through fixed cells (a few %; a real mixing would give tens of %)
    assert abs(summary["percent_from_start_at_13_rev"]["annuli"]) < 8.0
    assert summary["percent_mixed_at_recolour"]["annuli"] < 40.0
    for name in ("report.md", "report.html", "summary.json"):
        assert (tmp_path / "out" / name).stat().st_size > 500, name
    _check_figures(drawn, analysis, spin)
    for name in drawn:
        assert (tmp_path / "out" / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
    page = (tmp_path / "out" / "report.html").read_text()
    assert page.count("data:image/png;base64,") == 7
    assert json.loads((tmp_path / "out" / "summary.json").read_text())[0]["impeller"] == "blade"


def _xy(line) -> tuple[np.ndarray, np.ndarray]:
    return np.asarray(line.get_xdata(), float), np.asarray(line.get_ydata(), float)


def _same(line, x, y):
    """The line's data is (x, y), exactly (NaN where they are NaN)."""
    lx, ly = _xy(line)
    np.testing.assert_array_equal(lx, x)
    np.testing.assert_array_equal(ly, y)


def _check_figures(drawn, a, spin):
    """Each figure of the rigid run draws the analysis' own series; rigid motion shows in them: a flat
    omega(r) at the spin, quadrant centroids at a fixed radius, nothing rolling."""
    assert set(drawn) == {f"default-{k}.png" for k in ("cov", "rate", "centroids", "omega", "first-layer",
                                                        "snapshots")} | {"table1.png"}
    cov = drawn["default-cov.png"].axes
    for ax, c in zip(cov, PAPER_COLOURINGS):
        s = a.series[c]
        _same(ax.lines[0], a.t, s.cov)
        _same(ax.lines[1], a.t, s.cov_s)
        _same(ax.lines[2], a.t, s.cov_r)
        assert ax.get_title().startswith(f"blade, {c}: {s.percent_mixed[-1]:.0f} % mixed")
    rate = drawn["default-rate.png"].axes[0]
    for line, c in zip(rate.lines, PAPER_COLOURINGS):
        _same(line, a.revolutions, a.series[c].rate_per_revolution)
    centroids = drawn["default-centroids.png"].axes[0].lines
    assert len(centroids) == 4
    for k, line in enumerate(centroids):
        _same(line, a.revolutions, a.centroid_radius_d[:, k])
        # float32 positions (ulp 2e-9 m at 0.02 m) averaged over ~1500 particles: flat to 1e-5 d
        assert np.ptp(_xy(line)[1]) < 1e-5 * _xy(line)[1][0]
    omega, core = drawn["default-omega.png"].axes[:2]
    ok = np.isfinite(a.omega)
    _same(omega.lines[0], a.omega_r[ok], a.omega[ok])
    np.testing.assert_allclose(_xy(omega.lines[0])[1], spin, rtol=1e-5)  # float32 velocities
    assert _xy(omega.lines[1])[1][0] == a.knight_omega and _xy(omega.lines[2])[1][0] == 100 * 2 * math.pi / 60
    np.testing.assert_allclose(_xy(core.lines[-1])[1], spin, rtol=1e-5)  # the core, layer by layer
    layer, right = drawn["default-first-layer.png"].axes[:2]
    _same(layer.lines[0], a.revolutions, a.first_layer.spin)
    _same(right.lines[0], a.revolutions, a.first_layer.omega_second / a.knight_omega)
    _same(right.lines[1], a.revolutions, a.first_layer.cover)
    top = drawn["default-snapshots.png"].axes[0]  # the first quadrant from above at the recolour, in mm
    x0 = read_run(a.path).frame(a.recolour_frame).x[a.quadrant_labels == 0]
    np.testing.assert_array_equal(top.collections[0].get_offsets(), 1e3 * x0[:, :2])
    ours, paper = drawn["table1.png"].axes[0].containers[:2]
    assert [bar.get_height() for bar in ours] == [a.percent_mixed_at(c) for c in PAPER_COLOURINGS]
    assert [bar.get_height() for bar in paper] == [87.0, 75.0]  # the paper's blade, Table 1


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
