"""PNG figures in the layout of the paper's Figures 4, 7, 8 and 9 and its Table 1, and the impeller
torque against time: matplotlib Figures drawn by Agg, so neither pyplot nor the caller's
matplotlib backend is touched."""
from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Circle

from mixerlab.io import read_run
from mixerlab.settings.units import rpm_to_rad_s
from mixerlab.report.measures import PAPER_COLOURINGS, PAPER_TABLE_1, TABLE_1_REVOLUTIONS, RunAnalysis

CLASS_COLOURS = ("#e6b800", "#d62728", "#7f7f7f", "#1f77b4")  # the paper's yellow, red, white, blue


def _subplots(*grid, figsize, layout=None, **kwargs):
    """A Figure of its own with an Agg canvas, and its axes (as pyplot.subplots)."""
    fig = Figure(figsize=figsize, layout=layout)
    FigureCanvasAgg(fig)
    return fig, fig.subplots(*grid, **kwargs)


def _finish(fig, ax, xlabel: str, ylabel: str, title: str, path: Path, a: RunAnalysis) -> Path:
    """Label one-panel figure's axes, add the legend and save it."""
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.legend(fontsize=8)
    return _save(fig, path, [a])


def _save(fig, path: Path, analyses: list[RunAnalysis]) -> Path:
    """Save the figure; one made from an incomplete run says so across its top."""
    short = [f"{a.name} stopped at {a.revolutions[-1]:.1f} rev" for a in analyses if not a.complete]
    if short:
        fig.suptitle("INCOMPLETE RUN: " + "; ".join(short), color="#d62728", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path


def cov_figure(a: RunAnalysis, path: Path) -> Path:
    """Figure 7: CoV against time between its segregated (top) and random (bottom) limits."""
    fig, axes = _subplots(1, len(PAPER_COLOURINGS), figsize=(10, 3.6), sharex=True)
    for ax, c in zip(axes, PAPER_COLOURINGS):
        s = a.series[c]
        ax.plot(a.t, s.cov, color="k", lw=1.4, label="CoV")
        ax.plot(a.t, s.cov_s, "--", color="#d62728", lw=1, label="segregated limit")
        ax.plot(a.t, s.cov_r, "--", color="#1f77b4", lw=1, label="random limit")
        ax.set_title(f"{a.impeller}, {c}: {s.percent_mixed[-1]:.0f} % mixed at the end")
        ax.set_xlabel("time after recolour [s]")
        ax.set_ylabel("coefficient of variation")
        top = ax.secondary_xaxis("top", functions=(lambda t: t * abs(a.rpm) / 60, lambda r: r * 60 / abs(a.rpm)))
        top.set_xlabel("revolutions")
    axes[0].legend(fontsize=8, loc="upper right")
    return _save(fig, path, [a])


def rate_figure(a: RunAnalysis, path: Path) -> Path:
    """Figure 8: mixing rate [% per revolution] against revolutions."""
    fig, ax = _subplots(figsize=(5.5, 3.6))
    for c, style in zip(PAPER_COLOURINGS, ("-", "--")):
        ax.plot(a.revolutions, a.series[c].rate_per_revolution, style, label=c)
    ax.axhline(0, color="0.6", lw=0.8)
    return _finish(fig, ax, "revolutions after recolour", "mixing rate [% mixed / rev]", f"{a.impeller}: mixing rate", path, a)


def centroid_figure(a: RunAnalysis, path: Path) -> Path:
    """Figure 9: radial position of each quadrant's centroid, in particle diameters."""
    fig, ax = _subplots(figsize=(5.5, 3.6))
    for k in range(a.centroid_radius_d.shape[1]):
        ax.plot(a.revolutions, a.centroid_radius_d[:, k], color=CLASS_COLOURS[k], label=f"quadrant {k + 1}")
    return _finish(fig, ax, "revolutions after recolour", "centroid radius [d]", f"{a.impeller}: quadrant centroids", path, a)


def omega_figure(a: RunAnalysis, path: Path) -> Path:
    """Figure 4: mean angular velocity against normalised radius, with Knight's omega_D; beside it, the
    core's (r < R/2) angular velocity against height, layer by layer of particles."""
    fig, (ax, side) = _subplots(1, 2, figsize=(9, 3.6), sharey=True, gridspec_kw={"width_ratios": [3, 2]})
    ok = np.isfinite(a.omega)
    spin = rpm_to_rad_s(abs(a.rpm))
    ax.plot(a.omega_r[ok], a.omega[ok], "o-", ms=3, color="k", label=f"particles (last {a.omega_window_s:.1f} s)")
    for axis in (ax, side):
        axis.axhline(a.knight_omega, ls="--", color="#d62728", label=r"Knight $\omega_D=\sqrt{7g/9R}$")
        axis.axhline(spin, ls=":", color="0.4", label="impeller")
    ax.set_xlim(0, 1)
    if a.core_layers is not None:
        omega = a.core_layers[0]
        layers = np.flatnonzero(np.isfinite(omega))
        side.plot(layers + 0.5, omega[layers], "s-", ms=3, color="k")
    side.set_xlabel("height of the centre [d], core r < R/2")
    side.set_ylabel(r"$\omega$ [rad/s]")
    side.set_title("the core (r < R/2), layer by layer")
    side.grid(alpha=0.3)
    return _finish(fig, ax, "r / R", r"$\omega$ [rad/s]", f"{a.impeller}: angular velocity profile", path, a)


def first_layer_figure(a: RunAnalysis, path: Path) -> Path:
    """The core's first layer of particles against revolutions: its spin about r (rolling between the
    floor and the bed), the second layer's omega over Knight's omega_D, and the floor it covers."""
    layer = a.first_layer
    fig, (ax, right) = _subplots(1, 2, figsize=(9, 3.6))
    ax.plot(a.revolutions, layer.spin, color="k", label="first layer: spin about r")
    ax.axhline(0, color="0.6", lw=0.8)
    right.plot(a.revolutions, layer.omega_second / a.knight_omega, color="#1f77b4",
               label=r"second layer: $\omega / \omega_D$")
    right.plot(a.revolutions, layer.cover, color="#d62728", label="first layer: floor covered")
    right.set(xlabel="revolutions after recolour", ylim=(0, 1.05))
    right.legend(fontsize=8)
    right.grid(alpha=0.3)
    return _finish(fig, ax, "revolutions after recolour", "spin [rad/s]",
                   f"{a.impeller}: the core's first layer (r < R/2)", path, a)


def torque_figure(a: RunAnalysis, path: Path) -> Path:
    """The impeller torque against time (each frame's mean over the interval before it), with the
    recolour and the run-stage mean marked."""
    load = a.load
    fig, ax = _subplots(figsize=(5.5, 3.6))
    ax.step(load.t, load.torque, where="pre", color="k", lw=1, label="torque (mean over each frame interval)")
    ax.axvline(load.recolour_s, ls=":", color="0.4", label="recolour")
    ax.hlines(load.mean_torque, load.recolour_s, load.t[-1], colors="#d62728", linestyles="--",
              label=f"run-stage mean {load.mean_torque:.3g} N m ({load.mean_power:.3g} W)")
    ax.axhline(0, color="0.6", lw=0.8)
    return _finish(fig, ax, "time [s]", "impeller torque [N m]", f"{a.impeller}: impeller torque", path, a)


def table1_figure(analyses: list[RunAnalysis], path: Path) -> Path:
    """Table 1: % mixed after 13 revolutions, ours beside the paper's."""
    labels, ours, paper = [], [], []
    for a in analyses:
        for c in PAPER_COLOURINGS:
            labels.append(f"{a.impeller}\n{c}")
            ours.append(a.percent_mixed_at(c))
            paper.append(PAPER_TABLE_1.get((a.impeller, c), np.nan))
    x = np.arange(len(labels))
    fig, ax = _subplots(figsize=(max(4.5, 1.5 * len(labels)), 3.6))
    ax.bar(x - 0.2, ours, 0.4, label="MixerLab", color="#1f77b4")
    ax.bar(x + 0.2, paper, 0.4, label="Sinnott & Cleary (2003)", color="0.7")
    for xi, v in zip(x, ours):
        ax.text(xi - 0.2, v + 1, f"{v:.0f}", ha="center", fontsize=8)
    ax.set_xticks(x, labels)
    ax.set_ylabel(f"% mixed after {TABLE_1_REVOLUTIONS:.0f} rev")
    ax.set_ylim(0, 110)
    ax.legend(fontsize=8)
    return _save(fig, path, analyses)


def snapshot_figure(a: RunAnalysis, path: Path, revolutions=(0.0, 1.0, 3.0, 6.0, 13.0)) -> Path:
    """Figures 2 and 5: the first quadrant alone, seen from above and from the side, at a few
    revolutions after the recolour, each particle coloured by its height at the recolour (blue at the
    floor, red at the surface), so the quadrant's lateral and vertical dispersion shows."""
    run = read_run(a.path)
    mine = a.quadrant_labels == 0
    k0 = a.recolour_frame
    height_mm = 1e3 * run.frame(k0).x[mine, 2]  # only the frames drawn are read
    shown = sorted({a.index_at(r) for r in revolutions})
    R_mm = 1e3 * a.shell_radius_m
    fig, axes = _subplots(2, len(shown), figsize=(2.6 * len(shown) + 1.2, 5.6), squeeze=False,
                          gridspec_kw={"height_ratios": (1.0, 0.55)}, layout="constrained")
    for col, k in enumerate(shown):
        frame = run.frame(k0 + k)
        x = 1e3 * frame.x[mine]
        top, side = axes[0, col], axes[1, col]
        dots = top.scatter(x[:, 0], x[:, 1], c=height_mm, cmap="jet", s=1.5, lw=0)
        top.add_patch(Circle((0, 0), R_mm, fill=False, color="0.3", lw=0.8))
        if a.impeller == "blade":
            angle = float(frame.impeller_angle)
            top.plot([-R_mm * np.cos(angle), R_mm * np.cos(angle)], [-R_mm * np.sin(angle), R_mm * np.sin(angle)],
                     color="k", lw=2)
        top.set(xlim=(-R_mm, R_mm), ylim=(-R_mm, R_mm), aspect="equal", title=f"{a.revolutions[k]:.1f} rev",
                xticks=[], yticks=[])
        side.scatter(x[:, 0], x[:, 2], c=height_mm, cmap="jet", s=1.5, lw=0)
        side.set(xlim=(-R_mm, R_mm), ylim=(0, max(1.5 * float(height_mm.max()), 1.0)), xlabel="x [mm]")
        side.set_ylabel("z [mm]" if col == 0 else "")
    fig.colorbar(dots, ax=axes.ravel().tolist(), label="height at the recolour [mm]", shrink=0.8)
    title = f"{a.impeller}: the first quadrant, from above and from the side"
    if not a.complete:
        title += f"\n(INCOMPLETE RUN: stopped at {a.revolutions[-1]:.1f} rev)"  # its own line: fits two panels
    fig.suptitle(title, color="k" if a.complete else "#d62728", fontsize=10)
    fig.savefig(path, dpi=110)
    return path


def run_figures(a: RunAnalysis, out: Path) -> dict[str, Path]:
    """All per-run figures into out/, named <run>-<figure>.png."""
    out.mkdir(parents=True, exist_ok=True)
    stem = a.name
    figures = {"Figure 7 (CoV)": cov_figure(a, out / f"{stem}-cov.png"),
               "Figure 8 (mixing rate)": rate_figure(a, out / f"{stem}-rate.png"),
               "Figure 9 (centroids)": centroid_figure(a, out / f"{stem}-centroids.png"),
               "Figure 4 (omega(r))": omega_figure(a, out / f"{stem}-omega.png"),
               "The core's first layer (rolling under the bed)": first_layer_figure(a, out / f"{stem}-first-layer.png"),
               "Figures 2 and 5 (one quadrant by height)": snapshot_figure(a, out / f"{stem}-snapshots.png")}
    if a.load is not None:  # run files written before the torque was recorded have none
        figures["Impeller torque"] = torque_figure(a, out / f"{stem}-torque.png")
    return figures
