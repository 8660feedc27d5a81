"""engine/bulk.py against Taichi's own per-field copies: reading the rows in use of many fields in one
launch gives what to_numpy gives, writing them leaves the rows past them zero, and a fill sets every
element; for scalar and vector fields of each dtype, particles along axis 0 or 1, and a field with
less room than the count (a frictionless scene's one-row stand-in)."""
import numpy as np
import pytest
import taichi as ti

from mixerlab.engine import bulk, runtime

N, K, USED = 64, 5, 50
NP = {ti.f32: np.float32, ti.i32: np.int32, ti.f64: np.float64}
# (dtype, shape, vector components, particle axis)
KINDS = [(ti.f32, (N,), 3, 0), (ti.i32, (2, N, K), 0, 1), (ti.i32, (2, N), 0, 1), (ti.f32, (2, N, K), 3, 1),
         (ti.f32, (N, 4), 3, 0), (ti.f64, (N,), 0, 0), (ti.f32, (1, 1), 3, 0)]


class Holder:
    """A field set as a State holds one: fields as attributes, in one tree."""

    def __init__(self):
        fb = ti.FieldsBuilder()
        self.names = []
        for k, (dtype, shape, vector, _) in enumerate(KINDS):
            f = ti.Vector.field(vector, dtype) if vector else ti.field(dtype)
            fb.dense({1: ti.i, 2: ti.ij, 3: ti.ijk}[len(shape)], shape).place(f)
            setattr(self, f"f{k}", f)
            self.names.append(f"f{k}")
        self.tree = fb.finalize()

    def full(self, name):
        return getattr(self, name).to_numpy()


@pytest.fixture(scope="module")
def holder():
    runtime.init()
    h = Holder()
    rng = np.random.default_rng(0)
    for name, (dtype, shape, vector, _) in zip(h.names, KINDS):
        getattr(h, name).from_numpy((rng.random(shape + ((vector,) if vector else ())) * 100).astype(NP[dtype]))
    return h


AXES = tuple(kind[3] for kind in KINDS)


def test_reading_many_fields_in_one_launch_gives_their_rows_in_use(holder):
    got = bulk.read(holder, tuple(holder.names), USED, AXES)
    for name, axis in zip(holder.names, AXES):
        full = holder.full(name)
        want = full[(slice(None),) * axis + (slice(0, min(USED, full.shape[axis])),)]
        assert got[name].dtype == want.dtype and np.array_equal(got[name], want), name


def test_writing_rows_leaves_the_rows_past_them_zero_and_a_fill_sets_every_element(holder):
    rows = bulk.read(holder, tuple(holder.names), USED, AXES)
    new = {name: np.arange(a.size).reshape(a.shape).astype(a.dtype) + 1 for name, a in rows.items()}
    bulk.write(holder, new, USED, AXES)
    for name, axis in zip(holder.names, AXES):
        full = holder.full(name)
        used = (slice(None),) * axis + (slice(0, new[name].shape[axis]),)
        want = np.zeros_like(full)
        want[used] = new[name]
        assert np.array_equal(full, want), name
    with pytest.raises(ValueError, match="shape"):
        bulk.write(holder, {"f0": np.zeros((USED + 1, 3))}, USED, (0,))
    bulk.fill(holder, {"f0": 0, "f1": -1, "f5": 2.5})
    assert (holder.full("f0") == 0).all() and (holder.full("f1") == -1).all() and (holder.full("f5") == 2.5).all()
    assert np.array_equal(holder.full("f2")[:, :USED], new["f2"])  # a field not named is left alone
