"""Tables of docs/results/dynamics.md from a ``ttavo sweep sweeps/dynamics.toml`` run.

Usage: ``python -m ttavo_jax.studies.sweep.dynamics_table OUT_DIR [SWEEP.toml]``
(the sweep's ``--out``).
Reads ``OUT_DIR/results.csv`` (or, given the sweep file, the chunks and the avoidability
caches of an unfinished classification) and prints, as Markdown:

* per planner and USV model: safe rate over all encounters and among the encounters
  avoidable for that model's vehicle (Wilson 95 % CIs), and the classes;
* per planner: each model against the kinematic one on the same encounters, on all of
  them and on those avoidable for both vehicles (discordant pairs, exact McNemar p).
"""

from __future__ import annotations

import csv
import sys
from collections import defaultdict

from ttavo_jax.studies.sweep.statistics import mcnemar_exact, wilson_interval

MODELS = ("kinematic", "first-order", "3dof")


def load(path: str) -> dict[tuple[str, str], dict[int, dict[str, str]]]:
    """(planner, model) → scenario → its results.csv row."""
    runs: dict[tuple[str, str], dict[int, dict[str, str]]] = defaultdict(dict)
    with open(path, newline="") as f:
        for row in csv.DictReader(f):
            runs[row["planner"], row["model"]][int(row["scenario"])] = row
    return runs


def load_partial(out_dir: str, sweep_file: str):
    """The same from a sweep's chunks and avoidability caches (classification not
    finished): classes only on the encounters classified for every setting (a prefix
    0..n−1), reconciled with the planner runs as ``ttavo sweep`` does; "" elsewhere."""
    import glob

    import numpy as np

    from ttavo_jax.config.sweep import load_sweep
    from ttavo_jax.studies.avoid.batch import reconcile
    from ttavo_jax.studies.sweep.avoid import physical_groups

    sweep = load_sweep(sweep_file)
    n_p, n_s = len(sweep.points), sweep.scenarios
    cols = ("safe", "d_bd_min", "m_tet_min", "emergency_steps")
    table = {c: np.zeros((n_p, n_s)) for c in cols}
    for chunk in sorted(glob.glob(f"{out_dir}/chunks/chunk-*.npz")):
        with np.load(chunk) as f:
            for c in cols:
                table[c][f["point"], f["scenario"]] = f[c]
    groups = physical_groups(sweep)
    caches = [np.load(f"{out_dir}/avoidability_{g}.npz") for g in range(len(groups))]
    done = np.all([c["done"] for c in caches], axis=0)
    n_done = int(np.argmin(done)) if not done.all() else n_s  # common prefix
    cls = np.full((n_p, n_s), "", "<U11")
    for points, cache in zip(groups, caches, strict=True):
        safe_any = table["safe"][points].any(0)
        final, _, _ = reconcile(cache["cls"], safe_any)
        cls[points, :n_done] = final[:n_done]
    runs: dict[tuple[str, str], dict[int, dict[str, str]]] = defaultdict(dict)
    for j, p in enumerate(sweep.points):
        for i in range(n_s):
            row = {c: str(table[c][j, i]) for c in cols}
            row["safe"] = str(int(table["safe"][j, i]))
            row["emergency_steps"] = str(int(table["emergency_steps"][j, i]))
            row["avoidability"] = cls[j, i]
            runs[p.setting["planner"], p.model][i] = row
    return runs, n_done


def pct(k: int, n: int) -> str:
    lo, hi = wilson_interval(k, n)
    return f"{100 * k / n:.1f} % ({100 * lo:.1f}–{100 * hi:.1f})" if n else "—"


def rate_table(runs, planners) -> list[str]:
    lines = [
        "| planner | model | safe (all) | avoidable / unavoidable / undecided | "
        "safe among avoidable |",
        "|---|---|---|---|---|",
    ]
    for planner in planners:
        for model in MODELS:
            rows = runs.get((planner, model))
            if not rows:
                continue
            safe = [int(r["safe"]) for r in rows.values()]
            cls = [r["avoidability"] for r in rows.values()]
            avoid = [s for s, c in zip(safe, cls, strict=True) if c == "avoidable"]
            counts = "/".join(
                str(cls.count(c)) for c in ("avoidable", "unavoidable", "undecided")
            )
            lines.append(
                f"| {planner} | {model} | {pct(sum(safe), len(safe))} | {counts} | "
                f"{pct(sum(avoid), len(avoid))} |"
            )
    return lines


def paired_table(runs, planners) -> list[str]:
    lines = [
        "| planner | model vs kinematic | encounters | safe: kinematic → model | "
        "only kinematic safe | only model safe | McNemar p |",
        "|---|---|---|---|---|---|---|",
    ]
    for planner in planners:
        base = runs.get((planner, "kinematic"), {})
        for model in MODELS[1:]:
            other = runs.get((planner, model), {})
            common = sorted(set(base) & set(other))
            both_avoid = [
                s
                for s in common
                if base[s]["avoidability"] == other[s]["avoidability"] == "avoidable"
            ]
            for name, subset in (("all", common), ("avoidable for both", both_avoid)):
                a = [int(base[s]["safe"]) for s in subset]
                b = [int(other[s]["safe"]) for s in subset]
                only_a = sum(x and not y for x, y in zip(a, b, strict=True))
                only_b = sum(y and not x for x, y in zip(a, b, strict=True))
                n = len(subset)
                if n == 0:
                    continue
                rates = f"{100 * sum(a) / n:.1f} % → {100 * sum(b) / n:.1f} %"
                lines.append(
                    f"| {planner} | {model} ({name}) | {n} | {rates} | {only_a} | "
                    f"{only_b} | {mcnemar_exact(only_a, only_b):.3g} |"
                )
    return lines


def margins_table(runs, planners) -> list[str]:
    """Median d_bd,min and m_tet,min and emergency-run counts per planner and model."""
    import statistics

    lines = [
        "| planner | model | median d_bd,min [m] | median m_tet,min [m] | "
        "runs with an emergency step |",
        "|---|---|---|---|---|",
    ]
    for planner in planners:
        for model in MODELS:
            rows = list(runs.get((planner, model), {}).values())
            if not rows:
                continue
            d = statistics.median(float(r["d_bd_min"]) for r in rows)
            m = statistics.median(float(r["m_tet_min"]) for r in rows)
            e = sum(int(r["emergency_steps"]) > 0 for r in rows)
            lines.append(f"| {planner} | {model} | {d:.2f} | {m:.2f} | {e} |")
    return lines


def main(out_dir: str, sweep_file: str | None = None) -> None:
    """Print the tables; with ``sweep_file``, from the chunks and caches (partial)."""
    if sweep_file is None:
        runs = load(f"{out_dir}/results.csv")
    else:
        runs, n_done = load_partial(out_dir, sweep_file)
        print(f"classified for every model: encounters 0–{n_done - 1}\n")
    planners = list(dict.fromkeys(p for p, _ in runs))  # the sweep's point order
    for table in (rate_table, paired_table, margins_table):
        print("\n".join(table(runs, planners)), end="\n\n")


if __name__ == "__main__":
    main(*sys.argv[1:3])
