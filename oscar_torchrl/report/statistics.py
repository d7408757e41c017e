"""The report's statistics, as rliable computes them (Agarwal et al., 2021), through scipy.stats.

- IQM: the 25% trimmed mean of all runs of all tasks (``scipy.stats.trim_mean``);
- stratified bootstrap: the runs of each task (and of each algorithm) are resampled with
  replacement within that task (``scipy.stats.bootstrap`` with one independent sample per
  task), 95% percentile intervals;
- P(X > Y): per task, the share of run pairs (x, y) with x > y (ties count half),
  averaged over the tasks both algorithms ran; per task beside it, the two-sided
  Mann-Whitney U test's p (``scipy.stats.mannwhitneyu``; exact where the runs are few
  and untied), whose U is that share times the number of pairs;
- the performance profile: at each score tau, the share of a task's runs that score above tau,
  averaged over the tasks, with a stratified-bootstrap band at each tau.

A group with fewer than 5 seeds gets the seeds' range as its interval, said as such: with 3
seeds the 95% percentile interval of the mean is that range anyway (each extreme has
probability 1/27 > 2.5%), and no claim rests on fewer than 5.
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy import stats

from oscar_torchrl.report.runs import REFERENCE_ALGO, Job, group_jobs

__all__ = [
    "Aggregate",
    "aggregate",
    "bootstrap_ci",
    "compared_scores",
    "compared_tasks",
    "iqm",
    "is_seed_range",
    "mean",
    "MIN_SEEDS",
    "performance_profile",
    "performance_profile_band",
    "probability_of_improvement",
    "seed_interval",
    "seed_pair_test",
]

CONFIDENCE = 0.95
DEFAULT_RESAMPLES = 10_000
MIN_SEEDS = 5  # below it, a group's interval is the range of its seeds


def iqm(scores, axis=-1):
    """The interquartile mean: the mean of the middle 50% of ``scores`` (a 25% trimmed mean)."""
    return stats.trim_mean(scores, 0.25, axis=axis)


def bootstrap_ci(samples: Sequence[Sequence[float]], statistic, *, resamples=DEFAULT_RESAMPLES, seed=0):
    """A 95% percentile-bootstrap interval of ``statistic(*samples, axis=-1)``.

    Each sample is resampled with replacement on its own: with one sample per
    task this is rliable's stratified bootstrap. A sample of one value resamples
    to itself and is held fixed; (nan, nan) when no sample has two values, where
    no interval can be drawn.
    """
    arrays = [np.asarray(s, dtype=np.float64) for s in samples]
    varying = [i for i, a in enumerate(arrays) if a.size >= 2]
    if not varying:
        return math.nan, math.nan
    if all(np.all(a == a[0]) for a in arrays):
        point = float(statistic(*arrays, axis=-1))
        return point, point

    def with_fixed(*resampled, axis=-1):
        batch = resampled[0].shape[:-1]
        full = [np.broadcast_to(a, (*batch, a.size)) for a in arrays]
        for i, values in zip(varying, resampled):
            full[i] = values
        return statistic(*full, axis=axis)

    result = stats.bootstrap(
        [arrays[i] for i in varying], with_fixed, n_resamples=resamples, confidence_level=CONFIDENCE,
        method="percentile", vectorized=True, paired=False, random_state=np.random.default_rng(seed),
    )  # fmt: skip
    return float(result.confidence_interval.low), float(result.confidence_interval.high)


def mean(*samples, axis=-1):
    """The mean of the first sample (a statistic for :func:`bootstrap_ci`)."""
    return np.mean(samples[0], axis=axis)


def is_seed_range(seeds: int) -> bool:
    """Whether :func:`seed_interval` of ``seeds`` values is their range (not a bootstrap interval)."""
    return 2 <= seeds < MIN_SEEDS


def seed_interval(values: Sequence[float], *, resamples=DEFAULT_RESAMPLES, seed=0) -> tuple[float, float]:
    """The interval of a group's mean over seeds: the bootstrap's, or with fewer than
    :data:`MIN_SEEDS` seeds the seeds' range (nan, nan for one seed)."""
    if len(values) < 2:
        return math.nan, math.nan
    if is_seed_range(len(values)):
        return float(np.min(values)), float(np.max(values))
    return bootstrap_ci([values], mean, resamples=resamples, seed=seed)


def _pooled_iqm(*samples, axis=-1):
    return iqm(np.concatenate(samples, axis=axis), axis=axis)


def _probability_of_improvement(*samples, axis=-1):
    """samples = (x_task1, y_task1, x_task2, y_task2, ...): the mean over tasks of P(x > y)."""
    per_task = []
    for x, y in zip(samples[0::2], samples[1::2]):
        x, y = np.moveaxis(x, axis, -1), np.moveaxis(y, axis, -1)
        wins = (x[..., :, None] > y[..., None, :]).mean((-2, -1))
        ties = (x[..., :, None] == y[..., None, :]).mean((-2, -1))
        per_task.append(wins + 0.5 * ties)
    return np.mean(per_task, axis=0)


def probability_of_improvement(
    x_by_task: Sequence[Sequence[float]], y_by_task: Sequence[Sequence[float]]
) -> float:
    """P(X > Y): per task the share of run pairs with x > y (ties half), averaged over tasks."""
    interleaved = [np.asarray(s, dtype=np.float64) for pair in zip(x_by_task, y_by_task) for s in pair]
    return float(_probability_of_improvement(*interleaved))


def seed_pair_test(x: Sequence[float], y: Sequence[float]) -> tuple[float, float]:
    """One task's P(X > Y) over the run pairs (ties half) and the two-sided Mann-Whitney U p of
    the same runs; the runs whose score is nan are left out (nan, nan where either has none)."""
    x, y = (np.asarray(v, dtype=np.float64) for v in (x, y))
    x, y = x[~np.isnan(x)], y[~np.isnan(y)]
    if not (x.size and y.size):
        return math.nan, math.nan
    return probability_of_improvement([x], [y]), float(
        stats.mannwhitneyu(x, y, alternative="two-sided").pvalue
    )


def performance_profile(scores_by_task: Sequence[Sequence[float]], taus) -> np.ndarray:
    """The fraction of runs scoring above each tau (rliable's score distribution): per task the
    share of its runs with score > tau, averaged over the tasks."""
    taus = np.asarray(taus, dtype=np.float64)
    return _profile(*[np.asarray(s, dtype=np.float64) for s in scores_by_task], taus=taus)


def _profile(*samples, taus, axis=-1):
    # (..., runs) per task -> (..., taus), the mean over tasks of the shares above each tau
    shares = [(np.moveaxis(s, axis, -1)[..., None, :] > taus[:, None]).mean(-1) for s in samples]
    return np.mean(shares, axis=0)


def performance_profile_band(
    scores_by_task: Sequence[Sequence[float]], taus, *, resamples=DEFAULT_RESAMPLES, seed=0
) -> tuple[np.ndarray, np.ndarray]:
    """The 95% stratified-bootstrap band (low, high) of :func:`performance_profile` at each tau."""
    taus = np.asarray(taus, dtype=np.float64)
    bands = [
        bootstrap_ci(
            scores_by_task,
            lambda *s, axis=-1, tau=tau: _profile(*s, taus=np.array([tau]), axis=axis)[..., 0],
            resamples=resamples,
            seed=seed,
        )
        for tau in taus
    ]
    return np.array([low for low, _ in bands]), np.array([high for _, high in bands])


@dataclass
class Aggregate:
    label: str
    tasks: list[str]
    runs: int
    iqm: float
    iqm_ci: tuple[float, float]
    improvement: float | None = None  # P(OSCAR > this), over the tasks both ran
    improvement_ci: tuple[float, float] | None = None
    own_tasks: bool = (
        False  # over the tasks it ran, not the compared ones (an ablation or algorithm that ran others)
    )
    ablation: bool = False  # a label with a swept key (``cql loss.beta=0.5``), beside the bare algorithms
    fewest_seeds: int = 0  # the fewest finished runs on any of its tasks
    #: the fewest on any task of the two compared by P(improvement), this and the reference
    fewest_compared_seeds: int = 0


def compared_tasks(results: Sequence[Aggregate]) -> list[str]:
    """The tasks the algorithms are compared over (those of any label not taken over its own)."""
    return next((r.tasks for r in results if not r.own_tasks), results[0].tasks)


def compared_scores(jobs: Sequence[Job]) -> tuple[dict[str, dict[str, list[float]]], set[str], set[str]]:
    """label -> task -> last scores, over the tasks each label is compared on; the labels taken over
    their own tasks, other than the compared ones (see :func:`aggregate`); and the ablations, the
    labels with a swept key where some label has none."""
    scores: dict[str, dict[str, list[float]]] = defaultdict(dict)
    bare: set[str] = set()
    for (task, name), group in group_jobs(jobs).items():
        done = [job.last_score for job in group if job.done]
        if done:
            scores[name][task] = done
            if name == group[0].algo:
                bare.add(name)
    compared = [name for name in (bare or scores) if len(scores[name]) > 1]
    own_tasks: set[str] = set()
    ablations = set(scores) - bare if bare else set()
    if compared:
        shared = set.intersection(*(set(scores[name]) for name in compared))
        own_tasks = {name for name in set(scores) - set(compared) if set(scores[name]) != shared}
        scores = {
            name: {t: v for t, v in by_task.items() if t in shared} if name in compared else by_task
            for name, by_task in scores.items()
        }
        scores = {name: by_task for name, by_task in scores.items() if by_task}
    return dict(scores), own_tasks, ablations


def aggregate(jobs: Sequence[Job], *, resamples=DEFAULT_RESAMPLES, seed=0) -> list[Aggregate]:
    """Per algorithm label: IQM of the last scores, and P(OSCAR > it), over the same tasks.

    The algorithms (labels without a swept key) that ran more than one task are
    compared over the tasks all of them ran: an aggregate over different task sets
    compares nothing. An ablation (``oscar loss.beta=5``), or an algorithm that ran
    one task only, is taken over the tasks it ran (``own_tasks`` where they are not the
    compared ones). Where no label is a bare algorithm, every label that ran more than
    one task counts as one.
    """
    scores, own_tasks, ablations = compared_scores(jobs)
    results = []
    for name, by_task in scores.items():
        samples = list(by_task.values())
        results.append(
            Aggregate(
                name,
                sorted(by_task),
                sum(map(len, samples)),
                float(iqm(np.concatenate(samples))),
                bootstrap_ci(samples, _pooled_iqm, resamples=resamples, seed=seed),
                own_tasks=name in own_tasks,
                ablation=name in ablations,
                fewest_seeds=min(map(len, samples)),
            )
        )
    reference = scores.get(REFERENCE_ALGO)
    if reference:
        for result in results:
            common = sorted(set(reference) & set(scores[result.label]))
            if result.label == REFERENCE_ALGO or not common:
                continue
            x, y = [reference[t] for t in common], [scores[result.label][t] for t in common]
            result.improvement = probability_of_improvement(x, y)
            result.fewest_compared_seeds = min(len(s) for s in x + y)
            interleaved = [s for pair in zip(x, y) for s in pair]
            result.improvement_ci = bootstrap_ci(
                interleaved, _probability_of_improvement, resamples=resamples, seed=seed
            )
    return sorted(results, key=lambda r: -r.iqm)
