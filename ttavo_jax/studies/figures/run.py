"""Figures of recorded runs (paper Figs. 5-7 and the failure mechanisms of
docs/method.md §4).

Every function takes arrays — a mapping with the trajectory-file names of
docs/files.md, as :func:`ttavo_jax.io.trajectory.load_trajectory` returns it — and
returns a :class:`matplotlib.figure.Figure`. Figures are built without ``pyplot``
(Agg canvas), so nothing here touches global backend state; save with
``fig.savefig(path)``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Ellipse

Traj = Mapping[str, Any]

SQRT3 = float(np.sqrt(3.0))
VESSEL_COLORS = (
    "tab:red",
    "tab:orange",
    "tab:purple",
    "tab:brown",
    "tab:pink",
    "tab:olive",
    "tab:cyan",
    "tab:gray",
)
RUN_COLORS = ("tab:blue", "tab:green", "tab:red", "tab:purple", "tab:orange")

# Step categories of :func:`step_categories` (codes, labels, colours).
CATEGORIES = (
    (0, "nominal (mode 0)", "#d9ead3"),
    (1, "evasive turn (mode 1)", "#9fc5e8"),
    (2, "braking along the blocked heading (mode 1, |v_cmd| < |v_nom|)", "#f6b26b"),
    (3, "emergency lock, V_pre = ∅ (mode 2)", "#e06666"),
    (4, "V_tet empties V_safe (mode 2, release, V_pre ≠ ∅)", "#8e7cc3"),
)


def _figure(
    nrows: int = 1, ncols: int = 1, size=(7.0, 4.5), **kw
) -> tuple[Figure, Any]:
    fig = Figure(figsize=size, layout="constrained")
    axes = fig.subplots(nrows, ncols, squeeze=False, **kw)
    return fig, axes


def _vessel_label(i: int) -> str:
    return f"vessel {i + 1}"


def step_categories(traj: Traj, brake_tol: float = 1e-3) -> np.ndarray:
    """(K,) int code per step, see :data:`CATEGORIES`.

    Braking is mode 1 with a commanded speed below the nominal speed; the emergency is
    split by whether V_pre (admissible ∖ forbidden) was empty (the lock) or not, in
    which case the tether constraint V_tet emptied V_safe. Without the ``pre_empty``
    key, a mode-2 step with a release counts as "V_tet empties V_safe".
    """
    mode = np.asarray(traj["mode"])
    speed_cmd = np.linalg.norm(np.asarray(traj["v_cmd"]), axis=-1)
    speed_nom = np.linalg.norm(np.asarray(traj["v_nom"]), axis=-1)
    release = np.asarray(traj["release"], bool)
    if "pre_empty" in traj:
        tether_empty = (mode == 2) & release & ~np.asarray(traj["pre_empty"], bool)
    else:
        tether_empty = (mode == 2) & release
    out = np.zeros(mode.shape, np.int32)
    out[mode == 1] = 1
    out[(mode == 1) & (speed_cmd < speed_nom - brake_tol)] = 2
    out[mode == 2] = 3
    out[tether_empty] = 4
    return out


def category_counts(traj: Traj) -> dict[str, int]:
    """Number of steps in each category of :func:`step_categories`."""
    codes = step_categories(traj)
    names = ("nominal", "turning", "braking", "emergency_lock", "tether_empties_safe")
    return {
        n: int(np.sum(codes == c))
        for n, (c, _, _) in zip(names, CATEGORIES, strict=True)
    }


def _shade_categories(ax, t: np.ndarray, codes: np.ndarray, labels: bool = True):
    """Colour bands over time, one per run of equal category."""
    if len(t) == 0:
        return
    dt = t[1] - t[0] if len(t) > 1 else 1.0
    edges = np.flatnonzero(np.diff(codes)) + 1
    starts = np.concatenate([[0], edges])
    ends = np.concatenate([edges, [len(codes)]])
    seen = set()
    for s, e in zip(starts, ends, strict=True):
        code = int(codes[s])
        _, label, color = CATEGORIES[code]
        ax.axvspan(
            t[s],
            t[e - 1] + dt,
            color=color,
            lw=0,
            label=label if labels and code not in seen else None,
        )
        seen.add(code)


def trajectory_figure(
    traj: Traj,
    snapshot_every: float = 10.0,
    title: str = "",
    ax=None,
) -> Figure:
    """Paper Fig. 5(b): paths with domain snapshots every ``snapshot_every`` s.

    Draws the USV and HROV paths, each obstacle's path, and at the snapshot times the
    obstacle planar domains D_obs (ellipses, semi-axes √3L/2, √3B/2) and the USV's
    tether planar domain (disc of the largest r_tether over the obstacles).
    """
    if ax is None:
        fig, axes = _figure(size=(10.0, 5.5))
        ax = axes[0, 0]
    else:
        fig = ax.figure
    t = np.asarray(traj["t"])
    p_usv = np.asarray(traj["p_usv"])
    p_hrov = np.asarray(traj["p_hrov"])
    p_obs = np.asarray(traj["p_obs"])
    n = np.asarray(traj["obs_dims"]).shape[0]
    dt = t[1] - t[0] if len(t) > 1 else 1.0
    every = max(1, int(round(snapshot_every / dt)))
    snaps = np.arange(0, len(t), every)

    ax.plot(p_hrov[:, 0], p_hrov[:, 1], "--", color="0.35", lw=1.2, label="HROV")
    ax.plot(p_usv[:, 0], p_usv[:, 1], color="tab:blue", lw=1.6, label="USV")
    for i in range(n):
        ax.plot(
            p_obs[:, i, 0],
            p_obs[:, i, 1],
            ":",
            color=VESSEL_COLORS[i % 8],
            lw=1,
            label=_vessel_label(i),
        )
    for k in snaps:
        _draw_snapshot(ax, traj, k, alpha=0.25 + 0.5 * k / max(len(t) - 1, 1))
    for k in snaps[:: max(1, len(snaps) // 8)]:
        ax.annotate(
            f"{t[k]:.0f} s",
            p_usv[k, :2],
            fontsize=6,
            color="tab:blue",
            xytext=(2, 4),
            textcoords="offset points",
        )
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(title or f"paths, domain snapshots every {snapshot_every:g} s")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="best")
    return fig


def _draw_snapshot(ax, traj: Traj, k: int, alpha: float) -> None:
    """Step ``k`` of Fig. 5(b): USV and HROV markers, the tether disc and D_obs."""
    p_usv = np.asarray(traj["p_usv"])
    p_hrov = np.asarray(traj["p_hrov"])
    p_obs = np.asarray(traj["p_obs"])
    psi = np.asarray(traj["psi_obs"])
    dims = np.asarray(traj["obs_dims"])
    r_tet = np.asarray(traj["r_tether"])
    n = dims.shape[0]
    radius = float(np.max(r_tet[k])) if n else 0.0
    if radius > 0:
        ax.add_patch(
            Circle(
                p_usv[k, :2],
                radius,
                fill=False,
                ls="--",
                lw=0.7,
                color="tab:blue",
                alpha=alpha,
            )
        )
    ax.plot(*p_usv[k, :2], "o", ms=2.5, color="tab:blue")
    ax.plot(*p_hrov[k, :2], "s", ms=2.0, color="0.35")
    for i in range(n):
        a, b = SQRT3 * dims[i, 0] / 2, SQRT3 * dims[i, 1] / 2
        ax.add_patch(
            Ellipse(
                p_obs[k, i, :2],
                2 * a,
                2 * b,
                angle=float(np.degrees(psi[k, i])),
                fc=VESSEL_COLORS[i % 8],
                ec=VESSEL_COLORS[i % 8],
                alpha=0.25 * alpha + 0.1,
                lw=0.6,
            )
        )


def tether_length_figure(
    runs: Mapping[str, Traj], reference_length: float | None = 25.0
) -> Figure:
    """Paper Fig. 6(a): deployed tether length L_tet and distance d_UH over time."""
    fig, axes = _figure(2, 1, size=(8.0, 6.0), sharex=True)
    ax, bx = axes[0, 0], axes[1, 0]
    for j, (name, traj) in enumerate(runs.items()):
        color = RUN_COLORS[j % len(RUN_COLORS)]
        t = np.asarray(traj["t"])
        d_uh = np.asarray(traj["L_tet"]) - np.asarray(traj["m_tet"])
        ax.plot(t, traj["L_tet"], color=color, lw=1.5, label=f"L_tet, {name}")
        ax.plot(t, d_uh, color=color, lw=0.8, ls=":", label=f"d_UH, {name}")
        bx.plot(t, traj["m_tet"], color=color, lw=1.2, label=name)
    if reference_length is not None:
        ax.axhline(
            reference_length,
            color="k",
            lw=0.8,
            ls="--",
            label=f"paper: released to ~{reference_length:g} m",
        )
    ax.set_ylabel("length / distance [m]")
    ax.set_title("tether length L_tet and USV–HROV distance d_UH")
    ax.legend(fontsize=7, ncol=2)
    bx.axhline(0.0, color="k", lw=0.8)
    bx.set_ylabel("m_tet = L_tet − d_UH [m]")
    bx.set_xlabel("t [s]")
    bx.legend(fontsize=7)
    for a in (ax, bx):
        a.grid(alpha=0.3)
    return fig


def boundary_distance_figure(
    traj: Traj,
    title: str = "",
    reference: Sequence[float] | None = None,
    clip: float | None = 60.0,
) -> Figure:
    """Paper Fig. 6(b): d_bd per vessel over time, with the paper's minima if given."""
    fig, axes = _figure(size=(8.0, 4.0))
    ax = axes[0, 0]
    t = np.asarray(traj["t"])
    d_bd = np.asarray(traj["d_bd"])
    for i in range(d_bd.shape[1]):
        color = VESSEL_COLORS[i % 8]
        ax.plot(
            t,
            d_bd[:, i],
            color=color,
            lw=1.3,
            label=f"{_vessel_label(i)} (min {d_bd[:, i].min():.2f} m)",
        )
        if reference is not None and i < len(reference):
            ax.axhline(
                reference[i],
                color=color,
                lw=0.8,
                ls="--",
                label=f"paper min, {_vessel_label(i)}: {reference[i]:g} m",
            )
    ax.axhline(0.0, color="k", lw=0.8)
    if clip is not None:
        top = min(clip, float(np.nanmax(np.where(np.isfinite(d_bd), d_bd, np.nan))))
        ax.set_ylim(min(-1.0, float(d_bd.min()) - 1.0), top + 2.0)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("d_bd [m]")
    ax.set_title(title or "boundary distance tether domain ↔ obstacle domain")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    return fig


def ablation_figure(
    basic: Traj,
    planar: Traj,
    tta: Traj,
    paper: Mapping[str, float] | None = None,
) -> Figure:
    """Paper Fig. 7: (a) basic-vo vs planar-vo, min over vessels of d_bd;
    (b) planar-vo vs tta-vo, the tether margin m_tet."""
    paper = paper or {}
    fig, axes = _figure(1, 2, size=(11.0, 4.2))
    ax, bx = axes[0, 0], axes[0, 1]
    for j, (name, traj) in enumerate((("basic-vo", basic), ("planar-vo", planar))):
        d = np.min(np.asarray(traj["d_bd"]), axis=1)
        ax.plot(
            traj["t"],
            d,
            color=RUN_COLORS[j],
            lw=1.3,
            label=f"{name} (min {d.min():.2f} m)",
        )
        if name in paper:
            ax.axhline(
                paper[name],
                color=RUN_COLORS[j],
                ls="--",
                lw=0.8,
                label=f"paper {name}: {paper[name]:g} m",
            )
    ax.axhline(0.0, color="k", lw=0.8)
    ax.set_ylim(top=40.0)
    ax.set_title("(a) min_i d_bd: fixed vs tether-aware domain")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("min over vessels of d_bd [m]")
    for j, (name, traj) in enumerate((("planar-vo", planar), ("tta-vo", tta))):
        m = np.asarray(traj["m_tet"])
        bx.plot(
            traj["t"],
            m,
            color=RUN_COLORS[j + 1],
            lw=1.3,
            label=f"{name} (min {m.min():.2f} m)",
        )
        key = f"{name} m_tet"
        if key in paper:
            bx.axhline(
                paper[key],
                color=RUN_COLORS[j + 1],
                ls="--",
                lw=0.8,
                label=f"paper {name}: {paper[key]:g} m",
            )
    bx.axhline(0.0, color="k", lw=0.8)
    bx.set_title("(b) tether margin m_tet: no release vs release")
    bx.set_xlabel("t [s]")
    bx.set_ylabel("m_tet [m]")
    for a in (ax, bx):
        a.grid(alpha=0.3)
        a.legend(fontsize=7)
    return fig


def failure_figure(traj: Traj, risk_distance: float = 30.0, title: str = "") -> Figure:
    """The failure mechanisms of docs/method.md §4 over time, one run.

    Panels: centre distance to each vessel against d_risk (mechanism 1); commanded vs
    nominal speed with the step categories (2 braking, 3 lock, 4 V_tet); headings
    ψ_nom, ψ_cmd and d_xy (6); L_tet, d_UH, m_tet (5).
    """
    fig, axes = _figure(4, 1, size=(10.0, 10.0), sharex=True)
    t = np.asarray(traj["t"])
    codes = step_categories(traj)
    _distance_panel(axes[0, 0], traj, risk_distance, title)
    _speed_panel(axes[1, 0], traj, t, codes)
    _heading_panel(axes[2, 0], traj, t, codes)
    _tether_panel(axes[3, 0], traj, t, codes)
    for a in axes[:, 0]:
        a.grid(alpha=0.3)
    return fig


def _distance_panel(ax, traj: Traj, risk_distance: float, title: str) -> None:
    """Centre distance and d_bd to each vessel against d_risk (mechanism 1)."""
    t = np.asarray(traj["t"])
    p_usv = np.asarray(traj["p_usv"])
    p_obs = np.asarray(traj["p_obs"])
    d_bd = np.asarray(traj["d_bd"])
    centre = np.linalg.norm(p_obs[:, :, :2] - p_usv[:, None, :2], axis=-1)
    for i in range(centre.shape[1]):
        ax.plot(
            t,
            centre[:, i],
            color=VESSEL_COLORS[i % 8],
            lw=1.2,
            label=f"{_vessel_label(i)}: centre distance",
        )
        ax.plot(
            t,
            d_bd[:, i],
            color=VESSEL_COLORS[i % 8],
            lw=0.8,
            ls="--",
            label=f"{_vessel_label(i)}: d_bd",
        )
    ax.axhline(
        risk_distance, color="k", ls=":", lw=1, label=f"d_risk = {risk_distance:g} m"
    )
    ax.axhline(0.0, color="k", lw=0.6)
    ax.set_ylim(min(-5.0, float(d_bd.min()) - 2.0), 3 * risk_distance)
    ax.set_ylabel("[m]")
    ax.set_title(title or "failure mechanisms (docs/method.md §4)")
    ax.legend(fontsize=6, ncol=3, loc="upper right")


def _speed_panel(bx, traj: Traj, t: np.ndarray, codes: np.ndarray) -> None:
    """Commanded vs nominal speed over the step categories (mechanisms 2-4)."""
    _shade_categories(bx, t, codes)
    bx.plot(
        t,
        np.linalg.norm(np.asarray(traj["v_nom"]), axis=-1),
        "k--",
        lw=1,
        label="|v_nom| (LOS)",
    )
    bx.plot(
        t,
        np.linalg.norm(np.asarray(traj["v_cmd"]), axis=-1),
        color="tab:blue",
        lw=1.3,
        label="|v_cmd|",
    )
    bx.set_ylabel("speed [m/s]")
    bx.legend(fontsize=6, ncol=2, loc="upper right")


def _heading_panel(cx, traj: Traj, t: np.ndarray, codes: np.ndarray) -> None:
    """Headings ψ_nom, ψ_cmd and the horizontal USV-HROV offset d_xy (mechanism 6)."""
    _shade_categories(cx, t, codes, labels=False)
    v_nom = np.asarray(traj["v_nom"])
    cx.plot(
        t,
        np.degrees(np.arctan2(v_nom[:, 1], v_nom[:, 0])),
        "k--",
        lw=0.9,
        label="ψ_nom (LOS)",
    )
    cx.plot(
        t,
        np.degrees(np.asarray(traj["psi_cmd"])),
        color="tab:blue",
        lw=1.2,
        label="ψ_cmd",
    )
    cx.set_ylabel("heading [deg]")
    cx2 = cx.twinx()
    p_usv = np.asarray(traj["p_usv"])
    d_xy = (
        traj["d_xy"]
        if "d_xy" in traj
        else np.linalg.norm(np.asarray(traj["p_hrov"])[:, :2] - p_usv[:, :2], axis=-1)
    )
    cx2.plot(t, d_xy, color="tab:green", lw=0.9, label="d_xy")
    cx2.set_ylabel("d_xy [m]", color="tab:green")
    cx.legend(fontsize=6, loc="upper left")


def _tether_panel(dx, traj: Traj, t: np.ndarray, codes: np.ndarray) -> None:
    """L_tet, the USV-HROV distance d_UH and the margin m_tet (mechanism 5)."""
    _shade_categories(dx, t, codes, labels=False)
    L = np.asarray(traj["L_tet"])
    m = np.asarray(traj["m_tet"])
    dx.plot(t, L, color="tab:blue", lw=1.3, label="L_tet")
    dx.plot(t, L - m, color="tab:red", lw=1.0, label="d_UH")
    dx.plot(t, m, color="k", lw=1.0, label="m_tet")
    dx.axhline(0.0, color="k", lw=0.6)
    dx.set_ylabel("[m]")
    dx.set_xlabel("t [s]")
    dx.legend(fontsize=6, ncol=3, loc="upper left")


def run_figure(traj: Traj, title: str = "") -> Figure:
    """One-page summary of a run (``ttavo simulate --plot``): paths, d_bd, tether,
    mode categories."""
    fig = Figure(figsize=(12.0, 8.0), layout="constrained")
    grid = fig.add_gridspec(3, 2)
    trajectory_figure(traj, ax=fig.add_subplot(grid[:, 0]), title=title or "paths")
    t = np.asarray(traj["t"])
    ax = fig.add_subplot(grid[0, 1])
    d_bd = np.asarray(traj["d_bd"])
    for i in range(d_bd.shape[1]):
        ax.plot(t, d_bd[:, i], color=VESSEL_COLORS[i % 8], label=_vessel_label(i))
    ax.axhline(0.0, color="k", lw=0.8)
    if d_bd.size:
        ax.set_ylim(min(-1.0, float(d_bd.min()) - 1.0), 40.0)
        ax.legend(fontsize=7)
    ax.set_ylabel("d_bd [m]")
    bx = fig.add_subplot(grid[1, 1], sharex=ax)
    bx.plot(t, traj["L_tet"], label="L_tet")
    bx.plot(t, np.asarray(traj["L_tet"]) - np.asarray(traj["m_tet"]), label="d_UH")
    bx.plot(t, traj["m_tet"], "k", lw=0.9, label="m_tet")
    bx.axhline(0.0, color="k", lw=0.6)
    bx.set_ylabel("[m]")
    bx.legend(fontsize=7)
    cx = fig.add_subplot(grid[2, 1], sharex=ax)
    _shade_categories(cx, t, step_categories(traj))
    cx.plot(
        t,
        np.linalg.norm(np.asarray(traj["v_cmd"]), axis=-1),
        color="tab:blue",
        label="|v_cmd|",
    )
    cx.set_ylabel("speed [m/s]")
    cx.set_xlabel("t [s]")
    cx.legend(fontsize=6, loc="upper right")
    for a in (ax, bx, cx):
        a.grid(alpha=0.3)
    return fig
