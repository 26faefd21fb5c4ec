"""Result files: CF-style attributes, atomic netCDF4 and text writes, reading results back.

The Datasets themselves are each model's (:func:`jaxsph.simulate.make_dataset`,
:func:`jaxsph.saint_venant.make_dataset`)."""
from __future__ import annotations

import contextlib
import functools
import glob
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np
import xarray as xr

CONVENTIONS = "CF-1.8"

#: The paper the solver implements, as results cite it.
PAPER = ("Dzebo, E., Zagar, D., Cetina, M., Petkovsek, G. (2013). Reducing the computational time of the "
         "smoothed particle hydrodynamics method with a coupled 2-D/3-D approach. Strojniski vestnik - "
         "Journal of Mechanical Engineering 59(10), 575-584")
PAPER_DOI = "10.5545/sv-jme.2013.944"


def _git_commit(folder: Path) -> str:
    """The commit of the clone ``folder`` lies in (``+modified`` when tracked files differ from it),
    or a sentence saying why there is none."""
    if not (folder / ".git").exists():
        return "unknown: not run from a git clone"
    try:
        git = ["git", "-C", str(folder)]
        commit = subprocess.run(git + ["rev-parse", "HEAD"], capture_output=True, text=True, timeout=10,
                                check=True).stdout.strip()
        changed = subprocess.run(git + ["status", "--porcelain", "--untracked-files=no"], capture_output=True,
                                 text=True, timeout=10, check=True).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown: git could not be run"
    return commit + ("+modified" if changed else "")


@functools.lru_cache(maxsize=None)
def _software() -> tuple:
    import jax
    import jaxlib

    from .._version import __version__
    device = jax.devices()[0]
    return (("jaxsph_version", __version__),
            ("jaxsph_commit", _git_commit(Path(__file__).resolve().parents[2])),
            ("jax_version", jax.__version__), ("jaxlib_version", jaxlib.__version__),
            ("jax_backend", jax.default_backend()), ("device_kind", device.device_kind),
            ("device_count", len(jax.devices())))


def provenance() -> dict:
    """What made a result, as its attributes: the package version, the git commit when run from a
    clone (``+modified`` when its tracked files were changed), the JAX and jaxlib versions, the
    backend, the kind and number of devices, and the paper with its DOI. Every result file carries
    these (:func:`jaxsph.simulate.make_dataset`, the 1-D model's, validation and calibration
    reports)."""
    return {**dict(_software()), "references": f"{PAPER}, doi:{PAPER_DOI}", "paper_doi": PAPER_DOI}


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


class WriteError(OSError):
    """A file could not be written (a full disk, a folder made read-only, the netCDF library's
    own "HDF error" for either): an OSError, so that every handler of a failed write sees it."""


def _temp_prefix(path: Path) -> str:
    # the writer's process id in the name: a temporary file a killed writer left is told apart
    # from one another process is writing now
    return f".{path.name}.{os.getpid()}."


def remove_stale_temporaries(path) -> list:
    """Remove the temporary files that writers of ``path`` killed mid-write (SIGKILL, a crash)
    left beside it (``.NAME.PID.XXXX.tmp`` whose process is gone); returns what was removed."""
    path = Path(path)
    removed = []
    for tmp in path.parent.glob(f".{glob.escape(path.name)}.*.tmp"):
        pid = tmp.name[len(path.name) + 2:].split(".", 1)[0]
        if pid.isdigit() and int(pid) != os.getpid() and not _alive(int(pid)):
            try:
                tmp.unlink()
                removed.append(tmp)
            except OSError:
                pass
    return removed


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process
        return True
    return True


@contextlib.contextmanager
def atomic_path(path):
    """A temporary file beside ``path`` (its folder created) to write to; renamed onto
    ``path`` when the block ends, removed if it raises, so that a crash never leaves a
    truncated file behind (and one a killed writer left is removed on the next write,
    :func:`remove_stale_temporaries`). The file gets the permissions a plain open() would give."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    remove_stale_temporaries(path)
    fd, tmp = tempfile.mkstemp(prefix=_temp_prefix(path), suffix=".tmp", dir=path.parent)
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
    """Write ``ds`` to ``path`` atomically (:func:`atomic_path`); a write that fails raises
    :class:`WriteError` (an OSError) naming the file, whatever the netCDF library raised."""
    try:
        with atomic_path(path) as tmp:
            ds.to_netcdf(tmp, format="NETCDF4", engine="netcdf4")
    except WriteError:
        raise
    except OSError as err:
        raise WriteError(err.errno, f"{path}: {err.strerror or err}") from err
    except RuntimeError as err:  # netCDF4's "NetCDF: HDF error" for a full disk
        if "NetCDF" not in str(err) and "HDF" not in str(err):
            raise
        free = _free_bytes(Path(path).parent)
        raise WriteError(None, f"{path}: {err}" + (f" ({free / 1024:.0f} KiB free there: the disk may be full)"
                                                  if free is not None else "")) from err
    return Path(path)


def describe_write_error(err: OSError, path) -> str:
    """'PATH: why' for a failed write of ``path`` (a :class:`WriteError` names its file already)."""
    text = err.strerror or str(err)
    return text if text.startswith(str(path)) else f"{path}: {text}"


def _free_bytes(folder: Path):
    try:
        return shutil.disk_usage(folder).free
    except OSError:
        return None


def write_text(path, text: str) -> Path:
    """Write ``text`` to ``path`` atomically (:func:`atomic_path`)."""
    with atomic_path(path) as tmp:
        Path(tmp).write_text(text)
    return Path(path)


class ResultFileError(ValueError):
    """A file that cannot be read as a netCDF result; the message names it."""


def check_not_input(path, inputs) -> Path:
    """``path`` if it is none of a command's ``inputs`` (its case, job or observation files,
    which the result would overwrite); else :class:`ResultFileError` saying so."""
    path = Path(path)
    for source in inputs:
        if source is not None and Path(source).exists() and path.exists() and os.path.samefile(source, path):
            raise ResultFileError(f"--out {path}: is an input of this command ({source}), which the result would "
                                  f"overwrite; give another name, e.g. {path.with_name(path.stem + '_result.nc')}")
    return path


def check_writable(path, inputs=()) -> Path:
    """``path`` if a file can be created there (checked before a run, so that a run's result is
    not computed for an output that cannot be written) and it is none of ``inputs``
    (:func:`check_not_input`); else :class:`ResultFileError` saying why."""
    path = check_not_input(path, inputs)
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
    except OSError as err:  # a WriteError too (netCDF's own errors)
        fd, spare = tempfile.mkstemp(prefix=f"jaxsph-{Path(path).stem}-", suffix=".nc")
        os.close(fd)
        try:
            return write_netcdf(ds, spare), describe_write_error(err, path)
        except OSError:
            os.unlink(spare)
            raise err from None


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
