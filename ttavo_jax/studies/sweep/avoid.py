"""Avoidability in sweeps: classes per encounter, columns, report section, figure.

docs/avoidability.md, "In sweeps". With ``[sweep] avoidability = true`` every encounter
is classified once per physical setting (``avoid_batch.physical_key``: usually once per
encounter, whatever the planner points), into ``DIR/avoidability_<g>.npz`` (resumable).
A safe planner run of a point of the same setting is itself a certificate, so an
undecided encounter where a planner ran safe becomes avoidable; one classed unavoidable
although a planner ran safe is a contradiction (a bug), counted and reported.

``[generator] exclude_unavoidable = true`` redraws each encounter proven unavoidable
(for the first point's physical setting) with the next attempt of its key
(``fold_in(key_i, attempt)``), at most :data:`MAX_ATTEMPTS` times.
"""

from __future__ import annotations

import functools
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import jax
import numpy as np

from ttavo_jax.avoid.classify import AVOIDABLE, CLASSES, UNAVOIDABLE, classify
from ttavo_jax.sim import encounters
from ttavo_jax.studies.avoid.batch import (
    classify_batch,
    digest_of,
    physical_key,
    reconcile,
    take,
)
from ttavo_jax.studies.sweep import report
from ttavo_jax.studies.sweep.statistics import (
    ReportInputs,
    reference_point,
    wilson_interval,
)

MAX_ATTEMPTS = 8
FAILURE_FIGURES = 3
ANIMATION_KEY = "avoid_animation_"  # report figure keys of the failures' animations


def _point_physical(sweep: Any, j: int) -> tuple[Any, Any, str]:
    p = sweep.points[j]
    dtype = jax.numpy.dtype(sweep.dtype)
    return p.config(), p.params(dtype), p.model


def physical_groups(sweep: Any) -> list[list[int]]:
    """Point indices grouped by :func:`physical_key`, in order of first appearance."""
    groups: dict[str, list[int]] = {}
    for j, p in enumerate(sweep.points):
        key = physical_key(p.config(), p.values, p.model)
        groups.setdefault(key, []).append(j)
    return list(groups.values())


# --------------------------------------------------------------------------------------
# Generation without proven-unavoidable encounters.


def _proven_unavoidable(sweep, scen, rows, indices) -> np.ndarray:
    """(len(rows),) bool: batch rows ``rows`` (scenario numbers ``indices``) proven
    unavoidable for the first point's physical setting."""
    config, params, model = _point_physical(sweep, 0)
    out = np.zeros(len(rows), bool)
    for n, (row, i) in enumerate(zip(rows, indices, strict=True)):
        r = classify(
            config,
            params,
            take(scen, row),
            sweep.n_steps,
            model,
            key=jax.random.key(int(i)),
        )
        out[n] = r.cls == UNAVOIDABLE
    return out


def generate_avoidable(sweep: Any, indices: Any) -> tuple[Any, Any, np.ndarray]:
    """(Scenario, EncounterInfo, attempts (B,)) with proven-unavoidable ones redrawn."""
    indices = np.asarray(indices)
    attempts = np.zeros(len(indices), np.uint32)
    gen = functools.partial(
        encounters.generate_batch,
        sweep.generator,
        sweep.seed,
        duration=sweep.duration,
        dt=sweep.dt,
        dtype=sweep.dtype,
    )
    scen, info = gen(indices)
    rows = np.arange(len(indices))
    redo = rows[_proven_unavoidable(sweep, scen, rows, indices)]
    while len(redo) and attempts[redo].max() < MAX_ATTEMPTS:
        attempts[redo] += 1
        new_s, new_i = gen(indices[redo], attempts=attempts[redo])
        scen = _assign(scen, redo, new_s)
        info = _assign(info, redo, new_i)
        redo = redo[_proven_unavoidable(sweep, scen, redo, indices[redo])]
    return scen, info, attempts


def _assign(tree, rows, new):
    def put(a, b):
        a = np.array(a)
        a[rows] = np.asarray(b)
        return a

    return jax.tree.map(put, tree, new)


# --------------------------------------------------------------------------------------
# Classification of a finished sweep.


def compile_jobs(sweep: Any, scenarios: Any) -> list:
    """Callables that compile ahead what :func:`sweep_avoidability` will run, one
    kernel each, for every physical setting (``avoid.precompile.compile_jobs``)."""
    from ttavo_jax.avoid.precompile import compile_jobs as kernel_jobs

    jobs = []
    for points in physical_groups(sweep):
        config, params, model = _point_physical(sweep, points[0])
        jobs += kernel_jobs(config, params, scenarios, sweep.n_steps, model)
    return jobs


def sweep_avoidability(
    result: Any, out: str | Path, progress: bool = False
) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Classify every encounter of ``result`` per physical setting.

    Returns:
        (columns, record): name → (P, S) arrays ``avoidability`` (class),
        ``reference_d_bd_min``, ``reference_m_tet_min``, ``reference_argument``; and
        the counts and timing (``seconds``, ``upgraded``, ``contradictions``,
        ``groups``) for the report and summary.json.
    """
    sweep = result.sweep
    n_p, n_s = len(sweep.points), sweep.scenarios
    cls = np.full((n_p, n_s), "", "<U11")
    cols = {k: np.full((n_p, n_s), np.nan) for k in ("d_bd", "m_tet")}
    argument = np.full((n_p, n_s), "", "<U16")
    record: dict[str, Any] = {"groups": [], "contradictions": 0, "upgraded": 0}
    bar = _bar(progress, n_s * len(physical_groups(sweep)))
    start = time.perf_counter()
    for g, points in enumerate(physical_groups(sweep)):
        config, params, model = _point_physical(sweep, points[0])
        key = physical_key(config, sweep.points[points[0]].values, model)
        data = classify_batch(
            config,
            params,
            result.scenarios,
            sweep.n_steps,
            model,
            cache=Path(out) / f"avoidability_{g}.npz",
            digest=digest_of(sweep.config_hash, key),
            progress=None if bar is None else bar.update,
        )
        safe_any = np.any(np.asarray(result.metrics["safe"], bool)[points], axis=0)
        final, upgraded, contra = reconcile(data["cls"], safe_any)
        arg = np.where(final != data["cls"], "planner run", data["argument"])
        for j in points:
            cls[j], argument[j] = final, arg
            cols["d_bd"][j], cols["m_tet"][j] = data["d_bd_min"], data["m_tet_min"]
        record["contradictions"] += contra
        record["upgraded"] += upgraded
        record["groups"].append(
            {
                "points": [sweep.points[j].label for j in points],
                "seconds": float(np.sum(data["seconds"])),
            }
        )
    if bar is not None:
        bar.close()
    record["seconds"] = time.perf_counter() - start
    if record["contradictions"]:
        import sys

        print(
            f"warning: {record['contradictions']} encounter(s) classed unavoidable "
            "although a planner ran safe (a bug: see report.md)",
            file=sys.stderr,
        )
    columns = {
        "avoidability": cls,
        "reference_d_bd_min": cols["d_bd"],
        "reference_m_tet_min": cols["m_tet"],
        "reference_argument": argument,
    }
    return columns, record


def _bar(progress: bool, total: int):
    if not progress:
        return None
    from tqdm import tqdm

    return tqdm(total=total, desc="avoidability", unit="enc", leave=False)


# --------------------------------------------------------------------------------------
# Statistics, report section and figure.


def avoidability_summary(inputs: ReportInputs, record: Mapping[str, Any] | None = None):
    """Per point: class counts, raw and avoidable-only safe rates with Wilson CIs,
    planner failures (avoidable but unsafe) by primary encounter type."""
    cls = np.asarray(inputs.extra["avoidability"])
    points = []
    for j, label in enumerate(inputs.labels):
        avoid = cls[j] == AVOIDABLE
        safe = inputs.safe[j]
        n_av, n_safe_av = int(avoid.sum()), int((safe & avoid).sum())
        fails = avoid & ~safe
        by_type: dict[str, int] = {}
        for s in np.flatnonzero(fails):
            by_type[inputs.encounter[s]] = by_type.get(inputs.encounter[s], 0) + 1
        points.append(
            {
                "label": label,
                "classes": {c: int((cls[j] == c).sum()) for c in CLASSES},
                "safe_rate": float(safe.mean()),
                "safe_rate_ci": list(wilson_interval(int(safe.sum()), len(safe))),
                "safe_rate_avoidable": n_safe_av / n_av if n_av else None,
                "safe_rate_avoidable_ci": list(wilson_interval(n_safe_av, n_av))
                if n_av
                else None,
                "planner_failures": int(fails.sum()),
                "planner_failures_by_type": by_type,
            }
        )
    out = {"points": points}
    if record:
        out.update({k: v for k, v in record.items() if k != "groups"})
        out["groups"] = record.get("groups", [])
    return out


def _pct(x: float | None) -> str:
    return "—" if x is None else f"{100 * x:.1f} %"


def avoidability_section(
    c: report.Context, record: Mapping[str, Any] | None = None
) -> list[str]:
    """Leads the report: the three classes and the safe rate among avoidable."""
    inputs = c.inputs
    if "avoidability" not in inputs.extra:
        return []
    summ = avoidability_summary(inputs, record)
    ref = summ["points"][c.ref]["classes"]
    lines = [
        "## Could anything have been safe? (avoidability)",
        "",
        f"Of {inputs.n_scenarios} encounters, **{ref['avoidable']} are avoidable** "
        f"(a verified safe USV and tether trajectory exists), **{ref['unavoidable']} "
        f"unavoidable** (proven) and **{ref['undecided']} undecided** "
        "(docs/avoidability.md).",
    ]
    if "seconds" in summ:
        lines.append(
            f"Classification took {summ['seconds']:.0f} s; "
            f"{summ.get('upgraded', 0)} undecided encounter(s) became "
            "avoidable because a planner ran safe there; planner-safe "
            f"encounters classed unavoidable: {summ.get('contradictions', 0)}."
        )
    lines += [
        "",
        "| point | safe (all) | 95 % CI | safe among avoidable | 95 % CI "
        "| planner failures (avoidable, unsafe) |",
        "|---|---|---|---|---|---|",
    ]
    for p in summ["points"]:
        ci_av = p["safe_rate_avoidable_ci"]
        lines.append(
            f"| {p['label']} | {_pct(p['safe_rate'])} | {_pct(p['safe_rate_ci'][0])}–"
            f"{_pct(p['safe_rate_ci'][1])} | {_pct(p['safe_rate_avoidable'])} | "
            + (f"{_pct(ci_av[0])}–{_pct(ci_av[1])}" if ci_av else "—")
            + f" | {p['planner_failures']} |"
        )
    lines += ["", *_failure_lines(c, summ["points"][c.ref])]
    lines += [
        "",
        "Read with care: the reference knows the future and ignores the "
        "planner's rules (heading window, starboard side, speed_min); it shows "
        "what the vehicle and tether limits allow, not what a planner that only "
        "observes could do.",
    ]
    if "avoid_failures" in c.figures:
        lines += ["", f"![planner beside the reference]({c.figures['avoid_failures']})"]
    for key, name in c.figures.items():
        if key.startswith(ANIMATION_KEY):
            s = key[len(ANIMATION_KEY) :]
            lines += ["", f"![scenario {s}, planner beside the reference]({name})"]
    return lines + [""]


def _failure_lines(c: report.Context, point: Mapping[str, Any]) -> list[str]:
    inputs, j = c.inputs, c.ref
    by_type = point["planner_failures_by_type"]
    lines = [
        f"Planner failures of **{inputs.labels[j]}** (avoidable but unsafe) by "
        "the primary vessel's encounter type:",
        "",
        "| encounter type | failures |",
        "|---|---|",
    ]
    lines += [f"| {t} | {n} |" for t, n in sorted(by_type.items(), key=lambda x: -x[1])]
    worst = worst_failures(inputs, j, 5)
    if len(worst):
        src = inputs.source
        file = "" if not src or src.startswith("<") else f" {src}"
        lines += [
            "",
            "Worst of them (smallest d_bd,min), with the reference's margin:",
            "",
            "| scenario | d_bd,min [m] | reference d_bd,min [m] | export, "
            "then classify |",
            "|---|---|---|---|",
        ]
        ref_d = np.asarray(inputs.extra["reference_d_bd_min"])[j]
        for s in worst:
            lines.append(
                f"| {s} | {inputs.d_bd_min[j][s]:.2f} | {ref_d[s]:.2f} | "
                f"`ttavo sweep{file} --export {s} --point {j} --out s{s}.toml && "
                f"ttavo avoid s{s}.toml` |"
            )
    return lines


def worst_failures(inputs: ReportInputs, j: int, count: int) -> np.ndarray:
    """Scenario indices of point j's avoidable-but-unsafe runs, worst d_bd,min first."""
    fails = (np.asarray(inputs.extra["avoidability"])[j] == AVOIDABLE) & ~inputs.safe[j]
    idx = np.flatnonzero(fails)
    return idx[np.argsort(inputs.d_bd_min[j][idx], kind="stable")][:count]


def _lead_lines(c: report.Context) -> list[str]:
    """Two sentences for the top of the report: the classes and the reference point's
    safe rate among the avoidable encounters."""
    cls = np.asarray(c.inputs.extra["avoidability"])[c.ref]
    counts = {k: int((cls == k).sum()) for k in CLASSES}
    avoid = cls == AVOIDABLE
    n_av, n_safe = int(avoid.sum()), int((c.inputs.safe[c.ref] & avoid).sum())
    text = (
        f"**Avoidability:** {counts['avoidable']} avoidable, "
        f"{counts['unavoidable']} unavoidable and {counts['undecided']} undecided "
        "encounters."
    )
    if n_av:
        lo, hi = wilson_interval(n_safe, n_av)
        text += (
            f" {c.inputs.labels[c.ref]} is safe in {_pct(n_safe / n_av)} of the "
            f"avoidable ones (95 % CI {_pct(lo)}–{_pct(hi)})."
        )
    return [text, ""]


def _intro_with_classes(c: report.Context) -> list[str]:
    lines = report.intro_section(c)
    if "avoidability" not in c.inputs.extra:
        return lines
    k = lines.index("## Headline") if "## Headline" in lines else len(lines)
    return lines[:k] + _lead_lines(c) + lines[k:]


def sections(record: Mapping[str, Any]) -> list[report.Section]:
    """The report's sections: the class counts lead (in the intro), the avoidability
    section follows the headline."""
    first, *rest = report.SECTIONS
    assert first is report.intro_section
    return [
        _intro_with_classes,
        functools.partial(avoidability_section, record=record),
        *rest,
    ]


def failure_figures(result: Any):
    """A report figure maker: planner vs reference for the worst failures, as one
    PNG of the three and an animation of each (both from one recomputation)."""
    runs: dict[int, tuple] = {}

    def maker(inputs: ReportInputs, stats) -> dict:
        if "avoidability" not in inputs.extra:
            return {}
        j = reference_point(inputs)
        worst = [int(s) for s in worst_failures(inputs, j, FAILURE_FIGURES)]
        if not worst:
            return {}
        from ttavo_jax.studies.avoid import figures

        def recomputed() -> dict[int, tuple]:
            for s in worst:
                if s not in runs:
                    runs[s] = figures.failure_runs(result, j, s)
            return runs

        out = {
            "avoid_failures": (
                "avoid_failures.png",
                lambda: figures.failures_figure(result, j, worst, recomputed()),
            )
        }
        for s in worst:
            out[f"{ANIMATION_KEY}{s}"] = (
                f"avoid_failure_{s}.gif",
                functools.partial(_animation, result, j, s, recomputed),
            )
        return out

    return maker


def _animation(result: Any, j: int, s: int, recomputed) -> bytes:
    from ttavo_jax.studies.avoid.figures import failure_animation

    return failure_animation(result, j, s, recomputed())
