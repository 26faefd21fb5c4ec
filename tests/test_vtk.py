"""Particle snapshots for ParaView: the .vtp files decode to the run's particles and fields."""
import base64
import struct
import xml.etree.ElementTree as ET

import numpy as np
import pytest

import jaxsph
from jaxsph import cli, eos, io, vtk


def _read_vtp(path):
    root = ET.parse(path).getroot()
    piece = root.find("PolyData/Piece")
    types = {"Float32": np.float32, "Float64": np.float64, "Int64": np.int64, "Int8": np.int8, "Int32": np.int32}
    out = {}
    for arr in piece.iter("DataArray"):
        # the 8-byte header is encoded on its own: 12 base64 characters
        (n,) = struct.unpack("<Q", base64.b64decode(arr.text[:12]))
        raw = base64.b64decode(arr.text[12:])
        assert len(raw) == n
        a = np.frombuffer(raw, types[arr.get("type")])
        comps = int(arr.get("NumberOfComponents", 1))
        out[arr.get("Name")] = a.reshape(-1, comps) if comps > 1 else a
    return int(piece.get("NumberOfPoints")), out


def test_snapshots_of_a_resting_column_decode_to_its_particles(tmp_path, capsys):
    case = jaxsph.load_case("hydrostatic").with_overrides(t_end=0.2, d=0.02)  # as tests/test_restart.py's
    raw = case.raw
    raw["output"] = {**raw.get("output", {}), "snapshots": True}
    ds = jaxsph.run(jaxsph.cases.case_from_dict(raw))
    path = io.write_netcdf(ds, tmp_path / "r.nc")
    assert cli.main(["vtk", str(path), "--out", str(tmp_path / "v")]) == 0
    pvd = ET.parse(tmp_path / "v" / "hydrostatic.pvd").getroot()
    entries = pvd.findall("Collection/DataSet")
    assert [float(e.get("timestep")) for e in entries] == pytest.approx(ds.time.values.tolist())
    n, arrays = _read_vtp(tmp_path / "v" / entries[-1].get("file"))
    act = ds.particle_active.values[-1].astype(bool)
    assert n == act.sum()
    pos = ds.particle_position.values[-1][act]
    np.testing.assert_allclose(arrays["Points"][:, [0, 2]], pos, rtol=1e-6)  # (x, z) -> (x, 0, z)
    assert np.all(arrays["Points"][:, 1] == 0)
    rho = ds.particle_density.values[-1][act]
    np.testing.assert_allclose(arrays["density"], rho, rtol=1e-6)
    p = eos.pressure(rho.astype(np.float64), ds.attrs["rho0_kg_m3"], ds.attrs["sound_speed_m_s"], 7.0)
    np.testing.assert_allclose(arrays["pressure"], p, rtol=1e-6, atol=1e-3)  # float32 storage
    # a column of the resting tank holds H / d particles of d^2 each: depth H
    H = case.fluid[0]["z"][1] - case.fluid[0]["z"][0]
    np.testing.assert_allclose(arrays["depth"], H, rtol=1e-6)
    assert np.all(arrays["set"] == 2)
    assert np.asarray(arrays["connectivity"]).tolist() == list(range(n))
    assert cli.main(["vtk", str(tmp_path / "missing.nc")]) == 2
    no_snap = io.write_netcdf(ds.drop_vars([v for v in ds.data_vars if v.startswith("particle_")]), tmp_path / "n.nc")
    assert cli.main(["vtk", str(no_snap)]) == 2
    assert "--snapshots" in capsys.readouterr().err


def test_column_depth_is_the_box_kernel_sum_in_3d():
    d, rho0 = 0.1, 1000.0
    xy = np.array([[0.05, 0.05], [0.05, 0.05], [0.05, 0.05], [0.15, 0.05]])
    pos = np.concatenate([xy, np.array([[0.05], [0.15], [0.25], [0.05]])], 1)
    mass = np.full(4, rho0 * d**3)
    active = np.array([True, True, True, True])
    np.testing.assert_allclose(vtk.column_depth(pos, mass, active, d=d, rho0=rho0), [0.3, 0.3, 0.3, 0.1])
    active[1] = False
    np.testing.assert_allclose(vtk.column_depth(pos, mass, active, d=d, rho0=rho0), [0.2, 0, 0.2, 0.1])
