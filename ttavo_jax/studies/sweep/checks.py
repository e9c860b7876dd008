"""The sweep report's section on the simulator's checks (docs/planners.md).

Runs whose planner gave a non-finite command (invalid, never safe) or whose commands
the simulator clipped; the section is empty when there are none.
"""

from __future__ import annotations

from typing import Any

import numpy as np


def checks_section(c: Any) -> list[str]:
    """Runs whose planner gave a non-finite command (invalid) or broke a limit
    (clipped by the simulator; docs/planners.md). Empty when there are none."""
    checks = c.inputs.checks or {}
    errors = np.asarray(checks.get("planner_error", -1))
    limits = np.asarray(checks.get("limit_violations", 0))
    if not (np.any(errors >= 0) or np.any(limits > 0)):
        return []
    shape = c.inputs.safe.shape
    errors, limits = np.broadcast_to(errors, shape), np.broadcast_to(limits, shape)
    lines = ["## Planner errors and limit violations", ""]
    lines += [
        "The simulator enforces every command (docs/planners.md): a non-finite "
        "command stops the USV and makes the run invalid (never safe); a speed or "
        "tether command outside the limits is clipped and counted.",
        "",
        "| point | invalid runs (first bad step) | runs with clipped commands "
        "| clipped steps |",
        "|---|---|---|---|",
    ]
    for j, label in enumerate(c.inputs.labels):
        bad = np.flatnonzero(errors[j] >= 0)
        listed = ", ".join(f"{s} (step {errors[j, s]})" for s in bad[:10])
        more = f" … {bad.size - 10} more" if bad.size > 10 else ""
        lines.append(
            f"| `{label}` | {bad.size}{': ' + listed + more if bad.size else ''} "
            f"| {int(np.sum(limits[j] > 0))} | {int(np.sum(limits[j]))} |"
        )
    return lines + [""]
