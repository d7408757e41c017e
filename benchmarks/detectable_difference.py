"""The smallest difference two groups' seeds could detect, beside the difference they show.

    python benchmarks/detectable_difference.py <run dirs ...> --pair TASK "LABEL A" "LABEL B" [--pair ...]
        [--power 0.8] [--level 0.05] [--draws 20000] [--seed 0]

Groups are the report's (oscar-report prints their labels, from the same dirs). For each pair and
each reading (the last score and the final window) it prints both groups' seed count, mean and
SD, the difference A - B, the two-sided Mann-Whitney U test's p (as the report computes it), and
the minimum detectable difference: the smallest shift d at which that test, at ``--level``, on
samples of these sizes rejects with probability ``--power``, when each group's seed scores are
normal with its observed SD (simulated from ``--draws`` seeded draws, the same draws at every d,
and bisected to 0.01 points). A true difference under that size goes undetected more often than
1 - power: not rejecting it is no finding either way.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from scipy.stats import mannwhitneyu

from oscar_torchrl.report.runs import collect_jobs, group_jobs
from oscar_torchrl.report.statistics import seed_pair_test

READINGS = ("last_score", "final_window")


def rejection_rate(x_noise: np.ndarray, y_noise: np.ndarray, shift: float, level: float) -> float:
    """The share of draws (rows) in which the two-sided U test rejects at ``level``, with ``shift``
    added to the first sample."""
    p = mannwhitneyu(x_noise + shift, y_noise, alternative="two-sided", axis=1).pvalue
    return float(np.mean(p < level))


def detectable_difference(
    sd_a: float, n_a: int, sd_b: float, n_b: int, *, power=0.8, level=0.05, draws=20_000, seed=0
) -> float:
    """The smallest shift the U test detects with ``power`` (inf where no shift can: too few seeds
    for a p below ``level``)."""
    rng = np.random.default_rng(seed)
    x_noise = sd_a * rng.standard_normal((draws, n_a))
    y_noise = sd_b * rng.standard_normal((draws, n_b))
    scale = max(sd_a, sd_b, 1e-12)
    high = 2.0 * scale
    while rejection_rate(x_noise, y_noise, high, level) < power:
        high *= 2
        if high > 1e6 * scale:
            return float("inf")
    low = 0.0
    while high - low > 0.01:
        middle = (low + high) / 2
        low, high = (
            (middle, high) if rejection_rate(x_noise, y_noise, middle, level) < power else (low, middle)
        )
    return high


def compare(groups, task: str, label_a: str, label_b: str, **simulation) -> list[str]:
    """The lines of one pair: per reading, the groups' n, mean and SD, the difference, U's p and the
    minimum detectable difference."""
    picked = []
    for label in (label_a, label_b):
        jobs = [job for job in groups.get((task, label), []) if job.done]
        if len(jobs) < 2:
            known = ", ".join(repr(name) for t, name in groups if t == task) or "none"
            raise SystemExit(
                f"error: {label!r} on {task} has {len(jobs)} finished seeds, fewer than the 2 an SD needs "
                f"(the task's groups: {known})"
            )
        picked.append(jobs)
    lines = [f"{task}: {label_a}  against  {label_b}"]
    for reading in READINGS:
        a, b = ([getattr(job, reading) for job in jobs] for jobs in picked)
        sd_a, sd_b = np.std(a, ddof=1), np.std(b, ddof=1)
        _, p = seed_pair_test(a, b)
        smallest = detectable_difference(sd_a, len(a), sd_b, len(b), **simulation)
        lines.append(
            f"  {reading:<12}  A {len(a)} seeds {np.mean(a):6.2f} (SD {sd_a:4.2f})  B {len(b)} seeds "
            f"{np.mean(b):6.2f} (SD {sd_b:4.2f})  A - B {np.mean(a) - np.mean(b):+6.2f}  U p {p:.3f}  "
            f"detectable at {simulation['power']:.0%}: {smallest:.2f}"
        )
    return lines


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("dirs", type=Path, nargs="+")
    parser.add_argument("--pair", nargs=3, action="append", required=True, metavar=("TASK", "A", "B"))
    parser.add_argument("--power", type=float, default=0.8)
    parser.add_argument("--level", type=float, default=0.05)
    parser.add_argument("--draws", type=int, default=20_000)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    groups = group_jobs(collect_jobs(*args.dirs))
    simulation = {"power": args.power, "level": args.level, "draws": args.draws, "seed": args.seed}
    print(
        f"minimum detectable difference: two-sided Mann-Whitney U at {args.level:g}, power {args.power:.0%}, "
        f"normal seeds at each group's SD ({args.draws} draws)"
    )
    for task, label_a, label_b in args.pair:
        print("\n".join(compare(groups, task, label_a, label_b, **simulation)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
