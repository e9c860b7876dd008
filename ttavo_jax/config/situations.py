"""Fixed encounter sets for sweeps: ``[sweep] situations`` (docs/encounter_sets.md).

A sweep normally draws its encounters from the generator; with
``situations = "builtin:imazu"`` it runs Imazu's 22 situations
(:mod:`ttavo_jax.config.imazu`) and with ``situations = "DIR/*.json"`` (or
``*.toml``) the files the glob matches, sorted by path, relative to the sweep file's
folder: maritime-schema traffic situations (:mod:`ttavo_jax.config.maritime`) and
scenario files. Each file's encounter (positions, vessels, route, speed, current,
noise) is kept; the sweep's ``duration`` and ``dt`` and each point's planner and
parameters replace the file's.
"""

from __future__ import annotations

import glob
import os
from pathlib import Path

from ttavo_jax.config import imazu
from ttavo_jax.config.kit import ConfigError
from ttavo_jax.config.scenario import load_scenario
from ttavo_jax.config.scenario_arg import load_scenario_arg
from ttavo_jax.sim.spec import ScenarioSpec

IMAZU = "builtin:imazu"


def load_situations(
    ctx: str, pattern: str, max_obstacles: int
) -> tuple[tuple[str, ScenarioSpec], ...]:
    """The named encounters of ``[sweep] situations`` (``ctx``: the sweep file).

    Returns:
        ``(name, spec)`` pairs in sweep order: ``imazu-01`` … for the built-in set,
        the file stem otherwise.

    Raises:
        ConfigError: no file matches, a file of another kind, or a bad file (its
            own message, naming that file).
    """
    if pattern == IMAZU:
        return tuple(
            (name, load_scenario_arg("builtin:" + name, max_obstacles))
            for name in imazu.names()
        )
    base = Path(ctx).parent if not ctx.startswith("<") else Path.cwd()
    full = pattern if os.path.isabs(pattern) else str(base / pattern)
    paths = sorted(glob.glob(full))
    if not paths:
        raise ConfigError(
            ctx, "sweep.situations", f"no file matches {pattern!r} (looked in {base})"
        )
    out = []
    for path in paths:
        if path.lower().endswith(".json"):
            from ttavo_jax.config.maritime import load_situation

            spec = load_situation(path, max_obstacles)
        elif path.lower().endswith(".toml"):
            spec = load_scenario(path, max_obstacles)
        else:
            raise ConfigError(
                ctx, "sweep.situations", f"{path}: not a .json or .toml file"
            )
        out.append((Path(path).stem, spec))
    return tuple(out)
