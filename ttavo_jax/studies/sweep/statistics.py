"""Sweep statistics: safe-rates with Wilson intervals, failure counts, paired tests.

A run is *safe* when d_bd,min > 0 and m_tet,min > 0 (docs/method.md §6). Safe-rates
carry 95 % Wilson score intervals; paired comparisons between two points (the same
encounters under two configurations) use the exact McNemar test on the discordant
pairs. :class:`ReportInputs` is the per-run data every statistic here, the report and
its figures read.
"""

from __future__ import annotations

import dataclasses
import math
import re
from collections.abc import Mapping
from typing import Any

import numpy as np
from scipy import stats

from ttavo_jax.sim.encounters import ENCOUNTER_TYPES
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

    ``scipy.stats.binomtest(k, n).proportion_ci(method="wilson")``, with the exact
    bounds 0 at k = 0 and 1 at k = n. Returns (nan, nan) for n = 0.
    """
    n = int(trials)
    if n <= 0:
        return math.nan, math.nan
    k = int(successes)
    level = 2 * float(stats.norm.cdf(z)) - 1  # z = Z95 → 0.95
    ci = stats.binomtest(k, n).proportion_ci(confidence_level=level, method="wilson")
    lo = 0.0 if k == 0 else max(0.0, float(ci.low))
    hi = 1.0 if k == n else min(1.0, float(ci.high))
    return lo, hi


def mcnemar_exact(b: int, c: int) -> float:
    """Two-sided exact McNemar p-value of b vs c discordant pairs: the binomial test
    of b successes in b + c trials at ½ (``scipy.stats.binomtest``); 1 for b + c = 0."""
    n = int(b) + int(c)
    if n == 0:
        return 1.0
    return float(stats.binomtest(int(b), n, 0.5).pvalue)


@dataclasses.dataclass
class ReportInputs:
    """What the statistics and the report need; metric arrays are (P, S).

    Attributes:
        name: sweep name.
        n_scenarios, duration, dt: the sweep's size S and run length (s).
        labels: point labels (P).
        settings: per point, every setting and traced value (keyed as §4 plus
            ``planner`` and ``model``).
        swept: keys that vary over the points.
        safe, d_bd_min, m_tet_min, emergency_steps, release_time,
        tracking_error_mean, hull_clearance_min: per-run metrics (m, s, steps).
        encounter: (S,) the primary (first) vessel's encounter type.
        critical_type: (P, S) type of the vessel with the smallest d_bd,min.
        n_vessels: (S,) vessel count.
        source: the sweep file, for the export commands in the report ("" or
            ``<…>``: the built-in default).
        extra: per-encounter columns added by other studies, (S,) or (P, S) each,
            for report sections that read them.
        provenance: :func:`ttavo_jax.runtime.provenance` of the session that wrote
            the report (its footer), or None.
        checks: the simulator's checks, (P, S) ``planner_error`` (first step with a
            non-finite command, −1 none) and ``limit_violations``, or None.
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
    source: str = ""
    checks: dict[str, np.ndarray] | None = None
    extra: dict[str, np.ndarray] = dataclasses.field(default_factory=dict)
    provenance: dict[str, Any] | None = None


@dataclasses.dataclass(frozen=True)
class PointStats:
    """Summary of one point over the encounters (counts of runs, metres)."""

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
    """One :class:`PointStats` per point, in point order."""
    out = []
    for j, label in enumerate(inputs.labels):
        safe = inputs.safe[j]
        d_bd, m_tet = inputs.d_bd_min[j], inputs.m_tet_min[j]
        dom, tet = ~(d_bd > 0), ~(m_tet > 0)
        k, n = int(safe.sum()), int(safe.size)
        out.append(
            PointStats(
                label=label,
                n=n,
                safe=k,
                rate=k / n,
                ci=wilson_interval(k, n),
                domain_failures=int(dom.sum()),
                domain_marginal=int((dom & (d_bd > -MARGINAL)).sum()),
                tether_failures=int(tet.sum()),
                both_failures=int((dom & tet).sum()),
                emergency_runs=int((inputs.emergency_steps[j] > 0).sum()),
                hull_contacts=int((inputs.hull_clearance_min[j] <= 0).sum()),
                d_bd_median=float(np.median(d_bd)),
                d_bd_p05=float(np.percentile(d_bd, 5)),
                m_tet_median=float(np.median(m_tet)),
                m_tet_p05=float(np.percentile(m_tet, 5)),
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
    """The exact published configuration (every §4 value the paper's)."""
    return all(settings.get(k) == v for k, v in PAPER_SETTINGS.items())


def differences(a: Mapping[str, Any], b: Mapping[str, Any]) -> list[str]:
    """Keys whose values differ between two points' settings."""
    return [k for k in a if a[k] != b.get(k)]


@dataclasses.dataclass(frozen=True)
class Paired:
    """Point vs reference on the same encounters (counts of runs)."""

    fixed: int  # reference unsafe, point safe
    broken: int  # reference safe, point unsafe
    p_value: float
    domain_fixed: int
    domain_broken: int
    tether_fixed: int
    tether_broken: int


def paired(inputs: ReportInputs, ref: int, j: int) -> Paired:
    """Point ``j`` against point ``ref``: discordant pairs and their McNemar test."""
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


def value_text(value: Any) -> str:
    """A setting's text (``true``, ``0.5``, ``tta-vo``)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return f"{value:g}"
    return str(value)


def parameter_curves(inputs: ReportInputs, key: str) -> dict[str, list]:
    """Safe counts against a swept traced parameter.

    Returns:
        {curve name → [(value, safe, n), …] sorted by value}: one curve per setting
        of the other swept keys, named by its points' label without ``key``'s value.
    """
    others = [k for k in inputs.swept if k != key]
    curves: dict[tuple, list] = {}
    names: dict[tuple, str] = {}
    for j, s in enumerate(inputs.settings):
        ident = tuple(value_text(s[k]) for k in others)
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


def summary(inputs: ReportInputs) -> list[dict[str, Any]]:
    """Per point, the machine-readable summary (``summary.json``'s ``points``):
    safe rate with its 95 % Wilson CI, failure counts and the margins' medians (m)."""
    out = []
    for s, settings in zip(point_stats(inputs), inputs.settings, strict=True):
        out.append(
            {
                "label": s.label,
                "settings": settings,
                "runs": s.n,
                "safe": s.safe,
                "safe_rate": s.rate,
                "safe_rate_ci95": list(s.ci),
                "failures": {
                    "unsafe": s.n - s.safe,
                    "domain": s.domain_failures,
                    "domain_marginal": s.domain_marginal,
                    "tether": s.tether_failures,
                    "both": s.both_failures,
                    "hull_contact": s.hull_contacts,
                },
                "emergency_runs": s.emergency_runs,
                "median": {"d_bd_min": s.d_bd_median, "m_tet_min": s.m_tet_median},
                "p05": {"d_bd_min": s.d_bd_p05, "m_tet_min": s.m_tet_p05},
                "mean": {
                    "release_time": s.release_mean,
                    "tracking_error_mean": s.tracking_mean,
                },
            }
        )
    return out
