"""The simulation thread's half of the Controller: take the pending requests between chunks, step,
measure % mixed, publish snapshots. Only the loop thread calls these."""
from __future__ import annotations

import dataclasses
import logging
import math
import threading
import time
import traceback
from pathlib import Path

import numpy as np

from mixerlab.analysis.bed import measure_bed
from mixerlab.analysis.labels import colour_labels
from mixerlab.analysis.mixing import mixing_state
from mixerlab.engine.simulator import SimulationError
from mixerlab.model.frame import Frame
from mixerlab.protocol.schedule import motor_ramp
from mixerlab.settings.config import COLOURINGS, Config, ConfigError
from mixerlab.lab.scenes import SceneKeeper
from mixerlab.lab.snapshot import MixingCurve, Snapshot

log = logging.getLogger(__name__)

MIX_CELL_DIAMETERS = 3.5  # grid cell of the % mixed measure, in mean particle diameters
OVERLAP_WARNING = 0.05    # max overlap / d above which the status warns
_ACTIVE: list = []               # the Controller whose thread drives Taichi now (at most one)
_ACTIVE_LOCK = threading.Lock()


class SimulationLoop(SceneKeeper):
    """The loop run by Controller's thread (see lab/controller.py)."""

    # ----- the loop (simulation thread only) -----------------------------------------------
    def _main(self) -> None:
        try:
            with _ACTIVE_LOCK:
                if _ACTIVE and _ACTIVE[0] is not self:
                    raise RuntimeError("another Controller is running in this process: close it first "
                                       "(Taichi can only be driven from one thread)")
                _ACTIVE[:] = [self]
            self._build(self.config)  # runtime.init re-initialises Taichi on this thread
            while not self._stop.is_set():
                self._iterate()
        except Exception as exc:  # noqa: BLE001 - reported through the status
            self.loop_error = f"{type(exc).__name__}: {exc}"
            log.error("controller loop failed:\n%s", traceback.format_exc())
            self.phase, self.warning = "error", self.loop_error
            try:
                self._publish(force=True)
            except Exception:  # noqa: BLE001
                pass
        finally:
            self._free()
            with _ACTIVE_LOCK:
                if _ACTIVE and _ACTIVE[0] is self:
                    _ACTIVE.clear()
            self.phase = "stopped"
            with self._latest_cond:
                self._latest_cond.notify_all()

    def _free(self) -> None:
        for sim in self._sims.values():
            if sim.alive:
                sim.close()
        self._sims.clear()
        self.sim = None

    def _take(self) -> dict:
        with self._lock:
            pending, self._pending = self._pending, {}
            self._wake.clear()
        return pending

    def _requeue(self, req: dict) -> None:
        """Put taken requests back under any made since (those win; step counts add up)."""
        with self._lock:
            merged = {**req, **self._pending}
            for key in ("step", "step_default"):
                if key in req and key in self._pending:
                    merged[key] = req[key] + self._pending[key]
            self._pending = merged

    def _iterate(self) -> None:
        requests = self._take()
        if requests:
            self._apply(requests)
        if self._stop.is_set():
            return
        steps = int(requests.get("step", 0))
        if requests.get("step_default"):
            steps += requests["step_default"] * max(1, round(0.01 / self.sim.dt))
        if self.phase == "running" and not self.paused:
            self._chunk(self._chunk_steps)
            self._after_chunk()
        elif self.phase in ("running", "paused") and steps > 0:
            done = 0
            while done < steps and not self._stop.is_set():
                n = min(self._chunk_steps, steps - done)
                self._chunk(n)
                done += n
                if self.phase == "error":
                    break
            self._after_chunk(force=True)
        else:
            if requests:
                self._publish(force=True)
            elif time.perf_counter() - self._last_publish > 0.5:
                self._publish(force=True)  # keep the status fresh while idle
            self._wake.wait(0.1)

    def _apply(self, req: dict) -> None:
        """Apply requests in a fixed order: rebuild, reset, impeller, quality, rpm, colouring,
        recolour, pause."""
        chunk = self.chunks

        def note(key):
            self.applied.append((chunk, key))
            del self.applied[:-200]

        if "rebuild" in req:
            note("rebuild")
            preset, count = req["rebuild"]
            try:
                config, path = self._config_for(preset, count)
                self._build(config)
            except (ConfigError, ValueError, OSError) as exc:
                self.warning = f"rebuild refused: {exc}"
                if self.phase == "settling":
                    self._settle()  # finish the bed that the refused rebuild interrupted
            else:
                self._preset_path = path
                # what was asked before the rebuild is about the old scene, except these
                req = {k: v for k, v in req.items() if k in ("paused", "colouring", "impeller", "rpm", "quality")}
        if "reset" in req:
            note("reset")
            self._reset()
        if "impeller" in req:
            note("impeller")
            self._switch(str(req["impeller"]))
        if "quality" in req:
            note("quality")
            self.dt_fraction = float(req["quality"])
            for sim in self._sims.values():
                sim.dt = self.dt_fraction * sim.t_c
            self._step_wall = None
        if "rpm" in req:
            note("rpm")
            self.rpm = float(req["rpm"])
            if self.ramp_rpm_per_s <= 0 and self.phase in ("running", "paused", "error"):
                self.sim.set_rpm(self.rpm)
        if "colouring" in req:
            note("colouring")
            self.colouring = str(req["colouring"])
            self._label_sim()
        if "recolour" in req:
            note("recolour")
            if self.phase in ("running", "paused"):
                self._recolour()
        if "paused" in req:
            note("paused")
            self.paused = bool(req["paused"])
            if self.phase in ("running", "paused"):
                self.phase = "paused" if self.paused else "running"
            elif self.phase == "error" and not self.paused:
                self.paused = True  # a tripped guard needs a reset first

    def _config_for(self, preset, count) -> tuple[Config, Path | None]:
        """The Config of a rebuild request and the preset path it was read from."""
        path = self._preset_path
        if preset is not None:
            if preset not in self.presets:  # checked on request too (lab.controls): never a path from a client
                raise ConfigError(f"preset {preset!r} is not one this lab offers")
            path = self.presets[preset]
        overrides = list(self._overrides)
        if count is not None:
            overrides.append(f"particles.count={count}")
        if path is None:
            if count is None:
                return self.config, None
            return self.config.replace(particles=dataclasses.replace(self.config.particles, count=count)), None
        return Config.from_toml(path, overrides), Path(path)

    # ----- stepping and measuring ----------------------------------------------------------
    def _chunk(self, n: int, ramp: bool = True) -> None:
        """Step n steps (the only place the loop advances the Simulator); with `ramp`, first move
        the impeller speed toward the requested rpm by at most ramp_rpm_per_s * n * dt."""
        sim = self.sim
        n = max(1, int(n))
        if ramp and sim.control.rpm != self.rpm:
            sim.set_rpm(motor_ramp(sim.control.rpm, self.rpm, self.ramp_rpm_per_s, n * sim.dt))
        spin = abs(sim.control.spin)
        start = time.perf_counter()
        try:
            sim.step(n)
        except SimulationError as exc:
            self.phase, self.paused = "error", True
            self.warning = f"stability guard tripped, run paused (reset to go on): {exc}"
            self._publish(force=True)
            return
        wall = time.perf_counter() - start
        self._load = sim.take_impeller_means()
        self.chunks += 1
        self._t += n * sim.dt
        self._revs += spin * n * sim.dt / (2 * math.pi)
        per_step = wall / n
        # adapt: the EMA ignores one slow chunk (a first-call compile) by clamping the change
        if self._step_wall is None:
            self._step_wall = per_step
        else:
            self._step_wall = min(max(0.7 * self._step_wall + 0.3 * per_step, 0.5 * self._step_wall),
                                  2.0 * self._step_wall)
        self._chunk_steps = int(min(5000, max(1, self.chunk_s / max(self._step_wall, 1e-7))))
        self._rate.add(time.perf_counter(), sim.steps, self._t)

    def _after_chunk(self, force: bool = False) -> None:
        now = time.perf_counter()
        if self.phase != "error" and self._labels["quadrants"] is not None and (
                force or now - self._last_mix_wall >= self.mix_wall_s or self._t - self._last_mix_t >= self.mix_sim_s):
            self._measure_mixing(self._frame())
        self._publish(force=force)
        time.sleep(0.0005)  # let the server's threads have the GIL for a moment

    def _frame(self) -> Frame:
        """sim.frame() with t the controller's time, read once per (simulator, step, labels)."""
        sim = self.sim
        key = (id(sim), sim.steps, id(sim.labels), sim.control.angle)
        if self._frame_cache is None or self._frame_cache[0] != key:
            self._frame_cache = (key, dataclasses.replace(sim.frame(), t=self._t))
        return self._frame_cache[1]

    def _label_sim(self) -> None:
        """The Frame's labels: those of the colouring shown."""
        labels = self._labels[self.colouring]
        if self.sim is not None and labels is not None:
            self.sim.set_labels(labels)

    def _recolour(self) -> None:
        frame = self._frame()
        R = self.config.shell.radius_m
        depth = measure_bed(frame.x, frame.radius, R).depth_m
        self._labels = {c: colour_labels(c, frame.x, R, depth, frame.impeller_angle) for c in COLOURINGS}
        self._label_sim()
        self._revs_at_recolour = self._revs
        self._curve = ([], [], [])
        self._measure_mixing(frame)

    def _measure_mixing(self, frame: Frame) -> None:
        start = time.perf_counter()
        cell = MIX_CELL_DIAMETERS * 2.0 * float(np.mean(frame.radius))
        values = []
        for key in ("quadrants", "annuli"):
            try:
                values.append(mixing_state(frame.x, self._labels[key], cell, n_classes=4, n_shuffles=0).percent_mixed_mean)
            except (ValueError, IndexError):  # too few particles for one used cell
                values.append(float("nan"))
        revs, q, a = self._curve
        revs.append(self._revs - self._revs_at_recolour)
        q.append(values[0])
        a.append(values[1])
        self._last_mix_wall = time.perf_counter()
        self._last_mix_t = self._t
        self.timings["mixing_s"] = self._last_mix_wall - start

    # ----- publishing ----------------------------------------------------------------------
    def _status(self, diag: dict) -> dict:
        sim = self.sim
        steps_s, rtf = self._rate.rates()
        now = time.perf_counter()
        self._publishes = [p for p in self._publishes if now - p <= 2.0]
        fps = (len(self._publishes) - 1) / (self._publishes[-1] - self._publishes[0]) if len(self._publishes) > 2 else 0.0
        mean_d = 2.0 * float(np.mean(sim.scene.radius))
        warning = self.warning
        overlap = diag.get("max_overlap", 0.0)
        if not warning and overlap > OVERLAP_WARNING:
            warning = (f"large overlaps: {100 * overlap:.1f} % of d (over {100 * OVERLAP_WARNING:.0f} %): "
                       "lower the rpm or choose a finer time step")
        _, q, a = self._curve
        return {
            "phase": self.phase, "paused": self.paused, "preset": self.config.name,
            "t": self._t, "steps": sim.steps, "revolutions": self._revs,
            "revolutions_since_recolour": self._revs - self._revs_at_recolour,
            "steps_per_s": steps_s, "realtime_factor": rtf, "publish_fps": fps,
            "n": sim.scene.n, "mean_diameter_m": mean_d, "max_overlap": overlap,
            "kinetic_energy_J": diag.get("kinetic_energy", 0.0), "contacts": diag.get("contacts", 0),
            "rpm": sim.control.rpm, "target_rpm": self.rpm, "direction": self.direction,
            "impeller": self.impeller, "impeller_angle": sim.control.angle, "colouring": self.colouring,
            "dt": sim.dt, "dt_fraction": self.dt_fraction, "chunk_steps": self._chunk_steps,
            "percent_mixed_quadrants": q[-1] if q else float("nan"),
            "percent_mixed_annuli": a[-1] if a else float("nan"),
            "impeller_torque_Nm": self._load[0], "impeller_power_W": self._load[1],
            "warning": warning, "timings": dict(self.timings), "chunks": self.chunks,
        }

    def _publish(self, force: bool = False) -> None:
        now = time.perf_counter()
        if not force and now - self._last_publish < 1.0 / self.publish_hz:
            return
        sim = self.sim
        if sim is None:
            return
        self._last_publish = now
        self._publishes.append(now)
        frame = self._frame()
        diag = sim.diagnostics() if self.phase != "building" else {}
        revs, q, a = self._curve
        n = sim.scene.n
        labels = {k: (v if v is not None else np.full(n, -1, np.int32)) for k, v in self._labels.items()}
        self._seq += 1
        snap = Snapshot(seq=self._seq, frame=frame, status=self._status(diag), labels=labels,
                        curve=MixingCurve(np.array(revs), np.array(q), np.array(a)),
                        shell=sim.scene.shell, impeller=sim.scene.impeller, geometry_id=self._geometry_id)
        with self._latest_cond:
            self._latest = snap
            self._latest_cond.notify_all()
        with self._lock:
            subs = list(self._subscribers)
        for sub in subs:
            sub.offer(snap)
