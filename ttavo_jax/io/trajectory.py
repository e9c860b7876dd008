"""Trajectory files (docs/files.md): the recorded arrays of one rollout, as ``.npz``.

A trajectory file holds the (K, …) arrays of a rollout with only the active obstacle
slots, the obstacle dimensions, JSON strings of the parameters (the workflows add the
provenance to them), the static configuration and the metrics, and the scenario as
TOML text, so that ``parse_scenario`` of that text rebuilds the run.
"""

from __future__ import annotations

import dataclasses
import io
import json
import os
from collections.abc import Mapping
from typing import Any

import jax
import numpy as np

from ttavo_jax.config.scenario_text import dumps_scenario
from ttavo_jax.core.types import Config
from ttavo_jax.io.atomic import atomic_write
from ttavo_jax.sim.build import Simulation
from ttavo_jax.sim.spec import ScenarioSpec

# Arrays with an obstacle-slot axis (axis 1), sliced to the active slots on writing.
_SLOT_AXIS_KEYS = (
    "p_obs",
    "v_obs",
    "p_obs_seen",
    "v_obs_seen",
    "psi_obs",
    "r_disc",
    "r_tether",
    "d_bd",
    "hull",
    "in_risk",
)


def params_record(spec: ScenarioSpec) -> dict[str, Any]:
    """Every parameter used, keyed as docs/method.md §4, plus dt, duration, step
    count, planner, model, route, HROV speed, the USV model constants and current."""
    record: dict[str, Any] = spec.resolved_params()
    record.update(
        dt=spec.dt,
        duration=spec.duration,
        n_steps=spec.n_steps,
        planner=spec.planner,
        model=spec.model,
        route=[list(w) for w in spec.route],
        speed=spec.hrov_speed,
        surge_time_constant=spec.surge_time_constant,
        heading_time_constant=spec.heading_time_constant,
        yaw_rate_max=spec.yaw_rate_max,
        current=list(spec.current),
    )
    if spec.planner_params:
        record["planner_params"] = dict(spec.planner_params)
    return record


def config_record(config: Config) -> dict[str, Any]:
    """The full static Config as JSON-able values."""
    return dataclasses.asdict(config)


def trajectory_arrays(
    trajectory: Any,
    sim: Simulation,
    spec: ScenarioSpec,
    metrics: Mapping[str, Any] | None = None,
) -> dict[str, np.ndarray]:
    """The trajectory-file contents of a recorded rollout (docs/files.md).

    Args:
        trajectory: the :class:`~ttavo_jax.sim.rollout.Trajectory` (any dataclass of
            (K, …) arrays with those field names).
        sim: what was simulated (slot count, config).
        spec: the scenario (for the parameter record and the TOML text).
        metrics: optional per-run metrics (JSON-able), stored as ``metrics``.

    Returns:
        name → numpy array; obstacle axes hold only the active slots. ``params``,
        ``config`` and ``metrics`` are JSON strings, ``scenario`` the TOML text of
        ``spec``.
    """
    n = sim.n_obstacles
    out: dict[str, np.ndarray] = {}
    for field in dataclasses.fields(trajectory):
        if field.name == "diagnostics":  # a planner's own: diag_<name> arrays
            for key, value in (getattr(trajectory, field.name) or {}).items():
                out[f"diag_{key}"] = np.asarray(jax.device_get(value))
            continue
        value = np.asarray(jax.device_get(getattr(trajectory, field.name)))
        if field.name in _SLOT_AXIS_KEYS:
            value = value[:, :n]
        out[field.name] = value
    obs = sim.scenario.obstacles
    out["obs_dims"] = np.stack(
        [np.asarray(obs.length), np.asarray(obs.beam), np.asarray(obs.draft)], -1
    )[:n]
    out["obs_active"] = np.asarray(obs.active)[:n]
    out["params"] = np.asarray(json.dumps(params_record(spec)))
    out["config"] = np.asarray(json.dumps(config_record(sim.config)))
    out["scenario"] = np.asarray(dumps_scenario(spec))
    if metrics is not None:
        out["metrics"] = np.asarray(json.dumps(metrics))
    return out


def save_trajectory(path: str | os.PathLike, arrays: Mapping[str, np.ndarray]) -> None:
    """Write a trajectory ``.npz`` atomically (an existing file is replaced whole)."""
    buffer = io.BytesIO()
    np.savez_compressed(buffer, **arrays)
    atomic_write(path, buffer.getvalue())


def load_trajectory(path: str | os.PathLike) -> dict[str, Any]:
    """Read a trajectory file: arrays as numpy, ``params``/``config``/``metrics``
    decoded from JSON, ``scenario`` as TOML text."""
    with np.load(path, allow_pickle=False) as f:
        out: dict[str, Any] = {k: f[k] for k in f.files}
    for key in ("params", "config", "metrics"):
        if key in out:
            out[key] = json.loads(str(out[key]))
    if "scenario" in out:
        out["scenario"] = str(out["scenario"])
    return out
