"""Per-step and per-run safety metrics (docs/method.md §6).

Per step: d_bd[k, i] = sd(p_USV,xy, D_obs,i) − r_tether[k, i] (the tether-aware radius
from the state at k and L_prev, for every variant), m_tet[k] = L_tet[k] − d_UH[k], the
hull clearance sd − r_hull, and the tracking distance d_xy. Per run the minima, maxima
and counts are accumulated in the scan carry (:class:`RunMetrics`), so a sweep does not
have to store trajectories.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from ttavo_jax.core.geometry import obstacle_signed_distance
from ttavo_jax.core.types import MODE_EMERGENCY, Obstacles

METRIC_ITERATIONS = (
    30  # Newton steps: exact to float round-off (tests/core/test_geometry.py)
)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class StepMetrics:
    """Metrics of one step.

    Attributes:
        d_bd: (N,) m, boundary distance tether domain ↔ obstacle domain (+inf inactive).
        hull: (N,) m, signed distance USV ↔ D_obs minus r_hull (+inf inactive).
        m_tet: () m, tether-length margin L_tet − d_UH.
        d_xy: () m, horizontal USV–HROV distance.
    """

    d_bd: jax.Array
    hull: jax.Array
    m_tet: jax.Array
    d_xy: jax.Array


def step_metrics(
    usv_xy: jax.Array,
    obstacles: Obstacles,
    r_tether: jax.Array,
    hull_radius: jax.Array,
    tether_length: jax.Array,
    distance_3d: jax.Array,
    d_xy: jax.Array,
    iterations: int = METRIC_ITERATIONS,
) -> StepMetrics:
    """Metrics at step k from the true state (docs/method.md §6).

    ``iterations`` (static) is the signed distance's Newton count; only the
    avoidability search lowers it, to rank maneuvers cheaply (never to score a run).
    """
    sd = obstacle_signed_distance(
        usv_xy,
        obstacles.position[:, :2],
        obstacles.heading,
        obstacles.length,
        obstacles.beam,
        iterations,
    )
    inf = jnp.asarray(jnp.inf, sd.dtype)
    d_bd = jnp.where(obstacles.active, sd - r_tether, inf)
    hull = jnp.where(obstacles.active, sd - hull_radius, inf)
    return StepMetrics(d_bd, hull, tether_length - distance_3d, d_xy)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class RunMetrics:
    """Per-run metrics (docs/method.md §6), accumulated over the steps.

    Attributes:
        d_bd_min: (N,) m per obstacle slot (+inf for inactive slots).
        m_tet_min: () m.
        tether_length_max: () m, largest L_tet reached.
        release_time: () s, time with the release rule firing.
        emergency_steps: () int32.
        hull_clearance_min: () m, min over obstacles of sd − r_hull.
        tracking_error_mean, tracking_error_max: () m, of d_xy.
        steps: () int32.
        window_overflow_steps: () int32, steps whose heading window was too small
            (always 0 when the window is sized by ``planner.window_size``; checked).
        limit_violations: () int32, steps whose command broke a speed or tether
            limit and was clipped by the simulator (docs/planners.md).
        planner_error_step: () int32, the first step whose command was not finite
            (−1: none; the run is then invalid, docs/planners.md).
    """

    d_bd_min: jax.Array
    m_tet_min: jax.Array
    tether_length_max: jax.Array
    release_time: jax.Array
    emergency_steps: jax.Array
    hull_clearance_min: jax.Array
    tracking_error_mean: jax.Array
    tracking_error_max: jax.Array
    steps: jax.Array
    window_overflow_steps: jax.Array
    limit_violations: jax.Array
    planner_error_step: jax.Array

    @property
    def d_bd_min_all(self) -> jax.Array:
        """() m, min over obstacles of d_bd,min."""
        return jnp.min(self.d_bd_min, axis=-1)

    @property
    def safe(self) -> jax.Array:
        """() bool, d_bd,min > 0 and m_tet,min > 0 (docs/method.md §6), and the
        planner's commands were finite throughout (docs/planners.md)."""
        return (self.d_bd_min_all > 0) & (self.m_tet_min > 0) & self.valid

    @property
    def valid(self) -> jax.Array:
        """() bool, no non-finite command (``planner_error_step`` < 0)."""
        return self.planner_error_step < 0

    @classmethod
    def empty(cls, n_obstacles: int, dtype) -> RunMetrics:
        inf = jnp.asarray(jnp.inf, dtype)
        zero = jnp.zeros((), dtype)
        return cls(
            d_bd_min=jnp.full(n_obstacles, jnp.inf, dtype),
            m_tet_min=inf,
            tether_length_max=-inf,
            release_time=zero,
            emergency_steps=jnp.zeros((), jnp.int32),
            hull_clearance_min=inf,
            tracking_error_mean=zero,
            tracking_error_max=-inf,
            steps=jnp.zeros((), jnp.int32),
            window_overflow_steps=jnp.zeros((), jnp.int32),
            limit_violations=jnp.zeros((), jnp.int32),
            planner_error_step=jnp.full((), -1, jnp.int32),
        )

    def update(
        self,
        m: StepMetrics,
        tether_length: jax.Array,
        release: jax.Array,
        mode: jax.Array,
        dt: jax.Array,
        window_overflow: jax.Array | bool = False,
        violation: jax.Array | bool = False,
        invalid: jax.Array | bool = False,
        k: jax.Array | int = 0,
    ) -> RunMetrics:
        """Fold one step in (the mean is kept as a running sum until finalised).

        ``violation``: the command was clipped; ``invalid``: it was not finite at
        step ``k``.
        """
        first_error = jnp.where(
            (self.planner_error_step < 0) & jnp.asarray(invalid),
            jnp.asarray(k, jnp.int32),
            self.planner_error_step,
        )
        return RunMetrics(
            d_bd_min=jnp.minimum(self.d_bd_min, m.d_bd),
            m_tet_min=jnp.minimum(self.m_tet_min, m.m_tet),
            tether_length_max=jnp.maximum(self.tether_length_max, tether_length),
            release_time=self.release_time + jnp.where(release, dt, 0.0),
            emergency_steps=self.emergency_steps
            + (mode == MODE_EMERGENCY).astype(jnp.int32),
            hull_clearance_min=jnp.minimum(self.hull_clearance_min, jnp.min(m.hull)),
            tracking_error_mean=self.tracking_error_mean + m.d_xy,
            tracking_error_max=jnp.maximum(self.tracking_error_max, m.d_xy),
            steps=self.steps + 1,
            window_overflow_steps=self.window_overflow_steps
            + jnp.asarray(window_overflow).astype(jnp.int32),
            limit_violations=self.limit_violations
            + jnp.asarray(violation).astype(jnp.int32),
            planner_error_step=first_error,
        )

    def finalize(self) -> RunMetrics:
        """Turn the running sum of d_xy into a mean."""
        steps = jnp.maximum(self.steps, 1).astype(self.tracking_error_mean.dtype)
        return dataclasses.replace(
            self, tracking_error_mean=self.tracking_error_mean / steps
        )


def run_metrics_dict(m: RunMetrics) -> dict[str, jax.Array]:
    """Flat mapping of the per-run metrics (arrays with any leading batch axes)."""
    out = {
        "safe": m.safe,
        "d_bd_min": m.d_bd_min_all,
        "m_tet_min": m.m_tet_min,
        "tether_length_max": m.tether_length_max,
        "release_time": m.release_time,
        "emergency_steps": m.emergency_steps,
        "hull_clearance_min": m.hull_clearance_min,
        "tracking_error_mean": m.tracking_error_mean,
        "tracking_error_max": m.tracking_error_max,
        "limit_violations": m.limit_violations,
        "planner_error_step": m.planner_error_step,
    }
    for i in range(m.d_bd_min.shape[-1]):
        out[f"d_bd_min_{i + 1}"] = m.d_bd_min[..., i]
    return out
