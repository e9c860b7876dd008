"""The NumPy speed baseline of ``ttavo bench``: the closed loop, one scenario at a time.

This module has one purpose: the benchmark's NumPy copy of the method, the denominator
of its speed-ups. It is the closed loop of ``rollout.rollout_batch`` written as a plain
NumPy program, the way one would write the method without JAX: one scenario, the
candidates of the heading window vectorised, a Python loop over the steps, float64.
Each function mirrors one kernel (named in its docstring);
tests/studies/test_numpy_baseline.py checks that the loop takes the kernels' decisions
and follows their trajectory. Its planning step, :func:`np_tta_vo_step`, is also the
NumPy TTA-VO host planner (:mod:`~ttavo_jax.studies.bench.numpy_planner`).

Scope: the default ``Config`` (tta-vo, starboard fan, sampled envelope, centre risk
screening, emergency stop, hard tether constraint, no recovery guard) with any heading
window, the kinematic USV and noise-free obstacles; anything else is refused. The
iteration counts of the point–ellipse distances are read from the kernels' signatures,
so that the two cannot drift apart.
"""

from __future__ import annotations

import dataclasses
import functools
import inspect
import math

import jax
import numpy as np

from ttavo_jax.core.envelope import DEGENERATE_MINOR
from ttavo_jax.core.geometry import SQRT3, ellipse_signed_distance
from ttavo_jax.core.metrics import METRIC_ITERATIONS
from ttavo_jax.core.types import (
    MODE_EMERGENCY,
    MODE_EVASIVE,
    MODE_NOMINAL,
    PARAM_KEYS,
    Config,
    Params,
    Scenario,
)
from ttavo_jax.planners.tta_vo.vo import obstacle_frames


def _kernel_default(fn, name: str) -> int:
    return inspect.signature(fn).parameters[name].default


SD0_ITERATIONS = _kernel_default(obstacle_frames, "iterations")  # sd(p_USV, D_obs)
SD_BISECTIONS = _kernel_default(ellipse_signed_distance, "bisections")  # sd0, metrics

# Per-step arrays returned by numpy_rollout, named as rollout.Trajectory.
TRAJECTORY_NAMES = (
    "p_usv", "v_usv", "p_hrov", "v_hrov", "route_dir", "p_obs_seen", "v_obs_seen",
    "psi_obs", "v_nom", "mode", "v_cmd", "psi_cmd", "L_tet", "release", "r_disc",
    "d_bd", "m_tet",
)  # fmt: skip


# --------------------------------------------------------------------------------------
# Geometry: NumPy copies of the kernels.


def np_norm(x: np.ndarray) -> np.ndarray:
    """Euclidean norm over the last axis."""
    return np.sqrt(np.sum(x * x, axis=-1))


def np_wrap(angle):
    """``geometry.wrap``: angles (rad) to (−π, π]."""
    wrapped = np.remainder(angle + np.pi, 2 * np.pi) - np.pi
    return np.where(wrapped == -np.pi, np.pi, wrapped)


def np_ellipse_foot(px, py, a, b, iterations: int, bisections: int):
    """``geometry.ellipse_foot``, signed distance (m) only."""
    swap = b > a
    major, minor = np.maximum(a, b), np.minimum(a, b)
    y0 = np.abs(np.where(swap, py, px))
    y1 = np.abs(np.where(swap, px, py))
    c = (major - minor) * (major + minor)
    g0_num = major * y0
    u = np.maximum(g0_num - c, minor * y1)
    u_ok = u > 0
    u = np.where(u_ok, u, 1.0)
    g1_num = np.where(u_ok, minor * y1, 0.0)
    hi = np.maximum(np.sqrt(g0_num * g0_num + g1_num * g1_num) + minor * minor, u)
    lo = u
    for _ in range(bisections):
        mid = np.sqrt(lo * hi)
        g0, g1 = g0_num / (mid + c), g1_num / mid
        left = g0 * g0 + g1 * g1 - 1.0 >= 0
        lo, hi = np.where(left, mid, lo), np.where(left, hi, mid)
    u = lo
    for _ in range(iterations):
        s, r = 1.0 / (u + c), 1.0 / u
        g0, g1 = g0_num * s, g1_num * r
        f = g0 * g0 + g1 * g1 - 1.0
        half_slope = g0 * g0 * s + g1 * g1 * r
        half_slope = np.where(half_slope > 0, half_slope, 1.0)
        u = np.maximum(u + 0.5 * f / half_slope, 0.5 * u)
    x0 = major * g0_num / (u + c)
    x1 = minor * g1_num / u
    use_axis = (y1 <= 0) & ~u_ok
    c_safe = np.where(c > 0, c, 1.0)
    ax0 = np.minimum(np.where(c > 0, major * g0_num / c_safe, 0.0), major)
    ax1 = minor * np.sqrt(np.maximum(1.0 - (ax0 / major) ** 2, 0.0))
    d0 = y0 - np.where(use_axis, ax0, x0)
    d1 = y1 - np.where(use_axis, ax1, x1)
    dist = np.sqrt(d0 * d0 + d1 * d1)
    inside = (y0 / major) ** 2 + (y1 / minor) ** 2 < 1.0
    return np.where(inside, -dist, dist)


def np_segment_clearance(r0x, r0y, wx, wy, horizon, a, b, radius, sd0, it, bis):
    """``vo.segment_clearance_xy``: VO clearance (m) of relative segments."""
    q0x, q0y, q1x, q1y = r0x / a, r0y / b, wx / a, wy / b
    qa = q1x * q1x + q1y * q1y
    qb = q0x * q1x + q0y * q1y
    qa_ok = qa > 0
    tau_c = np.clip(np.where(qa_ok, -qb / np.where(qa_ok, qa, 1.0), 0.0), 0.0, horizon)
    qx, qy = q0x + tau_c * q1x, q0y + tau_c * q1y
    rho_min = np.sqrt(qx * qx + qy * qy)
    enters = rho_min <= 1.0
    inside_value = (rho_min - 1.0) * np.minimum(a, b)
    sd_end = np_ellipse_foot(r0x + horizon * wx, r0y + horizon * wy, a, b, it, bis)
    speed_sq = wx * wx + wy * wy
    w_ok = speed_sq > 0
    speed = np.sqrt(np.where(w_ok, speed_sq, 1.0))
    nx, ny = -wy / speed, wx / speed
    s = nx * r0x + ny * r0y
    support = np.sqrt(np.maximum((a * nx) ** 2 + (b * ny) ** 2, 1e-30))
    line_dist = np.abs(s) - support
    sign = np.where(s < 0, -1.0, 1.0) / support
    tx, ty = sign * a * a * nx, sign * b * b * ny
    tau_star = ((tx - r0x) * wx + (ty - r0y) * wy) / np.where(w_ok, speed_sq, 1.0)
    touch_tol = 1e-5 * (np.abs(s) + support)
    interior = w_ok & (line_dist >= -touch_tol) & (tau_star > 0) & (tau_star < horizon)
    outside_value = np.minimum(
        np.minimum(sd0, sd_end),
        np.where(interior, np.maximum(line_dist, 0.0), np.inf),
    )
    return np.where(enters, inside_value, outside_value) - radius


def np_disc_radius(p_u, p_h, length, draft, margin, r_safe, n_layers, n_theta):
    """``envelope.disc_radius`` (sampled mode): r_disc (N,) m per obstacle draft."""
    delta = p_h - p_u
    d = float(np_norm(delta))
    axis = delta / d if d > 0 else np.array([0.0, 0.0, -1.0])
    if length <= d:
        a, b2 = d / 2, 0.0
    else:
        a, b2 = length / 2, (length * length - d * d) / 4
    b = max(math.sqrt(max(b2, 0.0)), DEGENERATE_MINOR)
    a = max(a, b)
    center = (p_u + p_h) / 2
    depths = -draft[:, None] * (np.arange(n_layers) / (n_layers - 1))
    h = float(np_norm(axis[:2]))
    ez = axis[2]
    e1 = axis[:2] / h if h > 1e-12 else np.array([1.0, 0.0])
    lam = max(a * a * ez * ez + b * b * h * h, 1e-300)
    zeta = depths - center[2]
    rho = 1.0 - zeta * zeta / lam
    rho_c = np.maximum(rho, 0.0)
    s1 = np.sqrt(rho_c * a * a * b * b / lam)
    s2 = b * np.sqrt(rho_c)
    w1 = np.dot(center[:2] - p_u[:2], e1) + (a * a - b * b) * ez * h * zeta / lam
    # the sampled maximum is at θ = 0 or θ = θ_{⌊N_θ/2⌋} (envelope.layer_max_distance)
    c_min = math.cos(2 * math.pi * (n_theta // 2) / n_theta)
    f1 = (w1 + s1) ** 2
    f2 = (w1 + s1 * c_min) ** 2 + (s2 * s2) * (1.0 - c_min * c_min)
    r = np.where(rho >= 0, np.sqrt(np.maximum(f1, f2)), -np.inf)
    return np.maximum(np.max(r, axis=-1) + margin, r_safe)


def np_heading_window(headings, heading_prev, heading_step_max, width):
    """The evaluated heading window of ``planner.evade`` (the one NumPy copy).

    ``width`` consecutive fan headings from the first admissible one
    (|wrap(ψ_j − ψ_cmd_prev)| ≤ Δψ_max), clipped to the fan.

    Returns:
        (start index, window headings (w,) rad, their admissibility (w,) bool).
    """
    admissible = np.abs(np_wrap(headings - heading_prev)) <= heading_step_max
    n_fan = headings.shape[0]
    width = min(width, n_fan)
    start = min(max(int(np.argmax(admissible)), 0), n_fan - width)
    window = slice(start, start + width)
    return start, headings[window], admissible[window]


# --------------------------------------------------------------------------------------
# One scenario.


@dataclasses.dataclass
class PlanningView:
    """What one TTA-VO step of one scenario reads besides its state (float64):
    the parameters, Δt, the obstacle slots' constants and the candidate speeds."""

    p: dict[str, float]  # Params by name (docs/method.md §4)
    dt: float
    obs_velocity: np.ndarray  # (N, 2) m/s, as the planner sees it
    obs_heading: np.ndarray  # (N,) rad
    obs_draft: np.ndarray  # (N,) m
    obs_active: np.ndarray  # (N,) bool
    obs_a: np.ndarray  # (N,) m, semi-axes of D_obs
    obs_b: np.ndarray
    fan: np.ndarray  # (n_fan,) j·Δψ_res
    speeds: np.ndarray  # (n_u,)


def planning_view(config: Config, p: dict, dt, obstacles) -> PlanningView:
    """The :class:`PlanningView` of parameters ``p`` (name → float) and one
    scenario's obstacle slots (``Obstacles`` of NumPy arrays, (N, …))."""
    n_u = config.speed_samples
    frac = np.linspace(0.0, 1.0, n_u) if n_u > 1 else np.zeros(1)
    f64 = functools.partial(np.asarray, dtype=np.float64)
    return PlanningView(
        p=p,
        dt=float(dt),
        obs_velocity=f64(obstacles.velocity),
        obs_heading=f64(obstacles.heading),
        obs_draft=f64(obstacles.draft),
        obs_active=np.asarray(obstacles.active, bool),
        obs_a=SQRT3 * f64(obstacles.length) / 2,  # vo.obstacle_frames
        obs_b=SQRT3 * f64(obstacles.beam) / 2,
        fan=np.arange(config.heading_samples) * np.deg2rad(p["heading_resolution_deg"]),
        speeds=p["speed_min"] + frac * (p["speed_max"] - p["speed_min"]),
    )


@dataclasses.dataclass
class _Case:
    """One scenario: its planning view and what does not change over the run."""

    view: PlanningView
    usv_position: np.ndarray  # (3,)
    hrov_depth: float
    hrov_speed: float
    route: np.ndarray  # (R, 2)
    route_cum: np.ndarray  # (R,) arc length at each waypoint
    route_dirs: np.ndarray  # (R−1, 2), zero for padding and zero-length segments
    route_ok: np.ndarray  # (R−1,) bool, real segments
    route0: np.ndarray  # (2,) first route direction
    obs_position: np.ndarray  # (N, 3)
    current: np.ndarray  # (2,)


def np_route(route: np.ndarray, route_count: int):
    """``vehicles.route_geometry`` and ``first_route_direction``.

    Returns:
        (arc lengths (R,), segment directions (R−1, 2), real segments (R−1,), first
        direction (2,)).
    """
    seg = route[1:] - route[:-1]
    lengths = np.where(np.arange(seg.shape[0]) < route_count - 1, np_norm(seg), 0.0)
    ok = lengths > 0
    dirs = np.where(ok[:, None], seg / np.where(ok, lengths, 1.0)[:, None], 0.0)
    cum = np.concatenate([[0.0], np.cumsum(lengths)])
    first = dirs[np.argmax(ok)] if np.any(ok) else np.array([1.0, 0.0])
    return cum, dirs, ok, first


def _case(config: Config, params: Params, scenario: Scenario, index: int) -> _Case:
    def get(x):
        return np.asarray(x[index], np.float64)

    if np.any(np.asarray(scenario.obstacle_noise[index]) != 0):
        raise ValueError("the NumPy baseline supports noise-free scenarios only")
    p = {k: float(getattr(params, k)[index]) for k in PARAM_KEYS}
    route = get(scenario.route)
    cum, dirs, ok, route0 = np_route(route, int(scenario.route_count[index]))
    ob = jax.tree.map(lambda x: x[index], scenario.obstacles)
    view = planning_view(config, p, scenario.dt[index], ob)
    return _Case(
        view=view,
        usv_position=get(scenario.usv_position),
        hrov_depth=float(scenario.hrov_position[index, 2]),
        hrov_speed=float(scenario.hrov_speed[index]),
        route=route,
        route_cum=cum,
        route_dirs=dirs,
        route_ok=ok,
        route0=route0,
        obs_position=np.asarray(ob.position, np.float64),
        current=get(scenario.current),
    )


def _observe(case: _Case, t: float):
    """``vehicles.hrov_at`` and ``obstacles_at``: HROV position (3,), velocity (2,),
    route direction (2,) and the obstacles' positions (N, 2) at time t."""
    total = case.route_cum[-1]
    s_arc = min(max(case.hrov_speed * t, 0.0), total)
    valid = case.route_ok & (case.route_cum[:-1] <= s_arc)
    if np.any(valid):
        idx = len(valid) - 1 - int(np.argmax(valid[::-1]))
        direction = case.route_dirs[idx]
        hrov_xy = case.route[idx] + (s_arc - case.route_cum[idx]) * direction
    else:
        direction, hrov_xy = case.route0, case.route[0]
    moving = s_arc < total and case.hrov_speed > 0
    hrov_v = (case.hrov_speed if moving else 0.0) * direction
    hrov_p = np.array([hrov_xy[0], hrov_xy[1], case.hrov_depth])
    obs_xy = case.obs_position[:, :2] + t * case.view.obs_velocity
    return hrov_p, hrov_v, direction, obs_xy


def _clearance(
    view: PlanningView, config: Config, r_disc, sd0, r0, vx, vy
) -> np.ndarray:
    """``vo.velocity_clearance``: (N, M) m for velocities (vx, vy) (M,)."""
    col = lambda x: x[:, None]  # noqa: E731 - obstacles first, candidates last
    wx = vx[None, :] - col(view.obs_velocity[:, 0])
    wy = vy[None, :] - col(view.obs_velocity[:, 1])
    c, s = col(np.cos(view.obs_heading)), col(np.sin(view.obs_heading))
    return np_segment_clearance(
        col(r0[:, 0]),
        col(r0[:, 1]),
        c * wx + s * wy,
        -s * wx + c * wy,
        view.p["horizon"],
        col(view.obs_a),
        col(view.obs_b),
        col(r_disc),
        col(sd0),
        config.vo_newton_iterations,
        config.vo_bisections,
    )


@dataclasses.dataclass
class _Prelude:
    """``planner.Prelude`` of one step (NumPy)."""

    v_nom: np.ndarray
    heading_nom: float
    d_xy: float
    distance_3d: float
    e_uh: np.ndarray
    r_disc: np.ndarray
    r0: np.ndarray
    sd0: np.ndarray
    in_risk: np.ndarray
    nominal_safe: bool
    tether_length: float  # L_tet^t
    release: bool
    released: float  # min(L_max, L_prev + L̇_rel·Δt)


def _los_nominal(p, usv_xy, hrov_xy, route_dir):
    """``guidance.los_nominal``: v_nom (2,), ψ_nom, d_xy."""
    to_hrov = hrov_xy - usv_xy
    d_xy = float(np_norm(to_hrov))
    dx, dy = to_hrov if d_xy > 0 else route_dir
    heading = math.atan2(dy, dx)
    gain = p["cruise_speed"] + p["distance_gain"] * (d_xy - p["tracking_distance"])
    speed = min(max(gain, p["speed_min"]), p["speed_max"])
    return speed * np.array([math.cos(heading), math.sin(heading)]), heading, d_xy


def _update_length(p, tether, nominal_safe, distance_3d, dt):
    """``tether.update_length`` (no guard): (L_tet^t, release, released length)."""
    release = (not nominal_safe) and distance_3d >= p["release_threshold"] * tether
    released = min(p["tether_length_max"], tether + p["release_rate"] * dt)
    if release:
        return released, release, released
    if nominal_safe and tether > p["tether_length_nominal"]:
        recovered = max(p["tether_length_nominal"], tether - p["recovery_rate"] * dt)
        return recovered, release, released
    return tether, release, released


def _prelude(view, config, usv_p, hrov_p, route_dir, obs_xy, tether, sep_prev):
    """``planner.prelude``: LOS, r_disc, obstacle frames, risk set, v_nom ∈ V_forb?,
    tether rule."""
    p = view.p
    usv_xy = usv_p[:2]
    v_nom, heading_nom, d_xy = _los_nominal(p, usv_xy, hrov_p[:2], route_dir)
    distance_3d = float(np_norm(hrov_p - usv_p))
    e_uh = (usv_xy - hrov_p[:2]) / d_xy if d_xy > 0 else sep_prev
    r_disc = np_disc_radius(
        usv_p,
        hrov_p,
        tether,
        view.obs_draft,
        p["sampling_margin"],
        p["usv_safety_radius"],
        config.depth_layers,
        config.boundary_samples,
    )
    rel = usv_xy - obs_xy
    c, s = np.cos(view.obs_heading), np.sin(view.obs_heading)
    r0 = np.stack([c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1]], -1)
    sd0 = np_ellipse_foot(
        r0[:, 0], r0[:, 1], view.obs_a, view.obs_b, SD0_ITERATIONS, SD_BISECTIONS
    )
    in_risk = (np_norm(obs_xy - usv_xy) < p["risk_distance"]) & view.obs_active
    clear_nom = _clearance(view, config, r_disc, sd0, r0, v_nom[:1], v_nom[1:])
    nominal_safe = not np.any((clear_nom[:, 0] <= config.vo_margin) & in_risk)
    new_length, release, released = _update_length(
        p, tether, nominal_safe, distance_3d, view.dt
    )
    return _Prelude(
        v_nom, heading_nom, d_xy, distance_3d, e_uh, r_disc, r0, sd0, in_risk,
        nominal_safe, new_length, release, released,
    )  # fmt: skip


def _evade(view, config, pre: _Prelude, usv_p, hrov_p, usv_v, hrov_v, heading_prev):
    """``planner.evade`` (hard tether constraint, emergency stop): (v_cmd, mode)."""
    p = view.p
    height = abs(usv_p[2] - hrov_p[2])
    reach = max(pre.released * pre.released - height * height, 0.0)
    c_xy = (math.sqrt(reach) - pre.d_xy) / view.dt  # eq. tether_velocity
    n_fan = view.fan.shape[0]
    width = n_fan if config.window_headings is None else config.window_headings
    _, window, admissible = np_heading_window(
        pre.heading_nom - view.fan, heading_prev, p["heading_step_max"], width
    )
    vx = (np.cos(window)[:, None] * view.speeds[None, :]).reshape(-1)
    vy = (np.sin(window)[:, None] * view.speeds[None, :]).reshape(-1)
    clear = _clearance(view, config, pre.r_disc, pre.sd0, pre.r0, vx, vy)  # (N, M)
    forb = np.any((clear <= config.vo_margin) & pre.in_risk[:, None], axis=0)
    safe = np.repeat(admissible, view.speeds.shape[0]) & ~forb  # V_pre
    if pre.release:  # V_safe = V_pre ∩ V_tet
        e = pre.e_uh
        excess = (vx - hrov_v[0]) * e[0] + (vy - hrov_v[1]) * e[1] - c_xy
        safe = safe & (excess <= 0)
    if not np.any(safe):
        return np.zeros(2), MODE_EMERGENCY
    v_nom = pre.v_nom
    cost = p["weight_tracking"] * ((vx - v_nom[0]) ** 2 + (vy - v_nom[1]) ** 2)
    cost = cost + p["weight_smoothness"] * ((vx - usv_v[0]) ** 2 + (vy - usv_v[1]) ** 2)
    speed_nom = math.sqrt(v_nom[0] * v_nom[0] + v_nom[1] * v_nom[1])
    cost = cost + p["weight_speed"] * (np.sqrt(vx * vx + vy * vy) - speed_nom) ** 2
    best = int(np.argmin(np.where(safe, cost, np.inf)))
    return np.array([vx[best], vy[best]]), MODE_EVASIVE


def np_tta_vo_step(
    view, config, usv_p, usv_v, hrov_p, hrov_v, route_dir, obs_xy, memory
) -> tuple[_Prelude, np.ndarray, int, float, float]:
    """``tta_vo`` Algorithm 1 (``planner.prelude`` → ``evade`` → ``finish``) for one
    scenario: the one NumPy copy, shared by :func:`numpy_rollout` and the host planner
    (``studies.bench.numpy_planner``).

    Args:
        view: :class:`PlanningView`; ``config``: grid sizes and ``window_headings``.
        usv_p (3,), usv_v (2,), hrov_p (3,), hrov_v (2,), route_dir (2,): the state.
        obs_xy: (N, 2) m, the obstacles' positions as seen.
        memory: (L_tet^{t−Δt} m, ψ_cmd^{t−Δt} rad, last valid e_UH (2,)).

    Returns:
        (prelude, v_cmd (2,) m/s, mode, u_cmd m/s, ψ_cmd rad).
    """
    tether, heading_prev, sep_prev = memory
    pre = _prelude(view, config, usv_p, hrov_p, route_dir, obs_xy, tether, sep_prev)
    if pre.nominal_safe:
        v_cmd, mode = pre.v_nom, MODE_NOMINAL
    else:
        v_cmd, mode = _evade(
            view, config, pre, usv_p, hrov_p, usv_v, hrov_v, heading_prev
        )
    speed_cmd = float(np_norm(v_cmd))
    heading_cmd = math.atan2(v_cmd[1], v_cmd[0]) if speed_cmd > 0 else heading_prev
    return pre, v_cmd, mode, speed_cmd, heading_cmd


# --------------------------------------------------------------------------------------
# The closed loop.


def check_supported(config: Config, model: str = "kinematic") -> None:
    """ValueError unless the baseline implements ``config`` and the USV ``model``."""
    if config != Config(window_headings=config.window_headings):
        raise ValueError(
            "the NumPy baseline implements the default Config only "
            "(any window_headings)"
        )
    if model != "kinematic":
        raise ValueError("the NumPy baseline implements the kinematic USV only")


def numpy_rollout(
    config: Config, params: Params, scenario: Scenario, n_steps: int, index: int = 0
) -> dict[str, np.ndarray]:
    """The closed loop of ``rollout_batch`` for scenario ``index``, in plain NumPy.

    Step by step (float64): observe, prelude, evade on the heading window (only when
    v_nom is forbidden), finish, the per-step metrics and the kinematic USV update
    (docs/method.md §3, §5, §6).

    Args:
        config: the default Config, with any ``window_headings``.
        params, scenario: host (NumPy) pytrees with a leading batch axis.
        n_steps: K.
        index: the scenario of the batch to run.

    Returns:
        per step (K, …), named as ``rollout.Trajectory`` (:data:`TRAJECTORY_NAMES`):
        the state the planner saw, its decision, d_bd (K, N) and m_tet (K,).

    Raises:
        ValueError: a configuration or scenario outside the scope (module docstring).
    """
    check_supported(config)
    case = _case(config, params, scenario, index)
    with np.errstate(divide="ignore", invalid="ignore"):
        return _closed_loop(case, config, n_steps)


def _closed_loop(case: _Case, config: Config, n_steps: int) -> dict[str, np.ndarray]:
    view = case.view
    usv_p, usv_v = case.usv_position.copy(), np.zeros(2)
    memory = (
        view.p["tether_length_nominal"],
        math.atan2(case.route0[1], case.route0[0]),
        -case.route0,
    )
    out: dict[str, list] = {k: [] for k in TRAJECTORY_NAMES}
    for k in range(n_steps):
        t = float(k) * view.dt
        hrov_p, hrov_v, route_dir, obs_xy = _observe(case, t)
        pre, v_cmd, mode, speed_cmd, heading_cmd = np_tta_vo_step(
            view, config, usv_p, usv_v, hrov_p, hrov_v, route_dir, obs_xy, memory
        )
        # metrics from the true state (noise-free: the planner's r0); tta-vo
        sd = np_ellipse_foot(
            pre.r0[:, 0], pre.r0[:, 1], view.obs_a, view.obs_b,
            METRIC_ITERATIONS, SD_BISECTIONS,
        )  # fmt: skip
        obs_p = np.concatenate([obs_xy, case.obs_position[:, 2:]], axis=-1)
        step = dict(
            p_usv=usv_p, v_usv=usv_v, p_hrov=hrov_p, v_hrov=hrov_v,
            route_dir=route_dir, p_obs_seen=obs_p, v_obs_seen=view.obs_velocity,
            psi_obs=view.obs_heading, v_nom=pre.v_nom, mode=mode, v_cmd=v_cmd,
            psi_cmd=heading_cmd, L_tet=pre.tether_length, release=pre.release,
            r_disc=pre.r_disc, d_bd=np.where(view.obs_active, sd - pre.r_disc, np.inf),
            m_tet=pre.tether_length - pre.distance_3d,
        )  # fmt: skip
        for name, value in step.items():
            out[name].append(value)
        # kinematic USV update (vehicles.usv_step)
        usv_v = speed_cmd * np.array([math.cos(heading_cmd), math.sin(heading_cmd)])
        usv_v = usv_v + case.current
        usv_p = usv_p + view.dt * np.array([usv_v[0], usv_v[1], 0.0])
        memory = (pre.tether_length, heading_cmd, pre.e_uh)
    return {k: np.asarray(v) for k, v in out.items()}
