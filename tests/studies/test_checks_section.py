"""The report's section on the simulator's checks (studies/sweep/checks.py)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from ttavo_jax.studies.sweep.checks import checks_section


def _context(errors, limits):
    safe = np.zeros(np.shape(errors), bool)
    inputs = SimpleNamespace(
        safe=safe,
        labels=["tta-vo", "mine"],
        checks={"planner_error": np.asarray(errors), "limit_violations": limits},
    )
    return SimpleNamespace(inputs=inputs)


def test_no_section_without_errors_or_clipping():
    assert checks_section(_context([[-1, -1], [-1, -1]], np.zeros((2, 2), int))) == []


def test_invalid_and_clipped_runs_are_listed():
    lines = checks_section(_context([[-1, -1], [-1, 17]], np.asarray([[0, 0], [3, 0]])))
    text = "\n".join(lines)
    assert "## Planner errors and limit violations" in text
    assert "| `tta-vo` | 0 | 0 | 0 |" in text
    assert "| `mine` | 1: 1 (step 17) | 1 | 3 |" in text
