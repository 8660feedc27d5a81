"""Host transfers of many fields of one field set in one kernel launch each: the rows in use read
into numpy (`Rows.read`), written from numpy (`Rows.write`), and fields set to constants (`Fill`).

Taichi's own `to_numpy`, `from_numpy` and `fill` compile a kernel for every field they touch, about
0.1 s each cold; a Simulator touches some 40 fields, and a test suite builds many field sets. One
kernel over a group of fields compiles in a fraction of that a field (docs/PERFORMANCE.md). Each
group's kernels are made once per field set and kept with it, so a kept set (engine/pool.py) reuses them.
"""

import numpy as np
import taichi as ti

_KINDS = {ti.i32: 1, ti.f64: 2}  # which buffer a field's values travel in; 0: f32


def _vector(f) -> int:
    """Components of a vector field's element; 0 for a scalar field."""
    return f.n if isinstance(f, ti.MatrixField) else 0


def rows_shape(f, n: int, axis: int = 0) -> tuple:
    """The numpy shape of field f's first n rows along axis (fewer where it has less room; a
    vector's components last)."""
    shape = tuple(min(n, size) if d == axis else size for d, size in enumerate(f.shape))
    return shape + ((_vector(f),) if _vector(f) else ())


@ti.func
def _flat(I, axis: ti.template(), rows, shape: ti.template()):
    """Index of element I in the C-order array of shape `shape` with `rows` along `axis`."""
    at = 0
    for d in ti.static(range(len(shape))):
        if ti.static(d == axis):
            at = at * rows + I[d]
        else:
            at = at * shape[d] + I[d]
    return at


@ti.data_oriented
class Rows:
    """Fields of one set, each with the axis that numbers particles (0, or 1 for the (2, N, ...)
    lists); read and write move the first `rows` along it (n, or fewer where a field has less room)."""

    def __init__(self, fields: tuple, axes: tuple):
        self.fields, self.axes = fields, axes
        self.kinds = tuple(_KINDS.get(f.dtype, 0) for f in fields)
        self.vectors = tuple(_vector(f) for f in fields)

    def _layout(self, n: int):
        rows = np.array([min(n, f.shape[a]) for f, a in zip(self.fields, self.axes)], np.int32)
        shapes = [rows_shape(f, n, a) for f, a in zip(self.fields, self.axes)]
        sizes = [int(np.prod(s)) for s in shapes]
        offsets, totals = np.zeros(len(sizes), np.int32), [0, 0, 0]
        for e, (kind, size) in enumerate(zip(self.kinds, sizes)):
            offsets[e], totals[kind] = totals[kind], totals[kind] + size
        buffers = [np.zeros(max(t, 1), dtype) for t, dtype in zip(totals, (np.float32, np.int32, np.float64))]
        return rows, shapes, sizes, offsets, buffers

    def read(self, n: int) -> list[np.ndarray]:
        """Each field's first rows along its axis, as numpy arrays (a vector's components last)."""
        rows, shapes, sizes, offsets, buffers = self._layout(n)
        self._move(True, rows, offsets, *buffers)
        return [buffers[k][o:o + size].reshape(shape) for k, o, size, shape in zip(self.kinds, offsets, sizes, shapes)]

    def write(self, n: int, arrays) -> None:
        """Write each array into its field's first rows (as read returns them); the rows past them become 0."""
        rows, shapes, sizes, offsets, buffers = self._layout(n)
        for k, o, size, shape, a in zip(self.kinds, offsets, sizes, shapes, arrays):
            a = np.asarray(a)
            if a.shape != shape:
                raise ValueError(f"an array of shape {a.shape} for rows of shape {shape}")
            buffers[k][o:o + size] = a.ravel()
        self._move(False, rows, offsets, *buffers)

    @ti.kernel
    def _move(self, out: ti.template(), rows: ti.types.ndarray(ndim=1), offsets: ti.types.ndarray(ndim=1),
              b0: ti.types.ndarray(ndim=1), b1: ti.types.ndarray(ndim=1), b2: ti.types.ndarray(ndim=1)):
        """out: each field's rows in use into its buffer (b0 f32, b1 i32, b2 f64) at its offset; else the
        buffers into the fields, and the rows past them zeroed."""
        for e in ti.static(range(len(self.fields))):
            f, axis, kind, vec = ti.static(self.fields[e], self.axes[e], self.kinds[e], self.vectors[e])
            buf = ti.static((b0, b1, b2)[kind])
            for I in ti.grouped(f):
                if I[axis] < rows[e]:
                    at = offsets[e] + _flat(I, axis, rows[e], f.shape) * ti.static(max(vec, 1))
                    if ti.static(out):
                        _to_buffer(f, I, buf, at, vec)
                    else:
                        _from_buffer(f, I, buf, at, vec)
                elif ti.static(not out):
                    f[I] = ti.zero(f[I])


@ti.func
def _to_buffer(f: ti.template(), I, buf: ti.template(), at, vec: ti.template()):
    if ti.static(vec):
        for c in ti.static(range(vec)):
            buf[at + c] = f[I][c]
    else:
        buf[at] = f[I]


@ti.func
def _from_buffer(f: ti.template(), I, buf: ti.template(), at, vec: ti.template()):
    if ti.static(vec):
        for c in ti.static(range(vec)):
            f[I][c] = buf[at + c]
    else:
        f[I] = buf[at]


@ti.data_oriented
class Fill:
    """Fields of one set, each set to its constant (every element, every component) in one launch."""

    def __init__(self, fields: tuple, values: tuple):
        self.fields, self.values = fields, values

    @ti.kernel
    def run(self):
        for e in ti.static(range(len(self.fields))):
            f, value = ti.static(self.fields[e], self.values[e])
            for I in ti.grouped(f):
                f[I] = ti.zero(f[I]) + value


def _field(holder, name: str):
    for part in name.split("."):  # "mesh.xi": a part's field
        holder = getattr(holder, part)
    return holder


def _made(holder, key: tuple, make):
    """holder's transfer `key`, made by make() the first time (kept with the fields it moves)."""
    made = holder.__dict__.setdefault("_bulk", {})
    if key not in made:
        made[key] = make()
    return made[key]


def _rows(holder, names: tuple, axes: tuple) -> Rows:
    return _made(holder, ("rows", names, axes), lambda: Rows(tuple(_field(holder, k) for k in names), axes))


def read(holder, names: tuple, n: int, axes: tuple) -> dict:
    """{name: its field's first n rows along its axis} of holder's fields (dotted names for its parts)."""
    return dict(zip(names, _rows(holder, names, axes).read(n)))


def write(holder, arrays: dict, n: int, axes: tuple) -> None:
    """Write each {name: array} into the first rows of holder's field (as read returns them); the
    rows past them become 0."""
    names = tuple(arrays)
    _rows(holder, names, axes).write(n, [arrays[k] for k in names])


def fill(holder, values: dict) -> None:
    """Set each {name: constant} field of holder to its constant, every element."""
    names = tuple(values)
    _made(holder, ("fill", names, tuple(values.values())),
          lambda: Fill(tuple(_field(holder, k) for k in names), tuple(values.values()))).run()


UNROLLED = 32  # fields a kernel's static loop takes at most (Taichi warns of long compiles past 32)


def zero(holder, fields: tuple) -> None:
    """Set every element of these fields (holder's, always the same ones) to 0."""
    for at in range(0, len(fields), UNROLLED):
        group = tuple(fields[at:at + UNROLLED])
        _made(holder, ("zero", at), lambda: Fill(group, (0,) * len(group))).run()
