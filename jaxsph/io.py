"""Result Datasets (CF-style attributes) and atomic netCDF4 files."""
from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path

import numpy as np
import xarray as xr

from . import width as width_mod
from ._version import __version__

CONVENTIONS = "CF-1.8"


def cf_attrs(units, long_name, **extra):
    """A variable's CF attributes: ``units``, ``long_name`` and any others."""
    return {"units": units, "long_name": long_name, **extra}


def pad_snapshots(snapshots):
    """Snapshots padded to one particle count (a buffer that grew during the run): the added
    slots are zero, i.e. inactive."""
    if not snapshots:
        return []
    n = max(s["active"].size for s in snapshots)
    return [{key: np.concatenate([v, np.zeros((n - s["active"].size,) + v.shape[1:], v.dtype)])
             for key, v in s.items()} for s in snapshots]


def make_dataset(setup_, times, records, snapshots, meta) -> xr.Dataset:
    """Assemble the result Dataset of a run from its per-output records."""
    case, model, params = setup_.case, setup_.model, setup_.params
    dim = model.dim
    per_width = dim == 2
    mass_u = "kg m-1" if per_width else "kg"
    energy_u = "J m-1" if per_width else "J"
    # a width-averaged model whose b(x) enters the dynamics: masses per metre of its reference width
    per = " per metre of the reference width" if width_mod.is_dynamic(model.section) else " per unit width"
    stack = lambda key: np.stack([np.asarray(r[key]) for r in records])
    t = np.asarray(times, float)
    coords = {
        "time": ("time", t, cf_attrs("s", "time after the gate is removed", standard_name="time", axis="T")),
        "x": ("x", setup_.profile_x, cf_attrs("m", "distance along the channel axis", axis="X")),
        "gauge": ("gauge", np.asarray(setup_.gauge_names, dtype=object), {"long_name": "gauge name"}),
        "gauge_x": ("gauge", setup_.gauge_xy[:, 0] if len(setup_.gauge_names) else np.zeros(0),
                    cf_attrs("m", "gauge position along the channel")),
    }
    coords["section_x"] = ("section", np.asarray(setup_.section_x, float),
                           cf_attrs("m", "cross-section position along the channel"))
    coords["y"] = ("y", np.asarray(setup_.section_y, float), cf_attrs("m", "distance across the channel from its axis",
                                                                  axis="Y"))
    if dim == 3:
        coords["gauge_y"] = ("gauge", setup_.gauge_xy[:, 1] if len(setup_.gauge_names) else np.zeros(0),
                             cf_attrs("m", "gauge position across the channel"))
    data = {
        "depth": (("time", "x"), stack("depth"),
                  cf_attrs("m", "water depth on the channel axis (Eqs. 10-11)")),
        "gauge_depth": (("time", "gauge"), stack("gauge_depth").reshape(len(t), -1),
                        cf_attrs("m", "water depth at gauges (Eqs. 10-11)")),
        "front_x": ("time", stack("front_x"), cf_attrs("m", "wave-front position (foremost particle edge)")),
        "depth_section": (("time", "section", "y"), stack("depth_section").reshape(len(t), len(setup_.section_x), len(setup_.section_y)),
                          cf_attrs("m", "water depth across cross-sections (Eqs. 10-11; NaN outside the local width"
                                 + ("; 2-D: the width-averaged axis depth" if dim == 2 else "") + ")")),
        "total_mass": ("time", stack("total_mass"),
                       cf_attrs(mass_u, "total fluid mass" + (per if per_width else ""))),
        "outflow_mass": ("time", stack("outflow_mass"),
                         cf_attrs(mass_u, "mass that left through the open downstream end"
                                + (per if per_width else ""))),
        **({"escaped_mass": ("time", stack("escaped_mass"),
                             cf_attrs(mass_u, "mass that left through a face of the domain that is not a wall"
                                    + (per if per_width else ""))),
            "escaped_particles": ("time", stack("escaped_particles").astype(np.int32),
                                  cf_attrs("1", "number of particles that left through a face that is not a wall"))}
           if "escaped_mass" in records[0] else {}),
        "kinetic_energy": ("time", stack("kinetic_energy"), cf_attrs(energy_u, "kinetic energy")),
        "potential_energy": ("time", stack("potential_energy"),
                             cf_attrs(energy_u, "gravitational potential energy above z = 0")),
        "active_particles": ("time", stack("active_particles").astype(np.int32),
                             cf_attrs("1", "number of active particles")),
        "max_speed": ("time", stack("max_speed"), cf_attrs("m s-1", "largest particle speed")),
    }
    if snapshots:
        axes = ["x", "y", "z"][:3] if dim == 3 else ["x", "z"]
        coords["component"] = ("component", np.asarray(axes, dtype=object))
        data["particle_position"] = (("time", "particle", "component"),
                                     np.stack([s["position"] for s in snapshots]), cf_attrs("m", "particle position"))
        data["particle_velocity"] = (("time", "particle", "component"),
                                     np.stack([s["velocity"] for s in snapshots]),
                                     cf_attrs("m s-1", "particle velocity"))
        data["particle_density"] = (("time", "particle"), np.stack([s["density"] for s in snapshots]),
                                    cf_attrs("kg m-3", "particle density"))
        data["particle_active"] = (("time", "particle"),
                                   np.stack([s["active"] for s in snapshots]).astype(np.int8),
                                   {"long_name": "slot in use", "flag_values": np.array([0, 1], np.int8),
                                    "flag_meanings": "inactive active"})
    wall = float(meta.get("wall_time_s", 0.0))
    n_particles = int(records[0]["active_particles"])
    n_steps = int(meta.get("n_steps", 0))
    attrs = {
        "Conventions": CONVENTIONS,
        "title": f"jaxsph result: {case.name}",
        "institution": "jaxsph",
        "source": f"jaxsph {__version__} (Tis Isat WCSPH, Dzebo et al. 2013)",
        "references": "Dzebo, Zagar, Cetina, Petkovsek (2013), Strojniski vestnik 59(9)",
        "jaxsph_version": __version__,
        "case": case.name,
        "case_description": case.description,
        "case_source": case.source,
        "case_toml": case.to_toml(),
        "dimensions": dim,
        "particle_size_m": model.d,
        "smoothing_length_m": float(params.h_over_d) * model.d,
        "sound_speed_m_s": model.c_s,
        "rho0_kg_m3": model.rho0,
        "dt_s": setup_.dt,
        "n_steps": n_steps,
        "n_particles": n_particles,
        "wall_time_s": wall,
        "compile_time_s": float(meta.get("compile_time_s", 0.0)),
        "particle_steps_per_s": (n_particles * n_steps / wall) if wall > 0 else 0.0,
        "neighbor_reallocations": int(meta.get("reallocations", 0)),
        "precision": case.time["precision"],
        "side_walls": model.side_walls,
        "section_reference_width_m": float(model.section.reference) if model.section is not None else float("nan"),
        "section_width_dynamics": int(width_mod.is_dynamic(model.section)),
        "status": str(meta.get("status", "complete")),
    }
    for k, v in params.as_dict().items():
        attrs[f"param_{k}"] = v
    return xr.Dataset(data, coords=coords, attrs=attrs)


@contextlib.contextmanager
def atomic_path(path):
    """A temporary file beside ``path`` (its folder created) to write to; renamed onto
    ``path`` when the block ends, removed if it raises, so that a crash never leaves a
    truncated file behind. The file gets the permissions a plain open() would give."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        yield tmp
        # mkstemp creates the file private (0600)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def write_netcdf(ds: xr.Dataset, path) -> Path:
    """Write ``ds`` to ``path`` atomically (:func:`atomic_path`)."""
    with atomic_path(path) as tmp:
        ds.to_netcdf(tmp, format="NETCDF4", engine="netcdf4")
    return Path(path)


def write_text(path, text: str) -> Path:
    """Write ``text`` to ``path`` atomically (:func:`atomic_path`)."""
    with atomic_path(path) as tmp:
        Path(tmp).write_text(text)
    return Path(path)


class ResultFileError(ValueError):
    """A file that cannot be read as a netCDF result; the message names it."""


def check_writable(path) -> Path:
    """``path`` if a file can be created there (checked before a run, so that a run's result is
    not computed for an output that cannot be written); else :class:`ResultFileError` saying why."""
    path = Path(path)
    if path.is_dir():
        raise ResultFileError(f"{path}: is a folder; give a file name, e.g. {path / 'result.nc'}")
    folder = path.parent
    while not folder.exists():
        folder = folder.parent
    if not folder.is_dir():
        raise ResultFileError(f"{path}: {folder} is a file, not a folder")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise ResultFileError(f"{path}: the folder {folder} is not writable")
    return path


def write_or_keep(ds: xr.Dataset, path) -> tuple[Path, str | None]:
    """Write ``ds`` to ``path``; if that fails (disk full, permissions changed during the run),
    write it to a file in the temporary folder instead: (where it is, the failure or None)."""
    try:
        return write_netcdf(ds, path), None
    except OSError as err:
        fd, spare = tempfile.mkstemp(prefix=f"jaxsph-{Path(path).stem}-", suffix=".nc")
        os.close(fd)
        return write_netcdf(ds, spare), f"{path}: {err.strerror or err}"


def read_netcdf(path) -> xr.Dataset:
    """Open a result file fully into memory (the file is closed afterwards); a missing file or
    one that is not netCDF raises :class:`ResultFileError`."""
    path = Path(path)
    if not path.is_file():
        raise ResultFileError(f"{path}: no such file" if not path.exists() else f"{path}: not a file")
    try:
        with xr.open_dataset(path, engine="netcdf4") as ds:
            return ds.load()
    except (OSError, ValueError) as err:
        raise ResultFileError(f"{path}: not a readable netCDF file ({err})") from None
