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


def test_obstacles_are_written_as_outward_faces_beside_the_particles(tmp_path):
    """A result of a case with obstacles: NAME_obstacles.vtp holds each box's six faces
    (quadrilaterals of its corners, normals outward, the obstacle's index as cell data) and
    the collection shows it at every time beside the particles; in 2-D one rectangle at y = 0."""
    boxes = [{"name": "a", "x": [1.0, 2.0], "y": [-0.5, 0.5], "z": [0.0, 0.25]},
             {"name": "b", "x": [3.0, 3.5], "y": [0.0, 0.2], "z": [0.1, 0.3]}]
    n, arrays = _read_vtp_text(vtk.obstacle_polydata(boxes, 3), tmp_path)
    assert n == 16
    pts, quads = arrays["Points"], arrays["connectivity"].reshape(-1, 4)
    assert arrays["offsets"].tolist() == list(range(4, 4 * 12 + 1, 4))
    assert arrays["obstacle"].tolist() == [0] * 6 + [1] * 6
    for k, ob in enumerate(boxes):
        lo, hi = np.array([ob[a][0] for a in "xyz"]), np.array([ob[a][1] for a in "xyz"])
        faces = pts[quads[6 * k:6 * k + 6]]  # (6, 4, 3)
        np.testing.assert_allclose(pts[8 * k:8 * k + 8].min(0), lo, rtol=1e-6)
        np.testing.assert_allclose(pts[8 * k:8 * k + 8].max(0), hi, rtol=1e-6)
        centre = 0.5 * (lo + hi)
        normal = np.cross(faces[:, 1] - faces[:, 0], faces[:, 2] - faces[:, 1])
        outward = np.einsum("fi,fi->f", normal, faces.mean(1) - centre)
        assert np.all(outward > 0)
        assert sorted(np.argmax(np.abs(normal), 1).tolist()) == [0, 0, 1, 1, 2, 2]  # one face per side
    n2, a2 = _read_vtp_text(vtk.obstacle_polydata([{"x": [1.0, 2.0], "z": [0.0, 0.25]}], 2), tmp_path)
    assert n2 == 4 and np.all(a2["Points"][:, 1] == 0)
    assert sorted(map(tuple, a2["Points"][:, [0, 2]].tolist())) == [(1, 0), (1, 0.25), (2, 0), (2, 0.25)]
    # through write_snapshots: a result whose case has them
    import xarray as xr
    case_toml = ('name = "c"\n[physics]\ngamma = 7.0\n[[obstacles]]\nname = "a"\nx = [1.0, 2.0]\n'
                 'z = [0.0, 0.25]\n')
    ds = xr.Dataset({"particle_position": (("time", "particle", "component"), np.zeros((2, 3, 2))),
                     "particle_velocity": (("time", "particle", "component"), np.zeros((2, 3, 2))),
                     "particle_density": (("time", "particle"), np.full((2, 3), 1000.0)),
                     "particle_active": (("time", "particle"), np.ones((2, 3), np.int8))},
                    coords={"time": [0.0, 0.5]},
                    attrs={"case": "c", "case_toml": case_toml, "rho0_kg_m3": 1000.0, "sound_speed_m_s": 10.0,
                           "particle_size_m": 0.1})
    pvd = vtk.write_snapshots(ds, tmp_path / "v")
    rows = ET.parse(pvd).getroot().findall("Collection/DataSet")
    assert [(float(r.get("timestep")), r.get("part"), r.get("file")) for r in rows] == [
        (0.0, "0", "c_0000.vtp"), (0.0, "1", "c_obstacles.vtp"), (0.5, "0", "c_0001.vtp"),
        (0.5, "1", "c_obstacles.vtp")]
    assert _read_vtp(tmp_path / "v" / "c_obstacles.vtp")[0] == 4


def _read_vtp_text(text, tmp_path):
    path = tmp_path / "doc.vtp"
    path.write_text(text)
    return _read_vtp(path)
