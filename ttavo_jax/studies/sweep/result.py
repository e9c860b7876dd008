"""What a sweep produced (:class:`SweepResult`): the engine makes it, the table and
the output writers read it, and none of them imports another for the type."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from ttavo_jax.config.sweep import Sweep


@dataclasses.dataclass
class SweepResult:
    """Per-run metrics, (P, S) each, the generated scenarios and the session record.

    Attributes:
        sweep: the sweep that was run.
        metrics: metric name → (n_points, n_scenarios) array.
        scenarios, info: host pytrees (Scenario, EncounterInfo) with a leading S axis.
        timing: this session's ``timing.json`` record (provenance included).
    """

    sweep: Sweep
    metrics: dict[str, np.ndarray]
    scenarios: Any
    info: Any
    timing: dict[str, Any]
