"""Result files: CF-style attributes, atomic netCDF4 and text writes, reading results back.

The Datasets themselves are each model's (:func:`jaxsph.simulate.make_dataset`,
:func:`jaxsph.saint_venant.make_dataset`)."""
from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path

import numpy as np
import xarray as xr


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
