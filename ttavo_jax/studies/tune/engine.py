"""Gradient-based tuning of a planner's parameters with optax (``ttavo tune``).

The tuning differentiates a differentiable planner (``Planner.differentiable``: a
plug-in's own step, or the ``relaxation`` of a planner without useful gradients, such
as TTA-VO's soft relaxation) through closed-loop rollouts of randomised encounters
(``soft_rollout.batch_objective``, :mod:`ttavo_jax.sim.encounters`), and judges the
result with the planner itself on held-out encounters (:mod:`.evaluate`).
The configuration is :class:`ttavo_jax.config.tune.TuneConfig`; the output folder's
files are written by :mod:`.tune_files`.

Outputs in DIR (docs/files.md), each written atomically (whole or not at all):

* ``tune.toml``: the configuration, written with the first finished iteration (a run
  stopped before that leaves an empty folder);
* ``log.csv``: one row per finished iteration, rewritten after each; its first line
  is a comment ``# provenance: {...}`` (JSON of :func:`ttavo_jax.runtime.provenance`;
  read it with ``pandas.read_csv(path, comment="#")``);
* ``checkpoint.npz``: the optimiser state after the last finished iteration;
* at the end, ``params.toml`` (a ``[params]`` table that ``ttavo simulate --params``
  and ``ttavo sweep --params`` accept), ``evaluation.md`` and ``evaluation.json``.

A non-empty DIR is refused unless ``overwrite`` (the known output files are removed
first) or ``resume`` (the run in DIR continues from its checkpoint, with the results of
an uninterrupted run). Ctrl-C raises ``KeyboardInterrupt`` through
:func:`run_tuning`; what DIR holds then is valid and resumable.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import os
import time
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optax

from ttavo_jax.config.tune import (
    Transform,
    TuneConfig,
    differentiable_planner,
    params_from_raw,
    tuned_value,
)
from ttavo_jax.core import soft_rollout
from ttavo_jax.core.types import Config, Params
from ttavo_jax.planners.api import Planner
from ttavo_jax.runtime import provenance
from ttavo_jax.sim import encounters
from ttavo_jax.sim.rollout import windowed
from ttavo_jax.studies.tune.evaluate import evaluate, evaluation_table, short_name
from ttavo_jax.studies.tune.files import (
    TrainState,
    load_checkpoint,
    prepare_output,
    save_progress,
    write_outputs,
)
from ttavo_jax.studies.tune.result import TuneResult


def make_optimizer(cfg: TuneConfig) -> optax.GradientTransformation:
    """``clip_by_global_norm`` of the raw gradient, then the chosen optax optimizer."""
    inner = getattr(optax, cfg.optimizer)(cfg.learning_rate)
    return optax.chain(optax.clip_by_global_norm(cfg.gradient_clip), inner)


def encounter_batch(
    cfg: TuneConfig, seed: int, n: int, dtype: Any, keep: Any = None
) -> tuple[Any, Any]:
    """(Scenario, EncounterInfo) host pytrees of encounters 0..n−1 of ``seed``.

    Every encounter set of a tuning run (training, validation, test) is built here.

    Args:
        cfg: the tuning configuration (generator, duration, dt).
        seed: the set's seed (``cfg.seed``, ``cfg.validation_seed``, ``cfg.test_seed``).
        n: encounters drawn.
        dtype: float dtype of the arrays.
        keep: optional (n,) bool mask of the encounters to keep (e.g. only the
            avoidable ones); the batch then holds ``keep.sum()`` encounters, in order.

    Returns:
        Batches with leading axis n (or ``keep.sum()``).
    """
    indices = np.arange(n)
    if keep is not None:
        keep = np.asarray(keep, bool)
        if keep.shape != (n,) or not keep.any():
            raise ValueError(f"keep must be an ({n},) bool mask keeping ≥ 1 encounter")
        indices = indices[keep]
    return encounters.generate_batch(
        cfg.generator, seed, indices, cfg.duration, cfg.dt, dtype
    )


def avoidable_mask(cfg: TuneConfig, seed: int, n: int, dtype: Any) -> np.ndarray | None:
    """(n,) bool, the encounters of a set with a certificate of avoidability
    (docs/avoidability.md) for the start point's physical setting, or None when
    ``cfg.encounters`` is ``"all"``."""
    if cfg.encounters == "all" or n == 0:
        return None
    from ttavo_jax.studies.avoid.batch import classify_batch

    scenarios, _ = encounter_batch(cfg, seed, n, dtype)
    data = classify_batch(
        cfg.config, cfg.start_params(dtype), scenarios, cfg.n_steps, cfg.model
    )
    keep = data["cls"] == "avoidable"
    if not keep.any():
        from ttavo_jax.config.kit import ConfigError

        raise ConfigError(
            cfg.source,
            "tune.encounters",
            f"none of the {n} encounters of seed {seed} is avoidable",
        )
    return keep


_STATIC = ("planner", "config", "transforms", "n_steps", "model", "objective")


@functools.partial(jax.jit, static_argnames=_STATIC)
def raw_objective(
    planner: Planner,
    config: Config,
    transforms: tuple[Transform, ...],
    base: Params,
    raw: jax.Array,
    scenarios: Any,
    n_steps: int,
    model: str,
    objective: soft_rollout.Objective,
) -> tuple[jax.Array, dict[str, jax.Array]]:
    """Soft objective (mean over ``scenarios``) at raw values θ = ``raw`` (T,).

    ``planner`` is the differentiable planner (``config.tune.differentiable_planner``);
    ``base`` holds the untuned parameters (its own ones, e.g. the relaxation's
    temperatures, in ``base.planner``); the tuned ones come from ``raw`` through
    ``transforms``.
    Returns (mean J, per-scenario diagnostics, each (B,)).
    """
    params = params_from_raw(base, transforms, raw)
    return soft_rollout.batch_objective(
        planner, config, params, scenarios, n_steps, model, objective
    )


objective_and_grad = jax.jit(
    jax.value_and_grad(raw_objective.__wrapped__, argnums=4, has_aux=True),
    static_argnames=_STATIC,
)
objective_and_grad.__doc__ = """((mean J, diagnostics), dJ/dθ): :func:`raw_objective`
and its gradient with respect to ``raw`` (one compilation per static set)."""


def _take(tree: Any, index: Any) -> Any:
    return jax.tree.map(lambda x: x[index], tree)


def _size(tree: Any) -> int:
    return int(jax.tree.leaves(tree)[0].shape[0])


def rounded(x: float, digits: int = 6) -> float:
    """``x`` to ``digits`` significant digits (what params.toml holds)."""
    return float(f"{x:.{digits}g}")


# --------------------------------------------------------------------------------------
# Running.


@dataclasses.dataclass(frozen=True)
class _Task:
    """Everything fixed during one tuning run."""

    cfg: TuneConfig
    base: Params  # the soft planner's start (TuneConfig.soft_params)
    config: Config
    planner: Planner  # config.tune.differentiable_planner
    transforms: tuple[Transform, ...]
    optimizer: optax.GradientTransformation
    train: Any  # Scenario batch (n_train, ...)
    val: Any  # Scenario batch (n_val, ...) or None
    perm: np.ndarray  # (n_train,) order of the training encounters

    @property
    def n_batches(self) -> int:
        return _size(self.train) // self.cfg.batch_size

    def args(self, raw: jax.Array, scenarios: Any) -> tuple:
        """The arguments of :func:`raw_objective` at θ = ``raw``."""
        cfg = self.cfg
        return (
            self.planner,
            self.config,
            self.transforms,
            self.base,
            raw,
            scenarios,
            cfg.n_steps,
            cfg.model,
            cfg.objective,
        )

    def values_of(self, raw: jax.Array) -> dict[str, float]:
        p = params_from_raw(self.base, self.transforms, raw)
        return {t.key: float(tuned_value(p, t.key)) for t in self.transforms}


def _validate(task: _Task, raw: jax.Array) -> float:
    """Mean soft objective over the validation encounters (batches padded)."""
    bs, n_val = task.cfg.batch_size, _size(task.val)
    total, count = 0.0, 0
    for start in range(0, n_val, bs):
        idx = np.arange(start, min(start + bs, n_val))
        pad = np.concatenate([idx, np.repeat(idx[-1:], bs - len(idx))])
        _, info = raw_objective(*task.args(raw, _take(task.val, pad)))
        per = np.asarray(sum(info[k] for k in soft_rollout.TERMS))[: len(idx)]
        total += float(per.sum())
        count += len(idx)
    return total / count


def train_step(task: _Task, state: TrainState) -> dict[str, Any]:
    """Iteration ``state.iteration``: a gradient step (none at the last), validation
    when due; updates ``state`` in place and returns the log row."""
    t0 = time.perf_counter()
    cfg, it = task.cfg, state.iteration
    b = it % task.n_batches
    scen = _take(task.train, task.perm[b * cfg.batch_size : (b + 1) * cfg.batch_size])
    row: dict[str, Any] = {"iteration": it, "batch": b}
    row.update(task.values_of(state.raw))
    last = it == cfg.steps
    if not last:
        (value, info), grad = objective_and_grad(*task.args(state.raw, scen))
        value, grad = float(value), np.asarray(grad)
        row["objective"] = value
        row["grad_norm"] = float(np.linalg.norm(grad))
        for k in soft_rollout.TERMS:
            row[k] = float(np.mean(info[k]))
        row["expected_emergency_steps"] = float(np.mean(info["emergency"]))
    validation = None
    if task.val is not None and (it % cfg.validate_every == 0 or last):
        validation = _validate(task, state.raw)
        state.candidates.append((validation, it, np.asarray(state.raw)))
    row["validation"] = validation
    if not last:
        # A non-finite gradient (it should not happen) skips the step, logged.
        row["skipped"] = int(not np.all(np.isfinite(grad)) or not math.isfinite(value))
        if not row["skipped"]:
            updates, state.opt_state = task.optimizer.update(
                jnp.asarray(grad), state.opt_state, state.raw
            )
            state.raw = optax.apply_updates(state.raw, updates)
    row["wall_s"] = time.perf_counter() - t0
    state.log.append(row)
    state.iteration = it + 1
    return row


def _progress_line(cfg: TuneConfig, row: dict[str, Any]) -> str:
    it, last = row["iteration"], row["iteration"] == cfg.steps
    text = "  ".join(f"{short_name(k)} {row[k]:.4g}" for k in cfg.tune)
    obj = "final" if last else f"J {row['objective']:.4f}  |g| {row['grad_norm']:.3g}"
    v = row["validation"]
    vtxt = f"  val {v:.4f}" if v is not None else ""
    return f"iter {it:3d}/{cfg.steps}  {obj}{vtxt}  {text}  [{row['wall_s']:.1f} s]"


def _setup(cfg: TuneConfig, dtype: Any) -> tuple[_Task, TrainState]:
    """The fixed parts of the run (encounter sets generated here) and its start."""
    base = cfg.soft_params(dtype)
    transforms = cfg.transforms()
    raw = jnp.asarray([t.raw0() for t in transforms], dtype)
    optimizer = make_optimizer(cfg)
    train, _ = encounter_batch(
        cfg,
        cfg.seed,
        cfg.train_scenarios,
        dtype,
        keep=avoidable_mask(cfg, cfg.seed, cfg.train_scenarios, dtype),
    )
    if _size(train) < cfg.batch_size:
        raise ValueError(f"{_size(train)} training encounters, fewer than a batch")
    val = None
    if cfg.validation_scenarios:
        val, _ = encounter_batch(
            cfg,
            cfg.validation_seed,
            cfg.validation_scenarios,
            dtype,
            keep=avoidable_mask(
                cfg, cfg.validation_seed, cfg.validation_scenarios, dtype
            ),
        )
    config = windowed(cfg.config, base)
    task = _Task(
        cfg=cfg,
        base=base,
        config=config,
        planner=differentiable_planner(config),
        transforms=transforms,
        optimizer=optimizer,
        train=train,
        val=val,
        perm=np.random.default_rng(cfg.seed).permutation(_size(train)),
    )
    return task, TrainState(0, raw, optimizer.init(raw), [], [])


def _choose(task: _Task, state: TrainState) -> tuple[int, dict[str, float]]:
    """The chosen iterate (``cfg.select``) and its tuned values, rounded."""
    cfg = task.cfg
    if cfg.select == "best-validation" and state.candidates:
        best = min(state.candidates, key=lambda c: (c[0], -c[1]))
        chosen_it, chosen_raw = best[1], jnp.asarray(best[2])
    else:
        chosen_it, chosen_raw = cfg.steps, state.raw
    tuned = {k: rounded(v) for k, v in task.values_of(chosen_raw).items()}
    return chosen_it, tuned


def run_tuning(
    cfg: TuneConfig,
    out: str | os.PathLike,
    verbose: bool = True,
    *,
    overwrite: bool = False,
    resume: bool = False,
) -> TuneResult:
    """Tune, evaluate with the hard planner, and write the outputs into ``out``.

    Args:
        cfg: the validated configuration.
        out: the output folder; a non-empty one needs ``overwrite`` or ``resume``.
        verbose: print one line per iteration and the evaluation table.
        overwrite: remove the output files found in ``out`` and start afresh.
        resume: continue the run in ``out`` from its checkpoint.

    Raises:
        ConfigError: bad output folder or checkpoint, before anything is computed.
        KeyboardInterrupt: passed through; ``out`` keeps the finished iterations.
    """
    out = Path(out)
    resuming = prepare_output(out, cfg, overwrite, resume)
    say = print if verbose else (lambda *a, **k: None)
    with jax.enable_x64(cfg.dtype == "float64"):
        return _run(cfg, out, say, resuming)


def _run(cfg: TuneConfig, out: Path, say, resuming: bool) -> TuneResult:
    dtype = jnp.dtype(cfg.dtype)
    prov = provenance()
    t_all = time.perf_counter()
    task, state = _setup(cfg, dtype)
    if resuming:
        state = load_checkpoint(out / "checkpoint.npz", state, prov["ttavo_jax"])
    say(
        f"ttavo tune {cfg.name!r}: {', '.join(cfg.tune)}; {cfg.steps} {cfg.optimizer} "
        f"steps (lr {cfg.learning_rate:g}), batches of {cfg.batch_size} of "
        f"{_size(task.train)} training encounters × {cfg.n_steps} steps; "
        f"planner {cfg.planner}, {cfg.model}, {cfg.dtype}"
    )
    if state.iteration:
        say(f"resuming at iteration {state.iteration} (checkpoint in {out}/)")
    first, compile_s = state.iteration, 0.0
    while state.iteration <= cfg.steps:
        row = train_step(task, state)
        save_progress(out, cfg, state, prov)
        if row["iteration"] == first:  # includes the compilation
            compile_s = row["wall_s"]
        say(_progress_line(cfg, row), flush=True)
    timing = {"tuning_s": time.perf_counter() - t_all, "first_iteration_s": compile_s}

    chosen_it, tuned = _choose(task, state)
    start = {t.key: float(cfg.start_values()[t.key]) for t in task.transforms}
    say(
        f"chosen iterate {chosen_it} ({cfg.select}): "
        + ", ".join(f"{k} = {v:g}" for k, v in tuned.items())
    )
    t0 = time.perf_counter()
    test, _ = encounter_batch(cfg, cfg.test_seed, cfg.test_scenarios, dtype)
    evaluation = evaluate(cfg, {"start": {}, "tuned": tuned}, test, dtype)
    keep = avoidable_mask(cfg, cfg.test_seed, cfg.test_scenarios, dtype)
    if keep is not None:
        subset = jax.tree.map(lambda x: np.asarray(x)[keep], test)
        evaluation["avoidable"] = evaluate(
            cfg, {"start": {}, "tuned": tuned}, subset, dtype
        )
    if first:
        evaluation["resumed_at_iteration"] = first
    timing["evaluation_s"] = time.perf_counter() - t0
    timing["total_s"] = time.perf_counter() - t_all
    result = TuneResult(
        cfg, state.log, start, tuned, chosen_it, evaluation, timing, prov
    )
    write_outputs(result, out)
    say("")
    say(evaluation_table(result))
    say(
        f"\nparams.toml, log.csv, evaluation.md/.json written to {out}/ "
        f"({timing['total_s']:.0f} s)"
    )
    return result
