"""The host side of a Simulator that reads and sets its state between steps: frames, diagnostics,
the impeller's torque and power means, the max-overlap window, labels, and save/load of the whole
state for checkpoints (bit for bit). A base of Simulator (engine/simulator.py)."""
from __future__ import annotations

import math

import numpy as np

from mixerlab.engine import bulk, runtime
from mixerlab.engine.errors import SimulationError
from mixerlab.engine.fields import LIST_AXIS, Control
from mixerlab.engine.saved_lists import half_lists, slots_needed
from mixerlab.model.frame import Frame
from mixerlab.kernels import status as st


class Readout:
    """State readout and persistence of Simulator (see the module docstring)."""

    # ----- control and output -------------------------------------------------------------
    def set_rpm(self, rpm: float) -> None:
        """Set the impeller speed [rev/min] (takes effect at the next step; no recompile)."""
        if not math.isfinite(rpm):
            raise ValueError(f"rpm = {rpm!r}: must be a finite number")
        self.control.rpm = float(rpm)

    def frame(self) -> Frame:
        """A Frame of numpy copies, particles in scene order."""
        order = self._scene_order()
        x, v, omega = (a[order] for a in self._read(self.state, "x", "v", "omega").values())
        return Frame(t=self.t, step=self.steps, x=x, v=v, omega=omega, radius=self.scene.radius.copy(),
                     labels=self.labels.copy(), impeller_angle=self.control.angle, rpm=self.control.rpm)

    def diagnostics(self) -> dict:
        """kinetic_energy [J] (translational + rotational), potential_energy [J] (gravity, zero at
        the origin), impeller_work [J] (done on the particles since the start), max_overlap (largest
        overlap / contact diameter since the last take_max_overlap; reading does not reset it),
        contacts (particle pairs touching), dt_over_tc, steps_per_second (wall clock of step()),
        mesh_contacts_dropped (a mesh impeller's contacts beyond a particle's slots, since the start)."""
        s = self.state
        m = self.scene.mass[self._ids]
        r = self.scene.radius[self._ids]
        x, v, w = (a.astype(np.float64) for a in self._read(s, "x", "v", "omega").values())
        ke = 0.5 * float(np.sum(m * np.sum(v * v, axis=1))) + 0.5 * float(np.sum(0.4 * m * r * r * np.sum(w * w, axis=1)))
        pe = -float(np.sum(m * (x @ np.asarray(self.scene.gravity, float))))
        return {
            "kinetic_energy": ke,
            "potential_energy": pe,
            "impeller_work": self._impeller_work(),
            "max_overlap": self.max_overlap(),
            "contacts": int(s.touching.to_numpy().sum()),
            "dt_over_tc": self.dt / self.t_c,
            "steps_per_second": self._wall_steps / self._wall_seconds if self._wall_seconds > 0 else 0.0,
            "neighbour_slots": s.slots,
            "mesh_contacts_dropped": int(s.mesh.dropped.to_numpy().sum()) if hasattr(s, "mesh") else 0,
            "rebuilds": self._rebuilds,
        }

    def take_impeller_means(self) -> tuple[float, float]:
        """Mean impeller torque [N m] and power [W] since the previous call (or the start), then reset.

        The torque is about +z: what the motor supplies to turn the impeller against the particles
        (minus their torque on it), so it is positive when they resist an impeller turning at +rpm,
        and it is there at rest too (the bed's static load). The power is the work the impeller
        does on the particles per second (torque x spin). Both are 0 when no step was taken since."""
        s = self.state
        impulse = float(s.angular_impulse.to_numpy().sum())
        work = float(s.work.to_numpy().sum())
        elapsed = (self.steps - self._means_step) * self.dt
        self._work_taken += work
        bulk.fill(s, {"work": 0, "angular_impulse": 0})
        self._means_step = self.steps
        return (impulse / elapsed, work / elapsed) if elapsed > 0 else (0.0, 0.0)

    def max_overlap(self) -> float:
        """Largest overlap / contact diameter since the last take_max_overlap."""
        return max(self._overlap_taken, float(self.state.worst.to_numpy().max(initial=0.0)))

    def take_max_overlap(self) -> float:
        """Largest overlap / contact diameter since the previous call, and start a new window."""
        worst = self.max_overlap()
        self._overlap_taken = 0.0
        self.state.worst.fill(0)
        return worst

    def _impeller_work(self) -> float:
        """Work done by the impeller on the particles since the start [J] (summed in a fixed order)."""
        return self._work_taken + float(self.state.work.to_numpy().sum())

    def save_state(self) -> tuple[dict, dict]:
        """Everything needed to continue this trajectory bit for bit: (arrays, meta).

        Arrays are in the internal particle order (`ids` maps it to scene order) and include the
        neighbour lists, tangential contact history and the impeller's work and angular impulse not
        yet taken; meta holds time, step, impeller and counters.
        """
        arrays = self._state_arrays()
        arrays.update(ids=self._ids.copy(), labels=self.labels.copy())
        meta = {"t": self.t, "steps": self.steps, "rebuilds": self._rebuilds, "angle": self.control.angle,
                "rpm": self.control.rpm, "direction": self.control.direction,
                "precision": self.precision, "n": self.scene.n, "means_step": self._means_step}
        return arrays, meta

    def load_state(self, arrays: dict, meta: dict) -> None:
        """Continue from `save_state()` output of a Simulator built from the same scene."""
        if int(meta["n"]) != self.scene.n or meta["precision"] != self.precision:
            raise SimulationError(f"state of {meta['n']} particles in {meta['precision']} does not fit this "
                                  f"simulator ({self.scene.n} particles in {self.precision})")
        arrays = half_lists(arrays)
        need = slots_needed(arrays, int(meta["rebuilds"]) % 2)
        if need > self.state.slots:
            self._release()
            self._allocate(math.ceil(1.25 * need))
        self._ids = np.asarray(arrays["ids"]).copy()
        self.labels = np.asarray(arrays["labels"]).copy()
        self._load_model(self.scene)
        self._restore(arrays)
        self.state.status.fill(0)
        self.state.status[st.PARTICLE] = st.NO_PARTICLE
        self.t, self.steps, self._rebuilds = float(meta["t"]), int(meta["steps"]), int(meta["rebuilds"])
        self.control = Control(float(meta["rpm"]), int(meta["direction"]), float(meta["angle"]))
        self._means_step = int(meta.get("means_step", self.steps))
        self._build_reverse()

    def set_labels(self, labels: np.ndarray) -> None:
        """Recolour: labels (N,) int in scene order."""
        labels = np.asarray(labels, dtype=np.int32)
        if labels.shape != (self.scene.n,):
            raise ValueError(f"labels has shape {labels.shape}, expected ({self.scene.n},)")
        self.labels = labels.copy()

    @property
    def ids(self) -> np.ndarray:
        """Scene index (N,) of each particle in the internal (cell-sorted) order of the fields."""
        return self._ids

    @property
    def alive(self) -> bool:
        """False once Taichi was re-initialised (other numerics settings) and freed these fields."""
        return runtime.generation() == self._generation

    def close(self) -> None:
        """Give the fields back (engine/pool.py keeps them for the next Simulator of these shapes)."""
        self._release()

    def _read(self, holder, *names: str) -> dict:
        """{name: the rows in use} of several fields of holder (State, Model or a part), in one launch."""
        return bulk.read(holder, names, self.scene.n, tuple(LIST_AXIS.get(k, 0) for k in names))

    def _write(self, holder, arrays: dict) -> None:
        """Write {name: rows} into holder's fields in one launch; the rows past them become 0."""
        bulk.write(holder, arrays, self.scene.n, tuple(LIST_AXIS.get(k, 0) for k in arrays))

    def _state_arrays(self) -> dict:
        s = self.state
        mesh = tuple(f"mesh.{name}" for name in s.mesh.PER_PARTICLE) if hasattr(s, "mesh") else ()
        arrays = self._read(s, "x", "v", "omega", "x_ref", "xi_wall", "work", "angular_impulse", "nbr", "nbr_n", "xi", *mesh)
        arrays = {k.replace(".", "_"): a for k, a in arrays.items()}  # a mesh impeller's contact slots: mesh_xi, ...
        arrays["impeller_work"] = np.array(self._work_taken)
        arrays["max_overlap"] = np.array(self.max_overlap())
        return arrays

    def _restore(self, saved: dict) -> None:
        s, n = self.state, self.scene.n
        rows = {name: saved[name] for name in ("x", "v", "omega", "x_ref", "xi_wall", "nbr_n")}
        self._work_taken = float(saved.get("impeller_work", 0.0))
        self._overlap_taken = float(saved.get("max_overlap", 0.0))
        for name in ("work", "angular_impulse"):  # absent from states saved before the torque was kept
            rows[name] = saved[name] if name in saved else np.zeros(n)
        rows["worst"] = np.zeros(n, self._np_fp)
        for name, dtype in (("nbr", np.int32), ("xi", self._np_fp)):  # (2, n, K', ...) cut or padded to the K slots
            field, have = getattr(s, name), saved[name]
            rows[name] = np.zeros((2, min(n, field.shape[1]), field.shape[2]) + have.shape[3:], dtype)
            k = min(have.shape[2], field.shape[2])
            rows[name][:, :have.shape[1], :k] = have[:, :, :k]
        if hasattr(s, "mesh"):  # a state saved without a mesh (another impeller) starts with no mesh contacts
            for name in s.mesh.PER_PARTICLE:
                shape = bulk.rows_shape(getattr(s.mesh, name), n)
                kept = saved.get(f"mesh_{name}")
                rows[f"mesh.{name}"] = kept if kept is not None and kept.shape == shape else np.zeros(shape)
        self._write(s, rows)
        bulk.fill(s, {"touch": -1, "wall_touch": -1})  # every slot may hold a spring
