import xml.etree.ElementTree as ET
from pathlib import Path

import h5py
import numpy as np

from mixerlab.model.frame import Frame
from mixerlab.io import RunWriter, read_run
from mixerlab.io.xdmf import write_xdmf

N = 5


def write_run(path, n_frames):
    radius = np.full(N, 1e-3)
    with RunWriter(path, radius=radius, parameters={"a": 1}, provenance={"version": "0"}) as w:
        for k in range(n_frames):
            x = k + np.arange(3 * N, dtype=np.float64).reshape(N, 3)
            w.write_frame(Frame(t=0.1 * k + 1e-7, step=k, x=x, v=2 * x, omega=3 * x, radius=radius,
                                labels=np.full(N, k, dtype=np.int32), impeller_angle=0.0, rpm=10.0))


def check(xdmf_path: Path, h5_path: Path):
    root = ET.parse(xdmf_path).getroot()
    assert root.tag == "Xdmf" and root.get("Version") == "3.0"
    series = root.find("Domain/Grid")
    assert (series.get("GridType"), series.get("CollectionType")) == ("Collection", "Temporal")
    grids = series.findall("Grid")
    run = read_run(h5_path)
    assert len(grids) == run.n_frames
    expected = {"Geometry": run.positions, "velocity": run.velocities, "angular_velocity": run.angular_velocities,
                "label": run.labels}
    with h5py.File(h5_path, "r", swmr=True) as f:
        def resolve(item):
            file_name, ds_path = item.text.strip().split(":")
            assert (xdmf_path.parent / file_name).resolve() == h5_path.resolve()
            ds = f[ds_path]
            assert tuple(map(int, item.get("Dimensions").split())) == ds.shape
            assert int(item.get("Precision")) == ds.dtype.itemsize
            return ds

        for i, grid in enumerate(grids):
            assert float(grid.find("Time").get("Value")) == run.times[i]
            topo = grid.find("Topology")
            assert (topo.get("TopologyType"), topo.get("NumberOfElements")) == ("Polyvertex", str(N))
            assert resolve(topo.find("DataItem"))[:].tolist() == list(range(N))
            blocks = {"Geometry": grid.find("Geometry")}
            blocks |= {a.get("Name"): a for a in grid.findall("Attribute")}
            assert set(blocks) == {"Geometry", "velocity", "angular_velocity", "label", "radius"}
            assert blocks["Geometry"].get("GeometryType") == "XYZ"
            np.testing.assert_array_equal(resolve(blocks.pop("radius").find("DataItem"))[:], run.radius)
            for name, block in blocks.items():
                slab = block.find("DataItem")
                assert slab.get("ItemType") == "HyperSlab"
                select, source = slab.findall("DataItem")
                ds = resolve(source)
                start, stride, count = np.array(select.text.split(), dtype=int).reshape(3, ds.ndim)
                assert start[0] == i and (start[1:] == 0).all() and (stride == 1).all()
                assert count.tolist() == [1, *ds.shape[1:]]
                assert tuple(map(int, slab.get("Dimensions").split())) == ds.shape[1:]
                np.testing.assert_array_equal(ds[i], expected[name][i])


def test_xdmf_beside_run(tmp_path):
    h5_path = tmp_path / "run.h5"
    write_run(h5_path, 3)
    xdmf_path = write_xdmf(h5_path)
    assert xdmf_path == tmp_path / "run.xdmf"
    check(xdmf_path, h5_path)


def test_xdmf_elsewhere(tmp_path):
    h5_path = tmp_path / "data" / "run.h5"
    h5_path.parent.mkdir()
    write_run(h5_path, 2)
    xdmf_path = tmp_path / "views" / "run_view.xdmf"
    xdmf_path.parent.mkdir()
    assert write_xdmf(h5_path, xdmf_path) == xdmf_path
    check(xdmf_path, h5_path)
