"""A scenario named on the command line: ``builtin:NAME``, a scenario file, or a
maritime-schema traffic situation ``.json``.

Above both readers (:mod:`ttavo_jax.config.scenario` and
:mod:`ttavo_jax.config.maritime`, which uses the scenario parser), so neither imports
the other back.
"""

from __future__ import annotations

import os

from ttavo_jax.config.scenario import BUILTIN_PREFIX, load_builtin, load_scenario
from ttavo_jax.sim.spec import DEFAULT_MAX_OBSTACLES, ScenarioSpec


def load_scenario_arg(
    name: str | os.PathLike, max_obstacles: int = DEFAULT_MAX_OBSTACLES
) -> ScenarioSpec:
    """A scenario named on the command line: ``builtin:NAME``, a scenario file, or
    a maritime-schema traffic situation ``.json`` (:mod:`ttavo_jax.config.maritime`)."""
    text = str(name)
    if text.startswith(BUILTIN_PREFIX):
        return load_builtin(text[len(BUILTIN_PREFIX) :], max_obstacles)
    if text.lower().endswith(".json"):
        from ttavo_jax.config.maritime import load_situation

        return load_situation(name, max_obstacles)
    return load_scenario(name, max_obstacles)
