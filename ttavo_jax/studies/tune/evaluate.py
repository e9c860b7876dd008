"""The hard-planner judgement of a tuning run.

:func:`evaluate` runs the planner itself (``rollout.rollout_batch``, through the
sweep's chunk function: for TTA-VO the HARD planner, not its relaxation; for a
differentiable plug-in the same planner) on the held-out test encounters, once per
parameter point (start and tuned), and pairs the two; :func:`evaluation_table` is
its Markdown table.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ttavo_jax.config.tune import TuneConfig
from ttavo_jax.core.types import PARAM_KEYS, Params
from ttavo_jax.sim.rollout import windowed
from ttavo_jax.studies.sweep.runner import chunk_function
from ttavo_jax.studies.sweep.statistics import mcnemar_exact, wilson_interval
from ttavo_jax.studies.tune.result import TuneResult

# Short names of the tuned keys in tables and progress lines (the paper's symbols).
SHORT_NAMES = {
    "weight_tracking": "w1",
    "weight_smoothness": "w2",
    "weight_speed": "w3",
    "release_threshold": "eta_rel",
    "horizon": "T_h",
    "release_rate": "Ldot_rel",
    "distance_gain": "k_d",
    "tracking_distance": "d_ref",
}
PER_RUN_KEYS = (
    "safe",
    "d_bd_min",
    "m_tet_min",
    "tracking_error_mean",
    "emergency_steps",
)
EVAL_CHUNK = 128  # (point, encounter) runs per compiled batch


def short_name(key: str) -> str:
    return SHORT_NAMES.get(key, key)


def _take(tree: Any, index: Any) -> Any:
    return jax.tree.map(lambda x: x[index], tree)


def _pad(index: np.ndarray, size: int) -> np.ndarray:
    """``index`` padded to ``size`` entries by repeating its last one."""
    return np.concatenate([index, np.repeat(index[-1:], size - len(index))])


def _run_points(cfg: TuneConfig, stacked: Params, scen: Any, n: int, n_points: int):
    """Metrics of every (point, test encounter) run, point-major: (P·n,) arrays."""
    config = windowed(cfg.config, stacked)
    chunk = min(EVAL_CHUNK, n * n_points)
    fn = chunk_function(config, cfg.model, cfg.n_steps, chunk)
    point_idx = np.repeat(np.arange(n_points), n)
    scen_idx = np.tile(np.arange(n), n_points)
    parts: list[dict[str, np.ndarray]] = []
    for s in range(0, len(point_idx), chunk):
        p, q = point_idx[s : s + chunk], scen_idx[s : s + chunk]
        real = len(p)
        metrics = jax.device_get(
            fn(_take(stacked, _pad(p, chunk)), _take(scen, _pad(q, chunk)))
        )
        parts.append({k: np.asarray(v)[:real] for k, v in metrics.items()})
    allm = {k: np.concatenate([m[k] for m in parts]) for k in parts[0]}
    return allm, point_idx


def _point_summary(
    m: Mapping[str, np.ndarray], n: int, params: dict[str, float]
) -> dict[str, Any]:
    """One point's summary over its n test runs (JSON-able)."""
    k = int(m["safe"].astype(bool).sum())
    lo, hi = wilson_interval(k, n)
    return {
        "params": params,
        "safe": k,
        "safe_rate": k / n,
        "safe_ci95": [lo, hi],
        "tracking_error_mean": float(np.mean(m["tracking_error_mean"])),
        "m_tet_min_mean": float(np.mean(m["m_tet_min"])),
        "m_tet_min_median": float(np.median(m["m_tet_min"])),
        "m_tet_min_min": float(np.min(m["m_tet_min"])),
        "d_bd_min_mean": float(np.mean(m["d_bd_min"])),
        "d_bd_min_median": float(np.median(m["d_bd_min"])),
        "d_bd_min_min": float(np.min(m["d_bd_min"])),
        "emergency_steps_mean": float(np.mean(m["emergency_steps"])),
        "window_overflow_steps": int(np.sum(m["window_overflow_steps"])),
        "per_run": {key: m[key].tolist() for key in PER_RUN_KEYS},
    }


def evaluate(
    cfg: TuneConfig,
    points: Mapping[str, Mapping[str, float]],
    scenarios: Any,
    dtype: Any,
) -> dict[str, Any]:
    """Hard planner (``rollout_batch``) on the test encounters, one run per point.

    Call it inside ``jax.enable_x64(cfg.dtype == "float64")`` (as ``run_tuning``
    does) so that ``dtype`` is available.

    Args:
        cfg: the tuning configuration (test seed, planner, model, run length).
        points: label → parameter values over the start point (``{}``: the start).
        scenarios: Scenario batch of the n test encounters (leading axis n), from
            ``studies.tune.engine.encounter_batch(cfg, cfg.test_seed, …)``.
        dtype: float dtype of the runs.

    Returns:
        JSON-able dict: per label the metrics' summaries and the per-run values; with
        two points, their paired comparison (exact McNemar test on the safe flags).
    """
    labels = list(points)
    start, own = dict(cfg.start), dict(cfg.planner_start)

    def point_params(values: Mapping[str, float]) -> Params:
        fields = {k: v for k, v in values.items() if k in PARAM_KEYS}
        mine = {k: v for k, v in values.items() if k not in PARAM_KEYS}
        return Params.create(dtype, {**own, **mine}, **{**start, **fields})

    plist = [point_params(points[k]) for k in labels]
    stacked = jax.tree.map(lambda *x: jnp.stack(x), *plist)
    n = int(jax.tree.leaves(scenarios)[0].shape[0])
    allm, point_idx = _run_points(cfg, stacked, scenarios, n, len(labels))
    result: dict[str, Any] = {
        "test_seed": cfg.test_seed,
        "test_scenarios": n,
        "n_steps": cfg.n_steps,
        "planner": cfg.planner,
        "model": cfg.model,
        "static": dict(cfg.static),
        "points": {},
    }
    for j, label in enumerate(labels):
        m = {k: v[point_idx == j] for k, v in allm.items()}
        first = cfg.start_values()
        params = {**{t: first[t] for t in cfg.tune}, **points[label]}
        result["points"][label] = _point_summary(m, n, params)
    if len(labels) == 2:
        a = allm["safe"][point_idx == 0].astype(bool)
        b = allm["safe"][point_idx == 1].astype(bool)
        only_b, only_a = int((b & ~a).sum()), int((a & ~b).sum())
        result["paired"] = {
            "only_tuned_safe": only_b,
            "only_start_safe": only_a,
            "mcnemar_p": mcnemar_exact(only_b, only_a),
        }
    return result


def evaluation_table(result: TuneResult) -> str:
    """Markdown: start vs tuned on the test encounters (hard planner); with
    ``encounters = "avoidable"`` also on the avoidable test encounters only."""
    ev = result.evaluation
    lines = _evaluation_lines(ev, "held-out encounters")
    if "avoidable" in ev:
        lines += [
            "",
            *_evaluation_lines(
                ev["avoidable"], "avoidable held-out encounters (docs/avoidability.md)"
            ),
        ]
    return "\n".join(lines)


def _evaluation_lines(ev: Mapping[str, Any], what: str) -> list[str]:
    n = ev["test_scenarios"]
    lines = [
        f"Hard planner ({ev['planner']}, {ev['model']} USV), {n} {what} "
        f"(test seed {ev['test_seed']}), {ev['n_steps']} steps each.",
        "",
        "| parameters | safe [%] (95 % Wilson CI) | tracking error mean d_xy [m] "
        "| m_tet,min mean / median / min [m] | d_bd,min mean / median / min [m] "
        "| emergency steps mean |",
        "|---|---|---|---|---|---|",
    ]
    for label, p in ev["points"].items():
        values = ", ".join(f"{short_name(k)} {v:.4g}" for k, v in p["params"].items())
        lo, hi = p["safe_ci95"]
        lines.append(
            f"| {label}: {values} | {100 * p['safe_rate']:.1f} "
            f"({100 * lo:.1f}–{100 * hi:.1f}) | {p['tracking_error_mean']:.2f} "
            f"| {p['m_tet_min_mean']:.2f} / {p['m_tet_min_median']:.2f} / "
            f"{p['m_tet_min_min']:.2f} | {p['d_bd_min_mean']:.2f} / "
            f"{p['d_bd_min_median']:.2f} / {p['d_bd_min_min']:.2f} "
            f"| {p['emergency_steps_mean']:.1f} |"
        )
    if "paired" in ev:
        pr = ev["paired"]
        lines += [
            "",
            f"Paired on the same encounters: safe only with the tuned parameters "
            f"{pr['only_tuned_safe']}, only with the start {pr['only_start_safe']} "
            f"(exact McNemar p = {pr['mcnemar_p']:.3g}).",
        ]
    return lines
