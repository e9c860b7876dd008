"""The sweep report's figures: functions that take statistics or arrays and return a
matplotlib ``Figure`` (no pyplot state), and :func:`save_png` to write one."""

from __future__ import annotations

import io
import os
from collections.abc import Sequence

import numpy as np

from ttavo_jax.io.atomic import atomic_write
from ttavo_jax.sim.encounters import ENCOUNTER_TYPES
from ttavo_jax.studies.sweep.statistics import (
    PointStats,
    ReportInputs,
    parameter_curves,
    type_rates,
    wilson_interval,
)


def _figure(width: float, height: float):
    from matplotlib.figure import Figure

    return Figure(figsize=(width, height), layout="constrained")


def _colors(n: int) -> list:
    from matplotlib import colormaps

    cmap = colormaps["tab10" if n <= 10 else "tab20"]
    return [cmap(i % cmap.N) for i in range(n)]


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
    curves = parameter_curves(inputs, key)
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


def save_png(fig, path: str | os.PathLike) -> None:
    """Write ``fig`` as a PNG atomically (120 dpi, no software tag: same bytes for
    the same figure)."""
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=120, metadata={"Software": None})
    atomic_write(path, buffer.getvalue())
