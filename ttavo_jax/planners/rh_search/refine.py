"""Refinement of rh-search's best maneuvers (docs/rh_search.md, "Refine").

After the fixed candidate set is scored, a few rounds of a cross-entropy-like local
search perturb the best ``REFINE_ELITES`` maneuvers (by capped margin, then tracking
cost): the first target, a second-phase offset and the switch time. The first sample
of every elite stays one-phase (a finer grid of offsets near it); the others are
two-phase. Perturbations come from one fixed table of standard normal and uniform
draws (key 0, drawn at trace time), so a re-plan is a deterministic function of the
observation and the memory.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

REFINE_ELITES = 4  # maneuvers perturbed per round
REFINE_SAMPLES = 8  # perturbations per elite and round
REFINE_STEP_M = (8.0, 4.0)  # m, σ of the first-target perturbation per round
REFINE_SECOND_M = (12.0, 6.0)  # m, σ of the second-phase offset per round
REFINE_SWITCH_S = (12.0, 6.0)  # s, σ of the switch time per round
NEVER = 1e9  # s, no second phase (as rh_search.NEVER)


def rounds() -> int:
    return len(REFINE_STEP_M)


def design(dtype) -> tuple[jax.Array, jax.Array]:
    """Fixed draws: normals (R, E, S, 5) and uniforms (R, E, S) in (0.1, 0.9)."""
    shape = (rounds(), REFINE_ELITES, REFINE_SAMPLES)
    k1, k2 = jax.random.split(jax.random.key(0))
    normal = jax.random.normal(k1, shape + (5,), dtype)
    uniform = jax.random.uniform(k2, shape, dtype, 0.1, 0.9)
    return normal, uniform


def rank(margin: jax.Array, cost: jax.Array, cap: jax.Array) -> jax.Array:
    """(C,) larger is better: capped margin, then lower cost."""
    return jnp.minimum(margin, cap) - 1e-3 * cost


def perturb(
    pool,
    order: jax.Array,
    round_index: int,
    hrov_xy: jax.Array,
    horizon: jax.Array,
    draws: tuple[jax.Array, jax.Array],
):
    """New maneuvers (E·S,) around the pool's best E (``order`` (C,), larger better).

    ``pool`` is an ``rh_search.Maneuvers`` with leading axis C.
    """
    normal, uniform = draws[0][round_index], draws[1][round_index]
    _, elite = jax.lax.top_k(order, REFINE_ELITES)
    e = jax.tree.map(lambda x: x[elite][:, None], pool)  # (E, 1, ...)
    step, second, ds = (
        REFINE_STEP_M[round_index],
        REFINE_SECOND_M[round_index],
        REFINE_SWITCH_S[round_index],
    )
    wait = e.anchored > 0.5  # (E, 1)
    anchor = e.anchor + jnp.where(wait[..., None], step * normal[..., 0:2], 0.0)
    offset = e.offset + jnp.where(wait[..., None], 0.0, step * normal[..., 0:2])
    one_phase = e.switch >= horizon  # (E, 1)
    base2 = jnp.where(wait[..., None], anchor - hrov_xy, offset)
    base2 = jnp.where(one_phase[..., None], base2, e.offset2)
    offset2 = base2 + second * normal[..., 2:4]
    switch = jnp.where(
        one_phase, horizon * uniform, jnp.clip(e.switch + ds * normal[..., 4], 0.0)
    )
    single = jnp.arange(REFINE_SAMPLES) == 0  # (S,)
    switch = jnp.where(single, NEVER, switch)
    offset2 = jnp.where(single[:, None], offset, offset2)
    shape = (REFINE_ELITES, REFINE_SAMPLES)
    new = type(pool)(
        offset=offset,
        anchor=jnp.broadcast_to(anchor, shape + (2,)),
        anchored=jnp.broadcast_to(e.anchored, shape),
        offset2=offset2,
        switch=switch.astype(offset.dtype),
    )
    return jax.tree.map(lambda x: x.reshape((-1,) + x.shape[2:]), new)
