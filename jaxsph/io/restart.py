"""Restart checkpoints of long runs: the state, the neighbour list and the outputs so far, written
atomically at output boundaries, so that a resumed run is the uninterrupted one bit for bit.

The neighbour list is stored whole (its pairs, the positions it was built at, its buffer sizes):
rebuilding it on resume would order the pairs differently, and the round-off of another
summation order grows through the chaotic particle dynamics (see
:meth:`jaxsph.neighbors.CellListNeighbors.reallocate`).
"""
from __future__ import annotations

import dataclasses
import zipfile
from pathlib import Path

import numpy as np

# 2: state leaves by pytree path (also a coupled run's), several neighbour lists; 3: rows lists with a
# spill; 4: the cell builder's capacity is candidates per particle (not per strip)
FORMAT = 4


@dataclasses.dataclass(frozen=True)
class Checkpoint:
    """Write a restart file to ``path`` every ``every`` output intervals (the latest one is
    kept), and when the run is interrupted (SIGINT/SIGTERM at the CLI)."""

    path: str | Path
    every: int = 10

    def __post_init__(self):
        if not (isinstance(self.every, int) and self.every >= 1):
            raise ValueError(f"Checkpoint.every = {self.every!r}: accepted an integer >= 1 (output intervals)")


def interrupted_message(t_kept: float, step: int, checkpoint, signum: int | None = None) -> str:
    """What an interrupted run says (and records as its status); ``signum``: the signal that
    stopped it (:mod:`jaxsph.interrupts`)."""
    from ..loop.interrupts import name

    by = "" if signum is None else f" by {name(signum)}"
    return (f"interrupted{by} at t = {t_kept:.6g} s (step {step}); results up to there are kept"
            + (f", restart file {checkpoint.path}" if checkpoint is not None else ""))


class RestartError(ValueError):
    """A restart file that does not belong to this run or cannot be read."""


def _stack(items, key):
    return np.stack([np.asarray(it[key]) for it in items])


def _tree_arrays(prefix: str, tree) -> dict:
    """The leaves of a pytree (a ParticleState, a CoupledState) by their paths."""
    import jax

    return {prefix + jax.tree_util.keystr(path): np.asarray(leaf)
            for path, leaf in jax.tree_util.tree_flatten_with_path(tree)[0]}


def _tree_from(z, prefix: str, template):
    """A pytree of ``template``'s structure and dtypes with the stored leaves (their stored
    shapes: a coupled run's 3-D buffer may have been resized)."""
    import jax
    import jax.numpy as jnp

    leaves, treedef = jax.tree_util.tree_flatten_with_path(template)
    new, slots = [], {}
    for path, leaf in leaves:
        key = prefix + jax.tree_util.keystr(path)
        if key not in z.files:
            raise RestartError(f"restart file lacks '{key}': written by another model or version")
        stored, want = z[key], np.shape(leaf)
        # the leading axis (the buffer's slots) may have been resized; the rest is the model's
        if np.ndim(stored) != len(want) or np.shape(stored)[1:] != want[1:] or stored.dtype.kind not in "biuf":
            raise RestartError(f"restart file's '{key}' has shape {np.shape(stored)} ({stored.dtype}), this run's "
                               f"{want}: written by another model or version")
        if len(want):
            slots.setdefault(jax.tree_util.keystr(path[:-1]), set()).add(np.shape(stored)[0])
        new.append(jnp.asarray(stored, jnp.asarray(leaf).dtype))
    # one particle set's arrays (a ParticleState: the leaves beside a "position") share its slots
    bad = {g or "state": sorted(n) for g, n in slots.items() if len(n) > 1 and f"{prefix}{g}.position" in z.files}
    if bad:
        raise RestartError(f"restart file's particle arrays disagree on their slots ({bad}): damaged, or written by "
                           "another version")
    return jax.tree_util.tree_unflatten(treedef, new)


def save(path, *, state, lists: dict, step: int, times, records, snapshots, wall: float, reallocations: int,
         case_toml: str, params: dict, counters: dict | None = None):
    """Write a checkpoint atomically (:func:`jaxsph.io.atomic_path`).

    state: the run's state pytree (a ParticleState, or a coupled run's CoupledState); lists:
    its neighbour lists by name; counters: further integers to restore."""
    from ..particles.neighbors import list_arrays

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    arrays = _tree_arrays("state", state)
    for name, nb in lists.items():
        arrays.update({f"{name}_{key}": value for key, value in list_arrays(nb).items()})
    arrays.update({
        "step": np.asarray(step, np.int64), "times": np.asarray(times, float),
        "wall": np.asarray(wall, float), "reallocations": np.asarray(reallocations, np.int64),
        "format": np.asarray(FORMAT), "case_toml": np.asarray(case_toml),
        "params": np.asarray(repr(sorted(params.items()))),
    })
    for key, value in (counters or {}).items():
        arrays[f"count_{key}"] = np.asarray(value, np.int64)
    for key in records[0]:
        arrays[f"rec_{key}"] = _stack(records, key)
    if snapshots:
        from .files import pad_snapshots

        snapshots = pad_snapshots(snapshots)
        for key in snapshots[0]:
            arrays[f"snap_{key}"] = _stack(snapshots, key)
    from .files import atomic_path

    with atomic_path(path) as tmp, open(tmp, "wb") as f:  # a file object: savez adds no suffix
        np.savez(f, **arrays)
    return path


def load(path, *, state_template, builders: dict, case_toml: str, params: dict):
    """(state, lists, step, times, records, snapshots, wall, reallocations) of a checkpoint
    written by :func:`save` for the same case and parameters. ``builders``: the neighbour
    builders by the names ``save`` was given their lists under (lists: a dict by those names).
    The counters: :func:`load_counters`."""
    path = Path(path)
    try:
        z = np.load(path, allow_pickle=False)
    except _UNREADABLE as err:
        raise unreadable(path, err) from None
    if not hasattr(z, "files"):  # one .npy array
        raise RestartError(f"{path}: not a restart file (one array, not a restart archive); remove it to start "
                           "from t = 0")
    try:
        with z:
            return _load(path, z, state_template, builders, case_toml, params)
    except RestartError as err:  # (a ValueError) said already; named by its file
        if str(path) in str(err):
            raise
        raise RestartError(f"{path}: {err}") from None
    except _UNREADABLE as err:  # a member cut short: its data are read here
        raise unreadable(path, err) from None


_UNREADABLE = (OSError, ValueError, TypeError, KeyError, IndexError, EOFError, zipfile.BadZipFile)


def unreadable(path, err) -> RestartError:
    """The error of a restart file that cannot be read: truncated (a full disk, a copy cut
    short), or no restart file at all."""
    if isinstance(err, KeyError):
        why = f"it lacks {err}: written by another version"
    elif isinstance(err, ValueError):  # numpy's words for a file that is no archive speak of pickles
        why = "it is no restart archive"
    else:
        why = f"truncated or damaged: {type(err).__name__}: {err}"
    return RestartError(f"{path}: the restart file is unreadable ({why}); remove it to start from t = 0, or give "
                        "the run's own file")


def _load(path, z, state_template, builders, case_toml, params):
    if "format" not in z.files:
        raise RestartError(f"{path}: not a restart file (no format record); remove it to start from t = 0")
    if int(z["format"]) != FORMAT:
        raise RestartError(f"{path}: restart format {int(z['format'])}, this version reads {FORMAT}")
    if str(z["case_toml"]) != case_toml:
        raise RestartError(f"{path}: written for another case definition; resume with the case it was written for")
    if str(z["params"]) != repr(sorted(params.items())):
        raise RestartError(f"{path}: written with other parameters ({z['params']}); resume with the same ones")
    state = _tree_from(z, "state", state_template)
    import jax

    dtype = next(leaf.dtype for leaf in jax.tree_util.tree_leaves(state) if leaf.dtype.kind == "f")
    try:
        lists = {name: b.restore({key[len(name) + 1:]: z[key] for key in z.files if key.startswith(name + "_")}, dtype)
                 for name, b in builders.items()}
    except KeyError as err:
        raise RestartError(f"restart file lacks {err}: written by another model or version") from None
    times = [float(t) for t in z["times"]]
    keys = [k[4:] for k in z.files if k.startswith("rec_")]
    records = [{k: z[f"rec_{k}"][i] for k in keys} for i in range(len(times))]
    skeys = [k[5:] for k in z.files if k.startswith("snap_")]
    snaps = [{k: z[f"snap_{k}"][i] for k in skeys} for i in range(len(times))] if skeys else []
    return state, lists, int(z["step"]), times, records, snaps, float(z["wall"]), int(z["reallocations"])


def load_counters(path) -> dict:
    """The ``counters`` a checkpoint was saved with."""
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k[6:]: int(z[k]) for k in z.files if k.startswith("count_")}
    except _UNREADABLE as err:
        raise unreadable(path, err) from None
