"""Particle snapshots for ParaView: one VTK XML PolyData file (``.vtp``) per output time and a
collection (``.pvd``) that ParaView opens as a time series.

Each particle is a vertex with point data ``velocity`` (m/s, 3 components), ``pressure`` (Pa,
Tait, Eq. of state of the run), ``density`` (kg/m^3), ``depth`` (m) and ``set`` (2 or 3: the
model the particle belongs to). A 2-D (x-z) particle is placed at y = 0, so 2-D and 3-D
particles share ParaView's axes. ``depth`` is the water depth of the particle's column: the
box-kernel form of Eqs. 10-11, sum m / rho0 over the active particles in its d-wide column
(d x d in 3-D) divided by the column's width(s); a visual aid (the Dataset's ``depth`` is the
cubic-kernel one).

A case with obstacles also gets ``NAME_obstacles.vtp``: each obstacle's faces as quadrilaterals
(a 2-D obstacle, a rectangle of the x-z plane, as one at y = 0), with cell data ``obstacle`` (its
index in the case's list); the collection shows it beside the particles at every time (part 1).

Binary data are inline base64 with UInt64 headers, header and data encoded separately (VTK XML
"binary" format); every file is
written atomically (a temporary file renamed into place).
"""
from __future__ import annotations

import base64
import struct
import tomllib
from pathlib import Path

import numpy as np
import xarray as xr

from .files import write_text


class VTKError(ValueError):
    """A result that cannot be written as particle snapshots; the message says why."""


def _b64(array: np.ndarray) -> str:
    """The UInt64 byte count and the data, base64-encoded separately (as VTK's own writer does)."""
    raw = np.ascontiguousarray(array).tobytes()
    return (base64.b64encode(struct.pack("<Q", len(raw))) + base64.b64encode(raw)).decode("ascii")


def _array(name: str, array: np.ndarray, components: int = 1) -> str:
    kind = {np.dtype("float32"): "Float32", np.dtype("float64"): "Float64",
            np.dtype("int32"): "Int32", np.dtype("int64"): "Int64", np.dtype("int8"): "Int8"}[array.dtype]
    comp = f' NumberOfComponents="{components}"' if components > 1 else ""
    return (f'<DataArray type="{kind}" Name="{name}"{comp} format="binary">{_b64(array)}</DataArray>')


def polydata(points: np.ndarray, point_data: dict) -> str:
    """A VTK XML PolyData document of ``points`` (N, 3) as vertices with ``point_data``
    {name: (N,) or (N, 3) array}."""
    n = points.shape[0]
    arrays = "".join(_array(k, v, v.shape[1] if v.ndim == 2 else 1) for k, v in point_data.items())
    conn = np.arange(n, dtype=np.int64)
    return _document(points, f"<PointData>{arrays}</PointData>", "Verts", conn, conn + 1)


def _document(points, data: str, cells: str, connectivity, offsets) -> str:
    """A VTK XML PolyData document: ``points`` (N, 3), its ``data`` element (point or cell
    data), and cells of one kind (``cells``: "Verts" or "Polys") by connectivity and offsets."""
    count = {"Verts": 0, "Polys": 0}
    count[cells] = len(offsets)
    return ('<?xml version="1.0"?>\n'
            '<VTKFile type="PolyData" version="1.0" byte_order="LittleEndian" header_type="UInt64">'
            f'<PolyData><Piece NumberOfPoints="{len(points)}" NumberOfVerts="{count["Verts"]}" NumberOfLines="0" '
            f'NumberOfStrips="0" NumberOfPolys="{count["Polys"]}">'
            f'{data}<Points>{_array("Points", np.asarray(points, np.float32).reshape(-1, 3), 3)}</Points>'
            f'<{cells}>{_array("connectivity", connectivity)}{_array("offsets", offsets)}</{cells}>'
            '</Piece></PolyData></VTKFile>\n')


# the faces of a box by its corners (bit 0: x, 1: y, 2: z at the upper end), each counter-clockwise seen from outside
_BOX_FACES = ((0, 4, 6, 2), (1, 3, 7, 5), (0, 1, 5, 4), (2, 6, 7, 3), (0, 2, 3, 1), (4, 5, 7, 6))


def obstacle_polydata(obstacles, dim: int) -> str:
    """A VTK XML PolyData document of the case's ``obstacles`` (its [[obstacles]] tables: x, z
    ranges (m), and y in 3-D) as quadrilateral faces: six per box in 3-D, the rectangle at
    y = 0 in 2-D; cell data ``obstacle``, the obstacle's index."""
    points, polys, owner = [], [], []
    for k, ob in enumerate(obstacles):
        (x0, x1), (z0, z1) = ob["x"], ob["z"]
        base = len(points)
        if dim == 3:
            (y0, y1) = ob["y"]
            points += [(x, y, z) for z in (z0, z1) for y in (y0, y1) for x in (x0, x1)]
            polys += [tuple(base + c for c in face) for face in _BOX_FACES]
            owner += [k] * len(_BOX_FACES)
        else:
            points += [(x0, 0.0, z0), (x1, 0.0, z0), (x1, 0.0, z1), (x0, 0.0, z1)]
            polys.append((base, base + 1, base + 2, base + 3))
            owner.append(k)
    return _document(points, f'<CellData>{_array("obstacle", np.asarray(owner, np.int32))}</CellData>', "Polys",
                     np.asarray(polys, np.int64).reshape(-1), 4 * np.arange(1, len(polys) + 1, dtype=np.int64))


def collection(entries, static=()) -> str:
    """A ParaView collection (.pvd) of (time s, file name) entries; each file of ``static``
    is shown beside them at every time (as parts 1, 2, ...)."""
    rows = "".join(f'<DataSet timestep="{t:.9g}" group="" part="{p}" file="{f}"/>'
                   for t, f0 in entries for p, f in enumerate((f0, *static)))
    return ('<?xml version="1.0"?>\n<VTKFile type="Collection" version="0.1" byte_order="LittleEndian">'
            f'<Collection>{rows}</Collection></VTKFile>\n')


def column_depth(position: np.ndarray, mass: np.ndarray, active: np.ndarray, *, d: float, rho0: float):
    """(N,) depth (m) of each particle's column: sum of m / rho0 over the active particles in
    the d-wide column (d x d in 3-D), over the column width(s). Mass per unit width in 2-D."""
    dim = position.shape[1]
    cols = np.floor(position[:, :dim - 1] / d).astype(np.int64)
    keys, inverse = np.unique(np.where(active[:, None], cols, np.iinfo(np.int64).min), axis=0,
                              return_inverse=True)
    inverse = inverse.reshape(-1)
    vol = np.bincount(inverse, weights=np.where(active, mass, 0.0) / rho0, minlength=len(keys))
    return np.where(active, vol[inverse] / d ** (dim - 1), 0.0)


def write_snapshots(ds: xr.Dataset, folder, *, name: str | None = None) -> Path:
    """Write the particle snapshots of a result (a run with ``output.snapshots = true`` or
    ``--snapshots``) as ``folder/NAME_0000.vtp ...`` and ``folder/NAME.pvd``; returns the .pvd."""
    from ..physics import eos

    if "particle_position" not in ds:
        raise VTKError("the result has no particle snapshots: run with --snapshots (output.snapshots = true)")
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    name = name or str(ds.attrs.get("case", "particles"))
    case_raw = tomllib.loads(ds.attrs["case_toml"]) if "case_toml" in ds.attrs else {}
    physics = case_raw.get("physics", {})
    gamma = float(physics.get("gamma", 7.0))
    rho0, c_s, d = ds.attrs["rho0_kg_m3"], ds.attrs["sound_speed_m_s"], ds.attrs["particle_size_m"]
    dim = int(ds.sizes["component"])
    mass = ds["particle_mass"].values if "particle_mass" in ds else np.full(ds.sizes["particle"], rho0 * d**dim)
    sets = ds["particle_set"].values if "particle_set" in ds else None
    entries = []
    for k in range(ds.sizes["time"]):
        act = ds.particle_active.values[k].astype(bool)
        pos = ds.particle_position.values[k][act]
        vel = ds.particle_velocity.values[k][act]
        rho = ds.particle_density.values[k][act]
        m = (mass[k] if mass.ndim == 2 else mass)[act]
        st = (sets[k] if sets is not None and sets.ndim == 2 else np.full(act.size, dim))[act].astype(np.int8)
        pts = np.zeros((pos.shape[0], 3), np.float32)
        vel3 = np.zeros((pos.shape[0], 3), np.float32)
        if dim == 2:
            pts[:, 0], pts[:, 2] = pos[:, 0], pos[:, 1]
            vel3[:, 0], vel3[:, 2] = vel[:, 0], vel[:, 1]
        else:
            pts[:], vel3[:] = pos, vel
        if sets is not None:  # a coupled run: each set's column depth on its own (2-D: per unit width)
            depth = np.zeros(pos.shape[0])
            for k_set, cols in ((2, [0, 2]), (3, [0, 1, 2])):
                sel = st == k_set
                if sel.any():
                    depth[sel] = column_depth(pos[sel][:, cols], m[sel], np.ones(sel.sum(), bool), d=d, rho0=rho0)
        else:
            depth = column_depth(pos, m, np.ones(pos.shape[0], bool), d=d, rho0=rho0)
        data = {
            "velocity": vel3,
            "pressure": np.asarray(eos.pressure(rho.astype(np.float64), rho0, c_s, gamma), np.float32),
            "density": rho.astype(np.float32),
            "depth": depth.astype(np.float32),
            "set": st,
        }
        fname = f"{name}_{k:04d}.vtp"
        write_text(folder / fname, polydata(pts, data))
        entries.append((float(ds.time.values[k]), fname))
    static = []
    if case_raw.get("obstacles"):
        static.append(f"{name}_obstacles.vtp")
        write_text(folder / static[-1], obstacle_polydata(case_raw["obstacles"], dim))
    pvd = folder / f"{name}.pvd"
    write_text(pvd, collection(entries, static))
    return pvd
