"""Operation counts of jaxprs and the compute bound they give (the roofline of
``ttavo bench --profile``, :mod:`ttavo_jax.studies.bench.profile`)."""

from __future__ import annotations

import warnings
from collections.abc import Callable

import jax
import numpy as np

FALLBACK_GHZ = 2.5  # the clock assumed where /proc/cpuinfo gives none

_ARITH = {
    "add", "sub", "mul", "max", "min", "neg", "abs", "sign", "floor", "ceil",
    "round", "select_n", "lt", "le", "gt", "ge", "eq", "ne", "and", "or", "not",
    "xor", "nextafter", "is_finite", "copysign", "square", "shift_left",
    "shift_right_logical", "shift_right_arithmetic", "add_any",
}  # fmt: skip
_DIV = {"div", "rem"}
_SQRT = {"sqrt", "rsqrt", "cbrt"}
_TRANSCENDENTAL = {
    "exp", "exp2", "log", "log1p", "expm1", "sin", "cos", "tan", "atan2", "atan",
    "asin", "acos", "tanh", "logistic", "erf", "erfc", "erf_inv", "sinh", "cosh",
    "pow",
}  # fmt: skip
_REDUCE = {
    "reduce_sum", "reduce_max", "reduce_min", "reduce_prod", "reduce_and",
    "reduce_or", "reduce_xor", "argmin", "argmax", "cumsum", "cummax", "cummin",
    "cumprod", "cumlogsumexp",
}  # fmt: skip
FLOP_CATEGORIES = ("arith", "div", "sqrt", "transcendental", "reduce", "threefry")

# Results per cycle and core for the roofline. XLA's CPU code uses 8-wide float32
# vectors by default (``--xla_cpu_prefer_vector_width=256``): add, mul, compare,
# select, min/max on 2 vector ports (2 × 8); vdivps ymm ≈ 8 lanes per 5 cycles,
# vsqrtps ymm per 6; sin/cos/atan2 ≈ 35 vector operations (XLA's polynomials);
# threefry ≈ 40 integer operations per block.
LANES_PER_CYCLE = {
    "arith": 16.0,
    "div": 8.0 / 5.0,
    "sqrt": 8.0 / 6.0,
    "transcendental": 16.0 / 35.0,
    "reduce": 16.0,
    "threefry": 16.0 / 40.0,
}


def _size(aval) -> int:
    return int(np.prod(getattr(aval, "shape", ()), dtype=np.int64))


def _eqn_ops(eqn) -> dict[str, float]:
    """Operations of one jaxpr equation (sub-jaxprs included)."""
    name = eqn.primitive.name
    out = sum(_size(v.aval) for v in eqn.outvars)
    if name in _ARITH:
        return {"arith": out}
    if name == "integer_pow":
        y = abs(int(eqn.params["y"]))
        return {"arith": out * max(1, y.bit_length() - 1 + bin(y).count("1") - 1)}
    if name == "clamp":
        return {"arith": 2 * out}
    for category, names in (
        ("div", _DIV),
        ("sqrt", _SQRT),
        ("transcendental", _TRANSCENDENTAL),
    ):
        if name in names:
            return {category: out}
    if name in _REDUCE:
        return {"reduce": sum(_size(v.aval) for v in eqn.invars)}
    if name in ("threefry2x32", "random_bits"):
        return {"threefry": out}
    if name == "dot_general":
        (lc, _), _ = eqn.params["dimension_numbers"]
        k = int(np.prod([eqn.invars[0].aval.shape[d] for d in lc], dtype=np.int64))
        return {"arith": 2 * out * k}
    if name == "scan":
        return _scaled(count_ops(eqn.params["jaxpr"]), eqn.params["length"])
    if name == "while":
        body = count_ops(eqn.params["body_jaxpr"])
        cond = count_ops(eqn.params["cond_jaxpr"])
        return _summed(body, cond, {"while_loops": 1.0})
    if name == "cond":
        branches = [count_ops(b) for b in eqn.params["branches"]]
        return max(branches, key=lambda c: sum(c[k] for k in FLOP_CATEGORIES))
    for key in ("jaxpr", "call_jaxpr", "fun_jaxpr"):
        sub = eqn.params.get(key)
        if sub is not None and hasattr(getattr(sub, "jaxpr", sub), "eqns"):
            return count_ops(sub)
    return {}  # data movement (gather, slice, concatenate, …) is free


def _scaled(counts: dict[str, float], times: float) -> dict[str, float]:
    return {k: times * v for k, v in counts.items()}


def _summed(*counts: dict[str, float]) -> dict[str, float]:
    total: dict[str, float] = {}
    for c in counts:
        for k, v in c.items():
            total[k] = total.get(k, 0.0) + v
    return total


def count_ops(jaxpr) -> dict[str, float]:
    """Elementwise operation counts of a (closed) jaxpr, loops multiplied out.

    Categories: ``arith`` (add, mul, compare, select, min/max, …; one per output
    element, x**n as its multiplications), ``div``, ``sqrt``, ``transcendental``
    (sin, cos, atan2, exp, log; one each), ``reduce`` (one per input element) and
    ``threefry`` (random-bit blocks). ``scan`` bodies count ``length`` times, ``cond``
    its most expensive branch; a ``while`` body (unknown trip count) counts once and
    is reported as ``while_loops``. Data movement (gather, slice, concatenate, …) is
    free.
    """
    counts = dict.fromkeys(FLOP_CATEGORIES, 0.0)
    counts["while_loops"] = 0.0
    jaxpr = getattr(jaxpr, "jaxpr", jaxpr)
    for eqn in jaxpr.eqns:
        for k, v in _eqn_ops(eqn).items():
            counts[k] += v
    return counts


def xla_flops(name: str, fn: Callable, *args) -> float | None:
    """XLA's cost-analysis flop count of ``fn(*args)``; None, with a warning, if XLA
    gives none (the count is a cross-check only)."""
    try:
        cost = jax.jit(fn).lower(*args).compile().cost_analysis()
    except Exception as err:  # noqa: BLE001 - any XLA failure: report, go on
        warnings.warn(
            f"XLA cost analysis of {name!r} failed ({type(err).__name__}: {err}); "
            "its XLA flop count is reported as n/a",
            RuntimeWarning,
            stacklevel=2,
        )
        return None
    if isinstance(cost, list | tuple):
        cost = cost[0] if cost else {}
    if not cost:
        warnings.warn(
            f"XLA gave no cost analysis for {name!r}; its XLA flop count is n/a",
            RuntimeWarning,
            stacklevel=2,
        )
        return None
    return float(cost.get("flops", float("nan")))


def cpu_ghz() -> float:
    """Nominal clock (GHz): /proc/cpuinfo ``cpu MHz`` (BogoMIPS/2 as a fallback).

    Where neither is readable, ``FALLBACK_GHZ`` with a warning.
    """
    try:
        with open("/proc/cpuinfo") as f:
            text = f.read()
    except OSError:
        text = ""
    for key, scale in (("cpu MHz", 1e-3), ("bogomips", 0.5e-3)):
        for line in text.splitlines():
            if line.lower().startswith(key.lower()):
                try:
                    return float(line.split(":")[1]) * scale
                except ValueError:
                    break
    warnings.warn(
        f"no CPU clock in /proc/cpuinfo; the roofline assumes {FALLBACK_GHZ} GHz",
        RuntimeWarning,
        stacklevel=2,
    )
    return FALLBACK_GHZ


def bound_s(counts: dict[str, float], ghz: float, n_cores: int = 1) -> float:
    """Compute-bound seconds of ``counts`` operations on ``n_cores``."""
    rate = ghz * 1e9 * n_cores
    return sum(counts[k] / (LANES_PER_CYCLE[k] * rate) for k in FLOP_CATEGORIES)
