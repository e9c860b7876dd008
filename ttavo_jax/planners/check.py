"""The interface check run before a planner is simulated (docs/planners.md).

:func:`check_planner` traces ``init`` and ``step`` (and ``batch_step``) abstractly with
``jax.eval_shape`` on one scenario's observation: nothing runs. It rejects, with one
:class:`~ttavo_jax.planners.registry.PlannerError` line, a planner that raises while
tracing, returns something other than a ``Command``, a command whose fields are not
float scalars, a state whose structure, shapes or dtypes change from step to step, a
standard diagnostic of the wrong shape, or a batched step that disagrees with the
per-scenario one in structure.
"""

from __future__ import annotations

import functools
from typing import Any

import jax
import jax.numpy as jnp

from ttavo_jax.core.types import Command, Observation, Params
from ttavo_jax.planners.api import Planner
from ttavo_jax.planners.registry import PlannerError, _line


def _shape(x) -> tuple:
    return tuple(getattr(x, "shape", ()))


def standard_shapes(n_obstacles: int) -> dict[str, tuple[tuple, str]]:
    """Standard diagnostics: name → (shape, dtype kind: 'b' bool, 'i' int, 'f')."""
    return {
        "mode": ((), "i"),
        "release": ((), "b"),
        "velocity_nom": ((2,), "f"),
        "in_risk": ((n_obstacles,), "b"),
        "r_disc": ((n_obstacles,), "f"),
        "pre_empty": ((), "b"),
        "window_overflow": ((), "b"),
    }


def _check_command(ref: str, command: Any, n_obstacles: int, where: str) -> None:
    if not isinstance(command, Command):
        raise PlannerError(
            ref,
            f"{where} returned {type(command).__name__} as its command, not a Command",
        )
    for name in ("speed", "heading", "tether_length"):
        value = getattr(command, name)
        dtype = getattr(value, "dtype", None)
        if dtype is None or not jnp.issubdtype(dtype, jnp.floating):
            raise PlannerError(ref, f"{where}: Command.{name} must be a float array")
        if _shape(value) != ():
            raise PlannerError(
                ref, f"{where}: Command.{name} has shape {_shape(value)}, expected ()"
            )
    diag = command.diagnostics
    if diag is None:
        return
    if not isinstance(diag, dict):
        raise PlannerError(ref, f"{where}: Command.diagnostics must be a dict or None")
    for name, (shape, kind) in standard_shapes(n_obstacles).items():
        if name not in diag:
            continue
        value = diag[name]
        got = getattr(value, "dtype", None)
        ok_kind = got is not None and (
            got.kind == kind or (kind == "i" and got.kind in "iu")
        )
        if _shape(value) != shape or not ok_kind:
            raise PlannerError(
                ref,
                f"{where}: diagnostics[{name!r}] must have shape {shape} and dtype "
                f"kind {kind!r}, got {_shape(value)} {got}",
            )


def _same_tree(ref: str, a: Any, b: Any, what: str) -> None:
    ta, tb = jax.tree.structure(a), jax.tree.structure(b)
    if ta != tb:
        raise PlannerError(ref, f"{what}: the state's structure changed ({ta} → {tb})")
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        if _shape(x) != _shape(y) or x.dtype != y.dtype:
            raise PlannerError(
                ref,
                f"{what}: a state leaf changed from {_shape(x)} {x.dtype} to "
                f"{_shape(y)} {y.dtype}",
            )


def check_planner(
    planner: Planner, reference: str, params: Params, obs: Observation, dt: Any
) -> None:
    """Trace ``planner`` abstractly on one scenario (module docstring).

    Args:
        planner: the configured planner.
        reference: its name, for messages.
        params, obs, dt: one scenario's parameters, observation at t = 0 and Δt
            (arrays or ``jax.ShapeDtypeStruct``; no batch axis).

    Raises:
        PlannerError: the first problem found.
    """
    n_obs = _shape(obs.obstacles.active)[0]
    try:
        state = jax.eval_shape(planner.init, params, obs)
    except PlannerError:
        raise
    except Exception as err:
        raise PlannerError(reference, f"init failed: {_line(err)}") from None
    try:
        out = jax.eval_shape(planner.step, params, obs, state, dt)
    except Exception as err:
        raise PlannerError(reference, f"step failed: {_line(err)}") from None
    if not (isinstance(out, tuple) and len(out) == 2):
        raise PlannerError(reference, "step must return (Command, state)")
    command, nxt = out
    _check_command(reference, command, n_obs, "step")
    _same_tree(reference, state, nxt, "step")
    if planner.batch_step is not None:
        _check_batch(planner, reference, params, obs, state, dt, out)


def _check_batch(planner, reference, params, obs, state, dt, single) -> None:
    two = functools.partial(
        jax.tree.map, lambda x: jax.ShapeDtypeStruct((2, *_shape(x)), x.dtype)
    )
    batch_step = functools.partial(planner.batch_step, capacity=2)
    try:
        out = jax.eval_shape(batch_step, two(params), two(obs), two(state), two(dt))
    except Exception as err:
        raise PlannerError(reference, f"batch_step failed: {_line(err)}") from None
    want = jax.tree.map(
        lambda x: jax.ShapeDtypeStruct((2, *_shape(x)), x.dtype), single
    )
    _same_tree(reference, want, out, "batch_step vs step")
