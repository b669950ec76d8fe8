"""The MDP transition table: every grid state x action x terrain height, one vectorised build.

A :class:`TransitionTable` holds, for S = N + 1 states (0 = fall), A actions and K heights,
arrays of shape [S, A, K]:

- ``next_index`` (int32): the successor state (the step's next Poincaré state binned on the
  grid; 0 when the step fell or the next state left the grid),
- ``distance`` [m], ``duration`` [s], ``energy`` [J]: the step's own outcome (what
  :func:`compassgait.step.step` returned, also where the successor is the fall state),
- ``fallen`` (bool): the step itself fell or was not a physical step (a successor 0 with
  ``fallen`` False means the step landed off the grid),
- ``status`` (int8): the step's :mod:`compassgait.status` code, or :data:`OFF_GRID` where
  the step crossed but its next state lies outside the grid — so a fall and leaving the grid
  are told apart (both have successor 0 in the chain).

Row 0 (the fall state) points to itself with zero distance/duration/energy and
``fallen=True``. This is the sparse transition tensor: (s, a) has at most K successors, with
probability ``probs[k]`` each (see :mod:`compassgait.terrain`).

:func:`compassgait.mdp.build.build_table` builds it (chunked, resumable, sharded over
devices). With a path the table is ``<path>`` (``.npz``) + ``<path minus .npz>.json``
(metadata: grid, heights, actions, params, package and code version, ``spec_hash`` of the
inputs and ``data_hash`` of the arrays). All writes are atomic (temporary file + rename).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from compassgait import status as step_status
from compassgait._version import __version__
from compassgait.code_version import code_version
from compassgait.control.action import Action
from compassgait.control.base import controller_identity
from compassgait.io import atomic_savez, write_json
from compassgait.mdp.grid import Grid
from compassgait.model.params import ModelParams

TABLE_FORMAT_VERSION = 2
"""Bump when the on-disk layout or the meaning of a field changes (2: ``status``, the step
layer's code version in the spec, heights in the data hash)."""
ARRAY_FIELDS = ("next_index", "distance", "duration", "energy", "fallen", "status")
OFF_GRID = len(step_status.NAMES)
"""Table successor status: the step crossed, but its next state lies outside the grid."""
STEP_CODE = ("model", "control", "step.py", "batch.py", "status.py", "terrain.py")
"""The package sources a table's contents depend on (their hash is in the table spec)."""


class TransitionTable(eqx.Module):
    """Transition tensor [S, A, K] (see module docstring). ``spec_hash`` identifies the inputs."""

    next_index: jnp.ndarray
    distance: jnp.ndarray
    duration: jnp.ndarray
    energy: jnp.ndarray
    fallen: jnp.ndarray
    heights: jnp.ndarray
    grid: Grid
    spec_hash: str = eqx.field(static=True, default="")
    status: jnp.ndarray | None = None

    def __check_init__(self):
        shp = np.shape(self.next_index)
        if len(shp) != 3:
            raise ValueError(f"TransitionTable.next_index: expected shape [S, A, K], got {shp}")
        for name in ARRAY_FIELDS[1:]:
            if name == "status" and self.status is None:
                continue  # optional (hand-made tables)
            if np.shape(getattr(self, name)) != shp:
                raise ValueError(f"TransitionTable.{name}: expected shape {shp}, got "
                                 f"{np.shape(getattr(self, name))}")
        if np.shape(self.heights) != (shp[2],):
            raise ValueError(f"TransitionTable.heights: expected shape [{shp[2]}], got "
                             f"{np.shape(self.heights)}")
        if shp[0] != self.grid.n_states:
            raise ValueError(f"TransitionTable: {shp[0]} rows but the grid has "
                             f"{self.grid.n_states} states (N + 1)")

    @property
    def n_states(self) -> int:
        return int(np.shape(self.next_index)[0])

    @property
    def n_actions(self) -> int:
        return int(np.shape(self.next_index)[1])

    @property
    def n_heights(self) -> int:
        return int(np.shape(self.next_index)[2])


# --- Specification and hashing ------------------------------------------------------------

def _leaves_dict(module) -> dict:
    """Every field of an equinox Module as JSON-able values (nested Modules as dicts)."""
    out = {}
    for f in module.__dataclass_fields__:
        v = getattr(module, f)
        if isinstance(v, eqx.Module):
            out[f] = _leaves_dict(v)
        elif isinstance(v, (str, int, float, bool)) or v is None:
            out[f] = v
        else:
            out[f] = np.asarray(v).tolist()
    return out


def table_spec(params: ModelParams, grid: Grid, actions: Action, heights) -> dict:
    """JSON-able description of everything the table depends on (hashed into ``spec_hash``)."""

    return {
        "format": TABLE_FORMAT_VERSION,
        "package_version": __version__,
        "code": code_version(*STEP_CODE),
        "params": _leaves_dict(params),
        "grid": grid.to_dict(),
        "heights": np.asarray(heights, dtype=np.float64).tolist(),
        "actions": _leaves_dict(actions),
        "controller": controller_identity(actions),  # the controller's type (and user code)
    }


def spec_hash(spec: dict) -> str:
    """sha256 of the canonical JSON of a :func:`table_spec` (floats printed round-trip exact)."""
    return hashlib.sha256(json.dumps(spec, sort_keys=True).encode()).hexdigest()


def data_hash(arrays: dict) -> str:
    """sha256 over the table arrays and heights (fixed field order, dtype and shape included)."""
    h = hashlib.sha256()
    for name in ARRAY_FIELDS + ("heights",):
        a = np.ascontiguousarray(arrays[name])
        h.update(f"{name}:{a.dtype.str}:{a.shape}".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def metadata_path(path) -> Path:
    p = Path(path)
    return p.with_suffix(".json")


def parts_dir(path) -> Path:
    p = Path(path)
    return p.with_suffix(".parts")


# --- Saving and loading -------------------------------------------------------------------

def save_table(path, table: TransitionTable, *, spec: dict | None = None,
               arrays: dict | None = None) -> Path:
    """Write ``table`` to ``path`` (.npz) and its metadata JSON (atomic, arrays first)."""
    path = Path(path)
    arrays = dict(arrays or {n: np.asarray(getattr(table, n)) for n in ARRAY_FIELDS})
    if arrays.get("status") is None:
        raise ValueError("table.status: a saved table needs its status codes (build_table)")
    arrays["heights"] = np.asarray(table.heights, np.float64)
    atomic_savez(path, **arrays)
    meta = {
        "format": TABLE_FORMAT_VERSION,
        "spec_hash": table.spec_hash,
        "data_hash": data_hash(arrays),
        "shape": list(arrays["next_index"].shape),
        "grid": table.grid.to_dict(),
        "heights": np.asarray(table.heights).tolist(),
        "spec": spec,
        "n_devices": len(jax.devices()),  # provenance only (results do not depend on it)
    }
    write_json(metadata_path(path), meta)
    return path


def read_metadata(path) -> dict:
    """The JSON metadata of a saved table; ``ValueError`` if missing or unreadable."""
    mp = metadata_path(path)
    try:
        meta = json.loads(Path(mp).read_text())
    except FileNotFoundError as exc:
        raise ValueError(f"table metadata {mp} is missing (a table file needs its .json)") \
            from exc
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"table metadata {mp} is corrupted ({exc}); delete it and rebuild") \
            from exc
    if not isinstance(meta, dict) or "spec_hash" not in meta or "data_hash" not in meta:
        raise ValueError(f"table metadata {mp} lacks spec_hash/data_hash; not a table file")
    return meta


def load_table(path, *, expected_hash: str | None = None) -> TransitionTable:
    """Load a saved table, verifying its data hash (and ``expected_hash`` if given)."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"table file {path} not found")
    meta = read_metadata(path)
    if meta.get("format") != TABLE_FORMAT_VERSION:
        raise ValueError(f"table {path}: format {meta.get('format')} != "
                         f"{TABLE_FORMAT_VERSION}; rebuild it")
    if expected_hash is not None and meta["spec_hash"] != expected_hash:
        raise ValueError(f"table {path}: spec_hash {meta['spec_hash'][:12]} != expected "
                         f"{expected_hash[:12]} (built from different inputs)")
    try:
        with np.load(path) as z:
            arrays = {n: np.asarray(z[n]) for n in ARRAY_FIELDS + ("heights",)}
    except Exception as exc:
        raise ValueError(f"table file {path} is corrupted or unreadable ({exc}); delete it "
                         "and rebuild") from exc
    if data_hash(arrays) != meta["data_hash"]:
        raise ValueError(f"table file {path} is corrupted: its data hash does not match the "
                         "metadata; delete it and rebuild")
    grid = Grid.from_dict(meta["grid"])
    return TransitionTable(grid=grid,
                           spec_hash=meta["spec_hash"],
                           **{n: jnp.asarray(v) for n, v in arrays.items()})


__all__ = [
    "ARRAY_FIELDS", "OFF_GRID", "STEP_CODE", "TABLE_FORMAT_VERSION", "TransitionTable",
    "data_hash", "load_table", "metadata_path", "parts_dir", "read_metadata", "save_table",
    "spec_hash", "table_spec",
]
