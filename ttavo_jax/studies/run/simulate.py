"""One closed-loop run of a scenario: simulate, summarise, make the trajectory file.

``ttavo simulate``, ``ttavo paper`` and the notebooks all run scenarios through
:func:`simulate_spec`, summarise them with :func:`metrics_summary` (the per-run metrics
of docs/method.md §6) and write them with :func:`run_arrays` (the trajectory file of
docs/files.md, with the run's precision and provenance in its ``params``).
"""

from __future__ import annotations

import contextlib
import io
import json
import os
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ttavo_jax.config.kit import ConfigError

DTYPES = ("float32", "float64")


def dtype_name(x64: bool) -> str:
    """``"float64"`` if ``x64`` else ``"float32"`` (the precision a run computes in)."""
    return DTYPES[bool(x64)]


def metrics_summary(metrics: Any, n_obstacles: int) -> dict[str, Any]:
    """Per-run metrics (docs/method.md §6) of ONE run as JSON-able Python values.

    Only the first ``n_obstacles`` (active) slots are reported in
    ``d_bd_min_per_obstacle``; with no obstacle ``d_bd_min`` and
    ``hull_clearance_min`` are None (no encounter) and count as safe.

    Args:
        metrics: the :class:`~ttavo_jax.core.metrics.Metrics` of one run (host or
            device arrays; ``d_bd_min`` has shape (N,), the rest are scalars).
        n_obstacles: number of real obstacles (the first slots).
    """
    per = [float(x) for x in np.asarray(metrics.d_bd_min)[:n_obstacles]]
    d_bd_min = min(per) if per else None
    m_tet_min = float(metrics.m_tet_min)
    hull = float(metrics.hull_clearance_min) if n_obstacles else None
    error = int(getattr(metrics, "planner_error_step", -1))
    checks = {}  # only when the simulator had to step in (docs/planners.md)
    if error >= 0:
        checks["planner_error_step"] = error
    if int(getattr(metrics, "limit_violations", 0)) > 0:
        checks["limit_violations"] = int(metrics.limit_violations)
    return {
        "d_bd_min_per_obstacle": per,
        "d_bd_min": d_bd_min,
        "m_tet_min": m_tet_min,
        "tether_length_max": float(metrics.tether_length_max),
        "release_time": float(metrics.release_time),
        "emergency_steps": int(metrics.emergency_steps),
        "hull_clearance_min": hull,
        "tracking_error_mean": float(metrics.tracking_error_mean),
        "tracking_error_max": float(metrics.tracking_error_max),
        "steps": int(metrics.steps),
        "safe": bool(
            (d_bd_min is None or d_bd_min > 0) and m_tet_min > 0 and error < 0
        ),
        **checks,
    }


def simulate_spec(spec: Any, record: bool = True, x64: bool = False):
    """Build and roll out one scenario.

    Args:
        spec: a validated :class:`~ttavo_jax.sim.spec.ScenarioSpec`.
        record: keep the per-step trajectory (False: metrics only, faster).
        x64: compute in float64 (scoped with ``jax.enable_x64``; the default float32
            ignores any global x64 setting of the caller).

    Returns:
        ``(sim, trajectory, summary)``: the built
        :class:`~ttavo_jax.sim.build.Simulation`, the host-side trajectory (empty
        when ``record`` is False) and :func:`metrics_summary`.
    """
    import jax

    from ttavo_jax.sim.build import build
    from ttavo_jax.sim.rollout import rollout

    with jax.enable_x64(bool(x64)):
        sim = build(spec)
        traj, metrics = rollout(
            sim.config, sim.params, sim.scenario, sim.n_steps, sim.model, record
        )
        traj, metrics = jax.device_get((traj, metrics))
    return sim, traj, metrics_summary(metrics, sim.n_obstacles)


def run_arrays(
    trajectory: Any,
    sim: Any,
    spec: Any,
    summary: Mapping[str, Any] | None = None,
    x64: bool = False,
) -> dict[str, np.ndarray]:
    """The trajectory file's arrays (docs/files.md) of a recorded run.

    As :func:`ttavo_jax.io.trajectory.trajectory_arrays`, with two more keys in the
    ``params`` record: ``dtype`` (the run's precision, so that
    ``ttavo simulate TRAJ.npz`` reruns it the same way) and ``provenance``
    (:func:`ttavo_jax.runtime.provenance`).
    """
    from ttavo_jax.io.trajectory import trajectory_arrays
    from ttavo_jax.runtime import provenance

    arrays = trajectory_arrays(trajectory, sim, spec, summary)
    record = json.loads(str(arrays["params"]))
    record.update(dtype=dtype_name(x64), provenance=provenance())
    arrays["params"] = np.asarray(json.dumps(record))
    return arrays


def recorded_x64(data: Mapping[str, Any]) -> bool:
    """Whether a loaded trajectory file was computed in float64.

    Reads the ``params`` record's ``dtype``; files written before it was recorded
    are judged by the dtype of their ``t`` array.
    """
    params = data.get("params")
    if isinstance(params, Mapping) and params.get("dtype") in DTYPES:
        return params["dtype"] == "float64"
    t = data.get("t")
    return t is not None and np.asarray(t).dtype == np.float64


def trajectory_scenario(path: str | os.PathLike) -> tuple[Any, bool]:
    """The scenario embedded in a trajectory file, to run it again.

    Args:
        path: a trajectory ``.npz`` written by ``ttavo simulate`` or ``ttavo paper``.

    Returns:
        ``(spec, x64)``: the ScenarioSpec of its ``scenario`` TOML text (with its
        ``[params]``), and whether it was computed in float64.

    Raises:
        ConfigError: the file is missing, not a trajectory file, or its scenario is
            invalid (``PATH[scenario]: KEY: ...``).
    """
    import zipfile

    from ttavo_jax.config import kit
    from ttavo_jax.config.scenario import parse_scenario
    from ttavo_jax.io.trajectory import load_trajectory

    try:
        data = load_trajectory(path)
    except FileNotFoundError:
        raise ConfigError(path, "(file)", "file not found") from None
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as err:
        raise ConfigError(path, "(file)", f"not a trajectory file ({err})") from None
    if "scenario" not in data:
        raise ConfigError(path, "scenario", "missing: not a ttavo trajectory file")
    label = f"{path}[scenario]"
    spec = parse_scenario(kit.loads_toml(data["scenario"], label), label)
    return spec, recorded_x64(data)


@contextlib.contextmanager
def reported_as(path: str | os.PathLike, key: str = "--out") -> Iterator[None]:
    """Turn an OSError while writing ``path`` into ConfigError(path, key, reason)."""
    try:
        yield
    except OSError as err:
        raise ConfigError(str(path), key, err.strerror or str(err)) from None


def write_file(path: Path, data: bytes | str, key: str = "--out") -> None:
    """Atomic write; an OSError becomes ConfigError(path, key, reason)."""
    from ttavo_jax.io.atomic import atomic_write

    with reported_as(path, key):
        atomic_write(path, data)


def figure_bytes(fig: Any, fmt_name: str = "png", dpi: int = 130) -> bytes:
    """A matplotlib Figure rendered to bytes in the format ``fmt_name``."""
    buffer = io.BytesIO()
    fig.savefig(buffer, format=fmt_name, dpi=dpi)
    return buffer.getvalue()


def fmt(x: Any, digits: int = 2) -> str:
    """A metric for a text table: ``—`` for None, ``yes``/``no``, fixed digits."""
    if x is None:
        return "—"
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, int):
        return str(x)
    return f"{x:.{digits}f}"


def format_metrics(summary: Mapping[str, Any]) -> str:
    """The per-run metrics (docs/method.md §6) as aligned text lines."""
    per = summary["d_bd_min_per_obstacle"]
    vessels = "  ".join(f"vessel {i + 1}: {fmt(v)}" for i, v in enumerate(per))
    rows = [
        ("d_bd,min [m]", f"{vessels}  (min {fmt(summary['d_bd_min'])})"),
        ("m_tet,min [m]", fmt(summary["m_tet_min"])),
        ("L_max reached [m]", fmt(summary["tether_length_max"])),
        ("time in release [s]", fmt(summary["release_time"], 1)),
        ("emergency steps", fmt(summary["emergency_steps"])),
        ("hull clearance min [m]", fmt(summary["hull_clearance_min"])),
        (
            "tracking error [m]",
            f"mean {fmt(summary['tracking_error_mean'])}  "
            f"max {fmt(summary['tracking_error_max'])}",
        ),
        ("safe", fmt(summary["safe"])),
    ]
    return "\n".join(f"  {name:<24}{value}" for name, value in rows)
