"""Wilson intervals and the exact McNemar test (studies/sweep/statistics.py), now
from ``scipy.stats``, against the values the hand-written formulas gave before."""

import math

import pytest

from ttavo_jax.studies.sweep.statistics import mcnemar_exact, wilson_interval

# wilson_interval(k, n) and mcnemar_exact(b, c) of the hand-written versions
# (closed-form Wilson score interval; 2·Σ_{i≤min(b,c)} C(b+c, i) / 2^(b+c)), repr'd.
WILSON = {
    (0, 8): (0.0, 0.32440756488388023),
    (2, 8): (0.071479212752109, 0.5907245696898311),
    (8, 8): (0.6755924351161198, 1.0),
    (0, 6): (0.0, 0.39033428790216534),
    (1, 6): (0.03005336974830658, 0.5635028221864702),
    (2, 6): (0.09677141110578041, 0.700006684861608),
    (5, 6): (0.43649717781352987, 0.9699466302516935),
    (6, 6): (0.6096657120978346, 1.0),
    (3, 24): (0.04344334080123444, 0.31003881270500067),
    (57, 100): (0.47215389549212305, 0.6626670147588988),
    (0, 1): (0.0, 0.7934506856227626),
    (1, 1): (0.20654931437723745, 1.0),
    (481, 500): (0.9414152274693561, 0.9755398819441696),
    (1234, 2000): (0.5954902722303788, 0.6380611387058079),
}
MCNEMAR = {
    (0, 1): 1.0,
    (1, 0): 1.0,
    (3, 7): 0.34375,
    (0, 9): 0.00390625,
    (10, 10): 1.0,
    (25, 40): 0.08168153394154005,
    (1, 30): 2.9802322387695312e-08,
    (0, 0): 1.0,
    (60, 45): 0.17156469715424208,
}


@pytest.mark.parametrize(("k", "n"), sorted(WILSON))
def test_wilson_matches_the_hand_written_values(k, n):
    lo, hi = wilson_interval(k, n)
    old_lo, old_hi = WILSON[k, n]
    # The same formula in another order: equal to the last bit or two.
    assert lo == pytest.approx(old_lo, abs=4e-16)
    assert hi == pytest.approx(old_hi, abs=4e-16)
    if k == 0:
        assert lo == 0.0  # exact bounds at 0 and n, as before
    if k == n:
        assert hi == 1.0


def test_wilson_is_bit_identical_at_the_smoke_sweeps_size():
    """The smoke sweep's 8 encounters per point: summary.json's CIs keep their bytes."""
    for k, n in WILSON:
        if n == 8:
            assert wilson_interval(k, n) == WILSON[k, n]


def test_wilson_without_trials_is_nan():
    assert all(math.isnan(x) for x in wilson_interval(0, 0))


@pytest.mark.parametrize(("b", "c"), sorted(MCNEMAR))
def test_mcnemar_matches_the_hand_written_values(b, c):
    assert mcnemar_exact(b, c) == pytest.approx(MCNEMAR[b, c], rel=1e-13)
    assert mcnemar_exact(b, c) == mcnemar_exact(c, b)  # two-sided
