"""Non-JAX planners: a NumPy/Python step function behind ``jax.pure_callback``.

:func:`host_planner` turns a function written for NumPy arrays with a leading batch
axis B into a :class:`~ttavo_jax.planners.api.Planner` (docs/planners.md, "Planners
that are not JAX"). The simulator calls its ``batch_step`` once per step for the
whole batch, so the host function sees every scenario of the batch at once. An
exception in the host function, or a result of the wrong shape, makes that step's
commands NaN: the simulator marks those runs invalid (``planner_error``) and goes on.
"""

from __future__ import annotations

import dataclasses
import functools
import sys
from collections.abc import Callable, Mapping
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ttavo_jax.core.types import Command, Observation, Params
from ttavo_jax.planners.api import ParamSpec, Planner

# host_step(params, obs, state, dt) -> (speed, heading, tether_length, state), NumPy,
# leading axis B on every array; params: dict of (B,) arrays (§4 keys and the
# planner's own), obs: Observation of NumPy arrays, state: dict of (B, …) arrays.
HostStep = Callable[..., tuple[Any, Any, Any, Mapping[str, np.ndarray]]]


def _param_dict(params: Params) -> dict[str, jax.Array]:
    out = {f.name: getattr(params, f.name) for f in dataclasses.fields(params)}
    own = out.pop("planner")
    return {**out, **own}


def _numpy(tree: Any) -> Any:
    """The callback's arguments as NumPy arrays: ``pure_callback`` may pass
    ``jax.Array``s, whose every index or slice would dispatch a JAX operation."""
    return jax.tree.map(np.asarray, tree)


_WIDE = np.dtype(np.float64)


def _to_host(x: Any, wide: bool) -> np.ndarray:
    a = np.ascontiguousarray(np.asarray(x))
    return a.view(np.float64)[..., 0] if wide else a


def _from_host(x: Any, spec: Any, wide: bool) -> np.ndarray:
    if not wide:
        return np.asarray(x, spec.dtype)
    a = np.ascontiguousarray(np.asarray(x, np.float64))
    return a.view(np.uint32).reshape((*a.shape, 2))


def _callback(fn: Callable, result: Any, *args: Any) -> Any:
    """``jax.pure_callback(fn, result, *args)`` with float64 leaves carried as uint32
    pairs both ways: JAX converts a callback's arguments and results by the x64
    setting of the thread that runs it, which the ``jax.enable_x64`` context of a
    float64 run does not reach (its float64 would arrive as float32, and the results
    fail the dtype check)."""
    leaves, treedef = jax.tree.flatten(args)
    leaves = [jnp.asarray(x) for x in leaves]
    wide_in = [x.dtype == _WIDE for x in leaves]
    packed = [
        jax.lax.bitcast_convert_type(x, jnp.uint32) if w else x
        for x, w in zip(leaves, wide_in, strict=True)
    ]
    specs, out_def = jax.tree.flatten(result)
    wide_out = [np.dtype(r.dtype) == _WIDE for r in specs]
    carried = [
        jax.ShapeDtypeStruct((*r.shape, 2), jnp.uint32) if w else r
        for r, w in zip(specs, wide_out, strict=True)
    ]

    def host(*flat):
        values = [_to_host(a, w) for a, w in zip(flat, wide_in, strict=True)]
        out = jax.tree.leaves(fn(*jax.tree.unflatten(treedef, values)))
        return [
            _from_host(o, r, w) for o, r, w in zip(out, specs, wide_out, strict=True)
        ]

    out = jax.pure_callback(host, carried, *packed, vmap_method="sequential")
    out = [
        jax.lax.bitcast_convert_type(o, jnp.float64) if w else o
        for o, w in zip(out, wide_out, strict=True)
    ]
    return jax.tree.unflatten(out_def, out)


def _call(host_step, name, state_shapes, params, obs, state, dt):
    """The host side: run ``host_step`` on NumPy arrays; NaN commands on failure."""
    params, obs, state, dt = _numpy((params, obs, state, dt))
    batch = np.shape(dt)[0]
    dtype = np.asarray(dt).dtype
    try:
        speed, heading, length, new_state = host_step(params, obs, state, dt)
        out = [
            np.broadcast_to(np.asarray(x, dtype), (batch,))
            for x in (speed, heading, length)
        ]
        new_state = {
            k: np.asarray(new_state[k], np.dtype(dt_)).reshape((batch, *shape))
            for k, (shape, dt_) in state_shapes.items()
        }
    except Exception as err:  # a plug-in's failure: invalid runs, not a crash
        print(f"warning: planner {name}: {type(err).__name__}: {err}", file=sys.stderr)
        out = [np.full((batch,), np.nan, dtype) for _ in range(3)]
        new_state = {k: np.asarray(v) for k, v in state.items()}
    return (*out, new_state)


def host_planner(
    name: str,
    step: HostStep,
    state: Mapping[str, tuple[tuple[int, ...], Any]] | None = None,
    init: Callable[[dict, Observation], Mapping[str, np.ndarray]] | None = None,
    params: tuple[ParamSpec, ...] = (),
    description: str = "",
) -> Planner:
    """A planner whose step runs on the host in NumPy (module docstring).

    Args:
        name: shown in reports.
        step: ``step(params, obs, state, dt) -> (speed (B,) m/s, heading (B,) rad,
            tether_length (B,) m, state)`` on NumPy arrays with a leading batch axis.
        state: the per-scenario state: name → (shape, dtype) (default: none); a
            dtype of ``None`` is the run's float dtype (float32 or float64).
        init: ``init(params, obs) -> state`` on NumPy arrays (batch axis B); default:
            zeros of ``state``'s shapes.
        params: the planner's own parameters.
        description: one line for ``ttavo planners``.
    """
    declared = {k: (tuple(s), d) for k, (s, d) in (state or {}).items()}

    def resolved(float_dtype) -> dict[str, tuple[tuple[int, ...], np.dtype]]:
        return {
            k: (s, np.dtype(float_dtype if d is None else d))
            for k, (s, d) in declared.items()
        }

    def zeros(params, obs):
        batch = np.shape(obs.usv_position)[0]
        shapes = resolved(np.asarray(obs.usv_position).dtype)
        return {k: np.zeros((batch, *s), d) for k, (s, d) in shapes.items()}

    host_init = init or zeros

    def specs(batch, tree):
        return {k: jax.ShapeDtypeStruct((batch, *s), d) for k, (s, d) in tree.items()}

    def batch_init(p, obs):
        batch = obs.usv_position.shape[0]
        shapes = resolved(obs.usv_position.dtype)

        def call(p, obs):
            raw = host_init(*_numpy((p, obs)))
            return {
                k: np.asarray(raw[k], d).reshape((batch, *s))
                for k, (s, d) in shapes.items()
            }

        return _callback(call, specs(batch, shapes), _param_dict(p), obs)

    def batch_step(p, obs, st, dt, capacity=None):
        del capacity
        batch = dt.shape[0]
        shapes = resolved(dt.dtype)
        f = jax.ShapeDtypeStruct((batch,), dt.dtype)
        result = (f, f, f, specs(batch, shapes))
        call = functools.partial(_call, step, name, shapes)
        speed, heading, length, new = _callback(
            call, result, _param_dict(p), obs, st, dt
        )
        return Command(speed, heading, length), new

    one = functools.partial(jax.tree.map, lambda x: jnp.asarray(x)[None])
    first = functools.partial(jax.tree.map, lambda x: x[0])

    def init_one(p, obs):
        return first(batch_init(one(p), one(obs)))

    def step_one(p, obs, st, dt):
        cmd, new = batch_step(one(p), one(obs), one(st), jnp.asarray(dt)[None])
        return first(cmd), first(new)

    return Planner(
        name=name,
        init=init_one,
        step=step_one,
        params=params,
        batch_step=batch_step,
        description=description,
    )
