"""Scenario files written to disk (docs/files.md): the text of
:func:`~ttavo_jax.config.scenario_text.dumps_scenario`, written atomically."""

from __future__ import annotations

import os

from ttavo_jax.config.scenario_text import dumps_scenario
from ttavo_jax.io.atomic import atomic_write
from ttavo_jax.sim.spec import ScenarioSpec


def write_scenario(spec: ScenarioSpec, path: str | os.PathLike) -> None:
    """Write the scenario as a TOML file (atomically)."""
    atomic_write(path, dumps_scenario(spec))
