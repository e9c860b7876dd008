"""What a tuning run produced (:class:`TuneResult`): the engine makes it, the
evaluation table and the output files read it, and none imports another for the type."""

from __future__ import annotations

import dataclasses
from typing import Any

from ttavo_jax.config.tune import TuneConfig


@dataclasses.dataclass
class TuneResult:
    """What a tuning run produced."""

    config: TuneConfig
    log: list[dict[str, Any]]
    start: dict[str, float]  # tuned keys at the start
    tuned: dict[str, float]  # tuned keys, chosen iterate (rounded as written)
    chosen_iteration: int
    evaluation: dict[str, Any]
    timing: dict[str, float]  # s
    provenance: dict[str, Any] = dataclasses.field(default_factory=dict)
