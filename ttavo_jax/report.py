"""Sweep statistics and the sweep report (``report.md`` + PNG figures).

Safe-rates carry 95 % Wilson score intervals; paired comparisons between two points
(the same encounters under two configurations) use the exact McNemar test on the
discordant pairs. Every sentence of the report is generated from the numbers, to
answer "how safe is the published method, and which extension fixes which failure?".
Plot functions take arrays and return a matplotlib ``Figure`` (no pyplot state).
"""

from __future__ import annotations

import dataclasses
import io
import math
import os
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ttavo_jax.sim.encounters import ENCOUNTER_TYPES
from ttavo_jax.io.atomic import atomic_write
from ttavo_jax.sim.spec import PARAM_DEFAULTS, STATIC_DEFAULTS

Z95 = 1.959963984540054  # two-sided 95 % normal quantile
MARGINAL = 0.5  # m, a tether-domain breach shallower than this is "marginal"

# The published method: tta-vo, the paper's parameters, the kinematic USV.
PAPER_SETTINGS: dict[str, Any] = {
    "planner": "tta-vo",
    "model": "kinematic",
    **STATIC_DEFAULTS,
    **PARAM_DEFAULTS,
}


def wilson_interval(successes: int, trials: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (default 95 %).

    center = (p + z²/2n)/(1 + z²/n), half = z/(1 + z²/n)·√(p(1−p)/n + z²/4n²).
    Returns (nan, nan) for n = 0.
    """
    n = int(trials)
    if n <= 0:
        return math.nan, math.nan
    p = successes / n
    z2 = z * z
    denom = 1 + z2 / n
    center = (p + z2 / (2 * n)) / denom
    half = z / denom * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n))
    lo = 0.0 if successes == 0 else max(0.0, center - half)  # exact bounds at 0, n
    hi = 1.0 if successes == n else min(1.0, center + half)
    return lo, hi


def mcnemar_exact(b: int, c: int) -> float:
    """Two-sided exact McNemar p-value of b vs c discordant pairs (binomial, ½)."""
    n = b + c
    if n == 0:
        return 1.0
    k = min(b, c)
    tail = sum(math.comb(n, i) for i in range(k + 1)) / 2**n
    return min(1.0, 2 * tail)


@dataclasses.dataclass
class ReportInputs:
    """What the report needs; metric arrays are (n_points, n_scenarios).

    Attributes:
        name: sweep name.
        n_scenarios, duration, dt: the sweep's size and run length.
        labels: point labels.
        settings: per point, every setting and traced value (keyed as SPEC §4 plus
            ``planner`` and ``model``).
        swept: keys that vary over the points.
        safe, d_bd_min, m_tet_min, emergency_steps, release_time,
        tracking_error_mean, hull_clearance_min: per-run metrics.
        encounter: (S,) the primary (first) vessel's encounter type.
        critical_type: (P, S) type of the vessel with the smallest d_bd,min.
        n_vessels: (S,) vessel count.
        source: the sweep file, for the export commands in the report.
    """

    name: str
    n_scenarios: int
    duration: float
    dt: float
    labels: list[str]
    settings: list[dict[str, Any]]
    swept: list[str]
    safe: np.ndarray
    d_bd_min: np.ndarray
    m_tet_min: np.ndarray
    emergency_steps: np.ndarray
    release_time: np.ndarray
    tracking_error_mean: np.ndarray
    hull_clearance_min: np.ndarray
    encounter: list[str]
    critical_type: np.ndarray
    n_vessels: np.ndarray
    source: str = ""  # the sweep file ("" or "<…>": the built-in default)


@dataclasses.dataclass(frozen=True)
class PointStats:
    """Summary of one point over the encounters."""

    label: str
    n: int
    safe: int
    rate: float
    ci: tuple[float, float]
    domain_failures: int  # d_bd,min ≤ 0
    domain_marginal: int  # −0.5 m < d_bd,min ≤ 0 (grazing the domain)
    tether_failures: int  # m_tet,min ≤ 0
    both_failures: int
    emergency_runs: int
    hull_contacts: int  # hull clearance ≤ 0
    d_bd_median: float
    d_bd_p05: float
    m_tet_median: float
    m_tet_p05: float
    release_mean: float
    tracking_mean: float


def point_stats(inputs: ReportInputs) -> list[PointStats]:
    out = []
    for j, label in enumerate(inputs.labels):
        safe = inputs.safe[j]
        dom = ~(inputs.d_bd_min[j] > 0)
        tet = ~(inputs.m_tet_min[j] > 0)
        k, n = int(safe.sum()), int(safe.size)
        out.append(
            PointStats(
                label=label,
                n=n,
                safe=k,
                rate=k / n,
                ci=wilson_interval(k, n),
                domain_failures=int(dom.sum()),
                domain_marginal=int((dom & (inputs.d_bd_min[j] > -MARGINAL)).sum()),
                tether_failures=int(tet.sum()),
                both_failures=int((dom & tet).sum()),
                emergency_runs=int((inputs.emergency_steps[j] > 0).sum()),
                hull_contacts=int((inputs.hull_clearance_min[j] <= 0).sum()),
                d_bd_median=float(np.median(inputs.d_bd_min[j])),
                d_bd_p05=float(np.percentile(inputs.d_bd_min[j], 5)),
                m_tet_median=float(np.median(inputs.m_tet_min[j])),
                m_tet_p05=float(np.percentile(inputs.m_tet_min[j], 5)),
                release_mean=float(np.mean(inputs.release_time[j])),
                tracking_mean=float(np.mean(inputs.tracking_error_mean[j])),
            )
        )
    return out


def reference_point(inputs: ReportInputs) -> int:
    """Index of the published method's point, else 0.

    That is the point with the paper's settings on every key that varies over the
    sweep (keys common to all points, e.g. a coarser grid in ``[params]``, are the
    sweep's basis and do not disqualify it).
    """
    keys = ["planner", *(k for k in inputs.swept if k != "planner")]
    for j, s in enumerate(inputs.settings):
        if all(s.get(k) == PAPER_SETTINGS.get(k) for k in keys):
            return j
    return 0


def is_paper_method(settings: Mapping[str, Any]) -> bool:
    """The exact published configuration (every SPEC §4 value the paper's)."""
    return all(settings.get(k) == v for k, v in PAPER_SETTINGS.items())


def differences(a: Mapping[str, Any], b: Mapping[str, Any]) -> list[str]:
    """Keys whose values differ between two points' settings."""
    return [k for k in a if a[k] != b.get(k)]


@dataclasses.dataclass(frozen=True)
class Paired:
    """Point vs reference on the same encounters."""

    fixed: int  # reference unsafe, point safe
    broken: int  # reference safe, point unsafe
    p_value: float
    domain_fixed: int
    domain_broken: int
    tether_fixed: int
    tether_broken: int


def paired(inputs: ReportInputs, ref: int, j: int) -> Paired:
    s0, s1 = inputs.safe[ref], inputs.safe[j]
    d0, d1 = inputs.d_bd_min[ref] > 0, inputs.d_bd_min[j] > 0
    t0, t1 = inputs.m_tet_min[ref] > 0, inputs.m_tet_min[j] > 0
    fixed, broken = int((~s0 & s1).sum()), int((s0 & ~s1).sum())
    return Paired(
        fixed=fixed,
        broken=broken,
        p_value=mcnemar_exact(fixed, broken),
        domain_fixed=int((~d0 & d1).sum()),
        domain_broken=int((d0 & ~d1).sum()),
        tether_fixed=int((~t0 & t1).sum()),
        tether_broken=int((t0 & ~t1).sum()),
    )


def type_rates(inputs: ReportInputs, j: int) -> dict[str, tuple[int, int]]:
    """Per primary encounter type: (safe, n) of point j."""
    enc = np.asarray(inputs.encounter)
    out = {}
    for t in ENCOUNTER_TYPES:
        mask = enc == t
        if mask.any():
            out[t] = (int(inputs.safe[j][mask].sum()), int(mask.sum()))
    return out


# --------------------------------------------------------------------------------------
# Figures.


def _figure(width: float, height: float):
    from matplotlib.figure import Figure

    return Figure(figsize=(width, height), layout="constrained")


def safe_rate_figure(stats: Sequence[PointStats], title: str = ""):
    """Horizontal bars of the safe-rate per point with 95 % Wilson intervals."""
    fig = _figure(7.5, 0.45 * len(stats) + 1.4)
    ax = fig.add_subplot()
    y = np.arange(len(stats))[::-1]
    rate = np.array([s.rate for s in stats]) * 100
    lo = rate - np.array([s.ci[0] for s in stats]) * 100
    hi = np.array([s.ci[1] for s in stats]) * 100 - rate
    ax.barh(y, rate, xerr=[lo, hi], color="tab:blue", alpha=0.75, capsize=3)
    for yi, r, s in zip(y, rate, stats, strict=True):
        ax.text(
            min(r + hi.max() + 1, 99), yi, f"{r:.1f} %  ({s.safe}/{s.n})", va="center"
        )
    ax.set_yticks(y, [s.label for s in stats])
    ax.set_xlim(0, 100)
    ax.set_xlabel("safe runs [%]  (d_bd,min > 0 and m_tet,min > 0), 95 % Wilson CI")
    ax.set_title(title or "Safe-rate per parameter point")
    ax.grid(axis="x", alpha=0.3)
    return fig


def failure_figure(stats: Sequence[PointStats], title: str = ""):
    """Stacked bars per point: domain-only, tether-only and both failures."""
    fig = _figure(7.5, 0.45 * len(stats) + 1.8)
    ax = fig.add_subplot()
    y = np.arange(len(stats))[::-1]
    n = np.array([s.n for s in stats], float)
    both = np.array([s.both_failures for s in stats]) / n * 100
    dom = np.array([s.domain_failures for s in stats]) / n * 100 - both
    tet = np.array([s.tether_failures for s in stats]) / n * 100 - both
    ax.barh(y, dom, color="tab:red", label="tether domain only (d_bd,min ≤ 0)")
    ax.barh(y, both, left=dom, color="tab:purple", label="both")
    ax.barh(
        y,
        tet,
        left=dom + both,
        color="tab:orange",
        label="tether margin only (m_tet,min ≤ 0)",
    )
    ax.set_yticks(y, [s.label for s in stats])
    ax.set_xlabel("runs [%]")
    ax.set_xlim(0, 100)
    fig.legend(loc="outside lower center", ncols=3, fontsize=8)
    ax.set_title(title or "Failure modes per parameter point")
    ax.grid(axis="x", alpha=0.3)
    return fig


def ecdf_figure(
    values: np.ndarray, labels: Sequence[str], xlabel: str, title: str = ""
):
    """Empirical CDFs of one metric (P, S) per point, x range at the 1–99 % span."""
    fig = _figure(7.5, 4.5)
    ax = fig.add_subplot()
    finite = values[np.isfinite(values)]
    lo, hi = np.percentile(finite, [1, 99]) if finite.size else (-1.0, 1.0)
    pad = 0.05 * (hi - lo + 1e-9)
    cmap = _colors(len(labels))
    for j, label in enumerate(labels):
        v = np.sort(values[j])
        ax.step(
            v,
            np.arange(1, v.size + 1) / v.size,
            where="post",
            color=cmap[j],
            label=label,
            lw=1.4,
            ls="-" if j < 10 else "--",
        )
    ax.axvline(0.0, color="k", lw=0.8)
    ax.set_xlim(min(lo - pad, -pad), max(hi + pad, pad))
    ax.set_ylim(0, 1)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("fraction of runs ≤ x")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="upper left")
    return fig


def encounter_figure(inputs: ReportInputs, title: str = ""):
    """Heat map of the safe-rate per point × primary encounter type."""
    types = [t for t in ENCOUNTER_TYPES if t in set(inputs.encounter)]
    rates = np.full((len(inputs.labels), len(types)), np.nan)
    counts = np.zeros(len(types), int)
    for j in range(len(inputs.labels)):
        tr = type_rates(inputs, j)
        for i, t in enumerate(types):
            k, n = tr[t]
            rates[j, i] = 100 * k / n
            counts[i] = n
    fig = _figure(1.3 * len(types) + 3.5, 0.42 * len(inputs.labels) + 1.8)
    ax = fig.add_subplot()
    im = ax.imshow(rates, vmin=0, vmax=100, cmap="RdYlGn", aspect="auto")
    for j in range(rates.shape[0]):
        for i in range(rates.shape[1]):
            ax.text(i, j, f"{rates[j, i]:.0f}", ha="center", va="center", fontsize=8)
    ax.set_xticks(
        range(len(types)),
        [f"{t}\n(n={c})" for t, c in zip(types, counts, strict=True)],
        fontsize=8,
    )
    ax.set_yticks(range(len(inputs.labels)), inputs.labels, fontsize=8)
    fig.colorbar(im, ax=ax, label="safe [%]")
    ax.set_title(title or "Safe-rate per encounter type (first vessel)")
    return fig


def parameter_figure(inputs: ReportInputs, key: str, title: str = ""):
    """Safe-rate (95 % CI) against a swept traced parameter; a line per other point."""
    curves = _parameter_curves(inputs, key)
    fig = _figure(6.5, 4.2)
    ax = fig.add_subplot()
    cmap = _colors(len(curves))
    for c, (name, rows) in enumerate(curves.items()):
        x = np.array([r[0] for r in rows])
        k = np.array([r[1] for r in rows])
        n = np.array([r[2] for r in rows])
        rate = 100 * k / n
        ci = np.array(
            [wilson_interval(int(a), int(b)) for a, b in zip(k, n, strict=True)]
        )
        ax.errorbar(
            x,
            rate,
            yerr=[rate - 100 * ci[:, 0], 100 * ci[:, 1] - rate],
            marker="o",
            capsize=3,
            color=cmap[c],
            label=name or "all",
        )
    ax.set_xlabel(key)
    ax.set_ylabel("safe runs [%] (95 % Wilson CI)")
    ax.set_ylim(0, 100)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    ax.set_title(title or f"Safe-rate against {key}")
    return fig


def _parameter_curves(inputs: ReportInputs, key: str) -> dict[str, list]:
    """{curve name → [(value, safe, n), …] sorted by value}: one curve per setting of
    the other swept keys, named by its points' label without ``key``'s value."""
    others = [k for k in inputs.swept if k != key]
    curves: dict[tuple, list] = {}
    names: dict[tuple, str] = {}
    for j, s in enumerate(inputs.settings):
        ident = tuple(_value_text(s[k]) for k in others)
        curves.setdefault(ident, []).append(
            (float(s[key]), int(inputs.safe[j].sum()), int(inputs.safe[j].size))
        )
        names.setdefault(ident, _strip_key(inputs.labels[j], key))
    if len(set(names.values())) < len(names):  # ambiguous: spell the settings out
        names = {i: ", ".join(f"{k}={v}" for k, v in zip(others, i, strict=True))
                 for i in curves}  # fmt: skip
    return {names[i]: sorted(v) for i, v in curves.items()}


def _strip_key(label: str, key: str) -> str:
    """A point label without its ``key=value`` part."""
    out = re.sub(rf"[+,]?{re.escape(key)}=[^+,()]*", "", label)
    out = out.replace("(,", "(").replace("()", "")
    return out or label


def _colors(n: int) -> list:
    from matplotlib import colormaps

    cmap = colormaps["tab10" if n <= 10 else "tab20"]
    return [cmap(i % cmap.N) for i in range(n)]


def _value_text(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return f"{value:g}"
    return str(value)


def save_figure(fig, path: str | os.PathLike) -> None:
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=120, metadata={"Software": None})
    atomic_write(path, buffer.getvalue())


# --------------------------------------------------------------------------------------
# The report.


def _pct(x: float) -> str:
    return f"{100 * x:.1f} %"


def _ci(ci: tuple[float, float]) -> str:
    return f"{100 * ci[0]:.1f}–{100 * ci[1]:.1f} %"


def headline_table(stats: Sequence[PointStats]) -> str:
    """Markdown table of every point."""
    rows = [
        "| point | safe | 95 % CI | d_bd,min ≤ 0 (marginal) | m_tet,min ≤ 0 "
        "| emergency runs | hull contact | median d_bd,min [m] "
        "| median m_tet,min [m] |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for s in stats:
        rows.append(
            f"| {s.label} | {_pct(s.rate)} ({s.safe}/{s.n}) | {_ci(s.ci)} | "
            f"{s.domain_failures} ({s.domain_marginal}) | {s.tether_failures} | "
            f"{s.emergency_runs} | "
            f"{s.hull_contacts} | {s.d_bd_median:.2f} | {s.m_tet_median:.2f} |"
        )
    return "\n".join(rows)


def _type_table(inputs: ReportInputs) -> str:
    types = [t for t in ENCOUNTER_TYPES if t in set(inputs.encounter)]
    counts = {t: int((np.asarray(inputs.encounter) == t).sum()) for t in types}
    head = "| point | " + " | ".join(f"{t} (n={counts[t]})" for t in types) + " |"
    rows = [head, "|---|" + "---|" * len(types)]
    for j, label in enumerate(inputs.labels):
        tr = type_rates(inputs, j)
        cells = [f"{100 * tr[t][0] / tr[t][1]:.0f} %" for t in types]
        rows.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(rows)


def _critical_table(inputs: ReportInputs, j: int) -> str:
    """Unsafe runs of point j by the type of the closest (critical) vessel."""
    unsafe = ~inputs.safe[j]
    crit = inputs.critical_type[j][unsafe]
    total = int(unsafe.sum())
    rows = ["| critical vessel type | unsafe runs | share |", "|---|---|---|"]
    for t in ENCOUNTER_TYPES:
        k = int((crit == t).sum())
        if k:
            rows.append(f"| {t} | {k} | {100 * k / total:.0f} % |")
    return "\n".join(rows)


def _worst_table(inputs: ReportInputs, j: int, count: int = 5) -> str:
    """The ``count`` runs of point j with the smallest d_bd,min, and their export."""
    order = np.argsort(inputs.d_bd_min[j], kind="stable")[:count]
    src = inputs.source
    file = "" if not src or src.startswith("<") else f" {src}"
    rows = [
        "| scenario | vessels | closest vessel | d_bd,min [m] | m_tet,min [m] "
        "| export |",
        "|---|---|---|---|---|---|",
    ]
    for s in order:
        rows.append(
            f"| {s} | {int(inputs.n_vessels[s])} | {inputs.critical_type[j][s]} | "
            f"{inputs.d_bd_min[j][s]:.2f} | {inputs.m_tet_min[j][s]:.2f} | "
            f"`ttavo sweep{file} --export {s} --point {j} --out s{s}.toml` |"
        )
    return "\n".join(rows)


def _change_text(settings: Mapping[str, Any], ref: Mapping[str, Any]) -> str:
    keys = differences(settings, ref)
    return ", ".join(f"{k} = {_value_text(settings[k])}" for k in keys)


def report_text(inputs: ReportInputs, figures: Mapping[str, str]) -> str:
    """The report's Markdown (deterministic for given inputs)."""
    stats = point_stats(inputs)
    ref = reference_point(inputs)
    r = stats[ref]
    ref_settings = inputs.settings[ref]
    is_paper = is_paper_method(ref_settings)
    common = [
        f"{k} = {_value_text(ref_settings[k])}"
        for k in ref_settings
        if k not in inputs.swept and ref_settings[k] != PAPER_SETTINGS.get(k)
    ]
    n = inputs.n_scenarios
    lines = [
        f"# Sweep report: {inputs.name}",
        "",
        f"{n} randomised encounters × {len(stats)} parameter point(s), "
        f"{inputs.duration:g} s at Δt = {inputs.dt:g} s "
        f"({int(round(inputs.duration / inputs.dt))} planner steps per run). "
        "A run is *safe* when d_bd,min > 0 (the tether planar domain never touches a "
        "vessel's domain) and m_tet,min > 0 (the tether never becomes taut); "
        "intervals are 95 % Wilson score intervals; paired comparisons (same "
        "encounters) use the exact McNemar test.",
        "",
        "## Headline",
        "",
        headline_table(stats),
        "",
        f"![safe-rate]({figures['safe_rate']})",
        "",
    ]

    # How safe is the published method?
    if is_paper:
        name = "The published method (`tta-vo` with the paper's parameters)"
    elif r.label.startswith("tta-vo") and common:
        name = (
            f"The published method as configured in this sweep (`{r.label}`; "
            f"common to all points: {', '.join(common)})"
        )
    else:
        name = f"The reference point `{r.label}` (no point has the paper's settings)"
    fails = r.n - r.safe
    lines += [
        "## How safe is the published method?",
        "",
        f"{name} is safe in {r.safe} of {r.n} encounters: "
        f"**{_pct(r.rate)}** (95 % CI {_ci(r.ci)}).",
    ]
    if fails:
        only_dom = r.domain_failures - r.both_failures
        only_tet = r.tether_failures - r.both_failures
        lines[-1] += (
            f" Of its {fails} unsafe runs, {only_dom} breach only the tether domain "
            f"(d_bd,min ≤ 0), {only_tet} only the tether-length margin "
            f"(m_tet,min ≤ 0, a taut tether) and {r.both_failures} both; "
            f"{r.emergency_runs} runs ({_pct(r.emergency_runs / r.n)}) use the "
            f"emergency command at least once, and in {r.hull_contacts} a vessel "
            f"reaches the USV hull (hull clearance ≤ 0). 5 % of its runs have "
            f"d_bd,min below "
            f"{r.d_bd_p05:.1f} m and m_tet,min below {r.m_tet_p05:.1f} m."
        )
        if r.domain_failures:
            lines[-1] += (
                f" {r.domain_marginal} of the {r.domain_failures} tether-domain "
                f"breaches are marginal (−{MARGINAL:g} m < d_bd,min ≤ 0)."
            )
        emerg = inputs.emergency_steps[ref] > 0
        if emerg.any() and (~emerg).any():
            unsafe = ~inputs.safe[ref]
            lines[-1] += (
                f" Runs that use the emergency command are unsafe in "
                f"{_pct(unsafe[emerg].mean())} of cases, the others in "
                f"{_pct(unsafe[~emerg].mean())}."
            )
        tr = type_rates(inputs, ref)
        ranked = sorted(tr.items(), key=lambda kv: kv[1][0] / kv[1][1])
        worst, best = ranked[0], ranked[-1]
        lines += [
            "",
            f"By the first vessel's encounter type, its safe-rate ranges from "
            f"{100 * worst[1][0] / worst[1][1]:.0f} % ({worst[0]}) to "
            f"{100 * best[1][0] / best[1][1]:.0f} % ({best[0]}). Its unsafe runs by "
            "the type of the vessel that came closest:",
            "",
            _critical_table(inputs, ref),
            "",
            "Its worst encounters (export one to a scenario file and rerun it with "
            "`ttavo simulate`):",
            "",
            _worst_table(inputs, ref),
        ]
    lines.append("")

    # Which extension fixes which failure?
    singles, variants, combos = [], [], []
    for j, s in enumerate(inputs.settings):
        if j == ref:
            continue
        diff = differences(s, ref_settings)
        if diff == ["planner"]:
            variants.append(j)
        elif len(diff) == 1:
            singles.append(j)
        else:
            combos.append(j)

    def describe(j: int) -> str:
        s, pr = stats[j], paired(inputs, ref, j)
        delta = 100 * (s.rate - r.rate)
        return (
            f"**{_pct(s.rate)}** ({_ci(s.ci)}; {delta:+.1f} points); it makes "
            f"{pr.fixed} of the reference's unsafe runs safe and {pr.broken} safe "
            f"runs unsafe (McNemar p = {pr.p_value:.2g}); tether-domain failures "
            f"{r.domain_failures} → {s.domain_failures}, tether-margin failures "
            f"{r.tether_failures} → {s.tether_failures}, emergency runs "
            f"{r.emergency_runs} → {s.emergency_runs}"
        )

    lines += ["## Which extension fixes which failure?", ""]
    if singles:
        lines.append(f"Each change alone, against `{r.label}`:")
        lines.append("")
        order = sorted(singles, key=lambda j: -(stats[j].rate - r.rate))
        for j in order:
            change = _change_text(inputs.settings[j], ref_settings)
            lines.append(f"- `{stats[j].label}` ({change}): {describe(j)}.")
        lines.append("")
        best_dom = min(singles, key=lambda j: stats[j].domain_failures)
        best_tet = min(singles, key=lambda j: stats[j].tether_failures)
        best = order[0]
        text = []
        if stats[best].rate > r.rate:
            text.append(
                f"The largest single gain comes from `{stats[best].label}` "
                f"({100 * (stats[best].rate - r.rate):+.1f} points)."
            )
        else:
            text.append("No single change raises the safe-rate.")
        if stats[best_tet].tether_failures < r.tether_failures:
            text.append(
                f"Tether-margin failures (taut tether) are removed mostly by "
                f"`{stats[best_tet].label}` ({r.tether_failures} → "
                f"{stats[best_tet].tether_failures})."
            )
        else:
            text.append("No single change reduces the tether-margin failures.")
        if stats[best_dom].domain_failures < r.domain_failures:
            text.append(
                f"Tether-domain failures (a vessel inside the tether planar domain) "
                f"are reduced most by `{stats[best_dom].label}` ({r.domain_failures}"
                f" → {stats[best_dom].domain_failures})."
            )
        else:
            text.append("No single change reduces the tether-domain failures.")
        lines += [" ".join(text), ""]
    if combos:
        lines.append("Combinations:")
        lines.append("")
        for j in combos:
            change = _change_text(inputs.settings[j], ref_settings)
            lines.append(f"- `{stats[j].label}` ({change}): {describe(j)}.")
        lines.append("")
    if variants:
        lines.append("The paper's ablation variants on the same encounters:")
        lines.append("")
        for j in variants:
            lines.append(f"- `{stats[j].label}`: {describe(j)}.")
        lines += [
            "",
            "(basic-vo plans with the fixed 4 m domain but is measured against the "
            "tether-aware domain, as in the paper's ablation; planar-vo never "
            "releases tether.)",
            "",
        ]
    best_all = max(range(len(stats)), key=lambda j: (stats[j].rate, -j))
    b = stats[best_all]
    lines.append(
        f"The safest point is `{b.label}`: {_pct(b.rate)} ({_ci(b.ci)}), with "
        f"{b.domain_failures} tether-domain and {b.tether_failures} tether-margin "
        "failures left."
    )
    lines += [
        "",
        f"![failure modes]({figures['failures']})",
        "",
        "## Distributions",
        "",
        f"![d_bd,min]({figures['d_bd_min']})",
        "",
        f"![m_tet,min]({figures['m_tet_min']})",
        "",
        "## Per encounter type (first vessel)",
        "",
        _type_table(inputs),
        "",
        f"![encounter types]({figures['encounters']})",
        "",
    ]
    swept_traced = [k for k in inputs.swept if k in PARAM_DEFAULTS]
    if swept_traced:
        lines += ["## Safe-rate against the swept parameters", ""]
        for key in swept_traced:
            lines.append(f"### {key}")
            lines.append("")
            for name, rows in _parameter_curves(inputs, key).items():
                cells = ", ".join(
                    f"{x:g}: {100 * k / m:.1f} % ({_ci(wilson_interval(k, m))})"
                    for x, k, m in rows
                )
                lines.append(f"- {name or 'all points'}: {cells}")
            lines += ["", f"![{key}]({figures['param_' + key]})", ""]
    return "\n".join(lines)


def write_report(out: str | os.PathLike, inputs: ReportInputs) -> None:
    """Write ``report.md`` and its PNG figures into ``out``."""
    out = Path(out)
    stats = point_stats(inputs)
    figures = {
        "safe_rate": "safe_rate.png",
        "failures": "failure_modes.png",
        "d_bd_min": "d_bd_min.png",
        "m_tet_min": "m_tet_min.png",
        "encounters": "encounter_types.png",
    }
    save_figure(safe_rate_figure(stats), out / figures["safe_rate"])
    save_figure(failure_figure(stats), out / figures["failures"])
    save_figure(
        ecdf_figure(
            inputs.d_bd_min, inputs.labels, "d_bd,min [m]", "Tether-domain clearance"
        ),
        out / figures["d_bd_min"],
    )
    save_figure(
        ecdf_figure(
            inputs.m_tet_min, inputs.labels, "m_tet,min [m]", "Tether-length margin"
        ),
        out / figures["m_tet_min"],
    )
    save_figure(encounter_figure(inputs), out / figures["encounters"])
    for key in inputs.swept:
        if key in PARAM_DEFAULTS:
            figures["param_" + key] = f"safe_rate_{key}.png"
            save_figure(parameter_figure(inputs, key), out / figures["param_" + key])
    atomic_write(out / "report.md", (report_text(inputs, figures) + "\n").encode())
