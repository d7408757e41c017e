"""Summarise Hydra multirun directories: which algorithm is better, and how sure we are.

    python -m oscar_torchrl.sweep_report multirun/2026-12-14_10-00-00 [more dirs] [--out DIR]

Jobs are grouped by (env, dataset, algo, and any swept key such as ood.alpha or
loss.beta). Per group it prints the **last** evaluation's normalized score (mean
over seeds, 95% percentile-bootstrap CI), the best evaluation's score (mean
over seeds; higher than the last, and not what the field reports as the
result), the number of seeds, the failed jobs, and the jobs a signal
interrupted that have not been resumed yet (listed apart: they are not failures). Then, per algorithm across
all tasks, the interquartile mean (IQM) of the last scores with a 95%
stratified-bootstrap CI, and the probability that OSCAR improves on each
baseline, computed as rliable computes them (Agarwal et al., 2021):

- IQM: the 25% trimmed mean of all runs of all tasks (``scipy.stats.trim_mean``);
- stratified bootstrap: the runs of each task (and of each algorithm) are
  resampled with replacement within that task (``scipy.stats.bootstrap`` with one
  independent sample per task), percentile intervals;
- P(X > Y): per task, the share of run pairs (x, y) with x > y (ties count
  half), averaged over the tasks both algorithms ran.

Where OSCAR's D_ood was built, its Table 2 statistics (l2 distance to D, the
VAE's reconstruction error on D and D_ood) are printed too. The plots, as PNGs
in ``--out`` (default: the first directory): learning_curves.png (one panel per
task, one line per algorithm, a 95% CI band), aggregate_iqm.png (IQM per
algorithm with its CI) and, when beta varies, score_vs_beta.png.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from omegaconf import OmegaConf
from scipy import stats

from . import run_files

__all__ = [
    "Job",
    "collect_jobs",
    "group_jobs",
    "bootstrap_ci",
    "iqm",
    "probability_of_improvement",
    "aggregate",
    "format_table",
    "plot_report",
    "main",
]

CONFIDENCE = 0.95
DEFAULT_RESAMPLES = 10_000
REFERENCE_ALGO = "oscar"
# overrides that name the task, the algorithm or the seed, or steer the run without changing its
# results (a requeued job gets resume=auto): never a "swept key"
_NOT_SWEPT = (
    "seed",
    "algo",
    "env",
    "dataset",
    "task",
    "hydra",
    "device",
    "resume",
    "progress",
    "logger",
    "num_threads",
    "lock_wait_s",
)


@dataclass
class Job:
    directory: Path
    config: dict
    overrides: dict[str, str]
    summary: dict | None = None
    error: str | None = None
    curve: list[tuple[int, float]] = field(default_factory=list)
    interrupted: str | None = None  # the line of a job stopped by a signal and not yet resumed

    @property
    def failed(self) -> bool:
        return self.summary is None and self.interrupted is None

    @property
    def done(self) -> bool:
        return self.summary is not None

    @property
    def algo(self) -> str:
        return self.config.get("algo", {}).get("name", "oscar")

    @property
    def task(self) -> str:
        return f"{self.config['env']['name']}-{self.config['dataset']['name']}"

    @property
    def seed(self) -> int:
        return int(self.config["seed"])

    @property
    def alpha(self) -> float:
        return float(self.config["ood"]["alpha"])

    @property
    def beta(self) -> float:
        return float(self.config["loss"]["beta"])

    @property
    def last_score(self) -> float:
        return float(self.summary["final_normalized_score"])

    @property
    def best_score(self) -> float:
        return float(self.summary["best_normalized_score"])


def _read_curve(path: Path) -> list[tuple[int, float]]:
    if not path.exists():
        return []
    with path.open(newline="") as handle:
        return [
            (int(r["step"]), float(r["normalized_score"]))
            for r in csv.DictReader(handle)
            if r["kind"] == "eval"
        ]


def _read_overrides(path: Path) -> dict[str, str]:
    if not path.exists():
        return {}
    pairs = (item.split("=", 1) for item in OmegaConf.to_container(OmegaConf.load(path)) if "=" in item)
    return {key.lstrip("+~"): value for key, value in pairs}


def collect_jobs(*directories: Path) -> list[Job]:
    """Every job directory (one holding .hydra/config.yaml) under ``directories``."""
    jobs = []
    for directory in directories:
        for config_path in sorted(Path(directory).glob("**/.hydra/config.yaml")):
            job_dir = config_path.parent.parent
            summary_path, error_path = job_dir / run_files.SUMMARY, job_dir / run_files.ERROR
            interrupted_path = job_dir / run_files.INTERRUPTED
            summary = json.loads(summary_path.read_text()) if summary_path.exists() else None
            interrupted = error = None
            if summary is not None:
                pass
            elif interrupted_path.exists():
                interrupted = interrupted_path.read_text().strip().splitlines()[0]
            elif error_path.exists():
                error = error_path.read_text().strip().splitlines()[0]
            else:
                error = "no summary.json (the job did not finish)"
            jobs.append(
                Job(
                    directory=job_dir,
                    config=OmegaConf.to_container(OmegaConf.load(config_path)),
                    overrides=_read_overrides(config_path.parent / "overrides.yaml"),
                    summary=summary,
                    error=error,
                    interrupted=interrupted,
                    curve=_read_curve(job_dir / run_files.METRICS),
                )
            )
    return jobs


def swept_keys(jobs: Sequence[Job]) -> list[str]:
    """Overridden keys whose value differs between jobs (or that only some jobs override)."""
    keys = sorted(
        {key for job in jobs for key in job.overrides if key.split(".")[0].split("/")[0] not in _NOT_SWEPT}
    )
    return [key for key in keys if len({job.overrides.get(key) for job in jobs}) > 1]


def label(job: Job, keys: Sequence[str]) -> str:
    """The algorithm and the job's values of the swept keys: 'oscar', 'oscar loss.beta=5'."""
    return " ".join([job.algo] + [f"{key}={job.overrides[key]}" for key in keys if key in job.overrides])


def group_jobs(jobs: Sequence[Job]) -> dict[tuple[str, str], list[Job]]:
    """(task, label) -> jobs, sorted by task then label."""
    keys = swept_keys(jobs)
    groups: dict[tuple[str, str], list[Job]] = defaultdict(list)
    for job in jobs:
        groups[(job.task, label(job, keys))].append(job)
    return dict(sorted(groups.items()))


# ---- statistics (rliable's, through scipy.stats) -----------------------------------------------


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


def _mean(*samples, axis=-1):
    return np.mean(samples[0], axis=axis)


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


@dataclass
class Aggregate:
    label: str
    tasks: list[str]
    runs: int
    iqm: float
    iqm_ci: tuple[float, float]
    improvement: float | None = None  # P(OSCAR > this), over the tasks both ran
    improvement_ci: tuple[float, float] | None = None
    own_tasks: bool = False  # an ablation, or an algorithm that ran one task: over the tasks it ran


def compared_tasks(results: Sequence[Aggregate]) -> list[str]:
    """The tasks the algorithms are compared over (those of any label not taken over its own)."""
    return next((r.tasks for r in results if not r.own_tasks), results[0].tasks)


def aggregate(jobs: Sequence[Job], *, resamples=DEFAULT_RESAMPLES, seed=0) -> list[Aggregate]:
    """Per algorithm label: IQM of the last scores, and P(OSCAR > it), over the same tasks.

    The algorithms (labels without a swept key) that ran more than one task are
    compared over the tasks all of them ran: an aggregate over different task sets
    compares nothing. An ablation (``oscar loss.beta=5``), or an algorithm that ran
    one task only, is taken over the tasks it ran. Where no label is a bare
    algorithm, every label that ran more than one task counts as one.
    """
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
    if compared:
        own_tasks = set(scores) - set(compared)
        shared = set.intersection(*(set(scores[name]) for name in compared))
        scores = {
            name: {t: v for t, v in by_task.items() if t in shared} if name in compared else by_task
            for name, by_task in scores.items()
        }
        scores = {name: by_task for name, by_task in scores.items() if by_task}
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
            interleaved = [s for pair in zip(x, y) for s in pair]
            result.improvement_ci = bootstrap_ci(
                interleaved, _probability_of_improvement, resamples=resamples, seed=seed
            )
    return sorted(results, key=lambda r: -r.iqm)


# ---- the printed report ------------------------------------------------------------------------------


def _interval(low: float, high: float) -> str:
    # as wide as a numeric interval, so a one-seed row's columns line up with the others'
    return f"[{'n/a':^12}]" if math.isnan(low) else f"[{low:5.1f}, {high:5.1f}]"


def format_table(jobs: Sequence[Job], *, resamples=DEFAULT_RESAMPLES, seed=0) -> str:
    """The per-group table, the aggregate and, where D_ood was built, its Table 2 statistics."""
    groups = group_jobs(jobs)
    width = max([len(name) for _, name in groups] + [4])
    task_width = max([len(task) for task, _ in groups] + [4])
    lines = [
        f"{'task':<{task_width}}  {'algo':<{width}}  {'last score (mean [95% CI])':>27}  "
        f"{'best score':>10}  {'seeds':>5}  failed  interrupted"
    ]
    for (task, name), group in groups.items():
        done = [job for job in group if job.done]
        failed = sum(job.failed for job in group)
        interrupted = sum(job.interrupted is not None for job in group)
        if done:
            last = [job.last_score for job in done]
            low, high = bootstrap_ci([last], _mean, resamples=resamples, seed=seed)
            cell = f"{np.mean(last):6.1f} {_interval(low, high)}"
            best = f"{np.mean([job.best_score for job in done]):10.1f}"
        else:
            cell, best = ("FAILED" if failed else "INTERRUPTED"), ""
        lines.append(
            f"{task:<{task_width}}  {name:<{width}}  {cell:>27}  {best:>10}  {len(done):>5}  "
            f"{failed or '':>6}  {interrupted or ''}".rstrip()
        )

    results = aggregate(jobs, resamples=resamples, seed=seed)
    if results:
        shared = compared_tasks(results)
        lines += [
            "",
            f"aggregate over the {len(shared)} tasks every algorithm ran ({', '.join(shared)}; an ablation "
            "over the tasks it ran): IQM of the last scores, stratified bootstrap; P(improvement) as rliable's",
        ]
        lines.append(
            f"{'algo':<{width}}  {'tasks':>5}  {'runs':>4}  {'IQM [95% CI]':>21}  P({REFERENCE_ALGO} > algo) [95% CI]"
        )
        for r in results:
            improvement = (
                ""
                if r.improvement is None
                else f"{r.improvement:.2f} [{r.improvement_ci[0]:.2f}, {r.improvement_ci[1]:.2f}]"
            )
            if r.improvement is not None and math.isnan(r.improvement_ci[0]):
                improvement = f"{r.improvement:.2f} [n/a]"
            lines.append(
                f"{r.label:<{width}}  {len(r.tasks):>5}  {r.runs:>4}  {r.iqm:6.1f} {_interval(*r.iqm_ci)}  {improvement}"
            )

    ood = [
        (key, g) for key, g in groups.items() if any(j.summary and j.summary.get("ood_distance") for j in g)
    ]
    if ood:
        lines += [
            "",
            "D_ood (Table 2; mean over seeds): l2 distance to D min / mean / max, VAE reconstruction error D vs D_ood",
        ]
        for (task, name), group in ood:
            done = [j.summary for j in group if j.summary and j.summary.get("ood_distance")]
            d = {k: np.mean([s["ood_distance"][k] for s in done]) for k in ("min", "mean", "max")}
            r = {k: np.mean([s["ood_reconstruction_error"][k] for s in done]) for k in ("data", "ood")}
            lines.append(
                f"{task:<{task_width}}  {name:<{width}}  {d['min']:.6g} / {d['mean']:.6g} / {d['max']:.6g}   "
                f"{r['data']:.4g} vs {r['ood']:.4g}"
            )

    failures = [job for job in jobs if job.failed]
    if failures:
        lines += ["", "failed jobs:"]
        lines += [
            f"  {job.directory} ({label(job, [])} {job.task}, seed={job.seed}): {job.error}"
            for job in failures
        ]
    stopped = [job for job in jobs if job.interrupted is not None]
    if stopped:
        lines += ["", "interrupted jobs, not yet resumed (resume=auto continues each from its checkpoint):"]
        lines += [
            f"  {job.directory} ({job.algo} {job.task}, seed={job.seed}): {job.interrupted}"
            for job in stopped
        ]
    return "\n".join(lines)


# ---- the plots ------------------------------------------------------------------------------------------


def aggregate_bar_labels(results: Sequence[Aggregate]) -> list[str]:
    """The IQM bars' labels; an ablation, aggregated over the tasks it ran, says so (the table names them)."""
    return [
        f"{r.label}\n({r.tasks[0] if len(r.tasks) == 1 else f'{len(r.tasks)} tasks'} only)"
        if r.own_tasks
        else r.label
        for r in results
    ]


def plot_report(jobs: Sequence[Job], out_dir: Path, *, resamples=2_000, seed=0) -> list[Path]:
    """learning_curves.png, aggregate_iqm.png and, when beta varies, score_vs_beta.png in ``out_dir``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    groups = group_jobs(jobs)
    tasks = sorted({task for task, _ in groups})
    names = sorted({name for _, name in groups})
    colors = {name: plt.cm.tab10(i % 10) for i, name in enumerate(names)}
    written = []

    columns = min(len(tasks), 2)
    rows = math.ceil(len(tasks) / columns)
    fig, axes = plt.subplots(rows, columns, figsize=(5 * columns, 3.2 * rows), squeeze=False)
    for ax, task in zip(axes.flat, tasks):
        for name in names:
            curves = [dict(job.curve) for job in groups.get((task, name), []) if job.curve]
            if not curves:
                continue
            steps = sorted(set.intersection(*(set(c) for c in curves)))
            values = [[c[s] for c in curves] for s in steps]
            bands = [bootstrap_ci([v], _mean, resamples=resamples, seed=seed) for v in values]
            ax.plot(steps, [np.mean(v) for v in values], marker=".", color=colors[name], label=name)
            if len(curves) > 1:
                ax.fill_between(
                    steps, [b[0] for b in bands], [b[1] for b in bands], color=colors[name], alpha=0.2
                )
        ax.set_title(task, fontsize="medium")
        ax.set_xlabel("gradient step")
        ax.set_ylabel("normalized score")
    for ax in list(axes.flat)[len(tasks) :]:
        ax.axis("off")
    legend = {}  # every algorithm once, whichever panels it appears in
    for ax in axes.flat:
        for handle, name in zip(*ax.get_legend_handles_labels()):
            legend.setdefault(name, handle)
    handles, labels = list(legend.values()), list(legend)
    fig.legend(handles, labels, loc="lower center", ncol=min(len(labels), 5), fontsize="small")
    fig.suptitle("learning curves: mean over seeds, 95% bootstrap CI", fontsize="medium")
    fig.tight_layout(rect=(0, 0.07, 1, 0.97))
    written.append(out_dir / "learning_curves.png")
    fig.savefig(written[-1], dpi=80)
    plt.close(fig)

    results = aggregate(jobs, resamples=resamples, seed=seed)
    if results:
        fig, ax = plt.subplots(figsize=(7.5, 0.5 * len(results) + 1.5))
        ordered = results[::-1]
        lows = [r.iqm - r.iqm_ci[0] if not math.isnan(r.iqm_ci[0]) else 0 for r in ordered]
        highs = [r.iqm_ci[1] - r.iqm if not math.isnan(r.iqm_ci[1]) else 0 for r in ordered]
        ax.barh(
            aggregate_bar_labels(ordered),
            [r.iqm for r in ordered],
            xerr=[lows, highs],
            capsize=3,
            color=[colors.get(r.label, "grey") for r in ordered],
        )
        ax.set_xlabel("IQM of the last normalized score, 95% stratified bootstrap CI")
        ax.set_title(f"aggregate over {len(compared_tasks(results))} task(s)", fontsize="medium")
        fig.tight_layout()
        written.append(out_dir / "aggregate_iqm.png")
        fig.savefig(written[-1], dpi=80)
        plt.close(fig)

    # OSCAR's beta ablation (Table 3): sac-n is OSCAR at beta = 0
    family = [job for job in jobs if job.algo in ("oscar", "sac-n") and job.done]
    lines = defaultdict(lambda: defaultdict(list))
    for job in family:
        lines[(job.task, job.alpha)][job.beta].append(job.last_score)
    lines = {key: by_beta for key, by_beta in lines.items() if len(by_beta) > 1}
    if lines:
        fig, ax = plt.subplots(figsize=(6, 4))
        for (task, alpha), by_beta in sorted(lines.items()):
            betas = sorted(by_beta)
            means = [np.mean(by_beta[b]) for b in betas]
            cis = [bootstrap_ci([by_beta[b]], _mean, resamples=resamples, seed=seed) for b in betas]
            err = [
                [0 if math.isnan(lo) else m - lo for m, (lo, _) in zip(means, cis)],
                [0 if math.isnan(hi) else hi - m for m, (_, hi) in zip(means, cis)],
            ]
            ax.errorbar(betas, means, yerr=err, marker="o", capsize=3, label=f"{task}, alpha={alpha:g}")
        ax.set_xscale("symlog", linthresh=0.5)
        ax.set_xlabel("beta (0: SAC-N)")
        ax.set_ylabel("last normalized score")
        ax.set_title("OSCAR against beta: mean over seeds, 95% bootstrap CI", fontsize="medium")
        ax.legend(fontsize="small")
        fig.tight_layout()
        written.append(out_dir / "score_vs_beta.png")
        fig.savefig(written[-1], dpi=80)
        plt.close(fig)
    return written


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("multirun_dirs", type=Path, nargs="+")
    parser.add_argument(
        "--out", type=Path, default=None, help="where to write the plots (default: the first dir)"
    )
    parser.add_argument(
        "--resamples", type=int, default=DEFAULT_RESAMPLES, help="bootstrap resamples (default %(default)s)"
    )
    parser.add_argument("--seed", type=int, default=0, help="the bootstrap's seed (default %(default)s)")
    args = parser.parse_args(argv)
    for directory in args.multirun_dirs:
        if not directory.is_dir():
            print(f"error: {directory} is not a directory", file=sys.stderr)
            return 2
    if args.resamples < 100:
        print(f"error: --resamples must be at least 100, got {args.resamples}", file=sys.stderr)
        return 2
    jobs = collect_jobs(*args.multirun_dirs)
    if not jobs:
        print(
            f"error: no Hydra job directories (with .hydra/config.yaml) under {', '.join(map(str, args.multirun_dirs))}",
            file=sys.stderr,
        )
        return 2
    print(format_table(jobs, resamples=args.resamples, seed=args.seed))
    for path in plot_report(
        jobs, args.out or args.multirun_dirs[0], resamples=args.resamples, seed=args.seed
    ):
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
