"""The sweep report: ``report.md`` and its PNG figures.

Every sentence is generated from the numbers (:mod:`.statistics`) to answer "how safe
is the published method, and which extension fixes which failure?".
The report is a list of section functions (:data:`SECTIONS`), each taking a
:class:`Context` and returning its Markdown lines; another study adds its own by
passing ``sections=[*SECTIONS[:-1], my_section, SECTIONS[-1]]`` (the last one is the
provenance footer) and its figures with ``figures=[*FIGURES, my_figures]``.
"""

from __future__ import annotations

import dataclasses
import functools
import os
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ttavo_jax.io.atomic import atomic_write
from ttavo_jax.sim.encounters import ENCOUNTER_TYPES
from ttavo_jax.sim.spec import PARAM_DEFAULTS
from ttavo_jax.studies.sweep import figures as fig
from ttavo_jax.studies.sweep.checks import checks_section
from ttavo_jax.studies.sweep.statistics import (
    MARGINAL,
    PAPER_SETTINGS,
    PointStats,
    ReportInputs,
    differences,
    is_paper_method,
    paired,
    parameter_curves,
    point_stats,
    reference_point,
    type_rates,
    value_text,
    wilson_interval,
)


@dataclasses.dataclass(frozen=True)
class Context:
    """What a section reads: the inputs, the figure files and the statistics.

    Attributes:
        inputs: the sweep's per-run data.
        figures: figure key → file name relative to report.md.
        stats: :func:`point_stats` of the inputs.
        ref: index of the reference point (:func:`reference_point`).
    """

    inputs: ReportInputs
    figures: Mapping[str, str]
    stats: list[PointStats]
    ref: int

    @property
    def r(self) -> PointStats:
        """The reference point's statistics."""
        return self.stats[self.ref]

    @property
    def ref_settings(self) -> dict[str, Any]:
        return self.inputs.settings[self.ref]


Section = Callable[[Context], list[str]]


def _pct(x: float) -> str:
    return f"{100 * x:.1f} %"


def _ci(ci: tuple[float, float]) -> str:
    return f"{100 * ci[0]:.1f}–{100 * ci[1]:.1f} %"


# --------------------------------------------------------------------------------------
# Tables.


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


def type_table(inputs: ReportInputs) -> str:
    """Safe-rate per point × primary encounter type."""
    types = [t for t in ENCOUNTER_TYPES if t in set(inputs.encounter)]
    counts = {t: int((np.asarray(inputs.encounter) == t).sum()) for t in types}
    head = "| point | " + " | ".join(f"{t} (n={counts[t]})" for t in types) + " |"
    rows = [head, "|---|" + "---|" * len(types)]
    for j, label in enumerate(inputs.labels):
        tr = type_rates(inputs, j)
        cells = [f"{100 * tr[t][0] / tr[t][1]:.0f} %" for t in types]
        rows.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(rows)


def critical_table(inputs: ReportInputs, j: int) -> str:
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


def worst_table(inputs: ReportInputs, j: int, count: int = 5) -> str:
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
    return ", ".join(f"{k} = {value_text(settings[k])}" for k in keys)


# --------------------------------------------------------------------------------------
# Sections.


def intro_section(c: Context) -> list[str]:
    """Title, what was run and what *safe* means; the headline table and figure."""
    inputs = c.inputs
    steps = int(round(inputs.duration / inputs.dt))
    return [
        f"# Sweep report: {inputs.name}",
        "",
        f"{inputs.n_scenarios} randomised encounters × {len(c.stats)} parameter "
        f"point(s), {inputs.duration:g} s at Δt = {inputs.dt:g} s "
        f"({steps} planner steps per run). "
        "A run is *safe* when d_bd,min > 0 (the tether planar domain never touches a "
        "vessel's domain) and m_tet,min > 0 (the tether never becomes taut); "
        "intervals are 95 % Wilson score intervals; paired comparisons (same "
        "encounters) use the exact McNemar test.",
        "",
        "## Headline",
        "",
        headline_table(c.stats),
        "",
        f"![safe-rate]({c.figures['safe_rate']})",
        "",
    ]


def _reference_name(c: Context) -> str:
    r, settings = c.r, c.ref_settings
    common = [
        f"{k} = {value_text(settings[k])}"
        for k in settings
        if k not in c.inputs.swept and settings[k] != PAPER_SETTINGS.get(k)
    ]
    if is_paper_method(settings):
        return "The published method (`tta-vo` with the paper's parameters)"
    if r.label.startswith("tta-vo") and common:
        return (
            f"The published method as configured in this sweep (`{r.label}`; "
            f"common to all points: {', '.join(common)})"
        )
    return f"The reference point `{r.label}` (no point has the paper's settings)"


def _failure_text(c: Context) -> str:
    """The reference point's unsafe runs: modes, emergency use, hull contact, tails."""
    r, inputs = c.r, c.inputs
    only_dom = r.domain_failures - r.both_failures
    only_tet = r.tether_failures - r.both_failures
    text = (
        f" Of its {r.n - r.safe} unsafe runs, {only_dom} breach only the tether domain "
        f"(d_bd,min ≤ 0), {only_tet} only the tether-length margin "
        f"(m_tet,min ≤ 0, a taut tether) and {r.both_failures} both; "
        f"{r.emergency_runs} runs ({_pct(r.emergency_runs / r.n)}) use the "
        f"emergency command at least once, and in {r.hull_contacts} a vessel "
        f"reaches the USV hull (hull clearance ≤ 0). 5 % of its runs have "
        f"d_bd,min below "
        f"{r.d_bd_p05:.1f} m and m_tet,min below {r.m_tet_p05:.1f} m."
    )
    if r.domain_failures:
        text += (
            f" {r.domain_marginal} of the {r.domain_failures} tether-domain "
            f"breaches are marginal (−{MARGINAL:g} m < d_bd,min ≤ 0)."
        )
    emerg = inputs.emergency_steps[c.ref] > 0
    if emerg.any() and (~emerg).any():
        unsafe = ~inputs.safe[c.ref]
        text += (
            f" Runs that use the emergency command are unsafe in "
            f"{_pct(unsafe[emerg].mean())} of cases, the others in "
            f"{_pct(unsafe[~emerg].mean())}."
        )
    return text


def published_section(c: Context) -> list[str]:
    """How safe is the published method (or the reference point)?"""
    r, inputs = c.r, c.inputs
    lines = [
        "## How safe is the published method?",
        "",
        f"{_reference_name(c)} is safe in {r.safe} of {r.n} encounters: "
        f"**{_pct(r.rate)}** (95 % CI {_ci(r.ci)}).",
    ]
    if r.n - r.safe:
        lines[-1] += _failure_text(c)
        tr = type_rates(inputs, c.ref)
        ranked = sorted(tr.items(), key=lambda kv: kv[1][0] / kv[1][1])
        worst, best = ranked[0], ranked[-1]
        lines += [
            "",
            f"By the first vessel's encounter type, its safe-rate ranges from "
            f"{100 * worst[1][0] / worst[1][1]:.0f} % ({worst[0]}) to "
            f"{100 * best[1][0] / best[1][1]:.0f} % ({best[0]}). Its unsafe runs by "
            "the type of the vessel that came closest:",
            "",
            critical_table(inputs, c.ref),
            "",
            "Its worst encounters (export one to a scenario file and rerun it with "
            "`ttavo simulate`):",
            "",
            worst_table(inputs, c.ref),
        ]
    return [*lines, ""]


def _describe(c: Context, j: int) -> str:
    """Point j against the reference: rate, change, paired test, failure counts."""
    r, s, pr = c.r, c.stats[j], paired(c.inputs, c.ref, j)
    delta = 100 * (s.rate - r.rate)
    return (
        f"**{_pct(s.rate)}** ({_ci(s.ci)}; {delta:+.1f} points); it makes "
        f"{pr.fixed} of the reference's unsafe runs safe and {pr.broken} safe "
        f"runs unsafe (McNemar p = {pr.p_value:.2g}); tether-domain failures "
        f"{r.domain_failures} → {s.domain_failures}, tether-margin failures "
        f"{r.tether_failures} → {s.tether_failures}, emergency runs "
        f"{r.emergency_runs} → {s.emergency_runs}"
    )


def _classify(c: Context) -> tuple[list[int], list[int], list[int]]:
    """Points other than the reference: (single changes, planner variants, combos)."""
    singles, variants, combos = [], [], []
    for j, s in enumerate(c.inputs.settings):
        if j == c.ref:
            continue
        diff = differences(s, c.ref_settings)
        if diff == ["planner"]:
            variants.append(j)
        elif len(diff) == 1:
            singles.append(j)
        else:
            combos.append(j)
    return singles, variants, combos


def _singles_lines(c: Context, singles: list[int]) -> list[str]:
    r, stats = c.r, c.stats
    lines = [f"Each change alone, against `{r.label}`:", ""]
    order = sorted(singles, key=lambda j: -(stats[j].rate - r.rate))
    for j in order:
        change = _change_text(c.inputs.settings[j], c.ref_settings)
        lines.append(f"- `{stats[j].label}` ({change}): {_describe(c, j)}.")
    lines.append("")
    best_dom = min(singles, key=lambda j: stats[j].domain_failures)
    best_tet = min(singles, key=lambda j: stats[j].tether_failures)
    best = stats[order[0]]
    if best.rate > r.rate:
        text = [
            f"The largest single gain comes from `{best.label}` "
            f"({100 * (best.rate - r.rate):+.1f} points)."
        ]
    else:
        text = ["No single change raises the safe-rate."]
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
    return [*lines, " ".join(text), ""]


def extensions_section(c: Context) -> list[str]:
    """Which extension fixes which failure? Single changes, combinations, variants."""
    singles, variants, combos = _classify(c)
    lines = ["## Which extension fixes which failure?", ""]
    if singles:
        lines += _singles_lines(c, singles)
    if combos:
        lines += ["Combinations:", ""]
        for j in combos:
            change = _change_text(c.inputs.settings[j], c.ref_settings)
            lines.append(f"- `{c.stats[j].label}` ({change}): {_describe(c, j)}.")
        lines.append("")
    if variants:
        lines += ["The paper's ablation variants on the same encounters:", ""]
        lines += [f"- `{c.stats[j].label}`: {_describe(c, j)}." for j in variants]
        lines += [
            "",
            "(basic-vo plans with the fixed 4 m domain but is measured against the "
            "tether-aware domain, as in the paper's ablation; planar-vo never "
            "releases tether.)",
            "",
        ]
    b = max(c.stats, key=lambda s: s.rate)  # the first of the safest
    return [
        *lines,
        f"The safest point is `{b.label}`: {_pct(b.rate)} ({_ci(b.ci)}), with "
        f"{b.domain_failures} tether-domain and {b.tether_failures} tether-margin "
        "failures left.",
        "",
        f"![failure modes]({c.figures['failures']})",
        "",
    ]


def distributions_section(c: Context) -> list[str]:
    """ECDFs of the two margins; the safe-rate per encounter type."""
    return [
        "## Distributions",
        "",
        f"![d_bd,min]({c.figures['d_bd_min']})",
        "",
        f"![m_tet,min]({c.figures['m_tet_min']})",
        "",
        "## Per encounter type (first vessel)",
        "",
        type_table(c.inputs),
        "",
        f"![encounter types]({c.figures['encounters']})",
        "",
    ]


def parameters_section(c: Context) -> list[str]:
    """Safe-rate against each swept traced parameter (nothing if none is swept)."""
    keys = [k for k in c.inputs.swept if k in PARAM_DEFAULTS]
    if not keys:
        return []
    lines = ["## Safe-rate against the swept parameters", ""]
    for key in keys:
        lines += [f"### {key}", ""]
        for name, rows in parameter_curves(c.inputs, key).items():
            cells = ", ".join(
                f"{x:g}: {100 * k / m:.1f} % ({_ci(wilson_interval(k, m))})"
                for x, k, m in rows
            )
            lines.append(f"- {name or 'all points'}: {cells}")
        lines += ["", f"![{key}]({c.figures['param_' + key]})", ""]
    return lines


def provenance_section(c: Context) -> list[str]:
    """Footer: package version and commit, Python/JAX/NumPy, XLA flags, device."""
    p = c.inputs.provenance
    if not p:
        return []
    commit = p.get("git_commit") or "no git checkout"
    return [
        "---",
        "",
        f"*Written by ttavo_jax {p.get('ttavo_jax')} ({commit}) with Python "
        f"{p.get('python')}, JAX {p.get('jax')}, NumPy {p.get('numpy')} on "
        f"{p.get('device')} × {p.get('device_count')} ({p.get('determinism')}; "
        f"XLA_FLAGS `{p.get('xla_flags') or ''}`). Every session's record: "
        "timing.json; the configuration: sweep.json.*",
        "",
    ]


SECTIONS: tuple[Section, ...] = (
    intro_section,
    checks_section,
    published_section,
    extensions_section,
    distributions_section,
    parameters_section,
    provenance_section,
)


def report_text(
    inputs: ReportInputs,
    figures: Mapping[str, str],
    sections: Sequence[Section] = SECTIONS,
) -> str:
    """The report's Markdown (deterministic for given inputs): the sections' lines."""
    c = Context(inputs, figures, point_stats(inputs), reference_point(inputs))
    lines: list[str] = []
    for section in sections:
        lines += section(c)
    return "\n".join(lines)


# --------------------------------------------------------------------------------------
# Figures and the file.

FigureMaker = Callable[[ReportInputs, list[PointStats]], dict[str, tuple[str, Any]]]


def standard_figures(
    inputs: ReportInputs, stats: list[PointStats]
) -> dict[str, tuple[str, Any]]:
    """The report's figures: key → (file name, lazily drawn ``Figure`` factory)."""
    ecdf = functools.partial(fig.ecdf_figure, labels=inputs.labels)
    out = {
        "safe_rate": ("safe_rate.png", lambda: fig.safe_rate_figure(stats)),
        "failures": ("failure_modes.png", lambda: fig.failure_figure(stats)),
        "d_bd_min": (
            "d_bd_min.png",
            lambda: ecdf(inputs.d_bd_min, xlabel="d_bd,min [m]",
                         title="Tether-domain clearance"),
        ),
        "m_tet_min": (
            "m_tet_min.png",
            lambda: ecdf(inputs.m_tet_min, xlabel="m_tet,min [m]",
                         title="Tether-length margin"),
        ),
        "encounters": ("encounter_types.png", lambda: fig.encounter_figure(inputs)),
    }  # fmt: skip
    for key in inputs.swept:
        if key in PARAM_DEFAULTS:
            out["param_" + key] = (
                f"safe_rate_{key}.png",
                functools.partial(fig.parameter_figure, inputs, key),
            )
    return out


FIGURES: tuple[FigureMaker, ...] = (standard_figures,)


def write_report(
    out: str | os.PathLike,
    inputs: ReportInputs,
    sections: Sequence[Section] = SECTIONS,
    figures: Sequence[FigureMaker] = FIGURES,
) -> None:
    """Write ``report.md`` and its figures into folder ``out`` (atomically): PNGs of
    the ``Figure`` each maker's factory draws, or the bytes it returns (animations)."""
    out = Path(out)
    stats = point_stats(inputs)
    files: dict[str, str] = {}
    for maker in figures:
        for key, (name, draw) in maker(inputs, stats).items():
            drawn = draw()
            if isinstance(drawn, bytes):
                atomic_write(out / name, drawn)
            else:
                fig.save_png(drawn, out / name)
            files[key] = name
    text = report_text(inputs, files, sections) + "\n"
    atomic_write(out / "report.md", text.encode())
