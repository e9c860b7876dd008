"""Text of a ``ttavo bench --profile`` record (:func:`format_profile`)."""

from __future__ import annotations

from typing import Any

from ttavo_jax.studies.bench.profile import NAME_WIDTH, PROFILE_ROUNDS
from ttavo_jax.studies.bench.roofline import FLOP_CATEGORIES
from ttavo_jax.studies.bench.throughput import fmt_load, machine_line


def _operation_lines(record: dict[str, Any]) -> list[str]:
    w = NAME_WIDTH
    lines = [
        f"{'part':<{w}}"
        + "".join(f"{k[:7]:>9}" for k in FLOP_CATEGORIES)
        + f"{'XLA':>9}{'bound ns':>10}{'best ns':>9}",
    ]
    for name, c in record["flops_per_call"].items():
        xla = c.get("xla_flops")
        lines.append(
            f"{name:<{w}}"
            + "".join(f"{c[k]:>9.0f}" for k in FLOP_CATEGORIES)
            + (f"{xla:>9.0f}" if xla is not None else f"{'n/a':>9}")
            + f"{c['bound_ns_1core']:>10.0f}{c['best_ns']:>9.0f}"
        )
    ps = record["flops_per_step"]
    lines.append(
        f"{'per scenario-step':<{w}}"
        + "".join(f"{ps[k]:>9.0f}" for k in FLOP_CATEGORIES)
    )
    calls = record["calls_per_step"]
    lines.append(
        "  (the cheap parts once; calls per scenario-step, whole rounds: "
        + ", ".join(
            f"{name.split('/')[1].split(' (')[0]} × {n:.3f}"
            for name, n in calls.items()
        )
        + ")"
    )
    return lines


def _header(record: dict[str, Any]) -> list[str]:
    prov = record["provenance"]
    screen = "" if record["vo_screen"] else " (VO screen off: all pairs exact)"
    return [
        f"ttavo bench --profile — one simulator step at batch {record['batch']} "
        f"({record['dtype']}, capacity {record['capacity']}, grid fraction "
        f"{record['grid_fraction']:.2f}: {record['rounds']} compaction rounds)",
        f"pairs (needing scenario, in-risk obstacle) {record['pairs_per_step']:.3f} "
        f"per scenario-step ({record['pair_rounds']} rounds of {record['capacity']}); "
        f"with an undecided candidate {record['undecided_pairs_per_step']:.3f} "
        f"({record['fallback_rounds']} rounds of {record['fallback_slots']}){screen}",
        f"device {prov['device']}, {record['cpu_count']} CPUs, JAX "
        f"{prov['jax']}, XLA_FLAGS={prov['xla_flags'] or '(none)'!r}, load "
        f"average {fmt_load(record['load_average'])}; a trivial jitted call costs "
        f"{record['dispatch_overhead_us']:.0f} µs",
        machine_line(record),
    ]


def format_profile(record: dict[str, Any]) -> str:
    """Human-readable profile and roofline of a :func:`run_profile` record."""
    w = NAME_WIDTH
    lines = [
        *_header(record),
        "",
        f"{'part':<{w}}{'µs/step':>10}{'best µs':>10}{'ns/scenario':>13}{'CPU':>6}",
    ]
    for r in record["parts"]:
        lines.append(
            f"{r['part']:<{w}}{r['us_per_step']:>10.0f}{r['best_us_per_step']:>10.0f}"
            f"{r['ns_per_scenario']:>13.0f}{r['cpu_per_wall']:>6.2f}"
        )
    roof = record["roofline"]
    lines += [
        "(each part jitted and vmapped on its own; median of the medians and best of "
        f"{PROFILE_ROUNDS} interleaved rounds of ≥ 5 calls; each 'evade/…' part is "
        "one round of the engine: window and selection over `capacity` needing "
        "scenarios, the pair VO screen over `capacity` pairs, the exact pair VO over "
        f"{record['fallback_slots']} undecided pairs — the compacted evade runs them "
        "in rounds and gathers/scatters around them)",
        "",
        "operations per call, one scenario or one pair (jaxpr count, loops multiplied "
        "out; XLA's cost analysis counts loop bodies once); compute bound on one core "
        "vs the best measured time per call:",
        *_operation_lines(record),
        "",
        f"roofline: {roof['cores']} cores × {roof['ghz']:.2f} GHz; results/cycle/core "
        + ", ".join(f"{k} {v:.2f}" for k, v in roof["lanes_per_cycle"].items()),
        f"  compute bound {roof['bound_steps_per_s']:,.0f} scenario-steps/s; "
        f"measured whole step {roof['measured_steps_per_s']:,.0f} (median), "
        f"{roof['best_steps_per_s']:,.0f} (best) = "
        f"{100 * roof['best_steps_per_s'] / roof['bound_steps_per_s']:.0f}% of the "
        "bound",
    ]
    return "\n".join(lines)
