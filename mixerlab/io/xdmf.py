"""XDMF 3 sidecar so ParaView/VisIt can open a run file as a time series of point clouds."""
from __future__ import annotations

import os
import xml.etree.ElementTree as ET
from pathlib import Path


from mixerlab.io.runfile import count_frames, open_run_h5

_P = "/particles/all"
_NUMBER_TYPES = {"f": "Float", "i": "Int", "u": "UInt"}


def write_xdmf(run_h5_path: str | os.PathLike, xdmf_path: str | os.PathLike | None = None) -> Path:
    """Write an XDMF 3 file (default: RUN.xdmf beside RUN.h5) describing the complete frames.

    One Polyvertex grid per frame in a temporal collection: geometry from the position hyperslab,
    node attributes velocity, angular_velocity (Vector), radius, label (Scalar). Returns the path.
    """
    h5_path = Path(run_h5_path)
    xdmf_path = Path(xdmf_path) if xdmf_path is not None else h5_path.with_suffix(".xdmf")
    href = os.path.relpath(h5_path.resolve(), xdmf_path.resolve().parent)
    with open_run_h5(h5_path) as f:
        n_frames = count_frames(f)
        times = f[f"{_P}/position/time"][:n_frames]
        info = {name: (ds.shape, ds.dtype) for name, ds in (
            ("id", f[f"{_P}/id"]), ("radius", f[f"{_P}/radius"]),
            *((el, f[f"{_P}/{el}/value"]) for el in ("position", "velocity", "angular_velocity", "label")))}
    n = info["id"][0][0]

    def heavy(parent: ET.Element, name: str) -> None:
        shape, dtype = info[name]
        path = f"{_P}/{name}" if name in ("id", "radius") else f"{_P}/{name}/value"
        item = ET.SubElement(parent, "DataItem", Dimensions=_dims(shape), NumberType=_NUMBER_TYPES[dtype.kind],
                             Precision=str(dtype.itemsize), Format="HDF")
        item.text = f"{href}:{path}"

    def slab(parent: ET.Element, name: str, i: int) -> None:
        shape = info[name][0]
        tail = shape[1:]
        item = ET.SubElement(parent, "DataItem", ItemType="HyperSlab", Type="HyperSlab", Dimensions=_dims(tail))
        select = ET.SubElement(item, "DataItem", Dimensions=f"3 {len(shape)}", NumberType="Int", Format="XML")
        select.text = " ".join(map(str, [i, *[0] * len(tail), *[1] * len(shape), 1, *tail]))  # start stride count
        heavy(item, name)

    root = ET.Element("Xdmf", Version="3.0")
    series = ET.SubElement(ET.SubElement(root, "Domain"), "Grid", Name="particles", GridType="Collection",
                           CollectionType="Temporal")
    for i, t in enumerate(times):
        grid = ET.SubElement(series, "Grid", Name=f"frame_{i}", GridType="Uniform")
        ET.SubElement(grid, "Time", Value=repr(float(t)))
        heavy(ET.SubElement(grid, "Topology", TopologyType="Polyvertex", NumberOfElements=str(n),
                            NodesPerElement="1"), "id")
        slab(ET.SubElement(grid, "Geometry", GeometryType="XYZ"), "position", i)
        for name, kind in (("velocity", "Vector"), ("angular_velocity", "Vector"), ("label", "Scalar")):
            slab(ET.SubElement(grid, "Attribute", Name=name, AttributeType=kind, Center="Node"), name, i)
        heavy(ET.SubElement(grid, "Attribute", Name="radius", AttributeType="Scalar", Center="Node"), "radius")
    tree = ET.ElementTree(root)
    ET.indent(tree)
    tree.write(xdmf_path, encoding="utf-8", xml_declaration=True)
    return xdmf_path


def _dims(shape: tuple) -> str:
    return " ".join(str(int(d)) for d in shape)
