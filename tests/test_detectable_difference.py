"""benchmarks/detectable_difference.py: the smallest difference a U test on so many seeds detects."""

import importlib.util
import math
from pathlib import Path

import pytest
from scipy.stats import norm

_SCRIPT = Path(__file__).parents[1] / "benchmarks" / "detectable_difference.py"
_spec = importlib.util.spec_from_file_location("detectable_difference", _SCRIPT)
detectable = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(detectable)


def test_many_seeds_match_the_normal_theory_of_the_u_test():
    """At n = 30 a side the U test's power is the t test's at 3/pi of the samples (its asymptotic
    relative efficiency): d = (z_0.975 + z_0.8) sd sqrt(2 / n) / sqrt(3 / pi)."""
    n = 30
    theory = (norm.ppf(0.975) + norm.ppf(0.8)) * math.sqrt(2 / n) / math.sqrt(3 / math.pi)
    assert detectable.detectable_difference(1.0, n, 1.0, n, draws=4000) == pytest.approx(theory, rel=0.06)


def test_the_difference_scales_with_the_spread_and_shrinks_with_seeds():
    five = detectable.detectable_difference(1.0, 5, 1.0, 5, draws=4000)
    assert detectable.detectable_difference(2.0, 5, 2.0, 5, draws=4000) == pytest.approx(2 * five, abs=0.03)
    assert detectable.detectable_difference(1.0, 10, 1.0, 10, draws=4000) < five


def test_too_few_seeds_can_detect_nothing():
    # two seeds against two: the smallest two-sided U p is 1/3
    assert detectable.detectable_difference(1.0, 2, 1.0, 2, draws=500) == math.inf
