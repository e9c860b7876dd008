"""The planner interface: ``init`` + ``step`` over one scenario (docs/planners.md).

A :class:`Planner` is a pair of pure JAX functions and a declaration of its own
parameters, like optax's ``GradientTransformation`` or waymax's actors:

* ``init(params, obs) -> state`` at t = 0;
* ``step(params, obs, state, dt) -> (Command, state)`` at every step.

``params`` is the traced :class:`~ttavo_jax.core.types.Params`: the vehicle and tether
limits every planner may read (``speed_max``, ``tether_length_max``, ``release_rate``,
…), the built-ins' parameters, and a plug-in's own parameters in ``params.planner``
(a dict, by the names of its :class:`ParamSpec` declarations). ``obs`` is the
:class:`~ttavo_jax.core.types.Observation`; ``dt`` is () s. The simulator owns the
vehicle model, the limits and the metrics, and trusts no command.

Three optional parts: ``batch_step`` (the same step over a leading batch axis B, for
planners that can share work across scenarios: TTA-VO's compacting engine is one),
``configure`` (a planner with static options, such as the built-ins' grid sizes,
receives the static :class:`~ttavo_jax.core.types.Config` once, before tracing) and
``relaxation`` (a differentiable stand-in that ``ttavo tune`` differentiates when the
planner itself is not ``differentiable``).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import Any

from ttavo_jax.core.types import Command

__all__ = ["Command", "ParamSpec", "Planner"]


@dataclasses.dataclass(frozen=True)
class ParamSpec:
    """One declared planner parameter.

    Attributes:
        name: its key in files (``[planner_params]``), ``--set`` and grids; must not
            be one of the §4 parameter names.
        default: value when nothing sets it.
        lower, upper: inclusive bounds (±inf: none).
        unit: e.g. ``"m"``, ``"1/s"``, ``"-"``.
        doc: one line of text, shown by ``ttavo planners``.
    """

    name: str
    default: float
    lower: float = -math.inf
    upper: float = math.inf
    unit: str = "-"
    doc: str = ""

    def __post_init__(self) -> None:
        if not self.name.isidentifier():
            raise ValueError(f"parameter name {self.name!r} is not an identifier")
        if not self.lower <= self.default <= self.upper:
            raise ValueError(
                f"parameter {self.name!r}: default {self.default!r} outside "
                f"[{self.lower!r}, {self.upper!r}]"
            )


@dataclasses.dataclass(frozen=True)
class Planner:
    """A planner: ``init`` and ``step`` for one scenario (module docstring).

    Attributes:
        name: shown in reports and ``ttavo planners``.
        init: ``(params, obs) -> state``; the state is any pytree of arrays.
        step: ``(params, obs, state, dt) -> (Command, state)``, pure JAX.
        params: the planner's own parameters (:class:`ParamSpec`), read as
            ``params.planner[name]``.
        batch_step: optional ``(params, obs, state, dt, capacity) -> (Command,
            state)`` over a leading batch axis B on every leaf, with the same result
            per scenario as ``step``; ``capacity`` (static int) is the simulator's
            hint of slots per compaction round.
        configure: optional ``(config) -> Planner``, called with the static Config
            before tracing; equal configs must give equal planners (cache it).
        differentiable: ``step`` has useful gradients with respect to ``params``
            (``ttavo tune`` differentiates it through ``core.soft_rollout``).
        relaxation: optional differentiable stand-in (``differentiable=True``) that
            ``ttavo tune`` differentiates in place of a planner whose own step has no
            useful gradient; the tuned values are then judged with this planner
            (TTA-VO's soft relaxation is one, ``planners/tta_vo/relaxation.py``).
        description: one line, shown by ``ttavo planners``.
        reads: the §4 parameters (fields of ``Params``) the planner reads, listed by
            ``ttavo planners``; the limits are always available.
    """

    name: str
    init: Callable[..., Any]
    step: Callable[..., tuple[Command, Any]]
    params: tuple[ParamSpec, ...] = ()
    batch_step: Callable[..., tuple[Command, Any]] | None = None
    configure: Callable[[Any], Planner] | None = None
    differentiable: bool = False
    description: str = ""
    reads: tuple[str, ...] = ()
    relaxation: Planner | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "params", tuple(self.params))
        names = [p.name for p in self.params]
        if len(set(names)) != len(names):
            raise ValueError(f"planner {self.name!r} declares a parameter twice")

    def defaults(self) -> dict[str, float]:
        """The declared parameters' default values, by name."""
        return {p.name: p.default for p in self.params}
