"""Figures of reference trajectories (docs/avoidability.md)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np


def reference_figure(
    arrays: Mapping[str, Any],
    title: str = "",
    planner: Mapping[str, Any] | None = None,
):
    """Plan view and margins of a reference trajectory, optionally beside a planner's.

    Args:
        arrays: trajectory-file arrays of the reference (``p_usv`` (K, 3), ``p_hrov``,
            ``p_obs`` (K, N, 3), ``d_bd`` (K, N), ``m_tet`` (K,), ``t`` (K,)).
        planner: the same arrays of a planner run of the same encounter, or None.

    Returns:
        a matplotlib Figure.
    """
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11, 4.2), layout="constrained")
    ax, bx = fig.subplots(1, 2, width_ratios=[1.6, 1])
    runs = [("reference", arrays, "tab:green")]
    if planner is not None:
        runs.append(("planner", planner, "tab:red"))
    p_obs = np.asarray(arrays["p_obs"])
    for i in range(p_obs.shape[1]):
        ax.plot(p_obs[:, i, 0], p_obs[:, i, 1], color="0.55", lw=1)
        ax.annotate(f"vessel {i + 1}", p_obs[0, i, :2], fontsize=8, color="0.4")
    hrov = np.asarray(arrays["p_hrov"])
    ax.plot(hrov[:, 0], hrov[:, 1], "k--", lw=1, label="HROV")
    for name, run, color in runs:
        p = np.asarray(run["p_usv"])
        ax.plot(p[:, 0], p[:, 1], color=color, lw=1.5, label=f"USV ({name})")
        t = np.asarray(run["t"])
        d = np.min(np.where(np.isfinite(run["d_bd"]), run["d_bd"], np.inf), axis=1)
        bx.plot(t, d, color=color, label=f"min d_bd ({name})")
        bx.plot(t, run["m_tet"], color=color, ls=":", label=f"m_tet ({name})")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.legend(fontsize=8)
    bx.axhline(0.0, color="k", lw=0.8)
    bx.set_xlabel("t [s]")
    bx.set_ylabel("margin [m]")
    bx.legend(fontsize=8)
    fig.suptitle(title)
    return fig


def _plan_panel(ax, ref: Mapping[str, Any], run: Mapping[str, Any], title: str) -> None:
    p_obs = np.asarray(ref["p_obs"])
    for i in range(p_obs.shape[1]):
        ax.plot(p_obs[:, i, 0], p_obs[:, i, 1], color="0.6", lw=1)
    hrov = np.asarray(ref["p_hrov"])
    ax.plot(hrov[:, 0], hrov[:, 1], "k--", lw=1, label="HROV")
    ax.plot(
        ref["p_usv"][:, 0], ref["p_usv"][:, 1], color="tab:green", label="reference"
    )
    ax.plot(run["p_usv"][:, 0], run["p_usv"][:, 1], color="tab:red", label="planner")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title(title, fontsize=9)
    ax.set_xlabel("x [m]")


def failure_runs(result: Any, point: int, s: int) -> tuple[dict, dict]:
    """The planner's run and the reference trajectory of a sweep's encounter ``s``
    under point ``point``, recomputed (rollout and classification) as trajectory
    arrays of the active obstacles: ``(planner, reference)``.

    Args:
        result: a finished :class:`~ttavo_jax.studies.sweep.result.SweepResult`.
    """
    import jax

    from ttavo_jax.avoid.classify import classify
    from ttavo_jax.sim.rollout import rollout
    from ttavo_jax.studies.avoid.batch import take
    from ttavo_jax.studies.avoid.encounter import obstacle_tracks

    sweep = result.sweep
    p = sweep.points[point]
    with jax.enable_x64(sweep.dtype == "float64"):
        params = p.params(jax.numpy.dtype(sweep.dtype))
        scen = take(result.scenarios, s)
        traj, _ = rollout(p.config(), params, scen, sweep.n_steps, p.model)
        ref = classify(
            p.config(),
            params,
            scen,
            sweep.n_steps,
            p.model,
            key=jax.random.key(int(s)),
            prove=False,
        ).reference
    obs = scen.obstacles
    active = np.asarray(obs.active)
    dims = np.stack([np.asarray(obs.length), np.asarray(obs.beam)], -1)[active]
    tracks = obstacle_tracks(scen, ref["t"])
    reference = dict(ref, p_obs=tracks["p_obs"][:, active], obs_dims=dims)
    reference["psi_obs"] = tracks["psi_obs"][:, active]
    reference["r_tether"] = np.asarray(ref["r_tether"])[:, active]
    planner = {
        k: np.asarray(getattr(traj, k))
        for k in ("t", "p_usv", "p_hrov", "p_obs", "psi_obs", "r_tether")
    }
    for k in ("p_obs", "psi_obs", "r_tether"):
        planner[k] = planner[k][:, active]
    planner["obs_dims"] = dims
    return planner, reference


def failures_figure(
    result: Any, point: int, scenarios: list[int], runs: Mapping | None = None
):
    """Small multiples: a sweep point's trajectory beside the reference trajectory,
    for the encounters ``scenarios`` (recomputed here: rollout and classification).

    Args:
        result: a finished :class:`~ttavo_jax.studies.sweep.result.SweepResult`.
        point: the point index j.
        scenarios: encounter indices (each avoidable, unsafe for point j).
        runs: scenario → :func:`failure_runs` already computed (the others are).
    """
    from matplotlib.figure import Figure

    label = result.sweep.points[point].label
    fig = Figure(figsize=(4.2 * len(scenarios), 4.0), layout="constrained")
    axes = np.atleast_1d(fig.subplots(1, len(scenarios)))
    for ax, s in zip(axes, scenarios, strict=True):
        run, ref = (runs or {}).get(s) or failure_runs(result, point, s)
        _plan_panel(ax, ref, run, f"scenario {s}: {label} vs reference")
    axes[0].set_ylabel("y [m]")
    axes[0].legend(fontsize=8)
    return fig


def failure_animation(
    result: Any, point: int, s: int, runs: Mapping | None = None, fmt: str = "gif"
) -> bytes:
    """The animation of encounter ``s``: point ``point``'s run beside the reference."""
    from ttavo_jax.studies.figures.animate import animation_bytes

    run, ref = (runs or {}).get(s) or failure_runs(result, point, s)
    label = result.sweep.points[point].label
    panels = [(f"planner ({label})", run), ("reference", ref)]
    return animation_bytes(panels, fmt, title=f"scenario {s}")


def reference_animation(
    spec: Any, reference: Mapping[str, Any], fmt: str, x64: bool, title: str = ""
) -> bytes:
    """``ttavo avoid --animate``: the planner's run of ``spec`` (simulated here)
    beside the reference trajectory ``reference`` (trajectory arrays)."""
    from ttavo_jax.studies.figures.animate import animation_bytes
    from ttavo_jax.studies.run.simulate import run_arrays, simulate_spec

    sim, traj, summary = simulate_spec(spec, x64=x64)
    planner = run_arrays(traj, sim, spec, summary, x64=x64)
    panels = [(f"planner ({spec.planner})", planner), ("reference", reference)]
    return animation_bytes(panels, fmt, title=title)
