"""The NumPy TTA-VO baseline as a host planner: ``--planner`` + this module's object.

:data:`NUMPY_TTA_VO` is the NumPy baseline's TTA-VO step
(``numpy_baseline.np_tta_vo_step``: the ``tta-vo`` variant, float64, a Python loop
over the batch) behind the host adapter (``planners.host.host_planner``). Reference it
as ``ttavo_jax.studies.bench.numpy_planner:NUMPY_TTA_VO``. It exists to prove the
adapter (it gives the built-in ``tta-vo``'s results, tests/planners/test_host.py) and
to time it (``ttavo bench --planner``).

It lives beside the baseline, not in ``planners/``: it is the benchmark's one NumPy
copy of the method put through the adapter, and ``planners/`` does not import
``studies/``. Its state is TTA-VO's memory (L_tet^{t−Δt}, ψ_cmd^{t−Δt}, e_UH). It sees
only the observation, so any obstacle noise and USV model work; of the static
options it takes the grid sizes and the VO accuracy and refuses the extensions.
"""

from __future__ import annotations

import dataclasses
import functools
from types import SimpleNamespace

import jax
import numpy as np

from ttavo_jax.core.types import PARAM_KEYS, Config
from ttavo_jax.planners.api import Planner
from ttavo_jax.planners.host import host_planner
from ttavo_jax.planners.tta_vo import READS
from ttavo_jax.planners.tta_vo.planner import window_size
from ttavo_jax.studies.bench.numpy_baseline import np_tta_vo_step, planning_view

NAME = "numpy-tta-vo"
REFERENCE = "ttavo_jax.studies.bench.numpy_planner:NUMPY_TTA_VO"
# TTA-VO's memory, in the run's float dtype (None).
STATE = {
    "tether_length": ((), None),  # m, L_tet^{t−Δt}
    "heading_cmd": ((), None),  # rad, ψ_cmd^{t−Δt}
    "separation_dir": ((2,), None),  # last valid e_UH
}
# Static options of docs/method.md §3 the NumPy step does not implement.
EXTENSIONS = (
    "heading_side",
    "envelope_mode",
    "risk_screening",
    "emergency",
    "tether_constraint",
    "recovery_guard",
)


def host_init(params: dict, obs) -> dict[str, np.ndarray]:
    """``PlannerMemory.initial`` over the batch: L0, route heading, −route dir."""
    route = np.asarray(obs.route_direction)
    return {
        "tether_length": np.asarray(params["tether_length_nominal"]),
        "heading_cmd": np.arctan2(route[:, 1], route[:, 0]),
        "separation_dir": -route,
    }


def host_step(config: Config, params: dict, obs, state: dict, dt: np.ndarray):
    """One TTA-VO step for each of the B scenarios (NumPy, float64 inside).

    Returns:
        (speed (B,) m/s, heading (B,) rad, tether length (B,) m, next state).
    """
    f64 = functools.partial(np.asarray, dtype=np.float64)
    limits = SimpleNamespace(
        heading_resolution_deg=params["heading_resolution_deg"],
        heading_step_max=params["heading_step_max"],
    )
    config = config.replace(window_headings=window_size(limits))
    usv_p, usv_v = f64(obs.usv_position), f64(obs.usv_velocity)
    hrov_p, hrov_v = f64(obs.hrov_position), f64(obs.hrov_velocity)
    route_dir, obs_xy = f64(obs.route_direction), f64(obs.obstacles.position)[..., :2]
    batch = dt.shape[0]
    speed, heading, length = np.empty(batch), np.empty(batch), np.empty(batch)
    separation = f64(state["separation_dir"]).copy()
    with np.errstate(divide="ignore", invalid="ignore"):
        for i in range(batch):
            p = {k: float(params[k][i]) for k in PARAM_KEYS}
            slots = jax.tree.map(lambda x, i=i: np.asarray(x)[i], obs.obstacles)
            view = planning_view(config, p, dt[i], slots)
            memory = (
                float(state["tether_length"][i]),
                float(state["heading_cmd"][i]),
                separation[i],
            )
            pre, _, _, speed[i], heading[i] = np_tta_vo_step(
                view, config, usv_p[i], usv_v[i], hrov_p[i], hrov_v[i],
                route_dir[i], obs_xy[i], memory,
            )  # fmt: skip
            length[i] = pre.tether_length
            separation[i] = pre.e_uh
    new_state = {
        "tether_length": length,
        "heading_cmd": heading,
        "separation_dir": separation,
    }
    return speed, heading, length, new_state


def configure(config: Config) -> Planner:
    """The host planner for the static ``config``'s grid sizes and VO accuracy.

    Raises:
        ValueError: an extension of docs/method.md §3 is set.
    """
    default = Config()
    changed = [k for k in EXTENSIONS if getattr(config, k) != getattr(default, k)]
    if changed:
        raise ValueError(
            f"the NumPy TTA-VO implements the paper's method only, not {changed}"
        )
    # the heading window is sized per call from the parameters (host_step)
    return _configured(config.replace(planner="tta-vo", window_headings=None))


@functools.lru_cache(maxsize=64)
def _configured(config: Config) -> Planner:
    """Cached: equal configs give the same planner (``Planner.configure``)."""
    planner = host_planner(
        NAME,
        functools.partial(host_step, config),
        state=STATE,
        init=host_init,
        description="TTA-VO in NumPy through the host adapter (studies/bench)",
    )
    return dataclasses.replace(planner, reads=READS)


NUMPY_TTA_VO = dataclasses.replace(configure(Config()), configure=configure)
