"""Restart checkpoints of long runs: the state, the neighbour list and the outputs so far, written
atomically at output boundaries, so that a resumed run is the uninterrupted one bit for bit.

The neighbour list is stored whole (its pairs, the positions it was built at, its buffer sizes):
rebuilding it on resume would order the pairs differently, and the round-off of another
summation order grows through the chaotic particle dynamics (see
:meth:`jaxsph.neighbors.CellListNeighbors.reallocate`).
"""
from __future__ import annotations

import dataclasses
import os
import tempfile
from pathlib import Path

import numpy as np

FORMAT = 1


@dataclasses.dataclass(frozen=True)
class Checkpoint:
    """Write a restart file to ``path`` every ``every`` output intervals (the latest one is
    kept), and when the run is interrupted (SIGINT/SIGTERM at the CLI)."""

    path: str | Path
    every: int = 10

    def __post_init__(self):
        if not (isinstance(self.every, int) and self.every >= 1):
            raise ValueError(f"Checkpoint.every = {self.every!r}: accepted an integer >= 1 (output intervals)")


class RestartError(ValueError):
    """A restart file that does not belong to this run or cannot be read."""


def _stack(items, key):
    return np.stack([np.asarray(it[key]) for it in items])


def save(path, *, state, nbrs, step: int, times, records, snapshots, wall: float, reallocations: int,
         case_toml: str, params: dict):
    """Write a checkpoint atomically (a temporary file renamed into place)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    arrays = {f"state_{f.name}": np.asarray(getattr(state, f.name)) for f in dataclasses.fields(state)}
    arrays.update({
        "nb_idx": np.asarray(nbrs.idx), "nb_reference_position": np.asarray(nbrs.reference_position),
        "nb_error": np.asarray(nbrs.error.code),
        "nb_cell_list_capacity": np.asarray(nbrs.cell_list_capacity, np.int64),
        "nb_max_occupancy": np.asarray(nbrs.max_occupancy, np.int64),
        "step": np.asarray(step, np.int64), "times": np.asarray(times, float),
        "wall": np.asarray(wall, float), "reallocations": np.asarray(reallocations, np.int64),
        "format": np.asarray(FORMAT), "case_toml": np.asarray(case_toml),
        "params": np.asarray(repr(sorted(params.items()))),
    })
    for key in records[0]:
        arrays[f"rec_{key}"] = _stack(records, key)
    if snapshots:
        for key in snapshots[0]:
            arrays[f"snap_{key}"] = _stack(snapshots, key)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}-", suffix=".npz", dir=path.parent)
    os.close(fd)
    try:
        np.savez(tmp, **arrays)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)
    return path


def load(path, *, state_template, builder, case_toml: str, params: dict):
    """(state, nbrs, step, times, records, snapshots, wall, reallocations) of a checkpoint
    written by :func:`save` for the same case and parameters."""
    from jax_md import partition
    import jax.numpy as jnp

    path = Path(path)
    try:
        z = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as err:
        raise RestartError(f"{path}: not a readable restart file ({err})") from None
    if int(z["format"]) != FORMAT:
        raise RestartError(f"{path}: restart format {int(z['format'])}, this version reads {FORMAT}")
    if str(z["case_toml"]) != case_toml:
        raise RestartError(f"{path}: written for another case definition; resume with the case it was written for")
    if str(z["params"]) != repr(sorted(params.items())):
        raise RestartError(f"{path}: written with other parameters ({z['params']}); resume with the same ones")
    fields = {f.name: jnp.asarray(z[f"state_{f.name}"], getattr(state_template, f.name).dtype)
              for f in dataclasses.fields(state_template)}
    state = state_template.replace(**fields)
    err = partition.PartitionError(jnp.asarray(z["nb_error"]))
    cap = tuple(int(c) for c in np.atleast_1d(z["nb_cell_list_capacity"]))
    nbrs = builder._list(jnp.asarray(z["nb_reference_position"], state.position.dtype), jnp.asarray(z["nb_idx"]),
                         jnp.zeros((), jnp.int32), jnp.zeros((), bool), cap, int(z["nb_max_occupancy"]), err)
    times = [float(t) for t in z["times"]]
    keys = [k[4:] for k in z.files if k.startswith("rec_")]
    records = [{k: z[f"rec_{k}"][i] for k in keys} for i in range(len(times))]
    skeys = [k[5:] for k in z.files if k.startswith("snap_")]
    snaps = [{k: z[f"snap_{k}"][i] for k in skeys} for i in range(len(times))] if skeys else []
    return state, nbrs, int(z["step"]), times, records, snaps, float(z["wall"]), int(z["reallocations"])
