"""Independent float64 re-verification of an avoidability certificate (tests only).

Shares no code with ``ttavo_jax``: the HROV's route, the USV model, the tether limits
and the safety margins are recomputed in NumPy from the reference trajectory file's
arrays and the scenario's numbers, with tests/reference.py's signed distance (dense
sampling + golden section) and its literal r_disc.
"""

from __future__ import annotations

import numpy as np
import reference as ref

TOL = 1e-6


def hrov_positions(t, start_xyz, route, speed):
    """(K, 3) m, the HROV along a polyline at constant speed, stopping at its end."""
    route = np.asarray(route, float)
    seg = np.diff(route, axis=0)
    lengths = np.linalg.norm(seg, axis=1)
    cum = np.concatenate([[0.0], np.cumsum(lengths)])
    s = np.clip(speed * np.asarray(t, float), 0.0, cum[-1])
    out = np.empty((len(s), 3))
    for k, sk in enumerate(s):
        i = min(np.searchsorted(cum, sk, side="right") - 1, len(seg) - 1)
        out[k, :2] = route[i] + (sk - cum[i]) * seg[i] / lengths[i]
    out[:, 2] = start_xyz[2]
    return out


def replay_first_order(speed_cmd, psi_cmd, p0, psi0, dt, current, t_u, t_psi, r_max):
    """(K, 3) m, positions of the first-order USV model from recorded commands."""
    p = np.array(p0, float)
    u, psi = 0.0, float(psi0)
    out = []
    for uc, pc in zip(speed_cmd, psi_cmd, strict=True):
        out.append(p.copy())
        u = u + dt * (uc - u) / t_u
        rate = np.clip(ref.wrap(pc - psi) / t_psi, -r_max, r_max)
        psi = float(ref.wrap(psi + dt * rate))
        v = u * np.array([np.cos(psi), np.sin(psi)]) + current
        p[:2] = p[:2] + dt * v
    return np.array(out)


def check_certificate(arrays, scenario: dict, params: dict) -> tuple[float, float]:
    """Assert that the reference trajectory is a certificate; return (d_bd,min, m_tet,min).

    Args:
        arrays: the reference file's arrays (``t p_usv p_hrov speed_cmd psi_cmd L_tet``).
        scenario: ``dt, usv_position, hrov_position, route, hrov_speed, current, model``,
            ``obstacles`` (list of dicts with position, speed, heading_deg, length, beam,
            draft) and, for first-order, ``surge_time_constant, heading_time_constant,
            yaw_rate_max``.
        params: the docs/method.md §4 values used.
    """
    dt = scenario["dt"]
    t = np.asarray(arrays["t"], float)
    k = len(t)
    np.testing.assert_allclose(t, dt * np.arange(k), atol=1e-9)
    p = np.asarray(arrays["p_usv"], float)
    np.testing.assert_allclose(p[0], scenario["usv_position"], atol=1e-9)
    current = np.asarray(scenario.get("current", (0.0, 0.0)), float)
    # Vehicle limits: the commands are within speed_max and reproduce the path.
    assert np.all(np.asarray(arrays["speed_cmd"]) <= params["speed_max"] + TOL)
    assert np.all(np.asarray(arrays["speed_cmd"]) >= -TOL)
    if scenario["model"] == "kinematic":
        water = np.diff(p[:, :2], axis=0) / dt - current
        assert np.all(np.linalg.norm(water, axis=1) <= params["speed_max"] + 1e-6)
    else:
        route = np.asarray(scenario["route"], float)
        d = route[1] - route[0]
        replay = replay_first_order(
            arrays["speed_cmd"],
            arrays["psi_cmd"],
            p[0],
            np.arctan2(d[1], d[0]),
            dt,
            current,
            scenario["surge_time_constant"],
            scenario["heading_time_constant"],
            scenario["yaw_rate_max"],
        )
        np.testing.assert_allclose(p, replay, atol=1e-6)
    # Tether limits.
    length = np.asarray(arrays["L_tet"], float)
    prev = np.concatenate([[params["tether_length_nominal"]], length[:-1]])
    step = length - prev
    assert np.all(step <= params["release_rate"] * dt + TOL)
    assert np.all(step >= -params["recovery_rate"] * dt - TOL)
    assert np.all(length <= params["tether_length_max"] + TOL)
    assert np.all(length >= params["tether_length_nominal"] - TOL)
    # Margins, recomputed from the scenario's own motion.
    hrov = hrov_positions(
        t, scenario["hrov_position"], scenario["route"], scenario["hrov_speed"]
    )
    np.testing.assert_allclose(np.asarray(arrays["p_hrov"]), hrov, atol=1e-6)
    m_tet = length - np.linalg.norm(hrov - p, axis=1)
    d_bd = np.full(k, np.inf)
    for ob in scenario["obstacles"]:
        psi = np.deg2rad(ob["heading_deg"])
        vel = ob["speed"] * np.array([np.cos(psi), np.sin(psi)])
        centre = np.asarray(ob["position"], float)[:2] + t[:, None] * vel
        a, b = ref.obstacle_semi_axes(ob["length"], ob["beam"])
        body = ref.to_body(p[:, :2] - centre, np.full(k, psi))
        sd = ref.ellipse_signed_distance_dense(body, np.full(k, a), np.full(k, b))
        r = ref.disc_radius_literal(
            p,
            hrov,
            prev,
            np.full((k, 1), ob["draft"]),
            np.full(k, params["sampling_margin"]),
            np.full(k, params["usv_safety_radius"]),
            params["depth_layers"],
            params["boundary_samples"],
        )[:, 0]
        d_bd = np.minimum(d_bd, sd - r)
    assert np.min(d_bd) > 0, f"d_bd,min = {np.min(d_bd)}"
    assert np.min(m_tet) > 0, f"m_tet,min = {np.min(m_tet)}"
    np.testing.assert_allclose(np.min(m_tet), np.min(arrays["m_tet"]), atol=1e-6)
    return float(np.min(d_bd)), float(np.min(m_tet))
