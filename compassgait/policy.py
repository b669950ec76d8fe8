"""Policies as files: a solved policy with everything needed to use it without re-solving.

A :class:`Policy` holds the greedy policy [S], the values [S] and (when kept) Q [S, A], the
grid it is indexed on, the action set (a stacked :class:`~compassgait.control.base.Controller`
[A]), the interpolation rule of its lookup, the terrain distribution it was solved for
(heights [K], probs [K]) and the ``spec_hash`` of the transition table it came from.
:func:`save_policy` writes it to one ``.npz`` (atomic; plain arrays and JSON text, no pickle);
:func:`load_policy` reads it back. :meth:`Policy.check_matches` refuses a policy used with a
different table, grid or action set with one line naming what differs; the closed loop
(:func:`compassgait.closed_loop.closed_loop_walks`) and the environment
(:meth:`Policy.env_policy`) call it before using the policy.

File layout (``.npz``): ``policy`` [S] int32, ``values`` [S], ``q`` [S, A] (absent when not
kept), ``heights`` [K], ``probs`` [K], ``actions.<field>`` one array per array field of the
action set, and ``meta``: a JSON string with ``format``, ``grid`` (axes), ``interpolation``,
``table_spec_hash``, ``controller`` (type ``module:QualName`` and, for classes outside the
package, their source hash), ``action_static`` (static fields) and ``info`` (free-form:
cost, weights, gamma, terrain description).
"""

from __future__ import annotations

import dataclasses
import importlib
import json
from pathlib import Path

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from compassgait.control.base import (
    Controller,
    check_controller,
    controller_identity,
    controller_type_name,
    select,
)
from compassgait.io import atomic_savez, check_output_path
from compassgait.mdp.grid import Grid
from compassgait.mdp.interpolation import check_rule
from compassgait.mdp.lookup import policy_action
from compassgait.mdp.table import TransitionTable
from compassgait.terrain import check_heights, discrete

POLICY_FORMAT = 1
"""Bump when the layout of a policy file changes."""


def _fields(controller) -> tuple[dict, dict]:
    """(array fields name -> np.ndarray, static fields name -> JSON value) of a controller."""
    arrays, static = {}, {}
    for f in dataclasses.fields(controller):
        v = getattr(controller, f.name)
        if f.metadata.get("static", False):
            static[f.name] = v if isinstance(v, (str, int, float, bool, type(None))) else repr(v)
        elif isinstance(v, eqx.Module):
            raise ValueError(f"actions.{f.name}: a controller field that is itself a Module "
                             "cannot be saved in a policy file (use array fields)")
        else:
            arrays[f.name] = np.asarray(v)
    return arrays, static


def _diff_actions(a, b) -> str | None:
    """Why two action sets differ (one phrase), or None when they are the same."""
    ta, tb = controller_type_name(a), controller_type_name(b)
    if ta != tb:
        return f"controller type {ta} vs {tb}"
    na, nb = np.shape(a.alpha_des), np.shape(b.alpha_des)
    if na != nb:
        return f"{na[0] if na else 1} vs {nb[0] if nb else 1} actions"
    (fa, sa), (fb, sb) = _fields(a), _fields(b)
    if sa != sb:
        return f"static fields {sa} vs {sb}"
    for name in fa:
        if fa[name].shape != fb[name].shape:
            return f"field {name} shape {fa[name].shape} vs {fb[name].shape}"
        if not np.array_equal(fa[name], fb[name]):
            i = np.argwhere(fa[name] != fb[name])[0]
            return f"field {name} differs (first at index {tuple(int(j) for j in i)})"
    return None


def _diff_grid(a: Grid, b: Grid) -> str | None:
    da, db = a.to_dict(), b.to_dict()
    for name in da:
        if da[name] != db[name]:
            return (f"grid axis {name} ({len(da[name])} values "
                    f"{da[name][0]:.4g}..{da[name][-1]:.4g} vs {len(db[name])} values "
                    f"{db[name][0]:.4g}..{db[name][-1]:.4g})")
    return None


class Policy(eqx.Module):
    """A solved policy and what it belongs to (see the module docstring).

    Fields: policy [S] (int32, the greedy action index per grid state, 0 = fall state);
    values [S] (V, costs); q [S, A] or None; grid (S = grid.n_states); actions: stacked
    controller set [A]; heights [K] [m] and probs [K]: the terrain it was solved for;
    interpolation: the lookup rule (``"nearest"``: ``policy`` at the bin of the state; the
    others: the greedy action of Q interpolated at the state, so Q is required);
    table_spec_hash: the source table's ``spec_hash``; info: JSON text (cost, weights,
    gamma, terrain).
    """

    policy: jnp.ndarray
    values: jnp.ndarray
    q: jnp.ndarray | None
    grid: Grid
    actions: Controller
    heights: jnp.ndarray
    probs: jnp.ndarray
    interpolation: str = eqx.field(static=True, default="nearest")
    table_spec_hash: str = eqx.field(static=True, default="")
    info: str = eqx.field(static=True, default="{}")

    def __check_init__(self):
        s = self.grid.n_states
        if np.shape(self.policy) != (s,):
            raise ValueError(f"Policy.policy: expected [S] = [{s}] (grid states + fall), got "
                             f"{np.shape(self.policy)}")
        if np.shape(self.values) != (s,):
            raise ValueError(f"Policy.values: expected [{s}], got {np.shape(self.values)}")
        n_act = check_controller(self.actions, "Policy.actions", stacked=True)
        if self.q is not None and np.shape(self.q) != (s, n_act):
            raise ValueError(f"Policy.q: expected [S, A] = [{s}, {n_act}], got "
                             f"{np.shape(self.q)}")
        p = np.asarray(self.policy)
        if p.size and (p.min() < 0 or p.max() >= n_act):
            raise ValueError(f"Policy.policy: action indices must lie in [0, {n_act}), got "
                             f"{p.min()}..{p.max()}")
        check_rule(self.interpolation)
        if self.interpolation != "nearest" and self.q is None:
            raise ValueError(f"Policy.q: interpolation={self.interpolation!r} looks up the "
                             "greedy action of interpolated Q, so Q [S, A] is required")
        check_heights(self.heights, "Policy.heights")
        discrete(self.probs, self.heights)

    @property
    def n_states(self) -> int:
        return int(np.shape(self.policy)[0])

    @property
    def n_actions(self) -> int:
        return int(np.shape(self.actions.alpha_des)[0])

    @property
    def lookup(self):
        """What the closed loop looks up: ``policy`` [S] (nearest) or ``q`` [S, A]."""
        return self.policy if self.interpolation == "nearest" else self.q

    @property
    def meta(self) -> dict:
        """``info`` parsed (cost, weights, gamma, terrain)."""
        return json.loads(self.info)

    def mismatch(self, *, table: TransitionTable | None = None, grid: Grid | None = None,
                 actions: Controller | None = None,
                 interpolation: str | None = None) -> str | None:
        """What differs between this policy and the given table / grid / action set /
        interpolation rule (one phrase), or None when everything given matches."""
        if table is not None:
            if self.table_spec_hash and table.spec_hash and (
                    table.spec_hash != self.table_spec_hash):
                return (f"table spec_hash {table.spec_hash[:12]} vs the policy's "
                        f"{self.table_spec_hash[:12]} (a table built from other inputs)")
            if table.n_actions != self.n_actions:
                return f"{table.n_actions} table actions vs the policy's {self.n_actions}"
            grid = table.grid if grid is None else grid
        if grid is not None:
            d = _diff_grid(grid, self.grid)
            if d is not None:
                return d + " vs the policy's"
        if actions is not None:
            d = _diff_actions(actions, self.actions)
            if d is not None:
                return f"action set: {d} (given vs the policy's)"
        if interpolation is not None and interpolation != self.interpolation:
            return f"interpolation {interpolation!r} vs the policy's {self.interpolation!r}"
        return None

    def check_matches(self, *, table=None, grid=None, actions=None, interpolation=None,
                      name: str = "policy") -> None:
        """``ValueError`` (one line naming what differs) unless the policy belongs to the
        given table / grid / action set / interpolation rule."""
        d = self.mismatch(table=table, grid=grid, actions=actions, interpolation=interpolation)
        if d is not None:
            raise ValueError(f"{name}: does not belong here: {d}")

    def action_at(self, x):
        """(on_grid, action index) at true state x [4] (traceable), the closed loop's rule."""
        return policy_action(self.grid, self.lookup, x, "stop", self.interpolation)

    def env_policy(self, env_params):
        """A policy function for :func:`compassgait.env.rollout`: ``f(policy_params, key,
        obs, index) -> controller`` (the policy's controller at the observed state; the
        environment steps with a controller passed as its action). Refused unless the
        environment bins states on the policy's grid."""
        self.check_matches(grid=env_params.grid)
        pol = self

        def f(_policy_params, _key, obs, index):
            if pol.interpolation == "nearest":
                a = pol.policy[index]
            else:
                a = pol.action_at(obs)[1]
            return select(pol.actions, a)

        return f


def policy_from_result(result, table: TransitionTable, actions: Controller, probs, *,
                       interpolation: str = "nearest", info: dict | None = None) -> Policy:
    """A :class:`Policy` from one value-iteration result (``VIResult``: policy [S],
    values [S], q [S, A] or None), the table it was solved on, the table's action set [A] and
    the terrain probabilities [K] over ``table.heights``."""
    if not isinstance(table, TransitionTable):
        raise ValueError("table: expected a compassgait.mdp.TransitionTable")
    n_act = check_controller(actions, "actions", stacked=True)
    if n_act != table.n_actions:
        raise ValueError(f"actions: {n_act} actions but the table has {table.n_actions}")
    pol = np.asarray(result.policy)
    if pol.ndim != 1:
        raise ValueError(f"result.policy: expected one policy [S], got shape {pol.shape}; "
                         "pick one problem of a batch first")
    q = None if getattr(result, "q", None) is None else jnp.asarray(result.q)
    return Policy(policy=jnp.asarray(pol, jnp.int32), values=jnp.asarray(result.values),
                  q=q, grid=table.grid, actions=actions,
                  heights=jnp.asarray(table.heights, jnp.float64),
                  probs=jnp.asarray(discrete(probs, np.asarray(table.heights))),
                  interpolation=check_rule(interpolation), table_spec_hash=table.spec_hash,
                  info=json.dumps(info or {}, sort_keys=True, default=str))


def save_policy(path, policy, table: TransitionTable | None = None,
                actions: Controller | None = None, probs=None, *,
                interpolation: str = "nearest", info: dict | None = None) -> Path:
    """Write a policy file (``.npz``, atomic). ``policy``: a :class:`Policy`, or a
    ``VIResult`` with the ``table``, its ``actions`` [A] and ``probs`` [K] it was solved with
    (see :func:`policy_from_result`). Returns the path."""
    path = check_output_path(path, "path", suffix=".npz")
    if not isinstance(policy, Policy):
        if table is None or actions is None or probs is None:
            raise ValueError("save_policy: a VIResult needs table=, actions= and probs= (or "
                             "pass a Policy)")
        policy = policy_from_result(policy, table, actions, probs,
                                    interpolation=interpolation, info=info)
    arrays, static = _fields(policy.actions)
    meta = {"format": POLICY_FORMAT, "grid": policy.grid.to_dict(),
            "interpolation": policy.interpolation, "table_spec_hash": policy.table_spec_hash,
            "controller": controller_identity(policy.actions), "action_static": static,
            "action_fields": sorted(arrays), "info": json.loads(policy.info)}
    out = {"policy": np.asarray(policy.policy, np.int32),
           "values": np.asarray(policy.values, np.float64),
           "heights": np.asarray(policy.heights, np.float64),
           "probs": np.asarray(policy.probs, np.float64),
           "meta": np.asarray(json.dumps(meta, sort_keys=True))}
    if policy.q is not None:
        out["q"] = np.asarray(policy.q, np.float64)
    out.update({f"actions.{k}": v for k, v in arrays.items()})
    return atomic_savez(path, **out)


def _import_controller(type_name: str):
    mod, _, qual = type_name.partition(":")
    try:
        obj = importlib.import_module(mod)
        for part in qual.split("."):
            obj = getattr(obj, part)
    except (ImportError, AttributeError) as exc:
        raise ValueError(f"policy file: its controller type {type_name} cannot be imported "
                         f"({exc}); pass controller_cls= to load_policy") from exc
    return obj


def _build_controller(cls, arrays: dict, static: dict):
    fields = {k: jnp.asarray(v) for k, v in arrays.items()}
    try:
        return cls(**fields, **static)
    except TypeError:
        # a custom __init__ with other argument names: set the fields directly
        obj = object.__new__(cls)
        for k, v in {**fields, **static}.items():
            object.__setattr__(obj, k, v)
        return obj


def load_policy(path, *, controller_cls=None) -> Policy:
    """Read a policy file written by :func:`save_policy` (validated: a corrupted or foreign
    file raises ``ValueError``). The action set's class is imported from its recorded
    ``module:QualName``; pass ``controller_cls`` for a class that cannot be imported by name
    (e.g. one defined in a script); its name and (outside the package) source hash must match
    the recorded ones."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"policy file {path} not found")
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: np.asarray(z[k]) for k in z.files}
        meta = json.loads(str(data.pop("meta")))
    except Exception as exc:
        raise ValueError(f"policy file {path} is corrupted or not a policy file ({exc})") \
            from exc
    if meta.get("format") != POLICY_FORMAT:
        raise ValueError(f"policy file {path}: format {meta.get('format')} != {POLICY_FORMAT}")
    ident = meta["controller"]
    if controller_cls is None:
        cls = _import_controller(ident["type"])
    else:
        cls = controller_cls
        got = f"{cls.__module__}:{cls.__qualname__}"
        if got.split(":")[1] != ident["type"].split(":")[1]:
            raise ValueError(f"controller_cls={got}: the policy's controller type is "
                             f"{ident['type']}")
    if not (isinstance(cls, type) and issubclass(cls, Controller)):
        raise ValueError(f"policy file {path}: {ident['type']} is not a Controller class")
    arrays = {k: data.pop(f"actions.{k}") for k in meta["action_fields"]}
    actions = _build_controller(cls, arrays, meta.get("action_static", {}))
    now = controller_identity(actions)
    if now.get("source_sha256", None) != ident.get("source_sha256", None):
        raise ValueError(f"policy file {path}: controller {ident['type']}'s source changed "
                         "since the policy was saved (its torque may differ); re-solve")
    return Policy(policy=jnp.asarray(data["policy"]), values=jnp.asarray(data["values"]),
                  q=jnp.asarray(data["q"]) if "q" in data else None,
                  grid=Grid.from_dict(meta["grid"]), actions=actions,
                  heights=jnp.asarray(data["heights"]), probs=jnp.asarray(data["probs"]),
                  interpolation=meta["interpolation"],
                  table_spec_hash=meta["table_spec_hash"],
                  info=json.dumps(meta.get("info", {}), sort_keys=True))


def actions_from_table_metadata(meta: dict):
    """The action set [A] a saved table was built with, rebuilt from its metadata's spec
    (``read_metadata(path)["spec"]``): fields ``spec["actions"]``, type ``spec["controller"]``
    (tables without it were built with :class:`~compassgait.control.action.Action`)."""
    spec = meta.get("spec") or {}
    if "actions" not in spec:
        raise ValueError("table metadata has no action set in its spec (not built by "
                         "build_table with a path)")
    ident = spec.get("controller", {"type": "compassgait.control.action:Action"})
    cls = _import_controller(ident["type"])
    static_names = {f.name for f in dataclasses.fields(cls) if f.metadata.get("static", False)}
    arrays = {k: np.asarray(v) for k, v in spec["actions"].items() if k not in static_names}
    static = {k: v for k, v in spec["actions"].items() if k in static_names}
    return _build_controller(cls, arrays, static)


__all__ = ["POLICY_FORMAT", "Policy", "actions_from_table_metadata", "load_policy",
           "policy_from_result", "save_policy"]
